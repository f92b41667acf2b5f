"""Table 1 on val: the rows of ``make reproduce-table1`` planned and scored on the val splits of
the training sequences, so a model, threshold or budget is compared where choosing is allowed.

Usage: python bench/val_table1.py [--data data] [--out /tmp/val_table1] [--seqs 0 2 3]

Reads what ``occplan reproduce`` left in ``--data``: the frames files, each table model's val
maps (``<model>_val_seqNN.h5``, inpainted there for the risk calibration) and Ours' calibration
(``ours.calibration.h5``, fitted on those same val maps; the risk-aware row here is therefore
in-sample). Plans OL and GT of each val split, every model's val maps, Nearest fill and
Ours risk-aware (2 workers), then scores them with ``split="val"``: ``val.table1.md``,
``val.differences.md`` (paired cluster-bootstrap intervals, row minus Ours) and the rest of
``occplan score``'s outputs in ``--out``. Plans are written beside the maps as
``*_val_seqNN.plan.h5`` and reused when present. Prints the time of each step. Run it alone.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

from stages.experiment.runner import plan_risk_file
from stages.fill import fill_file
from stages.metrics.pipeline import score_plans
from stages.models.registry import display_name, model_names
from stages.planning.pipeline import plan_file


def _timed(label: str, target: Path, make: Callable[..., object], *args: object, **kwargs: object) -> Path:
    """``make(*args, **kwargs)`` unless ``target`` exists; print how long it took."""
    if target.exists():
        print(f"  {label}: reused {target.name}")
        return target
    t = time.perf_counter()
    make(*args, **kwargs)
    print(f"  {label}: {time.perf_counter() - t:.1f} s", flush=True)
    return target


def val_plans(data: Path, seqs: list[int], workers: int = 2) -> list[Path]:
    """Every row's val plans of ``seqs`` (see the module docstring)."""
    plans: list[Path] = []
    for seq in seqs:
        frames = data / f"frames_seq{seq:02d}.h5"
        own = data / f"val_frames_seq{seq:02d}.plan.h5"
        plans.append(_timed(f"plan OL+GT seq {seq}", own, plan_file, frames, own, split="val", force=True,
                            workers=workers))  # fmt: skip
        maps = {m: data / f"{m}_val_seq{seq:02d}.h5" for m in model_names()}
        near = data / f"nearest_val_seq{seq:02d}.h5"
        _timed(f"fill nearest seq {seq}", near, fill_file, frames, near, method="nearest", split="val", force=True)
        for key, m in [*maps.items(), ("nearest", near)]:
            out = data / f"{key}_val_seq{seq:02d}.plan.h5"
            plans.append(_timed(f"plan {key} seq {seq}", out, plan_file, m, out, force=True, workers=workers))
        risk = data / f"ours_risk_val_seq{seq:02d}.plan.h5"
        plans.append(_timed(f"plan ours risk seq {seq}", risk, plan_risk_file, maps["ours"], risk,
                            calibration_file=data / "ours.calibration.h5",
                            row=f"{display_name('ours')}, risk-aware", workers=workers))  # fmt: skip
    return plans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data"), help="the data folder reproduce wrote")
    ap.add_argument("--out", type=Path, default=Path("/tmp/val_table1"))
    ap.add_argument("--seqs", type=int, nargs="+", default=[0, 2, 3])
    args = ap.parse_args()
    t = time.perf_counter()
    plans = val_plans(args.data, args.seqs)
    summary = score_plans(plans, args.out, split="val", force=True, figures_on=False, name="val")
    print(f"planned and scored in {time.perf_counter() - t:.0f} s; tables in {args.out}")
    print(summary.markdown1)
    print((args.out / "val.differences.md").read_text())


if __name__ == "__main__":
    main()
