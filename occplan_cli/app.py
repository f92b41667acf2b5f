"""The ``occplan`` command: thin commands over :mod:`stages`."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from occplan_cli.common import (
    SYNTHETIC_ROOT,
    clear_errors,
    console,
    fail,
    frames_path,
    progress_bar,
    resolve_root,
    synth_spec,
)
from stages import __version__
from stages.catalog import FILL_DISPLAY, MODEL_DISPLAY, PRESET_NAMES, TOWN_STYLE_NAMES
from stages.planning.hybrid_astar import PROFILES
from stages.render.split import SPLIT_CHOICES


def _choices(name: str, values: list[str] | tuple[str, ...]) -> type[Enum]:
    """A str Enum of ``values``: Typer lists them in ``--help`` and refuses anything else."""
    return Enum(name, {v: v for v in values}, type=str)  # type: ignore[return-value]


SplitChoice = _choices("SplitChoice", SPLIT_CHOICES)
ProfileChoice = _choices("ProfileChoice", PROFILES)
ModelChoice = _choices("ModelChoice", list(MODEL_DISPLAY))
PresetChoice = _choices("PresetChoice", PRESET_NAMES)
FillChoice = _choices("FillChoice", list(FILL_DISPLAY))
StyleChoice = _choices("StyleChoice", TOWN_STYLE_NAMES)
FigureChoice = Enum("FigureChoice", {"1": 1, "3": 3})
DeviceChoice = _choices("DeviceChoice", ("auto", "cpu", "cuda"))

app = typer.Typer(
    name="occplan",
    help=(
        "Plan paths through occluded urban space. Each subcommand reads and writes HDF5 artifacts, "
        "so every stage can be rerun on its own. Start with `occplan render --seq 0`: without a "
        "KITTI-360 copy it renders the built-in synthetic town."
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"occplan {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    pass


Seq = Annotated[
    int,
    typer.Option("--seq", min=0, max=9999, help="KITTI-360 sequence number (the NNNN of 2013_05_28_drive_NNNN_sync)."),
]
Force = Annotated[bool, typer.Option("--force", help="Replace an existing output (only once the new one is complete).")]


def _synth(
    root: Path, seq: int, frames: int | None, seed: int | None, azimuth_res_deg: float | None, style: str | None
) -> None:
    from stages.synth.generate import generate_sequence

    spec = synth_spec(seq, frames=frames, seed=seed, azimuth_res_deg=azimuth_res_deg, style=style)
    with progress_bar(f"synth seq {seq}", spec.n_frames, "scans") as update:
        s = generate_sequence(root, seq, spec, progress=update)
    console.print(
        f"synthetic sequence {seq}: {s.frames} scans ({s.points_per_scan:,.0f} points each), "
        f"{s.frames_without_pose} without pose, {s.windows} static windows, {s.route_m:.0f} m of driving, "
        f"{s.seconds:.1f} s -> {root}"
    )


@app.command()
@clear_errors
def synth(
    seq: Seq = 0,
    out: Annotated[Path, typer.Option("--out", help="Root of the KITTI-360-layout copy to write.")] = SYNTHETIC_ROOT,
    frames: Annotated[
        int | None,
        typer.Option(
            "--frames", min=10, help="Scans to simulate (default: the paper's Table 3 count / 10 for seqs 0, 2, 3)."
        ),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Town and route seed (default: fixed per sequence).")
    ] = None,
    azimuth_res_deg: Annotated[
        float | None,
        typer.Option(
            "--azimuth-res-deg",
            min=0.05,
            max=5.0,
            help="Lidar azimuth step in degrees (0.1728 = a real HDL-64E at 10 Hz).",
        ),
    ] = None,
    style: Annotated[
        StyleChoice | None,
        typer.Option(
            "--style",
            help="Town style: mixed (each street inner-city or suburb; the default), inner-city (parked cars "
            "lining wide streets, closed facades) or suburb (narrower streets, houses behind front gardens).",
        ),
    ] = None,
    force: Force = False,
) -> None:
    """Generate the synthetic town as a KITTI-360 copy (calibration, poses, scans, static windows).

    A procedural town in the image of KITTI-360's Karlsruhe (streets with curves, T- and 4-way
    junctions and dead ends; parked cars, vans and trucks along the curbs; facades at the back
    of the sidewalk, seen through their windows; front gardens, trees, hedges, walls, fences,
    poles, signs) is scanned by a simulated Velodyne HDL-64E along a route that turns left and
    right. Street widths, parking, facades, setbacks, curvature and the sensor (height, tilt,
    dead beams, dropout, noise) are drawn from ranges (docs/data.md). Deterministic for a seed.
    """
    from stages.synth.generate import is_complete

    if is_complete(out, seq) and not force:
        fail(f"{out}: synthetic sequence {seq} already exists; pass --force to generate it again")
    _synth(out, seq, frames, seed, azimuth_res_deg, style.value if style else None)


@app.command()
@clear_errors
def render(
    seq: Seq = 0,
    root: Annotated[
        Path | None,
        typer.Option(
            "--root",
            help="KITTI-360 root. Default: $KITTI360_DATASET, then data/KITTI-360, "
            "else the synthetic town (generated when missing).",
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Output occplan.frames file. Default: data/frames_seqNN.h5.")
    ] = None,
    size_px: Annotated[int, typer.Option("--size-px", min=32, max=2048, help="BEV image side in pixels.")] = 256,
    m_per_px: Annotated[
        float,
        typer.Option(
            "--m-per-px", min=0.05, max=2.0, help="BEV resolution in metres per pixel (0.4 m/px x 256 px = 102.4 m)."
        ),
    ] = 0.4,
    label_radius_m: Annotated[
        float,
        typer.Option(
            "--label-radius-m",
            min=0.01,
            max=5.0,
            help="A scan point takes the label of the nearest aggregated point within this distance, "
            "else it is unlabeled.",
        ),
    ] = 0.5,
    first: Annotated[
        int | None, typer.Option("--first", help="First frame id to render (splits and turns use the frames rendered).")
    ] = None,
    last: Annotated[int | None, typer.Option("--last", help="Last frame id to render.")] = None,
    workers: Annotated[
        int, typer.Option("--workers", min=1, max=64, help="Worker processes (results do not depend on it).")
    ] = 1,
    force: Force = False,
) -> None:
    """Render a sequence into BEV image pairs: the single scan (OL, input) and the aggregated map (GT, target).

    Each frame is ego-centred and heading-up. Besides the images the file holds the pose,
    the train/val/test split (no location shared between splits), turn events with their
    hard/easy label, and the evaluation goal of every frame.

    An interrupted run resumes: finished ranges of 128 frames are kept in `<out>.parts/` until
    the file is complete, and the same command picks up there.
    """
    from stages.geometry import BevGeometry
    from stages.render.pipeline import render_sequence
    from stages.render.sequence import RenderConfig
    from stages.synth.generate import is_complete

    data_root, source = resolve_root(root)
    if source == "synthetic" and not is_complete(data_root, seq):
        console.print(
            "no KITTI-360 copy configured (--root, $KITTI360_DATASET, data/KITTI-360): "
            f"generating the synthetic town's sequence {seq} in {data_root} first"
        )
        _synth(data_root, seq, None, None, None, None)
    out = out or frames_path(seq)
    if out.exists() and not force:
        fail(f"{out}: already exists; pass --force to replace it")
    geom = BevGeometry(size_px=size_px, m_per_px=m_per_px)
    with progress_bar(f"render seq {seq}", 1) as update:
        s = render_sequence(
            data_root,
            seq,
            out,
            geom=geom,
            cfg=RenderConfig(label_radius_m=label_radius_m),
            workers=workers,
            first=first,
            last=last,
            force=force,
            source=source,
            progress=update,
        )
    splits = ", ".join(f"{k} {v}" for k, v in s.split_counts.items())
    if s.resumed_frames:
        console.print(f"resumed an interrupted run: {s.resumed_frames} of {s.frames} frames were already rendered")
    console.print(
        f"rendered {s.frames} frames of seq {seq} ({source}) -> {s.out}\n"
        f"  skipped: {s.skipped_no_pose} scans without a pose, {s.skipped_no_scan} poses without a scan\n"
        f"  splits: {splits}\n  turns: {s.turns} events, {s.hard_frames} hard frames"
    )


@app.command()
@clear_errors
def show(
    frames_file: Annotated[Path, typer.Argument(help="An occplan.frames file (from `occplan render`).")],
    frame: Annotated[int | None, typer.Option("--frame", help="KITTI-360 frame id to draw.")] = None,
    index: Annotated[
        int | None, typer.Option("--index", help="Row of the file to draw (0-based), instead of --frame.")
    ] = None,
    turn: Annotated[
        int | None,
        typer.Option("--turn", help="Draw the middle frame of this turn event's window, instead of --frame."),
    ] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path("frame.png"),
    scale: Annotated[int, typer.Option("--scale", min=1, max=8, help="Upscaling factor of each pixel.")] = 2,
    plan_file: Annotated[
        list[Path] | None,
        typer.Option(
            "--plan", help="Plan files (repeatable): draw each planned layer's map, skeleton and path (paper Fig. 3)."
        ),
    ] = None,
    figure: Annotated[
        FigureChoice,
        typer.Option("--figure", help="With --plan: 3 = the grid of every layer; 1 = OL and the first model (Fig. 1)."),
    ] = "3",  # type: ignore[assignment]
) -> None:
    """Draw one frame: OL and GT side by side in the KITTI-360 palette, ego (white) and goal (green) marked.

    With `--plan`, draw the paper's figure instead: a column per planned layer, rows = semantic
    map, skeleton with waypoints (blue), planned path (blue nodes, start pink, goal green).
    """
    from stages.figures import plan_picture
    from stages.io.artifacts import geometry_of
    from stages.io.frames import open_frames
    from stages.render.events import DIFFICULTY_NAMES
    from stages.render.split import SPLIT_NAMES
    from stages.viz import frame_pair_figure, write_png

    with open_frames(frames_file) as f:
        ids = f["frame"][...]
        if turn is not None:
            rows = np.nonzero(f["turn_id"][...] == turn)[0]
            if len(rows) == 0:
                n_turns = int(f["turn_id"][...].max()) + 1
                fail(f"{frames_file}: has no turn {turn} ({n_turns} turn events, ids 0..{n_turns - 1})")
            i = int(rows[len(rows) // 2])
        elif frame is not None:
            hits = np.nonzero(ids == frame)[0]
            if len(hits) == 0:
                fail(f"{frames_file}: has no frame {frame} (frames {ids.min()}..{ids.max()}, {len(ids)} in all)")
            i = int(hits[0])
        else:
            i = 0 if index is None else index
            if not 0 <= i < len(ids):
                fail(f"{frames_file}: has {len(ids)} rows; --index must be in 0..{len(ids) - 1}")
        geom = geometry_of(f)
        split = SPLIT_NAMES.get(int(f["split"][i]), "?")
        turn = int(f["turn_id"][i])
        kind = DIFFICULTY_NAMES.get(int(f["difficulty"][i]), "?")
        title = f"{frames_file.name}  frame {int(ids[i])}  split {split}  " + (
            f"turn {turn} ({kind})" if turn >= 0 else kind
        )
        if not plan_file:
            img = frame_pair_figure(f["lidar"][i], f["gt"][i], geom, f["goal_px"][i], title, scale)
        else:
            img = plan_picture(plan_file, int(ids[i]), title, scale, figure.value)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_png(str(output), img)
    console.print(f"wrote {output} ({img.shape[1]}x{img.shape[0]} px)")


@app.command()
@clear_errors
def stats(
    frames_file: Annotated[Path, typer.Argument(help="An occplan.frames file (synthetic or real KITTI-360).")],
    split: Annotated[SplitChoice, typer.Option("--split", help="Frames to count (all = every frame).")] = "all",  # type: ignore[assignment]
    every: Annotated[
        int, typer.Option("--every", min=1, help="Count every N-th frame (neighbours are near copies).")
    ] = 1,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the fractions as JSON here.")] = None,
) -> None:
    """Class fractions of the aggregated map (GT) and the scan (OL), next to real KITTI-360.

    Each fraction is a class's share of the BEV window's pixels, averaged over frames. The
    reference column is real KITTI-360 (seq 0, one street, the 15 public frames) in the same
    window; `band` is what the synthetic default town is kept within (docs/data.md). Run it
    on a render of your own KITTI-360 copy to compare.
    """
    import json

    from rich.table import Table

    from stages.render.stats import BANDS, GROUPS, KITTI360_SEQ0, frames_statistics

    with progress_bar("stats", 1, "frames") as update:
        fractions, n = frames_statistics(frames_file, split=split.value, every=every, progress=update)
    table = Table(title=f"{frames_file.name}: class fractions over {n} frames ({split.value}); GT = aggregated map")
    for h in ("layer", "class", "fraction", "KITTI-360 seq 0", "band"):
        table.add_column(h, justify="left" if h in ("layer", "class") else "right")
    for layer, name in (("gt", "GT"), ("lidar", "OL")):
        for group in [*GROUPS, "other"]:
            v = fractions[layer][group]
            ref = KITTI360_SEQ0.get((layer, group))
            band = BANDS.get((layer, group))
            out_of_band = band is not None and not band[0] <= v <= band[1]
            table.add_row(
                name, group, f"[red]{v:.3f}[/]" if out_of_band else f"{v:.3f}", "" if ref is None else f"{ref:.3f}",
                "" if band is None else f"{band[0]:.3f}-{band[1]:.3f}",
            )  # fmt: skip
    console.print(table)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(
            json.dumps({"frames_file": str(frames_file), "frames": n, "fractions": fractions}, indent=1)
        )
        console.print(f"wrote {json_out}")


MapFile = Annotated[
    Path, typer.Option("--map", help="An occplan.frames file (layers lidar, gt) or an occplan.maps file (layer pred).")
]
Layers = Annotated[
    list[str] | None, typer.Option("--layer", help="Layer to process (repeatable). Default: every layer of the file.")
]
SplitOpt = Annotated[SplitChoice, typer.Option("--split", help="Frames to process (all = every frame).")]


@app.command()
@clear_errors
def skeletonize(
    map_file: MapFile,
    layer: Layers = None,
    split: SplitOpt = "all",  # type: ignore[assignment]
    out: Annotated[
        Path | None, typer.Option("--out", help="Output file. Default: FILE.skeleton.h5 beside the map.")
    ] = None,
    force: Force = False,
) -> None:
    """Road mask -> Zhang skeleton -> waypoints, for every frame and layer of a map file.

    The road (id 7) plus the ego's blind circle is closed (dilate then erode: 3.2 / 2.6 m for
    the sparse scan, 2.0 / 2.0 m for dense maps), small holes are filled and only the part the
    car can reach is kept; its skeleton's junctions and ends are the waypoints. The branch
    count (turns that can be taken at the intersections in view) feeds the scoring.
    """
    from stages.planning.pipeline import default_out, skeletonize_file

    out = out or default_out(map_file, "skeleton")
    if out.exists() and not force:
        fail(f"{out}: already exists; pass --force to replace it")
    with progress_bar("skeletonize", 1, "maps") as update:
        mean_branches = skeletonize_file(map_file, out, layers=layer, split=split.value, force=force, progress=update)
    per_layer = ", ".join(f"{k} {v:.2f}" for k, v in mean_branches.items())
    console.print(f"skeletons -> {out}\n  mean branch count per frame: {per_layer}")


@app.command()
@clear_errors
def plan(
    map_file: MapFile,
    layer: Layers = None,
    split: SplitOpt = "all",  # type: ignore[assignment]
    profile: Annotated[
        ProfileChoice,
        typer.Option(
            "--profile",
            help="default (5.5 m turning radius, 2 m wide car, Dijkstra+Dubins heuristic) "
            "or paper (the authors' constants).",
        ),
    ] = "default",  # type: ignore[assignment]
    skeleton: Annotated[
        Path | None,
        typer.Option(
            "--skeleton", help="Skeleton file to use. Default: FILE.skeleton.h5 when it exists, else computed."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Output file. Default: FILE.plan.h5 beside the map.")
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", min=1, max=64, help="Worker processes (results do not depend on it).")
    ] = 1,
    force: Force = False,
) -> None:
    """Plan a dynamically feasible path (Hybrid A*) from the ego to each frame's local goal.

    The local goal is the waypoint nearest the frame's evaluation goal; the start is the ego
    (image centre, heading up). A failed plan is recorded with its status (no_path,
    start_blocked, goal_blocked, no_road, node_limit), never an error.
    """
    from stages.planning.pipeline import default_out, plan_file

    out = out or default_out(map_file, "plan")
    if out.exists() and not force:
        fail(f"{out}: already exists; pass --force to replace it")
    if skeleton is None and default_out(map_file, "skeleton").exists():
        skeleton = default_out(map_file, "skeleton")
    with progress_bar("plan", 1, "plans") as update:
        s = plan_file(
            map_file,
            out,
            layers=layer,
            skeleton_file=skeleton,
            profile=profile.value,
            split=split.value,
            force=force,
            workers=workers,
            progress=update,
        )
    lines = [f"planned {s.frames} frames x {len(s.layers)} layers ({profile.value} profile) -> {out}"]
    if s.used_skeleton_file:
        lines.append(f"  skeletons from {skeleton}")
    for name, counts in s.layers.items():
        st = ", ".join(f"{k} {v}" for k, v in counts.items())
        lines.append(f"  {name}: {st}; median {s.median_ms[name]:.1f} ms a plan")
    console.print("\n".join(lines))


@app.command()
@clear_errors
def score(
    plans: Annotated[
        list[Path],
        typer.Option("--plans", help="Plan files: each frames file's (OL, GT) and each model's (repeatable)."),
    ],
    more_plans: Annotated[
        list[Path] | None, typer.Argument(help="More plan files (after --plans).", show_default=False)
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", help="Folder for table1/2 (.md .csv .json .tex), differences, score.h5, figures/.")
    ] = Path("results"),
    name: Annotated[
        str | None,
        typer.Option("--name", help="Prefix the outputs NAME. (e.g. heldout.table1.md) and add a NAME.md report."),
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option("--reference", help="Row the differences are taken to (default: Ours, else the first model)."),
    ] = None,
    split: SplitOpt = "test",  # type: ignore[assignment]
    force: Force = False,
) -> None:
    """Score each layer's paths against the GT paths of the same frames: the paper's Tables 1 and 2.

    Every cell carries a 95 % cluster-bootstrap interval (turn events and location chunks
    resampled); differences to the reference row come with paired intervals. Metrics, and the
    rules that keep them honest (a failure never scores better than a success, bounded
    accuracies beside the paper's ratios, unsafe plans), are in docs/metrics.md.
    """
    from rich.table import Table

    from stages.metrics.pipeline import output_names, score_plans
    from stages.metrics.registry import in_table
    from stages.metrics.tables import table_text

    target = output_names(out, name)["score"]
    if target.exists() and not force:
        fail(f"{target}: already exists; pass --force to replace it")
    s = score_plans([*plans, *(more_plans or [])], out, split=split.value, force=force, name=name, reference=reference)
    metrics = in_table("table1")
    _, cells = table_text([s.scores.table1], metrics)
    c = s.scores.counts
    table = Table(title=f"Table 1 ({c['frames']} {split.value} frames, {c['turn_events']} turn events; ± 95 %)")
    for h in ["Model"] + [m.short for m in metrics]:
        table.add_column(h, justify="right" if h != "Model" else "left")
    for row in cells:
        table.add_row(*[f"[bold]{t}[/]" if b else t for t, b in row])
    console.print(table)
    for note in s.notes:
        console.print(f"[yellow]note:[/] {note}")
    console.print(f"wrote {target.parent}/{target.name.removesuffix('score.h5')}{{table1,table2,differences}}.*, "
                  f"{target.name} and {len(s.figures)} turn figures")  # fmt: skip


def _epoch_line(entry: dict, total: int) -> None:
    val = entry.get("val_road_iou_unknown")
    tail = (
        f", val road IoU {val:.3f}, mIoU {entry.get('val_miou_unknown', float('nan')):.3f}" if val is not None else ""
    )
    console.print(
        f"  epoch {entry['epoch'] + 1}/{total}: lr {entry['lr']:.2e}, G {entry['g']:.3f}, D {entry['d']:.3f}{tail}"
    )


@app.command()
@clear_errors
def train(
    model: Annotated[ModelChoice, typer.Option("--model", help="Which model to train.")],
    frames: Annotated[
        list[Path],
        typer.Option("--frames", help="occplan.frames files to train on (their train split; val for validation)."),
    ],
    more_frames: Annotated[
        list[Path] | None, typer.Argument(help="More frames files (after --frames).", show_default=False)
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The occplan.model file to write.")] = Path("models/model.h5"),
    preset: Annotated[
        PresetChoice,
        typer.Option(
            "--preset", help="quick (CPU-sized networks at 128 px) or paper (200 epochs at 256 px, a GPU job)."
        ),
    ] = "quick",  # type: ignore[assignment]
    epochs: Annotated[
        int | None, typer.Option("--epochs", min=1, help="Epochs (half constant lr, half linear decay).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Images per step (per process).")
    ] = None,
    device: Annotated[DeviceChoice, typer.Option("--device", help="auto = cuda when available.")] = "auto",  # type: ignore[assignment]
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from the run directory's last checkpoint.")
    ] = False,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="Checkpoints and losses.csv. Default: OUT.run/.")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed (default 0).")] = None,
    checkpoint_minutes: Annotated[
        float,
        typer.Option("--checkpoint-minutes", min=0.0, help="Also checkpoint within an epoch this often (minutes)."),
    ] = 10.0,
    force: Force = False,
) -> None:
    """Train an inpainting model on the train split of frames files; validate on val each epoch.

    Validation: mIoU and road IoU on the pixels the scan did not see (and the GT did).
    Checkpoints at the end of every epoch and every `--checkpoint-minutes` within one, in the run
    directory. Rerunning the same command after a crash continues from the last checkpoint
    (bit for bit on CPU); `--resume` continues it even with other options (e.g. more epochs);
    `--force` starts over. Several GPUs or processes: `torchrun --nproc_per_node N -m occplan_cli train ...`.
    """
    from stages.models.pipeline import train_model

    files = [*frames, *(more_frames or [])]
    with progress_bar(f"train {model.value}", 1, "images") as update:
        s = train_model(
            model.value, files, out, preset=preset.value, epochs=epochs, batch_size=batch_size, device=device.value,
            resume=resume,
            run_dir=run_dir, seed=seed, force=force, progress=lambda d, t, _: update(d, t), on_epoch=_epoch_line,
            checkpoint_every_s=60.0 * checkpoint_minutes,
            on_resumed=lambda p: console.print(f"continuing from the checkpoint {p}"),
        )  # fmt: skip
    if s.main_process:
        val = s.last.get("val_road_iou_unknown", float("nan"))
        miou = s.last.get("val_miou_unknown", float("nan"))
        console.print(
            f"trained {model.value} ({s.params:,} generator parameters) on {s.train_frames} frames for "
            f"{s.epochs_run} epochs in {s.seconds:.0f} s ({s.images_per_s:.1f} images/s) -> {s.out}\n"
            f"  val (pixels unknown to the scan): road IoU {val:.3f}, mIoU {miou:.3f}"
        )


@app.command()
@clear_errors
def inpaint(
    frames: Annotated[Path, typer.Option("--frames", help="The occplan.frames file to inpaint.")],
    model: Annotated[Path | None, typer.Option("--model", help="An occplan.model file (from `occplan train`).")] = None,
    fill: Annotated[
        FillChoice | None,
        typer.Option("--fill", help="Instead of a model: a non-learned fill of the scan (the floor row of Table 1)."),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The occplan.maps file to write.")] = Path("inpainted.h5"),
    split: SplitOpt = "test",  # type: ignore[assignment]
    device: Annotated[DeviceChoice, typer.Option("--device", help="auto = cuda when available.")] = "auto",  # type: ignore[assignment]
    bf16: Annotated[
        bool,
        typer.Option(
            "--bf16", help="bfloat16 autocast, kept only if its argmax agrees with fp32 on >= 99.5 % of pixels."
        ),
    ] = False,
    row: Annotated[
        str | None, typer.Option("--row", help="Row name of these maps in the tables [default: the model's name].")
    ] = None,
    force: Force = False,
) -> None:
    """Fill the unknown pixels of each scan with a trained model: an occplan.maps file (layer pred).

    Also measures the inference speed (batch 1, warm-up excluded) on this device; `occplan score`
    reports it in Table 1. An interrupted run resumes from its finished ranges of 256 frames
    (kept in `<out>.parts/` until the file is complete). `--fill nearest` writes the same kind
    of file from a non-learned fill (each unknown pixel takes the nearest seen class within 3 m).
    """
    if (model is None) == (fill is None):
        fail("give exactly one of --model FILE or --fill METHOD")
    if fill is not None:
        from stages.fill import fill_file

        if out.exists() and not force:
            fail(f"{out}: already exists; pass --force to replace it")
        with progress_bar(f"fill {fill.value}", 1, "frames") as update:
            n, fps = fill_file(frames, out, method=fill.value, split=split.value, force=force, progress=update)
        console.print(f"filled {n} frames ({fill.value}) -> {out} ({fps:.0f} FPS)")
        return
    from stages.models.pipeline import inpaint_file

    assert model is not None
    with progress_bar("inpaint", 1, "frames") as update:
        s = inpaint_file(
            model,
            frames,
            out,
            split=split.value,
            device=device.value,
            bf16=bf16,
            force=force,
            progress=update,
            row=row,
        )
    note = ""
    if s.resumed_frames:
        console.print(f"resumed an interrupted run: {s.resumed_frames} of {s.frames} frames were already inpainted")
    if s.bf16_agreement is not None:
        note = f"; bf16 argmax agreement {100 * s.bf16_agreement:.2f} % -> {'bf16' if s.bf16 else 'fp32 kept'}"
    console.print(f"inpainted {s.frames} frames -> {s.out} ({s.fps:.1f} FPS at batch 1 on {s.device}{note})")


@app.command()
@clear_errors
def clean(
    maps: Annotated[Path, typer.Argument(help="An occplan.maps file (from `occplan inpaint`).")],
    out: Annotated[Path, typer.Option("--out", help="The cleaned occplan.maps file to write.")],
    min_region_m2: Annotated[
        float | None,
        typer.Option("--min-region-m2", min=0.0, help="Smallest predicted region kept (m²) [default: a car, 9 m²]."),
    ] = None,
    force: Force = False,
) -> None:
    """Remove the speckle of predicted maps: every predicted region smaller than a car (of any
    class) takes the class around it; observed pixels never change.

    The cleaned maps are scored as their own row, "<model> + cleanup" (docs/models.md says
    what it changes and why it applies to every model alike).
    """
    from stages.postprocess import SPECK_M2, clean_maps_file

    area = SPECK_M2 if min_region_m2 is None else min_region_m2
    with progress_bar("clean", 1, "frames") as update:
        n, fps = clean_maps_file(maps, out, min_region_m2=area, force=force, progress=update)
    console.print(f"cleaned {n} maps -> {out} ({fps:.1f} FPS with the model's inference)")


LayerChoice = _choices("LayerChoice", ("lidar", "gt", "pred"))
ModeChoice = _choices("ModeChoice", ("argmax", "prob"))


@app.command()
@clear_errors
def drive(
    frames: Annotated[Path, typer.Option("--frames", help="The occplan.frames file to replay, in driving order.")],
    out: Annotated[
        Path, typer.Option("--out", help="The occplan.drive file to write (and OUT.md / OUT.json summaries).")
    ] = Path("drive.h5"),
    model: Annotated[
        Path | None, typer.Option("--model", help="A trained occplan.model: inpaint every scan (layer pred).")
    ] = None,
    fill: Annotated[
        FillChoice | None, typer.Option("--fill", help="Instead of a model: the non-learned fill (layer pred).")
    ] = None,
    layer: Annotated[
        LayerChoice | None,
        typer.Option(
            "--layer",
            help="Plan on the scan (lidar), the aggregated map (gt, an oracle) or the model's "
            "prediction (pred). Default: pred with --model or --fill, else lidar.",
        ),
    ] = None,  # fmt: skip
    mode: Annotated[
        ModeChoice,
        typer.Option(
            "--mode",
            help="argmax map, or prob: plan on the road probability (needs a model; "
            "docs/planning.md, uncertainty-aware planning).",
        ),
    ] = "argmax",  # type: ignore[assignment]  # fmt: skip
    warm_start: Annotated[
        bool, typer.Option("--warm-start/--no-warm-start", help="Reuse the previous plan while it still holds.")
    ] = True,
    split: SplitOpt = "all",  # type: ignore[assignment]
    first: Annotated[int | None, typer.Option("--first", help="First frame id to drive.")] = None,
    last: Annotated[int | None, typer.Option("--last", help="Last frame id to drive.")] = None,
    video: Annotated[
        Path | None, typer.Option("--video", help="Also write the drive as a video (.mp4, or .gif).")
    ] = None,
    still: Annotated[
        Path | None, typer.Option("--still", help="With --video: a PNG of one frame in the first turn window.")
    ] = None,
    device: Annotated[DeviceChoice, typer.Option("--device", help="auto = cuda when available.")] = "auto",  # type: ignore[assignment]
    force: Force = False,
) -> None:
    """Replay a sequence the way a car runs the pipeline: frame after frame, this frame's scan only.

    Per frame: the scan's BEV -> inpaint (with --model) -> drivable mask and skeleton -> local
    goal from the route -> Hybrid A* (reusing the previous plan while it holds). Reports, per
    turn event and overall: commitment distance (m before the turn's entry from which every
    plan takes the turn), stability (Frechet distance between consecutive plans), safety
    (plans crossing what GT knows is not drivable) and latency per stage against the 100 ms
    budget of a 10 Hz lidar, with 95 % intervals over turn events.
    """
    from rich.table import Table

    from stages.drive.online import DriveConfig
    from stages.drive.pipeline import drive_file, model_predictor, pm_text
    from stages.drive.video import DriveVideo
    from stages.planning.hybrid_astar import PlannerConfig

    if model is not None and fill is not None:
        fail("give at most one of --model and --fill")
    chosen = layer.value if layer is not None else ("pred" if (model or fill) else "lidar")
    if chosen == "pred" and model is None and fill is None:
        fail("--layer pred needs --model FILE or --fill METHOD")
    if chosen != "pred" and (model or fill):
        fail(f"--layer {chosen} plans on the frames file's own layer; drop --model / --fill")
    if mode.value == "prob" and chosen != "pred":
        fail("--mode prob needs a model's road probability (--model or --fill)")
    if out.exists() and not force:
        fail(f"{out}: already exists; pass --force to replace it")
    predictor, row = None, {"lidar": "OL", "gt": "GT"}.get(chosen, "")
    if model is not None:
        predictor, row = model_predictor(model, device.value)
    elif fill is not None:
        from stages.catalog import FILL_DISPLAY
        from stages.fill import FILLS
        from stages.io.artifacts import artifact_geometry

        m_per_px = artifact_geometry(frames).m_per_px
        method = FILLS[fill.value]
        predictor, row = (lambda scan: method(scan, m_per_px)), FILL_DISPLAY[fill.value]
    cfg = DriveConfig(layer=chosen, mode=mode.value, warm_start=warm_start, planner=PlannerConfig())
    writer = DriveVideo(video) if video is not None else None
    with progress_bar(f"drive {row} ({mode.value})", 1, "frames") as update:
        s = drive_file(frames, out, cfg, predictor=predictor, row=row, split=split.value, first=first, last=last,
                       force=force, progress=update, on_frame=writer.add if writer else None)  # fmt: skip
    sm = s.summary
    table = Table(title=f"drive {row} ({mode.value}) over {s.frames} frames of {frames.name}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    lat = sm["latency_ms"]  # type: ignore[index]
    for name, value in (
        ("turn events", f"{sm['turn_events']}"),
        ("commitment distance (m, mean ± 95 %)", pm_text(sm.get("commitment_m", {}))),  # type: ignore[arg-type]
        ("stability median / p95 (m)", f"{sm['stability_m']['median']:.2f} / {sm['stability_m']['p95']:.2f}"),  # type: ignore[index]
        ("unsafe plans (%)", f"{sm['unsafe_plans_pct']['value']:.1f}"),  # type: ignore[index]
        ("failed plans (%)", f"{sm['failed_pct']:.1f}"),
        *((f"latency {k} median / p95 / max (ms)", f"{v['median']:.1f} / {v['p95']:.1f} / {v['max']:.0f}")
          for k, v in lat.items()),  # type: ignore[union-attr]
        ("frames over 100 ms (%)", f"{sm['over_budget_pct']:.1f}"),
    ):  # fmt: skip
        table.add_row(name, value)
    console.print(table)
    console.print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.json')}")
    if writer is not None:
        where = writer.close()
        console.print(f"wrote the video {where}")
        if still is not None and writer.still is not None:
            from stages.viz import write_png

            still.parent.mkdir(parents=True, exist_ok=True)
            write_png(str(still), writer.still)
            console.print(f"wrote {still}")


@app.command()
@clear_errors
def reproduce(
    preset: Annotated[
        str, typer.Option("--preset", help="auto (paper with CUDA, else quick), quick or paper.")
    ] = "auto",
    kitti360: Annotated[
        Path | None, typer.Option("--kitti360", help="A real KITTI-360 root (default: the synthetic town).")
    ] = None,
    data: Annotated[Path, typer.Option("--data", help="Folder for frames, maps and plan files.")] = Path("data"),
    models: Annotated[Path, typer.Option("--models", help="Folder for the trained models.")] = Path("models"),
    results: Annotated[Path, typer.Option("--results", help="Folder for tables, figures and README.")] = Path(
        "results"
    ),
    workers: Annotated[int, typer.Option("--workers", min=1, max=64, help="Render worker processes.")] = 2,
    device: Annotated[DeviceChoice, typer.Option("--device", help="auto = cuda when available.")] = "auto",  # type: ignore[assignment]
    synth_frames: Annotated[
        int | None, typer.Option("--synth-frames", min=10, help="Scans per synthetic sequence (default: the preset's).")
    ] = None,
    heldout_frames: Annotated[
        int | None, typer.Option("--heldout-frames", min=10, help="Scans of the held-out synthetic sequence.")
    ] = None,
    azimuth_res_deg: Annotated[
        float | None, typer.Option("--azimuth-res-deg", min=0.05, max=5.0, help="Synthetic lidar azimuth step (deg).")
    ] = None,
    size_px: Annotated[int, typer.Option("--size-px", min=32, max=2048, help="BEV image side (px).")] = 256,
    m_per_px: Annotated[float, typer.Option("--m-per-px", min=0.05, max=2.0, help="BEV resolution (m/px).")] = 0.4,
    epochs: Annotated[int | None, typer.Option("--epochs", min=1, help="Override the preset's epochs.")] = None,
    fps_runs: Annotated[int, typer.Option("--fps-runs", min=1, help="Single-frame runs timed for FPS.")] = 20,
    ablations: Annotated[
        bool,
        typer.Option(
            "--ablations",
            help="Instead of the tables: ablations of ours, 3 seeds of ours and Pix2PixHD, and cleaned maps "
            "(results/ablations.md; what `make reproduce-ablations` runs, about an hour more on 2 CPU cores).",
        ),
    ] = False,
    seeds: Annotated[
        int, typer.Option("--seeds", min=1, max=3, help="With --ablations: seeds of Ours and Pix2PixHD (each ~5 min).")
    ] = 3,
    force: Annotated[bool, typer.Option("--force", help="Rerun every step, up to date or not.")] = False,
) -> None:
    """The paper's experiment end to end (what `make reproduce-table1` runs).

    synth (without KITTI-360) -> render seqs 0, 2, 3 and the held-out seq 9 -> train every
    model -> inpaint the test splits (and seq 9), plus the non-learned fill -> plan every row
    -> score -> `results/` (Tables 1 and 2 with intervals, differences, figures, `heldout.md`,
    and a README naming machine, preset, seeds, data, commit and the time of each stage).
    Each step is skipped when what it wrote is still what the same call on the same inputs
    writes, so an interrupted run resumes.
    """
    from occplan_cli.ablations import run_ablations
    from occplan_cli.reproduce import ReproduceOptions, run_reproduce

    if preset not in ("auto", *PRESET_NAMES):
        fail(f"--preset must be auto, {', '.join(PRESET_NAMES)}, not {preset!r}")
    if preset == "auto":
        import torch

        preset = "paper" if torch.cuda.is_available() else "quick"
    (run_ablations if ablations else run_reproduce)(
        ReproduceOptions(
            preset=preset, kitti360=kitti360, data=data, models=models, results=results, force=force, workers=workers,
            device=device.value, synth_frames=synth_frames, heldout_frames=heldout_frames,
            azimuth_res_deg=azimuth_res_deg, size_px=size_px, m_per_px=m_per_px, epochs=epochs, fps_runs=fps_runs,
            seeds=seeds,
        )
    )  # fmt: skip


def main() -> None:
    app()
