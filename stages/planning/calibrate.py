"""Fit the risk mode's calibration (:class:`~stages.core.calibration.RiskCalibration`) on val.

Two steps, both on frames the model was not trained on (the val split), never on test:

1. **Pixels**: a temperature per band of distance to the scan
   (:data:`~stages.core.calibration.DISTANCE_BANDS_M`), fitted by likelihood on the pixels the
   scan did not see and GT knows (:func:`~stages.core.calibration.fit_temperature`). A band
   with fewer than :data:`MIN_BAND_PIXELS` pixels keeps the temperature of the band before it.
2. **Boxes**: poses drawn on the predicted drivable set (uniform position among its unseen
   pixels, uniform heading), each scored as the planner scores it -- the largest calibrated pixel
   risk under its footprint discs (:func:`~stages.planning.risk.pooled_disc_risk`) -- against
   whether the car's box there leaves GT's drivable area by more than the yardstick's tolerance
   (:mod:`stages.compliance`). A monotone (isotonic, pool-adjacent-violators) fit of
   outcome on pooled risk over :data:`BOX_BINS` quantile bins gives the map the planner's bounds
   are inverted through. Poses whose box is not wholly over GT-known pixels are skipped.

The figures that say whether it worked (ECE before and after, per band and per box) are
returned beside the calibration and written into its artifact; they are in-sample. On frames the
fit never saw (test), :func:`check_calibration` measures the same before and after
(``occplan reliability``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from stages.core import labels as L
from stages.core.calibration import (
    DISTANCE_BANDS_M,
    CalibrationCheck,
    CalibrationReport,
    PixelOutcomes,
    RiskCalibration,
    fit_temperature,
    pixel_outcomes,
    reliability,
)
from stages.core.footprint import TOLERANCE_M, DepthField, box_offsets_px, box_points_px, gt_drivable
from stages.core.geometry import BevGeometry
from stages.planning.hybrid_astar import PlannerConfig
from stages.planning.risk import pixel_risk, pooled_disc_risk

#: A band of distance needs this many pixels for its own temperature.
MIN_BAND_PIXELS = 2000
#: Quantile bins of pooled risk for the box fit.
BOX_BINS = 20
#: Poses drawn per frame for the box fit.
BOXES_PER_FRAME = 200


@dataclass(frozen=True)
class CalibrationFrame:
    """One val frame: (H, W) arrays."""

    road_prob: np.ndarray  # float, the model's road probability
    scan: np.ndarray  # uint8 KITTI-360 ids
    gt: np.ndarray  # uint8 KITTI-360 ids
    drivable: np.ndarray  # bool, the layer's argmax mask (its mask rule applied)


def isotonic_knots(x: np.ndarray, y: np.ndarray, n_bins: int = BOX_BINS) -> tuple[np.ndarray, np.ndarray]:
    """A non-decreasing fit of ``y`` (N,) on ``x`` (N,): bin means over quantile bins of ``x``,
    pooled where they decrease (pool adjacent violators). Returns knots (x, y), x increasing."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if len(x) == 0:
        return np.array([0.0, 1.0]), np.array([0.0, 1.0])
    edges = np.unique(np.quantile(x, np.linspace(0, 1, n_bins + 1)))
    b = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, max(len(edges) - 2, 0))
    blocks = [[float(x[b == k].mean()), float(y[b == k].mean()), int((b == k).sum())] for k in np.unique(b)]
    merged: list[list[float]] = []
    for blk in blocks:
        merged.append(blk)
        while len(merged) > 1 and merged[-2][1] > merged[-1][1]:
            (x1, y1, n1), (x2, y2, n2) = merged[-2], merged[-1]
            n = n1 + n2
            merged[-2:] = [[(x1 * n1 + x2 * n2) / n, (y1 * n1 + y2 * n2) / n, n]]
    kx = np.array([m[0] for m in merged])
    ky = np.array([m[1] for m in merged])
    if len(kx) == 1:
        kx, ky = np.array([kx[0], kx[0] + 1e-6]), np.array([ky[0], ky[0]])
    return kx, ky


def _band_temperatures(pixels: PixelOutcomes) -> tuple[tuple[float, ...], tuple[int, ...]]:
    temps: list[float] = []
    counts: list[int] = []
    for lo, hi in zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True):
        band = pixels.band(lo, hi)
        counts.append(len(band.prob))
        if len(band.prob) >= MIN_BAND_PIXELS:
            temps.append(fit_temperature(band.prob, band.is_road))
        else:
            temps.append(temps[-1] if temps else 1.0)
    return tuple(temps), tuple(counts)


def _band_eces(pixels: PixelOutcomes, cal: RiskCalibration | None) -> tuple[float, ...]:
    out = []
    for lo, hi in zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True):
        band = pixels.band(lo, hi)
        p = band.prob if cal is None else cal.road_prob(band.prob, band.distance_m)
        out.append(reliability(p, band.is_road).ece)
    return tuple(out)


def box_samples(frame: CalibrationFrame, geom: BevGeometry, cfg: PlannerConfig, cal: RiskCalibration,
                rng: np.random.Generator, n: int = BOXES_PER_FRAME) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``(pooled risk, off road)`` (N,) of up to ``n`` poses of one frame (module docstring)."""
    q = pixel_risk(frame.drivable, road_prob=frame.road_prob, scan=frame.scan, m_per_px=geom.m_per_px,
                   calibration=cal)  # fmt: skip
    pooled = pooled_disc_risk(q, cfg.clearance_m / geom.m_per_px)
    cand_r, cand_c = np.nonzero(frame.drivable & (frame.scan == L.UNLABELED))
    if len(cand_r) == 0:
        return np.zeros(0), np.zeros(0, bool)
    pick = rng.choice(len(cand_r), size=min(3 * n, len(cand_r)), replace=False)
    poses = np.c_[cand_c[pick], cand_r[pick], rng.uniform(-np.pi, np.pi, len(pick))].astype(np.float64)
    h, w = frame.gt.shape
    full = box_offsets_px(geom.m_per_px)
    bx, by = box_points_px(poses, full)
    c, r = np.floor(bx + 0.5).astype(int), np.floor(by + 0.5).astype(int)
    inside = ((c >= 0) & (c < w) & (r >= 0) & (r < h)).all(axis=1)
    c, r = np.clip(c, 0, w - 1), np.clip(r, 0, h - 1)
    known = (frame.gt[r, c] != L.UNLABELED).all(axis=1)
    keep = np.nonzero(inside & known)[0][:n]
    if len(keep) == 0:
        return np.zeros(0), np.zeros(0, bool)
    off = DepthField.of(gt_drivable(frame.gt)).depth_px(bx[keep], by[keep]).max(axis=1) * geom.m_per_px > TOLERANCE_M
    risk = np.zeros(len(keep))
    for d in np.asarray(cfg.disc_offsets_m) / geom.m_per_px:  # the pose's worst disc, as the planner reads it
        x = poses[keep, 0] + d * np.cos(poses[keep, 2])
        y = poses[keep, 1] - d * np.sin(poses[keep, 2])
        cc = np.clip(np.floor(x + 0.5).astype(int), 0, w - 1)
        rr = np.clip(np.floor(y + 0.5).astype(int), 0, h - 1)
        risk = np.maximum(risk, pooled[rr, cc])
    return risk, off


def fit_calibration(frames: Iterable[CalibrationFrame], geom: BevGeometry, cfg: PlannerConfig, *, fitted_on: str,
                    seed: int = 0) -> tuple[RiskCalibration, CalibrationReport]:  # fmt: skip
    """The pixel temperatures and the box map of val ``frames`` (module docstring)."""
    frames = list(frames)
    if not frames:
        raise ValueError("no frames to calibrate on")
    pixels = PixelOutcomes.concatenate([pixel_outcomes(f.road_prob, f.scan, f.gt, geom.m_per_px) for f in frames])
    temps, counts = _band_temperatures(pixels)
    pixel_only = RiskCalibration(temps, fitted_on=fitted_on)
    rng = np.random.default_rng(seed)
    samples = [box_samples(f, geom, cfg, pixel_only, rng) for f in frames]
    risk = np.concatenate([s[0] for s in samples])
    off = np.concatenate([s[1] for s in samples])
    kx, ky = isotonic_knots(risk, off.astype(np.float64))
    cal = RiskCalibration(temps, tuple(float(v) for v in kx), tuple(float(v) for v in ky), fitted_on)
    report = CalibrationReport(
        counts, _band_eces(pixels, None), _band_eces(pixels, cal), int(len(risk)),
        reliability(risk, off).ece, reliability(cal.box_risk(risk), off).ece, 100 * float(off.mean()) if len(off) else
        float("nan"),
    )  # fmt: skip
    return cal, report


def check_calibration(frames: Iterable[CalibrationFrame], geom: BevGeometry, cfg: PlannerConfig,
                      cal: RiskCalibration, seed: int = 1) -> CalibrationCheck:  # fmt: skip
    """The reliability of ``frames``' road probability, raw and under ``cal`` (an identity
    ``cal`` makes both the same). Boxes are drawn as :func:`box_samples` draws them, the same
    poses for both readings."""
    frames = list(frames)
    if not frames:
        raise ValueError("no frames to check")
    pixels = PixelOutcomes.concatenate([pixel_outcomes(f.road_prob, f.scan, f.gt, geom.m_per_px) for f in frames])
    counts = tuple(len(pixels.band(lo, hi).prob) for lo, hi in zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:],
                                                                     strict=True))  # fmt: skip
    pixels_only = RiskCalibration(cal.band_temperatures, fitted_on=cal.fitted_on)
    raw, scaled = [], []
    for k, f in enumerate(frames):  # one seed per frame: both readings draw the same poses
        raw.append(box_samples(f, geom, cfg, RiskCalibration(), np.random.default_rng([seed, k])))
        scaled.append(box_samples(f, geom, cfg, pixels_only, np.random.default_rng([seed, k])))
    off = np.concatenate([s[1] for s in raw])
    box_raw = reliability(np.concatenate([s[0] for s in raw]), off)
    box_cal = reliability(cal.box_risk(np.concatenate([s[0] for s in scaled])), off)
    return CalibrationCheck(
        counts, _band_eces(pixels, None), _band_eces(pixels, cal), reliability(pixels.prob, pixels.is_road),
        reliability(cal.road_prob(pixels.prob, pixels.distance_m), pixels.is_road), box_raw, box_cal,
        100 * float(off.mean()) if len(off) else float("nan"),
    )  # fmt: skip
