"""Several files written as one artifact: staged beside their targets, moved into place together.

A command that writes an artifact and files beside it (``drive``'s ``OUT.h5``, ``OUT.md`` and
``OUT.json``; a video; ``sim-report``'s table and its JSON) writes each to ``<target>.staged``
inside :func:`staged_files`. When the block ends without error a *commit record*
(``<first target>.commit``, JSON) is written whole (to a temporary name, fsync'ed, renamed):
that rename is the one moment the new set becomes the set. Then each staged file is renamed
onto its target (a member the writer did not produce this time is removed, so no old member
outlives its set) and the record is deleted.

A kill before the commit point leaves the old set untouched (the staged files are dropped by
the next write). A kill after it leaves the record, and the next occplan process that opens
the first target (:func:`stages.io.artifacts.open_artifact`), writes the set again or checks it
for ``--force`` finishes the renames first: a reader never sees half of an old set beside half
of a new one. This is the write-ahead rule of databases, kept to one record per set.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

from stages.core.errors import InputError, OutputError, first_line, is_no_room


class ArtifactBusyError(InputError):
    """Another process holds the write lock of the target."""


def _lock_path(target: Path) -> Path:
    return target.with_name(target.name + ".lock")


@contextlib.contextmanager
def target_lock(target: Path) -> Iterator[None]:
    """Hold ``<target>.lock`` while the block runs; a second writer of ``target`` is refused."""
    lock = _lock_path(target)
    fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EACCES):
                raise ArtifactBusyError(
                    target, "another occplan process is writing this file; wait for it or pick another --out"
                ) from None
            raise
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.unlink(lock)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def staged_path(target: Path) -> Path:
    """Where :func:`staged_files` has the writer put ``target``'s new content (``d.staged.h5``
    for ``d.h5``: the suffix is kept, as image and video writers choose their format by it)."""
    return target.with_name(f"{target.stem}.staged{target.suffix}")


def _leftovers(target: Path) -> list[Path]:
    """What a kill before the commit can leave of ``target``'s staging: the staged file, and the
    partial files its writer makes on the way (an artifact's ``.partial``, a video's)."""
    staged = staged_path(target)
    return [staged, staged.with_name(staged.name + ".partial"),
            target.with_name(f"{target.stem}.staged.partial{target.suffix}")]  # fmt: skip


def summary_set(out: Path) -> tuple[Path, Path, Path]:
    """An artifact and the summaries written beside it: ``OUT``, ``OUT.md`` (a table a reader
    opens) and ``OUT.json`` (the same figures for scripts)."""
    return out, out.with_suffix(".md"), out.with_suffix(".json")


def commit_path(first: Path) -> Path:
    """The commit record of the set whose first member is ``first``."""
    return first.with_name(first.name + ".commit")


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _apply(record: Path) -> None:
    """Carry out a commit record: each staged member onto its target, absent members removed."""
    try:
        entries = json.loads(record.read_text(encoding="utf-8"))["files"]
        moves = [(record.parent / e["staged"], record.parent / e["target"], bool(e["present"])) for e in entries]
    except (OSError, ValueError, KeyError, TypeError) as err:
        why = f"is not a readable commit record ({first_line(err)})"
        raise InputError(record, f"{why}; the files of its set may be of two runs: delete them and the record, "
                         "and run the command again") from None  # fmt: skip
    try:
        for staged, target, present in moves:
            if not present:
                _remove(target)
            elif staged.exists():
                with contextlib.suppress(FileNotFoundError):  # another process finished this one
                    os.replace(staged, target)
        with contextlib.suppress(FileNotFoundError):
            record.unlink()
    except OSError as err:
        raise InputError(record, f"an interrupted write could not be finished ({first_line(err)}); its set's "
                         "files may be of two runs until it is") from None  # fmt: skip


def recover_files(first: str | Path) -> None:
    """Finish the set of ``first`` if a kill struck after its commit point (cheap when none did)."""
    record = commit_path(Path(first))
    if record.exists():
        _apply(record)


@contextlib.contextmanager
def staged_files(targets: Sequence[str | Path], *, force: bool) -> Iterator[dict[Path, Path]]:
    """Yield ``target -> staged path`` for each target; on a clean exit all replace their targets.

    The first target names the set (its lock and commit record). A target the writer leaves
    unwritten is removed at the commit, so no file of an older set stays beside the new one.

    Raises
    ------
    InputError
        A target exists and ``force`` is false, or another process writes the set.
    OutputError
        The disk filled up while the set was staged (every target is untouched).
    """
    paths = [Path(t) for t in targets]
    if len({p.resolve() for p in paths}) != len(paths):
        raise ValueError(f"a file set names one path twice: {[str(p) for p in paths]}")
    first = paths[0]
    recover_files(first)
    if not force:
        for p in paths:
            if p.exists():
                raise InputError(p, "already exists; pass --force to replace it")
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
    staged = {p: staged_path(p) for p in paths}
    with target_lock(first):
        for p in paths:
            for leftover in _leftovers(p):
                _remove(leftover)  # of a run killed before its commit; we hold the lock
        try:
            yield staged
            record = commit_path(first)
            entries = [{"staged": os.path.relpath(s, record.parent), "target": os.path.relpath(p, record.parent),
                        "present": s.exists()} for p, s in staged.items()]  # fmt: skip
            partial = record.with_name(record.name + ".partial")
            with open(partial, "w", encoding="utf-8") as fh:
                json.dump({"files": entries}, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(partial, record)  # the commit point
        except BaseException as err:
            for p in paths:
                for leftover in _leftovers(p):
                    _remove(leftover)
            with contextlib.suppress(FileNotFoundError):
                commit_path(first).with_name(commit_path(first).name + ".partial").unlink()
            if is_no_room(err):
                why = f"could not be written, the disk is full ({first_line(err)})"
                raise OutputError(first, f"{why}; nothing was written there and older files at these paths are "
                                  "untouched") from None  # fmt: skip
            raise
        _fsync_dir(record.parent)
        _apply(record)
