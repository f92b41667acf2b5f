"""Procedural town in the image of KITTI-360's Karlsruhe: a road graph, a labelled ground
raster and 3D primitives.

The town is a jittered grid of intersections joined by straight and curved streets with some
links removed (T-junctions, corners, dead ends). Each street draws its own character from a
*style* (:data:`STYLES`: ``inner-city`` or ``suburb``; ``mixed`` draws the style per street):
road and sidewalk widths, parking lanes along one or both curbs and how full they are (cars,
vans, a few trucks, realistic gaps), how continuous its facades are, their setback and
height, balconies and bays that make a facade a thick band, front gardens and trees
(vegetation, which render drops), hedges, walls and fences in the gaps between houses,
driveways and courtyards, lamp poles, signs and a few parking lots. Little bare terrain: what
is not street or building is garden (vegetation) or courtyard (ground). These ranges are
the domain randomisation of the synthetic data; docs/data.md lists them and why.

Everything is made of three primitives that the lidar ray caster intersects exactly:
vertical oriented boxes, vertical cylinders and spheres; the ground is the plane z = 0
labelled by a raster. All lengths are metres, world frame x east, y north, z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import minimum_filter1d

from stages.core import labels as L
from stages.core.catalog import TOWN_STYLE_NAMES


@dataclass(frozen=True)
class StreetStyle:
    """The ranges (low, high) one street's character is drawn from (uniformly).

    Attributes
    ----------
    road_width_m, sidewalk_m : (float, float)
        Carriageway (curb to curb) and each sidewalk.
    parking_prob : float
        Chance that a curb has a parking lane (where the road is wide enough: one lane from
        6.5 m, two from 9 m).
    parking_fill : (float, float)
        Share of a parking lane's slots holding a vehicle.
    van_share, truck_share : float
        Of the parked vehicles.
    continuity : (float, float)
        Chance that the next building is attached to the last (a closed facade).
    setback_m : (float, float)
        From the back of the sidewalk to the facade (a front garden when > 1.5 m).
    building_height_m, building_front_m, building_depth_m : (float, float)
        Building sizes.
    balcony_share : (float, float)
        Share of buildings with balconies or bays protruding up to 1.6 m from the facade.
    room_m : (float, float)
        How deep the lidar sees into a building through its windows (shops, rooms): why an
        aggregated map shows facades as thick bands.
    tree_prob : float
        Chance that a sidewalk has a row of trees.
    """

    road_width_m: tuple[float, float]
    sidewalk_m: tuple[float, float]
    parking_prob: float
    parking_fill: tuple[float, float]
    van_share: float
    truck_share: float
    continuity: tuple[float, float]
    setback_m: tuple[float, float]
    building_height_m: tuple[float, float]
    building_front_m: tuple[float, float]
    building_depth_m: tuple[float, float]
    balcony_share: tuple[float, float]
    room_m: tuple[float, float]
    tree_prob: float


#: Street styles. Inner city: wide streets lined with parked cars and closed facades at the
#: back of the sidewalk; suburb: narrower streets, detached houses behind front gardens.
STYLES: dict[str, StreetStyle] = {
    "inner-city": StreetStyle(
        road_width_m=(8.5, 12.5), sidewalk_m=(2.0, 3.5), parking_prob=0.95, parking_fill=(0.85, 1.0),
        van_share=0.15, truck_share=0.04, continuity=(0.75, 0.95), setback_m=(0.0, 0.6),
        building_height_m=(12.0, 22.0), building_front_m=(10.0, 24.0), building_depth_m=(10.0, 16.0),
        balcony_share=(0.3, 0.8), room_m=(3.0, 8.0), tree_prob=0.3,
    ),
    "suburb": StreetStyle(
        road_width_m=(6.5, 9.5), sidewalk_m=(1.5, 2.2), parking_prob=0.75, parking_fill=(0.6, 0.9),
        van_share=0.12, truck_share=0.02, continuity=(0.1, 0.5), setback_m=(2.0, 7.0),
        building_height_m=(6.0, 12.0), building_front_m=(8.0, 16.0), building_depth_m=(8.0, 14.0),
        balcony_share=(0.0, 0.3), room_m=(1.5, 4.0), tree_prob=0.5,
    ),
}  # fmt: skip
#: Town styles for ``occplan synth --style``: weights of the street styles.
TOWN_STYLES: dict[str, dict[str, float]] = {
    "mixed": {"inner-city": 0.6, "suburb": 0.4},
    "inner-city": {"inner-city": 1.0},
    "suburb": {"suburb": 1.0},
}
assert tuple(TOWN_STYLES) == TOWN_STYLE_NAMES, "stages/core/catalog.py must list every town style"


@dataclass(frozen=True)
class TownConfig:
    """Parameters of one town. Ranges are (low, high), drawn uniformly.

    Attributes
    ----------
    grid_nodes : (int, int)
        Intersections along x and y.
    block_m : (float, float)
        Distance between neighbouring intersections.
    style : str
        A key of :data:`TOWN_STYLES`.
    curve_prob, bend : float, (float, float)
        Chance that a street is curved, and how much (control-point offset / length).
    route_straight_prob : float
        Chance that the route goes straight on at a junction where it may turn.
    """

    grid_nodes: tuple[int, int] = (5, 5)
    block_m: tuple[float, float] = (50.0, 95.0)
    jitter_m: float = 6.0
    drop_edge_prob: float = 0.15
    curve_prob: float = 0.25
    bend: tuple[float, float] = (0.12, 0.25)
    stub_prob: float = 0.35
    style: str = "mixed"
    lot_prob: float = 0.04
    route_straight_prob: float = 0.2
    ground_res_m: float = 0.1
    margin_m: float = 70.0


@dataclass(frozen=True)
class Street:
    """One street's drawn character (see :class:`StreetStyle`); ``parking`` is (left, right) of
    the direction from its first node to its second."""

    style: str
    width_m: float
    sidewalk_m: float
    parking: tuple[bool, bool]
    parking_fill: float
    continuity: float
    setback_m: float
    balcony_share: float
    trees: tuple[bool, bool]


#: Width of a parking lane: the widest parked vehicle (a 2.5 m truck) and its gap to the curb, m.
PARKING_LANE_M = 2.65


def draw_street(style: StreetStyle, name: str, rng: np.random.Generator) -> Street:
    """One street's character from a style's ranges."""
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    width = u(style.road_width_m)
    sides = [bool(rng.random() < style.parking_prob) for _ in range(2)]
    if width < 9.0 and all(sides):
        sides[int(rng.integers(2))] = False  # one lane only: the carriageway must stay drivable
    if width < 6.5:
        sides = [False, False]
    return Street(name, width, u(style.sidewalk_m), (sides[0], sides[1]), u(style.parking_fill), u(style.continuity),
                  u(style.setback_m), u(style.balcony_share),
                  (bool(rng.random() < style.tree_prob), bool(rng.random() < style.tree_prob)))  # fmt: skip


@dataclass
class Scene:
    """3D primitives and the ground raster, as flat arrays for the ray caster.

    Attributes
    ----------
    boxes
        (Nb, 9) float64 ``cx, cy, cos_yaw, sin_yaw, half_len, half_wid, z0, z1, room_m``;
        ``room_m`` > 0 gives a box windows the lidar sees through, into rooms up to that deep
        (buildings), 0 = solid.
    box_labels
        (Nb,) uint8 KITTI-360 ids.
    cylinders
        (Nc, 5) float64 ``cx, cy, radius, z0, z1``.
    cylinder_labels
        (Nc,) uint8.
    spheres
        (Ns, 4) float64 ``cx, cy, cz, radius``.
    sphere_labels
        (Ns,) uint8.
    ground
        (H, W) uint8 ground label raster; row 0 is the southmost row.
    ground_origin
        (x, y) world position of the corner of ground cell (0, 0).
    ground_res_m
        metres per ground cell.
    """

    boxes: np.ndarray
    box_labels: np.ndarray
    cylinders: np.ndarray
    cylinder_labels: np.ndarray
    spheres: np.ndarray
    sphere_labels: np.ndarray
    ground: np.ndarray
    ground_origin: tuple[float, float]
    ground_res_m: float


@dataclass
class RoadGraph:
    """Nodes (N, 2) metres; edges as (i, j); per edge a centreline polyline and a :class:`Street`."""

    nodes: np.ndarray
    edges: list[tuple[int, int]]
    polylines: list[np.ndarray]
    streets: list[Street]
    adjacency: dict[int, list[int]] = field(default_factory=dict)  # node -> edge ids

    @property
    def widths_m(self) -> list[float]:
        return [s.width_m for s in self.streets]

    def degree(self, node: int) -> int:
        return len(self.adjacency.get(node, []))

    def clearance_m(self, node: int) -> float:
        """How far from a junction centre curb-side objects keep: the widest street there."""
        streets = [self.streets[e] for e in self.adjacency.get(node, [])]
        return max((s.width_m / 2 + s.sidewalk_m for s in streets), default=0.0) + 3.0


@dataclass
class Town:
    graph: RoadGraph
    scene: Scene


# ------------------------------------------------------------------ road graph


def _connected(n: int, edges: list[tuple[int, int]]) -> bool:
    adj: dict[int, list[int]] = {i: [] for i in range(n)}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    used = [i for i in range(n) if adj[i]]
    if not used:
        return False
    seen = {used[0]}
    stack = [used[0]]
    while stack:
        for nb in adj[stack.pop()]:
            if nb not in seen:
                seen.add(nb)
                stack.append(nb)
    return len(seen) == len(used)


def _bezier(p0: np.ndarray, p1: np.ndarray, bend: float, step_m: float = 1.0) -> np.ndarray:
    """Quadratic Bezier from p0 to p1 whose control point is offset sideways by ``bend`` x length."""
    d = p1 - p0
    length = float(np.hypot(*d))
    normal = np.array([-d[1], d[0]]) / max(length, 1e-9)
    ctrl = (p0 + p1) / 2 + normal * bend * length
    n = max(2, int(length / step_m) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * ctrl + t**2 * p1


def make_road_graph(cfg: TownConfig, rng: np.random.Generator) -> RoadGraph:
    """A jittered grid of intersections with links removed, curved links, dead-end stubs, and a
    character drawn for every street (:func:`draw_street`)."""
    nx, ny = cfg.grid_nodes
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_m, size=nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_m, size=ny - 1))])
    nodes = np.array([[x, y] for y in ys for x in xs]) + rng.uniform(-cfg.jitter_m, cfg.jitter_m, (nx * ny, 2))
    idx = lambda i, j: j * nx + i  # noqa: E731
    edges = [(idx(i, j), idx(i + 1, j)) for j in range(ny) for i in range(nx - 1)]
    edges += [(idx(i, j), idx(i, j + 1)) for j in range(ny - 1) for i in range(nx)]
    kept = list(edges)
    for k in rng.permutation(len(edges)):
        if rng.random() < cfg.drop_edge_prob:
            trial = [e for e in kept if e != edges[k]]
            if _connected(len(nodes), trial):
                kept = trial
    nodes_list = list(nodes)
    centre = nodes.mean(axis=0)  # dead-end stubs pointing out of the grid from border nodes
    for n_id in range(len(nodes)):
        i, j = n_id % nx, n_id // nx
        if (i in (0, nx - 1) or j in (0, ny - 1)) and rng.random() < cfg.stub_prob:
            out = nodes[n_id] - centre
            if abs(out[0]) > abs(out[1]):
                direction = np.array([math.copysign(1.0, out[0]), 0.0])
            else:
                direction = np.array([0.0, math.copysign(1.0, out[1])])
            nodes_list.append(nodes[n_id] + direction * rng.uniform(25.0, 45.0))
            kept.append((n_id, len(nodes_list) - 1))
    nodes = np.array(nodes_list)
    weights = TOWN_STYLES[cfg.style]
    names = list(weights)
    probs = np.array([weights[k] for k in names]) / sum(weights.values())
    polylines, streets = [], []
    for a, b in kept:
        curved = rng.random() < cfg.curve_prob
        bend = rng.uniform(*cfg.bend) * rng.choice([-1.0, 1.0]) if curved else 0.0
        polylines.append(_bezier(nodes[a], nodes[b], bend))
        name = names[int(rng.choice(len(names), p=probs))]
        streets.append(draw_street(STYLES[name], name, rng))
    adjacency: dict[int, list[int]] = {}
    for e, (a, b) in enumerate(kept):
        adjacency.setdefault(a, []).append(e)
        adjacency.setdefault(b, []).append(e)
    return RoadGraph(nodes, kept, polylines, streets, adjacency)


# ------------------------------------------------------------------ scene


class _SceneBuilder:
    """Collects primitives and draws the ground raster; keeps solid footprints from overlapping."""

    def __init__(self, cfg: TownConfig, graph: RoadGraph, ground_label: int) -> None:
        self.cfg = cfg
        lo = graph.nodes.min(axis=0) - cfg.margin_m
        hi = graph.nodes.max(axis=0) + cfg.margin_m
        self.origin = (float(lo[0]), float(lo[1]))
        self.res = cfg.ground_res_m
        w = int(math.ceil((hi[0] - lo[0]) / self.res))
        h = int(math.ceil((hi[1] - lo[1]) / self.res))
        self.ground = np.full((h, w), ground_label, dtype=np.uint8)
        # Occupancy of solid objects at 0.5 m, to keep buildings and lots from overlapping.
        self.occ_res = 0.5
        self.occupied = np.zeros((int(h * self.res / self.occ_res) + 1, int(w * self.res / self.occ_res) + 1), np.uint8)
        self.boxes: list[tuple[float, ...]] = []
        self.box_labels: list[int] = []
        self.cyls: list[tuple[float, ...]] = []
        self.cyl_labels: list[int] = []
        self.spheres: list[tuple[float, ...]] = []
        self.sphere_labels: list[int] = []

    def to_cells(self, xy: np.ndarray, res: float) -> np.ndarray:
        p = (np.asarray(xy, dtype=np.float64) - np.array(self.origin)) / res
        return np.round(p * 8).astype(np.int32)  # cv2 shift=3 sub-pixel coordinates

    def draw_polyline(self, pts: np.ndarray, width_m: float, label: int) -> None:
        thickness = max(1, int(round(width_m / self.res)))
        cv2.polylines(self.ground, [self.to_cells(pts, self.res)], False, int(label), thickness, cv2.LINE_8, 3)

    def rect_corners(self, cx: float, cy: float, c: float, s: float, hl: float, hw: float) -> np.ndarray:
        u = np.array([c, s])
        v = np.array([-s, c])
        ctr = np.array([cx, cy])
        return np.array([ctr + u * hl + v * hw, ctr - u * hl + v * hw, ctr - u * hl - v * hw, ctr + u * hl - v * hw])

    def fill_rect_ground(self, corners: np.ndarray, label: int) -> None:
        cv2.fillPoly(self.ground, [self.to_cells(corners, self.res)], int(label), cv2.LINE_8, 3)

    def _window(self, corners: np.ndarray) -> tuple[np.ndarray, int, int, int, int] | None:
        """The occupancy cells under a rectangle, as a local mask and its window."""
        cells = (np.asarray(corners) - np.array(self.origin)) / self.occ_res
        c0, r0 = np.floor(cells.min(axis=0)).astype(int) - 1
        c1, r1 = np.ceil(cells.max(axis=0)).astype(int) + 2
        h, w = self.occupied.shape
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, w), min(r1, h)
        if c1 <= c0 or r1 <= r0:
            return None
        mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
        local = np.round((cells - [c0, r0]) * 8).astype(np.int32)
        cv2.fillPoly(mask, [local], 1, cv2.LINE_8, 3)
        return mask, r0, r1, c0, c1

    def footprint_free(self, corners: np.ndarray, forbidden: tuple[int, ...]) -> bool:
        """True when the rectangle touches no forbidden ground label and no occupied cell."""
        win = self._window(corners)
        if win is None:
            return False
        mask, r0, r1, c0, c1 = win
        if np.any(self.occupied[r0:r1, c0:c1] & mask):
            return False
        rows, cols = np.nonzero(mask)
        if rows.size == 0:
            return False
        scale = self.occ_res / self.res
        gr = np.clip(((rows + r0) * scale).astype(np.int64), 0, self.ground.shape[0] - 1)
        gc = np.clip(((cols + c0) * scale).astype(np.int64), 0, self.ground.shape[1] - 1)
        return not np.isin(self.ground[gr, gc], forbidden).any()

    def occupy(self, corners: np.ndarray) -> None:
        win = self._window(corners)
        if win is not None:
            mask, r0, r1, c0, c1 = win
            self.occupied[r0:r1, c0:c1] |= mask

    def add_box(
        self, cx: float, cy: float, yaw: float, hl: float, hw: float, z0: float, z1: float, label: int,
        room_m: float = 0.0,
    ) -> None:  # fmt: skip
        self.boxes.append((cx, cy, math.cos(yaw), math.sin(yaw), hl, hw, z0, z1, room_m))
        self.box_labels.append(label)

    def add_cyl(self, cx: float, cy: float, r: float, z0: float, z1: float, label: int) -> None:
        self.cyls.append((cx, cy, r, z0, z1))
        self.cyl_labels.append(label)

    def add_sphere(self, cx: float, cy: float, cz: float, r: float, label: int) -> None:
        self.spheres.append((cx, cy, cz, r))
        self.sphere_labels.append(label)

    def scene(self) -> Scene:
        def arr(rows: list[tuple[float, ...]], width: int) -> np.ndarray:
            return np.array(rows, dtype=np.float64).reshape(-1, width)

        return Scene(
            arr(self.boxes, 9), np.array(self.box_labels, np.uint8), arr(self.cyls, 5),
            np.array(self.cyl_labels, np.uint8), arr(self.spheres, 4), np.array(self.sphere_labels, np.uint8),
            self.ground, self.origin, self.res,
        )  # fmt: skip


def _walk(poly: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a polyline every ``step_m``: positions (K, 2), unit tangents (K, 2), arc length (K,)."""
    seg = np.diff(poly, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    q = np.arange(0.0, s[-1], step_m)
    x = np.interp(q, s, poly[:, 0])
    y = np.interp(q, s, poly[:, 1])
    pos = np.stack([x, y], axis=1)
    tan = np.gradient(pos, axis=0) if len(pos) > 1 else np.array([[1.0, 0.0]])
    tan /= np.maximum(np.hypot(tan[:, 0], tan[:, 1]), 1e-9)[:, None]
    return pos, tan, q


@dataclass
class _Side:
    """One side of one street, sampled every ``step`` m: where curb-side objects may go."""

    street: Street
    pos: np.ndarray  # (K, 2) centreline
    tan: np.ndarray  # (K, 2) unit direction of travel first -> second node
    out: np.ndarray  # (K, 2) unit normal towards this side
    s: np.ndarray  # (K,) arc length
    free: np.ndarray  # (K,) bool: away from every junction's clearance
    parking: bool
    trees: bool
    step: float

    def yaw(self, k: int) -> float:
        return math.atan2(self.tan[k, 1], self.tan[k, 0])

    def at(self, s_m: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s_m), 0, len(self.s) - 1))


def _sides(graph: RoadGraph, e: int, step: float = 0.5) -> list[_Side]:
    """Both sides of street ``e`` (left, right of its first -> second node)."""
    poly, st = graph.polylines[e], graph.streets[e]
    pos, tan, s = _walk(poly, step)
    normal = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    near = np.zeros(len(pos), bool)
    for n in range(len(graph.nodes)):
        d = np.hypot(*(pos - graph.nodes[n]).T)
        if d.min() < 80.0:
            near |= d < graph.clearance_m(n)
    return [_Side(st, pos, tan, normal * sign, s, ~near, st.parking[k], st.trees[k], step)
            for k, sign in enumerate((1.0, -1.0))]  # fmt: skip


def make_town(cfg: TownConfig, seed: int) -> Town:
    """Build a deterministic town for ``seed``."""
    rng = np.random.default_rng(seed)
    graph = make_road_graph(cfg, rng)
    b = _SceneBuilder(cfg, graph, L.VEGETATION)  # off the street: gardens and greenery (render drops them)
    _ground_patches(b, rng)
    for poly, st in zip(graph.polylines, graph.streets, strict=True):
        b.draw_polyline(poly, st.width_m + 2 * st.sidewalk_m, L.SIDEWALK)
    for poly, st in zip(graph.polylines, graph.streets, strict=True):
        b.draw_polyline(poly, st.width_m, L.ROAD)
    for e in range(len(graph.edges)):
        sides = _sides(graph, e)
        if len(sides[0].pos) < 8:
            continue
        for side in sides:
            _parking_lane(b, rng, side)
            _facade_row(b, rng, side, cfg)
            _sidewalk_furniture(b, rng, side)
        _traffic_signs(b, rng, sides[0])
    return Town(graph, b.scene())


def _ground_patches(b: _SceneBuilder, rng: np.random.Generator) -> None:
    """Courtyards and yards (bare ground) and a few small lawns (terrain) off the streets."""
    area = b.ground.size * b.res**2
    w_m, h_m = b.ground.shape[1] * b.res, b.ground.shape[0] * b.res
    for label, per_m2, size in ((L.GROUND, 1 / 4000, (3.0, 10.0)), (L.TERRAIN, 1 / 25000, (2.0, 6.0))):
        for _ in range(int(area * per_m2)):
            cx, cy = b.origin[0] + rng.uniform(0, w_m), b.origin[1] + rng.uniform(0, h_m)
            b.fill_rect_ground(b.rect_corners(cx, cy, 1.0, 0.0, rng.uniform(*size), rng.uniform(*size)), label)


#: Parked vehicles: (label, length, width, height ranges in m). Vans are cars in KITTI-360.
_VEHICLES = {
    "car": (L.CAR, (4.1, 4.9), (1.75, 1.95), (1.40, 1.65)),
    "van": (L.CAR, (4.9, 5.6), (1.95, 2.10), (1.90, 2.50)),
    "truck": (L.TRUCK, (6.5, 9.0), (2.30, 2.50), (3.00, 3.80)),
}


def _parking_lane(b: _SceneBuilder, rng: np.random.Generator, side: _Side) -> None:
    """Vehicles along the curb, nose to tail with gaps of 0.5-2.2 m, some longer gaps
    (driveways, hydrants), none near junctions; each slot filled with the street's fill rate."""
    if not side.parking:
        return
    st = side.street
    style = STYLES[st.style]
    curb = st.width_m / 2 - 0.15
    s_cur = float(side.s[0]) + rng.uniform(0.0, 3.0)
    while s_cur < side.s[-1]:
        if rng.random() < 0.05:
            s_cur += rng.uniform(5.0, 12.0)
            continue
        roll = rng.random()
        kind = "truck" if roll < style.truck_share else ("van" if roll < style.truck_share + style.van_share else "car")
        label, lr, wr, hr = _VEHICLES[kind]
        length, width, height = rng.uniform(*lr), rng.uniform(*wr), rng.uniform(*hr)
        k0, k1, k = side.at(s_cur), side.at(s_cur + length), side.at(s_cur + length / 2)
        if side.free[k0] and side.free[k1] and rng.random() < st.parking_fill:
            p = side.pos[k] + side.out[k] * (curb - width / 2)
            b.add_box(p[0], p[1], side.yaw(k), length / 2, width / 2, 0.0, height, label)
        s_cur += length + rng.uniform(0.4, 1.6)


def _facade_row(b: _SceneBuilder, rng: np.random.Generator, side: _Side, cfg: TownConfig) -> None:
    """Buildings along the back of the sidewalk (or behind a front garden), attached to each
    other with the street's continuity; the gaps hold driveways, courtyards, hedges, walls,
    fences or, rarely, a parking lot."""
    st = side.street
    style = STYLES[st.style]
    back = st.width_m / 2 + st.sidewalk_m
    s_cur = float(side.s[0]) - rng.uniform(0.0, 8.0)
    while s_cur < side.s[-1]:
        if rng.random() < cfg.lot_prob:
            s_cur += _parking_lot(b, rng, side, s_cur, back)
            continue
        front = rng.uniform(*style.building_front_m)
        k = side.at(s_cur + front / 2)
        # No junction clearance: facades run to the corner, where the footprint check stops them
        # at the crossing street's sidewalk.
        if _building(b, rng, side, k, front, back, style) and st.setback_m > 1.5:
            _front_garden(b, rng, side, k, front, back)
        if rng.random() < st.continuity:
            gap = rng.uniform(0.0, 0.3)
        else:
            gap = rng.uniform(2.5, 9.0)
            _gap(b, rng, side, side.at(s_cur + front + gap / 2), gap, back)
        s_cur += front + gap


_OFF_STREET = (L.ROAD, L.SIDEWALK, L.PARKING)


def _building(b: _SceneBuilder, rng: np.random.Generator, side: _Side, k: int, front: float, back: float,
              style: StreetStyle) -> bool:  # fmt: skip
    """A building box whose facade faces the street, with balconies and bays. When it does not
    fit (block corners, where the crossing street's buildings stand, and curves) shallower,
    then narrower sizes are tried: a perimeter block keeps its facade and loses depth.
    Returns whether one was placed."""
    st = side.street
    depth, height, yaw = rng.uniform(*style.building_depth_m), rng.uniform(*style.building_height_m), side.yaw(k)
    c, s = math.cos(yaw), math.sin(yaw)
    for f_scale, d_scale in ((1.0, 1.0), (1.0, 0.55), (0.75, 0.55), (0.5, 0.55), (0.5, 0.35)):
        f, d = front * f_scale, depth * d_scale
        ctr = side.pos[k] + side.out[k] * (back + st.setback_m + d / 2)
        corners = b.rect_corners(ctr[0], ctr[1], c, s, f / 2, d / 2)
        # Checked inside its outline (0.5 m deep, 0.6 m at the sides): a facade on the sidewalk's
        # back edge touches it, and an attached neighbour touches its sides, at the 0.5 m grid.
        inner_ctr = ctr + side.out[k] * 0.25
        inner = b.rect_corners(inner_ctr[0], inner_ctr[1], c, s, f / 2 - 0.6, d / 2 - 0.25)
        if b.footprint_free(inner, _OFF_STREET):
            b.occupy(corners)
            room = min(rng.uniform(*style.room_m), d - 0.5)
            b.add_box(ctr[0], ctr[1], yaw, f / 2, d / 2, 0.0, height, L.BUILDING, room_m=room)
            if rng.random() < st.balcony_share:
                _balconies(b, rng, side, k, f, back + st.setback_m, height, st.setback_m + st.sidewalk_m)
            return True
    return False


def _balconies(b: _SceneBuilder, rng: np.random.Generator, side: _Side, k: int, front: float, facade: float,
               height: float, room_m: float) -> None:  # fmt: skip
    """Stacks of balconies or bays protruding from a facade: seen from the street at every
    height, they make the facade a band 1-2 m thick in the aggregated map, as in KITTI-360."""
    yaw = side.yaw(k)
    u = np.array([math.cos(yaw), math.sin(yaw)])
    along = -front / 2 + rng.uniform(1.0, 2.5)
    while along < front / 2 - 1.5:
        width, depth = rng.uniform(2.0, 3.4), min(rng.uniform(0.8, 1.6), max(room_m - 0.6, 0.3))
        p = side.pos[k] + u * (along + width / 2) + side.out[k] * (facade - depth / 2)
        z0 = rng.uniform(2.8, 3.6)
        b.add_box(p[0], p[1], yaw, width / 2, depth / 2, z0, max(z0 + 1.0, height - rng.uniform(0.3, 2.0)), L.BUILDING)
        along += width + rng.uniform(1.0, 3.5)


def _front_garden(b: _SceneBuilder, rng: np.random.Generator, side: _Side, k: int, front: float, back: float) -> None:
    """A hedge, fence or low wall along the back of the sidewalk in front of a house."""
    roll = rng.random()
    if roll > 0.7:
        return
    label, thick, height = (
        (L.VEGETATION, 0.6, rng.uniform(0.9, 1.8)) if roll < 0.4 else
        (L.FENCE, 0.08, rng.uniform(0.9, 1.6)) if roll < 0.6 else (L.WALL, 0.25, rng.uniform(0.6, 1.2))
    )  # fmt: skip
    p = side.pos[k] + side.out[k] * (back + 0.3 + thick / 2)
    corners = b.rect_corners(p[0], p[1], math.cos(side.yaw(k)), math.sin(side.yaw(k)), front / 2 - 0.8, thick / 2)
    if b.footprint_free(corners, _OFF_STREET):
        b.occupy(corners)
        b.add_box(p[0], p[1], side.yaw(k), front / 2 - 0.8, thick / 2, 0.0, height, label)


def _gap(b: _SceneBuilder, rng: np.random.Generator, side: _Side, k: int, gap: float, back: float) -> None:
    """Between two buildings: a driveway or courtyard entry (bare ground), or a wall, fence or
    hedge across the gap, or nothing."""
    c, s = math.cos(side.yaw(k)), math.sin(side.yaw(k))
    roll = rng.random()
    if roll < 0.35:
        p = side.pos[k] + side.out[k] * (back + 7.0)
        drive = b.rect_corners(p[0], p[1], c, s, min(2.5, gap / 2), 7.0)
        if b.footprint_free(drive, _OFF_STREET):
            b.fill_rect_ground(drive, L.GROUND)
        return
    if roll > 0.85:
        return
    label = L.WALL if roll < 0.55 else (L.FENCE if roll < 0.72 else L.VEGETATION)
    thick = 0.5 if label == L.VEGETATION else 0.15
    p = side.pos[k] + side.out[k] * (back + 0.9)
    corners = b.rect_corners(p[0], p[1], c, s, gap / 2, thick)
    if b.footprint_free(corners, _OFF_STREET):
        b.occupy(corners)
        height = {L.WALL: rng.uniform(1.5, 3.0), L.FENCE: rng.uniform(1.0, 2.2), L.VEGETATION: rng.uniform(1.0, 1.9)}
        b.add_box(p[0], p[1], side.yaw(k), gap / 2, thick, 0.0, height[label], label)


def _parking_lot(b: _SceneBuilder, rng: np.random.Generator, side: _Side, s_cur: float, back: float) -> float:
    """A parking area behind the sidewalk with rows of cars; returns the frontage it used."""
    front, depth = rng.uniform(15.0, 30.0), rng.uniform(14.0, 24.0)
    k = side.at(s_cur + front / 2)
    if not side.free[k]:
        return front
    yaw = side.yaw(k)
    c, s = math.cos(yaw), math.sin(yaw)
    ctr = side.pos[k] + side.out[k] * (back + 0.3 + depth / 2)
    corners = b.rect_corners(ctr[0], ctr[1], c, s, front / 2, depth / 2)
    if b.footprint_free(corners, _OFF_STREET):
        b.fill_rect_ground(corners, L.PARKING)
        b.occupy(corners)
        u = np.array([c, s])
        for along in np.arange(-front / 2 + 1.5, front / 2 - 1.0, 2.7):
            for row in (depth * 0.25, depth * 0.75):
                if rng.random() < 0.65:
                    p = side.pos[k] + side.out[k] * (back + 0.3 + row) + u * along
                    b.add_box(p[0], p[1], yaw + math.pi / 2, 2.25, 0.9, 0.0, rng.uniform(1.4, 1.6), L.CAR)
    return front + rng.uniform(2.0, 6.0)


def _sidewalk_furniture(b: _SceneBuilder, rng: np.random.Generator, side: _Side) -> None:
    """Lamp poles at the curb every 22-38 m; a row of trees (trunk and canopy: vegetation) when
    the street has one on this side."""
    st = side.street
    k = int(rng.uniform(3, 20) / side.step)
    while k < len(side.pos):
        if side.free[k]:
            p = side.pos[k] + side.out[k] * (st.width_m / 2 + min(0.6, st.sidewalk_m * 0.4))
            b.add_cyl(p[0], p[1], 0.12, 0.0, rng.uniform(6.0, 8.5), L.POLE)
        k += int(rng.uniform(22, 38) / side.step)
    if not side.trees:
        return
    k = int(rng.uniform(2, 10) / side.step)
    while k < len(side.pos):
        if side.free[k]:
            p = side.pos[k] + side.out[k] * (st.width_m / 2 + st.sidewalk_m * 0.55)
            b.add_cyl(p[0], p[1], 0.2, 0.0, 4.2, L.VEGETATION)
            b.add_sphere(p[0], p[1], rng.uniform(5.2, 6.8), rng.uniform(2.2, 3.8), L.VEGETATION)
        k += int(rng.uniform(8, 15) / side.step)


def _traffic_signs(b: _SceneBuilder, rng: np.random.Generator, side: _Side) -> None:
    """Signs near both ends, on the right-hand side of traffic entering the junction."""
    w = side.street.width_m
    n = len(side.pos)
    for end, sign in ((0, -1.0), (n - 1, 1.0)):
        if rng.random() < 0.6 and n > 40:
            k = min(max(end - int(sign * 20), 0), n - 1)
            p = side.pos[k] + side.out[k] * (-sign * (w / 2 + 0.5))
            b.add_cyl(p[0], p[1], 0.05, 0.0, 2.8, L.POLE)
            b.add_box(p[0], p[1], side.yaw(k) + math.pi / 2, 0.35, 0.03, 2.0, 2.7, L.TRAFFIC_SIGN)


# ------------------------------------------------------------------ route


@dataclass
class Route:
    """A lane-following route: positions (K, 2) every ``step_m``, headings (K,) rad, arc length (K,)."""

    xy: np.ndarray
    heading_rad: np.ndarray
    s_m: np.ndarray


def make_route(graph: RoadGraph, length_m: float, rng: np.random.Generator, straight_prob: float = 0.25) -> Route:
    """Drive through the graph on the right-hand lane, turning left and right at intersections
    (straight on with ``straight_prob`` where it may turn).

    Dead ends are never entered and a walk that would need a U-turn is started again from
    another edge, so the route has no U-turns (a last resort on a graph too small for that).
    The lane keeps clear of a parking lane on its right (:data:`PARKING_LANE_M` plus 1.2 m).
    """
    for _ in range(50):
        route = _walk_route(graph, length_m, rng, straight_prob, allow_u_turn=False)
        if route is not None:
            return route
    route = _walk_route(graph, length_m, rng, straight_prob, allow_u_turn=True)
    assert route is not None
    return route


def _walk_route(
    graph: RoadGraph, length_m: float, rng: np.random.Generator, straight_prob: float, allow_u_turn: bool
) -> Route | None:
    deg = {n: graph.degree(n) for n in range(len(graph.nodes))}
    starts = [e for e, (a, b) in enumerate(graph.edges) if deg[a] > 1 and deg[b] > 1]
    e = int(rng.choice(starts))
    a, b = graph.edges[e]
    if rng.random() < 0.5:
        a, b = b, a
    pieces: list[np.ndarray] = []
    widths: list[float] = []
    max_lane: list[float] = []
    visits: dict[int, int] = {e: 1}
    total = 0.0
    while total < length_m + 60.0:
        forward = graph.edges[e][0] == a
        poly = graph.polylines[e] if forward else graph.polylines[e][::-1]
        pieces.append(poly if not pieces else poly[1:])
        st = graph.streets[e]
        widths.append(st.width_m)
        parked_right = st.parking[1] if forward else st.parking[0]  # parking = (left, right) of first -> second
        max_lane.append(max(st.width_m / 2 - PARKING_LANE_M - 1.2, 0.0) if parked_right else 2.2)
        total += float(np.sum(np.hypot(*np.diff(poly, axis=0).T)))
        # Choose the next edge at node b.
        d_in = poly[-1] - poly[-4]
        options = []
        for e2 in graph.adjacency[b]:
            if e2 == e:
                continue
            a2, b2 = graph.edges[e2]
            other = b2 if a2 == b else a2
            if deg[other] <= 1:
                continue
            p2 = graph.polylines[e2] if a2 == b else graph.polylines[e2][::-1]
            d_out = p2[3] - p2[0]
            turn = math.atan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out)
            options.append((abs(turn), e2, other))
        if not options:
            if not allow_u_turn:
                return None
            a, b = b, a
            continue
        options.sort()
        # Straight on with straight_prob, else one of the turns; streets driven before weigh
        # 0.1 per earlier drive, so the route explores the town as a recorded drive does.
        straight = [o for o in options if o[0] < math.radians(30)][:1]
        turning = [o for o in options if o[0] >= math.radians(30)] or options
        cands = straight + [o for o in turning if o not in straight]
        w = np.array([(straight_prob if o in straight else (1 - straight_prob) / len(turning)) for o in cands])
        w = w * 0.1 ** np.array([visits.get(o[1], 0) for o in cands], float)
        _, e, nxt = cands[int(rng.choice(len(cands), p=w / w.sum()))]
        visits[e] = visits.get(e, 0) + 1
        a, b = b, nxt
    centre = np.concatenate(pieces)
    # Resample, smooth the corners (the car cuts them on a ~6-10 m radius), offset to the lane.
    seg = np.hypot(*np.diff(centre, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1], 0.25)
    xy = np.stack([np.interp(q, s, centre[:, 0]), np.interp(q, s, centre[:, 1])], axis=1)
    sigma = 16  # samples of 0.25 m = 4 m
    kernel = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    pad = np.pad(xy, ((3 * sigma, 3 * sigma), (0, 0)), mode="edge")
    xy = np.stack([np.convolve(pad[:, i], kernel, mode="valid") for i in range(2)], axis=1)
    tan = np.gradient(xy, axis=0)
    tan /= np.maximum(np.hypot(tan[:, 0], tan[:, 1]), 1e-9)[:, None]
    right = np.stack([tan[:, 1], -tan[:, 0]], axis=1)
    # Where each piece starts on the joined centreline (a piece after the first lacks its first
    # node, so its own length misses the segment that joins it: count points, not lengths).
    piece_start_m = s[np.concatenate([[0], np.cumsum([len(p) for p in pieces])[:-1]])]
    piece = np.clip(np.searchsorted(piece_start_m, q, side="right") - 1, 0, len(pieces) - 1)
    # The lane offset follows the street, blended over the corner smoothing so it does not jump;
    # the blend never exceeds a street's own offset (a minimum over the kernel's reach first):
    # the car moves over before it reaches a parked lane, not ten metres into it.
    lane_raw = np.minimum(0.22 * np.asarray(widths)[piece], np.asarray(max_lane)[piece])
    lane_min = minimum_filter1d(lane_raw, size=6 * sigma + 1, mode="nearest")
    lane = np.convolve(np.pad(lane_min, 3 * sigma, mode="edge"), kernel, mode="valid")
    xy = xy + right * lane[:, None]
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    heading = np.arctan2(tan[:, 1], tan[:, 0])
    keep = s <= length_m + 30.0
    return Route(xy[keep], heading[keep], s[keep])


def frame_positions(route: Route, n_frames: int, step_m: float = 1.0, min_step_m: float = 0.5) -> np.ndarray:
    """Arc-length positions of ``n_frames`` frames: ``step_m`` apart on straights, slower in turns.

    The speed follows a lateral-acceleration limit of 2.5 m/s^2 at 10 Hz.
    """
    dh = np.gradient(np.unwrap(route.heading_rad))
    ds = np.maximum(np.gradient(route.s_m), 1e-6)
    curvature = np.abs(dh / ds)
    # Look ahead 8 m so the car slows before the turn, as a driver does.
    window = max(1, int(8.0 / max(float(np.median(ds)), 1e-3)))
    curv_ahead = np.array([curvature[i : i + window].max() for i in range(len(curvature))])
    v_frame = np.clip(np.sqrt(2.5 / np.maximum(curv_ahead, 1e-6)) / 10.0, min_step_m, step_m)
    out = np.zeros(n_frames)
    s = 0.0
    for f in range(n_frames):
        out[f] = s
        s += float(np.interp(s, route.s_m, v_frame))
    if out[-1] > route.s_m[-1]:
        raise ValueError("route too short for the requested frames")
    return out
