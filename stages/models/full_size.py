"""A network at half the frames' size, brought to their full size by a learned upsampler.

At 0.4 m pixels a 256 px frame is what the planner checks against a 0.3 m tolerance; a
network that predicts at 128 px (0.8 m) and is expanded back leaves a perfect map's plans
off the road in 22.5 % of frames (docs/models.md, "What bounds the targets at this scale").
Running a whole network at 256 px costs ~4x its 128 px step on the CPU. The cheap way, as
pix2pixHD's LocalEnhancer does for its generator: keep the network at half size and add a
small full-size branch that sees the 256 px scan. For the generators that have no single
feature map to add a branch to (pix2pix's U-Net, DeepFill's two stages), the branch here
refines their half-size class scores:

    s_half = core(pool(x))                                  (B, K, H/2, W/2)
    u      = bilinear_x2(s_half)                            (B, K, H, W)
    s      = u + conv(ResBlocks(conv([onehot(x), u])))      (B, K, H, W)

The residual form starts near plain bilinear upsampling (under the N(0, 0.02) init the
residual's spread is about a third of the scores'), so a fresh refiner is close to the
half-size network, and what it learns is where the full-size scan says a border lies.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from stages.models.common import N_CLASSES


def pool_classes_torch(compact: torch.Tensor) -> torch.Tensor:
    """(B, H, W) long compact classes -> (B, H/2, W/2): each 2 x 2 block takes its most frequent
    *known* class (ties to the lower id), unknown (0) only when the block has none: the
    training data's pooling (:func:`stages.models.data.pool_classes`), in torch.
    """
    onehot = F.one_hot(compact.long(), N_CLASSES).permute(0, 3, 1, 2).float()
    counts = F.avg_pool2d(onehot[:, 1:], 2)  # (B, K, H/2, W/2), unknown left out
    best = counts.max(dim=1)
    return torch.where(best.values > 0, best.indices + 1, torch.zeros_like(best.indices))


class _ResBlock(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3), nn.InstanceNorm2d(dim), nn.ReLU(True),
            nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3), nn.InstanceNorm2d(dim),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.block(x)


class ScoreRefiner(nn.Module):
    """A learned x2 upsampler of class scores, conditioned on the full-size one-hot scan.

    Parameters
    ----------
    n_scores
        Class-score channels (in and out).
    width
        Channels of the full-size branch.
    n_blocks
        ResNet blocks of the branch, at full size.
    """

    def __init__(self, n_scores: int, width: int, n_blocks: int = 1) -> None:
        super().__init__()
        self.inp = nn.Sequential(
            nn.ReflectionPad2d(1), nn.Conv2d(N_CLASSES + n_scores, width, 3), nn.InstanceNorm2d(width), nn.ReLU(True)
        )
        self.blocks = nn.Sequential(*[_ResBlock(width) for _ in range(n_blocks)])
        self.out = nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(width, n_scores, 3))

    def forward(self, x_onehot: torch.Tensor, scores_half: torch.Tensor) -> torch.Tensor:
        """``x_onehot`` (B, N_CLASSES, H, W), ``scores_half`` (B, K, H/2, W/2) -> (B, K, H, W)."""
        up = F.interpolate(scores_half, size=x_onehot.shape[-2:], mode="bilinear", align_corners=False)
        return up + self.out(self.blocks(self.inp(torch.cat([x_onehot, up.to(x_onehot.dtype)], dim=1))))


class HalfSizeGenerator(nn.Module):
    """A generator run on the class-pooled half-size scan, its scores refined to full size.

    ``forward`` takes and returns what a full-size generator does: the one-hot scan
    (B, N_CLASSES, H, W) in, class scores (B, K, H, W) out.
    """

    def __init__(self, core: nn.Module, n_scores: int, width: int, n_blocks: int = 1) -> None:
        super().__init__()
        self.core = core
        self.refiner = ScoreRefiner(n_scores, width, n_blocks)

    def forward(self, x_onehot: torch.Tensor) -> torch.Tensor:
        half = pool_classes_torch(x_onehot.argmax(dim=1))
        half_onehot = F.one_hot(half, N_CLASSES).permute(0, 3, 1, 2).to(x_onehot.dtype)
        return self.refiner(x_onehot, self.core(half_onehot))
