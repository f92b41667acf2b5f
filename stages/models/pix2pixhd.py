"""Pix2PixHD networks: the coarse-to-fine GlobalGenerator (+ optional LocalEnhancer) and the
multi-scale conditional PatchGAN discriminator, as in Wang et al. 2018.

GlobalGenerator: reflection pad, 7x7 conv (ngf), ``n_downsample`` stride-2 3x3 convs
(channels double), ``n_blocks`` ResNet blocks, as many transposed convs, 7x7 conv; instance
norm without affine parameters. The reference ends in tanh for RGB; occplan outputs class
scores, so the last conv is left linear (no parameters change: tanh has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from stages.models.base import InpaintModel
from stages.models.common import (
    N_CLASSES,
    N_KNOWN,
    init_weights,
    lsgan_loss,
    mean_loss,
)
from stages.models.spec import ModelSpec


def _norm(c: int) -> nn.Module:
    return nn.InstanceNorm2d(c, affine=False)


class ResnetBlock(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3), _norm(dim), nn.ReLU(True),
            nn.ReflectionPad2d(1), nn.Conv2d(dim, dim, 3), _norm(dim),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.block(x)


@dataclass(frozen=True)
class GeneratorConfig:
    in_ch: int
    out_ch: int
    ngf: int = 64
    n_downsample: int = 4
    n_blocks: int = 9
    local_enhancer: bool = False
    #: Kernel of the local enhancer's two full-size convolutions (pix2pixHD: 7).
    local_kernel: int = 7
    #: ResNet blocks of the local enhancer's branch (pix2pixHD: 3).
    local_blocks: int = 3


class GlobalGenerator(nn.Module):
    """``features(x)`` also returns the encoder features PatchNCE uses: the input, the first
    conv block, every downsampling and the middle ResNet block (see :attr:`nce_layers`)."""

    def __init__(self, cfg: GeneratorConfig) -> None:
        super().__init__()
        ngf, nd = cfg.ngf, cfg.n_downsample
        layers: list[nn.Module] = [
            nn.Sequential(nn.ReflectionPad2d(3), nn.Conv2d(cfg.in_ch, ngf, 7), _norm(ngf), nn.ReLU(True))
        ]
        for i in range(nd):
            c = ngf * 2**i
            layers.append(nn.Sequential(nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), _norm(2 * c), nn.ReLU(True)))
        c = ngf * 2**nd
        layers += [ResnetBlock(c) for _ in range(cfg.n_blocks)]
        for i in range(nd):
            c = ngf * 2 ** (nd - i)
            layers.append(
                nn.Sequential(
                    nn.ConvTranspose2d(c, c // 2, 3, stride=2, padding=1, output_padding=1),
                    _norm(c // 2),
                    nn.ReLU(True),
                )
            )
        self.body = nn.ModuleList(layers)
        self.head: nn.Module = nn.Sequential(nn.ReflectionPad2d(3), nn.Conv2d(ngf, cfg.out_ch, 7))
        # Indices into body whose outputs PatchNCE compares (-1 = the input itself).
        self.nce_layers = [-1, 0, *range(1, nd + 1), nd + max(cfg.n_blocks // 2, 1)]
        self.nce_channels = [cfg.in_ch, ngf, *[ngf * 2 ** (i + 1) for i in range(nd)], ngf * 2**nd]
        self.cfg = cfg

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x))

    def backbone(self, x: torch.Tensor) -> torch.Tensor:
        """Everything but the output conv (what a LocalEnhancer adds its branch to)."""
        h = x
        for layer in self.body:
            h = layer(h)
        return h

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        wanted = set(self.nce_layers)
        feats = [x] if -1 in wanted else []
        h = x
        last = max(self.nce_layers)
        for i, layer in enumerate(self.body):
            h = layer(h)
            if i in wanted:
                feats.append(h)
            if i >= last:
                break
        return feats


class LocalEnhancer(nn.Module):
    """pix2pixHD's LocalEnhancer: a full-resolution branch of ``ngf // 2`` channels whose
    downsampled features (``ngf``) are summed with those of a GlobalGenerator of width ``ngf``
    run at half resolution, then upsampled.

    Both widths follow the config's ``ngf`` (pix2pixHD: global 64, local 32), so switching the
    enhancer on adds a small full-size branch to the generator a preset sizes, not another
    generator of the paper's width.
    """

    def __init__(self, cfg: GeneratorConfig) -> None:
        super().__init__()
        if cfg.ngf % 2:
            raise ValueError(f"a local enhancer needs an even ngf (its branch has ngf / 2 channels), not {cfg.ngf}")
        g, k = cfg.ngf // 2, cfg.local_kernel
        if k % 2 == 0:
            raise ValueError(f"the local enhancer's kernel must be odd, not {k}")
        self.global_g = GlobalGenerator(GeneratorConfig(cfg.in_ch, cfg.out_ch, cfg.ngf, cfg.n_downsample, cfg.n_blocks))
        self.global_g.head = nn.Identity()  # its output conv is the enhancer's (pix2pixHD drops it too)
        self.down = nn.Sequential(
            nn.ReflectionPad2d(k // 2), nn.Conv2d(cfg.in_ch, g, k), _norm(g), nn.ReLU(True),
            nn.Conv2d(g, 2 * g, 3, stride=2, padding=1), _norm(2 * g), nn.ReLU(True),
        )  # fmt: skip
        self.up = nn.Sequential(
            *[ResnetBlock(2 * g) for _ in range(cfg.local_blocks)],
            nn.ConvTranspose2d(2 * g, g, 3, stride=2, padding=1, output_padding=1), _norm(g), nn.ReLU(True),
            nn.ReflectionPad2d(k // 2), nn.Conv2d(g, cfg.out_ch, k),
        )  # fmt: skip
        self.nce_layers = self.global_g.nce_layers
        self.nce_channels = self.global_g.nce_channels
        self.cfg = cfg

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = F.avg_pool2d(x, 3, stride=2, padding=1, count_include_pad=False)
        return self.up(self.down(x) + self.global_g.backbone(half))

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.global_g.features(F.avg_pool2d(x, 3, stride=2, padding=1, count_include_pad=False))


def build_generator(cfg: GeneratorConfig) -> GlobalGenerator | LocalEnhancer:
    return LocalEnhancer(cfg) if cfg.local_enhancer else GlobalGenerator(cfg)


@dataclass(frozen=True)
class DiscriminatorConfig:
    in_ch: int
    ndf: int = 64
    n_layers: int = 3
    num_d: int = 2


class NLayerDiscriminator(nn.Module):
    """pix2pixHD's PatchGAN (kernel 4, padding 2, LeakyReLU 0.2, no norm on the first conv);
    returns every layer's output (the last is the patch map) for feature matching."""

    def __init__(self, in_ch: int, ndf: int, n_layers: int) -> None:
        super().__init__()
        kw, pad = 4, int(math.ceil((4 - 1) / 2))
        seq = [nn.Sequential(nn.Conv2d(in_ch, ndf, kw, 2, pad), nn.LeakyReLU(0.2, True))]
        nf = ndf
        for _ in range(1, n_layers):
            prev, nf = nf, min(nf * 2, 512)
            seq.append(nn.Sequential(nn.Conv2d(prev, nf, kw, 2, pad), _norm(nf), nn.LeakyReLU(0.2, True)))
        prev, nf = nf, min(nf * 2, 512)
        seq.append(nn.Sequential(nn.Conv2d(prev, nf, kw, 1, pad), _norm(nf), nn.LeakyReLU(0.2, True)))
        seq.append(nn.Sequential(nn.Conv2d(nf, 1, kw, 1, pad)))
        self.layers = nn.ModuleList(seq)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for layer in self.layers:
            x = layer(x)
            out.append(x)
        return out


class MultiscaleDiscriminator(nn.Module):
    """``num_d`` PatchGANs; copy i sees the input average-pooled i times (3x3, stride 2)."""

    def __init__(self, cfg: DiscriminatorConfig) -> None:
        super().__init__()
        self.ds = nn.ModuleList(NLayerDiscriminator(cfg.in_ch, cfg.ndf, cfg.n_layers) for _ in range(cfg.num_d))
        self.cfg = cfg

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        out = []
        for i, d in enumerate(self.ds):
            if i:
                x = F.avg_pool2d(x, 3, stride=2, padding=1, count_include_pad=False)
            out.append(d(x))
        return out


def lsgan_d_step(discriminator: nn.Module, fake: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    """The multi-scale LSGAN discriminator loss on (input, real) vs (input, generated)."""
    real = discriminator(torch.cat([fake["xin"], fake["real"]], dim=1))
    gen = discriminator(torch.cat([fake["xin"], fake["fake"]], dim=1))
    d_real = mean_loss(lsgan_loss(s[-1], True) for s in real)
    d_fake = mean_loss(lsgan_loss(s[-1], False) for s in gen)
    return 0.5 * (d_real + d_fake), {"d_real": float(d_real.detach()), "d_fake": float(d_fake.detach())}


def feature_matching(real: list[list[torch.Tensor]], fake: list[list[torch.Tensor]], n_layers: int) -> torch.Tensor:
    """pix2pixHD's discriminator feature matching: L1 over intermediate features, scaled by
    1/num_D and 4/(n_layers+1); real features are detached."""
    num_d = len(real)
    w_d, w_f = 1.0 / num_d, 4.0 / (n_layers + 1)
    loss = torch.zeros((), device=fake[0][0].device)
    for rd, fd in zip(real, fake, strict=True):
        for r, f in zip(rd[:-1], fd[:-1], strict=True):
            loss = loss + w_d * w_f * F.l1_loss(f, r.detach())
    return loss


# ------------------------------------------------------------------ the Pix2PixHD baseline


@dataclass(frozen=True)
class HDNetworksConfig:
    """The Pix2PixHD generator and multi-scale discriminator sizes (shared by ours and pix2pixhd)."""

    ngf: int = 64
    n_downsample: int = 4
    n_blocks: int = 9
    local_enhancer: bool = False
    local_kernel: int = 7
    local_blocks: int = 3
    ndf: int = 64
    n_layers_d: int = 3
    num_d: int = 2


def build_hd_networks(cfg: HDNetworksConfig) -> tuple[GlobalGenerator | LocalEnhancer, MultiscaleDiscriminator]:
    """Generator (one-hot input -> known-class scores) and conditional discriminator on (input, map)."""
    sizes = (cfg.ngf, cfg.n_downsample, cfg.n_blocks, cfg.local_enhancer, cfg.local_kernel, cfg.local_blocks)
    g = build_generator(GeneratorConfig(N_CLASSES, N_KNOWN, *sizes))
    d = MultiscaleDiscriminator(DiscriminatorConfig(N_CLASSES + N_KNOWN, cfg.ndf, cfg.n_layers_d, cfg.num_d))
    return g, d


@dataclass(frozen=True)
class Pix2PixHDConfig(HDNetworksConfig):
    w_fm: float = 10.0
    #: A local VGG19 weights file for the perceptual term (off: cannot be downloaded here).
    vgg_weights: str | None = None


class Pix2PixHDModel(InpaintModel):
    """The Pix2PixHD baseline: LSGAN + discriminator feature matching (weight 10).

    The VGG perceptual term needs ImageNet-pretrained VGG19 weights; nothing can be fetched
    here, so it is off unless ``vgg_weights`` names a local file (see docs/models.md).
    """

    name = "pix2pixhd"

    def __init__(self, cfg: Pix2PixHDConfig) -> None:
        super().__init__()
        if cfg.vgg_weights is not None:
            raise ValueError(
                "the VGG perceptual loss needs torchvision's VGG19 and a local weights file; "
                "this build has no torchvision: leave vgg_weights unset"
            )
        self.generator, self.discriminator = build_hd_networks(cfg)
        self.cfg = cfg
        init_weights(self)

    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        g = self.generate(x, y)
        pred_fake = self.discriminator(torch.cat([g["xin"], g["fake"]], dim=1))
        with torch.no_grad():
            pred_real = self.discriminator(torch.cat([g["xin"], g["real"]], dim=1))
        gan = mean_loss(lsgan_loss(s[-1], True) for s in pred_fake)
        fm = feature_matching(pred_real, pred_fake, self.cfg.n_layers_d)
        loss = gan + self.cfg.w_fm * fm
        return loss, {"g_gan": float(gan.detach()), "g_fm": float(fm.detach())}, self.for_d(g)

    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        return lsgan_d_step(self.discriminator, fake)


SPEC = ModelSpec(
    "pix2pixhd", "Pix2PixHD", 30, Pix2PixHDConfig, Pix2PixHDModel,
    quick={"ngf": 16, "n_downsample": 3, "n_blocks": 3, "ndf": 16, "n_layers_d": 2, "num_d": 2,
           "local_enhancer": True},
    tiny={"ngf": 8, "n_downsample": 2, "n_blocks": 1, "ndf": 8, "n_layers_d": 2, "num_d": 2},
)  # fmt: skip
