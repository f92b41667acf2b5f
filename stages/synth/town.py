"""Procedural town: a road graph, a labelled ground raster and 3D primitives.

The town is a jittered grid of intersections joined by straight and curved roads (widths
6-12 m) with some links removed, which leaves T-junctions, corners and dead ends. Along the
roads stand sidewalks, buildings (6-25 m high) with gaps and driveways, walls, fences,
hedges, poles, traffic signs, trees whose canopies overhang the road, parked cars, a few
trucks and parking lots. Everything is made of three primitives that the lidar ray caster
intersects exactly: vertical oriented boxes, vertical cylinders and spheres; the ground is
the plane z = 0 labelled by a raster.

All lengths are metres, world frame x east, y north, z up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from stages import labels as L


@dataclass(frozen=True)
class TownConfig:
    """Parameters of one town. Ranges are (low, high), drawn uniformly."""

    grid_nodes: tuple[int, int] = (5, 5)
    block_m: tuple[float, float] = (60.0, 105.0)
    jitter_m: float = 7.0
    drop_edge_prob: float = 0.22
    curve_prob: float = 0.3
    stub_prob: float = 0.35
    road_width_m: tuple[float, float] = (6.0, 12.0)
    sidewalk_m: tuple[float, float] = (1.8, 3.5)
    building_height_m: tuple[float, float] = (6.0, 25.0)
    building_front_m: tuple[float, float] = (8.0, 30.0)
    building_depth_m: tuple[float, float] = (8.0, 20.0)
    building_gap_m: tuple[float, float] = (1.0, 10.0)
    parked_car_prob: float = 0.45
    truck_prob: float = 0.06
    tree_prob: float = 0.35
    ground_res_m: float = 0.1
    margin_m: float = 70.0


@dataclass
class Scene:
    """3D primitives and the ground raster, as flat arrays for the ray caster.

    Attributes
    ----------
    boxes
        (Nb, 8) float64 ``cx, cy, cos_yaw, sin_yaw, half_len, half_wid, z0, z1``.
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
    """Nodes (N, 2) metres; edges as (i, j); a centreline polyline and width per edge."""

    nodes: np.ndarray
    edges: list[tuple[int, int]]
    polylines: list[np.ndarray]
    widths_m: list[float]
    sidewalks_m: list[float]
    adjacency: dict[int, list[int]] = field(default_factory=dict)  # node -> edge ids

    def degree(self, node: int) -> int:
        return len(self.adjacency.get(node, []))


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
    """A jittered grid of intersections with links removed, curved links and dead-end stubs."""
    nx, ny = cfg.grid_nodes
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_m, size=nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_m, size=ny - 1))])
    nodes = np.array([[x, y] for y in ys for x in xs]) + rng.uniform(-cfg.jitter_m, cfg.jitter_m, (nx * ny, 2))
    idx = lambda i, j: j * nx + i  # noqa: E731
    edges = [(idx(i, j), idx(i + 1, j)) for j in range(ny) for i in range(nx - 1)]
    edges += [(idx(i, j), idx(i, j + 1)) for j in range(ny - 1) for i in range(nx)]
    order = rng.permutation(len(edges))
    kept = list(edges)
    for k in order:
        if rng.random() < cfg.drop_edge_prob:
            trial = [e for e in kept if e != edges[k]]
            if _connected(len(nodes), trial):
                kept = trial
    nodes_list = [p for p in nodes]
    # Dead-end stubs pointing out of the grid from border nodes.
    centre = nodes.mean(axis=0)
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
    polylines, widths, sidewalks = [], [], []
    for a, b in kept:
        bend = rng.uniform(0.12, 0.25) * rng.choice([-1.0, 1.0]) if rng.random() < cfg.curve_prob else 0.0
        polylines.append(_bezier(nodes[a], nodes[b], bend))
        widths.append(float(rng.uniform(*cfg.road_width_m)))
        sidewalks.append(float(rng.uniform(*cfg.sidewalk_m)))
    adjacency: dict[int, list[int]] = {}
    for e, (a, b) in enumerate(kept):
        adjacency.setdefault(a, []).append(e)
        adjacency.setdefault(b, []).append(e)
    return RoadGraph(nodes, kept, polylines, widths, sidewalks, adjacency)


# ------------------------------------------------------------------ scene


class _SceneBuilder:
    def __init__(self, cfg: TownConfig, graph: RoadGraph) -> None:
        self.cfg = cfg
        lo = graph.nodes.min(axis=0) - cfg.margin_m
        hi = graph.nodes.max(axis=0) + cfg.margin_m
        self.origin = (float(lo[0]), float(lo[1]))
        self.res = cfg.ground_res_m
        w = int(math.ceil((hi[0] - lo[0]) / self.res))
        h = int(math.ceil((hi[1] - lo[1]) / self.res))
        self.ground = np.full((h, w), L.TERRAIN, dtype=np.uint8)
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

    def footprint_free(self, corners: np.ndarray, forbidden: tuple[int, ...]) -> bool:
        """True when the rectangle touches no forbidden ground label and no occupied cell."""
        mask = np.zeros_like(self.occupied)
        cv2.fillPoly(mask, [self.to_cells(corners, self.occ_res)], 1, cv2.LINE_8, 3)
        if np.any(self.occupied & mask):
            return False
        rows, cols = np.nonzero(mask)
        if rows.size == 0:
            return False
        scale = self.occ_res / self.res
        gr = np.clip((rows * scale).astype(np.int64), 0, self.ground.shape[0] - 1)
        gc = np.clip((cols * scale).astype(np.int64), 0, self.ground.shape[1] - 1)
        return not np.isin(self.ground[gr, gc], forbidden).any()

    def occupy(self, corners: np.ndarray) -> None:
        cv2.fillPoly(self.occupied, [self.to_cells(corners, self.occ_res)], 1, cv2.LINE_8, 3)

    def add_box(self, cx: float, cy: float, yaw: float, hl: float, hw: float, z0: float, z1: float, label: int) -> None:
        self.boxes.append((cx, cy, math.cos(yaw), math.sin(yaw), hl, hw, z0, z1))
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
            arr(self.boxes, 8),
            np.array(self.box_labels, np.uint8),
            arr(self.cyls, 5),
            np.array(self.cyl_labels, np.uint8),
            arr(self.spheres, 4),
            np.array(self.sphere_labels, np.uint8),
            self.ground,
            self.origin,
            self.res,
        )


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


def make_town(cfg: TownConfig, seed: int) -> Town:
    """Build a deterministic town for ``seed``."""
    rng = np.random.default_rng(seed)
    graph = make_road_graph(cfg, rng)
    b = _SceneBuilder(cfg, graph)
    # Ground: patches of bare ground in the terrain, sidewalks, then roads on top.
    for _ in range(int(b.ground.size * b.res**2 / 12000)):
        cx, cy = (
            b.origin[0] + rng.uniform(0, b.ground.shape[1] * b.res),
            b.origin[1] + rng.uniform(0, b.ground.shape[0] * b.res),
        )
        b.fill_rect_ground(b.rect_corners(cx, cy, 1.0, 0.0, rng.uniform(3, 9), rng.uniform(3, 9)), L.GROUND)
    for poly, w, sw in zip(graph.polylines, graph.widths_m, graph.sidewalks_m, strict=True):
        b.draw_polyline(poly, w + 2 * sw, L.SIDEWALK)
    for poly, w in zip(graph.polylines, graph.widths_m, strict=True):
        b.draw_polyline(poly, w, L.ROAD)
    road_like = (L.ROAD, L.SIDEWALK, L.PARKING)
    # Keep-out zone around intersections for curb-side objects.
    near_node = lambda p: np.min(np.hypot(*(graph.nodes - p).T)) < 16.0  # noqa: E731

    for _e, (poly, w, sw) in enumerate(zip(graph.polylines, graph.widths_m, graph.sidewalks_m, strict=True)):
        pos, tan, s = _walk(poly, 0.5)
        if len(pos) < 4:
            continue
        normal = np.stack([-tan[:, 1], tan[:, 0]], axis=1)  # left of travel a -> b
        for side in (-1.0, 1.0):
            _line_of_objects(b, rng, cfg, graph, pos, tan, normal * side, s, w, sw, road_like, near_node)
        # Traffic signs near both ends, on the right-hand side of traffic entering the node.
        for end, sign in ((0, -1.0), (len(pos) - 1, 1.0)):
            if rng.random() < 0.6 and len(pos) > 40:
                k = min(max(end - int(sign * 20), 0), len(pos) - 1)
                off = -sign * (w / 2 + 0.5)
                p = pos[k] + normal[k] * off
                b.add_cyl(p[0], p[1], 0.05, 0.0, 2.8, L.POLE)
                yaw = math.atan2(tan[k, 1], tan[k, 0])
                b.add_box(p[0], p[1], yaw + math.pi / 2, 0.35, 0.03, 2.0, 2.7, L.TRAFFIC_SIGN)
    return Town(graph, b.scene())


def _line_of_objects(
    b: _SceneBuilder,
    rng: np.random.Generator,
    cfg: TownConfig,
    graph: RoadGraph,
    pos: np.ndarray,
    tan: np.ndarray,
    out: np.ndarray,
    s: np.ndarray,
    w: float,
    sw: float,
    road_like: tuple[int, ...],
    near_node: object,
) -> None:
    """Objects along one side of one road: curb (cars, trucks), sidewalk (poles, trees), lots."""
    n = len(pos)
    step = s[1] - s[0]
    yaw_at = lambda k: math.atan2(tan[k, 1], tan[k, 0])  # noqa: E731
    # Parked cars and trucks at the curb, on wide roads only (the ego lane stays clear).
    k = int(rng.uniform(5, 15) / step)
    parking_on = w >= 10.0 and rng.random() < cfg.parked_car_prob
    while parking_on and k < n:
        p_ctr = pos[k]
        if not near_node(p_ctr):  # type: ignore[operator]
            if rng.random() < cfg.truck_prob:
                hl, hw, hz, lab = rng.uniform(3.5, 5.0), 1.25, rng.uniform(3.0, 3.8), L.TRUCK
            else:
                hl, hw, hz, lab = rng.uniform(2.0, 2.45), rng.uniform(0.85, 0.95), rng.uniform(1.4, 1.7), L.CAR
            p = p_ctr + out[k] * (w / 2 - hw - 0.1)
            if rng.random() < 0.75:
                b.add_box(p[0], p[1], yaw_at(k), hl, hw, 0.0, hz, lab)
            k += int((2 * hl + rng.uniform(0.8, 3.0)) / step)
        else:
            k += int(4.0 / step)
        if rng.random() < 0.08:
            k += int(rng.uniform(10, 40) / step)
    # Poles and trees on the outer part of the sidewalk.
    k = int(rng.uniform(3, 20) / step)
    while k < n:
        p = pos[k] + out[k] * (w / 2 + min(0.6, sw * 0.4))
        if not near_node(pos[k]):  # type: ignore[operator]
            b.add_cyl(p[0], p[1], 0.12, 0.0, rng.uniform(6.0, 8.5), L.POLE)
        k += int(rng.uniform(22, 38) / step)
    if rng.random() < cfg.tree_prob:
        k = int(rng.uniform(2, 10) / step)
        while k < n:
            p = pos[k] + out[k] * (w / 2 + sw * 0.6)
            r = rng.uniform(2.5, 4.2)
            b.add_cyl(p[0], p[1], 0.2, 0.0, 4.2, L.VEGETATION)
            b.add_sphere(p[0], p[1], rng.uniform(5.2, 6.8), r, L.VEGETATION)
            k += int(rng.uniform(8, 15) / step)
    # Building frontage, with gaps filled by walls, fences, hedges, driveways and lots.
    k = int(rng.uniform(0, 8) / step)
    back = w / 2 + sw
    while k < n:
        front = rng.uniform(*cfg.building_front_m)
        k_mid = min(n - 1, k + int(front / 2 / step))
        yaw = yaw_at(k_mid)
        roll = rng.random()
        if roll < 0.08 and not near_node(pos[k_mid]):  # type: ignore[operator]
            # Parking lot behind the sidewalk with rows of cars.
            depth = rng.uniform(14.0, 24.0)
            ctr = pos[k_mid] + out[k_mid] * (back + 0.3 + depth / 2)
            c, sn = math.cos(yaw), math.sin(yaw)
            corners = b.rect_corners(ctr[0], ctr[1], c, sn, front / 2, depth / 2)
            if b.footprint_free(corners, (L.ROAD, L.SIDEWALK, L.PARKING)):
                b.fill_rect_ground(corners, L.PARKING)
                b.occupy(corners)
                u, v = np.array([c, sn]), out[k_mid]
                for along in np.arange(-front / 2 + 1.5, front / 2 - 1.0, 2.7):
                    for row in (depth * 0.25, depth * 0.75):
                        if rng.random() < 0.6:
                            p = pos[k_mid] + out[k_mid] * (back + 0.3) + u * along + v * row
                            b.add_box(p[0], p[1], yaw + math.pi / 2, 2.2, 0.9, 0.0, rng.uniform(1.4, 1.6), L.CAR)
        else:
            # A building; when it does not fit, try smaller ones before giving up the slot.
            depth = rng.uniform(*cfg.building_depth_m)
            setback = rng.uniform(1.0, 5.0)
            c, sn = math.cos(yaw), math.sin(yaw)
            for shrink in (1.0, 0.75, 0.55):
                ctr = pos[k_mid] + out[k_mid] * (back + setback + depth * shrink / 2)
                corners = b.rect_corners(ctr[0], ctr[1], c, sn, front * shrink / 2, depth * shrink / 2)
                if b.footprint_free(corners, road_like):
                    b.occupy(corners)
                    height = rng.uniform(*cfg.building_height_m)
                    b.add_box(ctr[0], ctr[1], yaw, front * shrink / 2, depth * shrink / 2, 0.0, height, L.BUILDING)
                    break
        gap = rng.uniform(*cfg.building_gap_m)
        k_gap = min(n - 1, k + int((front + gap / 2) / step))
        kind = int(rng.choice([L.WALL, L.FENCE, L.VEGETATION, L.GROUND, 0], p=[0.2, 0.25, 0.2, 0.15, 0.2]))
        if kind and gap > 2.0:
            yaw_g = yaw_at(k_gap)
            c, sn = math.cos(yaw_g), math.sin(yaw_g)
            if kind == L.GROUND:
                # A driveway: bare ground from the sidewalk to the back of the plot.
                drive = b.rect_corners(*(pos[k_gap] + out[k_gap] * (back + 6.5)), c, sn, min(1.8, gap / 2), 6.0)
                if b.footprint_free(drive, road_like):
                    b.fill_rect_ground(drive, L.GROUND)
            else:
                thick = 0.5 if kind == L.VEGETATION else 0.15
                ctr = pos[k_gap] + out[k_gap] * (back + 0.9)
                corners = b.rect_corners(ctr[0], ctr[1], c, sn, gap / 2, thick)
                if b.footprint_free(corners, road_like):
                    b.occupy(corners)
                    height = {
                        L.WALL: rng.uniform(1.5, 3.0),
                        L.FENCE: rng.uniform(1.0, 2.2),
                        L.VEGETATION: rng.uniform(1.0, 1.9),
                    }[kind]
                    b.add_box(ctr[0], ctr[1], yaw_g, gap / 2, thick, 0.0, height, kind)
        k += int((front + rng.uniform(*cfg.building_gap_m)) / step)


# ------------------------------------------------------------------ route


@dataclass
class Route:
    """A lane-following route: positions (K, 2) every ``step_m``, headings (K,) rad, arc length (K,)."""

    xy: np.ndarray
    heading_rad: np.ndarray
    s_m: np.ndarray


def make_route(graph: RoadGraph, length_m: float, rng: np.random.Generator, straight_prob: float = 0.4) -> Route:
    """Drive through the graph on the right-hand lane, turning left and right at intersections.

    Dead ends are never entered and a walk that would need a U-turn is started again from
    another edge, so the route has no U-turns (a last resort on a graph too small for that).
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
    total = 0.0
    while total < length_m + 60.0:
        poly = graph.polylines[e] if graph.edges[e][0] == a else graph.polylines[e][::-1]
        pieces.append(poly if not pieces else poly[1:])
        widths.append(graph.widths_m[e])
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
        if options[0][0] < math.radians(30) and (rng.random() < straight_prob or len(options) == 1):
            _, e, nxt = options[0]
        else:
            turning = [o for o in options if o[0] >= math.radians(30)] or options
            _, e, nxt = turning[int(rng.integers(len(turning)))]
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
    w_per_sample = np.interp(
        q, np.concatenate([[0.0], np.cumsum([np.sum(np.hypot(*np.diff(p, axis=0).T)) for p in pieces])])[:-1], widths
    )
    lane = np.minimum(0.22 * w_per_sample, 2.2)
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
