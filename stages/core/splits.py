"""The split codes every artifact's ``split`` dataset holds, and how a command selects rows.

How frames are assigned to splits is the renderer's (:mod:`stages.render.split`); what the
codes mean, and which rows ``--split`` selects, every stage needs, so it lives here.
"""

from __future__ import annotations

import numpy as np

from stages.core.catalog import SPLIT_CHOICES

TRAIN, VAL, TEST = 0, 1, 2
#: Frames kept out of every split (too close to a frame of another split).
BUFFER = 255
SPLIT_NAMES = {TRAIN: "train", VAL: "val", TEST: "test", BUFFER: "buffer"}
SPLIT_IDS = {name: k for k, name in SPLIT_NAMES.items()}


def split_rows(split_column: np.ndarray, split: str | None) -> np.ndarray:
    """Row indices (K,) int64 of the frames of ``split`` ("all" or None: every row; buffer
    frames are in "all" only).

    Parameters
    ----------
    split_column : (N,) uint8
        The ``split`` dataset of a frames, skeleton or plans file.
    split : str or None
        One of :data:`~stages.core.catalog.SPLIT_CHOICES`.
    """
    if split in (None, "all"):
        return np.arange(len(split_column))
    if split not in SPLIT_IDS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLIT_CHOICES)}")
    return np.nonzero(np.asarray(split_column) == SPLIT_IDS[split])[0]
