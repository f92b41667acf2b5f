"""The ``occplan`` command: thin commands over :mod:`stages`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from occplan_cli.common import SYNTHETIC_ROOT, clear_errors, console, fail, progress_bar, resolve_root
from stages import __version__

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


def _synth(root: Path, seq: int, frames: int | None, seed: int | None, azimuth_res_deg: float | None) -> None:
    from dataclasses import replace

    from stages.synth.generate import default_spec, generate_sequence

    spec = default_spec(seq)
    if frames is not None:
        spec = replace(spec, n_frames=frames)
    if seed is not None:
        spec = replace(spec, seed=seed)
    if azimuth_res_deg is not None:
        spec = replace(spec, lidar=replace(spec.lidar, azimuth_res_deg=azimuth_res_deg))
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
    force: Force = False,
) -> None:
    """Generate the synthetic town as a KITTI-360 copy (calibration, poses, scans, static windows).

    A procedural town (roads 6-12 m wide with curves, T- and 4-way junctions and dead ends,
    buildings, walls, fences, poles, signs, trees, parked cars) is scanned by a simulated
    Velodyne HDL-64E along a route that turns left and right. Deterministic for a seed.
    """
    from stages.synth.generate import is_complete

    if is_complete(out, seq) and not force:
        fail(f"{out}: synthetic sequence {seq} already exists; pass --force to generate it again")
    _synth(out, seq, frames, seed, azimuth_res_deg)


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

    data_root, source = resolve_root(root, seq)
    if source == "synthetic" and not is_complete(data_root, seq):
        console.print(
            "no KITTI-360 copy configured (--root, $KITTI360_DATASET, data/KITTI-360): "
            f"generating the synthetic town's sequence {seq} in {data_root} first"
        )
        _synth(data_root, seq, None, None, None)
    out = out or Path(f"data/frames_seq{seq:02d}.h5")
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
        int,
        typer.Option("--figure", help="With --plan: 3 = the grid of every layer; 1 = OL and the first model (Fig. 1)."),
    ] = 3,
) -> None:
    """Draw one frame: OL and GT side by side in the KITTI-360 palette, ego (white) and goal (green) marked.

    With `--plan`, draw the paper's figure instead: a column per planned layer, rows = semantic
    map, skeleton with waypoints (blue), planned path (blue nodes, start pink, goal green).
    """
    from stages.io.artifacts import geometry_of
    from stages.io.frames import open_frames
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
        title = f"{frames_file.name}  frame {int(ids[i])}  split {split}  " + (
            f"turn {turn} (hard)" if turn >= 0 else "straight (easy)"
        )
        if not plan_file:
            img = frame_pair_figure(f["lidar"][i], f["gt"][i], geom, f["goal_px"][i], title, scale)
        elif figure not in (1, 3):
            fail("--figure must be 1 or 3")
        else:
            img = _plan_picture(plan_file, int(ids[i]), title, scale, figure)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_png(str(output), img)
    console.print(f"wrote {output} ({img.shape[1]}x{img.shape[0]} px)")


MapFile = Annotated[
    Path, typer.Option("--map", help="An occplan.frames file (layers lidar, gt) or an occplan.maps file (layer pred).")
]
Layers = Annotated[
    list[str] | None, typer.Option("--layer", help="Layer to process (repeatable). Default: every layer of the file.")
]
SplitOpt = Annotated[str, typer.Option("--split", help="Frames to process: all, train, val or test.")]


def _check_split(split: str) -> str | None:
    if split not in ("all", "train", "val", "test"):
        fail(f"--split must be all, train, val or test, not {split!r}")
    return None if split == "all" else split


@app.command()
@clear_errors
def skeletonize(
    map_file: MapFile,
    layer: Layers = None,
    split: SplitOpt = "all",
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
        mean_branches = skeletonize_file(
            map_file, out, layers=layer, split=_check_split(split), force=force, progress=update
        )
    per_layer = ", ".join(f"{k} {v:.2f}" for k, v in mean_branches.items())
    console.print(f"skeletons -> {out}\n  mean branch count per frame: {per_layer}")


@app.command()
@clear_errors
def plan(
    map_file: MapFile,
    layer: Layers = None,
    split: SplitOpt = "all",
    profile: Annotated[
        str,
        typer.Option(
            "--profile",
            help="default (5.5 m turning radius, 2 m wide car, Dijkstra+Dubins heuristic) "
            "or paper (the authors' constants).",
        ),
    ] = "default",
    skeleton: Annotated[
        Path | None,
        typer.Option(
            "--skeleton", help="Skeleton file to use. Default: FILE.skeleton.h5 when it exists, else computed."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Output file. Default: FILE.plan.h5 beside the map.")
    ] = None,
    force: Force = False,
) -> None:
    """Plan a dynamically feasible path (Hybrid A*) from the ego to each frame's local goal.

    The local goal is the waypoint nearest the frame's evaluation goal; the start is the ego
    (image centre, heading up). A failed plan is recorded with its status (no_path,
    start_blocked, goal_blocked, no_road, node_limit), never an error.
    """
    from stages.planning.hybrid_astar import PROFILES
    from stages.planning.pipeline import default_out, plan_file

    if profile not in PROFILES:
        fail(f"--profile must be one of {', '.join(PROFILES)}, not {profile!r}")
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
            profile=profile,
            split=_check_split(split),
            force=force,
            progress=update,
        )
    lines = [f"planned {s.frames} frames x {len(s.layers)} layers ({profile} profile) -> {out}"]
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
        Path, typer.Option("--out", help="Folder for score.h5, table1/2 (.md .csv .json .tex), figures/.")
    ] = Path("results"),
    split: SplitOpt = "test",
    force: Force = False,
) -> None:
    """Score each layer's paths against the GT paths of the same frames: the paper's Tables 1 and 2.

    Metrics: discrete Frechet distance (px), average angle difference (deg), branch accuracy
    (raw and capped at 100 %), frames planned ahead per turn, path length (%), failed plans,
    and the model's inference FPS. A failed plan is scored as the start pose alone. Writes
    per-frame scores, both tables in four formats, and a figure per turn event.
    """
    from rich.table import Table

    from stages.metrics.pipeline import TABLE1_COLS, score_plans
    from stages.metrics.score import COLUMNS
    from stages.metrics.tables import table_cells

    if (out / "score.h5").exists() and not force:
        fail(f"{out / 'score.h5'}: already exists; pass --force to replace it")
    s = score_plans([*plans, *(more_plans or [])], out, split=split, force=force)
    _, cells = table_cells(s.table1, TABLE1_COLS, False)
    short = ["Model", "Frechet px", "AAD deg", "Branch %", "Branch<=100 %", "Ahead #", "Length %", "Failed %", "FPS"]
    table = Table(title=f"Table 1 ({split} split)", show_lines=False)
    for h in short:
        table.add_column(h, justify="right" if h != "Model" else "left")
    for row in cells:
        table.add_row(*[f"[bold]{t}[/]" if b else t for t, b in row])
    console.print(table)
    for note in s.notes:
        console.print(f"[yellow]note:[/] {note}")
    n_ev = s.table1.get("GT", {}).get("turn_events", 0)
    console.print(
        f"wrote {out}/score.h5, table1 and table2 (.md .csv .json .tex), {len(s.figures)} turn figures "
        f"({n_ev} turn events; '{COLUMNS['ahead_frames'][0]}' for GT is the upper bound)"
    )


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
    model: Annotated[str, typer.Option("--model", help="ours, pix2pix, pix2pixhd or deepfillv2.")],
    frames: Annotated[
        list[Path],
        typer.Option("--frames", help="occplan.frames files to train on (their train split; val for validation)."),
    ],
    more_frames: Annotated[
        list[Path] | None, typer.Argument(help="More frames files (after --frames).", show_default=False)
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The occplan.model file to write.")] = Path("models/model.h5"),
    preset: Annotated[
        str, typer.Option("--preset", help="quick (CPU-sized, 128 px, 6 epochs) or paper (200 epochs, 256 px).")
    ] = "quick",
    epochs: Annotated[
        int | None, typer.Option("--epochs", min=1, help="Epochs (half constant lr, half linear decay).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Images per step (per process).")
    ] = None,
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")] = "auto",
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
    from stages.models.registry import MODELS, PRESETS

    if model not in MODELS:
        fail(f"--model must be one of {', '.join(MODELS)}, not {model!r}")
    if preset not in PRESETS:
        fail(f"--preset must be one of {', '.join(PRESETS)}, not {preset!r}")
    files = [*frames, *(more_frames or [])]
    with progress_bar(f"train {model}", 1, "images") as update:
        s = train_model(
            model, files, out, preset=preset, epochs=epochs, batch_size=batch_size, device=device, resume=resume,
            run_dir=run_dir, seed=seed, force=force, progress=lambda d, t, _: update(d, t), on_epoch=_epoch_line,
            checkpoint_every_s=60.0 * checkpoint_minutes,
            on_resumed=lambda p: console.print(f"continuing from the checkpoint {p}"),
        )  # fmt: skip
    if s.main_process:
        val = s.last.get("val_road_iou_unknown", float("nan"))
        miou = s.last.get("val_miou_unknown", float("nan"))
        console.print(
            f"trained {model} ({s.params:,} generator parameters) on {s.train_frames} frames for {s.epochs_run} epochs "
            f"in {s.seconds:.0f} s ({s.images_per_s:.1f} images/s) -> {s.out}\n"
            f"  val (pixels unknown to the scan): road IoU {val:.3f}, mIoU {miou:.3f}"
        )


@app.command()
@clear_errors
def inpaint(
    model: Annotated[Path, typer.Option("--model", help="An occplan.model file (from `occplan train`).")],
    frames: Annotated[Path, typer.Option("--frames", help="The occplan.frames file to inpaint.")],
    out: Annotated[Path, typer.Option("--out", help="The occplan.maps file to write.")] = Path("inpainted.h5"),
    split: SplitOpt = "test",
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda.")] = "auto",
    bf16: Annotated[
        bool,
        typer.Option(
            "--bf16", help="bfloat16 autocast, kept only if its argmax agrees with fp32 on >= 99.5 % of pixels."
        ),
    ] = False,
    force: Force = False,
) -> None:
    """Fill the unknown pixels of each scan with a trained model: an occplan.maps file (layer pred).

    Also measures the inference speed (batch 1, warm-up excluded) on this device; `occplan score`
    reports it in Table 1. An interrupted run resumes from its finished ranges of 256 frames
    (kept in `<out>.parts/` until the file is complete).
    """
    from stages.models.pipeline import inpaint_file

    with progress_bar("inpaint", 1, "frames") as update:
        s = inpaint_file(
            model,
            frames,
            out,
            split=_check_split(split) or "all",
            device=device,
            bf16=bf16,
            force=force,
            progress=update,
        )
    note = ""
    if s.resumed_frames:
        console.print(f"resumed an interrupted run: {s.resumed_frames} of {s.frames} frames were already inpainted")
    if s.bf16_agreement is not None:
        note = f"; bf16 argmax agreement {100 * s.bf16_agreement:.2f} % -> {'bf16' if s.bf16 else 'fp32 kept'}"
    console.print(f"inpainted {s.frames} frames -> {s.out} ({s.fps:.1f} FPS at batch 1 on {s.device}{note})")


def _plan_picture(plan_files: list[Path], frame_id: int, title: str, scale: int, figure: int) -> np.ndarray:
    """Fig. 3: a column per layer of every plan file (OL, GT, then models). Fig. 1: lidar BEV,
    the first model's map, its skeleton with waypoints, its path (GT stands in without a model)."""
    from stages.planning.pipeline import plan_panels
    from stages.viz import figure1, plan_figure

    panels, geom = [], None
    for pf in plan_files:
        got, geom = plan_panels(pf, frame_id)
        if got is None:
            fail(f"{pf}: has no plan for frame {frame_id}")
        panels += got
    order = {"lidar": 0, "gt": 1}
    panels.sort(key=lambda p: order.get(p.layer, 2))
    if figure == 3:
        return plan_figure(panels, geom, title, scale)
    models = [p for p in panels if p.layer == "pred"] or [p for p in panels if p.layer == "gt"]
    lidar = [p for p in panels if p.layer == "lidar"]
    if not lidar or not models:
        fail("--figure 1 needs the frames' plan file (OL) and a model's (or the GT) plan")
    return figure1(lidar[0], models[0], geom, title, scale)


def main() -> None:
    app()
