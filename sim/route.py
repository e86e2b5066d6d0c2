"""The way to the goal round what the fan has shown: a route hint the boat computes on board.

Where the policy only knows the straight bearing to the goal, a U trap across the direct line or a
breakwater beside its gap invites it on; a planner that remembers what its fan has shown sails past
both (docs/EXPERIMENTS.md: the seen-chart planner loses 7 points of the advanced maps to them, the learner 38).
``SeenRoute`` gives the policy an answer of that kind as an input. Every return of the fan marks its
2 m cell and the eight round it as blocked, and the ring of sixteen beyond as near, on a grid that is
centred on the goal (the grid keeps the whole episode: nothing is forgotten until ``reset`` or a new
goal). A* (Hart, Nilsson & Raphael 1968) then finds the shortest 8-connected way from the boat's cell
to the goal's, treating unmapped water as free (the free-space assumption of D* Lite, Koenig &
Likhachev 2002), a near cell at ``ROUTE_NEAR_COST`` times its length (so the route keeps room to turn
where it can) and a blocked one at ``ROUTE_BLOCKED_COST`` times, so that a boat pressed against a wall
still gets a route out. The hint is three numbers:

- sin and cos of the bearing of the route's point ``ROUTE_LOOKAHEAD_M`` ahead, relative to the heading;
- the detour, 1 − (octile distance between the two cells) / (route length), in [0, 1]: 0 when the way
  is straight, towards 1 when the route doubles back.

Where the boat lies off the grid, or the search gives up after ``ROUTE_MAX_EXPANSIONS`` cells, the hint
is the straight bearing with detour 0. Everything comes from the measured position and heading and the
fan, so the companion builds the same hint from its EKF and OBSTACLE_DISTANCE. (Trained with, as
``uanoa-train --route-hint``, it did not beat the paper's inputs on the held-out maps: docs/EXPERIMENTS.md.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ROUTE_CELL_M = 2.0
ROUTE_GRID_CELLS = 181  # odd, so the goal sits at the centre of the middle cell: ±181 m round the goal
ROUTE_NEAR_COST = 3.0  # crossing a cell next to a blocked one costs this many times its length
ROUTE_BLOCKED_COST = 20.0  # crossing a blocked cell costs this many times its length
ROUTE_LOOKAHEAD_M = 10.0
ROUTE_MAX_EXPANSIONS = 12000
ROUTE_FEATURES = 3

_SQRT2 = math.sqrt(2.0)
_NEAR, _BLOCKED = 1, 2  # grid values; 0 = free or unseen
_COST_FACTOR = np.array([1.0, ROUTE_NEAR_COST, ROUTE_BLOCKED_COST])


@njit(cache=True)
def _push(heap_f, heap_i, size, f, i):  # pragma: no cover - compiled
    k = size
    heap_f[k] = f
    heap_i[k] = i
    while k > 0:
        p = (k - 1) // 2
        if heap_f[p] <= heap_f[k]:
            break
        heap_f[p], heap_f[k] = heap_f[k], heap_f[p]
        heap_i[p], heap_i[k] = heap_i[k], heap_i[p]
        k = p
    return size + 1


@njit(cache=True)
def _pop(heap_f, heap_i, size):  # pragma: no cover - compiled
    top = heap_i[0]
    size -= 1
    heap_f[0] = heap_f[size]
    heap_i[0] = heap_i[size]
    k = 0
    while True:
        a, b, m = 2 * k + 1, 2 * k + 2, k
        if a < size and heap_f[a] < heap_f[m]:
            m = a
        if b < size and heap_f[b] < heap_f[m]:
            m = b
        if m == k:
            break
        heap_f[m], heap_f[k] = heap_f[k], heap_f[m]
        heap_i[m], heap_i[k] = heap_i[k], heap_i[m]
        k = m
    return top, size


@njit(cache=True)
def _octile(dr, dc):  # pragma: no cover - compiled
    dr, dc = abs(dr), abs(dc)
    return max(dr, dc) + (_SQRT2 - 1.0) * min(dr, dc)


@njit(cache=True)
def _mark(occ, lanes, cells, hit):  # pragma: no cover - compiled
    """Mark each hit's cell (M, R, 2) on lane ``lanes[m]``'s grid: blocked round it, near in the ring beyond."""
    n = occ.shape[1]
    for m in range(cells.shape[0]):
        grid = occ[lanes[m]]
        for k in range(cells.shape[1]):
            if not hit[m, k]:
                continue
            r0, c0 = cells[m, k, 0], cells[m, k, 1]
            for dr in range(-2, 3):
                for dc in range(-2, 3):
                    r, c = r0 + dr, c0 + dc
                    if r < 0 or c < 0 or r >= n or c >= n:
                        continue
                    value = _BLOCKED if abs(dr) <= 1 and abs(dc) <= 1 else _NEAR
                    if grid[r, c] < value:
                        grid[r, c] = value


@njit(cache=True)
def _routes(occ, lanes, start_rc, goal_rc, lookahead_cells, cost_factor, max_expansions,
            g, parent, stamp, closed, heap_f, heap_i, path, out):  # pragma: no cover - compiled
    """A* on each lane's grid (cell values index ``cost_factor``) from ``start_rc`` (M, 2) to ``goal_rc``;
    ``out`` (M, 4) ← found (0/1),
    route length (cells), and the (row, col) of the route's cell ``lookahead_cells`` along."""
    n = occ.shape[1]
    gr, gc = goal_rc[0], goal_rc[1]
    goal = gr * n + gc
    for m in range(lanes.shape[0]):
        out[m, 0] = 0.0
        sr, sc = start_rc[m, 0], start_rc[m, 1]
        if sr < 0 or sc < 0 or sr >= n or sc >= n:
            continue
        grid = occ[lanes[m]]
        sid = stamp[0] + 1
        stamp[0] = sid
        start = sr * n + sc
        g[start] = 0.0
        stamp[start + 1] = sid
        parent[start] = -1
        size = _push(heap_f, heap_i, 0, _octile(sr - gr, sc - gc), start)
        expansions = 0
        found = False
        while size > 0 and expansions < max_expansions:
            cur, size = _pop(heap_f, heap_i, size)
            if closed[cur] == sid:
                continue
            closed[cur] = sid
            if cur == goal:
                found = True
                break
            expansions += 1
            r, c = cur // n, cur % n
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    if dr == 0 and dc == 0:
                        continue
                    rr, cc = r + dr, c + dc
                    if rr < 0 or cc < 0 or rr >= n or cc >= n:
                        continue
                    nb = rr * n + cc
                    if closed[nb] == sid:
                        continue
                    step = (_SQRT2 if dr != 0 and dc != 0 else 1.0) * cost_factor[grid[rr, cc]]
                    cost = g[cur] + step
                    if stamp[nb + 1] != sid or cost < g[nb]:
                        stamp[nb + 1] = sid
                        g[nb] = cost
                        parent[nb] = cur
                        # ties go to the deeper node, so open water costs few expansions
                        size = _push(heap_f, heap_i, size, cost + _octile(rr - gr, cc - gc) * (1.0 + 1e-6), nb)
        if not found:
            continue
        k = 0
        cur = goal
        while cur != -1:
            path[k] = cur
            k += 1
            cur = parent[cur]
        length = 0.0
        look = goal
        for j in range(k - 1, 0, -1):
            a, b = path[j], path[j - 1]
            length += _octile(a // n - b // n, a % n - b % n)
            if look == goal and length >= lookahead_cells:
                look = b
        after = path[k - 2] if k >= 2 else goal  # the cell the route leaves the boat's own for
        out[m, 0] = 1.0
        out[m, 1] = length
        out[m, 2] = look // n
        out[m, 3] = look % n
        out[m, 4] = after // n
        out[m, 5] = after % n
        out[m, 6] = length - _octile(sr - after // n, sc - after % n)
        out[m, 7] = g[goal]


class SeenRoute:
    """Route hints of ``n`` boats (rows are boats, as in ``USVNavBatch``) on grids of what their fans showed."""

    def __init__(self, n: int, ray_offsets_rad: np.ndarray, max_range_m: float) -> None:
        self.ray_offsets_rad = np.asarray(ray_offsets_rad, dtype=float)
        self.max_range_m = float(max_range_m)
        cells = ROUTE_GRID_CELLS
        self.occupied = np.zeros((n, cells, cells), dtype=np.uint8)
        self.anchor_ne_m = np.full((n, 2), np.nan)  # the goal each grid is centred on
        self.length_m = np.zeros(n)  # the last route's length (the straight distance where none was found)
        self._g = np.zeros(cells * cells)
        self._parent = np.zeros(cells * cells, dtype=np.int64)
        self._stamp = np.zeros(cells * cells + 1, dtype=np.int64)  # [0]: the last search's id
        self._closed = np.zeros(cells * cells, dtype=np.int64)
        self._heap_f = np.zeros(8 * ROUTE_MAX_EXPANSIONS + 8)
        self._heap_i = np.zeros(8 * ROUTE_MAX_EXPANSIONS + 8, dtype=np.int64)
        self._path = np.zeros(cells * cells, dtype=np.int64)

    def reset(self, idx: np.ndarray) -> None:
        """Forget the grids of boats ``idx`` (a new episode or a new goal)."""
        self.occupied[idx] = 0
        self.anchor_ne_m[idx] = np.nan

    def _cells(self, idx: np.ndarray, points_ne_m: np.ndarray) -> np.ndarray:
        """Grid (row, col) of points (len(idx), …, 2) on their boats' grids (outside: beyond 0…cells−1)."""
        centre = ROUTE_GRID_CELLS // 2
        rel = (points_ne_m - self.anchor_ne_m[idx].reshape((len(idx),) + (1,) * (points_ne_m.ndim - 2) + (2,)))
        return np.floor(rel / ROUTE_CELL_M + 0.5).astype(np.int64) + centre

    def _search(self, lanes: np.ndarray, start_ne_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A* from points (M, 2) m to the goals of boats ``lanes`` (M,): the points' cells (M, 2) and
        ``_routes``' rows (M, 8)."""
        start = self._cells(lanes, start_ne_m[:, None, :])[:, 0, :]
        centre = ROUTE_GRID_CELLS // 2
        out = np.zeros((len(lanes), 8))
        _routes(self.occupied, lanes, np.ascontiguousarray(start), np.array([centre, centre]),
                ROUTE_LOOKAHEAD_M / ROUTE_CELL_M, _COST_FACTOR, ROUTE_MAX_EXPANSIONS, self._g, self._parent,
                self._stamp, self._closed, self._heap_f, self._heap_i, self._path, out)
        return start, out

    def route_cost_m(self, i: int, points_ne_m: np.ndarray) -> np.ndarray:
        """Cost (m, near and blocked cells weighted as the search weighs them) of the route from each of
        points (P, 2) to boat ``i``'s goal on its present grid, for scoring a planner's end points; the
        straight distance times ``ROUTE_BLOCKED_COST`` where the search finds none."""
        points_ne_m = np.atleast_2d(points_ne_m).astype(float)
        _, out = self._search(np.full(len(points_ne_m), i, dtype=np.int64), points_ne_m)
        straight = np.hypot(*(self.anchor_ne_m[i] - points_ne_m).T)
        return np.where(out[:, 0] > 0, out[:, 7] * ROUTE_CELL_M, straight * ROUTE_BLOCKED_COST)

    def update(self, idx: np.ndarray, ranges_m: np.ndarray, position_ne_m: np.ndarray, heading_rad: np.ndarray,
               goal_ne_m: np.ndarray) -> np.ndarray:
        """Mark this decision's returns (len(idx), R) m (inf = none) seen from the measured position
        (len(idx), 2) m and heading (len(idx),) rad; return the hints (len(idx), 3) for goals (len(idx), 2) m.
        A boat whose goal moved by more than a cell since its grid was centred starts a fresh grid."""
        idx = np.atleast_1d(idx)
        position_ne_m = np.atleast_2d(position_ne_m).astype(float)
        heading_rad = np.atleast_1d(heading_rad).astype(float)
        goal_ne_m = np.atleast_2d(goal_ne_m).astype(float)
        anchor = self.anchor_ne_m[idx]
        moved = np.hypot(*(goal_ne_m - anchor).T) > ROUTE_CELL_M
        moved |= np.isnan(anchor[:, 0])  # not yet anchored
        if moved.any():  # a new goal: the grid is centred on it, so it starts afresh
            self.reset(idx[moved])
            self.anchor_ne_m[idx[moved]] = goal_ne_m[moved]
        ranges_m = np.atleast_2d(ranges_m)
        bearing = heading_rad[:, None] + self.ray_offsets_rad[None, :]
        hit = np.isfinite(ranges_m) & (ranges_m < self.max_range_m)
        r = np.where(hit, ranges_m, 0.0)
        points = np.stack([position_ne_m[:, 0:1] + r * np.cos(bearing), position_ne_m[:, 1:2] + r * np.sin(bearing)],
                          axis=-1)
        cells = self._cells(idx, points)  # (M, R, 2)
        lanes = idx.astype(np.int64)
        _mark(self.occupied, lanes, cells, hit)
        start, out = self._search(lanes, position_ne_m)
        centre = ROUTE_GRID_CELLS // 2
        found = out[:, 0] > 0
        # the route's length from the boat itself: straight to its second cell, then along the cells
        after_ne_m = self.anchor_ne_m[idx] + (out[:, 4:6] - centre) * ROUTE_CELL_M
        along_m = np.hypot(*(after_ne_m - position_ne_m).T) + out[:, 6] * ROUTE_CELL_M
        self.length_m[idx] = np.where(found, along_m, np.hypot(*(goal_ne_m - position_ne_m).T))
        look_ne_m = self.anchor_ne_m[idx] + (out[:, 2:4] - centre) * ROUTE_CELL_M
        target = np.where(found[:, None], look_ne_m, goal_ne_m)
        delta = target - position_ne_m
        rel = np.arctan2(delta[:, 1], delta[:, 0]) - heading_rad
        d = np.abs(start - centre)
        straight_cells = np.maximum(d[:, 0], d[:, 1]) + (_SQRT2 - 1.0) * np.minimum(d[:, 0], d[:, 1])
        detour = np.where(found & (out[:, 1] > 0), 1.0 - straight_cells / np.maximum(out[:, 1], 1e-9), 0.0)
        return np.stack([np.sin(rel), np.cos(rel), np.clip(detour, 0.0, 1.0)], axis=1)
