"""Solvability and shortest collision-free path on an occupancy grid with the hull's clearance.

The grid marks a cell free when its centre lies farther than ``clearance_m`` from every occupied
cell's centre and from the bounds (a disk dilation, ``dilate_disk``; the same cells as thresholding
scipy's Euclidean distance transform, several times faster, which matters to training: a map is drawn
at every episode's start). Reachability is a connected-component test;
the path length is Dijkstra over 16-connected moves (metric error below 3 % against the continuous
shortest path, against 8 % for 8-connected moves). ``goal_distance_field`` runs the same search from
the goal circle over the whole chart: the distance still to sail from anywhere, which training can use
as a shaping potential that leads round traps and through gaps (the geodesic-distance reward of
navigation benchmarks such as Habitat PointNav, Savva et al. 2019). Every search keeps its grid under
``MAX_SEARCH_CELLS``, taking coarser cells on a large chart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from sim.world import World

_MOVES = [(1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)]
GOAL_FIELD_CELL_M = 2.0
"""Grid cell of the goal-distance field (m): coarse, since it only shapes the training reward."""
GOAL_FIELD_CLEARANCE_M = 3.0
"""Clearance the goal-distance field keeps from obstacles (m): the hull's half-beam and a margin, and
less than half of the narrowest gap a training map keeps (12 m), so every gap stays open on the grid."""


MAX_SEARCH_CELLS = 250_000
"""Most grid cells a search takes; a larger chart is searched on coarser cells (``search_cell_m``). Our
scenarios' 150 m charts (90,000 cells of 0.5 m) are below it. Uncapped, a 3 km open-water chart is 36
million cells and 288 million edges, and the simulator's background search held the GIL long enough to
leave its MAVLink loop silent for over 10 s."""


def search_cell_m(world: World, cell_m: float) -> float:
    """The grid cell (m) a search over ``world`` uses: ``cell_m``, or coarser where the chart would
    otherwise exceed ``MAX_SEARCH_CELLS``."""
    (n0, n1), (e0, e1) = world.north_bounds_m, world.east_bounds_m
    return max(float(cell_m), float(np.sqrt((n1 - n0) * (e1 - e0) / MAX_SEARCH_CELLS)))


def free_space_grid(world: World, clearance_m: float, cell_m: float = 0.5) -> tuple[np.ndarray, float, float]:
    """Boolean grid (rows north, cols east) of free cells, and the grid origin (north, east)."""
    occ, n0, e0 = occupancy_grid(world, cell_m)
    walled = np.pad(occ, 1, constant_values=True)  # the bounds are obstacles too
    return ~dilate_disk(walled, clearance_m, cell_m)[1:-1, 1:-1], n0, e0


def occupancy_grid(world: World, cell_m: float) -> tuple[np.ndarray, float, float]:
    """Boolean grid (rows north, cols east) of the cells whose centre an obstacle covers (polygons
    widened by 1.5 cells), and the grid origin (north, east)."""
    (n0, n1), (e0, e1) = world.north_bounds_m, world.east_bounds_m
    rows, cols = int(np.ceil((n1 - n0) / cell_m)), int(np.ceil((e1 - e0) / cell_m))
    cn = n0 + (np.arange(rows) + 0.5) * cell_m
    ce = e0 + (np.arange(cols) + 0.5) * cell_m
    occ = np.zeros((rows, cols), dtype=bool)
    circles = world.circles.reshape(-1, 3)
    rows_lo, rows_hi = (np.searchsorted(cn, circles[:, 0] + sign * circles[:, 2]) for sign in (-1, 1))
    cols_lo, cols_hi = (np.searchsorted(ce, circles[:, 1] + sign * circles[:, 2]) for sign in (-1, 1))
    for (north, east, radius), r0, r1, c0, c1 in zip(circles, rows_lo, rows_hi, cols_lo, cols_hi):
        occ[r0:r1, c0:c1] |= (cn[r0:r1, None] - north) ** 2 + (ce[None, c0:c1] - east) ** 2 <= radius ** 2
    for poly in world.polygons:
        r0, r1 = np.searchsorted(cn, [poly[:, 0].min() - cell_m, poly[:, 0].max() + cell_m])
        c0, c1 = np.searchsorted(ce, [poly[:, 1].min() - cell_m, poly[:, 1].max() + cell_m])
        sub_n, sub_e = np.meshgrid(cn[r0:r1], ce[c0:c1], indexing="ij")
        pts = np.stack([sub_n.ravel(), sub_e.ravel()], axis=1)
        inside = Path(poly).contains_points(pts, radius=cell_m * 1.5).reshape(sub_n.shape)
        occ[r0:r1, c0:c1] |= inside
        inside = Path(poly).contains_points(pts, radius=-cell_m * 1.5).reshape(sub_n.shape)
        occ[r0:r1, c0:c1] |= inside  # matplotlib's radius sign depends on orientation: take both
    return occ, n0, e0


def dilate_disk(occ: np.ndarray, radius_m: float, cell_m: float) -> np.ndarray:
    """Cells (bool grid) whose centre lies within ``radius_m`` of an ``occ`` cell's centre.

    The same cells as thresholding the Euclidean distance transform (a free cell's distance to the
    nearest occupied centre > ``radius_m`` leaves it free), computed row by row of the disk: a run of
    columns from prefix sums for each half-width, shifted by the row offset and OR-ed.
    """
    rows, cols = occ.shape
    reach = int(radius_m // cell_m) + 1
    cells = np.arange(reach + 1, dtype=float)
    # the disk's half-width at each row offset, by the distance expression that the EDT compares
    half = [int(np.flatnonzero(np.sqrt(dr * dr + cells ** 2) * cell_m <= radius_m).max(initial=-1)) for dr in cells]
    prefix = np.cumsum(occ, axis=1, dtype=np.int32)
    padded = np.concatenate([np.zeros((rows, reach + 1), np.int32), prefix,
                             np.repeat(prefix[:, -1:], reach, axis=1)], axis=1)
    out = np.zeros_like(occ)
    for dr, w in enumerate(half[:rows]):  # row offsets beyond the grid reach no cell
        if w < 0:
            continue
        # occupied cells in columns c−w … c+w of each row
        run = padded[:, reach + 1 + w: reach + 1 + w + cols] > padded[:, reach - w: reach - w + cols]
        out[: rows - dr] |= run[dr:]
        if dr:
            out[dr:] |= run[: rows - dr]
    return out


def _cell(grid: np.ndarray, origin: tuple[float, float], point_ne_m: np.ndarray, cell_m: float) -> tuple[int, int]:
    r = int(np.clip((point_ne_m[0] - origin[0]) // cell_m, 0, grid.shape[0] - 1))
    c = int(np.clip((point_ne_m[1] - origin[1]) // cell_m, 0, grid.shape[1] - 1))
    return r, c


def is_solvable(world: World, clearance_m: float, cell_m: float = 0.5) -> bool:
    """True if start and goal lie in one connected free region (8-connected)."""
    cell_m = search_cell_m(world, cell_m)
    free, n0, e0 = free_space_grid(world, clearance_m, cell_m)
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    s = _cell(free, (n0, e0), world.start_ne_m, cell_m)
    g = _cell(free, (n0, e0), world.goal_ne_m, cell_m)
    return bool(labels[s] and labels[s] == labels[g])


def _both_ways(moves: list[tuple[int, int]]) -> list[tuple[int, int, tuple[int, int] | None]]:
    """Each move (dr, dc) and its reverse, with the cell a knight move passes over as an offset from
    the cell it starts from (None for the others). The reverse passes over the same cell as the move,
    so a pair of cells is joined both ways or neither."""
    out = []
    for dr, dc in moves:
        over = None
        if abs(dr) + abs(dc) == 3:
            over = (int(np.sign(dr)), 0) if abs(dr) == 2 else (0, int(np.sign(dc)))
        out.append((dr, dc, over))
        out.append((-dr, -dc, None if over is None else (over[0] - dr, over[1] - dc)))
    return out


_GRAPH_MOVES = _both_ways(_MOVES)


def _grid_graph(free: np.ndarray, cell_m: float) -> tuple[csr_matrix, np.ndarray]:
    """16-connected moves between free cells (weights in m), a knight move only over free cells: a
    directed graph over the free cells with every move both ways, written row by row straight into CSR
    (no sort of an edge list), and each cell's node number (rows, cols), −1 where not free."""
    rows, cols = free.shape
    n = int(np.count_nonzero(free))
    node = np.full((rows + 4, cols + 4), -1, dtype=np.int32)  # a margin of 2 for the knight moves
    node[2:-2, 2:-2][free] = np.arange(n, dtype=np.int32)
    padded_free = node >= 0
    targets = np.empty((n, len(_GRAPH_MOVES)), dtype=np.int32)
    ok = np.empty(targets.shape, dtype=bool)
    for k, (dr, dc, over) in enumerate(_GRAPH_MOVES):
        targets[:, k] = node[2 + dr: 2 + dr + rows, 2 + dc: 2 + dc + cols][free]
        ok[:, k] = targets[:, k] >= 0
        if over is not None:
            ok[:, k] &= padded_free[2 + over[0]: 2 + over[0] + rows, 2 + over[1]: 2 + over[1] + cols][free]
    row_start = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(ok.sum(axis=1), out=row_start[1:])
    length_m = np.broadcast_to([np.hypot(dr, dc) * cell_m for dr, dc, _ in _GRAPH_MOVES], ok.shape)[ok]
    return csr_matrix((length_m, targets[ok], row_start), shape=(n, n)), node[2:-2, 2:-2]


def _goal_cells(world: World, shape: tuple[int, int], n0: float, e0: float, cell_m: float) -> np.ndarray:
    """Cells whose centre lies in the goal circle (rows, cols) bool."""
    cn = n0 + (np.arange(shape[0]) + 0.5) * cell_m
    ce = e0 + (np.arange(shape[1]) + 0.5) * cell_m
    return ((cn[:, None] - world.goal_ne_m[0]) ** 2 + (ce[None, :] - world.goal_ne_m[1]) ** 2
            <= world.goal_radius_m ** 2)


def shortest_path_m(world: World, clearance_m: float, cell_m: float = 0.5) -> float:
    """Length (m) of the shortest path from the start into the goal circle keeping ``clearance_m``; inf if none."""
    cell_m = search_cell_m(world, cell_m)
    free, n0, e0 = free_space_grid(world, clearance_m, cell_m)
    s = _cell(free, (n0, e0), world.start_ne_m, cell_m)
    g = _cell(free, (n0, e0), world.goal_ne_m, cell_m)
    if not (free[s] and free[g]):
        return float("inf")
    graph, node = _grid_graph(free, cell_m)
    dist = dijkstra(graph, directed=True, indices=node[s])
    # The episode ends on entering the goal circle: the path ends at its nearest cell.
    in_goal = _goal_cells(world, free.shape, n0, e0, cell_m)
    if not in_goal.any():
        return float(dist[node[g]])
    in_goal &= free
    return float(dist[node[in_goal]].min()) if in_goal.any() else float("inf")


@dataclass(frozen=True)
class GoalDistanceField:
    """Distance (m) still to sail into the goal circle, at the centres of a grid over the chart."""

    distance_m: np.ndarray  # (rows, cols), rows north
    origin_ne_m: tuple[float, float]  # the chart's south-west corner
    cell_m: float

    def at(self, points_ne_m: np.ndarray) -> np.ndarray:
        """Bilinear interpolation between cell centres at points (P, 2) → (P,) m."""
        f = self.distance_m
        x = (points_ne_m[:, 0] - self.origin_ne_m[0]) / self.cell_m - 0.5
        y = (points_ne_m[:, 1] - self.origin_ne_m[1]) / self.cell_m - 0.5
        r = np.clip(np.floor(x).astype(int), 0, f.shape[0] - 2)
        c = np.clip(np.floor(y).astype(int), 0, f.shape[1] - 2)
        tx, ty = np.clip(x - r, 0.0, 1.0), np.clip(y - c, 0.0, 1.0)
        return ((1 - tx) * (1 - ty) * f[r, c] + tx * (1 - ty) * f[r + 1, c]
                + (1 - tx) * ty * f[r, c + 1] + tx * ty * f[r + 1, c + 1])


def goal_distance_field(world: World, clearance_m: float = GOAL_FIELD_CLEARANCE_M,
                        cell_m: float = GOAL_FIELD_CELL_M) -> GoalDistanceField:
    """Shortest-path distance to the goal circle from every cell, keeping ``clearance_m`` from obstacles.

    A cell the search does not reach (within the clearance, or cut off from the goal) takes the value
    of its nearest reached cell plus the straight way to it, so that the field stays finite and keeps
    rising into obstacles.
    """
    cell_m = search_cell_m(world, cell_m)
    free, n0, e0 = free_space_grid(world, clearance_m, cell_m)
    goal = _goal_cells(world, free.shape, n0, e0, cell_m) & free
    if not goal.any():
        goal = np.zeros_like(free)
        goal[_cell(free, (n0, e0), world.goal_ne_m, cell_m)] = True
    graph, node = _grid_graph(free, cell_m)
    dist = np.full(free.shape, np.inf)
    dist[goal] = 0.0  # a source, free or not (the goal cell itself may lie within the clearance)
    sources = node[goal & free]
    if sources.size:
        dist[free] = dijkstra(graph, directed=True, indices=sources, min_only=True)
    reached = np.isfinite(dist) & free
    if not reached.any():  # the goal cell itself lies within the clearance
        reached = goal
    away, (nr, nc) = ndimage.distance_transform_edt(~reached, return_indices=True)
    return GoalDistanceField(np.where(reached, dist, dist[nr, nc] + away * cell_m), (n0, e0), cell_m)
