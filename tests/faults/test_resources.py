"""Resource limits: a disk that fills up while writing, simulated with a per-process file-size
limit (RLIMIT_FSIZE, so writes fail with EFBIG as they fail with ENOSPC on a full disk)."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from stages.core.errors import OutputError
from stages.io.artifacts import sha256_file


def _limited(limit_bytes: int):  # noqa: ANN202
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply


def _cli(args: list, limit_bytes: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, COLUMNS="200", PYTHONDONTWRITEBYTECODE="1")
    res = subprocess.run([sys.executable, "-m", "occplan_cli", *map(str, args)], capture_output=True, text=True,
                         env=env, timeout=300, preexec_fn=_limited(limit_bytes))  # fmt: skip
    res.stderr = " ".join(res.stderr.split())
    return res


@pytest.mark.parametrize("stage", ["render", "plan"])
def test_disk_full_gives_one_line_and_keeps_the_previous_artifact(stage, tiny_root, tiny_frames, tmp_path):
    from tests.conftest import TINY_GEOM

    target = tmp_path / "out.h5"
    if stage == "render":
        args = ["render", "--root", tiny_root, "--seq", "0", "--out", target, "--size-px", TINY_GEOM.size_px,
                "--m-per-px", TINY_GEOM.m_per_px]  # fmt: skip
    else:
        args = ["plan", "--map", tiny_frames, "--out", target]
    first = _cli(args, resource.RLIM_INFINITY)
    assert first.returncode == 0, first.stderr
    before = sha256_file(target)
    size = target.stat().st_size
    res = _cli([*args, "--force"], size // 4)
    assert res.returncode == 1, res.stderr
    assert "the disk is full" in res.stderr and "Traceback" not in res.stderr and str(target) in res.stderr
    assert sha256_file(target) == before  # the finished artifact survived
    assert not Path(str(target) + ".partial").exists()


def test_checkpoint_write_failure_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    from stages.models.registry import TrainConfig, build_model, model_config
    from stages.models.training import train
    from tests.test_models import TINY, _tiny_data

    cfg = TrainConfig(epochs_constant=1, epochs_decay=1, batch_size=2, work_px=32, seed=3)
    model = build_model("pix2pix", model_config("pix2pix", "quick", **TINY["pix2pix"]))
    train(model, _tiny_data(), None, cfg, tmp_path, device=torch.device("cpu"), epochs=1)
    before = sha256_file(tmp_path / "last.pt")
    real_save = torch.save

    def full_disk(obj, path, *a, **k):  # what torch raises when the disk fills mid-write
        real_save(obj, path, *a, **k)
        raise RuntimeError("[enforce fail at inline_container.cc:626] . PytorchStreamWriter failed writing file "
                           "data/3: file write failed")  # fmt: skip

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OutputError, match="could not be written"):
        train(model, _tiny_data(), None, cfg, tmp_path, device=torch.device("cpu"), resume=True)
    assert sha256_file(tmp_path / "last.pt") == before
    assert not (tmp_path / "last.pt.partial").exists()
