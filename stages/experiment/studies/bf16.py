"""Does bfloat16 training (the quick preset on CPU) learn what fp32 learns?

Trains the quick model twice from the same initialisation on the same batches, once in fp32 and
once under CPU bf16 autocast, on the first training sequence's pairs, and reports: images/s of
each, the mean relative difference of the generator loss over the steps, and the val road IoU /
mIoU on unseen pixels at the end. Agreement criterion (docs/models.md): val road IoU within 0.02
of fp32's.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from stages.experiment.studies import Study, StudyInputs, StudyReport
from stages.models.base import InpaintModel
from stages.models.data import load_pairs
from stages.models.registry import PRESETS, build_model, model_config
from stages.models.training import evaluate

#: The model trained; training steps of each run; the agreement criterion on val road IoU.
MODEL = "ours"
STEPS = 300
TOLERANCE = 0.02


def _train(name: str, x: np.ndarray, y: np.ndarray, steps: int, bf16: bool) -> tuple[InpaintModel, list[float], float]:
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


def run(inputs: StudyInputs, steps: int = STEPS) -> StudyReport:
    files = [inputs.first_frames]
    work = PRESETS["quick"].train.work_px
    x, y, _ = load_pairs(files, "train", work)
    vx, vy, _ = load_pairs(files, "val", work)
    keep = np.linspace(0, len(vx) - 1, min(400, len(vx))).astype(int)
    results = {}
    md = []
    for bf16 in (False, True):
        model, losses, ips = _train(MODEL, x, y, steps, bf16)
        val = evaluate(model, vx[keep], vy[keep], torch.device("cpu"))
        results[bf16] = (losses, ips, val)
        md.append(f"* {'bf16' if bf16 else 'fp32'}: {ips:.1f} images/s, final G loss {np.mean(losses[-20:]):.3f}, "
                  f"val road IoU {val['val_road_iou_unknown']:.3f}, mIoU {val['val_miou_unknown']:.3f}")  # fmt: skip
    l32, l16 = np.array(results[False][0]), np.array(results[True][0])
    rel = np.abs(l16 - l32) / np.maximum(np.abs(l32), 1e-6)
    md.append(f"* speed-up {results[True][1] / results[False][1]:.2f}x; G loss relative difference: "
              f"first 10 steps {rel[:10].mean():.3f}, all steps {rel.mean():.3f}")  # fmt: skip
    d = results[True][2]["val_road_iou_unknown"] - results[False][2]["val_road_iou_unknown"]
    verdict = "agrees" if abs(d) <= TOLERANCE else "DISAGREES"
    md.append(f"* val road IoU bf16 - fp32: {d:+.3f} ({verdict}: criterion |d| <= {TOLERANCE})")
    return StudyReport(f"{steps} steps of {MODEL} on {files[0].name}, each way.\n\n" + "\n".join(md) + "\n")


STUDY = Study("bf16", "Does bfloat16 training (the quick preset on CPU) learn what fp32 learns?", run)
