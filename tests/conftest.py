"""Shared fixtures: a tiny synthetic KITTI-360 copy and its rendered frames, made once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from stages.core.geometry import BevGeometry
from stages.synth.generate import SequenceSpec, generate_sequence
from stages.synth.lidar import LidarConfig
from stages.synth.town import TownConfig

TINY_SPEC = SequenceSpec(
    n_frames=36,
    town=TownConfig(grid_nodes=(3, 3), block_m=(50.0, 70.0)),
    seed=5,
    lidar=LidarConfig(azimuth_res_deg=0.6),
    window_m=20.0,
    window_overlap_m=4.0,
)
TINY_GEOM = BevGeometry(size_px=128, m_per_px=0.8)


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("k360") / "KITTI-360"
    generate_sequence(root, 0, TINY_SPEC)
    return root


@pytest.fixture(scope="session")
def tiny_frames(tiny_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from stages.pipelines.render import render_sequence

    out = tmp_path_factory.mktemp("frames") / "frames_seq00.h5"
    render_sequence(tiny_root, 0, out, geom=TINY_GEOM, workers=1, source="synthetic")
    return out


@pytest.fixture(scope="session")
def fill_maps(tiny_frames: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The tiny frames (copied) and nearest-fill maps of them, with road_prob."""
    from stages.pipelines.fill import fill_file

    d = tmp_path_factory.mktemp("fill_maps")
    frames = d / "frames.h5"
    shutil.copy(tiny_frames, frames)
    fill_file(frames, d / "maps.h5", split="all")
    return frames, d / "maps.h5"


def write_hand_made_sim(out: Path, row: str = "OL", force: bool = False) -> None:
    """Two hand-made closed-loop episodes of the row ``row`` (a full run needs a whole town;
    tests/test_sim_loop.py runs them)."""
    import numpy as np

    from stages.io.sim import write_sim
    from stages.sim.loop import EpisodeResult
    from stages.sim.metrics import sim_record

    def episode(seed: int, steps: int) -> EpisodeResult:
        trail = np.c_[np.arange(steps + 1) * 0.1, np.arange(steps + 1) * 0.5, np.zeros((steps + 1, 2)),
                      np.full(steps + 1, 5.0)]  # fmt: skip
        return EpisodeResult(seed, "reached", steps * 0.1, steps * 0.5, 0.0, 1.0, steps * 0.5, 0, trail,
                             np.ones((steps, 7)), ["ok"] * steps, np.zeros(steps, bool), np.ones(steps, bool),
                             [("left", 12.0, True, 0)], [])  # fmt: skip

    write_sim(out, *sim_record([episode(0, 5), episode(1, 7)]), params={}, inputs=[], geometry=TINY_GEOM,
              summary_json="{}", row=row, force=force)  # fmt: skip
