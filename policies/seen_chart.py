"""The chart each boat's fan has shown: every obstacle that any 1° sub-ray of the fan has returned from
since the episode began, whole and noise-free.

It is what a boat that remembered and recognised everything it saw could know. Two consumers:
``policies.teacher.MPCTeacher`` plans on it (``scripts/teacher_ceiling.py --seen-only``,
``uanoa-train --teacher-seen-only``), and ``depth`` turns it into an all-round ring of proximities
round the boat, the auxiliary target of ``uanoa-train --aux-seen-rays`` (``policies.learner``). Both
use the simulator's true state, so they serve in training and analysis only; the chart's edges count
as known. The flags are kept per lane, aligned with the padded obstacle arrays of the batch's
``WorldBatch`` (circle k, polygon p), so a step of all boats costs one batched ray cast.
"""

from __future__ import annotations

import numpy as np

from sim.geometry import PAD_CIRCLE, PAD_SEGMENT, cast_rays, cast_rays_indexed
from sim.planning import GoalDistanceField, goal_distance_field
from sim.vector_env import USVNavBatch
from sim.world import World

BOUND = -1  # segment of the chart's edge: always known
PADDING = -2  # padded segment slot: never known


class SeenChart:
    """Per lane of a ``USVNavBatch``: which circles and polygons its fan has touched this episode."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._circle = np.zeros((n, 0), dtype=bool)  # (n, K) circle k of the lane's world was seen
        self._polygon = np.zeros((n, 0), dtype=bool)  # (n, P) polygon p was seen
        self._segment_polygon = np.full((n, 0), PADDING, dtype=np.int64)  # (n, S) polygon of padded segment
        self._world_ids = [0] * n
        self._fields: dict[int, tuple] = {}

    @property
    def circles(self) -> list[set[int]]:
        """Indices of the seen circles of each lane's world."""
        return [set(np.flatnonzero(row).tolist()) for row in self._circle]

    @property
    def polygons(self) -> list[set[int]]:
        """Indices of the seen polygons of each lane's world."""
        return [set(np.flatnonzero(row).tolist()) for row in self._polygon]

    def reset(self, boats: np.ndarray) -> None:
        boats = np.atleast_1d(np.asarray(boats, dtype=int))
        self._circle[boats] = False
        self._polygon[boats] = False
        for i in boats:
            self._fields.pop(int(i), None)

    def update(self, env: USVNavBatch, boats: np.ndarray) -> None:
        """Add what the fans of ``boats`` show from their present poses."""
        boats = np.asarray(boats, dtype=int)
        self._sync(env, boats)
        eta = env.state.eta[boats]
        bearings = eta[:, 2:3] + env.sensors.sub_ray_offsets_rad[None, :]
        _, which = cast_rays_indexed(eta[:, :2], bearings, env.worlds.circles[boats], env.worlds.segments[boats],
                                     env.max_range_m)
        lane = np.repeat(boats, which.shape[1])
        which = which.ravel()
        n_circles = env.worlds.circles.shape[1]
        circle = (which >= 0) & (which < n_circles)
        self._circle[lane[circle], which[circle]] = True
        segment = which >= n_circles
        polygon = self._segment_polygon[lane[segment], which[segment] - n_circles]
        on_polygon = polygon >= 0
        self._polygon[lane[segment][on_polygon], polygon[on_polygon]] = True

    def obstacles(self, env: USVNavBatch, boats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Circles (M, K, 3) and segments (M, S, 4) of the known charts, padded as ``WorldBatch``."""
        boats = np.asarray(boats, dtype=int)
        self._sync(env, boats)
        circles = np.where(self._circle[boats][..., None], env.worlds.circles[boats], PAD_CIRCLE)
        owner = self._segment_polygon[boats]
        seen_polygon = np.take_along_axis(self._polygon[boats], np.maximum(owner, 0), axis=1) & (owner >= 0)
        known = seen_polygon | (owner == BOUND)
        return circles, np.where(known[..., None], env.worlds.segments[boats], PAD_SEGMENT)

    def depth(self, env: USVNavBatch, boats: np.ndarray, n_rays: int, range_m: float) -> np.ndarray:
        """``ring_depth`` of the known charts of ``boats``: (M, n_rays)."""
        boats = np.asarray(boats, dtype=int)
        return ring_depth(env, boats, n_rays, range_m, self.obstacles(env, boats))

    def known_world(self, env: USVNavBatch, i: int) -> World:
        w = env.worlds.worlds[i]
        circles = w.circles.reshape(-1, 3)
        return World(w.north_bounds_m, w.east_bounds_m, circles[np.flatnonzero(self._circle[i, :len(circles)])],
                     [w.polygons[k] for k in np.flatnonzero(self._polygon[i, :len(w.polygons)])], w.start_ne_m,
                     w.start_heading_rad, w.goal_ne_m, w.goal_radius_m)

    def goal_field(self, env: USVNavBatch, i: int) -> GoalDistanceField:
        """The goal field of boat ``i``'s known chart (recomputed when it grows)."""
        self._sync(env, np.array([i]))
        key = (self._circle[i].tobytes(), self._polygon[i].tobytes())
        cached = self._fields.get(i)
        if cached is None or cached[0] != key:
            cached = (key, goal_distance_field(self.known_world(env, i)))
            self._fields[i] = cached
        return cached[1]

    def _sync(self, env: USVNavBatch, boats: np.ndarray) -> None:
        """Follow the batch's padding as it grows, and start a lane afresh when its world was replaced."""
        worlds = env.worlds
        n_polygons = max(len(w.polygons) for w in worlds.worlds if w is not None)
        self._circle = _widen(self._circle, worlds.circles.shape[1], False)
        self._polygon = _widen(self._polygon, max(n_polygons, 1), False)  # one column at least, to index
        self._segment_polygon = _widen(self._segment_polygon, worlds.segments.shape[1], PADDING)
        for i in boats:
            world = worlds.worlds[i]
            if self._world_ids[i] != id(world):
                self._world_ids[i] = id(world)
                self.reset(np.array([i]))
                owner = np.concatenate([np.repeat(np.arange(len(world.polygons)), [len(p) for p in world.polygons]),
                                        np.full(len(world.bound_segments()), BOUND)])
                self._segment_polygon[i] = PADDING
                self._segment_polygon[i, :len(owner)] = owner


def ring_depth(env: USVNavBatch, boats: np.ndarray, n_rays: int, range_m: float,
               obstacles: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Proximity 1 − d/range (0 where nothing lies within ``range_m``) of ``obstacles`` (circles (M, K, 3),
    segments (M, S, 4)) along ``n_rays`` rays all round each boat, the first along its bow, then
    clockwise: (M, n_rays)."""
    eta = env.state.eta[boats]
    bearings = eta[:, 2:3] + np.arange(n_rays)[None, :] * (2.0 * np.pi / n_rays)
    ranges = cast_rays(eta[:, :2], bearings, *obstacles, range_m)
    return np.where(np.isfinite(ranges), 1.0 - ranges / range_m, 0.0).astype(np.float32)


def auxiliary_ring(env: USVNavBatch, chart: "SeenChart | None", boats: np.ndarray, n_rays: int, range_m: float,
                   true_chart: bool) -> np.ndarray:
    """The target of ``uanoa-train --aux-seen-rays`` for ``boats`` in their present state: the
    ``ring_depth`` of the whole true chart (``true_chart``), or of ``chart`` once it has taken in what
    their fans show now (M, n_rays)."""
    boats = np.asarray(boats, dtype=int)
    if true_chart:
        return ring_depth(env, boats, n_rays, range_m, (env.worlds.circles[boats], env.worlds.segments[boats]))
    chart.update(env, boats)
    return chart.depth(env, boats, n_rays, range_m)


def _widen(flags: np.ndarray, width: int, fill) -> np.ndarray:
    """``flags`` (n, w) with columns of ``fill`` added up to ``width``."""
    if flags.shape[1] >= width:
        return flags
    grown = np.full((flags.shape[0], width), fill, dtype=flags.dtype)
    grown[:, :flags.shape[1]] = flags
    return grown
