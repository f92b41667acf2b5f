"""GPU figures in one prepared script (< 5 minutes wherever a CUDA device is present).

Usage: python bench/gpu.py

1. Paper-size ours (GlobalGenerator ngf 64, 4 downsamplings, 9 blocks) inference FPS at
   256 px, batch 1: fp32, then AMP (bf16 if supported, else fp16) with channels-last
   (the paper reports 33 FPS on an RTX 3090).
2. A short AMP training run of paper-size ours (20 steps, batch 1): images/s.
3. A 1-GPU NCCL ``torchrun`` smoke test of ``occplan train`` on a tiny synthetic frames file.
Prints "no CUDA device" and exits 0 elsewhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    if not torch.cuda.is_available():
        print("no CUDA device: nothing to measure")
        return
    from stages.models.registry import build_model, model_config

    dev = torch.device("cuda")
    print(f"device: {torch.cuda.get_device_name(dev)}, torch {torch.__version__}")
    model = build_model("ours", model_config("ours", "paper")).to(dev).eval()
    x = torch.randint(0, 12, (1, 256, 256), device=dev)
    dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    for label, amp, cl in (("fp32", False, False), (f"AMP {dtype} + channels-last", True, True)):
        m = model.to(memory_format=torch.channels_last) if cl else model
        with torch.no_grad(), torch.autocast("cuda", dtype=dtype, enabled=amp):
            for _ in range(10):
                m.scores(x)
            torch.cuda.synchronize()
            t = time.perf_counter()
            for _ in range(50):
                m.scores(x)
            torch.cuda.synchronize()
        print(f"ours paper-size 256 px batch 1, {label}: {50 / (time.perf_counter() - t):.1f} FPS")
    model.train()
    og = torch.optim.Adam(model.generator_parameters(), lr=2e-4)
    od = torch.optim.Adam(model.discriminator_parameters(), lr=2e-4)
    scaler = torch.amp.GradScaler("cuda", enabled=dtype == torch.float16)
    y = torch.randint(0, 12, (1, 256, 256), device=dev)
    t = None
    for step in range(25):
        if step == 5:
            torch.cuda.synchronize()
            t = time.perf_counter()
        with torch.autocast("cuda", dtype=dtype):
            loss, _, fake = model("g", x, y)
        og.zero_grad()
        scaler.scale(loss).backward()
        scaler.step(og)
        with torch.autocast("cuda", dtype=dtype):
            d, _ = model("d", x, y, fake)
        od.zero_grad()
        scaler.scale(d).backward()
        scaler.step(od)
        scaler.update()
    torch.cuda.synchronize()
    print(f"AMP training, paper-size ours, batch 1: {20 / (time.perf_counter() - t):.1f} images/s")
    with tempfile.TemporaryDirectory() as tmp:
        from stages.core.geometry import BevGeometry
        from stages.pipelines.render import render_sequence
        from stages.synth.generate import SequenceSpec, generate_sequence
        from stages.synth.lidar import LidarConfig
        from stages.synth.town import TownConfig

        spec = SequenceSpec(
            40, TownConfig(grid_nodes=(3, 3)), seed=5, lidar=LidarConfig(azimuth_res_deg=0.6), window_m=20.0
        )
        generate_sequence(Path(tmp) / "K", 0, spec)
        frames = Path(tmp) / "f.h5"
        render_sequence(Path(tmp) / "K", 0, frames, geom=BevGeometry(128, 0.8))
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "1", "-m", "occplan_cli", "train",
               "--model", "ours", "--frames", str(frames), "--out", str(Path(tmp) / "m.h5"), "--epochs", "1",
               "--device", "cuda"]  # fmt: skip
        t = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
        print(f"torchrun 1 GPU (NCCL) occplan train: exit {res.returncode} in {time.perf_counter() - t:.0f} s")
        if res.returncode:
            print(res.stderr[-2000:])


if __name__ == "__main__":
    main()
