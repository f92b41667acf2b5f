"""Does bfloat16 training (the quick preset on CPU) learn what fp32 learns?

Usage: python bench/bf16_check.py --frames data/frames_seq00.h5 [--model ours] [--steps 300]

Trains the quick model twice from the same initialisation on the same batches, once in fp32
and once under CPU bf16 autocast, and prints: images/s of each, the mean relative difference of
the generator loss over the steps, and the val road IoU / mIoU on unseen pixels at the end.
Agreement criterion (docs/models.md): val road IoU within 0.02 of fp32's. Run it alone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from stages.models.data import load_pairs
from stages.models.registry import PRESETS, build_model, model_config
from stages.models.training import evaluate


def _train(name: str, x: np.ndarray, y: np.ndarray, steps: int, bf16: bool) -> tuple[object, list[float], float]:
    torch.manual_seed(0)
    model = build_model(name, model_config(name, "quick"))
    og = torch.optim.Adam(model.generator_parameters(), lr=2e-4, betas=(0.5, 0.999))
    od = torch.optim.Adam(model.discriminator_parameters(), lr=2e-4, betas=(0.5, 0.999))
    rng = np.random.default_rng(0)
    losses = []
    t = time.perf_counter()
    for _ in range(steps):
        idx = torch.from_numpy(rng.integers(0, len(x), 4))
        xb, yb = torch.from_numpy(x)[idx].long(), torch.from_numpy(y)[idx].long()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            lg, _, fake = model("g", xb, yb)
        og.zero_grad()
        lg.backward()
        og.step()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            ld, _ = model("d", xb, yb, fake)
        od.zero_grad()
        ld.backward()
        od.step()
        losses.append(float(lg.detach()))
    return model, losses, 4 * steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, nargs="+", default=[Path("data/frames_seq00.h5")])
    ap.add_argument("--model", default="ours")
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    work = PRESETS["quick"].train.work_px
    x, y, _ = load_pairs(args.frames, "train", work)
    vx, vy, _ = load_pairs(args.frames, "val", work)
    keep = np.linspace(0, len(vx) - 1, min(400, len(vx))).astype(int)
    results = {}
    for bf16 in (False, True):
        model, losses, ips = _train(args.model, x, y, args.steps, bf16)
        val = evaluate(model, vx[keep], vy[keep], torch.device("cpu"))
        results[bf16] = (losses, ips, val)
        print(f"{'bf16' if bf16 else 'fp32'}: {ips:.1f} images/s, final G loss {np.mean(losses[-20:]):.3f}, "
              f"val road IoU {val['val_road_iou_unknown']:.3f}, mIoU {val['val_miou_unknown']:.3f}")  # fmt: skip
    l32, l16 = np.array(results[False][0]), np.array(results[True][0])
    rel = np.abs(l16 - l32) / np.maximum(np.abs(l32), 1e-6)
    print(f"speed-up {results[True][1] / results[False][1]:.2f}x; G loss relative difference: "
          f"first 10 steps {rel[:10].mean():.3f}, all steps {rel.mean():.3f}")  # fmt: skip
    d = results[True][2]["val_road_iou_unknown"] - results[False][2]["val_road_iou_unknown"]
    print(f"val road IoU bf16 - fp32: {d:+.3f} ({'agrees' if abs(d) <= 0.02 else 'DISAGREES'}: criterion |d| <= 0.02)")


if __name__ == "__main__":
    main()
