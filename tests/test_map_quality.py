"""Map-quality figures (speckle, branches) and the cleanup post-processing, on hand-made maps."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from occplan_cli.app import app
from stages.core import labels as L
from stages.core.geometry import BevGeometry
from stages.core.map_quality import speckle_counts
from stages.metrics.map_quality import MapBranches, branch_summary, map_branches, map_quality
from stages.models.common import N_KNOWN
from stages.planning.arms import Arms
from stages.postprocess import clean_map, speck_mask

M_PER_PX = 0.4  # a car (9 m²) is 56 px


def _street() -> np.ndarray:
    """(128, 128) compact map: a horizontal road (class 1) between building blocks (5)."""
    m = np.full((128, 128), 5, np.uint8)
    m[54:74, :] = 1
    return m


def test_speckle_counts_islands_and_holes_but_not_blocks():
    m = _street()
    assert speckle_counts(m, M_PER_PX) == (0, 0)  # the blocks touch the border: no holes
    m[60, 30] = 2  # a sidewalk pixel inside the road: a hole
    m[64:66, 80:82] = 8  # a 4-pixel car-class speck: another hole
    m[10:12, 10:12] = 1  # a 4-pixel road island in a block
    m[100:120, 40:60] = 1  # a 400-pixel road patch: larger than a car, not speckle
    assert speckle_counts(m, M_PER_PX) == (1, 2)
    m[30:50, 30:50] = 2  # a big enclosed non-road area inside a road ring is a block, not a hole
    assert speckle_counts(m, M_PER_PX) == (1, 2)


def test_a_speckled_map_scores_worse_than_the_clean_one():
    """The figures must say "worse" for a speckled copy of GT."""
    gt = np.stack([_street()] * 4)
    x = np.where(np.random.default_rng(0).random(gt.shape) < 0.2, gt, 0).astype(np.uint8)
    rng = np.random.default_rng(1)
    noisy = gt.copy()
    flip = rng.random(gt.shape) < 0.01
    noisy[flip] = rng.choice([1, 2, 5, 8], int(flip.sum()))
    geom = BevGeometry(128, M_PER_PX)
    good, bad = map_quality(gt, x, gt, geom, N_KNOWN), map_quality(noisy, x, gt, geom, N_KNOWN)
    assert good["road_iou"] == 1.0 and bad["road_iou"] < 1.0
    assert good["road_islands_per_km2"] == 0.0 and bad["road_islands_per_km2"] > 100
    assert bad["road_holes_per_km2"] > good["road_holes_per_km2"]


def _arms(*deg: float) -> Arms:
    t = np.radians(np.array(deg, float))
    return Arms(
        np.stack([64 + 40 * np.cos(t), 64 - 40 * np.sin(t)], axis=1), t, np.full(len(deg), 7.0), np.full(len(deg), 15.0)
    )


def test_branch_summary_penalises_invented_and_missed_arms():
    gt = MapBranches(np.array([2, 0]), [_arms(90, 180, 270), _arms(90, 270)])
    assert branch_summary(gt, gt) == {"branch_f1_pct": 100.0, "branch_ratio_pct": 100.0, "arms_per_frame": 2.5}
    invented = branch_summary(MapBranches(np.array([3, 2]), [_arms(0, 90, 180, 270), _arms(90, 180, 270)]), gt)
    missed = branch_summary(MapBranches(np.array([0, 0]), [_arms(90, 270), _arms(90)]), gt)
    assert invented["branch_f1_pct"] < 100 and invented["branch_ratio_pct"] == pytest.approx(250)
    assert missed["branch_f1_pct"] == pytest.approx(100 * (4 / 5 + 2 / 3) / 2) and missed["branch_ratio_pct"] == 0


def test_map_branches_see_a_t_junction():
    m = _street()
    m[:54, 54:74] = 1  # a side street leaving upwards
    b = map_branches(np.stack([_street(), m]), BevGeometry(128, M_PER_PX), "gt")
    assert b.counts.tolist() == [0, 2] and [len(a) for a in b.arms] == [2, 3]


def test_clean_map_removes_specks_keeps_observations_and_large_regions():
    ids = L.from_compact(_street())
    ids[60, 30] = L.SIDEWALK  # speck in the road
    ids[10:12, 10:12] = L.ROAD  # road island in a block
    ids[100:120, 40:60] = L.SIDEWALK  # a large region
    scan = np.zeros_like(ids)
    scan[100, 100] = L.BUILDING
    prob = np.where(ids == L.ROAD, 0.9, 0.1).astype(np.float32)
    cleaned, cprob = clean_map(ids, scan, M_PER_PX, prob)
    assert cleaned[60, 30] == L.ROAD and cleaned[10, 10] == L.BUILDING
    assert cleaned[110, 50] == L.SIDEWALK and int((cleaned != ids).sum()) == 5
    assert cprob is not None and cprob[60, 30] == pytest.approx(0.9) and cprob[10, 10] == pytest.approx(0.1)
    seen = scan.copy()
    seen[11, 11] = L.ROAD  # the scan saw that island: it stays
    assert clean_map(ids, seen, M_PER_PX)[0][10, 10] == L.ROAD
    assert not speck_mask(cleaned, scan, M_PER_PX).any()  # cleaning twice changes nothing


def test_clean_command_writes_a_cleanup_row_and_refuses_bad_input(tiny_frames, tmp_path):
    from stages.io.maps import write_maps
    from tests.conftest import TINY_GEOM

    frames = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, frames)
    with h5py.File(frames) as f:
        gt, ids = f["gt"][...], f["frame"][...]
    noisy = gt.copy()
    noisy[:, 5, 5] = L.CAR  # one speck per map (the tiny frames hold no car pixel there)
    maps = tmp_path / "ours.h5"
    write_maps(maps, noisy, ids, frames_file=frames, model="Ours", fps=50.0, device="cpu", geometry=TINY_GEOM,
               params={})  # fmt: skip
    runner = CliRunner()
    out = tmp_path / "ours.clean.h5"
    res = runner.invoke(app, ["clean", str(maps), "--out", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        assert f.attrs["schema"] == "occplan.maps" and f.attrs["model"] == "Ours + cleanup"
        assert 0 < f.attrs["fps"] < 50.0  # the cleanup's time is added to the model's
        assert np.array_equal(f["frame"][...], ids)
        assert (f["pred"][:, 5, 5] != L.CAR).all()
    res = runner.invoke(app, ["clean", str(maps), "--out", str(out)])
    assert res.exit_code == 2 and "already exists" in res.output
    res = runner.invoke(app, ["clean", str(frames), "--out", str(tmp_path / "x.h5")])
    assert res.exit_code == 2 and "schema" in res.output and len(res.output.strip().splitlines()) == 1
    res = runner.invoke(app, ["clean", str(maps), "--out", str(maps), "--force"])
    assert res.exit_code == 2 and "being cleaned" in res.output
    assert h5py.is_hdf5(maps)  # nothing already written is lost
