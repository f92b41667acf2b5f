"""Property-based fuzzing of everything that reads outside data or computes on it.

Each reader either returns well-formed values or raises the documented InputError (one line
naming the file); nothing hangs (hypothesis deadlines) and nothing returns garbage silently.
"""

from __future__ import annotations

import math
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stages.core.errors import InputError
from stages.io import kitti360 as K
from stages.metrics.paths import average_angle_difference, discrete_frechet, path_length, resample_xy
from stages.planning.skeleton import END, JUNCTION, SkeletonConfig, fill_small_holes, skeleton_graph

FUZZ = settings(max_examples=60, deadline=2000, suppress_health_check=[HealthCheck.too_slow])

#: One folder for every example's file, removed when the run ends (hypothesis calls a test
#: hundreds of times, and a function-scoped tmp_path is not renewed between its examples).
_FUZZ_DIR = tempfile.TemporaryDirectory(prefix="occplan-fuzz-")


def _write(data: bytes | str, name: str) -> Path:
    d = Path(tempfile.mkdtemp(dir=_FUZZ_DIR.name))
    p = d / name
    if isinstance(data, str):
        p.write_text(data, encoding="latin-1")
    else:
        p.write_bytes(data)
    return p


# ------------------------------------------------------------------ KITTI-360 readers

PLY_TYPES = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8", "int16",
             "uint16", "int32", "uint32", "float32", "float64", "list", "vec3"]  # fmt: skip


@st.composite
def ply_files(draw: st.DrawFn) -> bytes:
    fmt = draw(st.sampled_from(["binary_little_endian", "binary_big_endian", "ascii", "binary_middle_endian"]))
    names = draw(st.lists(st.sampled_from(["x", "y", "z", "semantic", "instance", "visible", "confidence", "q"]),
                          max_size=9))  # fmt: skip
    props = [f"property {draw(st.sampled_from(PLY_TYPES))} {n}" for n in names]
    count = draw(st.one_of(st.integers(-3, 50), st.just(10**12), st.text("0123456789x-", max_size=4)))
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {count}", *props]
    if draw(st.booleans()):
        lines.insert(draw(st.integers(1, len(lines))), "comment made by a fuzzer")
    body = draw(st.binary(max_size=2000))
    end = draw(st.sampled_from(["end_header\n", "end_header\r\n", "end_header", ""]))
    return ("\n".join(lines) + "\n" + end).encode() + body


@FUZZ
@given(ply_files())
def test_ply_reader_returns_finite_fields_or_a_clear_error(raw):
    path = _write(raw, "0000000001_0000000100.ply")
    try:
        out = K.read_ply(path)
    except InputError as err:
        assert str(err).startswith(str(path)) and "\n" not in str(err)
        return
    n = {len(v) for v in out.values()}
    assert len(n) == 1 and set(out) == set(K.REQUIRED_STATIC_FIELDS)
    for v in out.values():
        assert v.dtype.kind != "f" or np.all(np.isfinite(v))


@FUZZ
@given(st.binary(max_size=4096))
def test_ply_reader_on_random_bytes(raw):
    path = _write(raw, "w.ply")
    with pytest.raises(InputError):
        K.read_ply(path)


@FUZZ
@given(st.one_of(st.binary(max_size=1024), st.lists(st.floats(width=32, allow_subnormal=False), max_size=64).map(
    lambda v: struct.pack(f"<{len(v)}f", *v))))  # fmt: skip
def test_bin_reader_returns_finite_points_or_a_clear_error(raw):
    path = _write(raw, "0000000001.bin")
    try:
        pts = K.read_velodyne_bin(path)
    except InputError as err:
        assert str(err).startswith(str(path))
        return
    assert pts.ndim == 2 and pts.shape[1] == 4 and pts.dtype == np.float32 and np.all(np.isfinite(pts))


number = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False).map(repr), st.integers(-5, 10**6).map(str),
                   st.sampled_from(["nan", "inf", "-", "1e400", "0x10", "1_0", "abc", ""]))  # fmt: skip


@st.composite
def pose_texts(draw: st.DrawFn) -> str:
    lines = []
    for _ in range(draw(st.integers(0, 6))):
        if draw(st.booleans()):  # a well-formed line: frame id + a rotation and a translation
            a = draw(st.floats(-np.pi, np.pi, allow_subnormal=False))
            c, s = np.cos(a), np.sin(a)
            m = [c, -s, 0, draw(st.floats(-1e4, 1e4, allow_subnormal=False)), s, c, 0, 0.0, 0, 0, 1, 0.0]
            lines.append(" ".join([str(draw(st.integers(0, 50)))] + [f"{v:.9e}" for v in m]))
        else:
            lines.append(" ".join(draw(st.lists(number, max_size=14))))
    return "\n".join(lines)


@FUZZ
@given(pose_texts())
def test_poses_reader_returns_rigid_increasing_poses_or_a_clear_error(text):
    path = _write(text, "poses.txt")
    try:
        frames, t = K.read_poses(path)
    except InputError as err:
        assert str(err).startswith(str(path)) and "\n" not in str(err)
        return
    assert len(frames) == len(t) > 0 and np.all(np.diff(frames) > 0) and np.all(np.isfinite(t))
    r = t[:, :3, :3]
    assert np.allclose(np.einsum("kji,kjl->kil", r, r), np.eye(3), atol=K.ROTATION_TOLERANCE)


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["image_00", "image_01", "", "image_00 extra"]), st.lists(number, max_size=13),
                          st.sampled_from([":", ""])), max_size=4))  # fmt: skip
def test_calibration_readers_return_rigid_transforms_or_a_clear_error(rows):
    text = "\n".join(f"{name}{sep} {' '.join(vals)}" for name, vals, sep in rows)
    for reader, name in ((K.read_calib_cam_to_pose, "calib_cam_to_pose.txt"),
                         (K.read_calib_cam_to_velo, "calib_cam_to_velo.txt")):  # fmt: skip
        path = _write(text if name.endswith("pose.txt") else " ".join(v for _, vals, _ in rows for v in vals), name)
        try:
            out = reader(path)
        except InputError as err:
            assert str(err).startswith(str(path))
            continue
        for t in out.values() if isinstance(out, dict) else [out]:
            assert t.shape == (4, 4) and np.all(np.isfinite(t))


# ------------------------------------------------------------------ artifact readers


def _chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(offset, size) of every stored chunk of the per-frame image datasets."""
    import h5py

    spans = []
    with h5py.File(path, "r") as f:
        for name in ("lidar", "gt"):
            ds = f[name]
            for i in range(ds.id.get_num_chunks()):
                info = ds.id.get_chunk_info(i)
                spans.append((int(info.byte_offset), int(info.size)))
    return spans


@settings(max_examples=40, deadline=5000, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_damaged_frames_files_fail_with_one_line(tiny_frames, data):
    """Truncation anywhere, and damage anywhere inside the image data (a bad disk block in the
    bulk of the file). Damage inside HDF5's own metadata is not fuzzed here: libhdf5 itself can
    loop forever on some corrupted attribute heaps (found by this test; see docs/reliability.md)."""
    from stages.io.frames import open_frames
    from stages.io.schemas import SCHEMA_DATASETS

    raw = bytearray(tiny_frames.read_bytes())
    how = data.draw(st.sampled_from(["truncate", "flip", "zero-run"]))
    if how == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        offset, size = data.draw(st.sampled_from(_chunk_spans(tiny_frames)))
        at = offset + data.draw(st.integers(0, size - 1))
        if how == "flip":
            raw[at] ^= data.draw(st.integers(1, 255))
        else:
            raw[at : at + 512] = bytes(len(raw[at : at + 512]))
    path = _write(bytes(raw), "frames.h5")
    try:
        with open_frames(path) as f:
            for d in SCHEMA_DATASETS["occplan.frames"]:
                f[d.name][...]
            pose = f["pose"][...]
    except InputError as err:
        assert str(err).startswith(str(path)) and "\n" not in str(err)
        return
    # Read without complaint: only possible for truncation past the end of the data.
    assert how == "truncate" and np.all(np.isfinite(pose))


# ------------------------------------------------------------------ planning and metrics


@settings(max_examples=50, deadline=3000)
@given(
    seed=st.integers(0, 100_000),
    density=st.floats(0.0, 1.0, allow_subnormal=False),
    m_per_px=st.sampled_from([0.2, 0.4, 0.8]),
)
def test_skeleton_graph_is_well_formed_on_any_mask(seed, density, m_per_px):
    rng = np.random.default_rng(seed)
    coarse = rng.random((12, 12)) < density
    road = np.kron(coarse, np.ones((8, 8), bool))  # blobs and corridors, not salt and pepper
    g = skeleton_graph(road, m_per_px=m_per_px)
    assert g.skeleton.shape == road.shape and g.skeleton.dtype == bool
    # The skeleton lies on the road, or on holes no car could drive around (the loop rule fills them).
    filled = fill_small_holes(road, m_per_px=m_per_px, max_hole_m2=math.pi * SkeletonConfig().loop_radius_m ** 2)
    assert not np.any(g.skeleton & ~filled)
    k = len(g.waypoints)
    assert g.waypoints.shape == (k, 2) and np.all(np.isfinite(g.waypoints))
    assert set(np.unique(g.kinds)) <= {END, JUNCTION}
    if len(g.edges):
        ab = g.edges[:, :2].astype(int)
        assert ab.min() >= 0 and ab.max() < k and np.all(g.edges[:, 2] >= 0)
    # The branch count is its definition over the graph returned: sum of (degree - 1) over the
    # junction waypoints with at least three edges (a straight road 0, a T 2, a crossing 3).
    deg = np.bincount(g.edges[:, :2].astype(int).ravel(), minlength=k) if len(g.edges) else np.zeros(k, int)
    junction = deg[g.kinds == JUNCTION]
    assert g.branch_count == int(np.sum(junction[junction >= 3] - 1))


paths = st.lists(st.tuples(*(st.floats(-v, v, allow_subnormal=False) for v in (300, 300, 10))), min_size=1, max_size=40)


@FUZZ
@given(paths, paths)
def test_path_metrics_are_finite_and_in_range(p, q):
    p, q = np.array(p), np.array(q)
    f = discrete_frechet(p[:, :2], q[:, :2])
    assert np.isfinite(f) and f >= 0
    assert f == pytest.approx(discrete_frechet(q[:, :2], p[:, :2]))
    ends = max(np.hypot(*(p[0, :2] - q[0, :2])), np.hypot(*(p[-1, :2] - q[-1, :2])))
    assert f >= ends - 1e-9  # both walks start together and end together
    aad = average_angle_difference(p, q)
    assert 0.0 <= aad <= 180.0
    length = path_length(p)
    assert np.isfinite(length) and length >= 0
    r = resample_xy(p, 1.0)
    assert len(r) >= 1 and np.all(np.isfinite(r))
    assert np.allclose(r[0], p[0, :2]) and np.allclose(r[-1], p[-1, :2])
