"""Model benchmark (CPU): inference FPS per model and preset at batch 1 and 8, bf16 vs fp32,
training images/s of the quick preset under each CPU setting, and peak RSS.

Usage: python bench/models_bench.py [--frames data/frames_seq00.h5] [--skip-paper] [--skip-inference]
       [--no-compile] [--steps 10] [--models ours pix2pixhd]

Training throughput is the training loop's own step (``_Stepper``: G then D, Adam, autocast as
the preset asks) on batches of the quick preset (4 images at 128 px), median of ``--steps``
steps after two warm-up steps, for each setting:

* ``fp32``: no autocast; ``bf16``: bfloat16 autocast (the quick preset's choice where the CPU
  runs bf16 natively; emulated bf16 is timed over 3 steps only, it is several times slower);
* ``+ channels-last``: the networks in NHWC;
* ``+ compile``: generator and discriminator through ``torch.compile`` (inductor; the
  compile time is printed apart and not in the rate), in the precision the preset trains in;
* ``, 1 thread``: one intra-op thread; ``, 2 procs x 1 thread``: two such trainings at once in
  two processes, their images/s summed (what training two models side by side gives).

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
        from stages.core.labels import to_compact
        from stages.io.frames import open_frames

        with open_frames(frames) as f:
            lid = to_compact(f["lidar"][:n])
        factor = lid.shape[-1] // px
        return torch.from_numpy(pool_classes(lid, factor) if factor >= 1 else lid).long()
    rng = np.random.default_rng(0)
    x = np.where(rng.random((n, px, px)) < 0.2, rng.integers(1, 12, (n, px, px)), 0)
    return torch.from_numpy(x).long()


def _pairs(frames: Path | None, px: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(scan, aggregated map) batches as training sees them (pooled to ``px``); random without frames."""
    if frames is not None and frames.exists():
        from stages.core.labels import to_compact
        from stages.io.frames import open_frames

        with open_frames(frames) as f:
            lid, gt = to_compact(f["lidar"][:n]), to_compact(f["gt"][:n])
        factor = lid.shape[-1] // px
        return torch.from_numpy(pool_classes(lid, factor)).long(), torch.from_numpy(pool_classes(gt, factor)).long()
    x = _inputs(None, px, n)
    return x, x.clone()


def _train_rate(name: str, setting: str, frames: Path | None, steps: int, threads: int) -> tuple[float, float]:
    """(images/s, compile seconds) of the quick training step of ``name`` under ``setting``
    (``"fp32"`` or ``"bf16"``, then ``" + channels-last"`` or ``" + compile"``)."""
    from stages.models.training import _Run, _Stepper

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    tcfg = PRESETS["quick"].train
    x, y = _pairs(frames, tcfg.work_px or 256, tcfg.batch_size)
    model = build_model(name, model_config(name, "quick"))
    if "channels-last" in setting:
        model = model.to(memory_format=torch.channels_last)
    if "compile" in setting:
        model.generator = torch.compile(model.generator)
        model.discriminator = torch.compile(model.discriminator)
    betas = (tcfg.beta1, tcfg.beta2)
    run = _Run(model, torch.optim.Adam(model.generator_parameters(), lr=tcfg.lr, betas=betas),
               torch.optim.Adam(model.discriminator_parameters(), lr=tcfg.lr, betas=betas), [])  # fmt: skip
    step = _Stepper(model, run, torch.device("cpu"), setting.split(" ")[0])
    t = time.perf_counter()
    step(x, y)  # the first step compiles
    compile_s = time.perf_counter() - t if "compile" in setting else 0.0
    step(x, y)
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        step(x, y)
        times.append(time.perf_counter() - t)
    return tcfg.batch_size / float(np.median(times)), compile_s


def _rate_worker(args: tuple[str, str, Path | None, int]) -> float:
    return _train_rate(*args, threads=1)[0]


def _training_throughput(args: argparse.Namespace) -> None:
    import multiprocessing as mp

    from stages.models.training import cpu_bf16_native, training_precision

    tcfg = PRESETS["quick"].train
    threads = torch.get_num_threads()
    shipped = training_precision(tcfg, torch.device("cpu"))
    native = cpu_bf16_native()
    settings = ["fp32", "fp32 + channels-last", "bf16", "bf16 + channels-last",
                *([] if args.no_compile else [f"{shipped} + compile"])]  # fmt: skip
    print(f"\ntraining, quick preset: batch {tcfg.batch_size} at {tcfg.work_px or 256} px, images/s (median of "
          f"{args.steps} steps; {threads} threads unless named). This CPU runs bf16 "
          f"{'natively' if native else 'emulated (no AVX-512 BF16 / AMX)'}: the preset trains in "
          f"{shipped}.")  # fmt: skip
    for name in args.models or model_names():
        rates = {}
        for setting in settings:
            # Emulated bf16 is several times slower: a few steps say so.
            n = args.steps if native or not setting.startswith("bf16") else 3
            rate, compile_s = _train_rate(name, setting, args.frames, n, threads)
            rates[setting] = rate
            extra = f" (compiled in {compile_s:.0f} s)" if compile_s else ""
            print(f"  {name:10s} {setting:24s} {rate:6.1f}{extra}", flush=True)
        one = _train_rate(name, shipped, args.frames, args.steps, 1)[0]
        print(f"  {name:10s} {shipped + ', 1 thread':24s} {one:6.1f}", flush=True)
        with mp.get_context("spawn").Pool(2) as pool:
            pair = pool.map(_rate_worker, [(name, shipped, args.frames, args.steps)] * 2)
        print(f"  {name:10s} {shipped + ', 2 procs x 1 thread':24s} {sum(pair):6.1f} ({pair[0]:.1f} + {pair[1]:.1f}); "
              f"vs {shipped} on {threads} threads: {sum(pair) / rates[shipped]:.2f}x", flush=True)  # fmt: skip
        torch.set_num_threads(threads)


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
    ap.add_argument("--skip-inference", action="store_true", help="only the training throughput")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile setting (minutes to compile)")
    ap.add_argument("--steps", type=int, default=10, help="timed training steps per setting")
    ap.add_argument("--models", nargs="+", default=None, help="training throughput of these models only")
    args = ap.parse_args()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for preset in ("quick", "paper"):
        if args.skip_inference or (preset == "paper" and args.skip_paper):
            continue
        px = PRESETS[preset].train.work_px or 256  # 0: the frames' size, 256 px here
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
    _training_throughput(args)
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
