"""N boats stepped together in numpy: the engine of training, evaluation and the gymnasium env.

``USVNavBatch`` holds N independent episodes of one scenario. Boat i draws its maps and noise from its
own generator, so a batch gives the same episodes as N ``USVNavEnv`` with the same seeds (a test holds
this). Finished boats restart at once when ``autoreset`` is on; the finished episode's last
observation and statistics are then returned in ``info["final_observation"]`` and ``info["final"]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from gymnasium.utils import seeding

from sim.boat import CRUISE_SPEED_MPS, PHYSICS_DT_S, BoatParams, BoatState, coefficients, physics_substep, \
    speed_over_ground_mps
from sim.geometry import hull_touches
from sim.noise import NoiseStreams, gauss_markov_step
from sim.memory import MemoryConfig
from sim.observation import ObservationEncoder
from sim.planning import goal_distance_field
from sim.sensors import gnss_compass, laser_ranges
from sim.scenario import Scenario, draw_value as _draw, generate_world, load_scenario
from sim.world import World, WorldBatch

DECISION_PERIOD_S = 0.5
"""Time between two policy decisions (s), in training, evaluation, SITL and on the boat."""
SUBSTEPS = int(round(DECISION_PERIOD_S / PHYSICS_DT_S))
RUDDER_ACTIONS_DEG = np.arange(-30.0, 30.0 + 1e-9, 5.0)
"""The 13 discrete rudder commands (deg, positive = starboard), Yan et al. 2021 §3.3.1."""

OUTCOMES = ("success", "collision", "timeout")


@dataclass(frozen=True)
class RewardWeights:
    """Reward terms of Yan et al. 2021 (§4.1). The paper gives no goal value: ours is configurable.

    ``progress_per_m`` adds a potential-based term (Ng et al. 1999) proportional to the metres gained
    on the goal: in straight-line distance, or with ``geodesic`` in the distance still to sail round
    the obstacles (``sim.planning.goal_distance_field``; known to the trainer only, never observed),
    or with ``route`` in the length of the route hint's way round what the boat's fan has shown
    (``sim.route``; needs the hint in the observation, and grows when the fan shows a new obstacle).
    ``near`` (≤ 0) is charged in full at contact range and linearly less up to ``near_range_m``, on the
    nearest laser return after the step. Both are 0 in the paper's reward (see ``REWARD_PRESETS``).
    """

    collision: float = -2.0
    closer: float = 0.1
    farther: float = -0.1
    step: float = -0.01
    goal: float = 2.0
    progress_per_m: float = 0.0
    near: float = 0.0
    near_range_m: float = 10.0
    geodesic: bool = False
    route: bool = False


REWARD_PRESETS = {
    "paper": RewardWeights(),
    # The paper's terminal and step terms with the sign-of-progress term replaced by progress in metres
    # (0.04 per m: ±0.1 for one cruise decision of 2.5 m). The sign form pays a slow, winding approach
    # as much per step as a direct one, so it pays more in total; the potential form does not.
    "potential": RewardWeights(closer=0.0, farther=0.0, progress_per_m=0.04),
    # The paper's reward plus a cost for sailing close to anything: up to −0.1 per decision (as much as
    # sailing away from the goal) when the nearest return is under 10 m, the room the boat needs to
    # turn away (its tactical diameter is 11.5 m). A collision still costs −2.
    "clearance": RewardWeights(near=-0.1, near_range_m=10.0),
    # The potential form of the progress term with the same cost for sailing close.
    "potential_clearance": RewardWeights(closer=0.0, farther=0.0, progress_per_m=0.04,
                                         near=-0.1, near_range_m=10.0),
    # The same with progress measured along the shortest way round the obstacles, so that sailing into
    # a U trap or at a breakwater beside its gap is not paid as progress.
    "geodesic_clearance": RewardWeights(closer=0.0, farther=0.0, progress_per_m=0.04,
                                        near=-0.1, near_range_m=10.0, geodesic=True),
    # The same with progress along the way round what the fan has shown (the route hint's), which the
    # boat itself knows: a trap it has seen stops paying as progress once the hint leads out of it.
    "route_clearance": RewardWeights(closer=0.0, farther=0.0, progress_per_m=0.04,
                                     near=-0.1, near_range_m=10.0, route=True),
}


@njit(cache=True)
def _sail(eta, nu, rudder, command, force, current, tau_env, k, dt, substeps, hx, hy, circles, segments,
          goal, radius, sailed, closest, collided, reached, dist):  # pragma: no cover - compiled
    """One decision period for every boat: up to ``substeps`` physics steps of ``dt`` s, a boat stopping
    at its first hull contact or on entering its goal circle; adds to ``sailed`` (m), lowers ``closest``
    (m) and sets ``collided``, ``reached`` and the final goal distance ``dist`` (m) in place."""
    for i in range(eta.shape[0]):
        for _ in range(substeps):
            n0, e0 = eta[i, 0], eta[i, 1]
            physics_substep(i, eta, nu, rudder, command, force, current, tau_env, k, dt)
            sailed[i] += math.hypot(eta[i, 0] - n0, eta[i, 1] - e0)
            dist[i] = math.hypot(goal[i, 0] - eta[i, 0], goal[i, 1] - eta[i, 1])
            closest[i] = min(closest[i], dist[i])
            if hull_touches(i, eta, hx, hy, circles, segments):
                collided[i] = True
                break
            if dist[i] <= radius[i]:
                reached[i] = True
                break


def seed_generator(seed: int | None) -> np.random.Generator:
    """The generator a gymnasium env gets from ``reset(seed=seed)``."""
    return seeding.np_random(seed)[0]


class USVNavBatch:
    """N boats of one scenario. Arrays are (N, ...) throughout.

    With ``autoreset`` a boat whose episode ends starts the next one in the same step. Without it, a
    boat that has ended stays as it ended until ``reset_boat``: later steps neither sail nor sense it
    (its observation, position and episode statistics stay those of its last step; its reward is 0, its
    outcome None, terminated and truncated False), and
    the boats still sailing get the same draws as if it had sailed on, so evaluating many boats costs
    only what they sail."""

    def __init__(self, scenario: str | Scenario, num_boats: int = 1, seeds: list[int] | None = None,
                 reward: RewardWeights = RewardWeights(), autoreset: bool = True,
                 with_shortest_path: bool = False, params: BoatParams = BoatParams(),
                 world_cache: dict | None = None, memory: MemoryConfig = MemoryConfig(),
                 noise_salt: int | None = None, decision_periods: int = 1) -> None:
        self.scenario = load_scenario(scenario)
        if int(decision_periods) != decision_periods or decision_periods < 1:
            raise ValueError(f"decision_periods must be a whole number ≥ 1, got {decision_periods!r}")
        # Each step holds the command for this many decision periods (action repeat, Mnih et al. 2015);
        # ``steps`` and the step limit still count periods, so episodes last as long in seconds.
        self.decision_periods = int(decision_periods)
        # With a salt, a seeded episode keeps its map, current mean and wave strengths, and draws everything
        # after them (sensor noise, current variation, waves) from a generator of (seed, salt) instead.
        self.noise_salt = noise_salt
        self.n = num_boats
        self.reward_weights = reward
        self.autoreset = autoreset
        self.with_shortest_path = with_shortest_path
        self.world_cache = world_cache  # (scenario source, seed) -> (world, generator state after drawing it)
        self.params = params
        self.sensors = self.scenario.sensors
        self.n_rays = self.sensors.laser_rays
        self.ray_offsets_rad = self.sensors.ray_offsets_rad
        self.max_range_m = float(self.sensors.laser_range_m)
        if reward.route and not memory.route:
            raise ValueError("a reward on the route hint's progress needs the hint: memory=MemoryConfig(route=True) "
                             "(uanoa-train --route-hint)")
        self.encoder = ObservationEncoder(num_boats, memory, self.ray_offsets_rad, self.max_range_m)
        self.obs_size = self.encoder.size
        self.cruise_throttle = params.throttle_for_speed(CRUISE_SPEED_MPS)
        seeds = list(seeds) if seeds is not None else [None] * num_boats
        self.generators = [seed_generator(s) for s in seeds]
        self.noise = NoiseStreams(self.generators, width=self.n_rays + 8)
        self.worlds = WorldBatch(num_boats)
        self.state = BoatState.zeros(num_boats)
        self.rudder_cmd_rad = np.zeros(num_boats)
        self.current_mean = np.zeros((num_boats, 2))
        self.current_var = np.zeros((num_boats, 2))
        self.tau_env = np.zeros((num_boats, 3))
        self.tau_env_std = np.zeros((num_boats, 3))
        self.steps = np.zeros(num_boats, dtype=int)
        self.prev_dist = np.zeros(num_boats)
        self.prev_potential_m = np.zeros(num_boats)  # distance the progress reward is measured on
        self.sailed_m = np.zeros(num_boats)
        self.closest_m = np.zeros(num_boats)
        self.switches = np.zeros(num_boats, dtype=int)
        self.last_action = np.full(num_boats, -1)
        self.obs = np.zeros((num_boats, self.obs_size), dtype=np.float32)
        self.all_boats = np.arange(num_boats)
        self.ranges_m = np.full((num_boats, self.n_rays), np.inf)
        self.ended = np.zeros(num_boats, dtype=bool)  # without autoreset: episode over, boat left as it ended

    # ----------------------------------------------------------------------------------------- reset
    def reset(self, seeds: list[int] | None = None) -> tuple[np.ndarray, dict]:
        for i in range(self.n):
            self.reset_boat(i, None if seeds is None else seeds[i])
        return self.obs.copy(), self._info()

    def reset_boat(self, i: int, seed: int | None = None) -> None:
        """Start a new episode for boat ``i`` (reseeding its generator if ``seed`` is given)."""
        if seed is not None:
            self.generators[i] = seed_generator(seed)
            self.noise.generators[i] = self.generators[i]
            self.noise.invalidate(i)
        g = self.generators[i]
        key = (self.scenario.source, seed)
        if seed is not None and self.world_cache is not None and key in self.world_cache:
            world, g.bit_generator.state = self.world_cache[key]
        else:
            world = generate_world(self.scenario, g, self.with_shortest_path, self.params)
            if seed is not None and self.world_cache is not None:
                self.world_cache[key] = (world, g.bit_generator.state)
        self.set_world(i, world)
        cur = self.scenario["current"]
        speed, direction = _draw(g, cur["speed_mps"]), np.deg2rad(_draw(g, cur["direction_deg"]))
        self.current_mean[i] = speed * np.array([np.cos(direction), np.sin(direction)])
        self.current_var[i] = 0.0
        self.tau_env[i] = 0.0
        dist = self.scenario["disturbance"]
        self.tau_env_std[i] = [_draw(g, dist[k]) for k in ("surge_std_n", "sway_std_n", "yaw_std_nm")]
        if seed is not None and self.noise_salt is not None:
            self.generators[i] = self.noise.generators[i] = np.random.default_rng([seed, self.noise_salt])
            self.noise.invalidate(i)
        idx = np.array([i])
        self.encoder.reset(idx)
        self.obs[i] = self._observe(idx, *self.noise.take(idx))[0]
        if self.reward_weights.route:
            self.prev_potential_m[i] = self.encoder.route.length_m[i]

    def set_world(self, i: int, world: World) -> None:
        """Place boat ``i`` at the start of ``world`` at cruise speed, rudder amidships."""
        self.worlds.set(i, world)
        self.state.eta[i] = [world.start_ne_m[0], world.start_ne_m[1], world.start_heading_rad]
        self.state.nu[i] = [CRUISE_SPEED_MPS, 0.0, 0.0]
        self.state.rudder_rad[i] = 0.0
        self.rudder_cmd_rad[i] = 0.0
        self.steps[i] = 0
        self.ended[i] = False
        self.prev_dist[i] = world.start_goal_distance_m
        if self.reward_weights.geodesic and world.goal_field is None:
            world.goal_field = goal_distance_field(world)
        self.prev_potential_m[i] = self._potential_m(np.array([i]))[0] if self.reward_weights.geodesic \
            else self.prev_dist[i]
        self.closest_m[i] = self.prev_dist[i]
        self.sailed_m[i] = 0.0
        self.switches[i] = 0
        self.last_action[i] = -1

    # ------------------------------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions, dtype=int).reshape(self.n)
        if ((actions < 0) | (actions >= len(RUDDER_ACTIONS_DEG))).any():
            raise ValueError(f"actions must be integers in [0, {len(RUDDER_ACTIONS_DEG) - 1}], got {actions}")
        self.switches += ~self.ended & (self.last_action >= 0) & (actions != self.last_action)
        self.last_action = actions.copy()
        self.rudder_cmd_rad = np.deg2rad(RUDDER_ACTIONS_DEG[actions])
        collided, reached = np.zeros(self.n, dtype=bool), np.zeros(self.n, dtype=bool)
        dist = self.prev_dist.copy()
        for _ in range(self.decision_periods):
            normal, uniform = self.noise.take(self.all_boats)  # every boat's draws, so streams stay aligned
            self._advance_environment(normal[:, self.n_rays + 3:])
            sailing = np.flatnonzero(~(collided | reached | self.ended) & (self.steps < self.scenario.step_limit))
            c, r, d = self._sail_decision_period(sailing)
            collided[sailing], reached[sailing], dist[sailing] = c, r, d
            self.steps[sailing] += 1
        w, k = self.reward_weights, self.decision_periods
        if self.ended.any():
            live = np.flatnonzero(~self.ended)
            if len(live):
                self.obs[live] = self._observe(live, normal[live], uniform[live])
        else:
            self.obs = self._observe(self.all_boats, normal, uniform)
        potential = self._potential_m(self.all_boats) if w.geodesic \
            else self.encoder.route.length_m.copy() if w.route else dist
        reward = (k * w.step + np.where(dist < self.prev_dist, w.closer, w.farther)
                  + w.progress_per_m * (self.prev_potential_m - potential))
        reward = np.where(collided, w.collision, np.where(reached, w.goal, np.where(self.ended, 0.0, reward)))
        self.prev_dist, self.prev_potential_m = dist, potential
        terminated = collided | reached
        truncated = (self.steps >= self.scenario.step_limit) & ~terminated & ~self.ended
        outcome = np.full(self.n, None, dtype=object)
        outcome[reached], outcome[collided], outcome[truncated] = "success", "collision", "timeout"
        if w.near:
            nearest_m = np.min(self.ranges_m, axis=1)  # inf when nothing is seen
            closeness = np.clip(1.0 - nearest_m / w.near_range_m, 0.0, 1.0)
            reward = np.where(terminated | self.ended, reward, reward + k * w.near * closeness)
        info = self._info()
        info["outcome"] = outcome
        done = terminated | truncated
        if not self.autoreset:
            self.ended |= done
        if self.autoreset and done.any():
            info["final_observation"] = self.obs.copy()
            info["final"] = {k: info[k].copy() for k in ("distance_sailed_m", "closest_distance_to_goal_m",
                                                          "rudder_switches", "steps", "shortest_path_m",
                                                          "start_goal_distance_m")}
            info["final"]["outcome"] = outcome
            for i in np.flatnonzero(done):
                self.reset_boat(int(i))
            info.update({k: v for k, v in self._info().items() if k not in info["final"]})
        return self.obs.copy(), reward.astype(np.float32), terminated, truncated, info

    def _sail_decision_period(self, boats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integrate one decision period for ``boats`` (indices), checking hull contact and the goal after
        every physics step (as the MAVLink simulator does), so a contact in mid-period is not missed; a
        boat stops at the physics step where it touched or arrived. Returns collided, reached and the goal
        distance (m) of those boats."""
        w, s = self.worlds, self.state
        if len(boats) == self.n:
            return self._sail_arrays(s.eta, s.nu, s.rudder_rad, self.rudder_cmd_rad, self.current_mean + self.current_var,
                                     self.tau_env, w.circles, w.segments, w.goal_ne_m, w.goal_radius_m, self.sailed_m,
                                     self.closest_m)
        eta, nu, rudder = s.eta[boats], s.nu[boats], s.rudder_rad[boats]
        sailed, closest = self.sailed_m[boats], self.closest_m[boats]
        out = self._sail_arrays(eta, nu, rudder, self.rudder_cmd_rad[boats],
                                (self.current_mean + self.current_var)[boats], self.tau_env[boats], w.circles[boats],
                                w.segments[boats], w.goal_ne_m[boats], w.goal_radius_m[boats], sailed, closest)
        s.eta[boats], s.nu[boats], s.rudder_rad[boats] = eta, nu, rudder
        self.sailed_m[boats], self.closest_m[boats] = sailed, closest
        return out

    def _sail_arrays(self, eta: np.ndarray, nu: np.ndarray, rudder_rad: np.ndarray, command_rad: np.ndarray,
                     current: np.ndarray, tau_env: np.ndarray, circles: np.ndarray, segments: np.ndarray,
                     goal_ne_m: np.ndarray, goal_radius_m: np.ndarray, sailed_m: np.ndarray,
                     closest_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One decision period at cruise throttle for the boats of these arrays (the batch's own or
        copies); ``eta``, ``nu``, ``rudder_rad``, ``sailed_m`` and ``closest_m`` change in place.
        Returns collided, reached and the goal distance (m)."""
        n, p = len(eta), self.params
        collided, reached = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)
        dist = np.empty(n)
        force = np.full(n, p.surge_force_n(np.array(self.cruise_throttle)))
        _sail(eta, nu, rudder_rad, np.ascontiguousarray(command_rad), force, np.ascontiguousarray(current),
              np.ascontiguousarray(tau_env), coefficients(p), PHYSICS_DT_S, SUBSTEPS, 0.5 * p.length_m,
              0.5 * p.beam_m, circles, segments, goal_ne_m, np.ascontiguousarray(goal_radius_m, dtype=np.float64),
              sailed_m, closest_m, collided, reached, dist)
        return collided, reached, dist

    def preview(self, boats: np.ndarray, plans_rad: np.ndarray,
                obstacles: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sail copies of boats ``boats`` (M,) through rudder-command plans ``plans_rad`` (P, H) (one
        command per decision period, rad) under their present current and wave forces, leaving the
        batch as it is: the look-ahead of a model-predictive planner. ``obstacles``: circles (M, K, 3)
        and segments (M, S, 4) to plan against instead of the boats' charts (what a planner knows).

        Returns the end positions (M, P, 2) m, whether each copy touched an obstacle (M, P), and the
        decision period in which it entered its goal circle (M, P; H where it did not).
        """
        boats = np.asarray(boats, dtype=int)
        m, (n_plans, horizon) = len(boats), plans_rad.shape
        copies = m * n_plans

        def rep(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(np.repeat(a[boats], n_plans, axis=0))

        eta, nu, rudder = rep(self.state.eta), rep(self.state.nu), rep(self.state.rudder_rad)
        current, tau_env = rep(self.current_mean + self.current_var), rep(self.tau_env)
        w = self.worlds
        goal, radius = rep(w.goal_ne_m), rep(w.goal_radius_m)
        if obstacles is None:
            circles, segments = rep(w.circles), rep(w.segments)
        else:
            circles, segments = (np.ascontiguousarray(np.repeat(a, n_plans, axis=0)) for a in obstacles)
        sailed, closest = np.zeros(copies), np.full(copies, np.inf)
        touched, arrived = np.zeros(copies, dtype=bool), np.zeros(copies, dtype=bool)
        arrival = np.full(copies, horizon)
        for h in range(horizon):
            collided, reached, _ = self._sail_arrays(eta, nu, rudder, np.tile(plans_rad[:, h], m), current, tau_env,
                                                     circles, segments, goal, radius, sailed, closest)
            touched |= collided & ~arrived
            arrival[reached & ~arrived & ~touched] = h
            arrived |= reached & ~touched
        return eta[:, :2].reshape(m, n_plans, 2), touched.reshape(m, n_plans), arrival.reshape(m, n_plans)

    def _potential_m(self, idx: np.ndarray) -> np.ndarray:
        """Distance still to sail round the obstacles (m) for boats ``idx``, from their goal fields."""
        eta = self.state.eta
        return np.array([self.worlds.worlds[i].goal_field.at(eta[i:i + 1, :2])[0] for i in idx])

    def _advance_environment(self, white: np.ndarray) -> None:
        """Current variation and wave/gust forces (Gauss-Markov), held over one decision period.

        ``white`` (N, 5): standard normals, two for the current and three for τ_env.
        """
        cur, dist = self.scenario["current"], self.scenario["disturbance"]
        if cur["variation_std_mps"] > 0:
            self.current_var = gauss_markov_step(self.current_var, cur["variation_std_mps"],
                                                 cur["time_constant_s"], DECISION_PERIOD_S, white[:, 0:2])
        if self.tau_env_std.any():
            self.tau_env = gauss_markov_step(self.tau_env, self.tau_env_std, dist["time_constant_s"],
                                             DECISION_PERIOD_S, white[:, 2:5])

    def _observe(self, idx: np.ndarray, normal: np.ndarray, uniform: np.ndarray) -> np.ndarray:
        """Sense (laser, GNSS, compass, with the scenario's noise) and encode, for boats ``idx``.

        ``normal``/``uniform`` (len(idx), width): this step's draws of those boats.
        """
        eta = self.state.eta[idx]
        ranges = laser_ranges(self.sensors, eta, self.worlds.circles[idx], self.worlds.segments[idx], normal, uniform)
        self.ranges_m[idx] = ranges
        pos, heading = gnss_compass(self.sensors, eta, normal[:, self.n_rays:self.n_rays + 3])
        return self.encoder.encode(idx, ranges, pos, heading, self.worlds.goal_ne_m[idx])

    def _info(self) -> dict:
        dist = np.hypot(self.worlds.goal_ne_m[:, 0] - self.state.eta[:, 0],
                        self.worlds.goal_ne_m[:, 1] - self.state.eta[:, 1])
        return {
            "position_ne_m": self.state.eta[:, :2].copy(),
            "heading_rad": self.state.eta[:, 2].copy(),
            "speed_mps": speed_over_ground_mps(self.state),
            "distance_to_goal_m": dist,
            "rudder_deg": np.rad2deg(self.state.rudder_rad),
            "ranges_m": self.ranges_m.copy(),
            "distance_sailed_m": self.sailed_m.copy(),
            "closest_distance_to_goal_m": self.closest_m.copy(),
            "rudder_switches": self.switches.copy(),
            "steps": self.steps.copy(),
            "shortest_path_m": self.worlds.shortest_path_m.copy(),
            "start_goal_distance_m": self.worlds.start_goal_distance_m.copy(),
            "outcome": np.full(self.n, None, dtype=object),
        }
