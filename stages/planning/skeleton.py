"""Road skeleton and its waypoint graph (the paper's "skeletonized road with waypoints").

Steps, each a small function:

1. :func:`road_mask`: free classes (road, id 7, by default) of a class map; :func:`drivable_mask`
   adds the ego's blind circle, closes, fills small holes and keeps the part the car can reach;
2. :func:`close_mask`: dilate then erode with square structuring elements given in metres,
   separate defaults for sparse scans and dense maps (:data:`CLOSING_M`), as the authors' code
   had (scan: dilate 25 x 25 then erode 20 x 20 px at ~0.13 m/px; maps: dilate 15 x 15);
3. Zhang skeleton (:func:`skimage.morphology.skeletonize`) of the mask padded with its own
   edge values, so roads that leave the image keep their ends on the border;
4. :func:`skeleton_graph`: junction pixels (3 or more skeleton neighbours) and end pixels (1
   neighbour) become waypoints; waypoints closer than ``merge_m`` are merged; spurs (an end
   joined to a junction) shorter than ``spur_m`` are pruned unless they reach the image
   border (a road leaving the view is not noise).

**Branches.** The paper counts "the number of different turns that can be taken at an
intersection". At each junction waypoint with ``d`` incident skeleton edges (after pruning),
a car arriving along one of them can take ``d - 1`` different turns; ``branch_count`` is the
sum of ``d - 1`` over the junctions in view (a straight road 0, a T-junction 2, a 4-way
crossing 3). Two artefacts of skeletonising a ragged mask are not intersections, and the
same rules remove them from GT and from every layer alike:

* a *spur* (an end joined to a junction) shorter than the road is wide at its junction
  (twice the junction's distance to the mask edge), or than ``spur_m``, is pruned; a spur
  that leaves the image is kept (a road leaving the view);
* a *loop* around a hole a car could not drive around -- an enclosed non-road area smaller
  than a disc of the car's minimum turning radius ``loop_radius_m`` -- is filled before
  skeletonising (the road mask the planner drives on keeps the hole).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np
from skimage.morphology import skeletonize

from stages.core import labels as L
from stages.core.catalog import MASK_RULE_NAMES

JUNCTION, END = 1, 2

#: (dilate_m, erode_m) for sparse lidar scans and for dense maps (GT, inpainted), squares of
#: odd sides (centred). The scan's 5.2 / 4.4 m (13 / 11 px at 0.4 m/px) is the largest closing
#: that kept OL's plans non-compliant within their first 10 m in <= 1 % of seq 0's val frames,
#: with seen obstacles kept, without failing more plans than the old mask plus 1 point
#: (``occplan reproduce --study seen-obstacles``, docs/benchmarks.md): the closing joins the scan's
#: sparse far rings into roads (branch F1 75.7 % against 58.2 % at 7 / 7 px).
CLOSING_M: dict[str, tuple[float, float]] = {"scan": (5.2, 4.4), "map": (2.0, 2.0)}
#: The closing before issue 24: even 8 / 6 px squares (anchored off-centre) for the scan.
LEGACY_CLOSING_M: dict[str, tuple[float, float]] = {"scan": (3.2, 2.6), "map": (2.0, 2.0)}
#: Radius (m) of the disc around the ego taken as drivable: the car stands on the road, and an
#: HDL-64E at 1.73 m sees no ground within ~3.7 m, so every scan has a hole under the car.
EGO_FREE_RADIUS_M = 4.0
#: How the planner's mask treats what the scan saw: ``fixed`` (odd kernels; no closing, hole
#: filling or ego disc turns a seen obstacle drivable, nor does a model's map) or ``legacy``
#: (the mask before issue 24, for the ablation that separates the mask fix from the planner).
MASK_RULES: tuple[str, ...] = MASK_RULE_NAMES

_NEIGHBOURS = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.uint8)


@dataclass(frozen=True)
class SkeletonConfig:
    """Options of :func:`skeleton_graph`.

    Attributes
    ----------
    merge_m : float
        Waypoints closer than this (m) are merged.
    spur_m : float
        Spurs shorter than this (m) are pruned whatever the road width.
    loop_radius_m : float
        Holes smaller than a disc of this radius (m, the planner's minimum turning radius)
        are filled before skeletonising: no car drives a loop around them.
    border_px : int
        A waypoint this close to the image border is "on the border".
    """

    merge_m: float = 4.0
    spur_m: float = 6.0
    loop_radius_m: float = 5.5
    border_px: int = 2


@dataclass
class SkeletonGraph:
    """A skeleton and its waypoint graph.

    Attributes
    ----------
    skeleton
        (H, W) bool skeleton pixels (after spur pruning).
    waypoints
        (K, 2) float32 waypoint positions (px = col, py = row).
    kinds
        (K,) uint8, :data:`JUNCTION` or :data:`END`.
    edges
        (E, 3) float32 rows ``(a, b, length_px)`` between waypoint indices.
    branch_count
        sum over junctions of (incident edges - 1).
    """

    skeleton: np.ndarray
    waypoints: np.ndarray
    kinds: np.ndarray
    edges: np.ndarray
    branch_count: int

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> SkeletonGraph:
        """No skeleton, no waypoint: a mask not traced (or with no road)."""
        return cls(np.zeros(shape, bool), np.zeros((0, 2), np.float32), np.zeros(0, np.uint8),
                   np.zeros((0, 3), np.float32), 0)  # fmt: skip


def road_mask(class_map: np.ndarray, free_ids: tuple[int, ...] = L.DEFAULT_FREE_IDS) -> np.ndarray:
    """(H, W) bool: pixels whose KITTI-360 id is in ``free_ids``."""
    if len(free_ids) == 1:  # the default (road): a comparison is several times faster than isin
        return np.asarray(class_map == free_ids[0])
    return np.isin(class_map, free_ids)


def _square(size_m: float, m_per_px: float, odd: bool = False) -> np.ndarray | None:
    """A square structuring element of about ``size_m``; ``odd`` rounds its side to the nearest
    odd number of pixels. An even side has no centre pixel: OpenCV anchors it off-centre, so a
    dilation grows the mask one pixel more to the right and bottom than to the left and top."""
    k = 2 * int(round((size_m / m_per_px - 1) / 2)) + 1 if odd else int(round(size_m / m_per_px))
    if k <= 1:
        return None
    return np.ones((k, k), dtype=np.uint8)


def close_mask(mask: np.ndarray, *, m_per_px: float, dilate_m: float, erode_m: float, odd: bool = False) -> np.ndarray:
    """Dilate by a ``dilate_m`` square, then erode by an ``erode_m`` square (sides odd with
    ``odd``, see :func:`_square`); (H, W) bool."""
    out: np.ndarray = mask.astype(np.uint8)
    if (k := _square(dilate_m, m_per_px, odd)) is not None:
        out = cv2.dilate(out, k, borderType=cv2.BORDER_REPLICATE)
    if (k := _square(erode_m, m_per_px, odd)) is not None:
        out = cv2.erode(out, k, borderType=cv2.BORDER_REPLICATE)
    return out.astype(bool)


def fill_small_holes(mask: np.ndarray, *, m_per_px: float, max_hole_m2: float) -> np.ndarray:
    """Fill enclosed non-road areas smaller than ``max_hole_m2`` (lidar shadows, not blocks).

    Enclosed: the hole (4-connected) touches no image border. Areas come from a bincount of the
    labels and the border's labels from its four edges: twice as fast as OpenCV's per-component
    statistics, which also work out boxes and centroids."""
    holes = ~mask
    n, lab_mat = cv2.connectedComponents(holes.astype(np.uint8), connectivity=4)
    lab = np.asarray(lab_mat, dtype=np.int32)  # no copy: OpenCV labels are int32
    small = np.bincount(lab.ravel(), minlength=n) <= max_hole_m2 / (m_per_px * m_per_px)
    for edge in (lab[0], lab[-1], lab[:, 0], lab[:, -1]):
        small[edge] = False
    small[0] = False  # label 0 is the road itself
    return mask | small[lab]


def component_at(mask: np.ndarray, px: float, py: float, search_px: float = 10.0) -> np.ndarray:
    """The 8-connected component of ``mask`` under (px, py), or the nearest one within ``search_px``."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, dtype=bool)
    r, c = int(round(py)), int(round(px))
    h, w = mask.shape
    if 0 <= r < h and 0 <= c < w and lab[r, c] > 0:
        return lab == lab[r, c]
    rr, cc = np.nonzero(mask)
    d = np.hypot(cc - px, rr - py)
    k = int(np.argmin(d))
    return lab == lab[rr[k], cc[k]] if d[k] <= search_px else np.zeros_like(mask, dtype=bool)


def ego_disc(shape: tuple[int, ...], ego_px: tuple[float, float], radius_px: float) -> np.ndarray:
    """(H, W) bool, read-only: pixels within ``radius_px`` of the ego (px, py). The same few discs
    are asked for several times a frame: each is made once."""
    return _ego_disc(tuple(int(n) for n in shape[:2]), (float(ego_px[0]), float(ego_px[1])), float(radius_px))


@functools.lru_cache(maxsize=16)
def _ego_disc(shape: tuple[int, int], ego_px: tuple[float, float], radius_px: float) -> np.ndarray:
    yy, xx = np.ogrid[: shape[0], : shape[1]]
    disc = np.asarray((xx - ego_px[0]) ** 2 + (yy - ego_px[1]) ** 2 <= radius_px**2)
    disc.flags.writeable = False
    return disc


def seen_obstacles(scan: np.ndarray, free_ids: tuple[int, ...] = L.DEFAULT_FREE_IDS) -> np.ndarray:
    """(H, W) bool: pixels the scan saw (labelled) as something the car may not drive on."""
    return (np.asarray(scan) != L.UNLABELED) & ~road_mask(scan, free_ids)


def drivable_area(
    class_map: np.ndarray,
    *,
    m_per_px: float,
    kind: str,
    ego_px: tuple[float, float],
    free_ids: tuple[int, ...] = L.DEFAULT_FREE_IDS,
    max_hole_m2: float = 25.0,
    ego_free_radius_m: float = EGO_FREE_RADIUS_M,
    keep_obstacles: bool = False,
    obstacles: np.ndarray | None = None,
    closing_m: tuple[float, float] | None = None,
    odd_kernels: bool = True,
) -> np.ndarray:
    """Every drivable pixel, reachable or not, (H, W) bool.

    Free classes, plus a disc of ``ego_free_radius_m`` around the ego (the car stands on the
    road; an HDL-64E at 1.73 m sees no ground within ~3.7 m), closed with the
    :data:`CLOSING_M` sizes of ``kind`` ("scan" or "map"), holes under ``max_hole_m2`` filled.
    With ``keep_obstacles`` the closing, the filling and the disc only ever turn pixels of
    unknown class (0) drivable: a pixel the map knows is not free (a parked car, a kerb)
    stays an obstacle (GT's own plans: a parked car of 8.5 m^2 is no 25 m^2 lidar shadow).
    ``obstacles`` (H, W) bool are pixels that stay non-drivable whatever the class map says
    (what the scan saw as non-road, under a prediction). ``closing_m`` overrides the closing of
    ``kind`` (dilate, erode in m); ``odd_kernels`` gives its squares odd sides (centred; False:
    the nearest whole number of pixels, as before issue 24).
    """
    dilate_m, erode_m = closing_m if closing_m is not None else CLOSING_M[kind]
    free = road = road_mask(class_map, free_ids)
    if ego_free_radius_m > 0:
        road = road | ego_disc(road.shape, ego_px, ego_free_radius_m / m_per_px)
    closed = close_mask(road, m_per_px=m_per_px, dilate_m=dilate_m, erode_m=erode_m, odd=odd_kernels)
    area = fill_small_holes(closed, m_per_px=m_per_px, max_hole_m2=max_hole_m2)
    if keep_obstacles:
        area &= (class_map == L.UNLABELED) | free
    if obstacles is not None:
        area &= ~obstacles
    return area


def mask_options(rule: str, kind: str, scan: np.ndarray | None, *, own_obstacles: bool = False) -> dict[str, object]:
    """The :func:`drivable_area` options of a mask rule (:data:`MASK_RULES`) for a layer of ``kind``.

    ``fixed``: odd kernels of :data:`CLOSING_M`, the scan's seen obstacles (``scan``, when given)
    kept, and with ``own_obstacles`` the class map's own known non-road too. ``legacy``: the
    mask before issue 24 (:data:`LEGACY_CLOSING_M`, even kernels), obstacles kept only with
    ``own_obstacles``.
    """
    if rule == "legacy":
        return {"closing_m": LEGACY_CLOSING_M[kind], "odd_kernels": False, "keep_obstacles": own_obstacles}
    if rule != "fixed":
        raise ValueError(f"unknown mask rule {rule!r}; choose from {', '.join(MASK_RULES)}")
    return {"closing_m": CLOSING_M[kind], "odd_kernels": True, "keep_obstacles": own_obstacles,
            "obstacles": None if scan is None else seen_obstacles(scan)}  # fmt: skip


def drivable_mask(class_map: np.ndarray, *, m_per_px: float, kind: str, ego_px: tuple[float, float],
                  **area_options: object) -> np.ndarray:  # fmt: skip
    """The road the car can reach, (H, W) bool: the part of :func:`drivable_area` connected to
    (or nearest to, within 4 m) the ego."""
    area = drivable_area(class_map, m_per_px=m_per_px, kind=kind, ego_px=ego_px, **area_options)  # type: ignore[arg-type]
    return component_at(area, ego_px[0], ego_px[1], search_px=4.0 / m_per_px)


def zhang_skeleton(mask: np.ndarray, pad_px: int = 8) -> np.ndarray:
    """Zhang skeleton of a bool mask, padded with ``pad_px`` of edge values so border-crossing
    roads keep their ends (the pad must exceed the widest road's half-width)."""
    padded = np.pad(mask, pad_px, mode="edge")
    return skeletonize(padded)[pad_px:-pad_px, pad_px:-pad_px]


def _neighbour_count(skel: np.ndarray) -> np.ndarray:
    return cv2.filter2D(skel.astype(np.uint8), -1, _NEIGHBOURS, borderType=cv2.BORDER_CONSTANT).astype(np.int32) * skel


def _graph(skel: np.ndarray, merge_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Waypoints, kinds and edges of a skeleton (vectorised over pixels)."""
    nbr = _neighbour_count(skel)
    node_px = (nbr == 1) | (nbr >= 3)
    # Node clusters: touching node pixels form one node, at their centroid.
    n_lab, node_lab = cv2.connectedComponents(node_px.astype(np.uint8), connectivity=8)
    rr, cc = np.nonzero(node_px)
    ids = node_lab[rr, cc]
    count = np.bincount(ids, minlength=n_lab)[1:]
    wp = (
        np.stack([np.bincount(ids, cc, n_lab)[1:], np.bincount(ids, rr, n_lab)[1:]], axis=1)
        / np.maximum(count, 1)[:, None]
    )
    is_junction = np.bincount(ids, nbr[rr, cc] >= 3, n_lab)[1:] > 0
    kinds = np.where(is_junction, JUNCTION, END).astype(np.uint8)
    # Segments: skeleton minus node pixels; each touches the nodes at its two ends.
    seg = skel & ~node_px
    n_seg, seg_lab = cv2.connectedComponents(seg.astype(np.uint8), connectivity=8)
    edges = np.zeros((0, 3))
    if n_seg > 1:
        sr, sc = np.nonzero(seg)
        sid = seg_lab[sr, sc]
        length = np.bincount(sid, minlength=n_seg).astype(np.float64) + 1.0
        framed = np.pad(node_lab, 1)  # a frame of "no node": neighbours off the image need no clipping
        touching: list[np.ndarray] = []
        for dr in (0, 1, 2):
            for dc in (0, 1, 2):
                if dr != 1 or dc != 1:
                    nid = framed[sr + dr, sc + dc]
                    hit = nid > 0
                    touching.append(np.stack([sid[hit], nid[hit]], axis=1))
        # Unique (segment, node) pairs, sorted by segment then node: one int64 key per pair
        # (np.unique over rows is many times slower than over a flat array).
        both = np.concatenate(touching).astype(np.int64)
        keys = np.unique(both[:, 0] * (n_lab + 1) + both[:, 1])
        pairs = np.stack([keys // (n_lab + 1), keys % (n_lab + 1)], axis=1)
        seg_ids, first, count = np.unique(pairs[:, 0], return_index=True, return_counts=True)
        two = count == 2  # a segment joins the two nodes at its ends (else a loop or a tangle: no edge)
        a, b = pairs[first[two], 1] - 1, pairs[first[two] + 1, 1] - 1
        edges = np.stack([a, b, length[seg_ids[two]]], axis=1).astype(np.float64).reshape(-1, 3)
    return _merge(wp, kinds, edges, merge_px)


def _merge(
    wp: np.ndarray, kinds: np.ndarray, edges: np.ndarray, merge_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge waypoints closer than ``merge_px`` (transitively); edges inside a cluster vanish."""
    n = len(wp)
    if n == 0:
        return wp, kinds, edges
    close = np.hypot(*(wp[:, None, :] - wp[None, :, :]).transpose(2, 0, 1)) < merge_px
    # Transitive closure by propagating the smallest index over "close" (a frame has tens of
    # waypoints: a few dense steps beat a sparse graph's overhead); clusters are numbered by
    # their smallest member, as scipy's connected_components numbers them.
    label = np.arange(n)
    while True:
        nxt = np.where(close, label[None, :], n).min(axis=1)
        if np.array_equal(nxt, label):
            break
        label = nxt
    _, cluster = np.unique(label, return_inverse=True)
    cluster = cluster.reshape(-1)
    n_clusters = int(cluster.max()) + 1
    count = np.bincount(cluster, minlength=n_clusters)
    new_wp = np.stack([np.bincount(cluster, wp[:, i], n_clusters) for i in range(2)], axis=1) / count[:, None]
    junction = np.bincount(cluster, kinds == JUNCTION, n_clusters) > 0
    new_kind = np.where(junction, JUNCTION, END).astype(np.uint8)
    if len(edges):
        a, b = cluster[edges[:, 0].astype(int)], cluster[edges[:, 1].astype(int)]
        keep = a != b
        edges = np.stack([np.minimum(a, b)[keep], np.maximum(a, b)[keep], edges[keep, 2]], axis=1).astype(np.float64)
    return new_wp, new_kind, edges.reshape(-1, 3)


def _on_border(p: np.ndarray, shape: tuple[int, int], border_px: int) -> bool:
    return bool(
        p[0] < border_px or p[1] < border_px or p[0] > shape[1] - 1 - border_px or p[1] > shape[0] - 1 - border_px
    )


def skeleton_graph(road: np.ndarray, *, m_per_px: float, cfg: SkeletonConfig = SkeletonConfig()) -> SkeletonGraph:  # noqa: B008
    """Skeleton and waypoint graph of a (closed) road mask, with the branch rules of the module.

    Parameters
    ----------
    road : (H, W) bool
        Road mask, already closed (:func:`drivable_mask`).
    m_per_px : float
        Metres per pixel (for the lengths of ``cfg``).
    cfg : SkeletonConfig
        Merge, pruning and loop sizes.

    Returns
    -------
    SkeletonGraph
    """
    road = fill_small_holes(road, m_per_px=m_per_px, max_hole_m2=math.pi * cfg.loop_radius_m**2)
    pad = max(road.shape) // 4  # edge padding: a road leaving the view is not narrower at the border
    padded = np.pad(road, pad, mode="edge").astype(np.uint8)
    inscribed = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[pad:-pad, pad:-pad]
    # A mask without a single non-road pixel has no finite distance: no road is wider than the view.
    inscribed = np.minimum(inscribed, float(max(road.shape)))
    skel = zhang_skeleton(road, pad_px=int(inscribed.max()) + 8)
    merge_px = cfg.merge_m / m_per_px
    spur_px = cfg.spur_m / m_per_px
    for _ in range(4):  # prune, then look again: pruning can expose new short spurs
        wp, kinds, edges = _graph(skel, merge_px)
        spurs = _spurs_to_prune(wp, kinds, edges, inscribed, spur_px, road.shape, cfg.border_px)
        if not spurs:
            break
        skel = skel.copy()
        for s in spurs:
            # Remove the end's pixels and its segment: a few thinning passes of ends.
            _erase_spur(skel, wp[s], int(np.ceil(max(spur_px, 2 * inscribed.max()))) + 2)
    wp, kinds, edges, degree = _drop_pass_through(wp, kinds, edges)
    junction_deg = degree[kinds == JUNCTION]
    branch_count = int(np.sum(np.maximum(junction_deg - 1, 0)[junction_deg >= 3]))
    return SkeletonGraph(skel, wp.astype(np.float32), kinds, edges.astype(np.float32), branch_count)


def _spurs_to_prune(
    wp: np.ndarray, kinds: np.ndarray, edges: np.ndarray, inscribed: np.ndarray, spur_px: float,
    shape: tuple[int, int], border_px: int,
) -> list[int]:  # fmt: skip
    """End waypoints of the spurs that are artefacts: shorter than ``spur_px`` or than the road
    is wide at their junction, unless they leave the image (a road leaving the view)."""
    degree = np.bincount(edges[:, :2].astype(int).ravel(), minlength=len(wp)) if len(edges) else np.zeros(len(wp))
    h, w = shape
    out = []
    for a, b, length in edges:
        a, b = int(a), int(b)
        a_end, b_end = kinds[a] == END and degree[a] == 1, kinds[b] == END and degree[b] == 1
        if a_end == b_end:
            continue  # a whole road (end to end) or a link between junctions
        end, junction = (a, b) if a_end else (b, a)
        jc, jr = np.clip(np.round(wp[junction]).astype(int), 0, (w - 1, h - 1))
        radius = float(inscribed[jr, jc])
        if not _on_border(wp[end], shape, border_px) and length < max(spur_px, 2.0 * radius):
            out.append(end)
    return out


def _drop_pass_through(
    wp: np.ndarray, kinds: np.ndarray, edges: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Final kinds from degrees: 3+ edges = junction, 0-1 = end; a node of degree 2 (what is
    left of a junction whose spur was pruned) is no waypoint: its two edges are joined."""
    edge_list: list[tuple[float, float, float]] = [(e[0], e[1], e[2]) for e in edges.tolist()]
    keep = np.ones(len(wp), dtype=bool)
    changed = True
    while changed:
        changed = False
        degree = np.zeros(len(wp), dtype=int)
        for a, b, _ in edge_list:
            degree[int(a)] += 1
            degree[int(b)] += 1
        for n in np.nonzero(keep & (degree == 2))[0]:
            inc = [e for e in edge_list if int(e[0]) == n or int(e[1]) == n]
            ends = [int(e[1]) if int(e[0]) == n else int(e[0]) for e in inc]
            if ends[0] == n or ends[1] == n or ends[0] == ends[1]:
                continue  # a loop: keep the node
            edge_list = [e for e in edge_list if e not in inc]
            a, b = sorted(ends)
            edge_list.append((a, b, inc[0][2] + inc[1][2]))
            keep[n] = False
            changed = True
            break
    degree = np.zeros(len(wp), dtype=int)
    for a, b, _ in edge_list:
        degree[int(a)] += 1
        degree[int(b)] += 1
    new_index = np.cumsum(keep) - 1
    out_edges = np.array(
        [(new_index[int(a)], new_index[int(b)], ln) for a, b, ln in edge_list], dtype=np.float64
    ).reshape(-1, 3)
    kinds = np.where(degree >= 3, JUNCTION, END).astype(np.uint8)
    return wp[keep], kinds[keep], out_edges, degree[keep]


def _erase_spur(skel: np.ndarray, end_px: np.ndarray, max_steps: int) -> None:
    """Walk from an end pixel along the skeleton until a junction, deleting pixels."""
    r, c = int(round(end_px[1])), int(round(end_px[0]))
    # Start from the skeleton pixel nearest to the (possibly merged) end position.
    rr, cc = np.nonzero(skel[max(r - 3, 0) : r + 4, max(c - 3, 0) : c + 4])
    if len(rr) == 0:
        return
    k = int(np.argmin((rr + max(r - 3, 0) - r) ** 2 + (cc + max(c - 3, 0) - c) ** 2))
    _walk_and_erase(skel, int(rr[k] + max(r - 3, 0)), int(cc[k] + max(c - 3, 0)), max_steps)


@numba.njit(cache=True)
def _walk_and_erase(skel, r, c, max_steps):  # noqa: ANN001, ANN202
    # Compiled: a spur's walk visits each pixel's eight neighbours, thousands of times a map.
    h, w = skel.shape
    for _ in range(max_steps):
        n, nr, nc = 0, -1, -1
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if (dr or dc) and 0 <= r + dr < h and 0 <= c + dc < w and skel[r + dr, c + dc]:
                    n += 1
                    nr, nc = r + dr, c + dc
        if n != 1:
            if n == 0:
                skel[r, c] = False
            return
        skel[r, c] = False
        r, c = nr, nc
