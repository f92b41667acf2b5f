"""The one exception type that the CLI turns into a clear one-line message."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Unusable input: a file or directory that is missing, malformed or of the wrong kind.

    ``str(err)`` is one sentence that names the file and what is wrong with it.
    """

    def __init__(self, path: str | Path | None, problem: str) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)

    def __reduce__(self) -> tuple[type, tuple[Path | None, str]]:
        # Raised in a worker process, it reaches the parent as the same error (pickled).
        return (self.__class__, (self.path, self.problem))


class OutputError(InputError):
    """A file could not be written (disk full, file-size limit, quota, permission).

    The CLI exits with code 1 (not 2: the input was fine). Writers guarantee that nothing was
    left at the target and that an older file there is untouched.
    """


#: errno values that mean "no room to write": ENOSPC, EFBIG, EDQUOT.
NO_ROOM_ERRNOS = (28, 27, 122)
_NO_ROOM_TEXT = ("No space left on device", "File too large", "Disk quota exceeded", "errno = 28", "errno = 27")


def is_no_room(err: BaseException) -> bool:
    """Whether ``err`` (an OSError, or torch's RuntimeError from a failed write) says the disk is full."""
    if isinstance(err, OSError) and err.errno in NO_ROOM_ERRNOS:
        return True
    text = str(err)
    return isinstance(err, (OSError, RuntimeError)) and any(t in text for t in _NO_ROOM_TEXT)


def first_line(err: BaseException) -> str:
    """The first line of an exception's text (HDF5 and torch messages run over several)."""
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__
