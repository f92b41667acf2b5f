"""Pix2Pix networks (Isola et al. 2017): the U-Net 256 generator and the 70x70 PatchGAN.

U-Net: 8 stride-2 4x4 convolutions down and 8 transposed ones up with skip concatenation,
batch norm, dropout 0.5 in the three innermost non-bottleneck decoder blocks. The reference
ends in tanh for RGB; occplan's last layer is linear (class scores), same parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from stages.models.base import InpaintModel
from stages.models.common import (
    N_CLASSES,
    N_KNOWN,
    bce_gan_loss,
    init_weights,
    masked_l1,
)
from stages.models.full_size import HalfSizeGenerator
from stages.models.spec import ModelSpec


class UnetBlock(nn.Module):
    """One level of the U-Net: down, the inner levels, up, and the skip concatenation."""

    def __init__(
        self, outer: int, inner: int, in_ch: int | None = None, sub: nn.Module | None = None,
        outermost: bool = False, innermost: bool = False, dropout: bool = False,
    ) -> None:  # fmt: skip
        super().__init__()
        self.outermost = outermost
        in_ch = outer if in_ch is None else in_ch
        down = nn.Conv2d(in_ch, inner, 4, 2, 1, bias=False)
        layers: list[nn.Module]
        if outermost:
            assert sub is not None
            up = nn.ConvTranspose2d(inner * 2, outer, 4, 2, 1)
            layers = [down, sub, nn.ReLU(True), up]
        elif innermost:
            up = nn.ConvTranspose2d(inner, outer, 4, 2, 1, bias=False)
            layers = [nn.LeakyReLU(0.2, True), down, nn.ReLU(True), up, nn.BatchNorm2d(outer)]
        else:
            assert sub is not None
            up = nn.ConvTranspose2d(inner * 2, outer, 4, 2, 1, bias=False)
            layers = [
                nn.LeakyReLU(0.2, True),
                down,
                nn.BatchNorm2d(inner),
                sub,
                nn.ReLU(True),
                up,
                nn.BatchNorm2d(outer),
            ]
            if dropout:
                layers.append(nn.Dropout(0.5))
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x) if self.outermost else torch.cat([x, self.model(x)], 1)


@dataclass(frozen=True)
class UnetConfig:
    in_ch: int
    out_ch: int
    ngf: int = 64
    num_downs: int = 8  # 8 for 256 x 256 inputs


class UnetGenerator(nn.Module):
    def __init__(self, cfg: UnetConfig) -> None:
        super().__init__()
        g = cfg.ngf
        block = UnetBlock(g * 8, g * 8, innermost=True)
        for _ in range(cfg.num_downs - 5):
            block = UnetBlock(g * 8, g * 8, sub=block, dropout=True)
        block = UnetBlock(g * 4, g * 8, sub=block)
        block = UnetBlock(g * 2, g * 4, sub=block)
        block = UnetBlock(g, g * 2, sub=block)
        self.model = UnetBlock(cfg.out_ch, g, in_ch=cfg.in_ch, sub=block, outermost=True)
        self.cfg = cfg
        # PatchNCE layers (when ours is trained with this generator): the input and the first
        # four encoder outputs, as CUT samples a U-Net's encoder.
        self.nce_channels = [cfg.in_ch, g, g * 2, g * 4, g * 8]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The input and the outputs of the first four down convolutions (before their norm)."""
        feats, h, block = [x], x, self.model
        while len(feats) < len(self.nce_channels):
            layers = list(block.model)
            sub = next(i for i, m in enumerate(layers) if isinstance(m, UnetBlock))
            down = next(i for i, m in enumerate(layers[:sub]) if isinstance(m, nn.Conv2d))
            for m in layers[: down + 1]:
                h = m(h)
            feats.append(h)
            h = h.clone()  # the next level starts with an in-place LeakyReLU
            for m in layers[down + 1 : sub]:  # the down path's norm, if any
                h = m(h)
            nxt = layers[sub]
            assert isinstance(nxt, UnetBlock)
            block = nxt
        return feats


@dataclass(frozen=True)
class PatchGanConfig:
    in_ch: int
    ndf: int = 64
    n_layers: int = 3  # 3 = the 70 x 70 receptive field


class PatchGan(nn.Module):
    """pix2pix's PatchGAN (kernel 4, padding 1, batch norm, LeakyReLU 0.2)."""

    def __init__(self, cfg: PatchGanConfig) -> None:
        super().__init__()
        ndf = cfg.ndf
        seq: list[nn.Module] = [nn.Conv2d(cfg.in_ch, ndf, 4, 2, 1), nn.LeakyReLU(0.2, True)]
        mult = 1
        for n in range(1, cfg.n_layers):
            prev, mult = mult, min(2**n, 8)
            seq += [
                nn.Conv2d(ndf * prev, ndf * mult, 4, 2, 1, bias=False),
                nn.BatchNorm2d(ndf * mult),
                nn.LeakyReLU(0.2, True),
            ]
        prev, mult = mult, min(2**cfg.n_layers, 8)
        seq += [
            nn.Conv2d(ndf * prev, ndf * mult, 4, 1, 1, bias=False),
            nn.BatchNorm2d(ndf * mult),
            nn.LeakyReLU(0.2, True),
        ]
        seq += [nn.Conv2d(ndf * mult, 1, 4, 1, 1)]
        self.model = nn.Sequential(*seq)
        self.cfg = cfg

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


# ------------------------------------------------------------------ the Pix2Pix baseline


@dataclass(frozen=True)
class Pix2PixConfig:
    ngf: int = 64
    num_downs: int = 8
    ndf: int = 64
    n_layers_d: int = 3
    w_l1: float = 100.0
    #: Channels of a full-size branch (:mod:`stages.models.full_size`): with it the U-Net runs
    #: on the half-size scan (``num_downs`` for that size) and its scores are refined to the
    #: frames' size; 0 runs the U-Net at the work size itself.
    refiner_width: int = 0
    refiner_blocks: int = 1


class Pix2PixModel(InpaintModel):
    """The Pix2Pix baseline: conditional vanilla GAN (BCE) + 100 x L1 to the target (known GT pixels)."""

    name = "pix2pix"

    def __init__(self, cfg: Pix2PixConfig) -> None:
        super().__init__()
        unet = UnetGenerator(UnetConfig(N_CLASSES, N_KNOWN, cfg.ngf, cfg.num_downs))
        self.generator: nn.Module = (
            HalfSizeGenerator(unet, N_KNOWN, cfg.refiner_width, cfg.refiner_blocks) if cfg.refiner_width else unet
        )
        self.discriminator = PatchGan(PatchGanConfig(N_CLASSES + N_KNOWN, cfg.ndf, cfg.n_layers_d))
        self.cfg = cfg
        init_weights(self)

    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        g = self.generate(x, y)
        gan = bce_gan_loss(self.discriminator(torch.cat([g["xin"], g["fake"]], dim=1)), True)
        l1 = masked_l1(g["probs"], g["y_onehot"], g["y_known"])
        loss = gan + self.cfg.w_l1 * l1
        return loss, {"g_gan": float(gan.detach()), "g_l1": float(l1.detach())}, self.for_d(g)

    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        d_real = bce_gan_loss(self.discriminator(torch.cat([fake["xin"], fake["real"]], dim=1)), True)
        d_fake = bce_gan_loss(self.discriminator(torch.cat([fake["xin"], fake["fake"]], dim=1)), False)
        return 0.5 * (d_real + d_fake), {"d_real": float(d_real.detach()), "d_fake": float(d_fake.detach())}


SPEC = ModelSpec(
    "pix2pix", "Pix2Pix", 20, Pix2PixConfig, Pix2PixModel,
    quick={"ngf": 16, "num_downs": 7, "ndf": 16, "n_layers_d": 2},
    tiny={"ngf": 8, "num_downs": 5, "ndf": 8, "n_layers_d": 2},
)  # fmt: skip
