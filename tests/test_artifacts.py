import json
import multiprocessing as mp
import os
import time

import h5py
import numpy as np
import pytest

from stages.core.errors import InputError
from stages.core.geometry import BevGeometry
from stages.io import artifacts as A
from tests.sealing import edited, reseal


def _write(path, value=1, force=False):
    with A.create_artifact(
        path, "occplan.frames", stage="test", params={"v": value}, geometry=BevGeometry(), force=force
    ) as f:
        f.create_dataset("x", data=np.arange(3) * value)


def test_root_attributes(tmp_path):
    p = tmp_path / "a.h5"
    _write(p)
    with h5py.File(p) as f:
        for key in (
            "schema",
            "schema_version",
            "occplan_version",
            "stage",
            "created_utc",
            "params",
            "inputs",
            "m_per_px",
            "size_px",
            "ego_px",
            "orientation",
        ):
            assert key in f.attrs, key
        assert json.loads(f.attrs["params"]) == {"v": 1}
        assert f.attrs["orientation"] == "heading-up"


def test_crash_leaves_no_target_and_keeps_old(tmp_path):
    p = tmp_path / "a.h5"
    _write(p, 1)
    with pytest.raises(RuntimeError):
        with A.create_artifact(p, "occplan.frames", stage="t", params={}, force=True) as f:
            f.create_dataset("x", data=np.zeros(5))
            raise RuntimeError("boom")
    assert not (tmp_path / "a.h5.partial").exists()
    with A.open_artifact(p, "occplan.frames") as f:
        assert list(f["x"][...]) == [0, 1, 2]


def test_existing_target_is_refused_without_force(tmp_path):
    p = tmp_path / "a.h5"
    _write(p)
    with pytest.raises(InputError, match="already exists"):
        _write(p, 2)
    _write(p, 2, force=True)
    with A.open_artifact(p, "occplan.frames") as f:
        assert list(f["x"][...]) == [0, 2, 4]


def test_schema_and_version_checks(tmp_path):
    p = tmp_path / "a.h5"
    _write(p)
    with pytest.raises(InputError, match="schema 'occplan.frames', expected 'occplan.model'"):
        A.open_artifact(p, "occplan.model")
    with h5py.File(p, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(InputError, match="damaged"):  # any edit breaks the seal ...
        A.open_artifact(p, "occplan.frames")
    reseal(p)
    with pytest.raises(InputError, match="version 99"):  # ... and behind it the version is checked
        A.open_artifact(p, "occplan.frames")


def test_dataset_checks(tmp_path):
    p = tmp_path / "a.h5"
    _write(p)
    with pytest.raises(InputError, match="no dataset 'y'"):
        A.open_artifact(p, "occplan.frames", datasets={"y": (np.uint8, 1)})
    with pytest.raises(InputError, match="dtype"):
        A.open_artifact(p, "occplan.frames", datasets={"x": (np.uint8, 1)})
    with pytest.raises(InputError, match="dimensions"):
        A.open_artifact(p, "occplan.frames", datasets={"x": (np.int64, 2)})


def test_not_hdf5_and_truncated(tmp_path):
    p = tmp_path / "a.h5"
    p.write_bytes(b"hello")
    with pytest.raises(InputError, match="not a sealed occplan artifact"):
        A.open_artifact(p, "occplan.frames")
    q = tmp_path / "b.h5"
    _write(q)
    data = q.read_bytes()
    q.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError):
        A.open_artifact(q, "occplan.frames")
    with pytest.raises(InputError, match="no such file"):
        A.open_artifact(tmp_path / "missing.h5", "occplan.frames")


def test_incomplete_file_is_refused(tmp_path):
    p = tmp_path / "a.h5"
    _write(p)
    with edited(p) as f:
        del f.attrs["complete"]
    with pytest.raises(InputError, match="incomplete"):
        A.open_artifact(p, "occplan.frames")


def test_ragged_round_trip(tmp_path):
    p = tmp_path / "r.h5"
    arrays = [np.random.rand(k, 3) for k in (0, 4, 1, 7)]
    with A.create_artifact(p, "occplan.frames", stage="t", params={}) as f:
        A.write_ragged(f, "paths", arrays)
        A.write_ragged(f, "empty", [])
    with A.open_artifact(p, "occplan.frames") as f:
        back = A.read_ragged(f, "paths")
        assert len(back) == 4 and all(np.array_equal(a, b) for a, b in zip(arrays, back, strict=True))
        assert A.read_ragged(f, "empty") == []


def test_frame_datasets_are_chunked_per_frame_and_compressed(tmp_path):
    p = tmp_path / "c.h5"
    with A.create_artifact(p, "occplan.frames", stage="t", params={}) as f:
        ds = A.create_frame_dataset(f, "img", 5, (16, 16), np.uint8)
        assert ds.chunks == (1, 16, 16) and ds.compression == "gzip"


def _hold(path, ready, release):
    with A.create_artifact(path, "occplan.frames", stage="t", params={}):
        ready.set()
        release.wait(10)


def test_second_writer_is_refused(tmp_path):
    p = tmp_path / "busy.h5"
    ctx = mp.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_hold, args=(p, ready, release))
    proc.start()
    try:
        assert ready.wait(30)
        with pytest.raises(A.ArtifactBusyError, match="another occplan process"):
            _write(p)
    finally:
        release.set()
        proc.join(30)
    assert p.exists()
    time.sleep(0.01)
    assert not os.path.exists(str(p) + ".lock")


def test_row_selections_read_by_runs_equal_h5py_reads(tiny_frames):
    """Increasing row selections are read as slices of consecutive rows (h5py reads them point by
    point, 10-15x slower); every other selection is h5py's own, errors included."""
    import h5py
    import numpy as np
    import pytest

    from stages.io.artifacts import _contiguous_runs
    from stages.io.frames import open_frames

    with open_frames(tiny_frames) as f, h5py.File(tiny_frames) as raw:
        n = len(raw["gt"])
        picks = [np.array([0, 1, 2, 5, 6, n - 1]), [1, 3, 4], np.arange(2, n, 3), np.array([4, 7], np.uint16)]
        for rows in picks:
            assert np.array_equal(f["gt"][rows], raw["gt"][rows]), rows
        assert _contiguous_runs(np.array([0, 1, 2, 5, 6, 9]), 10) == [(0, 3), (5, 7), (9, 10)]
        for rows in (np.array([3, 2]), np.array([2, 2]), np.array([0, n]), np.array([1]), [1.0, 2.0]):
            assert _contiguous_runs(rows, n) is None  # left to h5py
        with pytest.raises(InputError):
            f["gt"][np.array([3, 2])]  # h5py refuses decreasing indices (its TypeError, turned as before)
