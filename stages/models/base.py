"""The interface every inpainting model follows, so one training loop serves them all.

``forward("g", x, y)`` returns the generator loss, its parts (floats) and the generated
maps the discriminator step needs; ``forward("d", x, y, fake)`` returns the discriminator
loss and its parts. Going through ``forward`` lets DistributedDataParallel synchronise the
gradients of both steps. ``predict(x)`` returns class scores for inference.

``x`` and ``y`` are (B, H, W) long compact class maps: the scan and the aggregated map.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
import torch.nn.functional as F
from torch import nn

from stages.models.common import decode, encode_input, encode_target, straight_through


class InpaintModel(nn.Module, ABC):
    """A generator ``self.generator`` fed the one-hot input, and a ``self.discriminator``."""

    name = "base"
    generator: nn.Module
    discriminator: nn.Module

    def generator_parameters(self) -> list[nn.Parameter]:
        """Parameters the generator optimiser updates."""
        return list(self.generator.parameters())

    def discriminator_parameters(self) -> list[nn.Parameter]:
        """Parameters the discriminator optimiser updates."""
        return list(self.discriminator.parameters())

    def scores(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N_KNOWN, H, W) class scores."""
        return self.generator(encode_input(x))

    def generate(self, x: torch.Tensor, y: torch.Tensor) -> dict[str, torch.Tensor]:
        """The one-hot input, G's probabilities, the target, and what D compares: the generated
        map as hard one-hot (straight-through) and the real one, both blank where GT is unknown."""
        xin = encode_input(x)
        probs = torch.softmax(self.generator(xin), dim=1)
        y_onehot, y_known = encode_target(y)
        return {"xin": xin, "probs": probs, "y_onehot": y_onehot, "y_known": y_known,
                "fake": straight_through(probs) * y_known, "real": y_onehot * y_known}  # fmt: skip

    @staticmethod
    def for_d(g: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """What the discriminator step needs from :meth:`generate`, detached."""
        return {"xin": g["xin"].detach(), "fake": g["fake"].detach(), "real": g["real"]}

    @abstractmethod
    def g_step(
        self, x: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, float], dict[str, torch.Tensor]]:
        """Generator loss, its parts, and what the discriminator step needs."""

    @abstractmethod
    def d_step(
        self, x: torch.Tensor, y: torch.Tensor, fake: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Discriminator loss and its parts."""

    def forward(self, mode: str, x: torch.Tensor, y: torch.Tensor, fake: dict | None = None):  # noqa: ANN201
        if mode == "g":
            return self.g_step(x, y)
        if mode == "d":
            assert fake is not None
            return self.d_step(x, y, fake)
        raise ValueError(f"unknown mode {mode!r}")

    @torch.no_grad()
    def predict(self, x: torch.Tensor, upsample: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """Compact class map (B, H', W') and road probability (B, H', W'), H' = ``upsample`` * H.

        With ``upsample`` > 1 the class *scores* are upsampled bilinearly before the argmax and
        the softmax: class borders and probabilities vary smoothly at the finer grid instead of
        coming back as blocks of ``upsample`` pixels.
        """
        s = self.scores(x).float()
        if upsample > 1:
            s = F.interpolate(s, scale_factor=upsample, mode="bilinear", align_corners=False)
        return decode(s), torch.softmax(s, dim=1)[:, 0]
