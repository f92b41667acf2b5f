"""DeepFillv2 (Yu et al. 2019) for class maps: gated-convolution coarse and refinement networks
with contextual attention, and the SN-PatchGAN discriminator.

* Input: (the known part of the map as one-hot classes, a ones channel, the mask) where the
  mask is each sample's own unknown pixels (per-sample masks; the public ports share one mask
  across a batch).
* Gated convolution: ``ELU(features) * sigmoid(gate)`` from one convolution.
* Coarse net: encoder to 1/4 resolution, dilated gated convs (rates 2, 4, 8, 16), decoder.
* Refinement net on the coarse result composited with the known pixels: a dilated branch and a
  contextual-attention branch (3 x 3 patches, matched at half the branch's resolution,
  softmax scale 10, only fully known patches attend), concatenated and decoded.
* Output composited with the known pixels; both stages return class scores.
* SN-PatchGAN: 6 spectral-normalised 5 x 5 stride-2 convs on (map, mask), hinge loss.

Two adaptations keep this unnormalised stack training on class maps (docs/models.md has the
measurements): a variance-preserving initialisation for gated-ELU convs, and cross-entropy as
the reconstruction loss of both stages where DeepFill has an L1 on RGB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils import spectral_norm

from stages.models.base import InpaintModel
from stages.models.common import (
    N_KNOWN,
    encode_target,
    hinge_d_loss,
    hinge_g_loss,
    init_weights,
    masked_cross_entropy,
    masked_l1,
    straight_through,
)
from stages.models.full_size import ScoreRefiner, pool_classes_torch
from stages.models.spec import ModelSpec

#: ``1 / sqrt(E[(ELU(f) * sigmoid(g))^2])`` for f, g ~ N(0, 1): the weight std, times
#: sqrt(fan_in), at which a gated-ELU conv passes the second moment of its input on unchanged
#: (Kaiming's argument with DeepFill's activation in place of the ReLU; the expectation is a
#: 1e7-sample Monte Carlo figure, 0.1891).
GATED_ELU_GAIN = 2.30


def init_gated(module: nn.Module, gain: float = GATED_ELU_GAIN) -> None:
    """Weights N(0, gain^2 / fan_in) and zero biases for every convolution of ``module``."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            fan_in = m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1]
            nn.init.normal_(m.weight, 0.0, gain / math.sqrt(fan_in))
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class GatedConv(nn.Module):
    def __init__(self, cin: int, cout: int, k: int = 3, stride: int = 1, dilation: int = 1, act: bool = True) -> None:
        super().__init__()
        pad = dilation * (k - 1) // 2
        self.conv = nn.Conv2d(cin, 2 * cout, k, stride, pad, dilation=dilation)
        self.act = act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f, g = self.conv(x).chunk(2, dim=1)
        if not self.act:
            return f
        return F.elu(f) * torch.sigmoid(g)


class GatedUp(nn.Module):
    """Nearest upsampling by 2, then a gated conv (DeepFillv2's gated deconvolution)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv = GatedConv(cin, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(F.interpolate(x, scale_factor=2, mode="nearest"))


def _encoder(cin: int, c: int) -> list[nn.Module]:
    return [GatedConv(cin, c, 5), GatedConv(c, 2 * c, 3, 2), GatedConv(2 * c, 2 * c), GatedConv(2 * c, 4 * c, 3, 2),
            GatedConv(4 * c, 4 * c), GatedConv(4 * c, 4 * c)]  # fmt: skip


def _dilated(c: int) -> list[nn.Module]:
    return [GatedConv(4 * c, 4 * c, dilation=r) for r in (2, 4, 8, 16)]


def _decoder(c: int, cout: int) -> list[nn.Module]:
    return [GatedConv(4 * c, 4 * c), GatedConv(4 * c, 4 * c), GatedUp(4 * c, 2 * c), GatedConv(2 * c, 2 * c),
            GatedUp(2 * c, c), GatedConv(c, c // 2), GatedConv(c // 2, cout, act=False)]  # fmt: skip


def contextual_attention(
    f: torch.Tensor, mask: torch.Tensor, rate: int = 2, ksize: int = 3, softmax_scale: float = 10.0
) -> torch.Tensor:
    """Fill unknown locations of features ``f`` (B, C, H, W) from known ones, per sample.

    ``mask`` (B, 1, H, W) is 1 where unknown. Patches are matched by cosine similarity at
    1/``rate`` resolution; only patches entirely known attend; the attended patches are pasted
    back (transposed convolution) and upsampled to (H, W).
    """
    b, c, h, w = f.shape
    fd = F.interpolate(f, scale_factor=1.0 / rate, mode="nearest")
    md = F.interpolate(mask, size=fd.shape[2:], mode="nearest")
    out = []
    pad = ksize // 2
    for i in range(b):
        x = fd[i : i + 1]
        patches = F.unfold(x, ksize, padding=pad)  # (1, C*k*k, L)
        n_loc = patches.shape[-1]
        kernels = patches[0].transpose(0, 1).reshape(n_loc, c, ksize, ksize)
        norm = kernels.flatten(1).norm(dim=1).clamp(min=1e-4).view(n_loc, 1, 1, 1)
        valid = (F.unfold(md[i : i + 1], ksize, padding=pad)[0].sum(dim=0) == 0).float()  # (L,)
        if valid.sum() == 0:
            out.append(x)
            continue
        scores = F.conv2d(x, kernels / norm, padding=pad)  # (1, L, h', w')
        scores = scores * valid.view(1, n_loc, 1, 1)
        attn = F.softmax(scores * softmax_scale, dim=1) * valid.view(1, n_loc, 1, 1)
        pasted = F.conv_transpose2d(attn, kernels, padding=pad) / (ksize * ksize)
        out.append(pasted)
    y = torch.cat(out, dim=0)
    y = F.interpolate(y, size=(h, w), mode="nearest")
    return f * (1 - mask) + y * mask


@dataclass(frozen=True)
class DeepFillConfig:
    in_ch: int  # known classes + ones + mask
    out_ch: int
    cnum: int = 48
    d_cnum: int = 64


class DeepFillGenerator(nn.Module):
    def __init__(self, cfg: DeepFillConfig) -> None:
        super().__init__()
        c = cfg.cnum
        self.coarse = nn.Sequential(*_encoder(cfg.in_ch, c), *_dilated(c), *_decoder(c, cfg.out_ch))
        refine_in = cfg.out_ch + 2
        self.conv_branch = nn.Sequential(*_encoder(refine_in, c), *_dilated(c))
        self.attn_in = nn.Sequential(*_encoder(refine_in, c))
        self.attn_out = nn.Sequential(GatedConv(4 * c, 4 * c), GatedConv(4 * c, 4 * c))
        self.merge = nn.Sequential(GatedConv(8 * c, 4 * c), *_decoder(c, cfg.out_ch))
        self.cfg = cfg

    def forward(self, known_onehot: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Coarse and refined class scores (B, out_ch, H, W); ``mask`` (B, 1, H, W) is 1 where unknown."""
        ones = torch.ones_like(mask)
        # channels_last: mkldnn runs these gated (2x-wide) convs ~1.4x faster on CPU in this layout.
        x0 = torch.cat([known_onehot * (1 - mask), ones, mask], dim=1).contiguous(memory_format=torch.channels_last)
        coarse = self.coarse(x0)
        comp = known_onehot * (1 - mask) + F.softmax(coarse, dim=1) * mask
        xin = torch.cat([comp, ones, mask], dim=1).contiguous(memory_format=torch.channels_last)
        a = self.attn_in(xin)
        m_small = F.interpolate(mask, size=a.shape[2:], mode="nearest")
        a = self.attn_out(contextual_attention(a, m_small))
        refined = self.merge(torch.cat([self.conv_branch(xin), a], dim=1))
        return coarse, refined


class DeepFillHalfSize(nn.Module):
    """DeepFill's two stages on the class-pooled half-size scan, its refined scores brought to
    the frames' size by a :class:`~stages.models.full_size.ScoreRefiner` that sees the full-size
    scan; the coarse scores are upsampled bilinearly (their loss is taken at full size).
    Same call as :class:`DeepFillGenerator`.
    """

    def __init__(self, core: DeepFillGenerator, width: int, n_blocks: int = 1) -> None:
        super().__init__()
        self.core = core
        self.refiner = ScoreRefiner(core.cfg.out_ch, width, n_blocks)

    def forward(self, known_onehot: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        full_onehot = torch.cat([mask, known_onehot * (1 - mask)], dim=1)  # the scan, unknown = channel 0
        half = pool_classes_torch(full_onehot.argmax(dim=1))
        half_known, half_seen = encode_target(half)
        coarse, refined = self.core(half_known, 1.0 - half_seen)
        coarse_full = F.interpolate(coarse, size=mask.shape[-2:], mode="bilinear", align_corners=False)
        return coarse_full, self.refiner(full_onehot, refined)


class SNPatchGan(nn.Module):
    """6 spectral-normalised 5 x 5 stride-2 convs, LeakyReLU 0.2; output flattened."""

    def __init__(self, in_ch: int, cnum: int = 64) -> None:
        super().__init__()
        chans = [in_ch, cnum, 2 * cnum, 4 * cnum, 4 * cnum, 4 * cnum, 4 * cnum]
        layers: list[nn.Module] = []
        for a, b in zip(chans, chans[1:], strict=False):
            layers += [spectral_norm(nn.Conv2d(a, b, 5, 2, 2)), nn.LeakyReLU(0.2, True)]
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x.contiguous(memory_format=torch.channels_last)).flatten(1)


# ------------------------------------------------------------------ the DeepFillv2 baseline


#: Reconstruction losses of :class:`DeepFillV2Config` (``recon``).
RECON_LOSSES = ("ce", "l1")


@dataclass(frozen=True)
class DeepFillV2Config:
    """Sizes and loss weights; ``recon`` is the reconstruction loss of both stages: ``"ce"``
    (cross-entropy of the class scores) or ``"l1"`` (L1 of the softmax, DeepFill's pixel loss
    carried over literally; it collapses to one class, see docs/models.md); ``init_gain`` the
    generator's weight std times sqrt(fan_in)."""

    cnum: int = 48
    d_cnum: int = 64
    w_coarse: float = 1.0
    w_refine: float = 1.0
    w_gan: float = 1.0
    recon: str = "ce"
    init_gain: float = GATED_ELU_GAIN
    #: Channels of a full-size branch (:class:`DeepFillHalfSize`): both stages run on the
    #: half-size scan and the refined scores are brought to the frames' size; 0 runs them at
    #: the work size itself.
    refiner_width: int = 0
    refiner_blocks: int = 1


class DeepFillV2Model(InpaintModel):
    """The DeepFillv2 baseline: a reconstruction loss on both stages (known GT pixels; ``recon``),
    SN-PatchGAN with hinge loss.

    The mask of each sample is its own unknown input pixels; the output is composited with the
    known input pixels, as DeepFill does with the known image.
    """

    name = "deepfillv2"

    def __init__(self, cfg: DeepFillV2Config) -> None:
        super().__init__()
        if cfg.recon not in RECON_LOSSES:
            choices = ", ".join(RECON_LOSSES)
            raise ValueError(f"unknown DeepFillv2 reconstruction loss {cfg.recon!r}; choose from {choices}")
        core = DeepFillGenerator(DeepFillConfig(N_KNOWN + 2, N_KNOWN, cfg.cnum, cfg.d_cnum))
        self.generator: nn.Module = (
            DeepFillHalfSize(core, cfg.refiner_width, cfg.refiner_blocks) if cfg.refiner_width else core
        )
        self.discriminator = SNPatchGan(N_KNOWN + 1, cfg.d_cnum)
        self.cfg = cfg
        # N(0, 0.02) suits networks with a norm after every conv. DeepFill has none: through its
        # ~40 gated convs that init left an output std of ~1e-14, and PyTorch's default (std
        # 1 / sqrt(3 fan_in), biases) one whose input-dependent part is 2 % of a constant made
        # of biases; either way the net starts blind to its input (docs/models.md). The
        # discriminator keeps PyTorch's default: spectral norm rescales its weights anyway.
        init_gated(self.generator, cfg.init_gain)
        if isinstance(self.generator, DeepFillHalfSize):  # a normalised branch: its residual starts near 0
            init_weights(self.generator.refiner)

    def _run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        known_onehot, known = encode_target(x)  # the input's observed classes
        mask = 1.0 - known
        coarse, refined = self.generator(known_onehot, mask)
        return known_onehot, mask, coarse, refined

    def scores(self, x: torch.Tensor) -> torch.Tensor:
        known_onehot, mask, _, refined = self._run(x)
        # Composite: known input pixels keep their class (a large score), the rest is inpainted.
        return refined * mask + known_onehot * 100.0 * (1 - mask)

    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        known_onehot, mask, coarse, refined = self._run(x)
        y_onehot, y_known = encode_target(y)
        rec_c = self._reconstruction(coarse, y_onehot, y_known)
        rec_r = self._reconstruction(refined, y_onehot, y_known)
        comp = known_onehot * (1 - mask) + straight_through(torch.softmax(refined, dim=1)) * mask
        fake = comp * y_known
        gan = hinge_g_loss(self.discriminator(torch.cat([fake, mask], dim=1)))
        loss = self.cfg.w_coarse * rec_c + self.cfg.w_refine * rec_r + self.cfg.w_gan * gan
        r = self.cfg.recon
        parts = {f"g_{r}_coarse": float(rec_c.detach()), f"g_{r}_refine": float(rec_r.detach()),
                 "g_gan": float(gan.detach())}  # fmt: skip
        return loss, parts, {"fake": fake.detach(), "real": y_onehot * y_known, "mask": mask}

    def _reconstruction(self, scores: torch.Tensor, y_onehot: torch.Tensor, y_known: torch.Tensor) -> torch.Tensor:
        """The reconstruction term of one stage over the target's known pixels.

        The L1 of a softmax to a one-hot target is ``2 (1 - p_true)``: an input-blind start
        lowers it fastest by putting every pixel on the commonest class, and its gradient
        ``2 p_true (1 - p_true)`` vanishes once the softmax saturates there, so an unnormalised
        net stays on a one-class map. Cross-entropy's gradient ``p - onehot`` does not vanish
        on a wrong pixel, and its input-blind optimum is the class frequencies, not one class.
        """
        if self.cfg.recon == "l1":
            return masked_l1(torch.softmax(scores, dim=1), y_onehot, y_known)
        return masked_cross_entropy(scores, y_onehot, y_known)

    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        real = self.discriminator(torch.cat([fake["real"], fake["mask"]], dim=1))
        gen = self.discriminator(torch.cat([fake["fake"], fake["mask"]], dim=1))
        loss = hinge_d_loss(real, gen)
        return loss, {"d_hinge": float(loss.detach())}


SPEC = ModelSpec(
    "deepfillv2", "DeepFillv2", 10, DeepFillV2Config, DeepFillV2Model,
    quick={"cnum": 12, "d_cnum": 16, "refiner_width": 16}, tiny={"cnum": 8, "d_cnum": 8, "refiner_width": 8},
)  # fmt: skip
