"""Risk-aware planning: a chance constraint on the car's box being off the road.

The argmax map says road or not. A model also says how sure it is (``road_prob``); after
calibration (:class:`RiskCalibration`, fitted on val by :func:`fit_calibration`) it is the
chance that a pixel is road. The risk mode of ``occplan plan`` and ``occplan drive`` plans on
that chance instead of on the argmax:

* **Pixel risk** ``q`` (H, W): ``1 - p`` with ``p`` the calibrated road probability; 0 where the
  scan alone says drivable (:func:`observed_road`: the lidar layer's own mask, ego disc
  included), 1 on what the scan saw as non-road and outside the layer's drivable mask (the
  mask rules of :mod:`stages.planning.skeleton` hold in every mode). On the lidar and GT layers
  ``p`` is the mask itself, 0 or 1.
* **Pose risk.** The planner's car is its footprint discs (``PlannerConfig.box_discs`` discs of
  radius ``clearance_m`` covering the 4.5 x 1.9 m box). A disc centred on a pixel is off road
  when any pixel within its radius is; neighbouring pixels are strongly correlated, so the
  disc's risk is pooled by the *maximum* of ``q`` under it (:func:`pooled_disc_risk`, the
  fully-correlated rule of :mod:`stages.core.calibration`), and a pose's pooled risk is the
  maximum over its discs. That number is then calibrated as an event: on val, the share of
  boxes with that pooled risk that really leave GT's drivable area by more than the
  yardstick's tolerance (``RiskCalibration.box_risk``, a monotone fit). The pose is admissible
  when its calibrated box risk is within a bound, i.e. when every disc centre lies in
  ``{pooled <= t}`` with ``t`` the largest pooled risk whose box risk is within the bound. For a
  0/1 ``q`` that set is exactly the argmax mode's safe set (:func:`~stages.planning.hybrid_astar.safe_mask`).
* **Chance constraint over the executed part** (receding horizon): the car drives the first
  :attr:`RiskConfig.executed_m` of a plan before it replans. The probability that *any* pose of
  that part is off road is bounded by Boole's inequality over boxes that do not overlap: the
  swept area of ``executed_m`` of path is covered by ``n = ceil((executed_m + L) / L)`` boxes of
  the car's length ``L`` laid end to end, so a bound of ``executed_risk / n`` on every pose's box
  risk bounds the union by ``executed_risk`` (counting overlapping boxes, every pose sampled
  along the path, would count the same pixels many times and forbid everything). Beyond it the
  prediction only guides which way to go, at the looser per-pose bound :attr:`RiskConfig.guide_risk`.
* **Cost** per metre of path: ``1 + risk_cost * box_risk + clearance_cost * max(0, 1 - margin /
  clearance_m)``, read at the pose's worst disc; ``margin`` is the distance (m) from the disc
  centre to the nearest inadmissible centre or pixel taken as road only by assumption (the
  ego's blind disc, :func:`assumed_road`). Of two admissible paths, the surer and the one
  further from the edge wins.
* **Skeleton and local goal** come from the same risk-aware set (``q <= t_guide``), so the car
  is not sent towards a waypoint on road it doubts.

The constants of :class:`RiskConfig` are documented where they are defined; docs/planning.md
says how they were chosen (val only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from stages.core.calibration import RiskCalibration, distance_to_scan_m
from stages.core.distance import euclidean_distance_px
from stages.core.geometry import CAR_LENGTH_M, BevGeometry
from stages.planning.hybrid_astar import PlannerConfig
from stages.planning.skeleton import (
    CLOSING_M,
    EGO_FREE_RADIUS_M,
    drivable_area,
    ego_disc,
    road_mask,
    seen_obstacles,
)


@dataclass(frozen=True)
class RiskConfig:
    """The risk mode's bounds and costs.

    Attributes
    ----------
    executed_m : float
        The receding horizon (m): the part of a plan the car drives before it replans. At 10 Hz
        and up to 50 km/h a frame moves the car 1.4 m; 10 m is about 0.7 s, more than the
        stopping distance at 30 km/h from 3 m/s^2 braking (11.6 m minus the 1.4 m of a frame).
    executed_risk : float
        Bound on the probability that any pose of the executed part is off road. On seq 0's val
        split (``occplan reproduce --study risk``) boxes wholly on the scan's own mask (pooled risk 0) at
        uniform headings leave GT's road in 1.5 % of cases (OL's plans on it: 0.0 % within
        10 m), so a per-box bound under 1.5 % forbids the scan's own road; 0.1 over 4 boxes
        (0.025 a box) is the smallest round bound that admits it, and no calibrated prediction
        (its smallest pooled risk, 0.05, is off road 8-12 % of the time) comes near it.
    guide_risk : float
        Bound on each pose's box risk beyond the executed part.
    risk_cost : float
        Extra cost per metre per unit of calibrated box risk.
    clearance_cost : float
        Extra cost per metre for a disc centre on the edge of the admissible set.
    clearance_m : float
        Margin (m) beyond which the clearance cost is 0.
    heuristic_weight : float
        Hybrid A*'s heuristic weight in this mode (weighted A*: a plan costs at most this
        factor more than the cheapest). The risk and clearance costs lift every metre above
        the heuristic's bound; on 40 val frames of seq 0 the exact search (1.0) took a median of
        3,881 expansions and 30 ms, 1.2 took 38 and 7.5 ms for plans 3.5 % dearer.
    """

    executed_m: float = 10.0
    executed_risk: float = 0.1
    guide_risk: float = 0.5
    risk_cost: float = 4.0
    clearance_cost: float = 0.5
    clearance_m: float = 1.0
    heuristic_weight: float = 1.2

    def planner(self, cfg: PlannerConfig) -> PlannerConfig:
        """``cfg`` with this mode's heuristic weight (never a smaller one than ``cfg``'s)."""
        return replace(cfg, heuristic_weight=max(cfg.heuristic_weight, self.heuristic_weight))

    def executed_boxes(self, car_length_m: float = CAR_LENGTH_M) -> int:
        """Non-overlapping boxes that cover the executed part's swept area (Boole's bound's terms)."""
        return int(math.ceil((self.executed_m + car_length_m) / car_length_m))

    def executed_pose_risk(self, car_length_m: float = CAR_LENGTH_M) -> float:
        """The bound on each pose's box risk within the executed part."""
        return self.executed_risk / self.executed_boxes(car_length_m)


def disc_footprint(radius_px: float) -> np.ndarray:
    """(K, K) uint8: the pixels strictly within ``max(radius_px, 1)`` of the centre -- the pixels
    whose being off road makes :func:`~stages.planning.hybrid_astar.safe_mask` reject a centre."""
    r = max(radius_px, 1.0)
    k = int(math.ceil(r))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    return ((xx**2 + yy**2) < r * r).astype(np.uint8)


def pooled_disc_risk(q: np.ndarray, radius_px: float) -> np.ndarray:
    """(H, W) float32: the largest pixel risk ``q`` within ``radius_px`` of each pixel (the image
    continued by its edge, as the safe set's clearance is)."""
    return cv2.dilate(np.asarray(q, np.float32), disc_footprint(radius_px), borderType=cv2.BORDER_REPLICATE)


def observed_road(scan: np.ndarray, m_per_px: float, ego_px: tuple[float, float]) -> np.ndarray:
    """(H, W) bool: what the scan itself says is drivable, taken as sure (``q = 0``): the lidar
    layer's mask under the fixed rule (:func:`~stages.planning.skeleton.drivable_area`: the
    ego's blind disc, small holes filled, never over what the scan saw as non-road), but closed
    with equal kernels (the scan's dilation size both ways), so its rings are joined without the
    mask's outward growth of (dilate - erode) / 2 into what the scan never saw."""
    size = CLOSING_M["scan"][0]
    return drivable_area(scan, m_per_px=m_per_px, kind="scan", ego_px=ego_px, obstacles=seen_obstacles(scan),
                         closing_m=(size, size))  # fmt: skip


def assumed_road(scan: np.ndarray, m_per_px: float) -> np.ndarray:
    """(H, W) bool: pixels drivable only by assumption -- the ego's blind disc where the scan did
    not see road. The clearance term does not count them as room: centring the car in a disc
    that is no evidence of road pushed plans over the kerb within 2 m on val."""
    ego = BevGeometry(size_px=scan.shape[0], m_per_px=m_per_px).ego_px
    return ego_disc(scan.shape, ego, EGO_FREE_RADIUS_M / m_per_px) & ~road_mask(scan)


def pixel_risk(
    drivable: np.ndarray, *, road_prob: np.ndarray | None = None, scan: np.ndarray | None = None,
    m_per_px: float = 0.4, calibration: RiskCalibration | None = None,
) -> np.ndarray:  # fmt: skip
    """(H, W) float32 off-road probability ``q`` of each pixel (module docstring).

    ``drivable`` is the layer's mask (its rules applied); without ``road_prob`` (lidar, GT) ``q``
    is ``1 - drivable``. With it, ``q = 1 - p_calibrated`` inside the mask, 0 where the ``scan``
    alone says drivable (:func:`observed_road`), 1 elsewhere.
    """
    outside = ~np.asarray(drivable, dtype=bool)
    if road_prob is None:
        return outside.astype(np.float32)
    p = np.clip(np.asarray(road_prob, np.float32), 0.0, 1.0)
    if scan is not None and calibration is not None and not calibration.is_identity:
        p = calibration.road_prob(p, distance_to_scan_m(scan, m_per_px))
    q = 1.0 - p
    if scan is not None:
        ego = BevGeometry(size_px=q.shape[0], m_per_px=m_per_px).ego_px
        q = np.where(observed_road(scan, m_per_px, ego), 0.0, q)
    return np.where(outside, 1.0, q).astype(np.float32)


@dataclass
class RiskField:
    """The risk mode's view of one frame (module docstring); all (H, W)."""

    q: np.ndarray  # float32 pixel risk
    pooled: np.ndarray  # float32 disc-pooled risk
    drivable: np.ndarray  # bool, q <= t_guide: the set the skeleton and local goal come from
    safe_near: np.ndarray  # bool, disc centres admissible within the executed part
    safe_far: np.ndarray  # bool, disc centres admissible beyond it
    cost: np.ndarray  # float32 cost per pixel of path, >= 1
    thresholds: tuple[float, float] = field(default=(0.0, 0.0))  # pooled (near, guide)


def risk_field(q: np.ndarray, *, radius_px: float, m_per_px: float, cfg: RiskConfig = RiskConfig(),  # noqa: B008
               calibration: RiskCalibration | None = None, assumed: np.ndarray | None = None) -> RiskField:  # fmt: skip
    """Admissible sets and cost of one frame from its pixel risk ``q`` (:func:`pixel_risk`).

    ``radius_px`` is the footprint discs' radius (``PlannerConfig.clearance_m / m_per_px``);
    ``assumed`` (:func:`assumed_road`) are pixels the clearance term does not count as room.
    """
    cal = calibration or RiskCalibration()
    pooled = pooled_disc_risk(q, radius_px)
    t_near = cal.pooled_threshold(cfg.executed_pose_risk())
    t_far = max(cal.pooled_threshold(cfg.guide_risk), t_near)
    drivable = q <= t_far
    # pooled <= t is safe_mask(q <= t): the same disc of pixels (strictly within the radius).
    safe_near, safe_far = pooled <= t_near, pooled <= t_far
    room = safe_far if assumed is None else safe_far & ~assumed
    margin_m = euclidean_distance_px(np.pad(room, 1, mode="edge"))[1:-1, 1:-1] * m_per_px
    cost = (1.0 + cfg.risk_cost * cal.box_risk(np.minimum(pooled, 1.0))
            + cfg.clearance_cost * np.clip(1.0 - margin_m / cfg.clearance_m, 0.0, 1.0))  # fmt: skip
    return RiskField(q, pooled, drivable, safe_near, safe_far, cost.astype(np.float32), (t_near, t_far))
