"""A model is one :class:`~stages.models.spec.ModelSpec` in its own file plus one line.

The trial model below is that file: its config, its network and its spec. The one line is
``register(TRIAL)`` (for a shipped model, its module's name in ``MODEL_MODULES``). With it the
model is a choice of ``occplan train``, listed by ``occplan models``, and trained, inpainted,
planned and scored by the runner that ``make reproduce-table1`` runs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.models.base import InpaintModel
from stages.models.common import N_CLASSES, N_KNOWN, lsgan_loss, masked_l1
from stages.models.spec import ModelSpec


@dataclass(frozen=True)
class TrialConfig:
    width: int = 16


class TrialModel(InpaintModel):
    """Two 3 x 3 convolutions, an L1 to the target and a 1 x 1 LSGAN discriminator."""

    name = "trial"

    def __init__(self, cfg: TrialConfig) -> None:
        super().__init__()
        self.generator = nn.Sequential(nn.Conv2d(N_CLASSES, cfg.width, 3, padding=1), nn.ReLU(),
                                       nn.Conv2d(cfg.width, N_KNOWN, 3, padding=1))  # fmt: skip
        self.discriminator = nn.Conv2d(N_CLASSES + N_KNOWN, 1, 1)

    def g_step(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, dict[str, float], dict]:
        g = self.generate(x, y)
        gan = lsgan_loss(self.discriminator(torch.cat([g["xin"], g["fake"]], dim=1)), True)
        l1 = masked_l1(g["probs"], g["y_onehot"], g["y_known"])
        return gan + 10 * l1, {"g_gan": float(gan.detach()), "g_l1": float(l1.detach())}, self.for_d(g)

    def d_step(self, x: torch.Tensor, y: torch.Tensor, fake: dict) -> tuple[torch.Tensor, dict[str, float]]:
        real = lsgan_loss(self.discriminator(torch.cat([fake["xin"], fake["real"]], dim=1)), True)
        gen = lsgan_loss(self.discriminator(torch.cat([fake["xin"], fake["fake"]], dim=1)), False)
        return 0.5 * (real + gen), {"d_real": float(real.detach()), "d_fake": float(gen.detach())}


TRIAL = ModelSpec("trial", "Trial", 5, TrialConfig, TrialModel, quick={"width": 8}, tiny={"width": 4})


@pytest.fixture
def trial_registered():
    from stages.models import registry

    registry.register(TRIAL)  # the one line
    yield TRIAL
    registry.unregister(TRIAL.name)


def test_a_trial_model_is_trained_inpainted_planned_and_scored_by_the_reproduce_runner(
    trial_registered, tmp_path, monkeypatch
):
    from stages.experiment.runner import run_experiment
    from stages.experiment.spec import TABLE1, DriveRow, RunOptions

    monkeypatch.chdir(tmp_path)
    out = CliRunner().invoke(app, ["models"], env={"COLUMNS": "200"})
    assert out.exit_code == 0 and "trial" in out.output and "TrialConfig" in out.output
    # Table 1's own spec with the trial model as its only model row (and a drive on it).
    spec = replace(TABLE1, models=("trial",), drives=(DriveRow("OL", "lidar", None, "argmax"),
                                                      DriveRow("Trial", "pred", "trial", "argmax")),
                   drive_differences=(), video=False)  # fmt: skip
    opts = RunOptions(synth_frames=40, heldout_frames=30, azimuth_res_deg=1.0, size_px=128, m_per_px=0.8, epochs=1,
                      device="cpu", workers=1, fps_runs=2)  # fmt: skip
    lines: list[str] = []
    run_experiment(spec, opts, lines.append)
    assert "run train trial" in lines and "run inpaint trial seq 0" in lines and "run plan trial seq 3" in lines
    rows = json.loads(Path("results/table1.json").read_text())["rows"]
    assert list(rows) == ["OL", "Trial", "Nearest fill", "GT"]
    failed = rows["Trial"]["failed_pct"]["all"]
    assert rows["Trial"]["fps"]["all"]["value"] > 0 and failed["n"] > 0 and 0.0 <= failed["value"] <= 100.0
    assert "Trial" in json.loads(Path("results/heldout.table1.json").read_text())["rows"]
    assert "Trial (argmax)" in Path("results/drive.md").read_text()
    # The CLI knows it too: a training step of the trial model through `occplan train`.
    res = CliRunner().invoke(app, ["train", "--model", "trial", "--frames", "data/frames_seq00.h5", "--epochs", "1",
                                   "--out", "t.h5", "--device", "cpu"], env={"COLUMNS": "200"})  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "trained trial" in res.output


def test_an_unknown_model_is_refused_with_the_known_ones():
    res = CliRunner().invoke(app, ["train", "--model", "nope", "--frames", "x.h5"], env={"COLUMNS": "200"})
    assert res.exit_code == 2
    text = " ".join(res.output.split())
    assert "'nope' is not a model" in text and "deepfillv2, pix2pix, pix2pixhd, ours" in text
