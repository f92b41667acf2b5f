"""A results folder written as one artifact: built beside its target, moved into place whole.

:func:`staged_folder` yields ``<target>.partial/``, a copy of the target's current content
(so a writer that replaces some files keeps the others: ``score --name heldout`` beside Table
1, or the ablations beside the tables). When the block ends without error the old folder is
moved aside to ``<target>.old/``, the new one renamed onto the target and the old one removed;
on an error the staging folder is removed and the target is untouched. A kill at any moment
leaves the old folder or the new one at the target (or, between the two renames, none, with
the old one at ``<target>.old/``, put back by the next run).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from stages.core.errors import OutputError, first_line, is_no_room


def _siblings(target: Path) -> tuple[Path, Path]:
    return target.with_name(target.name + ".partial"), target.with_name(target.name + ".old")


def recover_folder(target: Path) -> None:
    """Undo what a kill left: put ``<target>.old`` back when the target is missing, drop stale siblings."""
    partial, old = _siblings(target)
    if old.is_dir() and not target.exists():
        os.rename(old, target)
    for leftover in (partial, old):
        if leftover.exists():
            shutil.rmtree(leftover, ignore_errors=True)


@contextlib.contextmanager
def staged_folder(target: str | Path) -> Iterator[Path]:
    """Yield a staging copy of ``target``; on a clean exit it replaces ``target`` whole.

    Raises
    ------
    OutputError
        The disk filled up while the folder was built (the target is untouched).
    """
    target = Path(target)
    partial, old = _siblings(target)
    recover_folder(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        if target.is_dir():
            shutil.copytree(target, partial)
        else:
            partial.mkdir()
        yield partial
    except BaseException as err:
        shutil.rmtree(partial, ignore_errors=True)
        if is_no_room(err):
            raise OutputError(target, f"could not be written, the disk is full ({first_line(err)}); the folder "
                              "there is untouched") from None  # fmt: skip
        raise
    if target.exists():
        os.rename(target, old)
    os.rename(partial, target)
    shutil.rmtree(old, ignore_errors=True)
