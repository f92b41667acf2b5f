"""Edit a sealed artifact the way a test needs to, then seal it again.

The seal (stages/io/artifacts.py) refuses any changed byte, which is what users get. Tests of
the checks *behind* the seal (a wrong dtype, a missing attribute, NaN weights) edit a file
with h5py and re-seal it, so the file reaches those checks.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Iterator
from pathlib import Path

import h5py

from stages.io import artifacts as A


def reseal(path: str | Path) -> None:
    """Recompute the seal of ``path`` over its current HDF5 image."""
    raw = Path(path).read_bytes()
    body = raw[A.SEAL_BYTES :]
    Path(path).write_bytes(A.seal_header(hashlib.sha256(body).hexdigest(), len(body)) + body)


@contextlib.contextmanager
def edited(path: str | Path) -> Iterator[h5py.File]:
    """``h5py.File(path, "a")``, sealed again when the block ends."""
    with h5py.File(path, "a") as f:
        yield f
    reseal(path)
