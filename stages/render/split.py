"""Train / val / test split with no location shared between splits.

1. The drive is cut into chunks of ``chunk_m`` of driving (shorter for short drives, so
   every split gets frames); each block of ten consecutive chunks gives eight to train and
   two neighbouring ones to val then test (neighbours, so that a block has only two train /
   held-out borders to buffer). Given the frames' turn events, the test chunk of a block is
   the one holding the most turn windows (ties drawn from ``seed``): the evaluation is about
   turns, and a test split of 10 % of a drive otherwise holds too few of them to rank models.
   Without events the position is drawn from ``seed``.
2. Revisits: a frame within ``revisit_m`` of a frame driven at least ``revisit_gap_m``
   earlier (along the route) takes the split of the nearest such frame (in driving order, so
   it carries over), so a place seen again later stays in the split where it was first seen.
3. Buffers: a train frame within ``buffer_m`` (at most a quarter of the chunk length, for
   short drives) of a val or test frame, and such a val or test frame, are put in no split
   (:data:`BUFFER`), so train positions are at least that far from held-out ones. Val and
   test may touch: neither is trained on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stages.core.splits import BUFFER, TEST, TRAIN, VAL


@dataclass(frozen=True)
class SplitConfig:
    chunk_m: float = 80.0
    revisit_m: float = 10.0
    revisit_gap_m: float = 50.0
    buffer_m: float = 10.0
    seed: int = 0


def _chunks(xy_m: np.ndarray, chunk_m: float) -> tuple[np.ndarray, float, np.ndarray]:
    n = len(xy_m)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy_m, axis=0).T))]) if n > 1 else np.zeros(1)
    chunk_m = max(min(chunk_m, s[-1] / 10.0), 1e-6)
    chunk = np.minimum((s / chunk_m).astype(np.int64), max(int(s[-1] / chunk_m) - 1, 0))
    return chunk, chunk_m, s


def _split_for(
    chunk_split: np.ndarray, chunk: np.ndarray, xy_m: np.ndarray, s_m: np.ndarray, gap_m: float,
    nbrs_revisit: list, nbrs_buffer: list,
) -> np.ndarray:  # fmt: skip
    split = chunk_split[chunk].copy()
    for i, nbrs in enumerate(nbrs_revisit):
        earlier = [j for j in nbrs if s_m[i] - s_m[j] >= gap_m]
        if earlier:
            d = np.hypot(*(xy_m[earlier] - xy_m[i]).T)
            split[i] = split[earlier[int(np.argmin(d))]]
    out = split.copy()
    held_out = split != TRAIN
    for i, nbrs in enumerate(nbrs_buffer):
        if np.any(held_out[nbrs] != held_out[i]):
            out[i] = BUFFER
    return out


def _block_positions(chunk: np.ndarray, turn_id: np.ndarray | None, n_chunks: int,
                     rng: np.random.Generator) -> list[int]:  # fmt: skip
    """Per block of ten chunks, where its val chunk goes (test follows it)."""
    out = []
    for block in range(0, n_chunks, 10):
        size = min(10, n_chunks - block)
        choices = np.arange(max(1, size - 1))
        if turn_id is None:
            out.append(int(rng.choice(choices)))
            continue
        events = np.array([len(np.unique(turn_id[(chunk == block + at + 1) & (turn_id >= 0)])) for at in choices])
        best = choices[events == events.max()]
        out.append(int(rng.choice(best)))
    return out


def assign_splits(
    xy_m: np.ndarray, cfg: SplitConfig = SplitConfig(), candidates: int = 48, turn_id: np.ndarray | None = None,  # noqa: B008
) -> np.ndarray:  # fmt: skip
    """Split of each frame (N,) uint8 from ego positions (N, 2) in driving order.

    ``candidates`` placements of the val/test chunks are drawn from ``seed``; the one whose
    final split (after revisits and buffers) is closest to 80/10/10 is kept, so a drive that
    often returns to the same places still gets val and test frames. With ``turn_id`` (N,)
    (the turn event of each frame, -1 none) each block's test chunk is one holding the most
    turn windows, and among placements about as balanced the one with more test events wins
    (0.1 x the share of events in test, against a balance cost in fractions of frames).
    """
    n = len(xy_m)
    if n == 0:
        return np.zeros(0, dtype=np.uint8)
    chunk, chunk_m, s_m = _chunks(xy_m, cfg.chunk_m)
    n_chunks = int(chunk.max()) + 1
    tree = cKDTree(xy_m)
    nbrs_revisit = tree.query_ball_point(xy_m, r=cfg.revisit_m)
    buffer_m = min(cfg.buffer_m, chunk_m / 4.0)
    nbrs_buffer = tree.query_ball_point(xy_m, r=buffer_m) if buffer_m > 0 else [[i] for i in range(n)]
    rng = np.random.default_rng(cfg.seed)
    best, best_cost = None, np.inf
    for _ in range(max(1, candidates)):
        chunk_split = np.zeros(n_chunks, dtype=np.uint8)
        for block, at in zip(range(0, n_chunks, 10), _block_positions(chunk, turn_id, n_chunks, rng), strict=True):
            size = min(10, n_chunks - block)
            pattern = np.full(10, TRAIN, dtype=np.uint8)
            pattern[at : at + 2] = (VAL, TEST)
            chunk_split[block : block + size] = pattern[:size]
        if n_chunks >= 3:  # short drives still get a val and a test chunk
            for want, pos in ((TEST, n_chunks - 1), (VAL, n_chunks - 2)):
                if want not in chunk_split:
                    chunk_split[pos] = want
        split = _split_for(chunk_split, chunk, xy_m, s_m, cfg.revisit_gap_m, nbrs_revisit, nbrs_buffer)
        used = split != BUFFER
        frac = np.array([np.mean(split[used] == k) for k in (TRAIN, VAL, TEST)]) if used.any() else np.ones(3)
        cost = float(np.abs(frac - (0.8, 0.1, 0.1)).sum()) + float(np.mean(~used))
        if turn_id is not None and (turn_id >= 0).any():  # among balanced placements, more test turns
            in_test = len(np.unique(turn_id[(split == TEST) & (turn_id >= 0)]))
            cost -= 0.1 * in_test / len(np.unique(turn_id[turn_id >= 0]))
        if cost < best_cost:
            best, best_cost = split, cost
    assert best is not None
    return best
