"""occplan's model, the paper's: Pix2PixHD generator + multi-scale discriminator, trained with
LSGAN + PatchNCE(G(x), y) + the inpainting-targeted L1 (Eq. 2).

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
    encode_input,
    encode_target,
    init_weights,
    inpainting_l1,
    lsgan_loss,
    straight_through,
)
from stages.models.pix2pixhd import DiscriminatorConfig, GeneratorConfig, MultiscaleDiscriminator, build_generator


@dataclass(frozen=True)
class OursConfig:
    ngf: int = 64
    n_downsample: int = 4
    n_blocks: int = 9
    local_enhancer: bool = False
    ndf: int = 64
    n_layers_d: int = 3
    num_d: int = 2
    nce_patches: int = 256
    nce_tau: float = 0.07
    w_gan: float = 1.0
    w_nce: float = 1.0
    w_l1: float = 1.0


def _as_input(probs_known: torch.Tensor) -> torch.Tensor:
    """Known-class maps (B, N_KNOWN, H, W) -> the generator's input layout (unknown channel 0)."""
    return F.pad(probs_known, (0, 0, 0, 0, 1, 0))


class OursModel(InpaintModel):
    name = "ours"

    def __init__(self, cfg: OursConfig) -> None:
        super().__init__()
        gcfg = GeneratorConfig(N_CLASSES, N_KNOWN, cfg.ngf, cfg.n_downsample, cfg.n_blocks, cfg.local_enhancer)
        self.generator = build_generator(gcfg)
        self.discriminator = MultiscaleDiscriminator(
            DiscriminatorConfig(N_CLASSES + N_KNOWN, cfg.ndf, cfg.n_layers_d, cfg.num_d)
        )
        self.heads = PatchNCEHeads(self.generator.nce_channels)
        self.cfg = cfg
        init_weights(self)

    def generator_parameters(self) -> list[nn.Parameter]:
        return [*self.generator.parameters(), *self.heads.parameters()]

    def discriminator_parameters(self) -> list[nn.Parameter]:
        return list(self.discriminator.parameters())

    def scores(self, x: torch.Tensor) -> torch.Tensor:
        return self.generator(encode_input(x))

    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        xin = encode_input(x)
        probs = torch.softmax(self.generator(xin), dim=1)
        y_onehot, y_known = encode_target(y)
        fake = straight_through(probs) * y_known  # what GT does not know, D does not see
        pred = self.discriminator(torch.cat([xin, fake], dim=1))
        gan = sum(lsgan_loss(scale[-1], True) for scale in pred) / len(pred)
        nce = self.heads(self.generator.features(_as_input(probs)), self.generator.features(_as_input(y_onehot)),
                         self.cfg.nce_patches, self.cfg.nce_tau)  # fmt: skip
        l1 = inpainting_l1(probs, x)
        loss = self.cfg.w_gan * gan + self.cfg.w_nce * nce + self.cfg.w_l1 * l1
        parts = {"g_gan": float(gan.detach()), "g_nce": float(nce.detach()), "g_l1_input": float(l1.detach())}
        return loss, parts, {"xin": xin.detach(), "fake": fake.detach(), "real": y_onehot * y_known}

    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        real = self.discriminator(torch.cat([fake["xin"], fake["real"]], dim=1))
        gen = self.discriminator(torch.cat([fake["xin"], fake["fake"]], dim=1))
        d_real = sum(lsgan_loss(s[-1], True) for s in real) / len(real)
        d_fake = sum(lsgan_loss(s[-1], False) for s in gen) / len(gen)
        loss = 0.5 * (d_real + d_fake)
        return loss, {"d_real": float(d_real.detach()), "d_fake": float(d_fake.detach())}
