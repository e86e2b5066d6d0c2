"""The boat in its world: one scenario map, the 3-DOF dynamics, environment and sensors.

The map of episode k is ``generate_world(scenario, seed_generator(seed + k))``, the map that
``USVNavEnv.reset(seed=seed + k)`` gives. After the map, the same generator draws the current and the
disturbance strengths in the order of ``USVNavBatch.reset_boat``, so those match too; it then drives
the environment processes and the sensor noise (at the simulator's own rates, not the env's).

The boat lies moored at the start pose (state held, nothing integrates) until ``release()`` (the first
arming); then ``step`` integrates ``sim.boat.step_boats`` at ``PHYSICS_DT_S``. Current variation and
wave/gust forces are first-order Gauss-Markov processes advanced once per decision period and held in
between, as in ``sim.vector_env``.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from sim.boat import PHYSICS_DT_S, BoatParams, BoatState, step_boats
from sim.geometry import hull_collides
from sim.noise import gauss_markov_step
from sim.planning import shortest_path_m
from sim.scenario import Scenario, draw_value, generate_world, hull_clearance_m
from sim.sensors import gnss_compass, laser_ranges
from sim.vector_env import DECISION_PERIOD_S, seed_generator
from sim.world import World

log = logging.getLogger(__name__)
DECISION_STEPS = int(round(DECISION_PERIOD_S / PHYSICS_DT_S))


def compile_kernels(params: BoatParams) -> None:
    """Run the compiled physics and contact kernels once on a scratch boat, so that numba compiles (or loads
    from its cache) now, not at the first moving step. Where no earlier run had compiled them, that step took
    about 0.4 s of wall time after the first arming (4 s of vehicle time at SIM_SPEEDUP 10), every stream
    stopped meanwhile, and the companion failsafed on a stale position."""
    scratch = BoatState.zeros(1)
    step_boats(scratch, np.zeros(1), np.zeros(1), np.zeros((1, 2)), np.zeros((1, 3)), params)
    hull_collides(scratch.eta, params.length_m, params.beam_m, np.zeros((1, 0, 3)), np.zeros((1, 0, 4)))


class Plant:
    """One boat on one map. Positions are local north/east metres, headings rad clockwise from north."""

    def __init__(self, scenario: Scenario, seed: int, episode: int = 0, params: BoatParams = BoatParams()) -> None:
        self.scenario = scenario
        self.base_seed = int(seed)
        self.params = params
        self.sensors = scenario.sensors
        self.clearance_m = hull_clearance_m(params)
        compile_kernels(params)
        self.new_episode(episode)

    # ------------------------------------------------------------------------------------ episodes
    @property
    def seed(self) -> int:
        return self.base_seed + self.episode

    def new_episode(self, episode: int) -> None:
        """Draw the map of episode ``episode`` and moor the boat at its start."""
        self.episode = int(episode)
        g = seed_generator(self.seed)
        self.rng = g
        self.world: World = generate_world(self.scenario, g, with_shortest_path=False, params=self.params)
        cur = self.scenario["current"]
        speed, direction = draw_value(g, cur["speed_mps"]), np.deg2rad(draw_value(g, cur["direction_deg"]))
        self.current_mean = speed * np.array([[np.cos(direction), np.sin(direction)]])
        dist = self.scenario["disturbance"]
        self.tau_env_std = np.array([[draw_value(g, dist[k]) for k in ("surge_std_n", "sway_std_n", "yaw_std_nm")]])
        self.current_var = np.zeros((1, 2))
        self.tau_env = np.zeros((1, 3))
        self.circles = self.world.circles.reshape(1, -1, 3) if len(self.world.circles) else np.zeros((1, 0, 3))
        self.segments = self.world.segments()[None]
        self.state = BoatState.zeros(1)
        self.state.eta[0] = [self.world.start_ne_m[0], self.world.start_ne_m[1], self.world.start_heading_rad]
        self.moored = True
        self.physics_steps = 0
        self.collided = False
        self._shortest: dict[str, float] = {}
        self._shortest_thread = threading.Thread(target=self._compute_shortest, args=(self.world, self._shortest),
                                                 name="shortest-path", daemon=True)
        self._shortest_thread.start()
        self.ranges_m = np.full(self.sensors.laser_rays, np.inf)
        self.gnss_ne_m = self.world.start_ne_m.astype(float).copy()
        self.compass_rad = float(self.world.start_heading_rad)
        self.measure_gnss(noise=False)
        self.measure_laser(noise=False)
        log.info("episode %d: scenario %s seed %d, start (%.1f, %.1f) heading %.0f deg, goal (%.1f, %.1f) r %.1f m, "
                 "%d circles, %d polygons", self.episode, self.scenario.name, self.seed, *self.world.start_ne_m,
                 np.rad2deg(self.world.start_heading_rad), *self.world.goal_ne_m, self.world.goal_radius_m,
                 len(self.world.circles), len(self.world.polygons))

    def _compute_shortest(self, world: World, out: dict) -> None:
        try:
            out["m"] = shortest_path_m(world, self.clearance_m)
        except Exception:  # pragma: no cover - reported as NaN in the result
            log.exception("shortest path computation failed")
            out["m"] = float("nan")

    def shortest_path_m(self, wait_s: float = 30.0) -> float:
        """Hull-clearance shortest path start → goal (m); computed in the background at episode start."""
        self._shortest_thread.join(wait_s)
        return float(self._shortest.get("m", float("nan")))

    def release(self, start_speed_mps: float = 0.0) -> None:
        """Cast off: physics runs from now on, with surge speed ``start_speed_mps``."""
        if self.moored:
            self.moored = False
            self.state.nu[0] = [start_speed_mps, 0.0, 0.0]

    # ---------------------------------------------------------------------------------- dynamics
    def step(self, rudder_cmd_rad: float, throttle_frac: float, environment: bool = True) -> None:
        """Advance one PHYSICS_DT_S with the commands held (does nothing while moored)."""
        if self.moored:
            return
        if self.physics_steps % DECISION_STEPS == 0 and environment:
            self._advance_environment()
        if environment:
            current, tau = self.current_mean + self.current_var, self.tau_env
        else:
            current, tau = np.zeros((1, 2)), np.zeros((1, 3))
        step_boats(self.state, np.array([rudder_cmd_rad]), np.array([throttle_frac]), current, tau, self.params)
        self.physics_steps += 1
        if hull_collides(self.state.eta, self.params.length_m, self.params.beam_m, self.circles, self.segments)[0]:
            self.collided = True

    def _advance_environment(self) -> None:
        cur, dist = self.scenario["current"], self.scenario["disturbance"]
        if cur["variation_std_mps"] > 0:
            self.current_var = gauss_markov_step(self.current_var, cur["variation_std_mps"], cur["time_constant_s"],
                                                 DECISION_PERIOD_S, self.rng.standard_normal((1, 2)))
        if self.tau_env_std.any():
            self.tau_env = gauss_markov_step(self.tau_env, self.tau_env_std, dist["time_constant_s"],
                                             DECISION_PERIOD_S, self.rng.standard_normal((1, 3)))

    # ----------------------------------------------------------------------------------- sensors
    def measure_gnss(self, noise: bool = True) -> None:
        """A new GNSS fix and compass reading (scenario noise when ``noise``)."""
        normal = self.rng.standard_normal((1, 3)) if noise else None
        pos, heading = gnss_compass(self.sensors, self.state.eta, normal)
        self.gnss_ne_m = pos[0]
        self.compass_rad = float((heading[0] + np.pi) % (2 * np.pi) - np.pi)

    def measure_laser(self, noise: bool = True) -> None:
        """A new sweep of the laser fan (ranges in m, inf = no return)."""
        r = self.sensors.laser_rays
        normal = self.rng.standard_normal((1, r)) if noise else None
        uniform = self.rng.random((1, r)) if noise else None
        self.ranges_m = laser_ranges(self.sensors, self.state.eta, self.circles, self.segments, normal, uniform)[0]

    # ------------------------------------------------------------------------------------- views
    @property
    def position_ne_m(self) -> np.ndarray:
        return self.state.eta[0, :2]

    @property
    def heading_rad(self) -> float:
        return float(self.state.eta[0, 2])

    @property
    def velocity_ne_mps(self) -> np.ndarray:
        """Velocity over ground in the NED frame (m/s)."""
        u, v = self.state.nu[0, 0], self.state.nu[0, 1]
        c, s = np.cos(self.heading_rad), np.sin(self.heading_rad)
        return np.array([c * u - s * v, s * u + c * v])

    @property
    def distance_to_goal_m(self) -> float:
        return float(np.linalg.norm(self.world.goal_ne_m - self.position_ne_m))

    @property
    def at_goal(self) -> bool:
        return self.distance_to_goal_m <= self.world.goal_radius_m
