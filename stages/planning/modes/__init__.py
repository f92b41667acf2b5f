"""The planner modes (:mod:`stages.planning.modes.base`): each is one file here and one line
below. :data:`MODES` is what ``plan``, ``drive`` and ``sim`` accept; it must hold at least the
names the CLI offers (:data:`stages.core.catalog.MODE_NAMES`)."""

from __future__ import annotations

from stages.core.catalog import MODE_NAMES
from stages.planning.modes.always_left import AlwaysLeftMode
from stages.planning.modes.argmax import ArgmaxMode
from stages.planning.modes.base import Frame, ModeSpec, PlannerMode, Prepared
from stages.planning.modes.map_blind import MapBlindMode
from stages.planning.modes.optimistic import OptimisticMode
from stages.planning.modes.risk import RiskMode

#: The mode a planner uses unless told otherwise (the paper's).
DEFAULT_MODE = "argmax"
#: Registered modes by name.
MODES: dict[str, type[PlannerMode]] = {}


def register(mode: type[PlannerMode]) -> type[PlannerMode]:
    """Add a mode (its :attr:`PlannerMode.spec` names it)."""
    name = mode.spec.name
    if name in MODES and MODES[name] is not mode:
        raise ValueError(f"a planner mode named {name!r} is registered already")
    MODES[name] = mode
    return mode


def unregister(name: str) -> None:
    """Remove a mode added with :func:`register` (tests)."""
    MODES.pop(name, None)


def mode_spec(name: str) -> ModeSpec:
    """The spec of the registered mode ``name``; ValueError naming the choices otherwise."""
    if name not in MODES:
        raise ValueError(f"unknown planner mode {name!r}; choose from {', '.join(MODES)}")
    return MODES[name].spec


def calibrated_modes() -> str:
    """The modes that read a calibration, for a message ("risk")."""
    return " / ".join(name for name, mode in MODES.items() if mode.spec.takes_calibration)


def skeleton_modes() -> str:
    """The modes that plan on the argmax skeleton (and so can read a skeleton file), for a message."""
    return " / ".join(name for name, mode in MODES.items() if not mode.spec.traces_own_skeleton)


register(ArgmaxMode)
register(RiskMode)
# The reckless reference rows (stages.planning.reference): planners the yardstick must rank below OL.
register(OptimisticMode)
register(MapBlindMode)
register(AlwaysLeftMode)

assert set(MODE_NAMES) <= set(MODES), "every mode the CLI offers must be registered"

__all__ = [
    "DEFAULT_MODE",
    "MODES",
    "Frame",
    "ModeSpec",
    "PlannerMode",
    "Prepared",
    "mode_spec",
    "register",
    "unregister",
]
