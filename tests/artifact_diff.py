"""Compare two artifacts: every attribute and dataset, recursively (determinism and resume tests)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

#: Root attributes that legitimately differ between two runs of the same command.
VOLATILE_ATTRS = ("created_utc",)
#: Options recorded in ``params`` that do not change the result.
NEUTRAL_PARAMS = ("workers",)


def _attrs(obj: h5py.HLObject, root: bool, ignore: tuple[str, ...] = ()) -> dict:
    out = {}
    for k, v in obj.attrs.items():
        if root and (k in VOLATILE_ATTRS or k in ignore):
            continue
        if root and k == "params":
            v = json.dumps({p: x for p, x in json.loads(v).items() if p not in NEUTRAL_PARAMS}, sort_keys=True)
        out[k] = repr(v.tolist() if isinstance(v, np.ndarray) else v)  # repr: NaN equals NaN
    return out


def artifact_differences(
    a: str | Path, b: str | Path, ignore_datasets: tuple[str, ...] = (), ignore_attrs: tuple[str, ...] = ()
) -> list[str]:
    """Names of what differs between files ``a`` and ``b`` (empty when the content is the same).

    ``ignore_datasets``: base names of datasets that hold measured times (e.g. ``ms``);
    ``ignore_attrs``: root attributes to skip (e.g. ``inputs`` when the inputs are two runs' files).
    """
    diffs: list[str] = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        if _attrs(fa, True, ignore_attrs) != _attrs(fb, True, ignore_attrs):
            diffs.append("/ (attributes)")
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        if sorted(names_a) != sorted(names_b):
            diffs.append(f"members: {sorted(set(names_a) ^ set(names_b))}")
        for name in sorted(set(names_a) & set(names_b)):
            x, y = fa[name], fb[name]
            if _attrs(x, False) != _attrs(y, False):
                diffs.append(f"{name} (attributes)")
            if isinstance(x, h5py.Dataset) and name.split("/")[-1] not in ignore_datasets:
                u, v = x[()], y[()]
                same = (
                    u.shape == v.shape and u.dtype == v.dtype and np.array_equal(u, v, equal_nan=u.dtype.kind == "f")
                    if isinstance(u, np.ndarray)
                    else u == v
                )
                if not same:
                    diffs.append(name)
    return diffs
