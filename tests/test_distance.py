"""The OpenCV distance transform against scipy's: the same float64 numbers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, distance_transform_edt

from stages.core.distance import MAX_SIDE_PX, euclidean_distance_px, nearest_within


def _masks() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    out = [rng.random((h, w)) < p for h, w, p in [(64, 64, 0.5), (97, 131, 0.95), (256, 256, 0.995), (384, 384, 0.999)]]
    roads = np.zeros((384, 384), bool)  # a cross of roads, as the planner sees them, padded by its edge
    roads[150:200, :] = True
    roads[:, 170:230] = True
    out.append(roads)
    out.append(binary_dilation(rng.random((300, 300)) < 0.002, iterations=9))  # discs
    lone = np.ones((MAX_SIDE_PX, MAX_SIDE_PX), bool)
    lone[0, 0] = False  # the largest distance the fast path handles: the far corner's diagonal
    out.append(lone)
    out.append(np.zeros((10, 12), bool))
    return out


@pytest.mark.parametrize("i", range(8))
def test_matches_scipy_bit_for_bit(i: int) -> None:
    mask = _masks()[i]
    got = euclidean_distance_px(mask)
    want = distance_transform_edt(mask)
    assert got.dtype == np.float64 and got.shape == mask.shape
    assert np.array_equal(got, want)
    # A threshold between two neighbouring roots decides every pixel as scipy's does.
    for margin in (1.0, 2.25, 3.5, 6.0):
        assert np.array_equal(got >= margin, want >= margin)


def test_no_background_is_scipys_answer() -> None:
    """No False pixel: OpenCV gives 2**64 everywhere; the function returns scipy's finite answer."""
    mask = np.ones((6, 7), bool)
    assert np.array_equal(euclidean_distance_px(mask), distance_transform_edt(mask))


def test_larger_than_the_fast_path_still_exact() -> None:
    mask = np.ones((MAX_SIDE_PX + 1, 8), bool)
    mask[0, 0] = False
    assert np.array_equal(euclidean_distance_px(mask), distance_transform_edt(mask))


def _tie_heavy_masks() -> list[np.ndarray]:
    """Masks whose pixels are often equally near two True pixels: lattices, boxes, discs, noise."""
    rng = np.random.default_rng(3)
    out = []
    for k in range(24):
        h, w = int(rng.integers(30, 120)), int(rng.integers(30, 120))
        if k % 4 == 0:
            m = rng.random((h, w)) < 0.01
        elif k % 4 == 1:
            m = binary_dilation(rng.random((h, w)) < 0.004, iterations=int(rng.integers(1, 6)))
        elif k % 4 == 2:
            m = np.zeros((h, w), bool)
            for _ in range(4):
                r, c = rng.integers(0, (h, w))
                m[r : r + int(rng.integers(2, 20)), c : c + int(rng.integers(2, 20))] = True
        else:
            m = np.zeros((h, w), bool)
            m[::6, ::4] = True
            m &= rng.random((h, w)) < 0.6
        out.append(m)
    return out


@pytest.mark.parametrize("within_px", [3.3, 7.5, 15.0])
def test_nearest_within_is_the_whole_images_feature_transform(within_px: float) -> None:
    rng = np.random.default_rng(int(within_px * 10))
    for mask in _tie_heavy_masks():
        dist, (fr, fc) = distance_transform_edt(~mask, return_indices=True)
        rows, cols = rng.integers(0, mask.shape[0], 80), rng.integers(0, mask.shape[1], 80)
        d, nr, nc = nearest_within(mask, rows, cols, within_px)
        hit = dist[rows, cols] <= within_px
        assert np.array_equal(np.isfinite(d), hit)
        assert np.array_equal(d[hit], dist[rows, cols][hit])
        assert np.array_equal(nr[hit], fr[rows, cols][hit]) and np.array_equal(nc[hit], fc[rows, cols][hit])
        assert (nr[~hit] == -1).all() and (nc[~hit] == -1).all()


def test_nearest_within_empty_mask() -> None:
    d, nr, nc = nearest_within(np.zeros((20, 20), bool), np.array([3, 10]), np.array([4, 19]), 5.0)
    assert np.isinf(d).all() and (nr == -1).all() and (nc == -1).all()
