"""What every command shares: the console, progress bars, error handling, dataset roots."""

from __future__ import annotations

import functools
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn, TypeVar, cast

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn, TimeRemainingColumn
from rich.text import Text
from typer import Abort
from typer.core import TyperGroup

from stages.core.errors import InputError, OutputError, first_line, is_no_room

try:  # typer vendors click from 0.2x on; before, it stood on click itself
    from typer._click.exceptions import UsageError
except ImportError:  # pragma: no cover
    from click.exceptions import UsageError  # type: ignore[no-redef]

console = Console(stderr=True)
F = TypeVar("F", bound=Callable[..., Any])

#: Where the synthetic town lives when no KITTI-360 copy is configured.
SYNTHETIC_ROOT = Path("data/synthetic/KITTI-360")
REAL_DEFAULT_ROOT = Path("data/KITTI-360")


class OneLineErrors(TyperGroup):
    """The app's command group: a bad command line (an unknown option, a value out of range, a
    missing argument) is one line naming the command and what is wrong, exit code 2, like every
    other bad input; ``--help`` still teaches."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, windows_expand_args: bool = True, **extra: Any) -> Any:  # fmt: skip
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, windows_expand_args, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, windows_expand_args, **extra)
        except UsageError as err:
            if type(err).__name__ != "NoArgsIsHelpError":  # that one has printed the help already
                where = err.ctx.command_path if err.ctx is not None else "occplan"
                console.print(f"[bold red]error:[/] {where}: {err.format_message()} (see {where} --help)",
                              highlight=False, soft_wrap=True)  # fmt: skip
            sys.exit(err.exit_code)
        except Abort:
            console.print("[yellow]aborted[/]")
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


def fail(message: str, code: int = 2) -> NoReturn:
    console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def clear_errors(func: F) -> F:
    """Turn unusable input into one line and exit code 2, a failed write (disk full) into one line
    and exit code 1, Ctrl-C into exit code 130."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        for name, value in kwargs.items():
            # click's ranges let NaN through (every comparison with it is false), and inf past an open end.
            if isinstance(value, float) and not math.isfinite(value):
                fail(f"--{name.replace('_', '-')}: {value} is not a finite number")
        try:
            return func(*args, **kwargs)
        except OutputError as err:
            fail(str(err), code=1)
        except InputError as err:
            fail(str(err))
        except KeyboardInterrupt:
            console.print("[yellow]interrupted:[/] nothing was written at the target; existing files are untouched")
            raise typer.Exit(130) from None
        except OSError as err:
            where = f"{err.filename}: " if getattr(err, "filename", None) else ""
            if is_no_room(err):
                fail(f"{where}the disk is full ({err.strerror or first_line(err)}); finished files are untouched", 1)
            fail(f"{where}{err.strerror or first_line(err)}")

    return cast(F, wrapper)


class RateColumn(ProgressColumn):
    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:5.1f} {self.unit}/s" if speed else f"  ... {self.unit}/s", style="cyan")


@contextmanager
def progress_bar(description: str, total: int = 1, unit: str = "frames") -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar; yields ``update(done, total)``. Quiet when stderr is not a terminal."""
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(unit),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not sys.stderr.isatty(),
    ) as prog:
        task = prog.add_task(description, total=total)

        def update(done: int, total_: int) -> None:
            prog.update(task, completed=done, total=total_)

        yield update


def resolve_root(root: Path | None) -> tuple[Path, str]:
    """The KITTI-360 copy to read: ``--root``, else ``$KITTI360_DATASET``, else ``data/KITTI-360``,
    else the synthetic town. Returns (root, "kitti360" | "synthetic")."""
    if root is not None:
        return root, "kitti360"
    env = os.environ.get("KITTI360_DATASET")
    if env:
        return Path(env), "kitti360"
    if REAL_DEFAULT_ROOT.exists():
        return REAL_DEFAULT_ROOT, "kitti360"
    return SYNTHETIC_ROOT, "synthetic"


#: Where a SemanticKITTI copy is looked for without --root or $SEMANTICKITTI_DATASET.
SEMANTICKITTI_DEFAULT_ROOT = Path("data/SemanticKITTI")


def resolve_semantickitti_root(root: Path | None) -> Path:
    """The SemanticKITTI copy to read: ``--root``, else ``$SEMANTICKITTI_DATASET``, else
    ``data/SemanticKITTI``; one line and exit 2 when none is there (no synthetic stand-in)."""
    if root is not None:
        return root
    env = os.environ.get("SEMANTICKITTI_DATASET")
    if env:
        return Path(env)
    if SEMANTICKITTI_DEFAULT_ROOT.exists():
        return SEMANTICKITTI_DEFAULT_ROOT
    fail("no SemanticKITTI copy: pass --root DIR (the folder holding sequences/), set $SEMANTICKITTI_DATASET, "
         f"or put it at {SEMANTICKITTI_DEFAULT_ROOT}")  # fmt: skip


def log_step(line: str) -> None:
    """Print one line of the step memo (``up to date ...``, ``run ...``), coloured."""
    if line.startswith("up to date "):
        console.print(f"[green]up to date[/] {line.removeprefix('up to date ')}", highlight=False)
    elif line.startswith("run "):
        console.print(f"[bold]run[/] {line.removeprefix('run ')}", highlight=False)
    else:
        console.print(line, highlight=False)


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def refuse_overlap(outputs: dict[str, Path | None], inputs: dict[str, Path | Sequence[Path] | None], *,
                   folders: dict[str, Path | None] | None = None) -> None:  # fmt: skip
    """Exit 2 with one line when a command would write over what it reads or over its own output:
    an output (``{role: path}``) that is one of the ``inputs``, two outputs that are one file
    (``drive --out d.md`` and its summary ``d.md``), or an input inside an output folder that is
    written whole (``folders``)."""
    given = {role: p for role, p in outputs.items() if p is not None}
    read: list[tuple[str, Path]] = []
    for role, value in inputs.items():
        if value is None:
            continue
        read += [(role, Path(p)) for p in ([value] if isinstance(value, (str, Path)) else value)]
    for role, out in given.items():
        for in_role, path in read:
            if _same_file(Path(out), path):
                fail(
                    f"{out}: is {in_role}, an input of this command, and would be written over; write {role} elsewhere"
                )
    roles = list(given)
    for i, a in enumerate(roles):
        for b in roles[i + 1 :]:
            if _same_file(Path(given[a]), Path(given[b])):  # type: ignore[arg-type]
                fail(f"{given[a]}: is both {a} and {b}; give them different names")
    for role, folder in (folders or {}).items():
        if folder is None:
            continue
        for in_role, path in read:
            if path.resolve().is_relative_to(Path(folder).resolve()):
                fail(f"{path}: ({in_role}) lies inside {role} {folder}, which is written whole; move it out first")


def refuse_existing(path: Path, force: bool) -> None:
    """Exit 2 with one line when ``path`` exists and ``--force`` was not given."""
    if path.exists() and not force:
        fail(f"{path}: already exists; pass --force to replace it")
