"""Table 1 on val: the rows of ``make reproduce-table1`` planned and scored on the val splits of
the training sequences, so a model, threshold or budget is compared where choosing is allowed.

Usage: python bench/val_table1.py [--data data] [--out /tmp/val_table1] [--seqs 0 2 3] [--force]

Reads what ``occplan reproduce`` left in ``--data``: the frames files, each table model's val
maps (``<model>_val_seqNN.h5``, inpainted there for the risk calibration) and Ours' calibration
(``ours.calibration.h5``, fitted on those same val maps; the risk-aware row here is therefore
in-sample). Plans OL and GT of each val split, every model's val maps, Nearest fill and
Ours risk-aware (2 workers), then scores them with ``split="val"``: ``val.table1.md``,
``val.differences.md`` (paired cluster-bootstrap intervals, row minus Ours) and the rest of
``occplan score``'s outputs in ``--out``. Plans are written beside the maps as
``*_val_seqNN.plan.h5`` and reused while their inputs are unchanged (the step memo
``val_table1-steps.json``, as ``reproduce``'s; ``--force`` replans). Prints the time of each
step. Run it alone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from stages.experiment.runner import plan_risk_file
from stages.experiment.steps import Steps
from stages.models.registry import display_name, model_names
from stages.pipelines.fill import fill_file
from stages.pipelines.plan import plan_file
from stages.pipelines.score import score_plans


def val_plans(data: Path, seqs: list[int], *, force: bool = False, workers: int = 2) -> list[Path]:
    """Every row's val plans of ``seqs`` (see the module docstring), through the step memo
    ``<data>/val_table1-steps.json``: a plan is redone when its maps (or frames) changed."""
    steps = Steps(data / "val_table1-steps.json", force, lambda line: print(line, flush=True))
    plans: list[Path] = []
    for seq in seqs:
        frames = data / f"frames_seq{seq:02d}.h5"
        own = data / f"val_frames_seq{seq:02d}.plan.h5"
        steps.run(f"plan OL+GT seq {seq}", own, plan_file, [frames], map_file=frames, out=own, split="val",
                  force=True, workers=workers)  # fmt: skip
        plans.append(own)
        maps = {m: data / f"{m}_val_seq{seq:02d}.h5" for m in model_names()}
        near = data / f"nearest_val_seq{seq:02d}.h5"
        steps.run(f"fill nearest seq {seq}", near, fill_file, [frames], frames_file=frames, out=near,
                  method="nearest", split="val", force=True)  # fmt: skip
        for key, m in [*maps.items(), ("nearest", near)]:
            out = data / f"{key}_val_seq{seq:02d}.plan.h5"
            steps.run(f"plan {key} seq {seq}", out, plan_file, [m], map_file=m, out=out, force=True, workers=workers)
            plans.append(out)
        risk = data / f"ours_risk_val_seq{seq:02d}.plan.h5"
        cal = data / "ours.calibration.h5"
        row = f"{display_name('ours')}, risk-aware"
        steps.run(f"plan ours risk seq {seq}", risk, plan_risk_file, [maps["ours"], cal], map_file=maps["ours"],
                  out=risk, calibration_file=cal, row=row, workers=workers)  # fmt: skip
        plans.append(risk)
    return plans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data"), help="the data folder reproduce wrote")
    ap.add_argument("--out", type=Path, default=Path("/tmp/val_table1"))
    ap.add_argument("--seqs", type=int, nargs="+", default=[0, 2, 3])
    ap.add_argument("--force", action="store_true", help="replan every row, up to date or not")
    args = ap.parse_args()
    t = time.perf_counter()
    plans = val_plans(args.data, args.seqs, force=args.force)
    summary = score_plans(plans, args.out, split="val", force=True, figures_on=False, name="val")
    print(f"planned and scored in {time.perf_counter() - t:.0f} s; tables in {args.out}")
    print(summary.markdown1)
    print((args.out / "val.differences.md").read_text())


if __name__ == "__main__":
    main()
