"""Full-size (256 px) networks against the 128 px quick networks: training and val cost.

Usage: python bench/full_size_bench.py [--steps 8] [--models ours pix2pix] [--frames data/frames_seq00.h5]

For every model, the training loop's own step (``_Stepper``: G then D, Adam, the precision
this CPU trains the quick preset in) at batch 4, median of ``--steps`` steps after two
warm-up steps, and validation inference (batch 8), for

* ``128 px``: the networks of the quick preset of issue 25 (frames pooled to 128 px, the
  output expanded back: the baseline the 2.0x budget of issue 43 is measured against);
* ``256 px (quick preset)``: the quick preset's networks, whose outputs are the frames'
  256 x 256, and the alternatives of :data:`CANDIDATES` (overrides on them).

Prints seconds per 1,000 training images, the ratio to the 128 px networks of the same model
measured in the same process (the figure issue 43 bounds by 2.0), the generator's parameters,
and the projected training time of the quick budget (7,200 images + 6 validations of 400
frames). Inputs are real scans from a frames file when given (else random sparse maps);
untrained weights, as speed does not depend on them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from models_bench import _pairs  # the same training batches as the models bench (bench/ is on sys.path)

from stages.models.registry import PRESETS, build_model, model_config, model_names
from stages.models.training import _Run, _Stepper, training_precision

#: The quick networks of issue 25 (128 px work size): overrides on today's quick sizes.
AT_128_PX: dict[str, dict[str, Any]] = {
    "ours": {"local_enhancer": False},
    "pix2pixhd": {"local_enhancer": False},
    "pix2pix": {},
    "deepfillv2": {"refiner_width": 0},
}
#: 256 px networks: the quick preset's (``{}``) and the alternatives tried, as overrides.
CANDIDATES: dict[str, list[dict[str, Any]]] = {
    "ours": [{}, {"local_kernel": 3}, {"local_blocks": 1}],
    "pix2pixhd": [{}, {"local_kernel": 3}, {"local_blocks": 1}],
    "pix2pix": [{}, {"num_downs": 8}],
    "deepfillv2": [{}, {"refiner_width": 8}],
}


def _rates(name: str, overrides: dict[str, Any], px: int, frames: Path | None, steps: int) -> tuple[float, float, int]:
    """(training s per image, val s per image, generator parameters)."""
    torch.manual_seed(0)
    tcfg = PRESETS["quick"].train
    model = build_model(name, model_config(name, "quick", **overrides))
    betas = (tcfg.beta1, tcfg.beta2)
    run = _Run(model, torch.optim.Adam(model.generator_parameters(), lr=tcfg.lr, betas=betas),
               torch.optim.Adam(model.discriminator_parameters(), lr=tcfg.lr, betas=betas), [])  # fmt: skip
    step = _Stepper(model, run, torch.device("cpu"), training_precision(tcfg, torch.device("cpu")))
    x, y = _pairs(frames, px, 8)
    xb, yb = x[: tcfg.batch_size], y[: tcfg.batch_size]
    for _ in range(2):
        step(xb, yb)
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        step(xb, yb)
        times.append(time.perf_counter() - t)
    model.eval()
    val = []
    with torch.no_grad():
        model.scores(x)
        for _ in range(3):
            t = time.perf_counter()
            model.scores(x)
            val.append(time.perf_counter() - t)
    n_g = sum(p.numel() for p in model.generator_parameters())
    return float(np.median(times)) / tcfg.batch_size, float(np.median(val)) / len(x), n_g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, default=Path("data/frames_seq00.h5"))
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--models", nargs="+", default=None)
    args = ap.parse_args()
    tcfg = PRESETS["quick"].train
    images = tcfg.images_per_epoch * tcfg.epochs
    val_images = tcfg.val_frames * tcfg.epochs
    precision = training_precision(tcfg, torch.device("cpu"))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, training in {precision}; "
          f"quick budget {images} images + {val_images} val")  # fmt: skip
    print(f"{'model':10s} {'network':34s} {'G params':>9s} {'train s/1k img':>14s} {'x 128 px':>8s} "
          f"{'val s/1k':>8s} {'budget min':>10s}")  # fmt: skip
    for name in args.models or model_names():
        base = _rates(name, AT_128_PX.get(name, {}), 128, args.frames, args.steps)
        rows = [("128 px (issue 25's quick)", base)]
        rows += [
            (f"256 px {o or '(quick preset)'}", _rates(name, o, 256, args.frames, args.steps))
            for o in CANDIDATES.get(name, [{}])
        ]
        for label, (tr, va, n_g) in rows:
            budget = (tr * images + va * val_images) / 60
            print(f"{name:10s} {label:34s} {n_g / 1e6:8.2f}M {1000 * tr:14.1f} {tr / base[0]:8.2f} "
                  f"{1000 * va:8.1f} {budget:10.1f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
