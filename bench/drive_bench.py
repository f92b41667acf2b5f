"""Log-replay latency: ``occplan drive`` frame by frame with a quick model on this CPU.

Usage: python bench/drive_bench.py --frames data/frames_seq00.h5 [--model models/ours.h5]
       [--calibration data/ours.calibration.h5] [--n 300] [--baseline REV [--rounds 3]]

Drives the first ``--n`` test frames (in driving order) with the model (a trained one when
given, else an untrained quick Ours: inference costs the same, planning on its maps does not)
in both planner modes (argmax; risk, with ``--calibration`` when given), with and without plan
reuse, and prints per-stage median / p95 / max and the share of frames over the 100 ms
budget. Targets (issues 15 and 24): end-to-end median <= 50 ms and p95 <= 100 ms on 2 cores.
Run it alone on the machine.

With ``--baseline REV`` (a git revision) it is an A/B of the code instead: the revision is
checked out in a temporary worktree, and the drives as ``occplan drive`` ships them (plan reuse
on, both modes) run ``--rounds`` times for the revision and for this checkout, alternating, each
in its own process (``python -P``, the tree's ``stages`` first on the path). It prints the
median of the rounds' per-stage medians of each, and whether the last round's drives of the two
are the same (every column but the timings).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from stages.planning.online import Predictor

#: Columns of a drive file that are timings, the only ones an exact speed-up may change.
TIMING_PREFIX = "ms_"


def _untrained_predictor() -> Predictor:
    import torch

    from stages.models.inference import predict_maps
    from stages.models.registry import PRESETS, build_model, model_config

    torch.manual_seed(0)
    model = build_model("ours", model_config("ours", "quick")).eval()
    work = PRESETS["quick"].train.work_px

    def predict(scan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pred, road = predict_maps(model, scan[None], work, torch.device("cpu"))
        return pred[0], road[0].astype(np.float32)

    return predict


def drive_configs(args: argparse.Namespace, out_dir: Path, configs: list[tuple[str, bool]]) -> dict[str, dict]:
    """Drive each (mode, reuse) of ``configs`` into ``out_dir``; per-stage latency figures of each."""
    import torch

    from stages.io.frames import open_frames
    from stages.pipelines.drive import drive_file, model_predictor
    from stages.planning.online import DriveConfig

    cal = None
    if args.calibration is not None:
        from stages.io.calibration import read_calibration

        cal = read_calibration(args.calibration)[0]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads", file=sys.stderr)
    predictor = model_predictor(args.model)[0] if args.model else _untrained_predictor()
    with open_frames(args.frames) as f:
        ids = f["frame"][...][f["split"][...] == 2]
    last = int(np.sort(ids)[min(args.n, len(ids)) - 1])
    figures = {}
    for mode, warm in configs:
        cfg = DriveConfig(layer="pred", mode=mode, warm_start=warm, calibration=cal if mode == "risk" else None)
        name = f"{mode}_reuse_{'on' if warm else 'off'}"
        s = drive_file(args.frames, out_dir / f"{name}.h5", cfg, predictor=predictor, split="test", last=last).summary
        spreads = {k: {"median": v.median, "p95": v.p95, "max": v.max} for k, v in s.latency_ms.items()}
        counts: dict[str, object] = {"frames": s.frames, "reused_pct": s.reused_pct}
        counts["over_budget_pct"] = s.over_budget_pct
        figures[name] = {**counts, **spreads}
    return figures


def same_drives(a: Path, b: Path) -> list[str]:
    """Columns (datasets) of drive file ``a`` that differ from ``b``'s, timings left out."""
    import h5py

    def columns(path: Path) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda k, v: out.__setitem__(k, v[...]) if isinstance(v, h5py.Dataset) else None)
        return out

    ca, cb = columns(a), columns(b)
    differ = sorted(set(ca) ^ set(cb))
    for k in sorted(set(ca) & set(cb)):
        if Path(k).name.startswith(TIMING_PREFIX):
            continue
        x, y = ca[k], cb[k]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            differ.append(k)
    return differ


def ab_against(args: argparse.Namespace) -> None:
    """The A/B of ``--baseline`` (module docstring)."""
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="drive-ab-") as tmp:
        base = Path(tmp) / "baseline"
        git = ["git", "-C", str(here), "worktree"]
        subprocess.run([*git, "add", "--detach", "-q", str(base), args.baseline], check=True)
        try:
            trees = {f"{args.baseline} (baseline)": base, "this checkout": here}
            rounds: dict[str, list[dict]] = {name: [] for name in trees}
            for r in range(args.rounds):
                for name, tree in trees.items():
                    out = Path(tmp) / f"{'base' if tree == base else 'here'}{r}"
                    out.mkdir()
                    child = [sys.executable, "-P", str(Path(__file__).resolve()), "--child", str(out)]
                    child += ["--n", str(args.n)]
                    for flag in ("frames", "model", "calibration"):  # absolute: the child runs in its tree
                        if (path := getattr(args, flag)) is not None:
                            child += [f"--{flag}", str(Path(path).resolve())]
                    env = {**os.environ, "PYTHONPATH": str(tree)}
                    done = subprocess.run(child, env=env, cwd=tree, stderr=subprocess.PIPE, text=True, check=False)
                    if done.returncode:
                        raise SystemExit(f"{name}'s drives failed:\n{done.stderr[-3000:]}")
                    rounds[name].append(json.loads((out / "figures.json").read_text()))
                    print(f"round {r + 1}: {name} done", flush=True)
            _print_ab(rounds)
            last = args.rounds - 1
            for cfg in rounds["this checkout"][0]:
                differ = same_drives(Path(tmp) / f"base{last}" / f"{cfg}.h5", Path(tmp) / f"here{last}" / f"{cfg}.h5")
                print(f"{cfg}: drives {'the same' if not differ else 'differ in ' + ', '.join(differ)} (timings aside)")
        finally:
            subprocess.run([*git, "remove", "--force", str(base)], check=False)


def _print_ab(rounds: dict[str, list[dict]]) -> None:
    stages = ("inpaint", "skeleton", "plan", "total")
    print(f"\nmedian of {len(next(iter(rounds.values())))} rounds' medians, ms (total: median / p95; "
          "in brackets the rounds' range of the total median)")  # fmt: skip
    print(f"| config | code | {' | '.join(stages)} |\n|---|---|{'---|' * len(stages)}")
    for cfg in next(iter(rounds.values()))[0]:
        for name, runs in rounds.items():
            med = {s: float(np.median([run[cfg][s]["median"] for run in runs])) for s in stages}
            p95 = float(np.median([run[cfg]["total"]["p95"] for run in runs]))
            lo, hi = (f(run[cfg]["total"]["median"] for run in runs) for f in (min, max))
            cells = [f"{med[s]:.1f}" for s in stages[:-1]] + [f"{med['total']:.1f} / {p95:.1f} [{lo:.1f}, {hi:.1f}]"]
            print(f"| {cfg} | {name} | {' | '.join(cells)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--model", type=Path)
    ap.add_argument("--calibration", type=Path, help="the model's occplan.calibration file (risk mode)")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--baseline", help="git revision to A/B this checkout against (reuse on, both modes)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs of each tree (with --baseline)")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)  # one tree's drives of an A/B, into this folder
    args = ap.parse_args()
    if args.baseline:
        ab_against(args)
        return
    if args.child:
        figures = drive_configs(args, args.child, [("argmax", True), ("risk", True)])
        (args.child / "figures.json").write_text(json.dumps(figures))
        return
    configs = [(mode, warm) for mode in ("argmax", "risk") for warm in (True, False)]
    with tempfile.TemporaryDirectory() as tmp:
        for name, s in drive_configs(args, Path(tmp), configs).items():
            parts = "  ".join(f"{k} {s[k]['median']:.1f}/{s[k]['p95']:.1f}/{s[k]['max']:.0f}"
                              for k in ("inpaint", "skeleton", "plan", "total"))  # fmt: skip
            print(f"{name:16s} {s['frames']} frames  median/p95/max ms: {parts}  over 100 ms "
                  f"{s['over_budget_pct']:.1f} %  reused {s['reused_pct']:.0f} %")  # fmt: skip
    print("targets: total median <= 50 ms, p95 <= 100 ms")


if __name__ == "__main__":
    main()
