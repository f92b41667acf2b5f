"""The one statistics module: bootstrap draws, the estimate with its interval, paired differences.

The tables (``occplan score``), the log replay (``occplan drive``) and the closed loop
(``occplan sim``) resample different units, each the one its rows are paired on, and keep
them: turn events and 20 m location chunks, as two strata (:func:`stratified_weights`), for
the tables' cells and the drives' shares; turn events alone for a drive's commitment
(:func:`resampled_means`); episodes for the closed loop (:func:`unit_weights`). What is shared
is how an interval is read off the replicates (:func:`percentile_interval`), the type a figure
is reported in (:class:`Estimate`) and how two rows are differenced on the same draws
(:func:`paired`): what the two rows share cancels out of the difference's interval.

Every function takes plain arrays; ``n_boot`` replicates are drawn from ``seed`` with NumPy's
default generator, so a figure is reproducible bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Bootstrap replicates and their seed, everywhere.
N_BOOT = 2000
BOOT_SEED = 0


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Estimate:
    """A figure, its 95 % interval (NaN bounds where there is none), what it rests on, and the
    bootstrap replicates behind it (kept where rows are later differenced on the same draws).

    Attributes
    ----------
    value, low, high : float
    n : int or None
        Frames, events, clusters or episodes behind it (None where it says nothing useful).
    replicates : (n_boot,) float or None
    """

    value: float
    low: float
    high: float
    n: int | None = None
    replicates: np.ndarray | None = field(default=None, repr=False)

    @property
    def outside_interval(self) -> bool:
        """Whether 0 lies outside the interval (a difference that is not resampling noise)."""
        return bool(np.isfinite(self.low) and (self.low > 0 or self.high < 0))

    def as_json(self) -> dict[str, float | int | None]:
        """``value``, ``low``, ``high`` (None where not finite) and ``n`` when known."""
        out: dict[str, float | int | None] = {"value": _finite_or_none(self.value), "low": _finite_or_none(self.low),
                                              "high": _finite_or_none(self.high)}  # fmt: skip
        return out | ({"n": int(self.n)} if self.n is not None else {})


def percentile_interval(reps: np.ndarray) -> tuple[float, float]:
    """The 2.5 and 97.5 percentiles of bootstrap replicates; NaN when under 90 % are finite."""
    good = reps[np.isfinite(reps)]
    if len(good) < 0.9 * len(reps) or len(good) == 0:
        return float("nan"), float("nan")
    lo, hi = np.percentile(good, [2.5, 97.5])
    return float(lo), float(hi)


def estimate(value: float, replicates: np.ndarray, n: int | None = None, *, keep: bool = False) -> Estimate:
    """``value`` with the percentile interval of ``replicates`` (kept on the estimate with ``keep``)."""
    lo, hi = percentile_interval(replicates)
    return Estimate(value, lo, hi, n, replicates if keep else None)


def paired(base_value: float, base_reps: np.ndarray, other_value: float, other_reps: np.ndarray,
           n: int | None = None) -> Estimate:  # fmt: skip
    """``other - base`` with the interval of the replicates' differences: both replicate sets
    must come from the same draws (the same events, chunks or episodes in each)."""
    return estimate(other_value - base_value, other_reps - base_reps, n)


def stratified_weights(is_event: np.ndarray, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(n_boot, C) float: how often each of C clusters is drawn in each replicate, drawn within
    its stratum (``is_event`` (C,) bool: turn events, and location chunks) so each replicate
    holds as many of each as the data."""
    rng = np.random.default_rng(seed)
    is_event = np.asarray(is_event, bool)
    w = np.zeros((n_boot, len(is_event)))
    for stratum in (True, False):
        idx = np.nonzero(is_event == stratum)[0]
        if len(idx):
            w[:, idx] = rng.multinomial(len(idx), np.full(len(idx), 1.0 / len(idx)), size=n_boot)
    return w


def unit_draws(n: int, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(n_boot, n) int: the units (events, episodes) each replicate draws, with replacement."""
    return np.random.default_rng(seed).integers(0, n, (n_boot, n))


def unit_weights(n: int, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(n_boot, n) float: how often each unit is drawn in each replicate (:func:`unit_draws`)."""
    draws = unit_draws(n, n_boot, seed)
    w = np.zeros((n_boot, n))
    np.add.at(w, (np.repeat(np.arange(n_boot), n), draws.ravel()), 1.0)
    return w


def resampled_means(values: np.ndarray, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(n_boot,) means of ``values`` (one per unit) over the units of :func:`unit_draws`."""
    return values[unit_draws(len(values), n_boot, seed)].mean(axis=1)


def ratio(num: np.ndarray, den: np.ndarray) -> float:
    """``sum(num) / sum(den)``; NaN when nothing is counted."""
    d = float(den.sum())
    return float(num.sum()) / d if d > 0 else float("nan")


def ratio_replicates(weights: np.ndarray, num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """(n_boot,) the ratio of weighted sums under each replicate's ``weights`` (n_boot, C)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return (weights @ num) / (weights @ den)
