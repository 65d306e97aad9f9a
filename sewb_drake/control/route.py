"""The base's route over the static map (not in the paper: its CBF and ACI rows are local
and keep the robot safe, but do not find the way through clutter).

Frames and units: W's floor plane (x, y) [m]. The routed point is the deck's centre c (the
base's collision cylinder's axis, ``BaseFootprint.offset_m`` ahead of the axle).

**The map.** Each static obstacle whose bottom is below the deck's top is the floor outline
c must keep off: the obstacle's outline grown by the deck's radius, the safety margin and
a clearance. Grown, it is held as a convex polygon that contains the grown shape: a
cylinder's circle as a circumscribed ``SIDES``-gon, a box as the hull of its corners'
circumscribed ``SIDES``-gons. Overlapping polygons close the gap between them: a gap
narrower than the deck and its margins is never taken.

**The route.** The shortest path of a point among polygons runs along the visibility graph
of their corners (Lozano-Pérez and Wesley, 1979). The graph over the corners is built once
per map (:class:`RouteMap`); the cost to go from every corner to a target's goal set (the
deck positions from which the arm reaches the target, :func:`goal_points`) once per target
and per set of blocked corners, by Dijkstra over the graph (``scipy.sparse.csgraph``,
:class:`RoutePlan`); each update links c to the corners and goals it sees
(:meth:`RoutePlan.follow`, a few hundred segment tests).

A segment is clear when it crosses the interior of no polygon (touching an edge is clear);
the test is the separating-axis one, vectorized over segments and polygons. A polygon that
contains c itself (the robot pushed into a margin) is left out of the tests from c: the way
out of it is open.
"""

from __future__ import annotations

import dataclasses as dc
import math
import typing

import numba
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import ConvexHull

from sewb_drake.control.landing import deck_obstacles
from sewb_drake.scene.obstacles import Cylinder

SIDES = 16  # a grown circle's polygon [sides]
EPS = 1e-9  # [m]: a point this close to an edge is on it (not inside)
GOAL_DIRECTIONS = 16  # goal candidates per ring around a target
SINK_EDGE = 1e-9  # the goals' edges to the search's source [m] (scipy skips zero weights)


def circle_polygon(center: typing.Sequence[float], radius: float,
                   sides: int = SIDES) -> np.ndarray:
    """The circumscribed regular polygon of a circle (its edges touch it), CCW, (sides, 2)."""
    a = 2 * math.pi * (np.arange(sides) + 0.5) / sides
    r = radius / math.cos(math.pi / sides)
    return np.column_stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)])


def grown_outline(obstacle, grow_m: float) -> np.ndarray:
    """The floor outline of a static obstacle grown by ``grow_m`` [m], as a convex polygon
    (CCW, (k, 2)) that contains it."""
    if isinstance(obstacle, Cylinder):
        return circle_polygon(obstacle.center_xy, obstacle.radius + grow_m)
    hx, hy = 0.5 * float(obstacle.size[0]), 0.5 * float(obstacle.size[1])
    cs, sn = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
    points = []
    for sx, sy in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)):
        corner = (obstacle.center[0] + cs * sx - sn * sy, obstacle.center[1] + sn * sx + cs * sy)
        points.append(circle_polygon(corner, grow_m))
    points = np.concatenate(points)
    return points[ConvexHull(points).vertices]  # CCW in 2-D


@dc.dataclass(frozen=True)
class Polygons:
    """Convex polygons, padded to one vertex count K.

    ``vertices`` (M, K, 2); ``normals`` (M, K, 2) the outward unit normals of the edges
    vertex k -> k + 1; ``offsets`` (M, K): n . x <= offset holds inside, for each edge;
    ``counts`` (M,) the real vertices of each; ``bounds`` (M, 4) their boxes (x_min,
    y_min, x_max, y_max); ``outlines`` the unpadded polygons."""

    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    counts: np.ndarray
    bounds: np.ndarray
    outlines: tuple[np.ndarray, ...]

    @staticmethod
    def of(outlines: typing.Sequence[np.ndarray]) -> Polygons:
        k = max((len(p) for p in outlines), default=3)
        m = len(outlines)
        vertices, normals, offsets = np.zeros((m, k, 2)), np.zeros((m, k, 2)), np.zeros((m, k))
        counts, bounds = np.zeros(m, np.int64), np.zeros((m, 4))
        for i, p in enumerate(outlines):
            p = np.asarray(p, float)
            edge = np.roll(p, -1, axis=0) - p
            n = np.column_stack([edge[:, 1], -edge[:, 0]])  # outward for CCW
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            counts[i] = len(p)
            vertices[i, :len(p)], normals[i, :len(p)] = p, n
            offsets[i, :len(p)] = np.einsum("kd,kd->k", n, p)  # vertex k lies on edge k
            bounds[i] = (*p.min(axis=0), *p.max(axis=0))
        return Polygons(vertices, normals, offsets, counts, bounds,
                        tuple(np.asarray(p, float) for p in outlines))

    def __len__(self) -> int:
        return len(self.outlines)

    def inside(self, points: np.ndarray, slack_m: float = 0.0) -> np.ndarray:
        """(S, M): point s strictly inside polygon m (on an edge is not inside), grown by
        ``slack_m`` [m] along its edges' normals."""
        points = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 2))
        return _inside(points, self.normals, self.offsets + slack_m, self.counts)

    def clear(self, a: np.ndarray, b: np.ndarray, skip: np.ndarray | None = None) -> np.ndarray:
        """(S,): segment a_s -> b_s crosses the interior of no polygon (but those of the
        (M,) mask ``skip``). a, b (S, 2); a (2,) for segments from one point."""
        b = np.ascontiguousarray(np.asarray(b, float).reshape(-1, 2))
        a = np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), b.shape))
        skip = np.zeros(len(self), np.int8) if skip is None else \
            np.where(np.asarray(skip, bool), 2, 0).astype(np.int8)
        return _clear(a, b, self.vertices, self.normals, self.offsets, self.counts,
                      self.bounds, skip)


@numba.njit(cache=True)
def _inside(points, normals, offsets, counts):
    out = np.zeros((points.shape[0], counts.shape[0]), np.bool_)
    for s in range(points.shape[0]):
        x, y = points[s, 0], points[s, 1]
        for m in range(counts.shape[0]):
            inside = True
            for k in range(counts[m]):
                if normals[m, k, 0] * x + normals[m, k, 1] * y >= offsets[m, k] - EPS:
                    inside = False
                    break
            out[s, m] = inside
    return out


@numba.njit(cache=True)
def _blocks(ax, ay, bx, by, vertices, normals, offsets, counts, bounds, m):
    """The segment a -> b crosses polygon m's interior: it is separated by none of the
    polygon's edge normals (both ends on the outer side of the edge's line, or on it) nor
    by its own normal (every vertex on one side of its line, or on it)."""
    if max(ax, bx) <= bounds[m, 0] or min(ax, bx) >= bounds[m, 2] \
            or max(ay, by) <= bounds[m, 1] or min(ay, by) >= bounds[m, 3]:
        return False
    for k in range(counts[m]):
        da = normals[m, k, 0] * ax + normals[m, k, 1] * ay
        db = normals[m, k, 0] * bx + normals[m, k, 1] * by
        if min(da, db) >= offsets[m, k] - EPS:
            return False
    nx, ny = ay - by, bx - ax
    length = math.sqrt(nx * nx + ny * ny)
    if length == 0.0:
        return True  # a point strictly inside
    tol = EPS * length
    base = nx * ax + ny * ay
    above = below = True
    for k in range(counts[m]):
        side = nx * vertices[m, k, 0] + ny * vertices[m, k, 1] - base
        above &= side >= -tol
        below &= side <= tol
    return not (above or below)


@numba.njit(cache=True)
def _segment_clear(ax, ay, bx, by, vertices, normals, offsets, counts, bounds, skip,
                   core_vertices, core_normals, core_offsets, core_counts, core_bounds):
    """The segment a -> b crosses no polygon's interior. ``skip`` per polygon: 0 tests
    it, 1 tests its core instead (the obstacle grown by the deck and the margin only: a
    deck inside the clearance may leave it any way but through the obstacle), 2 neither
    (a deck inside the core too)."""
    for m in range(counts.shape[0]):
        if skip[m] == 0:
            if _blocks(ax, ay, bx, by, vertices, normals, offsets, counts, bounds, m):
                return False
        elif skip[m] == 1:
            if _blocks(ax, ay, bx, by, core_vertices, core_normals, core_offsets, core_counts,
                       core_bounds, m):
                return False
    return True


@numba.njit(cache=True)
def _clear(a, b, vertices, normals, offsets, counts, bounds, skip):
    out = np.ones(a.shape[0], np.bool_)
    for s in range(a.shape[0]):
        out[s] = _segment_clear(a[s, 0], a[s, 1], b[s, 0], b[s, 1], vertices, normals,
                                offsets, counts, bounds, skip, vertices, normals, offsets,
                                counts, bounds)
    return out


@numba.njit(cache=True)
def _step(cx, cy, nodes, cost, pred, sink, vertices, normals, offsets, counts, bounds, skip,
          core_vertices, core_normals, core_offsets, core_counts, core_bounds, path):
    """RoutePlan.follow's loop: the node in sight from c (but through the ``skip``
    polygons) with the least length to go, and the hops from it to the goals into
    ``path`` (c first); returns (hops + 1, the first node, the length) or (0, -1, inf)
    when none is in sight."""
    best, first = math.inf, -1
    for i in range(nodes.shape[0]):
        if not math.isfinite(cost[i]):
            continue
        total = math.hypot(nodes[i, 0] - cx, nodes[i, 1] - cy) + cost[i]
        if total < best and _segment_clear(cx, cy, nodes[i, 0], nodes[i, 1], vertices,
                                           normals, offsets, counts, bounds, skip,
                                           core_vertices, core_normals, core_offsets,
                                           core_counts, core_bounds):
            best, first = total, i
    if first < 0:
        return 0, -1, math.inf
    path[0, 0], path[0, 1] = cx, cy
    n, k = 1, first
    while True:
        path[n, 0], path[n, 1] = nodes[k, 0], nodes[k, 1]
        n += 1
        if pred[k] == sink or pred[k] < 0 or n >= path.shape[0]:
            break
        k = pred[k]
    return n, first, best


@numba.njit(cache=True)
def _carrot(path, n, lookahead, spacing, vertices, normals, offsets, counts, bounds, skip,
            core_vertices, core_normals, core_offsets, core_counts, core_bounds):
    """RoutePlan.carrot's loop: walks the path from its start in steps of ``spacing`` up to
    ``lookahead`` of length; the last point in sight of the start (the first segment is in
    sight throughout)."""
    cx, cy = path[0, 0], path[0, 1]
    best_x, best_y = path[1, 0], path[1, 1]
    walked, s = 0.0, spacing
    for j in range(n - 1):
        ex, ey = path[j + 1, 0] - path[j, 0], path[j + 1, 1] - path[j, 1]
        length = math.hypot(ex, ey)
        if j == 0 and s > length:
            best_x, best_y = path[1, 0], path[1, 1]
        while s <= walked + length and s <= lookahead:
            f = (s - walked) / length
            x, y = path[j, 0] + f * ex, path[j, 1] + f * ey
            if j > 0 and not _segment_clear(cx, cy, x, y, vertices, normals, offsets, counts,
                                            bounds, skip, core_vertices, core_normals,
                                            core_offsets, core_counts, core_bounds):
                return best_x, best_y
            best_x, best_y = x, y
            s += spacing
        walked += length
        if s > lookahead:
            break
    if walked <= lookahead:  # the whole path is shorter: its end, if in sight
        if n == 2 or _segment_clear(cx, cy, path[n - 1, 0], path[n - 1, 1], vertices,
                                    normals, offsets, counts, bounds, skip, core_vertices,
                                    core_normals, core_offsets, core_counts, core_bounds):
            return path[n - 1, 0], path[n - 1, 1]
    return best_x, best_y


class RouteMap:
    """The map's polygons and the visibility graph of their free corners (those inside no
    other polygon): ``corners`` (V, 2) [m], ``graph`` (V, V) the lengths of the clear
    segments between them (0: none)."""

    def __init__(self, polygons: Polygons, cores: Polygons | None = None):
        """``cores``: the same obstacles, grown less (by the deck and the margin only), in
        the same order: what a deck inside a polygon's clearance must still keep off."""
        self.polygons = polygons
        self.cores = cores if cores is not None else polygons
        corners = (np.concatenate(polygons.outlines) if len(polygons)
                   else np.zeros((0, 2)))
        free = ~np.any(polygons.inside(corners), axis=1) if len(corners) else np.zeros(0, bool)
        self.corners = corners[free]
        v = len(self.corners)
        i, j = np.triu_indices(v, 1)
        ok = self.polygons.clear(self.corners[i], self.corners[j]) if len(i) else np.zeros(0,
                                                                                          bool)
        i, j = i[ok], j[ok]
        w = np.linalg.norm(self.corners[i] - self.corners[j], axis=1)
        self._edges = (i, j, w)

    @staticmethod
    def of(statics: typing.Sequence, grow_m: float, deck_top_m: float,
           core_m: float | None = None) -> RouteMap:
        """The map of the static obstacles the deck meets, grown by ``grow_m`` [m] (their
        cores by ``core_m``, default ``grow_m``)."""
        met = deck_obstacles(statics, deck_top_m)
        polygons = Polygons.of([grown_outline(o, grow_m) for o in met])
        cores = polygons if core_m is None else Polygons.of([grown_outline(o, core_m)
                                                             for o in met])
        return RouteMap(polygons, cores)

    def skip(self, c: np.ndarray, slack_m: float = 0.0) -> np.ndarray:
        """Per polygon, how the sight lines from c test it (_segment_clear's ``skip``):
        1 where c is inside it (grown by ``slack_m``): its core instead; 2 where c is
        inside the core too: not at all; else 0."""
        inside = self.polygons.inside(c, slack_m)[0]
        in_core = self.cores.inside(c)[0]
        return np.where(in_core, 2, np.where(inside, 1, 0)).astype(np.int8)

    def free(self, points: np.ndarray) -> np.ndarray:
        """(S,): the point is inside no polygon."""
        return ~np.any(self.polygons.inside(np.asarray(points, float).reshape(-1, 2)), axis=1)

    def plan(self, goals: np.ndarray, blocked: typing.Collection[int] = ()) -> RoutePlan:
        """The cost to go from every corner to the nearest of ``goals`` (G, 2; free points),
        over the graph without the ``blocked`` corners."""
        v, g = len(self.corners), len(goals)
        i, j, w = self._edges
        keep = np.ones(len(i), bool)
        for k in blocked:
            keep &= (i != k) & (j != k)
        rows, cols, weights = [i[keep]], [j[keep]], [w[keep]]
        if v and g:
            ci, gi = np.meshgrid(np.arange(v), np.arange(g), indexing="ij")
            ci, gi = ci.ravel(), gi.ravel()
            ok = self.polygons.clear(self.corners[ci], goals[gi])
            for k in blocked:
                ok &= ci != k
            rows.append(ci[ok])
            cols.append(v + gi[ok])
            weights.append(np.linalg.norm(self.corners[ci[ok]] - goals[gi[ok]], axis=1))
        sink = v + g
        rows.append(v + np.arange(g))
        cols.append(np.full(g, sink))
        weights.append(np.full(g, SINK_EDGE))
        n = sink + 1
        graph = csr_matrix((np.concatenate(weights), (np.concatenate(rows),
                                                      np.concatenate(cols))), shape=(n, n))
        cost, pred = dijkstra(graph, directed=False, indices=sink, return_predecessors=True)
        return RoutePlan(self, np.asarray(goals, float), cost[:sink], pred[:sink], sink)


@dc.dataclass
class Step:
    """Where the route goes from a point: ``path`` (P, 2) the polyline from it to the goal
    [m]; ``length`` [m]; ``node`` the first node (a corner's index, or V + a goal's);
    ``direct`` the goal is in sight."""

    path: np.ndarray
    length: float
    node: int
    direct: bool


@dc.dataclass
class RoutePlan:
    """The cost to go (``cost`` (V + G,) [m], inf where cut off) and the next node toward
    the goals (``pred``; the sink's index at a goal) of every corner and goal."""

    map: RouteMap
    goals: np.ndarray
    cost: np.ndarray
    pred: np.ndarray
    sink: int

    def __post_init__(self) -> None:
        self.nodes = np.concatenate([self.map.corners, self.goals])  # (V + G, 2) [m]
        self._path = np.empty((len(self.nodes) + 1, 2))  # follow's, reused

    def follow(self, c: np.ndarray, slack_m: float = 0.0) -> Step | None:
        """The route from the point c (2,) [m]: through the node in sight that is nearest
        to go; None when no node in sight has a way to the goals. The polygons c is in
        (grown by ``slack_m`` [m]) are left out of the sight lines from c: the way out of
        them is open."""
        P, C = self.map.polygons, self.map.cores
        skip = self.map.skip(c, slack_m)
        n, first, total = _step(float(c[0]), float(c[1]), self.nodes, self.cost, self.pred,
                                self.sink, P.vertices, P.normals, P.offsets, P.counts,
                                P.bounds, skip, C.vertices, C.normals, C.offsets, C.counts,
                                C.bounds, self._path)
        if first < 0:
            return None
        return Step(self._path[:n].copy(), total - SINK_EDGE, first,
                    first >= len(self.map.corners))

    def carrot(self, step: Step, lookahead_m: float, spacing_m: float = 0.1) -> np.ndarray:
        """The farthest point of the route within ``lookahead_m`` [m] of path length that
        is in sight of its start, read every ``spacing_m`` [m] (2,) [m]: the route's
        corners are not cut through a polygon."""
        P, C = self.map.polygons, self.map.cores
        skip = self.map.skip(step.path[0])
        return np.array(_carrot(step.path, len(step.path), lookahead_m, spacing_m,
                                P.vertices, P.normals, P.offsets, P.counts, P.bounds, skip,
                                C.vertices, C.normals, C.offsets, C.counts, C.bounds))


def goal_points(target_xy: typing.Sequence[float], reach_m: float) -> np.ndarray:
    """Goal candidates for the deck centre around a target's (x, y) [m]: the point below
    it, and GOAL_DIRECTIONS points on each of two rings, at half of ``reach_m`` and at it
    [m] (G, 2)."""
    a = 2 * math.pi * np.arange(GOAL_DIRECTIONS) / GOAL_DIRECTIONS
    ring = np.column_stack([np.cos(a), np.sin(a)])
    t = np.asarray(target_xy, float)[:2]
    return np.concatenate([t[None], t + 0.5 * reach_m * ring, t + reach_m * ring])


# The share of the arm's reach the goal ring keeps to: the nominal's reach is then a
# comfortable one, not the arm stretched to its limit.
REACH_FRACTION = 0.7


@dc.dataclass(frozen=True)
class ArmReach:
    """Where the arm reaches from the deck: ``shoulder`` (x, z) [m] of the arm's shoulder
    (the second joint's axis) in the base frame, ``radius_m`` the arm's reach from it,
    ``reach_max_m`` the reach barrier's (horizontal, from the axle) and ``deck_offset_m``
    the deck centre ahead of the axle [m]."""

    shoulder: tuple[float, float]
    radius_m: float
    reach_max_m: float
    deck_offset_m: float

    def goal_radius(self, z: float) -> float:
        """How far [m] the deck centre may stand (horizontally) from a target at height z
        [m] for the arm to reach it; <= 0 where it does not reach that height."""
        dz = z - self.shoulder[1]
        if abs(dz) >= self.radius_m:
            return 0.0
        horizontal = math.sqrt(self.radius_m ** 2 - dz * dz) - abs(self.shoulder[0]
                                                                   - self.deck_offset_m)
        return REACH_FRACTION * min(horizontal, self.reach_max_m - self.deck_offset_m)


@dc.dataclass
class TargetRoute:
    """One target's plan: ``plan`` (None when there is no route) and ``reason`` (why not:
    the text of ``stopped_by: no route (...)``)."""

    plan: RoutePlan | None
    reason: str = ""


def route_to(route_map: RouteMap, target: np.ndarray, reach: ArmReach, where: str,
             blocked: typing.Collection[int] = ()) -> TargetRoute:
    """The plan to the EE target at ``target`` (3,) [m], or why there is none (the reason
    starts with ``where``, the target's name): the arm does not reach its height, or no
    deck position within reach of it is clear of the grown obstacles."""
    radius = reach.goal_radius(float(target[2]))
    if radius <= 0:
        low = reach.shoulder[1] - reach.radius_m
        high = reach.shoulder[1] + reach.radius_m
        return TargetRoute(None, f"{where}: the arm reaches heights from {low:.2f} m to "
                                 f"{high:.2f} m only")
    goals = goal_points(target[:2], radius)
    goals = goals[route_map.free(goals)]
    if len(goals) == 0:
        return TargetRoute(None, f"{where}: no base position within the arm's reach of it "
                                 f"({radius:.2f} m) is clear of the static obstacles")
    return TargetRoute(route_map.plan(goals, blocked))
