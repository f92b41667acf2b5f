"""The training loop every model shares: Adam for G and D, constant-then-linear learning rate,
validation each epoch, checkpoints every epoch, exact resume, DDP under torchrun.

Determinism: the model is initialised from ``seed``; each epoch's batch order comes from a
generator seeded with ``seed + epoch``; PatchNCE's patch sampling uses its own generator that
is checkpointed. On CPU, ``--resume`` therefore continues bit for bit (a test checks it).

Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in
DistributedDataParallel (gloo on CPU, NCCL on CUDA), batches come from a
DistributedSampler, and rank 0 alone validates, logs and writes files.
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DistributedSampler

from stages.core.errors import OutputError, first_line, is_no_room
from stages.models.base import InpaintModel
from stages.models.common import decode
from stages.models.data import PairDataset
from stages.models.registry import TrainConfig

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> Dist:
    """Join the process group that torchrun describes in the environment (no-op otherwise)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def lr_factor(epoch: int, cfg: TrainConfig) -> float:
    """1 for the first ``epochs_constant`` epochs (0-based), then linearly towards 0:
    ``1 - (epoch + 1 - epochs_constant) / (epochs_decay + 1)``, as pix2pix and CUT schedule it."""
    return 1.0 - max(0, epoch + 1 - cfg.epochs_constant) / float(cfg.epochs_decay + 1)


@torch.no_grad()
def evaluate(
    model: InpaintModel, x: np.ndarray, y: np.ndarray, device: torch.device, batch: int = 8,
    figures_of: Callable[[np.ndarray], dict[str, float]] | None = None,
) -> dict[str, float]:  # fmt: skip
    """Validation figures of ``model`` on compact scans ``x`` and maps ``y`` (N, h, w).

    Class IoU on the pixels the scan did not see (``val_miou_unknown``,
    ``val_road_iou_unknown``, ``val_iou_<class>``); ``figures_of`` (predicted compact maps
    (N, h, w) -> figures) replaces them, as the training pipeline does to add speckle and
    skeleton branches (:func:`stages.metrics.map_quality.map_quality`), the figures that tell
    whether a planner could use the maps.
    """
    from stages.core.map_quality import unseen_iou
    from stages.models.common import N_KNOWN

    model.eval()
    preds = []
    for i in range(0, len(x), batch):
        xb = torch.from_numpy(x[i : i + batch]).long().to(device)
        preds.append(decode(model.scores(xb)).cpu().numpy().astype(np.uint8))
    model.train()
    pred = np.concatenate(preds) if preds else np.zeros_like(y)
    figures = unseen_iou(pred, x, y, N_KNOWN) if figures_of is None else figures_of(pred)
    renamed = {"miou": "miou_unknown", "road_iou": "road_iou_unknown"}
    return {f"val_{renamed.get(k, k)}": v for k, v in figures.items()}


def _rng_state() -> dict[str, torch.Tensor]:
    """Every RNG state as plain tensors, so checkpoints load with ``weights_only=True`` (no pickle)."""
    _, keys, pos, has_gauss, gauss = cast(tuple[str, np.ndarray, int, int, float], np.random.get_state(legacy=True))
    version, internal, _ = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
        "numpy_rest": torch.tensor([pos, has_gauss, gauss], dtype=torch.float64),
        "python": torch.tensor([version, *internal], dtype=torch.int64),
    }


def _set_rng_state(s: dict[str, torch.Tensor]) -> None:
    torch.set_rng_state(s["torch"])
    pos, has_gauss, gauss = s["numpy_rest"].tolist()
    np.random.set_state(("MT19937", s["numpy_keys"].numpy().astype(np.uint32), int(pos), int(has_gauss), float(gauss)))
    py = s["python"].tolist()
    random.setstate((py[0], tuple(py[1:]), None))


@dataclass
class TrainResult:
    log: list[dict]
    epochs_run: int
    seconds: float
    images_per_s: float


def epoch_order(dataset: PairDataset, epoch: int, seed: int, dd: Dist) -> list[int]:
    """The sample indices this process visits in ``epoch``, in order.

    One process: a permutation seeded with ``seed + epoch`` (the one ``DataLoader(shuffle=True)``
    gives with that generator, which first draws a base seed from it; runs made before this
    function existed keep their order). Under torchrun: this rank's share of DistributedSampler.
    """
    if dd.world > 1:
        sampler: DistributedSampler[int] = DistributedSampler(dataset, dd.world, dd.rank, shuffle=True, seed=seed)
        sampler.set_epoch(epoch)
        return list(sampler)
    g = torch.Generator().manual_seed(seed + epoch)
    torch.empty((), dtype=torch.int64).random_(generator=g)
    return torch.randperm(len(dataset), generator=g).tolist()


@dataclass
class _Run:
    """The mutable state of one training run: what a checkpoint holds."""

    model: InpaintModel
    opt_g: torch.optim.Optimizer
    opt_d: torch.optim.Optimizer
    log: list[dict]
    start_epoch: int = 0
    start_step: int = 0
    sums: dict[str, float] | None = None

    def state(self, epoch: int, batches_done: int) -> dict:
        return {"model": self.model.state_dict(), "opt_g": self.opt_g.state_dict(), "opt_d": self.opt_d.state_dict(),
                "epoch": epoch, "batches_done": batches_done, "sums": json.dumps(self.sums or {}),
                "log": json.dumps(self.log), "rng": _rng_state()}  # fmt: skip

    def restore(self, path: Path, device: torch.device) -> None:
        """Continue from a checkpoint: mid-epoch (same batch order, the rest of the epoch) or
        after a finished epoch."""
        state = torch.load(path, map_location=device, weights_only=True)
        self.model.load_state_dict(state["model"])
        self.opt_g.load_state_dict(state["opt_g"])
        self.opt_d.load_state_dict(state["opt_d"])
        self.log = json.loads(state["log"])
        if int(state.get("batches_done", 0)) > 0:
            self.start_epoch, self.start_step = state["epoch"], int(state["batches_done"])
            self.sums = json.loads(state["sums"])
        else:
            self.start_epoch = state["epoch"] + 1
        _set_rng_state(state["rng"])


def _save_checkpoint(ckpt: Path, state: dict) -> None:
    """Write ``last.pt`` atomically; a failed write leaves the previous checkpoint."""
    tmp = ckpt.with_name("last.pt.partial")
    try:
        torch.save(state, tmp)
    except (OSError, RuntimeError) as err:  # torch reports a failed write as "file write failed"
        tmp.unlink(missing_ok=True)
        why = "the disk is full" if is_no_room(err) else "the disk may be full or not writable"
        raise OutputError(ckpt, f"could not be written ({first_line(err)}): {why}; the previous checkpoint "
                          "is untouched and rerunning the command continues from it") from None  # fmt: skip
    os.replace(tmp, ckpt)


def cpu_bf16_native() -> bool:
    """Whether this CPU runs bfloat16 matmuls and convolutions in hardware (AVX-512 BF16 or AMX).

    Elsewhere oneDNN emulates them: on an AVX2-only CPU a quick DeepFillv2 training step ran
    8.6x slower under bf16 autocast than in fp32 (0.7 vs 6.0 images/s, docs/benchmarks.md).
    """
    caps = getattr(torch.cpu, "get_capabilities", None)
    if caps is None:  # older torch: ask oneDNN
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    c = caps()
    return bool(c.get("avx512_bf16") or c.get("amx_bf16"))


def training_precision(cfg: TrainConfig, device: torch.device) -> str:
    """``"bf16"``, ``"fp16"`` or ``"fp32"``: what a training step runs its matmuls in.

    CUDA: bf16 where the GPU supports it, else fp16 (with a gradient scaler). CPU: bf16 when the
    config asks for it (``cpu_bf16``) and the CPU runs it natively (:func:`cpu_bf16_native`),
    else fp32. Weights and optimiser states are fp32 in every case.
    """
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return "bf16" if cfg.cpu_bf16 and cpu_bf16_native() else "fp32"


class _Stepper:
    """One optimisation step of G then D under :func:`training_precision`'s autocast (a
    gradient scaler for fp16 only)."""

    def __init__(self, net: torch.nn.Module, run: _Run, device: torch.device, precision: str) -> None:
        self.net, self.run, self.device = net, run, device
        self.enabled = precision != "fp32"
        self.dtype = torch.float16 if precision == "fp16" else torch.bfloat16
        self.scaler = torch.amp.GradScaler("cuda", enabled=device.type == "cuda" and precision == "fp16")

    def __call__(self, xb: torch.Tensor, yb: torch.Tensor) -> dict[str, float]:
        with torch.autocast(self.device.type, dtype=self.dtype, enabled=self.enabled):
            loss_g, parts_g, fake = self.net("g", xb, yb)
        self.run.opt_g.zero_grad(set_to_none=True)
        self.scaler.scale(loss_g).backward()
        self.scaler.step(self.run.opt_g)
        with torch.autocast(self.device.type, dtype=self.dtype, enabled=self.enabled):
            loss_d, parts_d = self.net("d", xb, yb, fake)
        self.run.opt_d.zero_grad(set_to_none=True)
        self.scaler.scale(loss_d).backward()
        self.scaler.step(self.run.opt_d)
        self.scaler.update()
        return {"g": float(loss_g.detach()), "d": float(loss_d.detach()), **parts_g, **parts_d}


def train(
    model: InpaintModel,
    train_xy: tuple[np.ndarray, np.ndarray],
    val_xy: tuple[np.ndarray, np.ndarray] | None,
    cfg: TrainConfig,
    run_dir: Path,
    *,
    device: torch.device,
    resume: bool = False,
    epochs: int | None = None,
    checkpoint_every_s: float = 600.0,
    progress: Callable[[int, int, dict], None] | None = None,
    on_epoch: Callable[[dict, int], None] | None = None,
    val_figures: Callable[[np.ndarray, np.ndarray, np.ndarray], dict[str, float]] | None = None,
) -> TrainResult:
    """Train ``model`` in place; checkpoints in ``run_dir`` (``last.pt``), losses in ``losses.csv``.

    A checkpoint is written at the end of every epoch and, within an epoch, after the first
    step that ends ``checkpoint_every_s`` seconds after the previous one; ``resume`` continues
    from it (mid-epoch: the same batch order, the rest of the epoch), bit for bit on CPU.
    An epoch visits ``cfg.images_per_epoch`` images (all of them when 0). ``val_figures``
    (predicted maps, val scans, val maps -> figures) replaces the class IoU of each epoch's
    validation (the pipeline's adds speckle and branches).
    """
    dd = init_distributed(device)
    run_dir.mkdir(parents=True, exist_ok=True)
    total_epochs = cfg.epochs if epochs is None else epochs
    model.to(device)
    net: torch.nn.Module = model
    if dd.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dd.local_rank] if device.type == "cuda" else None, find_unused_parameters=True
        )
    betas = (cfg.beta1, cfg.beta2)
    run = _Run(model, torch.optim.Adam(model.generator_parameters(), lr=cfg.lr, betas=betas),
               torch.optim.Adam(model.discriminator_parameters(), lr=cfg.lr, betas=betas), [])  # fmt: skip
    ckpt = run_dir / "last.pt"
    if resume and ckpt.exists():
        run.restore(ckpt, device)
    step_fn = _Stepper(net, run, device, training_precision(cfg, device))
    dataset = PairDataset(*train_xy)
    csv_path = run_dir / "losses.csv"
    if dd.main:
        _write_csv(csv_path, run.log)  # the losses of exactly the epochs the checkpoint holds
    tb = _tensorboard(run_dir) if dd.main else None
    t0 = last_save = time.perf_counter()
    images = 0
    per_epoch = epoch_images(len(dataset), cfg)
    val_x, val_y = val_xy if val_xy is not None else (np.zeros((0, 1, 1), np.uint8), np.zeros((0, 1, 1), np.uint8))
    has_val = dd.main and len(val_x) > 0
    figures_of = None
    if has_val and val_figures is not None:
        figures_of = lambda pred: val_figures(pred, val_x, val_y)  # noqa: E731
    for epoch in range(run.start_epoch, total_epochs):
        for opt in (run.opt_g, run.opt_d):
            for group in opt.param_groups:
                group["lr"] = cfg.lr * lr_factor(epoch, cfg)
        order = epoch_order(dataset, epoch, cfg.seed, dd)[: per_epoch // dd.world]
        first = run.start_step if epoch == run.start_epoch else 0
        if epoch != run.start_epoch or run.sums is None:
            run.sums = {}
        n_steps = math.ceil(len(order) / cfg.batch_size)
        for step in range(first, n_steps):
            idx = torch.tensor(order[step * cfg.batch_size : (step + 1) * cfg.batch_size])
            parts = step_fn(dataset.x[idx].long().to(device), dataset.y[idx].long().to(device))
            images += len(idx) * dd.world
            for k, v in parts.items():
                run.sums[k] = run.sums.get(k, 0.0) + v
            if progress is not None and dd.main:  # in images, so the bar shows images/s
                seen = min((step + 1) * cfg.batch_size * dd.world, per_epoch)
                progress(epoch * per_epoch + seen, total_epochs * per_epoch, {"epoch": epoch})
            # Rank 0 alone decides and saves: model and optimiser states are the same on every rank.
            if dd.main and step + 1 < n_steps and time.perf_counter() - last_save >= checkpoint_every_s:
                _save_checkpoint(ckpt, run.state(epoch, step + 1))
                last_save = time.perf_counter()
        entry = {"epoch": epoch, "lr": cfg.lr * lr_factor(epoch, cfg),
                 **{k: v / max(n_steps, 1) for k, v in run.sums.items()}}  # fmt: skip
        if has_val:
            entry |= evaluate(model, val_x, val_y, device, figures_of=figures_of)
        run.log.append(entry)
        if dd.main:
            if on_epoch is not None:
                on_epoch(entry, total_epochs)
            _log_epoch(tb, entry, epoch)
            _save_checkpoint(ckpt, run.state(epoch, 0))
            last_save = time.perf_counter()
            _write_csv(csv_path, run.log)
        if dd.world > 1:
            dist.barrier()
    dt = time.perf_counter() - t0
    if tb is not None:
        tb.close()
    return TrainResult(run.log, total_epochs - run.start_epoch, dt, images / dt if dt > 0 else 0.0)


def epoch_images(n_frames: int, cfg: TrainConfig) -> int:
    """Images one epoch visits: ``cfg.images_per_epoch`` (a random subset each epoch, so the
    time of an epoch does not grow with the data), or every frame when that is 0 or more."""
    return n_frames if cfg.images_per_epoch <= 0 else min(cfg.images_per_epoch, n_frames)


def _log_epoch(tb: SummaryWriter | None, entry: dict, epoch: int) -> None:
    if tb is None:
        return
    for k, v in entry.items():
        if k != "epoch" and isinstance(v, float) and math.isfinite(v):
            tb.add_scalar(k, v, epoch)


def _write_csv(path: Path, log: list[dict]) -> None:
    """Rewrite ``losses.csv`` from the log (atomically), so it never holds an epoch twice."""
    if not log:
        path.unlink(missing_ok=True)
        return
    fields = list(dict.fromkeys(k for entry in log for k in entry))
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(log)
    os.replace(tmp, path)


def _tensorboard(run_dir: Path) -> SummaryWriter | None:
    """A SummaryWriter when TensorBoard is installed (optional), else None."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(run_dir / "tb"))
