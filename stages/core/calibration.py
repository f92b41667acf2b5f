"""Calibration of a predicted road probability: per pixel, and for the event a planner uses.

A risk-aware planner (issue 24) reads ``road_prob`` as "the chance this is road". That is only
honest if, among the pixels the model gives 0.8, about 80 % are road. This module measures it.

* **Per pixel** (:func:`pixel_outcomes`, :func:`reliability`): over the pixels the scan did not
  see and GT knows, the predicted probability against whether GT calls the pixel road, in bins
  of probability (a reliability diagram) and in bands of distance to the nearest seen pixel
  (:data:`DISTANCE_BANDS_M`): a prediction 30 m into the unseen should be less sure than one
  next to the scan. The expected calibration error (:attr:`Reliability.ece`) is the
  count-weighted mean of ``|frequency - mean probability|`` over the bins.
* **Per box** (:func:`pooled_risk`; the poses are sampled by
  :func:`stages.planning.calibrate.box_samples`, the one box sampler): a planner asks whether the
  car's box at a pose is off the road, not whether one pixel is. Neighbouring pixels are
  strongly correlated, so the box's risk is not fixed by the pixels' risks; three pooling
  rules bracket it, from the pixels' off-road probabilities ``q_i`` of the box (shrunk by the yardstick's tolerance):
  ``max q_i`` (fully correlated pixels; a lower bound on the union's probability),
  ``1 - prod(1 - q_i)`` (independent pixels) and ``min(1, sum q_i)`` (Boole's bound, an upper
  bound whatever the correlation). The outcome is the yardstick's: the box goes more than
  :data:`~stages.core.footprint.TOLERANCE_M` past GT's drivable area
  (:mod:`stages.compliance`).
* **Temperature scaling** (:func:`fit_temperature`): the one-parameter recalibration
  ``sigmoid(logit(p) / T)``, fitted by likelihood on one set of pixels (val) and applied to
  another.

All functions take plain arrays: ``road_prob`` (H, W) float in [0, 1], ``scan`` and ``gt``
(H, W) KITTI-360 ids (0 = unknown), ``m_per_px`` the BEV resolution.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from stages.core import labels as L
from stages.core.distance import euclidean_distance_px
from stages.core.errors import InputError

#: Bands of distance (m) from the nearest pixel the scan saw: [0, 2), [2, 5), ... [20, inf).
DISTANCE_BANDS_M: tuple[float, ...] = (0.0, 2.0, 5.0, 10.0, 20.0, float("inf"))


def band_labels() -> list[str]:
    """A name for each band of :data:`DISTANCE_BANDS_M`: "0-2 m", ..., "20+ m"."""
    edges = zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True)
    return [f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f"{lo:g}+ m" for lo, hi in edges]


#: Probability bins of the reliability diagrams.
N_BINS = 10
#: The box pooling rules, in order from the most optimistic to the most pessimistic.
POOLINGS: tuple[str, ...] = ("max", "independent", "boole")
#: Probabilities are clipped into [EPS, 1 - EPS] before a logit (float16 maps hold exact 0 and 1).
EPS = 1e-4


@dataclass(frozen=True)
class Reliability:
    """A reliability diagram: per probability bin, the mean prediction and the observed frequency.

    Attributes
    ----------
    edges : (B + 1,) float
        Bin edges in [0, 1]; the last bin includes 1.
    mean_prob, frequency : (B,) float
        Mean predicted probability and share of positive outcomes per bin (nan where empty).
    count : (B,) int
        Samples per bin.
    """

    edges: np.ndarray
    mean_prob: np.ndarray
    frequency: np.ndarray
    count: np.ndarray

    @property
    def total(self) -> int:
        """Samples over all bins."""
        return int(self.count.sum())

    @property
    def ece(self) -> float:
        """Expected calibration error: count-weighted mean |frequency - mean_prob|; nan when empty."""
        if self.total == 0:
            return float("nan")
        full = self.count > 0
        gap = np.abs(self.frequency[full] - self.mean_prob[full])
        return float(np.sum(gap * self.count[full]) / self.total)

    @property
    def base_rate(self) -> float:
        """Share of positive outcomes over all samples."""
        full = self.count > 0
        return float(np.sum(self.frequency[full] * self.count[full]) / max(self.total, 1))


def reliability(prob: np.ndarray, outcome: np.ndarray, n_bins: int = N_BINS) -> Reliability:
    """The reliability diagram of predictions ``prob`` (N,) in [0, 1] of binary ``outcome`` (N,)."""
    p = np.clip(np.asarray(prob, dtype=np.float64).ravel(), 0.0, 1.0)
    y = np.asarray(outcome, dtype=bool).ravel()
    if p.shape != y.shape:
        raise ValueError(f"prob and outcome differ in size: {p.shape} vs {y.shape}")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    b = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, n_bins - 1)
    count = np.bincount(b, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_prob = np.bincount(b, weights=p, minlength=n_bins) / count
        frequency = np.bincount(b, weights=y.astype(np.float64), minlength=n_bins) / count
    return Reliability(edges, mean_prob, frequency, count)


def distance_to_scan_m(scan: np.ndarray, m_per_px: float) -> np.ndarray:
    """(H, W) float: distance (m) from each pixel to the nearest pixel the scan saw (0 on them;
    inf everywhere when the scan saw nothing)."""
    seen = np.asarray(scan) != L.UNLABELED
    if not seen.any():
        return np.full(seen.shape, np.inf)
    return euclidean_distance_px(~seen) * m_per_px


@dataclass(frozen=True)
class PixelOutcomes:
    """Unseen, GT-known pixels of some frames: prediction, outcome and distance to the scan."""

    prob: np.ndarray  # (N,) float: predicted road probability
    is_road: np.ndarray  # (N,) bool: GT calls it road
    distance_m: np.ndarray  # (N,) float: distance to the nearest seen pixel

    def band(self, lo_m: float, hi_m: float) -> PixelOutcomes:
        """The pixels whose distance to the scan lies in ``[lo_m, hi_m)``."""
        sel = (self.distance_m >= lo_m) & (self.distance_m < hi_m)
        return PixelOutcomes(self.prob[sel], self.is_road[sel], self.distance_m[sel])

    @classmethod
    def concatenate(cls, parts: list[PixelOutcomes]) -> PixelOutcomes:
        """Pool several frames' outcomes."""
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("prob", "is_road", "distance_m")))


def pixel_outcomes(road_prob: np.ndarray, scan: np.ndarray, gt: np.ndarray, m_per_px: float) -> PixelOutcomes:
    """The predictions of one frame on the pixels the scan did not see and GT knows."""
    dist = distance_to_scan_m(scan, m_per_px)
    sel = (np.asarray(scan) == L.UNLABELED) & (np.asarray(gt) != L.UNLABELED)
    prob = np.asarray(road_prob, dtype=np.float64)[sel]
    return PixelOutcomes(prob, np.isin(gt[sel], (L.ROAD,)), dist[sel])


def pooled_risk(q: np.ndarray) -> dict[str, np.ndarray]:
    """Off-road risk of boxes from their pixels' off-road probabilities ``q`` (N, Q), per pooling rule."""
    q = np.clip(np.asarray(q, dtype=np.float64), 0.0, 1.0)
    return {
        "max": q.max(axis=1),
        "independent": 1.0 - np.exp(np.sum(np.log1p(-np.minimum(q, 1.0 - 1e-12)), axis=1)),
        "boole": np.minimum(q.sum(axis=1), 1.0),
    }


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), EPS, 1.0 - EPS)
    return np.log(p) - np.log1p(-p)


def apply_temperature(prob: np.ndarray, temperature: float) -> np.ndarray:
    """``sigmoid(logit(prob) / temperature)``: T > 1 softens, T < 1 sharpens."""
    return 1.0 / (1.0 + np.exp(-_logit(prob) / temperature))


#: The temperatures a fit may give (and a calibration file may hold).
TEMPERATURE_RANGE: tuple[float, float] = (0.05, 100.0)


def calibration_problems(cal: RiskCalibration) -> list[str]:
    """What is wrong with a calibration's numbers (empty when nothing): a temperature per distance
    band, each finite and in :data:`TEMPERATURE_RANGE`; a box curve of at least two knots, its
    pooled risks finite, in [0, 1] and increasing, its box risks finite, in [0, 1] and never
    decreasing (a riskier pose is never safer)."""
    out = []
    t = np.asarray(cal.band_temperatures, np.float64)
    x, y = np.asarray(cal.box_x, np.float64), np.asarray(cal.box_y, np.float64)
    lo, hi = TEMPERATURE_RANGE
    if len(t) != len(DISTANCE_BANDS_M) - 1:
        out.append(f"has {len(t)} band temperatures, not one per distance band ({len(DISTANCE_BANDS_M) - 1})")
    elif not (np.all(np.isfinite(t)) and np.all((t >= lo) & (t <= hi))):
        out.append(f"has band temperatures outside [{lo:g}, {hi:g}]: {[float(v) for v in t]}")
    if len(x) != len(y) or len(x) < 2:
        out.append(
            f"has a box curve of {len(x)} pooled risks and {len(y)} box risks (two knots or more, as many of each)"
        )
    elif not (np.all(np.isfinite(x)) and np.all((x >= 0) & (x <= 1)) and np.all(np.diff(x) > 0)):
        out.append("has box-curve pooled risks that are not increasing within [0, 1]")
    elif not (np.all(np.isfinite(y)) and np.all((y >= 0) & (y <= 1)) and np.all(np.diff(y) >= 0)):
        out.append("has a box curve that is not a risk in [0, 1] never decreasing with the pooled risk")
    return out


def fit_temperature(prob: np.ndarray, outcome: np.ndarray) -> float:
    """The temperature in [0.05, 100] that maximises the likelihood of ``outcome`` (N,) bool under
    ``sigmoid(logit(prob) / T)`` (N,)."""
    z = _logit(prob).ravel()
    y = np.asarray(outcome, dtype=np.float64).ravel()
    if len(z) == 0:
        raise ValueError("no samples to fit a temperature on")

    def nll(log_t: float) -> float:
        s = z / np.exp(log_t)
        # -log sigmoid(s) for y = 1, -log(1 - sigmoid(s)) for y = 0, in a stable form.
        return float(np.mean(np.logaddexp(0.0, -s) * y + np.logaddexp(0.0, s) * (1.0 - y)))

    res = minimize_scalar(nll, bounds=(np.log(TEMPERATURE_RANGE[0]), np.log(TEMPERATURE_RANGE[1])), method="bounded")
    return float(np.exp(res.x))


def brier(prob: np.ndarray, outcome: np.ndarray) -> float:
    """Mean squared error of probabilities against binary outcomes."""
    return float(np.mean((np.asarray(prob, np.float64) - np.asarray(outcome, np.float64)) ** 2))


@dataclass(frozen=True)
class RiskCalibration:
    """What turns a model's ``road_prob`` into a chance, fitted on val (:func:`fit_calibration`).

    Attributes
    ----------
    band_temperatures : tuple of float
        Temperature of ``sigmoid(logit(p) / T)`` per band of distance to the scan
        (:data:`~stages.core.calibration.DISTANCE_BANDS_M`): the further from what the scan
        saw, the more a model overstates its confidence.
    box_x, box_y : tuple of float
        A monotone map from a pose's pooled risk (the max of the calibrated pixel risks under
        its discs) to the share of such poses whose box is off road on val (knots, linearly
        interpolated, flat beyond).
    fitted_on : str
        What it was fitted on ("" for the identity).
    model : str
        The row of the maps it was fitted on ("Ours"): it applies to that model's maps only ("":
        the identity, or a calibration that does not say).
    """

    band_temperatures: tuple[float, ...] = (1.0,) * (len(DISTANCE_BANDS_M) - 1)
    box_x: tuple[float, ...] = (0.0, 1.0)
    box_y: tuple[float, ...] = (0.0, 1.0)
    fitted_on: str = ""
    model: str = ""

    @property
    def is_identity(self) -> bool:
        return not self.fitted_on

    def road_prob(self, road_prob: np.ndarray, distance_m: np.ndarray) -> np.ndarray:
        """(H, W) float32 calibrated road probability, each pixel by its band's temperature:
        ``sigmoid(logit(p) / T)`` (:func:`~stages.core.calibration.apply_temperature`), in one pass."""
        p = np.clip(np.asarray(road_prob, dtype=np.float32), EPS, 1.0 - EPS)
        edges = np.asarray(DISTANCE_BANDS_M)
        band = np.clip(np.searchsorted(edges, distance_m, side="right") - 1, 0, len(edges) - 2)
        inv_t = (1.0 / np.asarray(self.band_temperatures, dtype=np.float32))[band]
        z = (np.log(p) - np.log1p(-p)) * inv_t
        return (1.0 / (1.0 + np.exp(-z))).astype(np.float32)

    def box_risk(self, pooled: np.ndarray) -> np.ndarray:
        """Calibrated box risk of poses with pooled risk ``pooled`` (any shape)."""
        return np.interp(np.asarray(pooled, dtype=np.float64), self.box_x, self.box_y)

    def pooled_threshold(self, box_bound: float) -> float:
        """The largest pooled risk whose calibrated box risk is within ``box_bound``
        (-1 when even a pooled risk of 0 exceeds it: nothing predicted is admissible)."""
        grid = np.linspace(0.0, 1.0, 2001)
        ok = self.box_risk(grid) <= box_bound + 1e-12
        if not ok[0]:
            return -1.0
        return float(grid[np.nonzero(ok)[0].max()]) if ok.all() else float(grid[int(np.argmin(ok)) - 1])

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> RiskCalibration:
        d = json.loads(text)
        return cls(
            tuple(d["band_temperatures"]),
            tuple(d["box_x"]),
            tuple(d["box_y"]),
            str(d.get("fitted_on", "")),
            str(d.get("model", "")),
        )


@dataclass(frozen=True)
class CalibrationReport:
    """What the fit did, on the same val pixels and boxes it was fitted on."""

    band_pixels: tuple[int, ...]
    band_ece_before: tuple[float, ...]
    band_ece_after: tuple[float, ...]
    boxes: int
    box_ece_before: float  # pooled risk read as a box risk
    box_ece_after: float
    box_off_road_pct: float


@dataclass(frozen=True)
class CalibrationCheck:
    """How calibrated a model's road probability is on some frames (normally test), before and
    after a calibration fitted elsewhere (val): per pixel by band of distance to the scan, over
    all unseen pixels, and per car box. ``raw`` reads the model's probability as it is (the
    pooled pixel risk read as a box risk); ``calibrated`` applies the calibration's temperatures
    and its box map."""

    band_pixels: tuple[int, ...]
    band_ece_raw: tuple[float, ...]
    band_ece_calibrated: tuple[float, ...]
    pixel_raw: Reliability  # all unseen, GT-known pixels
    pixel_calibrated: Reliability
    box_raw: Reliability  # outcome: the box leaves GT's road by more than the tolerance
    box_calibrated: Reliability
    box_off_road_pct: float

    @property
    def boxes(self) -> int:
        return self.box_raw.total


def refuse_foreign_calibration(cal: RiskCalibration | None, model_row: str, where: Path) -> None:
    """InputError naming ``where`` when ``cal`` was fitted for another model than ``model_row``
    (a calibration says how far one model's road probability is a chance, not another's)."""
    if cal is not None and cal.model and model_row and cal.model != model_row:
        raise InputError(where, f"is {model_row!r}'s; the calibration was fitted on {cal.model!r}'s maps "
                                "(fit one on this model's val maps: occplan calibrate)")  # fmt: skip
