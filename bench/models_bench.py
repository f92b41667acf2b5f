"""Model benchmark (CPU): inference FPS per model and preset at batch 1 and 8, bf16 vs fp32,
training images/s of the quick preset, and peak RSS.

Usage: python bench/models_bench.py [--frames data/frames_seq00.h5] [--skip-paper]

Inputs are real scans from a frames file when given (else random sparse maps). Untrained
weights: speed does not depend on them; the bf16 agreement is reported for what it is worth
(a trained model's agreement is measured by `occplan inpaint --bf16`).
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np
import torch

from stages.models.data import pool_classes
from stages.models.registry import PRESETS, build_model, model_config, model_names


def _inputs(frames: Path | None, px: int, n: int) -> torch.Tensor:
    if frames is not None and frames.exists():
        from stages.io.frames import open_frames
        from stages.labels import to_compact

        with open_frames(frames) as f:
            lid = to_compact(f["lidar"][:n])
        factor = lid.shape[-1] // px
        return torch.from_numpy(pool_classes(lid, factor) if factor >= 1 else lid).long()
    rng = np.random.default_rng(0)
    x = np.where(rng.random((n, px, px)) < 0.2, rng.integers(1, 12, (n, px, px)), 0)
    return torch.from_numpy(x).long()


def _fps(model: torch.nn.Module, x: torch.Tensor, batch: int, runs: int, bf16: bool = False) -> float:
    model.eval()
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else torch.autocast("cpu", enabled=False)
    with torch.no_grad(), ctx:
        model.scores(x[:batch])  # warm-up
        times = []
        for _ in range(runs):
            t = time.perf_counter()
            model.scores(x[:batch])
            times.append(time.perf_counter() - t)
    return batch / float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--skip-paper", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for preset in ("quick", "paper"):
        if preset == "paper" and args.skip_paper:
            continue
        px = PRESETS[preset].train.work_px
        x = _inputs(args.frames, px, 8)
        for name in model_names():
            model = build_model(name, model_config(name, preset))
            n_g = sum(p.numel() for p in model.generator_parameters())
            runs = 3 if preset == "paper" else 10
            f1 = _fps(model, x, 1, runs)
            f8 = _fps(model, x, 8, max(2, runs // 3))
            fb = _fps(model, x, 1, runs, bf16=True)
            with torch.no_grad():
                a = model.scores(x[:4]).argmax(1)
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    b = model.scores(x[:4]).argmax(1)
            agree = float((a == b).float().mean())
            print(
                f"{preset:5s} {name:10s} {px} px  G {n_g / 1e6:7.2f}M  batch 1: {f1:6.1f} FPS ({1000 / f1:6.0f} ms)  "
                f"batch 8: {f8:6.1f} img/s  bf16 batch 1: {fb:6.1f} FPS (argmax agreement {100 * agree:.2f} %)"
            )
    # Training throughput of the quick preset.
    tcfg = PRESETS["quick"].train
    x = _inputs(args.frames, tcfg.work_px, tcfg.batch_size)
    for name in model_names():
        model = build_model(name, model_config(name, "quick"))
        og = torch.optim.Adam(model.generator_parameters(), lr=2e-4)
        od = torch.optim.Adam(model.discriminator_parameters(), lr=2e-4)
        times = []
        for step in range(6):
            t = time.perf_counter()
            loss, _, fake = model("g", x, x)
            og.zero_grad()
            loss.backward()
            og.step()
            d, _ = model("d", x, x, fake)
            od.zero_grad()
            d.backward()
            od.step()
            if step:
                times.append(time.perf_counter() - t)
        print(
            f"train quick {name:10s} batch {tcfg.batch_size} at {tcfg.work_px} px: "
            f"{tcfg.batch_size / np.median(times):6.1f} images/s"
        )
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
