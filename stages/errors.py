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
