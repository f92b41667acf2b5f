"""Byte flips anywhere in any artifact, fed to every command that reads it: exit 0 with the
reference output, or exit 2 with one line naming the file; never a traceback, never a hang.

CI runs a few hundred cases; ``-m slow`` runs 10,000 per artifact kind (frames, maps,
skeleton, plans, model). The worker runs in its own process so that a hang inside a C
library is seen as silence on its stdout and reported with the case that hangs.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.sealing import edited

KINDS = ("frames", "maps", "skeleton", "plans", "model")
#: A case with no answer for this long is a hang (a case takes well under a second).
HANG_S = 60.0


@pytest.fixture(scope="module")
def campaign_files(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from stages.pipelines.models import inpaint_file, train_model
    from stages.pipelines.plan import plan_file, skeletonize_file

    d = tmp_path_factory.mktemp("flip")
    frames = d / "frames.h5"
    shutil.copy(tiny_frames, frames)
    skeletonize_file(frames, d / "frames.skeleton.h5", split="val")
    plan_file(frames, d / "frames.plan.h5", skeleton_file=d / "frames.skeleton.h5")
    train_model("pix2pix", [frames], d / "model.h5", epochs=1, device="cpu")
    inpaint_file(d / "model.h5", frames, d / "maps.h5", split="all", device="cpu", fps_runs=1)
    with edited(d / "maps.h5") as f:
        f.attrs["frames_file"] = str(frames)
    return {"frames": frames, "skeleton": d / "frames.skeleton.h5", "plans": d / "frames.plan.h5",
            "model": d / "model.h5", "maps": d / "maps.h5"}  # fmt: skip


def _campaign(files: dict[str, Path], work: Path, cases: int, seed: int) -> list[dict]:
    work.mkdir(parents=True, exist_ok=True)
    manifest = work / "manifest.json"
    manifest.write_text(json.dumps({"files": {k: str(v) for k, v in files.items()}, "work": str(work)}))
    env = dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="250")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.faults.byteflip", str(manifest), str(cases), str(seed)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=Path(__file__).parents[2], env=env,
    )  # fmt: skip
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    results, current, last = [], None, time.monotonic()
    try:
        while True:
            if not sel.select(timeout=5.0):
                if proc.poll() is not None:
                    break
                if time.monotonic() - last > HANG_S + 240.0 * (current is None):  # reference runs come first
                    pytest.fail(f"a command hangs on a damaged file: {current}")
                continue
            line = proc.stdout.readline()
            if not line:
                break
            last = time.monotonic()
            msg = json.loads(line)
            if "start" in msg:
                current = msg
            else:
                results.append(msg)
    finally:
        if proc.poll() is None:
            proc.kill()
    proc.wait()
    assert proc.returncode == 0, proc.stderr.read()[-3000:]
    return results


def _check(results: list[dict], cases: int) -> None:
    assert len(results) == cases
    bad = [r for r in results if r["traceback"] or not (
        (r["code"] == 0 and r["same"]) or (r["code"] == 2 and r["lines"] == 1 and r["names_file"] and not r["wrote"])
    )]  # fmt: skip
    assert not bad, json.dumps(bad[:5], indent=1)
    for kind in KINDS:
        assert any(r["kind"] == kind for r in results)


def test_byte_flips_never_end_in_a_traceback(campaign_files, tmp_path):
    cases = 300
    _check(_campaign(campaign_files, tmp_path / "w", cases, seed=1), cases)


@pytest.mark.slow
def test_byte_flips_ten_thousand_per_kind(campaign_files, tmp_path):
    cases = 10_000 * len(KINDS)
    _check(_campaign(campaign_files, tmp_path / "w", cases, seed=2), cases)
