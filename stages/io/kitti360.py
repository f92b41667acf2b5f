"""KITTI-360's on-disk layout: paths, and readers/writers for each file format.

Byte-exact formats (../shared/DESIGN.md section 2):

* ``calibration/calib_cam_to_pose.txt``: lines ``image_0k: r11 r12 r13 t1 ... r33 t3``;
* ``calibration/calib_cam_to_velo.txt``: one line of 12 numbers (3x4, cam0 -> velodyne);
* ``data_poses/<drive>/poses.txt``: rows ``frame`` + 12 numbers (pose/IMU -> world),
  frames without a pose are absent;
* ``data_3d_raw/<drive>/velodyne_points/data/{frame:010d}.bin``: float32 N x 4
  (x, y, z, intensity), velodyne frame;
* ``data_3d_semantics/train/<drive>/static/{start:010d}_{end:010d}.ply``: binary
  little-endian PLY, world frame, 28 bytes a point.

Every reader raises :class:`~stages.core.errors.InputError` naming the file on malformed input.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.errors import InputError

#: Static-window PLY fields, in KITTI-360's order: (name, PLY type).
STATIC_PLY_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "float"),
    ("y", "float"),
    ("z", "float"),
    ("red", "uchar"),
    ("green", "uchar"),
    ("blue", "uchar"),
    ("semantic", "int"),
    ("instance", "int"),
    ("visible", "uchar"),
    ("confidence", "float"),
)
#: Fields render needs from a static window.
REQUIRED_STATIC_FIELDS: tuple[str, ...] = ("x", "y", "z", "semantic")

_PLY_TYPES: dict[str, str] = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def drive_name(seq: int) -> str:
    """KITTI-360's name of a sequence's drive, e.g. ``2013_05_28_drive_0000_sync``."""
    return f"2013_05_28_drive_{seq:04d}_sync"


@dataclass(frozen=True)
class SequencePaths:
    """Where each file of one KITTI-360 sequence lives below ``root``."""

    root: Path
    seq: int

    @property
    def drive(self) -> str:
        return drive_name(self.seq)

    @property
    def calib_cam_to_pose(self) -> Path:
        return self.root / "calibration" / "calib_cam_to_pose.txt"

    @property
    def calib_cam_to_velo(self) -> Path:
        return self.root / "calibration" / "calib_cam_to_velo.txt"

    @property
    def poses(self) -> Path:
        return self.root / "data_poses" / self.drive / "poses.txt"

    @property
    def velodyne_dir(self) -> Path:
        return self.root / "data_3d_raw" / self.drive / "velodyne_points" / "data"

    @property
    def static_dir(self) -> Path:
        return self.root / "data_3d_semantics" / "train" / self.drive / "static"

    def velodyne_bin(self, frame: int) -> Path:
        return self.velodyne_dir / f"{frame:010d}.bin"

    def required(self) -> list[Path]:
        """The paths a render needs, in the order a user should check them."""
        return [self.calib_cam_to_pose, self.calib_cam_to_velo, self.poses, self.velodyne_dir, self.static_dir]

    def missing(self) -> list[Path]:
        return [p for p in self.required() if not p.exists()]

    def fingerprint(self) -> str:
        """A cheap identity of the sequence's files: SHA-256 of the pose and calibration files,
        plus name, size and mtime of every scan and static window (stat only, no reading).
        Finished render ranges are reused only while it is unchanged."""
        h = hashlib.sha256()
        for p in (self.calib_cam_to_pose, self.calib_cam_to_velo, self.poses):
            h.update(p.read_bytes() if p.exists() else b"-")
        for d in (self.velodyne_dir, self.static_dir):
            if d.is_dir():
                for e in sorted(os.scandir(d), key=lambda e: e.name):
                    st = e.stat()
                    h.update(f"{e.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        return h.hexdigest()


# ---------------------------------------------------------------- matrices and text files


#: How far R^T R may be from I in a pose or calibration file (they are printed with ~7 digits).
ROTATION_TOLERANCE = 1e-3


def _rows_to_rigid(values: np.ndarray) -> np.ndarray:
    """(K, 12) row-major 3x4 -> (K, 4, 4) float64."""
    k = values.shape[0]
    out = np.zeros((k, 4, 4), dtype=np.float64)
    out[:, :3, :] = values.reshape(k, 3, 4)
    out[:, 3, 3] = 1.0
    return out


def _check_rotations(path: Path, t: np.ndarray, linenos: list[int]) -> None:
    """Refuse transforms whose 3x3 part is not a rotation (orthonormal, determinant +1)."""
    r = t[:, :3, :3]
    err = np.abs(np.einsum("kji,kjl->kil", r, r) - np.eye(3)).max(axis=(1, 2))
    bad = np.nonzero((err > ROTATION_TOLERANCE) | (np.linalg.det(r) < 0))[0]
    if len(bad):
        raise InputError(path, f"line {linenos[bad[0]]}: the 3x3 part is not a rotation matrix")


def _format_3x4(t: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in np.asarray(t, dtype=np.float64)[:3, :4].ravel())


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except UnicodeDecodeError:
        raise InputError(path, "is not an ASCII text file") from None


def _parse_floats(path: Path, tokens: list[str], lineno: int) -> np.ndarray:
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise InputError(path, f"line {lineno} holds something that is not a number") from None
    if not np.all(np.isfinite(values)):
        raise InputError(path, f"line {lineno} holds NaN or infinite values")
    return values


def read_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``poses.txt``.

    Returns
    -------
    frames
        (K,) int64 frame ids, strictly increasing.
    world_from_pose
        (K, 4, 4) float64.
    """
    path = Path(path)
    frames: list[int] = []
    rows: list[np.ndarray] = []
    linenos: list[int] = []
    for lineno, line in enumerate(_read_text(path).splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != 13:
            raise InputError(path, f"line {lineno} has {len(tokens)} numbers, expected 13 (frame + 3x4 matrix)")
        try:
            frame = int(tokens[0])
        except ValueError:
            raise InputError(path, f"line {lineno} does not start with an integer frame id") from None
        frames.append(frame)
        rows.append(_parse_floats(path, tokens[1:], lineno))
        linenos.append(lineno)
    if not frames:
        raise InputError(path, "holds no poses")
    f = np.asarray(frames, dtype=np.int64)
    if np.any(np.diff(f) <= 0):
        raise InputError(path, "frame ids are not strictly increasing")
    t = _rows_to_rigid(np.stack(rows))
    _check_rotations(path, t, linenos)
    return f, t


def write_poses(path: str | Path, frames: np.ndarray, world_from_pose: np.ndarray) -> None:
    """Write ``poses.txt`` rows ``frame r11 ... t3``."""
    lines = [f"{int(fr)} {_format_3x4(t)}" for fr, t in zip(frames, world_from_pose, strict=True)]
    _write_text_atomic(Path(path), "\n".join(lines) + "\n")


def read_calib_cam_to_velo(path: str | Path) -> np.ndarray:
    """Read ``calib_cam_to_velo.txt``: (4, 4) float64 velo_from_cam0."""
    path = Path(path)
    tokens = _read_text(path).split()
    if len(tokens) != 12:
        raise InputError(path, f"holds {len(tokens)} numbers, expected 12 (one 3x4 matrix)")
    t = _rows_to_rigid(_parse_floats(path, tokens, 1)[None])
    _check_rotations(path, t, [1])
    return t[0]


def read_calib_cam_to_pose(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``calib_cam_to_pose.txt``: camera name (``image_00`` ...) -> (4, 4) pose_from_cam."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(_read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        name, sep, rest = line.partition(":")
        tokens = rest.split()
        if not sep or len(tokens) != 12:
            raise InputError(path, f"line {lineno} is not 'image_0k: 12 numbers'")
        t = _rows_to_rigid(_parse_floats(path, tokens, lineno)[None])
        _check_rotations(path, t, [lineno])
        out[name.strip()] = t[0]
    if "image_00" not in out:
        raise InputError(path, "has no 'image_00' line (cam0 -> pose is needed)")
    return out


def write_calibration(root: str | Path, pose_from_cams: dict[str, np.ndarray], velo_from_cam0: np.ndarray) -> None:
    """Write both calibration files below ``root/calibration``."""
    calib = Path(root) / "calibration"
    calib.mkdir(parents=True, exist_ok=True)
    text = "".join(f"{name}: {_format_3x4(t)}\n" for name, t in pose_from_cams.items())
    _write_text_atomic(calib / "calib_cam_to_pose.txt", text)
    _write_text_atomic(calib / "calib_cam_to_velo.txt", _format_3x4(velo_from_cam0) + "\n")


def _write_text_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text, encoding="ascii")
    os.replace(tmp, path)


# ---------------------------------------------------------------- velodyne scans


def read_velodyne_bin(path: str | Path) -> np.ndarray:
    """Read one scan: (N, 4) float32 x, y, z (m, velodyne frame), intensity."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    if len(raw) % 16:
        raise InputError(path, f"has {len(raw)} bytes, not a multiple of 16 (float32 x, y, z, intensity per point)")
    pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4)
    if not np.all(np.isfinite(pts)):
        raise InputError(path, "holds NaN or infinite values (a damaged scan)")
    return pts


def write_velodyne_bin(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 4) points as little-endian float32."""
    np.ascontiguousarray(points, dtype="<f4").tofile(path)


_BIN_NAME = re.compile(r"^(\d{10})\.bin$")


def velodyne_frames(velodyne_dir: str | Path) -> np.ndarray:
    """Frame ids of the ``.bin`` scans in a directory, sorted (int64)."""
    d = Path(velodyne_dir)
    if not d.is_dir():
        raise InputError(d, "no such directory")
    ids = [int(m.group(1)) for name in os.listdir(d) if (m := _BIN_NAME.match(name))]
    return np.array(sorted(ids), dtype=np.int64)


# ---------------------------------------------------------------- static windows (PLY)


_WINDOW_NAME = re.compile(r"^(\d{10})_(\d{10})\.ply$")


@dataclass(frozen=True)
class StaticWindow:
    start: int
    end: int
    path: Path

    def covers(self, frame: int) -> bool:
        return self.start <= frame <= self.end


def list_static_windows(static_dir: str | Path) -> list[StaticWindow]:
    """The ``{start:010d}_{end:010d}.ply`` windows of a sequence, sorted by start frame."""
    d = Path(static_dir)
    if not d.is_dir():
        raise InputError(d, "no such directory")
    out = []
    for name in os.listdir(d):
        if m := _WINDOW_NAME.match(name):
            start, end = int(m.group(1)), int(m.group(2))
            if end < start:
                raise InputError(d / name, "window name has end frame before start frame")
            out.append(StaticWindow(start, end, d / name))
    if not out:
        raise InputError(d, "holds no static windows named {start:010d}_{end:010d}.ply")
    return sorted(out, key=lambda w: (w.start, w.end))


def _ply_header(path: Path, raw: bytes) -> tuple[str, int, list[tuple[str, str]], int]:
    """Parse a PLY header -> (format, vertex count, vertex properties, data offset)."""
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(path, "is not a PLY file (no 'ply' magic or no 'end_header')")
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise InputError(path, "PLY header is not terminated by a newline")
    try:
        header = raw[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InputError(path, "PLY header is not ASCII") from None
    fmt = ""
    n_vertex = -1
    props: list[tuple[str, str]] = []
    current = None
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            current = tok[1]
            if current == "vertex":
                try:
                    n_vertex = int(tok[2])
                except ValueError:
                    raise InputError(path, "PLY vertex count is not an integer") from None
        elif tok[0] == "property" and current == "vertex":
            if len(tok) != 3 or tok[1] == "list":
                raise InputError(path, f"PLY vertex property {' '.join(tok[1:])!r} is not a scalar")
            if tok[1] not in _PLY_TYPES:
                raise InputError(path, f"PLY property {tok[2]!r} has unknown type {tok[1]!r}")
            if any(name == tok[2] for name, _ in props):
                raise InputError(path, f"PLY vertex property {tok[2]!r} is declared twice")
            props.append((tok[2], tok[1]))
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise InputError(path, f"PLY format {fmt or '(none)'!r} is not supported; KITTI-360 uses binary_little_endian")
    if n_vertex < 0:
        raise InputError(path, "PLY header has no vertex element")
    return fmt, n_vertex, props, nl + 1


def read_ply(path: str | Path, fields: tuple[str, ...] = REQUIRED_STATIC_FIELDS) -> dict[str, np.ndarray]:
    """Read named vertex fields of a binary PLY file (any property order and scalar types).

    Returns
    -------
    ``field -> (N,)`` arrays in native byte order.

    Raises
    ------
    InputError
        not a binary PLY, a required field missing, or truncated data.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    fmt, n, props, offset = _ply_header(path, raw)
    names = [p[0] for p in props]
    missing = [f for f in fields if f not in names]
    if missing:
        raise InputError(path, f"PLY lacks required field(s) {', '.join(missing)} (has {', '.join(names) or 'none'})")
    endian = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(name, endian + _PLY_TYPES[t]) for name, t in props])
    need = n * dtype.itemsize
    if len(raw) - offset < need:
        raise InputError(
            path, f"PLY data is truncated: {len(raw) - offset} bytes for {n} points of {dtype.itemsize} bytes"
        )
    data = np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
    out = {f: data[f].astype(data[f].dtype.newbyteorder("="), copy=True) for f in fields}
    for f, values in out.items():
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            raise InputError(path, f"PLY field {f!r} holds NaN or infinite values")
    return out


def write_static_ply(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a KITTI-360 static window: every field of :data:`STATIC_PLY_FIELDS`, in order."""
    path = Path(path)
    n = len(arrays["x"])
    dtype = np.dtype([(name, "<" + _PLY_TYPES[t]) for name, t in STATIC_PLY_FIELDS])
    rec = np.empty(n, dtype=dtype)
    for name, _ in STATIC_PLY_FIELDS:
        rec[name] = arrays[name]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {t} {name}" for name, t in STATIC_PLY_FIELDS]
    header.append("end_header")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())
    os.replace(tmp, path)


# ---------------------------------------------------------------- the chain


def world_from_velodyne(
    world_from_pose: np.ndarray, pose_from_cam0: np.ndarray, velo_from_cam0: np.ndarray
) -> np.ndarray:
    """``T_world_velo = T_world_pose @ T_pose_cam0 @ inv(T_velo_cam0)`` for (..., 4, 4) poses."""
    return world_from_pose @ pose_from_cam0 @ np.linalg.inv(velo_from_cam0)
