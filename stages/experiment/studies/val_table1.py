"""Table 1 on val: the rows of ``make reproduce-table1`` planned and scored on the val splits of
the training sequences, so a model, threshold or budget is compared where choosing is allowed.

Plans OL and GT of each val split, every table model's val maps (inpainted by the runner for
the risk calibrations), Nearest fill and Ours risk-aware (under Ours' calibration, fitted on
those same val maps: the risk-aware row here is in-sample), then scores them with
``split="val"``: Table 1 and the paired differences (cluster-bootstrap intervals, row minus
Ours). Plans are kept in the study's folder and reused while their inputs are unchanged (a step
memo of their own).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from stages.experiment.runner import plan_risk_file
from stages.experiment.steps import Steps
from stages.experiment.studies import Study, StudyInputs, StudyReport
from stages.models.registry import display_name
from stages.pipelines.fill import fill_file
from stages.pipelines.plan import plan_file
from stages.pipelines.score import score_plans

#: The risk-aware row's model.
RISK_MODEL = "ours"


def val_plans(inputs: StudyInputs, steps: Steps, workers: int = 2) -> list[Path]:
    """Every row's val plans of the training sequences, through ``steps``."""
    data = inputs.work_dir
    plans: list[Path] = []
    for i, (seq, frames) in enumerate(sorted(inputs.frames.items())):
        own = data / f"val_frames_seq{seq:02d}.plan.h5"
        steps.run(f"plan OL+GT seq {seq}", own, plan_file, [frames], map_file=frames, out=own, split="val",
                  force=True, workers=workers)  # fmt: skip
        plans.append(own)
        maps = {m: files[i] for m, files in inputs.val_maps.items()}
        near = data / f"nearest_val_seq{seq:02d}.h5"
        steps.run(f"fill nearest seq {seq}", near, fill_file, [frames], frames_file=frames, out=near,
                  method="nearest", split="val", force=True)  # fmt: skip
        for key, m in [*maps.items(), ("nearest", near)]:
            out = data / f"{key}_val_seq{seq:02d}.plan.h5"
            steps.run(f"plan {key} seq {seq}", out, plan_file, [m], map_file=m, out=out, force=True, workers=workers)
            plans.append(out)
        if RISK_MODEL in maps:
            risk = data / f"{RISK_MODEL}_risk_val_seq{seq:02d}.plan.h5"
            cal = inputs.calibrations[RISK_MODEL]
            steps.run(f"plan {RISK_MODEL} risk seq {seq}", risk, plan_risk_file, [maps[RISK_MODEL], cal],
                      map_file=maps[RISK_MODEL], out=risk, calibration_file=cal,
                      row=f"{display_name(RISK_MODEL)}, risk-aware", workers=workers)  # fmt: skip
            plans.append(risk)
    return plans


def run(inputs: StudyInputs, workers: int = 2) -> StudyReport:
    inputs.work_dir.mkdir(parents=True, exist_ok=True)
    steps = Steps(inputs.work_dir / "val_table1-steps.json", False)
    plans = val_plans(inputs, steps, workers)
    with tempfile.TemporaryDirectory(dir=inputs.work_dir) as tmp:
        out = Path(tmp) / "val"
        summary = score_plans(plans, out, split="val", force=True, figures_on=False, name="val")
        differences = out / "val.differences.md"
        diff = differences.read_text(encoding="utf-8") if differences.exists() else ""
    return StudyReport(f"{summary.markdown1}\n{diff}")


STUDY = Study("val-table1", "Table 1 on val: how do the rows compare where choosing is allowed?", run)
