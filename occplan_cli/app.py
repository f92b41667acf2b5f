"""The ``occplan`` command: options, progress and printing over :mod:`stages`.

Each command parses its options, calls one function of :mod:`stages` and prints what it
returned. Imports of the stages happen inside the commands, so ``occplan --help`` does not
load torch.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from occplan_cli.common import (
    SYNTHETIC_ROOT,
    OneLineErrors,
    clear_errors,
    console,
    fail,
    log_step,
    progress_bar,
    refuse_existing,
    refuse_overlap,
    resolve_root,
    resolve_semantickitti_root,
)
from stages import __version__
from stages.core.catalog import (
    DatasetName,
    DeviceName,
    FillName,
    LayerName,
    MaskRuleName,
    ModeName,
    PresetName,
    ProfileName,
    SplitName,
    StorageName,
    StudyName,
    StyleName,
)

if TYPE_CHECKING:
    from rich.table import Table

    from stages.core.calibration import RiskCalibration
    from stages.experiment.spec import RunOptions

app = typer.Typer(
    name="occplan",
    help=(
        "Plan paths through occluded urban space. Each subcommand reads and writes HDF5 artifacts, "
        "so every stage can be rerun on its own. Start with `occplan render --seq 0`: without a "
        "KITTI-360 copy it renders the built-in synthetic town."
    ),
    no_args_is_help=True,
    cls=OneLineErrors,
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
Device = Annotated[DeviceName, typer.Option("--device", help="auto = cuda when available.")]
Workers = Annotated[
    int, typer.Option("--workers", min=1, max=64, help="Worker processes (results do not depend on it).")
]


def _table(title: str, header: list[str], rows: list[list[str]]) -> Table:
    """A rich table whose first column is left-aligned and the others right-aligned."""
    from rich.table import Table

    table = Table(title=title)
    for i, h in enumerate(header):
        table.add_column(h, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    return table


def _synth(
    root: Path, seq: int, frames: int | None, seed: int | None, azimuth_res_deg: float | None, style: str | None,
    layout: str = "kitti360",
) -> None:  # fmt: skip
    from stages.synth.generate import generate_semantickitti_sequence, generate_sequence, sequence_spec

    spec = sequence_spec(seq, frames=frames, seed=seed, azimuth_res_deg=azimuth_res_deg, style=style)
    write = generate_semantickitti_sequence if layout == "semantickitti" else generate_sequence
    with progress_bar(f"synth seq {seq}", spec.n_frames, "scans") as update:
        s = write(root, seq, spec, progress=update)
    files = ("per-scan labels" if layout == "semantickitti"
             else f"{s.frames_without_pose} without pose, {s.windows} static windows")  # fmt: skip
    console.print(f"synthetic sequence {seq} ({layout} layout): {s.frames} scans ({s.points_per_scan:,.0f} points "
                  f"each), {files}, {s.route_m:.0f} m of driving, {s.seconds:.1f} s -> {root}")  # fmt: skip


@app.command()
@clear_errors
def synth(
    seq: Seq = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help=f"Root of the copy to write. Default: {SYNTHETIC_ROOT} (KITTI-360's layout), "
            "data/synthetic/SemanticKITTI (SemanticKITTI's).",
        ),
    ] = None,  # fmt: skip
    frames: Annotated[
        int | None,
        typer.Option(
            "--frames",
            min=10,
            help="Scans to simulate (default: the sequence's embedded town, about the "
            "paper's Table 3 count for seqs 0, 2, 3, 1,000 for others).",
        ),
    ] = None,  # fmt: skip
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
    ] = None,  # fmt: skip
    style: Annotated[
        StyleName | None,
        typer.Option(
            "--style",
            help="Town style: mixed (each street inner-city or suburb; the default), inner-city (parked cars "
            "lining wide streets, closed facades) or suburb (narrower streets, houses behind front gardens).",
        ),
    ] = None,
    layout: Annotated[
        DatasetName,
        typer.Option(
            "--layout",
            help="kitti360 (calibration, poses, scans, static windows) or semantickitti (sequences/NN/: "
            "scans, per-scan labels, calib.txt with the rig's Tr, poses.txt): the same drive either way.",
        ),
    ] = "kitti360",  # fmt: skip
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
    from stages.io.semantickitti import SequencePaths
    from stages.synth.generate import is_complete

    if layout == "semantickitti":
        root = out or SYNTHETIC_ROOT.with_name("SemanticKITTI")
        exists = SequencePaths(root, seq).folder.exists()
    else:
        root = out or SYNTHETIC_ROOT
        exists = is_complete(root, seq)
    if exists and not force:
        fail(f"{root}: synthetic sequence {seq} already exists; pass --force to generate it again")
    _synth(root, seq, frames, seed, azimuth_res_deg, style, layout)


@app.command()
@clear_errors
def render(
    seq: Seq = 0,
    dataset: Annotated[
        DatasetName,
        typer.Option(
            "--dataset",
            help="kitti360 (its layout: a real copy or the synthetic town) or semantickitti (its "
            "sequences/NN/ layout: per-scan labels; GT aggregates the labelled scans 100 either side, "
            "moving objects left out).",
        ),
    ] = "kitti360",  # fmt: skip
    root: Annotated[
        Path | None,
        typer.Option(
            "--root",
            help="The dataset's root. KITTI-360: $KITTI360_DATASET, then data/KITTI-360, else the synthetic "
            "town (generated when missing). SemanticKITTI (the folder holding sequences/): "
            "$SEMANTICKITTI_DATASET, then data/SemanticKITTI.",
        ),
    ] = None,  # fmt: skip
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output occplan.frames file. Default: data/frames_seqNN.h5 (SemanticKITTI: data/frames_skNN.h5).",
        ),
    ] = None,
    size_px: Annotated[int, typer.Option("--size-px", min=32, max=2048, help="BEV image side in pixels.")] = 256,
    m_per_px: Annotated[
        float,
        typer.Option(
            "--m-per-px", min=0.05, max=2.0, help="BEV resolution in metres per pixel (0.4 m/px x 256 px = 102.4 m)."
        ),
    ] = 0.4,  # fmt: skip
    label_radius_m: Annotated[
        float,
        typer.Option(
            "--label-radius-m",
            min=0.01,
            max=5.0,
            help="KITTI-360: a scan point takes the label of the nearest aggregated point within this "
            "distance, else it is unlabeled (SemanticKITTI labels its scans itself).",
        ),
    ] = 0.5,  # fmt: skip
    first: Annotated[
        int | None, typer.Option("--first", help="First frame id to render (splits and turns use the frames rendered).")
    ] = None,
    last: Annotated[int | None, typer.Option("--last", help="Last frame id to render.")] = None,
    scan_memory_s: ScanMemoryS = 0.0,
    workers: Workers = 1,
    force: Force = False,
) -> None:
    """Render a sequence into BEV image pairs: the single scan (OL, input) and the aggregated map (GT, target).

    Each frame is ego-centred and heading-up. Besides the images the file holds the pose,
    the train/val/test split (no location shared between splits), turn events with their
    hard/easy label, and the evaluation goal of every frame.

    An interrupted run resumes: finished ranges of 128 frames are kept in `<out>.parts/` until
    the file is complete, and the same command picks up there.
    """
    from stages.core.geometry import BevGeometry
    from stages.io.frames import frames_path
    from stages.pipelines.render import render_sequence
    from stages.render.semantickitti import SemanticKittiConfig
    from stages.render.sequence import RenderConfig
    from stages.synth.generate import is_complete

    cfg: RenderConfig | SemanticKittiConfig
    if dataset == "semantickitti":
        data_root, source, cfg = resolve_semantickitti_root(root), "semantickitti", SemanticKittiConfig()
    else:
        (data_root, source), cfg = resolve_root(root), RenderConfig(label_radius_m=label_radius_m)
    target = out or frames_path(seq, dataset=dataset)
    refuse_overlap({"--out": target}, {})
    refuse_existing(target, force)
    if source == "synthetic" and not is_complete(data_root, seq):
        console.print("no KITTI-360 copy configured (--root, $KITTI360_DATASET, data/KITTI-360): "
                      f"generating the synthetic town's sequence {seq} in {data_root} first")  # fmt: skip
        _synth(data_root, seq, None, None, None, None)
    with progress_bar(f"render seq {seq}") as update:
        s = render_sequence(data_root, seq, target, geom=BevGeometry(size_px=size_px, m_per_px=m_per_px), cfg=cfg,
                            workers=workers, first=first, last=last, force=force, source=source,
                            progress=update, scan_memory_s=scan_memory_s)  # fmt: skip
    if s.resumed_frames:
        console.print(f"resumed an interrupted run: {s.resumed_frames} of {s.frames} frames were already rendered")
    splits = ", ".join(f"{k} {v}" for k, v in s.split_counts.items())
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
    ] = None,  # fmt: skip
    figure: Annotated[
        int,
        typer.Option(
            "--figure",
            min=1,
            max=3,
            help="With --plan: 3 = the grid of every layer; 1 = OL and the first model (Fig. 1).",
        ),
    ] = 3,  # fmt: skip
) -> None:
    """Draw one frame: OL and GT side by side in the KITTI-360 palette, ego (white) and goal (green) marked.

    With `--plan`, draw the paper's figure instead: a column per planned layer, rows = semantic
    map, skeleton with waypoints (blue), planned path (blue nodes, start pink, goal green).
    """
    refuse_overlap({"-o": output}, {"FRAMES": frames_file, "--plan": plan_file})
    if output.is_dir() or output.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        fail(f"{output}: is not a .png (or .jpg) file to write the picture to")
    from stages.pipelines.figures import frame_picture
    from stages.viz import write_png

    if figure not in (1, 3):
        fail(f"--figure must be 1 or 3, not {figure}")
    img = frame_picture(frames_file, frame=frame, index=index, turn=turn, scale=scale, plan_files=plan_file,
                        figure=figure)  # fmt: skip
    output.parent.mkdir(parents=True, exist_ok=True)
    write_png(str(output), img)
    console.print(f"wrote {output} ({img.shape[1]}x{img.shape[0]} px)")


@app.command()
@clear_errors
def stats(
    frames_file: Annotated[
        Path | None, typer.Argument(help="An occplan.frames file (synthetic or real KITTI-360).")
    ] = None,
    split: Annotated[SplitName, typer.Option("--split", help="Frames to count (all = every frame).")] = "all",
    every: Annotated[
        int, typer.Option("--every", min=1, help="Count every N-th frame (neighbours are near copies).")
    ] = 1,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the fractions as JSON here.")] = None,
    semantickitti: Annotated[
        Path | None,
        typer.Option(
            "--semantickitti",
            help="Instead of FRAMES: a SemanticKITTI root; each class's share of sequence --seq's labelled "
            "points, next to the dataset's published share.",
        ),
    ] = None,  # fmt: skip
    seq: Annotated[int, typer.Option("--seq", min=0, max=99, help="With --semantickitti: the sequence.")] = 8,
) -> None:
    """Class fractions of the aggregated map (GT) and the scan (OL), next to real KITTI-360.

    Each fraction is a class's share of the BEV window's pixels, averaged over frames. The
    reference column is real KITTI-360 (seq 0, one street, the 15 public frames) in the same
    window; `band` is what the synthetic default town is kept within (docs/data.md; red:
    outside it). Run it on a render of your own KITTI-360 copy to compare.

    With --semantickitti: each class's share of a sequence's labelled points (every N-th scan),
    next to SemanticKITTI's published share over sequences 00-10 (semantic-kitti-api,
    config/semantic-kitti.yaml, `content`).
    """
    if semantickitti is not None:
        if frames_file is not None:
            fail("give FRAMES or --semantickitti, not both")
        _point_stats(semantickitti, seq, every, json_out)
        return
    if frames_file is None:
        fail("give an occplan.frames file (FRAMES) or --semantickitti DIR")
    refuse_overlap({"--json": json_out}, {"FRAMES": frames_file})
    import json

    from stages.pipelines.render import frames_statistics
    from stages.render.stats import statistics_rows

    with progress_bar("stats") as update:
        fractions, n = frames_statistics(frames_file, split=split, every=every, progress=update)
    rows = [[r.layer_name, r.group, f"[red]{r.fraction:.3f}[/]" if r.outside_band else f"{r.fraction:.3f}",
             r.reference_text, r.band_text] for r in statistics_rows(fractions)]  # fmt: skip
    title = f"{frames_file.name}: class fractions over {n} frames ({split}); GT = aggregated map"
    console.print(_table(title, ["layer", "class", "fraction", "KITTI-360 seq 0", "band"], rows))
    if json_out is not None:
        from stages.io.artifacts import write_text_atomic

        write_text_atomic(json_out, json.dumps({"frames_file": str(frames_file), "frames": n, "fractions": fractions},
                                               indent=1))  # fmt: skip
        console.print(f"wrote {json_out}")


def _point_stats(root: Path, seq: int, every: int, json_out: Path | None) -> None:
    import json

    from stages.pipelines.render import semantickitti_point_counts
    from stages.render.stats import point_share_rows

    with progress_bar("point stats", unit="scans") as update:
        counts, scans = semantickitti_point_counts(root, seq, every=every, progress=update)
    share_rows = point_share_rows(counts)
    rows = [[str(r.raw_id), r.name, f"{100 * r.share:.3f}", f"{100 * r.published:.3f}",
             "-" if math.isnan(r.ratio) else f"{r.ratio:.2f}"] for r in share_rows]  # fmt: skip
    title = f"SemanticKITTI seq {seq:02d}: share of {int(counts.sum()):,} labelled points in {scans} scans"
    console.print(_table(title, ["id", "class", "share (%)", "published, 00-10 (%)", "ratio"], rows))
    if json_out is not None:
        from stages.io.artifacts import write_text_atomic

        doc = {
            "root": str(root),
            "seq": seq,
            "scans": scans,
            "points": int(counts.sum()),
            "shares": {r.name: {"id": r.raw_id, "share": r.share, "published": r.published} for r in share_rows},
        }
        write_text_atomic(json_out, json.dumps(doc, indent=1))  # fmt: skip
        console.print(f"wrote {json_out}")


MapFile = Annotated[
    Path, typer.Option("--map", help="An occplan.frames file (layers lidar, gt) or an occplan.maps file (layer pred).")
]
Layers = Annotated[
    list[str] | None, typer.Option("--layer", help="Layer to process (repeatable). Default: every layer of the file.")
]
Split = Annotated[SplitName, typer.Option("--split", help="Frames to process (all = every frame).")]
MaskRule = Annotated[
    MaskRuleName,
    typer.Option(
        "--mask",
        help="fixed: odd (centred) closing kernels, and nothing the scan saw as non-road becomes drivable "
        "(not by the closing, the hole filling, the ego disc or a model's map). legacy: the mask before "
        "issue 24 (even kernels that grow it right and down), for ablations.",
    ),
]  # fmt: skip
Mode = Annotated[
    ModeName,
    typer.Option(
        "--mode",
        help="argmax: plan on the layer's road mask. risk: bound the chance that the car's box is off "
        "the road -- tightly over the first 10 m it will drive before replanning, loosely beyond -- "
        "and prefer sure, wide road (docs/planning.md, risk-aware planning). On lidar and gt the "
        "chance is 0 or 1.",
    ),
]  # fmt: skip
ScanMemoryS = Annotated[
    float,
    typer.Option(
        "--scan-memory-s",
        min=0.0,
        max=10.0,
        help="Fill each scan with what the scans of this many seconds before saw, moved by the car's own "
        "odometry (the blind ring around the lidar, the shadows of parked cars); a seen obstacle stays one. "
        "0: off (docs/sim.md, scan memory).",
    ),
]  # fmt: skip
Calibration = Annotated[
    Path | None,
    typer.Option(
        "--calibration",
        help="With --mode risk on a model's maps: the occplan.calibration file (`occplan calibrate`) that "
        "turns its road probability into a chance. Without it the probability is taken as it is.",
    ),
]  # fmt: skip


@app.command()
@clear_errors
def skeletonize(
    map_file: MapFile,
    layer: Layers = None,
    split: Split = "all",
    out: Annotated[
        Path | None, typer.Option("--out", help="Output file. Default: FILE.skeleton.h5 beside the map.")
    ] = None,
    mask: MaskRule = "fixed",
    force: Force = False,
) -> None:
    """Road mask -> Zhang skeleton -> waypoints, for every frame and layer of a map file.

    The road (id 7) plus the ego's blind circle is closed (dilate then erode with centred
    squares: 5.2 / 4.4 m for the sparse scan, 2.0 / 2.0 m for dense maps), small holes are
    filled and only the part the car can reach is kept; what the scan saw as non-road (and,
    on GT, what GT knows is not road) stays an obstacle. Its skeleton's junctions and ends
    are the waypoints. The road arms (roads leaving rings of 15-45 m about the car, at least a
    car wide) are the branches the scoring matches against GT's; the skeleton's branch count
    (the paper's) is kept beside them.
    """
    refuse_overlap({"--out": out}, {"--map": map_file})
    from stages.pipelines.plan import default_out, skeletonize_file

    target = out or default_out(map_file, "skeleton")
    refuse_existing(target, force)
    with progress_bar("skeletonize", unit="maps") as update:
        mean_arms = skeletonize_file(map_file, target, layers=layer, split=split, rule=mask, force=force,
                                     progress=update)  # fmt: skip
    per_layer = ", ".join(f"{k} {v:.2f}" for k, v in mean_arms.items())
    console.print(f"skeletons -> {target}\n  mean road arms per frame (every ring): {per_layer}")


@app.command()
@clear_errors
def plan(
    map_file: MapFile,
    layer: Layers = None,
    split: Split = "all",
    profile: Annotated[
        ProfileName,
        typer.Option(
            "--profile",
            help="default (5.5 m turning radius, 2 m wide car, Dijkstra+Dubins heuristic) "
            "or paper (the authors' constants).",
        ),
    ] = "default",  # fmt: skip
    skeleton: Annotated[
        Path | None,
        typer.Option(
            "--skeleton", help="Skeleton file to use. Default: FILE.skeleton.h5 when it exists, else computed."
        ),
    ] = None,  # fmt: skip
    out: Annotated[
        Path | None, typer.Option("--out", help="Output file. Default: FILE.plan.h5 beside the map.")
    ] = None,
    mode: Mode = "argmax",
    mask: MaskRule = "fixed",
    calibration: Calibration = None,
    row: Annotated[
        str | None,
        typer.Option(
            "--row",
            help="Row name of a maps file's plans in the tables [default: the maps' row; in "
            "--mode risk with ', risk-aware' added, so both modes can be scored side by side].",
        ),
    ] = None,  # fmt: skip
    workers: Workers = 1,
    force: Force = False,
) -> None:
    """Plan a dynamically feasible path (Hybrid A*) from the ego to each frame's local goal.

    The local goal is the waypoint nearest the frame's evaluation goal; the start is the ego
    (image centre, heading up). A failed plan is recorded with its status (no_path,
    start_blocked, goal_blocked, no_road, node_limit, goal_at_start), never an error. A
    skeleton file is used only when it was made with the same --mask.
    """
    refuse_overlap({"--out": out}, {"--map": map_file, "--skeleton": skeleton, "--calibration": calibration})
    from stages.pipelines.plan import default_out, plan_file, skeleton_mask_rule

    target = out or default_out(map_file, "plan")
    refuse_existing(target, force)
    from stages.planning.modes import calibrated_modes, mode_spec, skeleton_modes

    spec = mode_spec(mode)
    if calibration is not None and not spec.takes_calibration:
        fail(f"--calibration is read by --mode {calibrated_modes()} only")
    cal = _read_calibration(calibration)
    if spec.takes_calibration and cal is None:
        console.print(f"--mode {mode} without --calibration: a model's road probability is read as it gives it "
                      "(`occplan calibrate` fits it on val)")  # fmt: skip
    if skeleton is not None and spec.traces_own_skeleton:
        fail(f"--skeleton is read by --mode {skeleton_modes()} only: --mode {mode} traces its skeleton on its own set")
    beside = default_out(map_file, "skeleton")
    if skeleton is None and not spec.traces_own_skeleton and beside.exists() and skeleton_mask_rule(beside) == mask:
        skeleton = beside  # one made with another --mask is not this plan's: computed instead
    with progress_bar("plan", unit="plans") as update:
        s = plan_file(map_file, target, layers=layer, skeleton_file=skeleton, profile=profile, split=split,
                      mode=mode, rule=mask, calibration=cal, row=row, force=force, workers=workers,
                      progress=update)  # fmt: skip
    lines = [f"planned {s.frames} frames x {len(s.layers)} layers ({profile} profile, {mode} mode) -> {target}"]
    if s.used_skeleton_file:
        lines.append(f"  skeletons from {skeleton}")
    for name, counts in s.layers.items():
        st = ", ".join(f"{k} {v}" for k, v in counts.items())
        lines.append(f"  {name}: {st}; median {s.median_ms[name]:.1f} ms a plan")
    console.print("\n".join(lines))


def _read_calibration(path: Path | None) -> RiskCalibration | None:
    if path is None:
        return None
    from stages.io.calibration import read_calibration

    return read_calibration(path)[0]


#: The maps files ``calibrate`` and ``reliability`` read, and how many of their frames.
ModelMaps = Annotated[
    list[Path], typer.Option("--maps", help="occplan.maps files of one model (repeatable), with road_prob.")
]
MaxFrames = Annotated[
    int, typer.Option("--max-frames", min=1, help="At most this many frames, evenly spread over the files.")
]


@app.command()
@clear_errors
def calibrate(
    maps: ModelMaps,
    out: Annotated[Path, typer.Option("--out", help="The occplan.calibration file to write.")],
    split: Annotated[
        SplitName, typer.Option("--split", help="Frames to fit on: val (never test: it is what is scored).")
    ] = "val",
    max_frames: MaxFrames = 300,
    mask: MaskRule = "fixed",
    force: Force = False,
) -> None:
    """Fit what turns a model's road probability into a chance, for `plan` / `drive --mode risk`.

    Two fits on the chosen split: (1) a temperature per band of distance to the scan (0-2, 2-5,
    5-10, 10-20, 20+ m), by likelihood over the pixels the scan did not see and GT knows; (2) a
    monotone map from a pose's pooled risk (the largest pixel risk under the car's footprint
    discs) to how often the car's box there really leaves GT's road by more than 0.3 m. Prints
    the expected calibration error before and after, per band and per box (in-sample: measured
    on the frames it was fitted on; docs/planning.md).
    """
    refuse_overlap({"--out": out}, {"--maps": maps})
    from stages.core.calibration import band_labels
    from stages.pipelines.calibrate import calibrate_file

    if split == "test":
        fail("--split test: calibrate on val; test is what the tables score")
    refuse_existing(out, force)
    with progress_bar("calibrate", unit="frames") as update:
        s = calibrate_file(maps, out, split=split, rule=mask, max_frames=max_frames, force=force, progress=update)
    r = s.report
    bands = band_labels()
    cols = (bands, r.band_pixels, s.calibration.band_temperatures, r.band_ece_before, r.band_ece_after)
    rows = [[name, f"{n:,}", f"{t:.2f}", f"{b:.3f}", f"{a:.3f}"] for name, n, t, b, a in zip(*cols, strict=True)]
    console.print(_table(f"calibration of {s.model} on {s.frames} {split} frames", ["distance to the scan", "pixels",
                         "temperature", "ECE before", "ECE after"], rows))  # fmt: skip
    console.print(f"boxes: {r.boxes:,}, {r.box_off_road_pct:.1f} % off road; box ECE {r.box_ece_before:.3f} -> "
                  f"{r.box_ece_after:.3f}\nwrote {out}")  # fmt: skip


@app.command()
@clear_errors
def reliability(
    maps: ModelMaps,
    out: Annotated[Path, typer.Option("--out", help="The occplan.reliability file to write.")],
    calibration: Annotated[
        Path | None,
        typer.Option(
            "--calibration",
            help="An occplan.calibration file (from `occplan calibrate` on val) to check beside the raw probability.",
        ),
    ] = None,
    split: Annotated[SplitName, typer.Option("--split", help="Frames to check on (test: what the fit never saw).")] = (
        "test"
    ),
    max_frames: MaxFrames = 300,
    figure: Annotated[
        Path | None, typer.Option("--figure", help="Also draw the reliability diagrams into this PNG.")
    ] = None,
    mask: MaskRule = "fixed",
    force: Force = False,
) -> None:
    """Say how far a model's road probability can be read as a chance, on frames a calibration never saw.

    Over the pixels the scan did not see and GT knows: among pixels given p, how many are road,
    per band of distance to the scan (expected calibration error, ECE); and per car box: among
    poses given a risk r, how many boxes leave GT's road by more than 0.3 m. Each raw and, with
    --calibration, calibrated (docs/planning.md). `occplan calibrate` prints the same in-sample.
    """
    refuse_overlap({"--out": out, "--figure": figure}, {"--maps": maps, "--calibration": calibration})
    from stages.core.calibration import band_labels
    from stages.pipelines.calibrate import reliability_file

    refuse_existing(out, force)
    with progress_bar("reliability", unit="frames") as update:
        s = reliability_file(maps, out, calibration_file=calibration, split=split, rule=mask, max_frames=max_frames,
                             figure=figure, force=force, progress=update)  # fmt: skip
    c = s.check
    bands = band_labels()
    cols = (bands, c.band_pixels, c.band_ece_raw, c.band_ece_calibrated)
    rows = [[b, f"{n:,}", f"{r:.3f}", f"{a:.3f}"] for b, n, r, a in zip(*cols, strict=True)]
    rows.append(["all unseen", f"{c.pixel_raw.total:,}", f"{c.pixel_raw.ece:.3f}", f"{c.pixel_calibrated.ece:.3f}"])
    after = "ECE calibrated" if s.calibrated_on else "ECE (no --calibration)"
    console.print(_table(f"reliability of {s.model} on {s.frames} {split} frames", ["distance to the scan", "pixels",
                         "ECE raw", after], rows))  # fmt: skip
    console.print(
        f"boxes: {c.boxes:,}, {c.box_off_road_pct:.1f} % off road; box ECE {c.box_raw.ece:.3f} raw, "
        f"{c.box_calibrated.ece:.3f} calibrated\nwrote {out}" + (f" and {figure}" if figure else "")
    )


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
    split: Split = "test",
    columns: Annotated[
        str | None,
        typer.Option(
            "--columns",
            help="The terminal table's columns, metric keys separated by commas (e.g. "
            "frechet_px,compliant_pct,ahead_frames,failed_pct; docs/metrics.md lists them) [default: the headline].",
        ),
    ] = None,  # fmt: skip
    force: Force = False,
) -> None:
    """Score each layer's paths against the GT paths of the same frames: the paper's Tables 1 and 2.

    Every cell carries a 95 % cluster-bootstrap interval (turn events and location chunks
    resampled); differences to the reference row come with paired intervals. Metrics, and the
    rules that keep them honest (a failure never scores better than a success, bounded
    accuracies beside the paper's ratios, unsafe plans), are in docs/metrics.md. The folder is
    written whole: a kill leaves the old one. The terminal shows the headline columns; every
    column is in the written tables.
    """
    refuse_overlap({}, {"--plans": [*plans, *(more_plans or [])]}, folders={"--out": out})
    from stages.metrics.registry import BY_KEY, headline
    from stages.metrics.tables import table_text
    from stages.pipelines.score import output_names, score_plans

    metrics = headline()
    if columns is not None:
        keys = [k.strip() for k in columns.split(",") if k.strip()]
        unknown = [k for k in keys if k not in BY_KEY]
        if unknown or not keys:
            fail(f"--columns: {', '.join(unknown) or 'no key'} is not a metric; choose from {', '.join(BY_KEY)}")
        metrics = [BY_KEY[k] for k in keys]
    target = output_names(out, name)["score"]
    refuse_existing(target, force)
    with progress_bar("score", unit="steps") as update:
        s = score_plans([*plans, *(more_plans or [])], out, split=split, force=force, name=name, reference=reference,
                        progress=update)  # fmt: skip
    _, cells = table_text([s.scores.table1], metrics)
    c = s.scores.counts
    rows = [[f"[bold]{t}[/]" if b else t for t, b in row] for row in cells]
    kind = "Table 1, headline" if columns is None else "Table 1"
    title = f"{kind} ({c['frames']} {split} frames, {c['turn_events']} turn events; ± 95 %)"
    console.print(_table(title, ["Model", *(m.short for m in metrics)], rows))
    for note in s.notes:
        console.print(f"[yellow]note:[/] {note}")
    console.print(f"wrote {target.parent}/{target.name.removesuffix('score.h5')}{{table1,table2,differences}}.*, "
                  f"{target.name} and {len(s.figures)} turn figures")  # fmt: skip


def _epoch_line(entry: dict, total: int) -> None:
    val = entry.get("val_road_iou_unknown")
    tail = (
        f", val road IoU {val:.3f}, mIoU {entry.get('val_miou_unknown', float('nan')):.3f}" if val is not None else ""
    )
    console.print(f"  epoch {entry['epoch'] + 1}/{total}: lr {entry['lr']:.2e}, G {entry['g']:.3f}, "
                  f"D {entry['d']:.3f}{tail}")  # fmt: skip


def _known_model(name: str) -> str:
    from stages.models.registry import SPECS, model_names

    if name not in SPECS:
        raise typer.BadParameter(f"{name!r} is not a model; choose from {', '.join(model_names())} (`occplan models`)")
    return name


@app.command()
@clear_errors
def models() -> None:
    """The models `occplan train --model` knows, in table order, with their quick-preset sizes."""
    from stages.models.registry import SPECS, model_names

    rows = [[n, SPECS[n].display, SPECS[n].config.__name__, ", ".join(f"{k}={v}" for k, v in SPECS[n].quick.items())]
            for n in model_names()]  # fmt: skip
    console.print(_table("models", ["name", "row", "config", "quick preset"], rows))


@app.command()
@clear_errors
def train(
    model: Annotated[
        str, typer.Option("--model", callback=_known_model, help="Which model to train (`occplan models` lists them).")
    ],
    frames: Annotated[
        list[Path],
        typer.Option("--frames", help="occplan.frames files to train on (their train split; val for validation)."),
    ],
    more_frames: Annotated[
        list[Path] | None, typer.Argument(help="More frames files (after --frames).", show_default=False)
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The occplan.model file to write.")] = Path("models/model.h5"),
    preset: Annotated[
        PresetName,
        typer.Option(
            "--preset", help="quick (CPU-sized networks at 128 px) or paper (200 epochs at 256 px, a GPU job)."
        ),
    ] = "quick",  # fmt: skip
    epochs: Annotated[
        int | None, typer.Option("--epochs", min=1, help="Epochs (half constant lr, half linear decay).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Images per step (per process).")
    ] = None,
    device: Device = "auto",
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from the run directory's last checkpoint.")
    ] = False,
    run_dir: Annotated[
        Path | None, typer.Option("--run-dir", help="Checkpoints and losses.csv. Default: OUT.run/.")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="Random seed (default 0).")] = None,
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
    refuse_overlap({"--out": out}, {"--frames": [*frames, *(more_frames or [])]}, folders={"--run-dir": run_dir})
    from stages.pipelines.models import train_model

    with progress_bar(f"train {model}", unit="images") as update:
        s = train_model(
            model, [*frames, *(more_frames or [])], out, preset=preset, epochs=epochs, batch_size=batch_size,
            device=device, resume=resume, run_dir=run_dir, seed=seed, force=force,
            progress=lambda d, t, _: update(d, t), on_epoch=_epoch_line, checkpoint_every_s=60.0 * checkpoint_minutes,
            on_resumed=lambda p: console.print(f"continuing from the checkpoint {p}"),
        )  # fmt: skip
    if s.main_process:
        val, miou = s.last.get("val_road_iou_unknown", float("nan")), s.last.get("val_miou_unknown", float("nan"))
        console.print(
            f"trained {model} ({s.params:,} generator parameters) on {s.train_frames} frames for "
            f"{s.epochs_run} epochs in {s.seconds:.0f} s ({s.images_per_s:.1f} images/s, {s.precision}) -> {s.out}\n"
            f"  val (pixels unknown to the scan): road IoU {val:.3f}, mIoU {miou:.3f}"
        )


@app.command()
@clear_errors
def inpaint(
    frames: Annotated[Path, typer.Option("--frames", help="The occplan.frames file to inpaint.")],
    model: Annotated[Path | None, typer.Option("--model", help="An occplan.model file (from `occplan train`).")] = None,
    fill: Annotated[
        FillName | None,
        typer.Option("--fill", help="Instead of a model: a non-learned fill of the scan (the floor row of Table 1)."),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="The occplan.maps file to write.")] = Path("inpainted.h5"),
    split: Split = "test",
    device: Device = "auto",
    bf16: Annotated[
        bool,
        typer.Option(
            "--bf16",
            help="bfloat16 autocast, kept only if its argmax agrees with fp32 on >= 99.5 % of pixels "
            "(on a CPU, only one with native bf16: AVX-512 BF16 or AMX).",
        ),
    ] = False,  # fmt: skip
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
    refuse_overlap({"--out": out}, {"--frames": frames, "--model": model})
    if (model is None) == (fill is None):
        fail("give exactly one of --model FILE or --fill METHOD")
    refuse_existing(out, force)
    if fill is not None:
        from stages.pipelines.fill import fill_file

        with progress_bar(f"fill {fill}") as update:
            n, fps = fill_file(frames, out, method=fill, split=split, force=force, progress=update)
        console.print(f"filled {n} frames ({fill}) -> {out} ({fps:.0f} FPS)")
        return
    from stages.pipelines.models import inpaint_file

    assert model is not None
    with progress_bar("inpaint") as update:
        s = inpaint_file(model, frames, out, split=split, device=device, bf16=bf16, force=force, progress=update,
                         row=row)  # fmt: skip
    if s.trained_on:
        console.print(f"[yellow]warning:[/yellow] {s.trained_on}", highlight=False, soft_wrap=True)
    if s.resumed_frames:
        console.print(f"resumed an interrupted run: {s.resumed_frames} of {s.frames} frames were already inpainted")
    note = ""
    if s.bf16_agreement is not None:
        note = f"; bf16 argmax agreement {100 * s.bf16_agreement:.2f} % -> {'bf16' if s.bf16 else 'fp32 kept'}"
    elif s.bf16_emulated:
        note = "; fp32 kept: this CPU has no native bf16 (AVX-512 BF16 or AMX) and would run it several times slower"
    console.print(f"inpainted {s.frames} frames -> {s.out} ({s.fps:.1f} FPS at batch 1 on {s.device}{note})")


@app.command()
@clear_errors
def release(
    model: Annotated[Path, typer.Option("--model", help="A trained occplan.model file (from `occplan train`).")],
    out: Annotated[Path, typer.Option("--out", help="The released occplan.model file to write.")],
    storage: Annotated[
        StorageName,
        typer.Option(
            "--storage",
            help="How the weights are stored: auto (float16 for the models that need it to stay under 10 MB, "
            "Pix2Pix; float32 otherwise), float32 (bit for bit) or float16 (half the bytes).",
        ),
    ] = "auto",  # fmt: skip
    force: Force = False,
) -> None:
    """Write a model's generator alone: the file `inpaint`, `plan`, `drive` and `sim` need.

    The discriminators and PatchNCE heads are training state (`train --resume` needs them; nothing
    else does), so a released file is a third to a half of the trained one. `make weights` releases
    every table model this way into weights/ and writes weights/manifest.json (each file's SHA-256
    and its weights' and config's, the command and commit that trained it, its val figures).
    """
    refuse_overlap({"--out": out}, {"--model": model})
    refuse_existing(out, force)
    from stages.io.model_artifact import read_model
    from stages.pipelines.release import HALF_PRECISION, release_entry, release_model_file

    name = read_model(model)[0]
    half = storage == "float16" or (storage == "auto" and name in HALF_PRECISION)
    release_model_file(model, out, half=half)
    e = release_entry(out, None)
    size = f"{e['bytes'] / 1e6:.1f} MB, {e['storage']}, {e['generator_parameters']:,} generator parameters"
    console.print(f"released {name} -> {out} ({size}, weights SHA-256 {e['weights_sha256'][:16]})")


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
    from stages.pipelines.postprocess import clean_maps_file
    from stages.postprocess import SPECK_M2

    area = SPECK_M2 if min_region_m2 is None else min_region_m2
    with progress_bar("clean") as update:
        n, fps = clean_maps_file(maps, out, min_region_m2=area, force=force, progress=update)
    console.print(f"cleaned {n} maps -> {out} ({fps:.1f} FPS with the model's inference)")


def _planning_layer(model: Path | None, fill: str | None, layer: str | None, mode: str, calibration: Path | None,
                    own: str) -> str:  # fmt: skip
    """The layer ``drive`` or ``sim`` plans on (pred with a model or fill, else lidar), or one
    line and exit 2 for options that contradict it; ``own`` names what lidar and gt plan on."""
    if model is not None and fill is not None:
        fail("give at most one of --model and --fill")
    chosen = layer if layer is not None else ("pred" if (model or fill) else "lidar")
    if chosen == "pred" and model is None and fill is None:
        fail("--layer pred needs --model FILE or --fill METHOD")
    if chosen != "pred" and (model or fill):
        fail(f"--layer {chosen} plans on {own}; drop --model / --fill")
    from stages.planning.modes import calibrated_modes, mode_spec

    if calibration is not None and (not mode_spec(mode).takes_calibration or chosen != "pred"):
        fail(f"--calibration is read by --mode {calibrated_modes()} on a model's prediction only")
    return chosen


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
        FillName | None, typer.Option("--fill", help="Instead of a model: the non-learned fill (layer pred).")
    ] = None,
    layer: Annotated[
        LayerName | None,
        typer.Option(
            "--layer",
            help="Plan on the scan (lidar), the aggregated map (gt, an oracle) or the model's "
            "prediction (pred). Default: pred with --model or --fill, else lidar.",
        ),
    ] = None,  # fmt: skip
    mode: Mode = "argmax",
    mask: MaskRule = "fixed",
    calibration: Calibration = None,
    warm_start: Annotated[
        bool, typer.Option("--warm-start/--no-warm-start", help="Reuse the previous plan while it still holds.")
    ] = True,
    split: Split = "all",
    first: Annotated[int | None, typer.Option("--first", help="First frame id to drive.")] = None,
    last: Annotated[int | None, typer.Option("--last", help="Last frame id to drive.")] = None,
    video: Annotated[
        Path | None, typer.Option("--video", help="Also write the drive as a video (H.264 .mp4, or .gif).")
    ] = None,
    still: Annotated[
        Path | None, typer.Option("--still", help="With --video: a PNG of one frame in the first turn window.")
    ] = None,
    device: Device = "auto",
    scan_memory_s: ScanMemoryS = 0.0,
    force: Force = False,
) -> None:
    """Replay a sequence the way a car runs the pipeline: frame after frame, this frame's scan only.

    A log replay: the car follows the recorded route whatever it plans. Per frame: the scan's
    BEV -> inpaint (with --model) -> drivable mask and skeleton -> local goal from the route ->
    Hybrid A* (reusing the previous plan while it holds). Reports, per turn event and overall:
    commitment distance (m before the turn's entry from which every plan takes the turn),
    stability (Frechet distance between consecutive plans), safety (plans crossing what GT knows
    is not drivable) and latency per stage against the 100 ms budget of a 10 Hz lidar, with
    95 % intervals over turn events.
    """
    refuse_overlap(
        {
            "--out": out,
            "its summary (OUT.md)": out.with_suffix(".md"),
            "its JSON (OUT.json)": out.with_suffix(".json"),
            "--video": video,
            "--still": still,
        },
        {"--frames": frames, "--model": model, "--calibration": calibration},
    )
    from stages.metrics.formatting import value_pm
    from stages.pipelines.drive import drive_with_video
    from stages.planning.online import DriveConfig

    chosen = _planning_layer(model, fill, layer, mode, calibration, "the frames file's own layer")
    refuse_existing(out, force)
    from stages.planning.modes import mode_spec

    if mode_spec(mode).takes_calibration and chosen == "pred" and calibration is None:
        console.print(f"--mode {mode} without --calibration: the road probability is read as the model gives it "
                      "(`occplan calibrate` fits it on val)")  # fmt: skip
    cfg = DriveConfig(layer=chosen, mode=mode, warm_start=warm_start, rule=mask,
                      calibration=_read_calibration(calibration))  # fmt: skip
    with progress_bar(f"drive ({mode})") as update:
        s = drive_with_video(frames, out, cfg, model_file=model, fill=fill, split=split, device=device, first=first,
                             last=last, video=video, still=still, force=force, progress=update,
                             scan_memory_s=scan_memory_s)  # fmt: skip
    sm = s.summary
    c, ok, near = sm.commitment_m, sm.shares["compliant_pct"], sm.shares["noncompliant_10m_pct"]
    rows = [["turn events", f"{sm.turn_events}"],
            ["safe commitment distance (m, mean ± 95 %)", value_pm(c.value, c.low, c.high, 1) if c else "N/A"],
            ["stability median / p95 (m)", f"{sm.stability_median_m:.2f} / {sm.stability_p95_m:.2f}"],
            ["compliant plans, of all frames (%)", f"{ok.value:.1f}"],
            ["non-compliant within 10 m (%)", f"{near.value:.1f}"], ["failed plans (%)", f"{sm.failed_pct:.1f}"],
            *([f"latency {k} median / p95 / max (ms)", f"{v.median:.1f} / {v.p95:.1f} / {v.max:.0f}"]
              for k, v in sm.latency_ms.items()),
            ["frames over 100 ms (%)", f"{sm.over_budget_pct:.1f}"]]  # fmt: skip
    console.print(_table(f"drive {s.row} ({mode}) over {s.frames} frames of {frames.name}", ["figure", "value"], rows))
    console.print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.json')}")
    for what, path in (("the video", s.video), ("the still", s.still)):
        if path is not None:
            console.print(f"wrote {what} {path}")


@app.command()
@clear_errors
def sim(
    town: Annotated[
        int,
        typer.Option(
            "--town",
            min=0,
            max=9999,
            help="The synthetic town of this sequence (as `occplan synth --seq`); "
            "the closed-loop rows drive the held-out one, never a training sequence.",
        ),
    ],  # fmt: skip
    out: Annotated[
        Path, typer.Option("--out", help="The occplan.sim file to write (and OUT.md / OUT.json summaries).")
    ] = Path("sim.h5"),
    model: Annotated[
        Path | None, typer.Option("--model", help="A trained occplan.model: inpaint every scan (layer pred).")
    ] = None,
    fill: Annotated[
        FillName | None, typer.Option("--fill", help="Instead of a model: the non-learned fill (layer pred).")
    ] = None,
    layer: Annotated[
        LayerName | None,
        typer.Option(
            "--layer",
            help="Plan on the scan (lidar), the scene's own map (gt, an oracle) or the model's prediction "
            "(pred). Default: pred with --model or --fill, else lidar.",
        ),
    ] = None,  # fmt: skip
    mode: Mode = "argmax",
    calibration: Calibration = None,
    episodes: Annotated[
        int,
        typer.Option("--episodes", min=1, max=100000, help="Episodes to drive (seeds FIRST_SEED, FIRST_SEED+1, ...)."),
    ] = 40,
    first_seed: Annotated[
        int,
        typer.Option(
            "--first-seed",
            min=0,
            help="The first episode's seed: the same seeds give the same episodes. "
            "Seeds below 1000 are the ones the rules were tuned on; scored runs start at 1000.",
        ),
    ] = 1000,  # fmt: skip
    route_m: Annotated[
        float,
        typer.Option(
            "--route-m", min=60.0, max=2000.0, help="Each episode's route length (m), through >= 2 junctions."
        ),
    ] = 150.0,
    reference: Annotated[
        str | None,
        typer.Option(
            "--reference",
            help="Drive a reference row instead: 'straight' (a straight plan along the "
            "heading every step, at cruise, ignoring the map), 'optimistic' (the scan with every unseen "
            "pixel road, the argmax planner), 'map-blind' (Hybrid A* on an all-road map to the "
            "navigator's target, clipped into view). The timid reference: --layer gt --cruise-m-s 2.5.",
        ),
    ] = None,  # fmt: skip
    cruise_m_s: Annotated[
        float | None,
        typer.Option(
            "--cruise-m-s",
            min=0.5,
            max=20.0,
            help="The car's cruise speed (m/s; default 8). The timid reference: --layer gt --cruise-m-s 2.5.",
        ),
    ] = None,  # fmt: skip
    latency_ms: Annotated[
        float | None,
        typer.Option(
            "--latency-ms",
            min=0.0,
            max=2000.0,
            help="How long after its scan a plan acts on the car (ms), rounded up to whole 100 ms "
            "periods; meanwhile the car follows the plan before. Default: the row's p95 compute "
            "(inpaint + skeleton + plan) in bench/sim_bench.py (docs/sim.md).",
        ),
    ] = None,  # fmt: skip
    shard: Annotated[
        str,
        typer.Option(
            "--shard",
            help="K/N: drive only the K-th of N disjoint sets of the episodes (every N-th "
            "from the K-th) into OUT; `occplan sim-report` merges the shards' files into one row.",
        ),
    ] = "1/1",  # fmt: skip
    video: Annotated[
        Path | None, typer.Option("--video", help="Also write the first episode as a video (H.264 .mp4, or .gif).")
    ] = None,
    device: Device = "auto",
    workers: Workers = 1,
    scan_memory_s: ScanMemoryS = 0.0,
    force: Force = False,
) -> None:
    """Close the loop: the car drives its own plans through the synthetic town.

    Each episode starts on a lane with a destination two or more junctions away; the car is told
    only "straight / left / right at the next junction" and a destination a few metres off. At
    10 Hz it casts the lidar at its own pose, renders the BEV, inpaints (with --model), plans to a
    local goal taken from its own map and the next instruction, and drives the plan with a
    kinematic bicycle and pure pursuit, the plan acting after the configured latency. An episode
    ends reached, collision, off_road, stuck, timeout or route_deviation. Reports the nuPlan-style
    score (0 for a box corner > 0.3 m off the road, a collision or no progress; progress against
    the route follower, time to collision, comfort), CARLA's driving score, route completion,
    collisions and off-road events per km, safe commitment per turn and latency per stage, with
    95 % intervals over episodes. Scored seeds start at 1000. docs/sim.md states every rule and
    its source.
    """
    refuse_overlap(
        {
            "--out": out,
            "its summary (OUT.md)": out.with_suffix(".md"),
            "its JSON (OUT.json)": out.with_suffix(".json"),
            "--video": video,
        },
        {"--model": model, "--calibration": calibration},
    )
    from stages.metrics.formatting import value_pm
    from stages.pipelines.sim import REFERENCES, episode_seeds, parse_shard, sim_config, sim_file
    from stages.planning.online import DriveConfig
    from stages.sim.episode import EpisodeError
    from stages.sim.metrics import sim_figures

    chosen = _planning_layer(model, fill, layer, mode, calibration, "the scan or the scene's map")
    if reference is not None and reference not in REFERENCES:
        fail(f"--reference must be one of {', '.join(REFERENCES)}, not {reference!r}")
    try:
        shard_kn = parse_shard(shard)
    except ValueError as err:
        fail(f"--shard: {err}")
    refuse_existing(out, force)
    cfg = DriveConfig(layer=chosen, mode=mode, calibration=_read_calibration(calibration))
    sim_cfg = sim_config(cfg, model, latency_ms=latency_ms, cruise_m_s=cruise_m_s, reference=reference,
                         scan_memory_s=scan_memory_s)  # fmt: skip
    here = len(episode_seeds(episodes, first_seed, shard_kn))
    one = here == 1  # one episode drives for a minute: the bar follows the route, in metres
    with progress_bar(f"sim ({chosen}, {mode})", total=int(route_m) if one else max(here, 1),
                      unit="m of route" if one else "episodes") as update:  # fmt: skip
        try:
            run = sim_file(
                out, town=town, cfg=cfg, episodes=episodes, first_seed=first_seed, shard=shard_kn, reference=reference,
                model_file=model, fill=fill, sim=sim_cfg,
                calibration_file=calibration, route_length_m=route_m, device=device, video=video, force=force,
                progress=None if one else update, workers=workers, route_progress=update if one else None,
            )  # fmt: skip
        except EpisodeError as err:
            fail(f"town {town}: {err}; try a longer --route-m")
        except ValueError as err:  # a shard with no episode
            fail(f"--shard {shard}: {err}")
    s = run.summary
    rows = [
        [name, value_pm(s.figures[k].value, s.figures[k].low, s.figures[k].high, 2)] for k, name, _ in sim_figures()
    ]
    rows.append(["outcomes", ", ".join(f"{k} {v}" for k, v in s.outcomes.items())])
    rows += [[f"latency {k} median / p95 (ms)", f"{v.median:.1f} / {v.p95:.1f}"] for k, v in s.latency_ms.items()]
    console.print(
        _table(f"sim {run.row} ({mode}) over {s.episodes} episodes of town {town}", ["figure", "value"], rows)
    )
    console.print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.json')}")
    if run.video is not None:
        console.print(f"wrote the video {run.video}")


@app.command("sim-report")
@clear_errors
def sim_report(
    runs: Annotated[list[Path], typer.Argument(help="occplan.sim files, one row each, driven on the same episodes.")],
    out: Annotated[Path, typer.Option("--out", help="The Markdown table to write (and OUT.json beside it).")] = Path(
        "closed_loop.md"
    ),
    baseline: Annotated[
        str, typer.Option("--baseline", help="The row the others are compared with, per episode.")
    ] = "OL",
    force: Annotated[bool, typer.Option("--force", help="Replace an existing OUT (and OUT.json).")] = False,
) -> None:
    """The closed-loop table of several `occplan sim` runs: each row's figures, and each row minus
    the baseline on the same episodes (paired 95 % intervals and one-sided bounds)."""
    refuse_overlap({"--out": out, "its JSON (OUT.json)": out.with_suffix(".json")}, {"RUNS": runs})
    refuse_existing(out, force)
    import json

    from stages.io.file_set import staged_files
    from stages.pipelines.sim import closed_loop_report

    md, data = closed_loop_report(runs, baseline)
    with staged_files([out, out.with_suffix(".json")], force=force) as staged:
        staged[out].write_text(md, encoding="utf-8")
        staged[out.with_suffix(".json")].write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    console.print(md)
    console.print(f"wrote {out}, {out.with_suffix('.json')}")


@app.command()
@clear_errors
def reproduce(
    preset: Annotated[
        str, typer.Option("--preset", help="auto (paper with CUDA, else quick), quick or paper.")
    ] = "auto",
    kitti360: Annotated[
        Path | None, typer.Option("--kitti360", help="A real KITTI-360 root (default: the synthetic town).")
    ] = None,
    dataset: Annotated[
        DatasetName,
        typer.Option(
            "--dataset",
            help="kitti360 (a real copy with --kitti360, else the synthetic town) or semantickitti: train on "
            "sequences 00-07 and 09-10 (model choices on their val splits), Table 1 on every frame of 08, "
            "scored once; the tables only.",
        ),
    ] = "kitti360",  # fmt: skip
    semantickitti: Annotated[
        Path | None,
        typer.Option(
            "--semantickitti",
            help="With --dataset semantickitti: the folder holding sequences/ (default: $SEMANTICKITTI_DATASET, "
            "then data/SemanticKITTI).",
        ),
    ] = None,  # fmt: skip
    data: Annotated[
        Path | None,
        typer.Option(
            "--data", help="Folder for frames, maps and plan files [default: data; SemanticKITTI: data/semantickitti]."
        ),
    ] = None,  # fmt: skip
    models: Annotated[
        Path | None,
        typer.Option(
            "--models", help="Folder for the trained models [default: models; SemanticKITTI: models/semantickitti]."
        ),
    ] = None,  # fmt: skip
    results: Annotated[
        Path | None,
        typer.Option(
            "--results",
            help="Folder for tables, figures and README, written whole [default: results; "
            "SemanticKITTI: results/semantickitti].",
        ),
    ] = None,  # fmt: skip
    workers: Annotated[int, typer.Option("--workers", min=1, max=64, help="Render and plan worker processes.")] = 2,
    device: Device = "auto",
    synth_frames: Annotated[
        int | None,
        typer.Option(
            "--synth-frames", min=10, help="Scans per synthetic sequence (default: each sequence's embedded town)."
        ),
    ] = None,  # fmt: skip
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
            help="Instead of the tables: ablations of ours, 3 seeds of ours, Pix2PixHD and "
            "DeepFillv2, and cleaned maps (results/ablations.md; what `make reproduce-ablations` runs, "
            "about an hour more on 2 CPU cores).",
        ),
    ] = False,  # fmt: skip
    seeds: Annotated[
        int, typer.Option("--seeds", min=1, max=3, help="With --ablations: seeds of each seeded model (each ~5 min).")
    ] = 3,
    closed_loop: Annotated[
        bool,
        typer.Option(
            "--closed-loop",
            help="Instead of the tables: `occplan sim` of every closed-loop row (OL and Ours, argmax and "
            "risk-aware, the GT oracle, and the references: straight ahead, optimistic map, map-blind, timid) "
            "on the held-out town and town 11, from seed 1000, with the tables' models (or --from-weights), and "
            "results/closed_loop.md (what `make reproduce-closed-loop` runs).",
        ),
    ] = False,  # fmt: skip
    episodes: Annotated[
        int, typer.Option("--episodes", min=1, max=100000, help="With --closed-loop: episodes per row.")
    ] = 40,
    core_only: Annotated[
        bool,
        typer.Option(
            "--core-only",
            help="With --closed-loop: only the five core rows (OL, OL risk-aware, GT, "
            "Ours, Ours risk-aware) on the first town.",
        ),
    ] = False,  # fmt: skip
    study: Annotated[
        StudyName | None,
        typer.Option(
            "--study",
            help="Instead of the tables: one study on val of the tables' data and models "
            "(results/studies/NAME.md; docs/studies.md says what each asks).",
        ),
    ] = None,  # fmt: skip
    from_weights: Annotated[
        Path | None,
        typer.Option(
            "--from-weights",
            help="The tables from the released generators and calibrations in this folder (weights/, checked "
            "against its manifest) instead of training them (`make reproduce-table1 FROM=weights`).",
        ),
    ] = None,  # fmt: skip
    write_weights: Annotated[
        Path | None,
        typer.Option(
            "--write-weights",
            help="Instead of the tables: synth, render, train, release and calibrate every table model, and "
            "write them with their manifest to this folder (what `make weights` runs); says whether the "
            "weights hash as the manifest there said.",
        ),
    ] = None,  # fmt: skip
    force: Annotated[bool, typer.Option("--force", help="Rerun every step, up to date or not.")] = False,
) -> None:
    """The paper's experiment end to end (what `make reproduce-table1` runs).

    synth (without KITTI-360) -> render seqs 0, 2, 3 and the held-out seq 9 -> train every
    model -> inpaint the test splits (and seq 9), plus the non-learned fill -> plan every row
    -> drives -> score -> `results/` (Tables 1 and 2 with intervals, differences, figures,
    `heldout.md`, and a README naming machine, preset, seeds, data, commit and the time of each
    stage). Each step is skipped when what it wrote is still what the same call on the same
    inputs writes, so an interrupted run resumes.

    With --dataset semantickitti (`make reproduce-table1 DATASET=semantickitti SEMANTICKITTI=DIR`):
    render sequences 00-10 of the copy, train and calibrate on 00-07 and 09-10, and score every
    frame of 08 once, in data/, models/ and results/semantickitti/.
    """
    from stages.core.catalog import PRESET_NAMES
    from stages.experiment.runner import run_experiment
    from stages.experiment.spec import ABLATIONS, TABLE1, TABLE1_SEMANTICKITTI, RunOptions

    if preset not in ("auto", *PRESET_NAMES):
        fail(f"--preset must be auto, {', '.join(PRESET_NAMES)}, not {preset!r}")
    if preset == "auto":
        import torch

        preset = "paper" if torch.cuda.is_available() else "quick"
    if sum((ablations, closed_loop, study is not None, write_weights is not None)) > 1:
        fail("give at most one of --ablations, --closed-loop, --study and --write-weights")
    if from_weights is not None and write_weights is not None:
        fail("--from-weights reads a release and --write-weights makes one: give one of them")
    if (from_weights is not None or write_weights is not None) and (dataset != "kitti360" or kitti360 is not None):
        fail("the released weights are the synthetic town's: --from-weights and --write-weights take no dataset")
    sk_root = None
    if semantickitti is not None and dataset != "semantickitti":
        fail("--semantickitti DIR goes with --dataset semantickitti")
    if dataset == "semantickitti":
        if kitti360 is not None:
            fail("give --kitti360 or --dataset semantickitti, not both")
        if ablations or closed_loop or study is not None:
            fail("--dataset semantickitti runs the tables only (no --ablations, --closed-loop or --study)")
        sk_root = resolve_semantickitti_root(semantickitti)
    sub = Path("semantickitti") if sk_root is not None else Path()  # its files never mix with KITTI-360's
    opts = RunOptions(
        preset=preset, kitti360=kitti360, semantickitti=sk_root, data=data or Path("data") / sub,
        models=models or Path("models") / sub, results=results or Path("results") / sub, force=force, workers=workers,
        device=device, synth_frames=synth_frames, heldout_frames=heldout_frames, azimuth_res_deg=azimuth_res_deg,
        size_px=size_px, m_per_px=m_per_px, epochs=epochs, fps_runs=fps_runs, seeds=seeds, from_weights=from_weights,
    )  # fmt: skip
    if write_weights is not None:
        _write_weights(write_weights, opts)
        return
    if study is not None:
        from stages.experiment.runner import run_study

        console.print(run_study(study, opts, log_step))
        return
    if closed_loop:
        from stages.experiment.closed_loop import TOWNS, run_closed_loop

        console.print(run_closed_loop(opts, log_step, episodes, towns=TOWNS[:1] if core_only else TOWNS,
                                      core_only=core_only))  # fmt: skip
        return
    res = run_experiment(ABLATIONS if ablations else TABLE1_SEMANTICKITTI if sk_root else TABLE1, opts, log_step)
    console.print(res.table1_markdown)
    for text in res.extra_markdown:
        console.print(text)
    console.print(res.steps_table)


def _write_weights(out_dir: Path, opts: RunOptions) -> None:
    """``reproduce --write-weights``: the release, its table, and whether its hashes held."""
    from stages.experiment.runner import run_release
    from stages.pipelines.release import MANIFEST

    res = run_release(out_dir, opts, log_step)
    rows = [[name, f"{e['bytes'] / 1e6:.1f}", e["storage"], e["weights_sha256"][:16], e["config_sha256"][:16],
             "changed" if name in res.changed else "same" if res.previous else "new"]
            for name, e in res.manifest["models"].items()]  # fmt: skip
    console.print(_table(f"released weights in {out_dir}", ["model", "MB", "storage", "weights SHA-256",
                                                            "config SHA-256", "vs manifest"], rows))  # fmt: skip
    console.print(f"wrote {out_dir / MANIFEST}")
    if res.changed:
        for name, what in res.changed.items():
            console.print(f"{name}: {what}", highlight=False, soft_wrap=True)
        fail(f"the weights do not hash as {out_dir / MANIFEST} said before (another CPU kind, or changed code?); "
             "the new files are written: `git diff` shows them", code=1)  # fmt: skip


def main() -> None:
    app()
