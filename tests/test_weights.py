"""The released weights of ``weights/``: each file is the manifest's, within the size limits, and
inpaints a town it never saw (a tiny one, at the frames' geometry the models were trained for)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from stages.core.geometry import BevGeometry
from stages.core.map_quality import unseen_iou
from stages.io.calibration import read_calibration
from stages.io.model_artifact import model_parts, read_model
from stages.models.common import N_KNOWN
from stages.models.data import to_compact
from stages.models.registry import display_name, model_names
from stages.pipelines import release as R

WEIGHTS = Path(__file__).parents[1] / "weights"


def test_every_released_file_is_the_manifest_s_and_within_the_size_limits():
    manifest = R.read_manifest(WEIGHTS)
    assert sorted(manifest["models"]) == sorted(model_names())
    models, calibrations = R.released_files(WEIGHTS, model_names())  # each file's SHA-256 as listed
    total = 0
    for name, entry in manifest["models"].items():
        assert model_parts(models[name]) == "generator"
        model, cfg, tcfg, state, geom, _ = read_model(models[name])
        assert model == name and (geom.size_px, geom.m_per_px) == (256, 0.4)
        assert R.weights_sha256(state) == entry["weights_sha256"]
        assert R.config_sha256(name, cfg, tcfg) == entry["config_sha256"]
        assert entry["storage"] == ("float16" if name in R.HALF_PRECISION else "float32")
        assert entry["trained_by"]["commit"] and entry["trained_by"]["preset"] == "quick"
        assert [s["seq"] for s in entry["training_sequences"]] == [0, 2, 3]  # never the held-out 9
        assert read_calibration(calibrations[name])[1] == display_name(name)
        total += entry["bytes"] + entry["calibration"]["bytes"]
        assert entry["bytes"] <= R.MAX_FILE_BYTES
    assert total <= R.MAX_SET_BYTES
    assert sum(p.stat().st_size for p in WEIGHTS.iterdir()) <= R.MAX_SET_BYTES + 100_000  # manifest, README


@pytest.fixture(scope="module")
def full_size_frames(tiny_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny town rendered at the released models' geometry (256 px at 0.4 m)."""
    from stages.pipelines.render import render_sequence

    out = tmp_path_factory.mktemp("full_size") / "frames.h5"
    render_sequence(tiny_root, 0, out, geom=BevGeometry(256, 0.4), workers=1, source="synthetic")
    return out


@pytest.mark.parametrize("name", model_names())
def test_each_released_model_inpaints_a_town_it_never_saw(full_size_frames, tmp_path, name):
    from stages.pipelines.models import inpaint_file

    out = tmp_path / "maps.h5"
    s = inpaint_file(WEIGHTS / f"{name}.h5", full_size_frames, out, split="all", device="cpu", fps_runs=1)
    assert s.trained_on is None  # another town than the ones it trained on: no warning
    with h5py.File(out) as f, h5py.File(full_size_frames) as g:
        pred, lidar, gt = f["pred"][...], g["lidar"][...], g["gt"][...]
        road = f["road_prob"][...].astype(np.float32)
    assert pred.shape == gt.shape and np.isfinite(road).all() and 0 <= road.min() and road.max() <= 1
    seen = lidar > 0
    assert (pred[seen] == lidar[seen]).mean() > 0.9  # what the scan saw stays
    iou = unseen_iou(to_compact(pred), to_compact(lidar), to_compact(gt), N_KNOWN)
    # Every released model draws road beyond the scan; Pix2Pix's, the weakest, least well.
    assert iou["road_iou"] > (0.2 if name == "pix2pix" else 0.35), iou
