"""What a model declares about itself, in its own file: one :class:`ModelSpec`.

A model module ends with ``SPEC = ModelSpec(...)``; :mod:`stages.models.registry` collects the
specs of the modules it lists, and everything that needs to know the models (the CLI's
choices, the tables' row order, the reproduce runner, ``dvc.yaml``, the tests' tiny sizes)
reads them from there. Adding a model is its file and one line in the registry.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from stages.models.base import InpaintModel


@dataclass(frozen=True)
class ModelSpec:
    """One trainable model.

    Attributes
    ----------
    name : str
        CLI name (``occplan train --model NAME``) and file key (``models/NAME.h5``).
    display : str
        Its row in the tables.
    order : int
        Position among the models in the tables (ascending; the paper's order, Ours last).
    config : type
        Its frozen config dataclass; ``config()`` is the reference (paper-size) network.
    model : type of InpaintModel
        Built as ``model(config)``.
    quick : mapping
        Config overrides of the ``quick`` preset (CPU-sized networks).
    tiny : mapping
        Config overrides for tests: the smallest network that still trains a step.
    """

    name: str
    display: str
    order: int
    config: type
    model: type[InpaintModel]
    quick: Mapping[str, Any] = field(default_factory=dict)
    tiny: Mapping[str, Any] = field(default_factory=dict)
