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

``policies.seen_chart.SeenChart`` takes the whole chart away: the teacher then plans on the obstacles the boat's fan has
shown so far (``scripts/teacher_ceiling.py --seen-only``, ``uanoa-train --teacher-seen-only``).
"""

from __future__ import annotations

import numpy as np

from policies.seen_chart import SeenChart
from sim.planning import goal_distance_field
from sim.vector_env import RUDDER_ACTIONS_DEG, USVNavBatch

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
                chart: SeenChart | None = None) -> np.ndarray:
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
