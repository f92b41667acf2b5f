"""Resumable per-frame writes: finished frame ranges kept as small complete files.

A stage that fills an artifact frame by frame (render, inpaint) writes each finished range of
frames to ``<target>.parts/<start>-<stop>.h5`` atomically (``.partial`` + :func:`os.replace`),
then assembles the target from the ranges. A run killed at any point (even ``kill -9``) leaves
only complete range files; the next run with the same parameters reuses them and renders only
the missing ranges. HDF5 itself is not crash-safe, which is why nothing is ever appended to a
file that a crash could leave half-written.

Each range file records the ``key`` of the run that wrote it (a hash of the parameters that
determine the output, see :func:`run_key`); ranges of another key, and unreadable or
inconsistent ones, are deleted rather than reused. The caller holds the target's write lock
(:func:`stages.io.artifacts.create_artifact`) while it uses the parts, so two processes never
share them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from stages import __version__
from stages.core.errors import InputError
from stages.io.artifacts import create_frame_dataset, memory_h5, open_sealed


def run_key(params: Mapping[str, Any]) -> str:
    """SHA-256 of the JSON of ``params`` and the occplan version: equal keys mean equal outputs."""
    text = json.dumps({"params": dict(params), "occplan": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def frame_ranges(n: int, size: int) -> list[tuple[int, int]]:
    """``[(0, size), (size, 2 size), ..., (k size, n)]``: the ranges a run of ``n`` frames is cut into."""
    return [(a, min(a + size, n)) for a in range(0, n, size)]


class FrameParts:
    """The finished ranges of one run writing ``target``.

    Parameters
    ----------
    target
        the artifact being written; parts live in ``<target>.parts/``.
    key
        :func:`run_key` of the run's parameters.
    datasets
        what each range holds, ``name -> (dtype, per-frame shape)``.
    """

    def __init__(self, target: str | Path, key: str, datasets: Mapping[str, tuple[Any, tuple[int, ...]]]) -> None:
        target = Path(target)
        self.dir = target.with_name(target.name + ".parts")
        self.key = key
        self.datasets = {k: (np.dtype(d), tuple(s)) for k, (d, s) in datasets.items()}

    def _path(self, start: int, stop: int) -> Path:
        return self.dir / f"{start:07d}-{stop:07d}.h5"

    def _valid(self, path: Path, start: int, stop: int) -> bool:
        try:
            with open_sealed(path) as f:
                if f.attrs.get("key") != self.key or not bool(f.attrs.get("complete", False)):
                    return False
                for name, (dtype, shape) in self.datasets.items():
                    ds = f.get(name)
                    if not isinstance(ds, h5py.Dataset) or ds.dtype != dtype or ds.shape != (stop - start, *shape):
                        return False
        except (InputError, OSError, KeyError, ValueError):
            return False
        return True

    def done(self, ranges: list[tuple[int, int]]) -> set[tuple[int, int]]:
        """The ranges of ``ranges`` already finished by a run with this key; stale files are removed."""
        if not self.dir.is_dir():
            return set()
        wanted = {self._path(a, b).name: (a, b) for a, b in ranges}
        finished = set()
        for path in sorted(self.dir.iterdir()):
            rng = wanted.get(path.name)
            if rng is not None and self._valid(path, *rng):
                finished.add(rng)
            else:  # another run's range, a leftover .partial, or a damaged file
                with contextlib.suppress(OSError):
                    path.unlink()
        return finished

    def write(self, start: int, stop: int, arrays: Mapping[str, np.ndarray]) -> None:
        """Store frames ``start:stop`` of every dataset; visible only once complete."""
        self.dir.mkdir(parents=True, exist_ok=True)
        final = self._path(start, stop)
        partial = final.with_name(final.name + ".partial")
        try:
            with memory_h5(partial) as f:
                f.attrs["key"] = self.key
                for name, (dtype, shape) in self.datasets.items():
                    data = np.asarray(arrays[name])
                    if data.shape != (stop - start, *shape):
                        raise ValueError(f"range {start}:{stop} of {name!r} has shape {data.shape}")
                    create_frame_dataset(f, name, stop - start, shape, dtype)[...] = data.astype(dtype, copy=False)
                f.attrs["complete"] = True
            os.replace(partial, final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                partial.unlink()
            raise

    def copy_into(self, out: h5py.File, ranges: list[tuple[int, int]]) -> None:
        """Copy every range into the datasets of the same names in ``out`` (frame axis first).

        Chunks are copied compressed as they are (``read_direct_chunk``) when the two datasets
        share chunking and filters, which :func:`create_frame_dataset` guarantees for images.
        """
        for a, b in ranges:
            with open_sealed(self._path(a, b)) as f:
                for name in self.datasets:
                    src, dst = f[name], out[name]
                    if src.ndim > 1 and src.chunks == dst.chunks == (1, *src.shape[1:]):
                        for i in range(b - a):
                            mask, chunk = src.id.read_direct_chunk((i,) + (0,) * (src.ndim - 1))
                            dst.id.write_direct_chunk((a + i,) + (0,) * (dst.ndim - 1), chunk, mask)
                    else:
                        dst[a:b] = src[...]

    def remove(self) -> None:
        """Delete the parts (after the target is in place)."""
        shutil.rmtree(self.dir, ignore_errors=True)
