"""The HDF5 artifact contract (docs/artifacts.md). Nothing else in occplan opens HDF5 files.

Every artifact carries the root attributes ``schema``, ``schema_version``,
``occplan_version``, ``stage``, ``created_utc``, ``params`` (JSON), ``inputs`` (JSON list of
``{"path", "sha256"}``) and the BEV geometry (``m_per_px``, ``size_px``, ``ego_px``,
``orientation``).

Writers go through :func:`create_artifact`: the file is written to ``<target>.partial`` and
moved onto the target with :func:`os.replace` only when the ``with`` block ends without error,
so a crash or Ctrl-C never leaves a half-written file at the target and never harms an
existing one. A second process writing the same target is refused.

Every file occplan writes is *sealed*: its first :data:`SEAL_BYTES` bytes (which HDF5 skips
as a user block) hold the SHA-256 of the HDF5 image that follows (:func:`seal_header`).
Readers go through :func:`open_artifact`, which verifies the seal before HDF5 parses a single
byte (:func:`verify_seal`), so a damaged file is one sentence naming it, never a traceback
or a hang inside libhdf5; then it checks schema, version and the presence, dtype and shape
of datasets.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from stages import __version__
from stages.core.errors import InputError, OutputError, first_line, is_no_room
from stages.core.geometry import BevGeometry
from stages.io.file_set import ArtifactBusyError, recover_files, target_lock  # noqa: F401 (re-exported)

#: Current version of each schema. Bump on any incompatible change and say why in docs.
SCHEMA_VERSIONS: dict[str, int] = {
    "occplan.frames": 2,  # 2: difficulty 2 = neither; goal_turn_deg, route_s_m; sealed
    "occplan.maps": 2,  # 2: sealed
    "occplan.skeleton": 3,  # 2: goal_turn_deg, route_s_m in the frame metadata; sealed; 3: arms
    "occplan.plans": 3,  # 2, 3: as skeleton
    "occplan.scores": 2,  # 2: the metric registry's columns, intervals
    "occplan.model": 2,  # 2: sealed
    "occplan.drive": 2,  # 2: box compliance and the plan's end to the route (safe commitment)
    "occplan.calibration": 1,
    "occplan.reliability": 1,
    "occplan.sim": 3,  # 3: the nuPlan-style and CARLA scores, comfort, TTC, expert progress; 2: plans vs the scene
}

_COMPRESSION = {"compression": "gzip", "compression_opts": 4}


#: Size of the seal in front of the HDF5 image (a valid HDF5 user block size).
SEAL_BYTES = 512
_SEAL_MAGIC = b"occplan-artifact seal v1\n"


def seal_header(image_sha256: str, image_bytes: int) -> bytes:
    """The :data:`SEAL_BYTES` bytes written in front of an HDF5 image of ``image_bytes`` bytes.

    Parameters
    ----------
    image_sha256 : str
        Hex SHA-256 of the HDF5 image.
    image_bytes : int
        Length of the image.

    Returns
    -------
    bytes
        Magic line, ``sha256 <hex>`` and ``bytes <n>`` lines, zero padding.
    """
    text = _SEAL_MAGIC + f"sha256 {image_sha256}\nbytes {image_bytes}\n".encode()
    return text + b"\0" * (SEAL_BYTES - len(text))


def _parse_seal(head: bytes) -> tuple[str, int] | None:
    if len(head) != SEAL_BYTES or not head.startswith(_SEAL_MAGIC):
        return None
    text, _, pad = head[len(_SEAL_MAGIC) :].partition(b"\n\0")
    lines = text.split(b"\n")
    if pad.strip(b"\0") or len(lines) != 2 or not lines[0].startswith(b"sha256 ") or not lines[1].startswith(b"bytes "):
        return None
    digest, size = lines[0][7:].decode("ascii", "replace"), lines[1][6:]
    if len(digest) != 64 or not size.isdigit():
        return None
    return digest, int(size)


#: (path, size, mtime, ctime, inode) -> (SHA-256 of the whole file, seal problem or None).
_DIGESTS: dict[tuple[str, int, int, int, int], tuple[str, str | None]] = {}


def _digest(path: Path, *, cached: bool, chunk_bytes: int = 1 << 22) -> tuple[str, str | None]:
    """One pass over the file: its SHA-256 and what is wrong with its seal (None: intact).

    With ``cached`` a result for the same path, size, modification and change times and inode
    is reused (provenance records and up-to-date checks of one input in a run). Verification
    never uses it: file times tick at the kernel's coarse clock (a few ms), so a file rewritten
    in place within one tick would look unchanged.
    """
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if cached and key in _DIGESTS:
        return _DIGESTS[key]
    whole, body = hashlib.sha256(), hashlib.sha256()
    with open(path, "rb") as fh:
        head = fh.read(SEAL_BYTES)
        whole.update(head)
        n = 0
        while block := fh.read(chunk_bytes):
            whole.update(block)
            body.update(block)
            n += len(block)
    seal = _parse_seal(head)
    if seal is None:
        problem: str | None = (
            "is not a sealed occplan artifact (written by another program, or its first bytes are damaged)"
        )
    elif seal[1] != n:
        problem = f"is damaged or truncated: it holds {n} bytes of data, its seal says {seal[1]}"
    elif seal[0] != body.hexdigest():
        problem = "is damaged: its content does not match its checksum (a changed or corrupted byte)"
    else:
        problem = None
    _DIGESTS[key] = (whole.hexdigest(), problem)
    return _DIGESTS[key]


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's content (read once per version of the file in a process)."""
    return _digest(Path(path), cached=True)[0]


def verify_seal(path: str | Path) -> None:
    """Refuse a file whose seal is missing or does not match its content.

    Raises
    ------
    InputError
        One sentence naming the file: missing, unsealed, truncated or damaged.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    problem = _digest(path, cached=False)[1]
    if problem is not None:
        raise InputError(path, problem)


def open_sealed(path: str | Path) -> h5py.File:
    """A plain read-only :class:`h5py.File` of a file whose seal was verified first (for the
    io package's internal files, e.g. resumable parts; artifacts use :func:`open_artifact`)."""
    verify_seal(path)
    return h5py.File(path, "r")


def write_text_atomic(target: str | Path, text: str) -> None:
    """Write a text file (a report) to ``<target>.partial`` and move it onto ``target``: a crash
    leaves the old file or none, never half of one."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = _partial_path(target)
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, target)


def input_record(path: str | Path) -> dict[str, str]:
    """The ``inputs`` entry of one input artifact: its path and content hash."""
    p = Path(path)
    return {"path": str(p), "sha256": sha256_file(p)}


def _partial_path(target: Path) -> Path:
    return target.with_name(target.name + ".partial")


@contextlib.contextmanager
def memory_h5(path: Path) -> Iterator[h5py.File]:
    """A new HDF5 file built in memory and written to ``path`` (then fsync'ed) when the block ends.

    HDF5 does not survive a failed write: after the disk fills up, closing the file or even
    exiting the interpreter can crash the process. So HDF5 never writes to disk here; the
    finished image is written with plain Python I/O, where a full disk is an ordinary
    ``OSError`` (ENOSPC / EFBIG). The cost is memory of the size of the compressed file
    (a 1,000-frame frames file is ~9 MB). The file is sealed (:func:`seal_header`).
    """
    f = h5py.File(f"{path}.memory", "w", driver="core", backing_store=False, libver="latest")
    try:
        yield f
        f.flush()
        image = f.id.get_file_image()
    finally:
        f.close()
    with open(path, "wb") as fh:
        fh.write(seal_header(hashlib.sha256(image).hexdigest(), len(image)))
        fh.write(image)
        fh.flush()
        os.fsync(fh.fileno())


@contextlib.contextmanager
def create_artifact(
    target: str | Path,
    schema: str,
    *,
    stage: str,
    params: Mapping[str, Any],
    inputs: Sequence[Mapping[str, str]] = (),
    geometry: BevGeometry | None = None,
    force: bool = False,
) -> Iterator[h5py.File]:
    """Open ``<target>.partial`` for writing; on a clean exit, move it onto ``target``.

    Parameters
    ----------
    target
        final path of the artifact.
    schema
        one of :data:`SCHEMA_VERSIONS`.
    stage
        the CLI stage that writes it (e.g. ``"render"``).
    params
        the options used, stored as JSON.
    inputs
        :func:`input_record` of each input artifact.
    geometry
        BEV geometry stored as root attributes.
    force
        replace an existing target (only once the new file is complete).

    Raises
    ------
    InputError
        the target exists and ``force`` is false, or another process writes it.
    """
    if schema not in SCHEMA_VERSIONS:
        raise ValueError(f"unknown schema {schema!r}")
    target = Path(target)
    if target.exists() and not force:
        raise InputError(target, "already exists; pass --force to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = _partial_path(target)
    with target_lock(target):
        with contextlib.suppress(FileNotFoundError):
            partial.unlink()  # a leftover of a crashed run; we hold the lock, so it is stale
        try:
            with memory_h5(partial) as f:
                f.attrs["schema"] = schema
                f.attrs["schema_version"] = SCHEMA_VERSIONS[schema]
                f.attrs["occplan_version"] = __version__
                f.attrs["stage"] = stage
                f.attrs["created_utc"] = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
                f.attrs["params"] = json.dumps(dict(params), sort_keys=True, default=str)
                f.attrs["inputs"] = json.dumps([dict(i) for i in inputs], sort_keys=True)
                if geometry is not None:
                    for key, value in geometry.attrs().items():
                        f.attrs[key] = value
                yield f
                f.attrs["complete"] = True
            os.replace(partial, target)
        except BaseException as err:
            with contextlib.suppress(FileNotFoundError):
                partial.unlink()
            if is_no_room(err):
                raise OutputError(
                    target, f"could not be written, the disk is full ({first_line(err)}); nothing was written "
                    "there and an older file at this path is untouched",
                ) from None  # fmt: skip
            raise


def create_frame_dataset(
    f: h5py.File | h5py.Group, name: str, n_frames: int, tail_shape: tuple[int, ...], dtype: Any
) -> h5py.Dataset:
    """A (n_frames, *tail_shape) dataset chunked one frame per chunk, gzip-compressed, each chunk
    with a Fletcher-32 checksum (a damaged chunk fails to read instead of returning garbage)."""
    chunks = (1, *tail_shape) if tail_shape else (min(max(n_frames, 1), 65536),)
    return f.create_dataset(
        name, shape=(n_frames, *tail_shape), dtype=dtype, chunks=chunks, fletcher32=True, **_COMPRESSION
    )


def create_checked_dataset(f: h5py.File | h5py.Group, name: str, data: Any, *, whole: bool = False) -> h5py.Dataset:
    """A dataset holding ``data``, with a Fletcher-32 checksum when it has elements to check
    (HDF5 needs a chunked layout for it; scalars and empty arrays are stored plainly). ``whole``
    stores it as one chunk: for data always read whole (a weight), h5py's guessed chunks pad
    shapes they do not divide (a 3x3 kernel in 2x2 chunks takes 16/9 of its bytes)."""
    arr = np.asarray(data)
    if arr.ndim == 0 or arr.size == 0:
        return f.create_dataset(name, data=arr)
    return f.create_dataset(name, data=arr, fletcher32=True, chunks=arr.shape if whole else True)


def write_ragged(f: h5py.File | h5py.Group, name: str, arrays: Sequence[np.ndarray]) -> None:
    """Store a list of arrays that differ in their first dimension as ``name/values`` + ``name/offsets``.

    ``offsets`` has ``len(arrays) + 1`` int64 entries; item i is ``values[offsets[i]:offsets[i+1]]``.
    """
    g = f.create_group(name)
    lengths = np.array([len(a) for a in arrays], dtype=np.int64)
    offsets = np.zeros(len(arrays) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if arrays:
        values = np.concatenate([np.asarray(a) for a in arrays], axis=0)
    else:
        values = np.zeros((0,), dtype=np.float64)
    g.create_dataset("values", data=values, **({**_COMPRESSION, "fletcher32": True} if values.size else {}))
    create_checked_dataset(g, "offsets", offsets)


def read_ragged(f: h5py.File | h5py.Group, name: str) -> list[np.ndarray]:
    """Inverse of :func:`write_ragged`; checks that the offsets are consistent."""
    g = f[name]
    values = g["values"][...]
    offsets = g["offsets"][...]
    if offsets.dtype.kind not in "iu":
        raise InputError(_file_of(f), f"ragged dataset {name!r} has offsets of dtype {offsets.dtype}, not integers")
    offsets = offsets.astype(np.int64)
    if (
        offsets.ndim != 1
        or len(offsets) == 0
        or offsets[0] != 0
        or np.any(np.diff(offsets) < 0)
        or offsets[-1] != len(values)
    ):
        raise InputError(_file_of(f), f"ragged dataset {name!r} has inconsistent offsets")
    return [values[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]


def _file_of(obj: h5py.File | h5py.Group) -> Path:
    return Path(obj.file.filename)


class CheckedAttrs(h5py.AttributeManager):
    """Attributes whose absence is an :class:`InputError` naming the file (not a KeyError)."""

    _artifact_path: Path

    def __getitem__(self, name: str) -> Any:
        if name not in self:
            raise InputError(self._artifact_path, f"lacks the attribute {name!r} (not a complete occplan artifact)")
        try:
            return super().__getitem__(name)
        except (OSError, RuntimeError) as err:
            raise InputError(self._artifact_path, f"is damaged: attribute {name!r} cannot be read") from err

    def get(self, name: str, default: Any = None) -> Any:
        return self[name] if name in self else default


class _CheckedReads:
    """Mixin: ``obj[name]`` returns checked datasets and groups of the same file; a missing
    member or attribute is an :class:`InputError` naming the file."""

    _artifact_path: Path
    _read_rules: Mapping[str, str] = {}  # dataset base name -> value rule checked on each read
    _size_px: int = -1

    def __getitem__(self, name: Any) -> Any:
        try:
            obj = super().__getitem__(name)  # type: ignore[misc]
        except KeyError:
            raise InputError(self._artifact_path, f"has no {name!r} (not a complete occplan artifact)") from None
        except (OSError, RuntimeError) as err:  # a damaged object header or link table
            why = f"is damaged: {name!r} cannot be opened ({first_line(err)})"
            raise InputError(self._artifact_path, why) from None
        if isinstance(obj, h5py.Dataset):
            out: Any = CheckedDataset(obj.id)
        elif isinstance(obj, h5py.Group):
            out = CheckedGroup(obj.id)
        else:
            return obj
        out._artifact_path = self._artifact_path
        out._size_px = self._size_px
        if isinstance(out, CheckedGroup):
            out._read_rules = self._read_rules
        else:
            out._rule = self._read_rules.get(str(obj.name).rsplit("/", 1)[-1], "")
        return out

    def get(self, name: str, default: Any = None) -> Any:
        return self[name] if name in self else default  # type: ignore[operator]

    @property
    def attrs(self) -> CheckedAttrs:
        # A file's attributes are its root group's (as h5py.File.attrs does it).
        owner = h5py.Group.__getitem__(self, "/") if isinstance(self, h5py.File) else self  # type: ignore[arg-type]
        a = CheckedAttrs(owner)
        a._artifact_path = self._artifact_path
        return a


class CheckedGroup(_CheckedReads, h5py.Group):
    pass


def _contiguous_runs(args: Any, n_rows: int) -> list[tuple[int, int]] | None:
    """``[(start, stop), ...]`` when ``args`` picks rows of the first axis (of ``n_rows``) by an
    increasing 1-D integer array or list of several rows, all in range, else None.

    h5py reads such a selection point by point: 256 scattered frames of a test split took 3.2 ms
    a frame, against 0.16 ms a frame by slices (a split is runs of consecutive frames).
    Duplicates, decreasing and out-of-range indices are left to h5py (which refuses them).
    """
    if isinstance(args, list) and len(args) > 1 and all(isinstance(v, (int, np.integer)) for v in args):
        idx = np.asarray(args, dtype=np.int64)
    elif isinstance(args, np.ndarray) and args.ndim == 1 and args.dtype.kind in "iu" and len(args) > 1:
        idx = args.astype(np.int64)
    else:
        return None
    step = np.diff(idx)
    if (step <= 0).any() or idx[0] < 0 or idx[-1] >= n_rows:
        return None
    return [(int(run[0]), int(run[-1]) + 1) for run in np.split(idx, np.nonzero(step > 1)[0] + 1)]


class CheckedDataset(h5py.Dataset):
    """A dataset whose reads turn HDF5 failures (a damaged or truncated file, a failed checksum)
    into :class:`InputError` naming the file and the dataset."""

    _artifact_path: Path
    _rule: str = ""  # a value rule of stages.io.schemas, checked on what each read returns
    _size_px: int = -1

    @property
    def attrs(self) -> CheckedAttrs:
        a = CheckedAttrs(self)
        a._artifact_path = self._artifact_path
        return a

    def _checked(self, values: Any) -> Any:
        if self._rule:
            from stages.io.schemas import value_problem

            problem = value_problem(self._rule, values, self._size_px)
            if problem is not None:
                raise InputError(self._artifact_path, f"dataset {self.name!r} {problem}")
        return values

    def _damaged(self, err: BaseException) -> InputError:
        return InputError(self._artifact_path, f"is damaged: dataset {self.name!r} cannot be read ({first_line(err)})")

    def __getitem__(self, args: Any, new_dtype: Any = None) -> Any:
        try:
            runs = _contiguous_runs(args, len(self)) if new_dtype is None and self.ndim else None
            if runs is not None:
                values = np.concatenate([super(CheckedDataset, self).__getitem__(slice(a, b)) for a, b in runs])
            else:
                values = super().__getitem__(args, new_dtype=new_dtype)
        except (OSError, RuntimeError, TypeError) as err:  # TypeError: a damaged datatype message
            raise self._damaged(err) from None
        return self._checked(values)

    def read_direct(self, dest: np.ndarray, source_sel: Any = None, dest_sel: Any = None) -> None:
        try:
            super().read_direct(dest, source_sel, dest_sel)  # also what np.asarray(dataset) calls
        except (OSError, RuntimeError, TypeError) as err:  # TypeError: a damaged datatype message
            raise self._damaged(err) from None
        self._checked(dest if dest_sel is None else dest[dest_sel])


class CheckedFile(_CheckedReads, h5py.File):
    """An artifact opened by :func:`open_artifact`; see :class:`CheckedDataset`."""


def open_artifact(
    path: str | Path,
    schema: str,
    *,
    datasets: Mapping[str, tuple[Any, int | None]] | None = None,
) -> h5py.File:
    """Open an artifact read-only after checking it; the caller closes it (use ``with``).

    Parameters
    ----------
    path
        the artifact.
    schema
        the schema it must have.
    datasets
        required datasets, ``name -> (dtype, ndim)`` (``ndim`` None = any).

    Raises
    ------
    InputError
        one sentence naming the file: missing, not HDF5, wrong schema or version,
        incomplete, or a required dataset missing or of the wrong dtype or rank.
    """
    path = Path(path)
    recover_files(path)  # a set killed after its commit point is finished before it is read
    verify_seal(path)
    try:
        f = CheckedFile(path, "r")
    except OSError:
        raise InputError(path, "is not a readable HDF5 file (truncated or not an occplan artifact)") from None
    f._artifact_path = path
    try:
        got = f.attrs.get("schema")
        got = got.decode() if isinstance(got, bytes) else got
        if got != schema:
            raise InputError(path, f"has schema {got!r}, expected {schema!r}")
        version = int(f.attrs.get("schema_version", -1))
        want = SCHEMA_VERSIONS[schema]
        if version != want:
            raise InputError(path, f"has {schema} version {version}, this occplan reads version {want}; re-create it")
        if not bool(f.attrs.get("complete", False)):
            raise InputError(path, "is incomplete (its writer did not finish)")
        from stages.io.schemas import read_rules

        f._read_rules = read_rules(schema)
        f._size_px = int(f.attrs.get("size_px", -1))
        for name, (dtype, ndim) in (datasets or {}).items():
            if name not in f or not isinstance(f[name], h5py.Dataset):
                raise InputError(path, f"has no dataset {name!r}")
            ds = f[name]
            if np.dtype(ds.dtype) != np.dtype(dtype):
                raise InputError(path, f"dataset {name!r} has dtype {ds.dtype}, expected {np.dtype(dtype)}")
            if ndim is not None and ds.ndim != ndim:
                raise InputError(path, f"dataset {name!r} has {ds.ndim} dimensions, expected {ndim}")
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:  # metadata HDF5 could not parse
        f.close()
        raise InputError(path, f"is damaged ({first_line(err)})") from None
    except BaseException:
        f.close()
        raise
    return f


def open_checked(
    path: str | Path, schema: str, extra_check: Callable[[h5py.File, Path], None] | None = None
) -> h5py.File:
    """:func:`open_artifact`, then every dataset checked against its declaration
    (:func:`stages.io.schemas.check_datasets`) and ``extra_check(f, path)``; the caller closes it.

    Raises
    ------
    InputError
        One sentence naming the file (and the dataset) when anything disagrees.
    """
    from stages.io.schemas import check_datasets

    path = Path(path)
    f = open_artifact(path, schema)
    try:
        check_datasets(f, path, schema)
        if extra_check is not None:
            extra_check(f, path)
    except InputError:
        f.close()
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as err:
        f.close()
        raise InputError(path, f"is damaged ({first_line(err)})") from None
    return f


def artifact_schema(path: str | Path) -> str:
    """The ``schema`` of a sealed artifact, whatever it is (for readers that accept several).

    Raises
    ------
    InputError
        The file is missing, unsealed, damaged or names no schema.
    """
    path = Path(path)
    verify_seal(path)
    try:
        with CheckedFile(path, "r") as f:
            f._artifact_path = path
            got = f.attrs["schema"]
    except OSError:
        raise InputError(path, "is not a readable HDF5 file (truncated or not an occplan artifact)") from None
    return got.decode() if isinstance(got, bytes) else str(got)


def artifact_geometry(path: str | Path) -> BevGeometry:
    """The BEV geometry of a sealed artifact of any schema."""
    path = Path(path)
    verify_seal(path)
    try:
        with CheckedFile(path, "r") as f:
            f._artifact_path = path
            return geometry_of(f)
    except OSError:
        raise InputError(path, "is not a readable HDF5 file (truncated or not an occplan artifact)") from None


def geometry_of(f: h5py.File) -> BevGeometry:
    """The BEV geometry stored in an artifact's root attributes."""
    try:
        return BevGeometry(size_px=int(f.attrs["size_px"]), m_per_px=float(f.attrs["m_per_px"]))
    except (KeyError, ValueError) as err:
        raise InputError(_file_of(f), f"has no valid BEV geometry attributes ({err})") from None
