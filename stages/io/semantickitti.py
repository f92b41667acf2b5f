"""SemanticKITTI's on-disk layout: paths, and readers/writers for each file format.

Byte-exact formats (the dataset's own documentation, semantic-kitti-api):

* ``sequences/NN/velodyne/NNNNNN.bin``: float32 x, y, z, remission per point, velodyne frame
  (the KITTI-360 scan format: :func:`stages.io.kitti360.read_velodyne_bin`);
* ``sequences/NN/labels/NNNNNN.label``: one little-endian uint32 per point of the scan of the
  same name, the semantic id in the low 16 bits and the instance id in the high 16;
* ``sequences/NN/calib.txt``: lines ``P0:`` .. ``P3:`` and ``Tr:``, 12 numbers each (3 x 4,
  row-major); ``Tr`` maps velodyne to left-camera coordinates;
* ``sequences/NN/poses.txt``: one line per scan, 12 numbers (3 x 4, row-major), no frame id:
  the left camera's pose relative to the first frame's camera. The velodyne's pose is
  ``inv(Tr) . P_i . Tr``; the line count must equal the scan count.

Every reader raises :class:`~stages.core.errors.InputError` naming the file on malformed input.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.io.kitti360 import read_velodyne_bin, write_velodyne_bin

#: The sequences whose scans have labels (11-21 are the benchmark's hidden test set).
SEMANTICKITTI_LABELLED: tuple[int, ...] = tuple(range(11))
#: The sequence the dataset's own split keeps for validation (and occplan scores on).
SEMANTICKITTI_VALIDATION = 8

#: The calibration lines ``calib.txt`` must hold.
CALIB_KEYS: tuple[str, ...] = ("P0", "P1", "P2", "P3", "Tr")

__all__ = ["read_velodyne_bin", "write_velodyne_bin"]


@dataclass(frozen=True)
class SequencePaths:
    """Where each file of one SemanticKITTI sequence lives below ``root``."""

    root: Path
    seq: int

    @property
    def folder(self) -> Path:
        return Path(self.root) / "sequences" / f"{self.seq:02d}"

    @property
    def velodyne_dir(self) -> Path:
        return self.folder / "velodyne"

    @property
    def labels_dir(self) -> Path:
        return self.folder / "labels"

    @property
    def calib(self) -> Path:
        return self.folder / "calib.txt"

    @property
    def poses(self) -> Path:
        return self.folder / "poses.txt"

    def scan(self, frame: int) -> Path:
        return self.velodyne_dir / f"{frame:06d}.bin"

    def label(self, frame: int) -> Path:
        return self.labels_dir / f"{frame:06d}.label"


def _lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except UnicodeDecodeError:
        raise InputError(path, "is not a text file") from None
    return text.splitlines()


def _twelve(path: Path, tokens: list[str], lineno: int) -> np.ndarray:
    """(4, 4) float64 from 12 numbers (3 x 4, row-major) of line ``lineno``."""
    if len(tokens) != 12:
        raise InputError(path, f"line {lineno} has {len(tokens)} numbers, not 12 (a 3 x 4 matrix, row-major)")
    try:
        values = np.array([float(t) for t in tokens], np.float64)
    except ValueError:
        raise InputError(path, f"line {lineno} holds something that is not a number") from None
    if not np.all(np.isfinite(values)):
        raise InputError(path, f"line {lineno} holds NaN or infinite values")
    m = np.eye(4)
    m[:3, :4] = values.reshape(3, 4)
    return m


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """``calib.txt``: each of :data:`CALIB_KEYS` as a (4, 4) float64 (the 3 x 4 padded);
    ``Tr`` (velodyne -> left camera) must be a rigid transform."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(_lines(path), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise InputError(path, f"line {lineno} is not 'KEY: 12 numbers'")
        out[key.strip()] = _twelve(path, rest.split(), lineno)
    missing = [k for k in CALIB_KEYS if k not in out]
    if missing:
        raise InputError(path, f"has no {', '.join(repr(k + ':') for k in missing)} line")
    r = out["Tr"][:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or abs(np.linalg.det(r) - 1.0) > 1e-4:
        raise InputError(path, "has a Tr: whose rotation is not a rotation (velodyne -> camera must be rigid)")
    return out


def read_poses(path: str | Path, n_scans: int | None = None) -> np.ndarray:
    """``poses.txt``: (N, 4, 4) float64 left-camera poses, one per scan; with ``n_scans`` the
    line count must be the sequence's scan count (the file names no frame)."""
    path = Path(path)
    rows = [(k, line.split()) for k, line in enumerate(_lines(path), 1) if line.strip()]
    poses = np.stack([_twelve(path, tokens, k) for k, tokens in rows]) if rows else np.zeros((0, 4, 4))
    if n_scans is not None and len(poses) != n_scans:
        raise InputError(path, f"has {len(poses)} poses, the sequence has {n_scans} scans (one pose line per scan)")
    return poses


def velodyne_poses(camera_poses: np.ndarray, velo_to_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) the velodyne's pose in the first camera frame: ``inv(Tr) . P_i . Tr``."""
    return np.linalg.inv(velo_to_cam) @ camera_poses @ velo_to_cam


def read_labels(path: str | Path, n_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A ``.label`` file: (N,) uint16 semantic ids and (N,) uint16 instance ids; with
    ``n_points`` (its scan's point count) the counts must agree."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    if len(raw) % 4:
        raise InputError(path, f"has {len(raw)} bytes, not a multiple of 4 (one uint32 per point)")
    packed = np.frombuffer(raw, dtype="<u4")
    if n_points is not None and len(packed) != n_points:
        raise InputError(path, f"labels {len(packed)} points, its scan has {n_points}")
    return (packed & 0xFFFF).astype(np.uint16), (packed >> 16).astype(np.uint16)


def write_labels(path: str | Path, semantic: np.ndarray, instance: np.ndarray | None = None) -> None:
    """Write a ``.label`` file (the inverse of :func:`read_labels`)."""
    sem = np.asarray(semantic, np.uint32)
    inst = np.zeros_like(sem) if instance is None else np.asarray(instance, np.uint32)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_bytes(((inst << 16) | (sem & 0xFFFF)).astype("<u4").tobytes())


def _format_3x4(m: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in np.asarray(m, np.float64)[:3, :4].ravel())


def write_calib(path: str | Path, velo_to_cam: np.ndarray, projections: dict[str, np.ndarray] | None = None) -> None:
    """Write ``calib.txt``: ``P0:`` .. ``P3:`` (identity-like projections unless given) and ``Tr:``."""
    lines = []
    for k in ("P0", "P1", "P2", "P3"):
        p = np.eye(4) if projections is None or k not in projections else projections[k]
        lines.append(f"{k}: {_format_3x4(p)}")
    lines.append(f"Tr: {_format_3x4(velo_to_cam)}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")


def write_poses(path: str | Path, camera_poses: np.ndarray) -> None:
    """Write ``poses.txt``: one line of 12 numbers per pose."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("".join(_format_3x4(p) + "\n" for p in camera_poses), encoding="ascii")


def scan_frames(paths: SequencePaths) -> np.ndarray:
    """(N,) int64 frame numbers of the sequence's scans, in order (``NNNNNN.bin``); they must
    run 0, 1, ..., N - 1, as poses.txt numbers them by its lines."""
    folder = paths.velodyne_dir
    if not folder.is_dir():
        raise InputError(folder, "no such folder (a SemanticKITTI sequence has velodyne/NNNNNN.bin scans)")
    names = sorted(p.name for p in folder.glob("*.bin"))
    try:
        frames = np.array([int(n[:-4]) for n in names], np.int64)
    except ValueError:
        raise InputError(folder, "holds a .bin whose name is not a frame number (NNNNNN.bin)") from None
    if len(frames) and not np.array_equal(frames, np.arange(len(frames))):
        gap = int(np.argmax(frames != np.arange(len(frames))))
        raise InputError(folder, f"has no scan {gap:06d}.bin: scans must run 000000 .. {len(frames) - 1:06d}")
    return frames
