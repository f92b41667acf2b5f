"""What every inpainting model shares: input/output encoding, GAN losses, L1*, PatchNCE.

Class maps use the compact class set of :mod:`stages.core.labels` (index 0 = unknown).

* **Input**: a one-hot map over all compact classes, the unknown class being the explicit
  "unknown" channel: ``(B, N_CLASSES, H, W)``.
* **Output**: scores over the known classes only, ``(B, N_KNOWN, H, W)``; ``argmax + 1`` is
  the predicted compact class (a model never predicts "unknown").
* **Targets**: GT pixels that are unknown (never observed by the aggregated map) carry no
  label; reconstruction terms ignore them and the discriminator sees them blanked out on both
  the real and the generated side, so it cannot use them as a cue.
* **Real vs generated for the discriminator**: a real target is a hard one-hot map; a
  generator's softmax is soft, which a discriminator tells apart at once (and then stops
  teaching). occplan feeds the discriminator *hard* one-hot maps on both sides: the generated
  one is ``onehot(argmax(p))`` in the forward pass with the gradient of ``p`` in the backward
  pass (straight-through), so the only difference left is the layout of the classes.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
import torch.nn.functional as F
from torch import nn

from stages.core.labels import COMPACT_CLASSES

N_CLASSES = len(COMPACT_CLASSES)  # input channels: compact classes incl. unknown (index 0)
N_KNOWN = N_CLASSES - 1  # output channels: known classes 1..N_CLASSES-1


def encode_input(compact: torch.Tensor) -> torch.Tensor:
    """(B, H, W) long compact classes -> (B, N_CLASSES, H, W) float one-hot (channel 0 = unknown)."""
    return F.one_hot(compact.long(), N_CLASSES).permute(0, 3, 1, 2).float()


def encode_target(compact: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, H, W) compact GT -> one-hot over known classes (B, N_KNOWN, H, W) and known mask (B, 1, H, W)."""
    onehot = F.one_hot(compact.long(), N_CLASSES).permute(0, 3, 1, 2).float()
    return onehot[:, 1:], (compact > 0).unsqueeze(1).float()


def decode(scores: torch.Tensor) -> torch.Tensor:
    """(B, N_KNOWN, H, W) scores -> (B, H, W) long compact classes (1..N_KNOWN); a tie goes to the
    first of the tied classes."""
    # max's indices are argmax's (both documented to return the first maximal value), and on the
    # CPU 2.5x faster over the channel axis of NCHW: 14.5 -> 5.8 ms a 256 px frame, a tenth of a
    # closed-loop step.
    return scores.max(dim=1).indices + 1


def straight_through(probs: torch.Tensor) -> torch.Tensor:
    """Hard one-hot of ``probs`` (B, C, H, W) in the forward pass, the gradient of ``probs`` backwards."""
    # max's indices are argmax's, ~3x faster over NCHW's channel axis on the CPU (see decode).
    hard = F.one_hot(probs.max(dim=1).indices, probs.shape[1]).permute(0, 3, 1, 2).to(probs.dtype)
    return hard + probs - probs.detach()


# ------------------------------------------------------------------------------- losses


def mean_loss(losses: Iterable[torch.Tensor]) -> torch.Tensor:
    """The mean of scalar losses, added in order (what ``sum(...) / n`` computes, typed)."""
    items = list(losses)
    total = items[0]
    for t in items[1:]:
        total = total + t
    return total / len(items)


def lsgan_loss(pred: torch.Tensor, real: bool) -> torch.Tensor:
    """Least-squares GAN: mean (pred - 1)^2 for real, mean pred^2 for fake."""
    return ((pred - (1.0 if real else 0.0)) ** 2).mean()


def bce_gan_loss(pred: torch.Tensor, real: bool) -> torch.Tensor:
    """Vanilla GAN (pix2pix): binary cross-entropy on logits."""
    return F.binary_cross_entropy_with_logits(pred, torch.full_like(pred, 1.0 if real else 0.0))


def hinge_d_loss(real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
    """Hinge loss of the discriminator (SN-PatchGAN): mean relu(1 - real) + mean relu(1 + fake)."""
    return F.relu(1.0 - real).mean() + F.relu(1.0 + fake).mean()


def hinge_g_loss(fake: torch.Tensor) -> torch.Tensor:
    """Hinge loss of the generator: -mean D(fake)."""
    return -fake.mean()


def inpainting_l1(probs: torch.Tensor, x_compact: torch.Tensor) -> torch.Tensor:
    """The paper's inpainting-targeted L1 (Eq. 2): L1 between G(x) and x over the input's
    non-zero (observed) pixels only, normalised by their count, averaged over the batch.

    Parameters
    ----------
    probs
        (B, N_KNOWN, H, W) generator probabilities.
    x_compact
        (B, H, W) input compact classes (0 = unknown).
    """
    x_onehot, known = encode_target(x_compact)
    per_pixel = (probs - x_onehot).abs().sum(dim=1, keepdim=True) * known
    count = known.sum(dim=(1, 2, 3)).clamp(min=1.0)
    return (per_pixel.sum(dim=(1, 2, 3)) / count).mean()


def masked_l1(probs: torch.Tensor, target_onehot: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """L1 to the target over its known pixels, normalised by their count per sample."""
    per_pixel = (probs - target_onehot).abs().sum(dim=1, keepdim=True) * known
    return (per_pixel.sum(dim=(1, 2, 3)) / known.sum(dim=(1, 2, 3)).clamp(min=1.0)).mean()


def masked_cross_entropy(scores: torch.Tensor, target_onehot: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of class scores (B, C, H, W) to a one-hot target over its known pixels,
    normalised by their count per sample (computed in float32, also under autocast)."""
    per_pixel = -(F.log_softmax(scores.float(), dim=1) * target_onehot).sum(dim=1, keepdim=True) * known
    return (per_pixel.sum(dim=(1, 2, 3)) / known.sum(dim=(1, 2, 3)).clamp(min=1.0)).mean()


def patch_nce_loss(q: torch.Tensor, k: torch.Tensor, tau: float = 0.07) -> torch.Tensor:
    """PatchNCE (CUT) of one layer: q, k (B, S, C) L2-normalised; the positive of q[b, s] is
    k[b, s], the negatives the other S - 1 locations of the same image; keys are detached.

    Returns the mean cross entropy with the positive in column 0.
    """
    k = k.detach()
    b, s, _ = q.shape
    l_pos = (q * k).sum(dim=-1, keepdim=True)  # (B, S, 1)
    l_neg = torch.bmm(q, k.transpose(1, 2))  # (B, S, S)
    eye = torch.eye(s, dtype=torch.bool, device=q.device)[None]
    l_neg = l_neg.masked_fill(eye, -10.0)  # a location is not its own negative
    logits = torch.cat([l_pos, l_neg], dim=2) / tau
    target = torch.zeros(b * s, dtype=torch.long, device=q.device)
    return F.cross_entropy(logits.reshape(b * s, s + 1), target)


class PatchNCEHeads(nn.Module):
    """A 2-layer MLP head per feature layer (256 units, L2-normalised output), as in CUT."""

    def __init__(self, channels: list[int], units: int = 256) -> None:
        super().__init__()
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(c, units), nn.ReLU(), nn.Linear(units, units)) for c in channels
        )

    def forward(
        self, feats_q: list[torch.Tensor], feats_k: list[torch.Tensor], n_patches: int = 256, tau: float = 0.07,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:  # fmt: skip
        """Mean PatchNCE over layers; ``n_patches`` locations are sampled per layer (same for q and k)."""
        losses = []
        for head, fq, fk in zip(self.heads, feats_q, feats_k, strict=True):
            h, w = fq.shape[-2:]
            flat_q = fq.flatten(2).transpose(1, 2)  # (B, HW, C)
            flat_k = fk.flatten(2).transpose(1, 2)
            n = min(n_patches, h * w)
            idx = torch.randperm(h * w, generator=generator, device="cpu")[:n].to(fq.device)
            q = F.normalize(head(flat_q[:, idx]), dim=-1)
            k = F.normalize(head(flat_k[:, idx]), dim=-1)
            losses.append(patch_nce_loss(q, k, tau))
        return torch.stack(losses).mean()


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def init_weights(module: nn.Module, gain: float = 0.02) -> None:
    """N(0, 0.02) convolutions and N(1, 0.02) norm scales, as pix2pix / pix2pixHD do."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)) and not hasattr(m, "weight_orig"):
            nn.init.normal_(m.weight, 0.0, gain)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.normal_(m.weight, 1.0, gain)
            nn.init.zeros_(m.bias)
