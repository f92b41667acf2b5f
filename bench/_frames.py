"""What the benches share: the demo frames (rendered when missing) and an even sample of a split."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.geometry import BevGeometry
from stages.core.splits import split_rows
from stages.io.artifacts import geometry_of
from stages.io.frames import open_frames


def ensure_frames(path: Path) -> Path:
    """``path``; when it is missing, seq 0 of the synthetic town is rendered to the default place."""
    if not path.exists():
        subprocess.run([sys.executable, "-m", "occplan_cli", "render", "--seq", "0", "--workers", "2"], check=True)
    return path


@dataclass
class SplitSample:
    """``n`` evenly spread frames of a split: scans, GT maps (KITTI-360 ids) and route goals (px)."""

    geom: BevGeometry
    scans: list[np.ndarray]
    gts: list[np.ndarray]
    goals: np.ndarray


def split_sample(path: Path, split: str, n: int) -> SplitSample:
    """Read ``n`` evenly spread frames of ``split`` of the frames file ``path`` (rendered if missing)."""
    with open_frames(ensure_frames(path)) as f:
        geom = geometry_of(f)
        rows = split_rows(f["split"][...], split)
        pick = rows[np.unique(np.linspace(0, len(rows) - 1, min(n, len(rows))).astype(int))]
        return SplitSample(geom, [f["lidar"][int(i)] for i in pick], [f["gt"][int(i)] for i in pick],
                           f["goal_px"][...][pick])  # fmt: skip
