"""What every command shares: the console, progress bars, error handling, dataset roots."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn, TimeRemainingColumn
from rich.text import Text

from stages.errors import InputError, OutputError, first_line, is_no_room

if TYPE_CHECKING:
    from stages.synth.generate import SequenceSpec

console = Console(stderr=True)
F = TypeVar("F", bound=Callable[..., Any])

#: Where the synthetic town lives when no KITTI-360 copy is configured.
SYNTHETIC_ROOT = Path("data/synthetic/KITTI-360")
REAL_DEFAULT_ROOT = Path("data/KITTI-360")


def fail(message: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def clear_errors(func: F) -> F:
    """Turn unusable input into one line and exit code 2, a failed write (disk full) into one line
    and exit code 1, Ctrl-C into exit code 130."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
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

    return wrapper  # type: ignore[return-value]


class RateColumn(ProgressColumn):
    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:5.1f} {self.unit}/s" if speed else f"  ... {self.unit}/s", style="cyan")


@contextmanager
def progress_bar(description: str, total: int, unit: str = "frames") -> Iterator[Callable[[int, int], None]]:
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


def frames_path(seq: int, data_dir: Path = Path("data")) -> Path:
    """Where `render` writes a sequence's frames file by default: ``data/frames_seqNN.h5``."""
    return data_dir / f"frames_seq{seq:02d}.h5"


def synth_spec(
    seq: int, *, frames: int | None = None, seed: int | None = None, azimuth_res_deg: float | None = None,
    style: str | None = None,
) -> SequenceSpec:  # fmt: skip
    """The synthetic sequence `synth` (and `render`, `reproduce`) generates for ``seq``: the
    embedded default with the user's overrides."""
    from stages.synth.generate import default_spec

    spec = default_spec(seq, style=style)
    if frames is not None:
        spec = replace(spec, n_frames=frames)
    if seed is not None:
        spec = replace(spec, seed=seed)
    if azimuth_res_deg is not None:
        spec = replace(spec, lidar=replace(spec.lidar, azimuth_res_deg=azimuth_res_deg))
    return spec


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
