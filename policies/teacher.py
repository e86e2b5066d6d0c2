"""A privileged teacher for training: model-predictive control on the true chart and boat state.

The teacher sees what the boat never does (every obstacle, the true pose, the current), so it serves
only in training, to steer demonstration episodes or label the states visited (``uanoa-train
--teacher-drive-start``, ``--imitation-weight``); the shipped policy acts on its own sensors. At each
decision it sails copies of the boat through candidate rudder plans with the simulator's own dynamics
(``USVNavBatch.preview``): a first command held for ``first_hold_steps`` decisions, then a second held
for ``then_hold_steps``. It keeps the plans that touch nothing, scores them by the distance still to
sail round the obstacles from where they end (``sim.planning`` goal field, the training's geodesic
potential) and returns the first command of the best. Sampling plans through the true dynamics is
the sampling-based MPC of e.g. Williams et al. 2016 (MPPI), reduced here to a small fixed plan set.

``SeenChart`` takes the whole chart away: the teacher then plans on the obstacles the boat's fan has
shown so far (``scripts/teacher_ceiling.py --seen-only``, ``uanoa-train --teacher-seen-only``).
"""

from __future__ import annotations

import numpy as np

from sim.geometry import PAD_CIRCLE, PAD_SEGMENT, cast_rays, point_segment_distance_m, polygon_segments
from sim.planning import GoalDistanceField, goal_distance_field
from sim.vector_env import RUDDER_ACTIONS_DEG, USVNavBatch
from sim.world import World

TOUCH_COST_M = 1e6  # added to a plan that touches an obstacle: any collision-free plan is better
ARRIVAL_COST_M = -1e3  # a plan that reaches the goal beats any that does not; earlier is better


class MPCTeacher:
    """Rudder commands of a sampling MPC for every boat of a ``USVNavBatch``."""

    def __init__(self, first_hold_steps: int = 2, then_hold_steps: int = 6,
                 then_rudders_deg: tuple[float, ...] = (-30.0, 0.0, 30.0)) -> None:
        if first_hold_steps < 1 or then_hold_steps < 0:
            raise ValueError("first_hold_steps must be >= 1 and then_hold_steps >= 0")
        first = np.repeat(np.arange(len(RUDDER_ACTIONS_DEG)), len(then_rudders_deg))
        then = np.tile(np.deg2rad(then_rudders_deg), len(RUDDER_ACTIONS_DEG))
        self.first_action = first
        self.plans_rad = np.concatenate([np.repeat(np.deg2rad(RUDDER_ACTIONS_DEG[first])[:, None],
                                                   first_hold_steps, axis=1),
                                         np.repeat(then[:, None], then_hold_steps, axis=1)], axis=1)

    def actions(self, env: USVNavBatch, boats: np.ndarray | None = None,
                chart: "SeenChart | None" = None) -> np.ndarray:
        """The teacher's command index for boats ``boats`` (default all) in their present state; with
        ``chart``, planned on the obstacles their fans have shown so far instead of the whole chart."""
        boats = np.arange(env.n) if boats is None else np.asarray(boats, dtype=int)
        obstacles = None if chart is None else chart.obstacles(env, boats)
        end_ne_m, touched, arrival = env.preview(boats, self.plans_rad, obstacles)
        cost = np.empty(touched.shape)
        for j, i in enumerate(boats):
            field = chart.goal_field(env, i) if chart is not None else env.worlds.worlds[i].goal_field
            if field is None:
                field = env.worlds.worlds[i].goal_field = goal_distance_field(env.worlds.worlds[i])
            cost[j] = field.at(end_ne_m[j])
        horizon = self.plans_rad.shape[1]
        cost = np.where(arrival < horizon, ARRIVAL_COST_M + arrival, cost) + TOUCH_COST_M * touched
        return self.first_action[cost.argmin(axis=1)]


HIT_TOLERANCE_M = 0.05  # a laser return this close to an obstacle's edge came from that obstacle


class SeenChart:
    """The obstacles each boat's fan has touched since its episode began: the chart a planner on the
    boat could know (whole obstacles, once any sub-ray of the fan has returned from one; noise-free).
    Planning on it (``MPCTeacher.actions(..., chart=...)``) asks how much of the teacher's success
    rests on obstacles the boat has not yet seen. The chart's edges count as known."""

    def __init__(self, n: int) -> None:
        self.circles: list[set[int]] = [set() for _ in range(n)]
        self.polygons: list[set[int]] = [set() for _ in range(n)]
        self._fields: dict[int, tuple] = {}

    def reset(self, boats: np.ndarray) -> None:
        for i in np.atleast_1d(boats):
            self.circles[i], self.polygons[i] = set(), set()
            self._fields.pop(int(i), None)

    def update(self, env: USVNavBatch, boats: np.ndarray) -> None:
        """Add what the fans of ``boats`` show from their present poses."""
        boats = np.asarray(boats, dtype=int)
        eta = env.state.eta[boats]
        bearings = eta[:, 2:3] + env.sensors.sub_ray_offsets_rad[None, :]
        ranges = cast_rays(eta[:, :2], bearings, env.worlds.circles[boats], env.worlds.segments[boats],
                           env.max_range_m)
        for j, i in enumerate(boats):
            hit = np.isfinite(ranges[j])
            if not hit.any():
                continue
            points = eta[j, :2] + ranges[j, hit, None] * np.stack([np.cos(bearings[j, hit]), np.sin(bearings[j, hit])], 1)
            world = env.worlds.worlds[i]
            circles = world.circles.reshape(-1, 3)
            if len(circles):
                gap = np.abs(np.hypot(points[:, None, 0] - circles[None, :, 0], points[:, None, 1] - circles[None, :, 1])
                             - circles[None, :, 2])
                self.circles[i].update(np.flatnonzero((gap < HIT_TOLERANCE_M).any(axis=0)).tolist())
            for k, poly in enumerate(world.polygons):
                if k not in self.polygons[i]:
                    if (point_segment_distance_m(points, polygon_segments(poly)) < HIT_TOLERANCE_M).any():
                        self.polygons[i].add(k)

    def known_world(self, env: USVNavBatch, i: int) -> World:
        w = env.worlds.worlds[i]
        return World(w.north_bounds_m, w.east_bounds_m, w.circles.reshape(-1, 3)[sorted(self.circles[i])],
                     [w.polygons[k] for k in sorted(self.polygons[i])], w.start_ne_m, w.start_heading_rad,
                     w.goal_ne_m, w.goal_radius_m)

    def obstacles(self, env: USVNavBatch, boats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Circles (M, K, 3) and segments (M, S, 4) of the known charts, padded as ``WorldBatch``."""
        circles = np.tile(PAD_CIRCLE, (len(boats),) + env.worlds.circles.shape[1:2] + (1,))
        segments = np.tile(PAD_SEGMENT, (len(boats),) + env.worlds.segments.shape[1:2] + (1,))
        for j, i in enumerate(boats):
            known = self.known_world(env, int(i))
            circles[j, :len(known.circles)] = known.circles
            segs = known.segments()
            segments[j, :len(segs)] = segs
        return circles, segments

    def goal_field(self, env: USVNavBatch, i: int) -> GoalDistanceField:
        """The goal field of boat ``i``'s known chart (recomputed when it grows)."""
        key = (frozenset(self.circles[i]), frozenset(self.polygons[i]))
        cached = self._fields.get(i)
        if cached is None or cached[0] != key:
            cached = (key, goal_distance_field(self.known_world(env, i)))
            self._fields[i] = cached
        return cached[1]
