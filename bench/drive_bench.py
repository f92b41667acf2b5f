"""Log-replay latency: ``occplan drive`` frame by frame with a quick model on this CPU.

Usage: python bench/drive_bench.py --frames data/frames_seq00.h5 [--model models/ours.h5]
       [--calibration data/ours.calibration.h5] [--n 300]

Drives the first ``--n`` test frames (in driving order) with the model (a trained one when
given, else an untrained quick Ours: inference costs the same, planning on its maps does not)
in both planner modes (argmax; risk, with ``--calibration`` when given), with and without plan
reuse, and prints per-stage median / p95 / max and the share of frames over the 100 ms
budget. Targets (issues 15 and 24): end-to-end median <= 50 ms and p95 <= 100 ms on 2 cores.
Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from stages.drive.online import DriveConfig
from stages.drive.pipeline import drive_file, model_predictor


def _untrained_predictor() -> object:
    from stages.models.inference import predict_maps
    from stages.models.registry import PRESETS, build_model, model_config

    torch.manual_seed(0)
    model = build_model("ours", model_config("ours", "quick")).eval()
    work = PRESETS["quick"].train.work_px

    def predict(scan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pred, road = predict_maps(model, scan[None], work, torch.device("cpu"))
        return pred[0], road[0].astype(np.float32)

    return predict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--model", type=Path)
    ap.add_argument("--calibration", type=Path, help="the model's occplan.calibration file (risk mode)")
    ap.add_argument("--n", type=int, default=300)
    args = ap.parse_args()
    cal = None
    if args.calibration is not None:
        from stages.io.calibration import read_calibration

        cal = read_calibration(args.calibration)[0]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    predictor = model_predictor(args.model)[0] if args.model else _untrained_predictor()
    from stages.io.frames import open_frames

    with open_frames(args.frames) as f:
        ids = f["frame"][...][f["split"][...] == 2]
    last = int(np.sort(ids)[min(args.n, len(ids)) - 1])
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("argmax", "risk"):
            for warm in (True, False):
                cfg = DriveConfig(layer="pred", mode=mode, warm_start=warm, calibration=cal if mode == "risk" else None)
                s = drive_file(args.frames, Path(tmp) / f"{mode}{warm}.h5", cfg, predictor=predictor, split="test",
                               last=last).summary  # fmt: skip
                parts = "  ".join(f"{k} {v.median:.1f}/{v.p95:.1f}/{v.max:.0f}" for k, v in s.latency_ms.items())
                print(f"{mode:6s} reuse={'on ' if warm else 'off'} {s.frames} frames  median/p95/max ms: {parts}  "
                      f"over 100 ms {s.over_budget_pct:.1f} %  reused {s.reused_pct:.0f} %")  # fmt: skip
    print("targets: total median <= 50 ms, p95 <= 100 ms")


if __name__ == "__main__":
    main()
