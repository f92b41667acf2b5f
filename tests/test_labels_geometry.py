import math

import numpy as np
import pytest

from stages.core import labels as L
from stages.core.geometry import BevGeometry, ego_from_sensor, invert_rigid


def test_palette_matches_kitti360_for_key_classes():
    assert tuple(L.PALETTE[7]) == (128, 64, 128)
    assert tuple(L.PALETTE[8]) == (244, 35, 232)
    assert tuple(L.PALETTE[26]) == (0, 0, 142)
    assert tuple(L.PALETTE[0]) == (0, 0, 0)


def test_compact_round_trip_keeps_first_id_of_each_class():
    ids = np.array([0, 7, 8, 9, 6, 22, 11, 34, 26, 27, 21, 23], dtype=np.uint8)
    compact = L.to_compact(ids)
    assert compact[0] == 0 and compact[1] == 1
    assert compact[4] == compact[5]  # ground and terrain share a class
    assert compact[10] == 0 and compact[11] == 0  # vegetation and sky are unknown to a model
    back = L.from_compact(compact)
    assert back[1] == 7 and back[6] == 11 and back[7] == 11


def test_every_compact_class_has_distinct_ids():
    seen: set[int] = set()
    for _, ids in L.COMPACT_CLASSES:
        assert not seen & set(ids)
        seen |= set(ids)


def test_ego_forward_is_up_and_left_is_left():
    g = BevGeometry(size_px=256, m_per_px=0.4)
    assert g.ego_px == (128.0, 128.0)
    ahead = g.ego_to_px(np.array([10.0, 0.0]))
    assert ahead[0] == pytest.approx(128.0) and ahead[1] == pytest.approx(128.0 - 25.0)
    left = g.ego_to_px(np.array([0.0, 4.0]))
    assert left[0] == pytest.approx(118.0) and left[1] == pytest.approx(128.0)


@pytest.mark.parametrize("xy", [(0.0, 0.0), (12.3, -7.7), (-50.0, 50.0)])
def test_px_round_trip(xy):
    g = BevGeometry(size_px=200, m_per_px=0.25)
    assert np.allclose(g.px_to_ego(g.ego_to_px(np.array(xy))), xy)


def test_geometry_rejects_nonsense():
    with pytest.raises(ValueError):
        BevGeometry(size_px=2)
    with pytest.raises(ValueError):
        BevGeometry(m_per_px=0.0)


def test_ego_from_sensor_drops_roll_and_pitch():
    c, s = math.cos(0.3), math.sin(0.3)
    t = np.eye(4)
    t[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, math.cos(0.1), -math.sin(0.1)], [0, math.sin(0.1), math.cos(0.1)]]
    )
    t[:3, 3] = (5, 6, 1.7)
    e = ego_from_sensor(t)
    assert np.allclose(e[:3, 3], (5, 6, 1.7))
    assert np.allclose(e[2, :3], (0, 0, 1))
    assert math.atan2(e[1, 0], e[0, 0]) == pytest.approx(0.3)
    assert np.allclose(invert_rigid(e) @ e, np.eye(4))
