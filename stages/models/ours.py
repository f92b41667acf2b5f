"""occplan's model: the paper's (Pix2PixHD generator + multi-scale discriminator, trained with
LSGAN + PatchNCE(G(x), y) + the inpainting-targeted L1, Eq. 2) plus one term the paper lacks,
an L1 to the aggregated map on its known pixels (``w_target``, weight 10).

Why the addition: on val the paper's objective gave speckled maps (16,938 road islands and
8,884 road holes per km², branch ratio 451 %); nothing in it ties G(x) to the target's classes
pixel by pixel where the scan saw nothing. ``w_target = 0`` is the paper's model exactly
(docs/models.md has the val diagnosis that chose the default).

The ablations of ``occplan reproduce --ablations`` are configurations of this one model:
``w_target = 0`` (the paper's model) and, from there, ``w_nce = 0`` (no PatchNCE),
``w_l1 = 0`` (no Eq. 2), ``num_d = 1`` (one discriminator scale), ``generator = "unet"``
(pix2pix's U-Net in place of the Pix2PixHD generator).

PatchNCE (CUT, Park et al. 2020), as the paper uses it: the generator's own encoder ``H``
embeds the generated map G(x) and the target y (both as one-hot-like maps over the input
channels); a patch of G(x) must be closer to the target's patch at the same location than to
the target's other patches. Layers: the input, the first 7 x 7 block, every downsampling
output and the middle ResNet block (CUT's choice for a ResNet generator, mapped onto this
one); 256 locations per layer, a 2-layer MLP head per layer (256 units, L2-normalised),
temperature 0.07, keys detached, negatives from the same image.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from stages.models.base import InpaintModel
from stages.models.common import (
    N_CLASSES,
    N_KNOWN,
    PatchNCEHeads,
    init_weights,
    inpainting_l1,
    lsgan_loss,
    masked_l1,
    mean_loss,
)
from stages.models.pix2pix import UnetConfig, UnetGenerator
from stages.models.pix2pixhd import GlobalGenerator, HDNetworksConfig, LocalEnhancer, build_hd_networks, lsgan_d_step
from stages.models.spec import ModelSpec

#: A generator whose encoder PatchNCE reads (``nce_channels``, ``features``).
NceEncoder = GlobalGenerator | LocalEnhancer | UnetGenerator
#: Generators ours can be built with: the paper's, and pix2pix's U-Net (an ablation).
GENERATORS = ("pix2pixhd", "unet")


@dataclass(frozen=True)
class OursConfig(HDNetworksConfig):
    nce_patches: int = 256
    nce_tau: float = 0.07
    w_gan: float = 1.0
    w_nce: float = 1.0
    w_l1: float = 1.0
    #: Weight of an L1 to the aggregated map on its known pixels (pix2pix's term, weight set a
    #: priori, chosen over 0 on val; 0 is the paper's objective).
    w_target: float = 10.0
    generator: str = "pix2pixhd"
    #: Depth of the U-Net when ``generator == "unet"`` (7 for 128 px work size, 8 for 256).
    unet_num_downs: int = 7

    def __post_init__(self) -> None:
        if self.generator not in GENERATORS:
            raise ValueError(f"generator must be one of {', '.join(GENERATORS)}, not {self.generator!r}")


def _as_input(probs_known: torch.Tensor) -> torch.Tensor:
    """Known-class maps (B, N_KNOWN, H, W) -> the generator's input layout (unknown channel 0)."""
    return F.pad(probs_known, (0, 0, 0, 0, 1, 0))


class OursModel(InpaintModel):
    name = "ours"

    def __init__(self, cfg: OursConfig) -> None:
        super().__init__()
        # The generator is registered before the discriminator: the init draws follow module order.
        hd, discriminator = build_hd_networks(cfg)
        unet = cfg.generator == "unet"
        self.generator: NceEncoder = (
            UnetGenerator(UnetConfig(N_CLASSES, N_KNOWN, cfg.ngf, cfg.unet_num_downs)) if unet else hd
        )
        self.discriminator = discriminator
        self.heads = PatchNCEHeads(self.generator.nce_channels)
        self.cfg = cfg
        init_weights(self)

    def generator_parameters(self) -> list[nn.Parameter]:
        return [*self.generator.parameters(), *self.heads.parameters()]

    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        g = self.generate(x, y)
        pred = self.discriminator(torch.cat([g["xin"], g["fake"]], dim=1))
        gan = mean_loss(lsgan_loss(scale[-1], True) for scale in pred)
        nce = torch.zeros((), device=x.device)
        if self.cfg.w_nce > 0:  # the ablation without PatchNCE skips its two encoder passes
            feats_q = self.generator.features(_as_input(g["probs"]))
            feats_k = self.generator.features(_as_input(g["y_onehot"]))
            nce = self.heads(feats_q, feats_k, self.cfg.nce_patches, self.cfg.nce_tau)
        l1 = inpainting_l1(g["probs"], x)
        loss = self.cfg.w_gan * gan + self.cfg.w_nce * nce + self.cfg.w_l1 * l1
        parts = {"g_gan": float(gan.detach()), "g_nce": float(nce.detach()), "g_l1_input": float(l1.detach())}
        if self.cfg.w_target > 0:
            target = masked_l1(g["probs"], g["y_onehot"], g["y_known"])
            loss = loss + self.cfg.w_target * target
            parts["g_l1_target"] = float(target.detach())
        return loss, parts, self.for_d(g)

    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        return lsgan_d_step(self.discriminator, fake)


SPEC = ModelSpec(
    "ours", "Ours", 40, OursConfig, OursModel,
    quick={"ngf": 16, "n_downsample": 3, "n_blocks": 3, "ndf": 16, "n_layers_d": 2, "num_d": 2, "nce_patches": 128,
           "local_enhancer": True},
    tiny={"ngf": 8, "n_downsample": 2, "n_blocks": 1, "ndf": 8, "n_layers_d": 2, "num_d": 1, "nce_patches": 16},
)  # fmt: skip
