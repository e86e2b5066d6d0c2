"""The gymnasium environment ``uanoa/USVNav-v0``: one boat, a thin view of ``USVNavBatch``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sim.memory import MemoryConfig
from sim.scenario import Scenario
from sim.vector_env import DECISION_PERIOD_S, RUDDER_ACTIONS_DEG, RewardWeights, USVNavBatch


class USVNavEnv(gym.Env):
    """Navigate a boat from start to goal among obstacles with 13 rudder commands (Yan et al. 2021).

    The boat sails at the fixed cruise throttle (5 m/s in calm water); each step holds one rudder
    command for ``DECISION_PERIOD_S`` = 0.5 s (``decision_periods`` times that with action repeat; the
    step limit still counts 0.5 s periods).

    | space       | type                         | content                                           |
    |-------------|------------------------------|---------------------------------------------------|
    | action      | ``Discrete(13)``             | rudder command −30°, −25°, …, +30° (+ = starboard) |
    | observation | ``Box(16,)`` float32         | ``sim.observation`` v3: 13 ray proximities in     |
    |             |                              | [0, 1] (1 − range/30 m, 0 = nothing seen), then   |
    |             |                              | distance to goal / 200 m (≤ 1), sin and cos of    |
    |             |                              | the goal bearing relative to the heading          |
    |             | ``Box(16 + S,)`` with        | then S sectors of remembered returns round the    |
    |             | ``memory`` (``sim.memory``)  | boat, each in [0, 1]                              |
    |             | + 3 with ``memory.route``    | then the route hint (``sim.route``): sin and cos  |
    |             |                              | of its bearing relative to the heading in [−1, 1],|
    |             |                              | its detour in [0, 1]                              |

    Reward (paper §4.1, weights in ``RewardWeights``): −2 on collision, +2 at the goal, else −0.01 per
    step plus +0.1 when the distance to the goal shrank and −0.1 when it grew. ``terminated`` at the goal
    or on hull contact (both checked after every 0.1 s physics step), ``truncated`` at the scenario's
    step limit. ``info`` holds ``position_ne_m``,
    ``heading_rad``, ``speed_mps``, ``distance_to_goal_m``, ``rudder_deg``, ``ranges_m``, ``outcome``
    (``"success"``, ``"collision"``, ``"timeout"`` or None) and the episode's running statistics.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / DECISION_PERIOD_S)}

    def __init__(self, scenario: str | Scenario = "primary", reward: RewardWeights = RewardWeights(),
                 with_shortest_path: bool = False, render_mode: str | None = None,
                 memory: MemoryConfig = MemoryConfig(), decision_periods: int = 1) -> None:
        self.core = USVNavBatch(scenario, 1, reward=reward, autoreset=False, with_shortest_path=with_shortest_path,
                                memory=memory, decision_periods=decision_periods)
        n = self.core.obs_size
        low = np.concatenate([np.zeros(self.core.n_rays), [0.0, -1.0, -1.0], np.zeros(memory.sectors),
                              [-1.0, -1.0, 0.0] if memory.route else []]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low=low, high=np.ones(n, dtype=np.float32), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(len(RUDDER_ACTIONS_DEG))
        self.render_mode = render_mode
        self.trajectory: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.core.generators[0] = self.np_random
        self.core.noise.generators[0] = self.np_random
        if seed is not None:
            self.core.noise.invalidate(0)
        self.core.reset_boat(0)
        self.trajectory = [self.core.state.eta[0].copy()]
        return self.core.obs[0].copy(), self._row(self.core._info())

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.core.step(np.array([int(action)]))
        self.trajectory.append(self.core.state.eta[0].copy())
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._row(info)

    @property
    def world(self):
        return self.core.worlds.worlds[0]

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from sim.render import render_rgb
        return render_rgb(self.world, np.array(self.trajectory), self.core.ranges_m[0], self.core.ray_offsets_rad)


    def _row(self, info: dict) -> dict:
        """Row 0 of a batched info dict as plain values (no shortest path unless it was computed)."""
        out = {}
        for k, v in info.items():
            if k == "shortest_path_m" and not self.core.with_shortest_path:
                continue
            if isinstance(v, np.ndarray):
                v = v[0]
                out[k] = v.copy() if isinstance(v, np.ndarray) else (v.item() if hasattr(v, "item") else v)
        return out
