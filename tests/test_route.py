"""The route hint (sim.route): A* round what the fan has shown, and the same hint in the env, the
networks, checkpoints, the TorchScript export and the companion's runtime; and the two scripts that
probe what an onboard map could add (scripts/route_guided.py, scripts/shield_ceiling.py)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from companion.policy_runtime import PolicyRuntime
from policies.agents import NetConfig, QPolicy, build_net
from policies.evaluate import run_episodes
from sim.memory import MemoryConfig
from sim.route import ROUTE_GRID_CELLS, SeenRoute
from sim.sensors import SensorConfig
from sim.vector_env import USVNavBatch

torch.set_num_threads(1)
OFFSETS_RAD = SensorConfig().ray_offsets_rad  # 13 rays, −90…+90°
NOTHING = np.full((1, 13), np.inf)
GOAL = np.array([[100.0, 0.0]])  # 100 m north of the boat


def _bearing_deg(hint: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(hint[0, 0], hint[0, 1])))


def _wall(route: SeenRoute, north_m: float, east_from_m: float, east_to_m: float) -> None:
    """Show boat 0's fan a wall along north = ``north_m``, as returns seen from points just south of it."""
    for east in np.arange(east_from_m, east_to_m + 0.1, 1.0):
        ranges = np.full((1, 13), np.inf)
        ranges[0, 6] = 5.0  # dead ahead, heading north
        route.update(np.array([0]), ranges, np.array([[north_m - 5.0, east]]), np.zeros(1), GOAL)


def test_in_open_water_the_hint_is_the_straight_bearing_with_no_detour():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    hint = route.update(np.array([0]), NOTHING, np.zeros((1, 2)), np.array([np.deg2rad(30.0)]), GOAL)
    assert _bearing_deg(hint) == pytest.approx(-30.0, abs=1e-6)  # goal due north, heading 030°
    assert hint[0, 2] == 0.0


def test_a_wall_across_the_line_turns_the_hint_round_its_nearer_end_and_reset_forgets_it():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    _wall(route, 30.0, -20.0, 60.0)  # reaches 20 m to port (west) and 60 m to starboard
    hint = route.update(np.array([0]), NOTHING, np.zeros((1, 2)), np.zeros(1), GOAL)
    assert -60.0 < _bearing_deg(hint) < -20.0  # round the western end
    assert hint[0, 2] > 0.03  # longer than the straight line
    route.reset(np.array([0]))
    hint = route.update(np.array([0]), NOTHING, np.zeros((1, 2)), np.zeros(1), GOAL)
    assert _bearing_deg(hint) == pytest.approx(0.0, abs=1e-6) and hint[0, 2] == 0.0


def test_inside_a_seen_u_trap_the_hint_points_back_out_of_its_mouth():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    _wall(route, 40.0, -12.0, 12.0)  # the back wall across the line
    for north in np.arange(25.0, 41.0, 1.0):  # the two arms, running south from its ends
        for east, ray in ((-12.0, 0), (12.0, 12)):  # seen abeam: ray 0 looks to port, ray 12 to starboard
            ranges = np.full((1, 13), np.inf)
            ranges[0, ray] = 5.0
            route.update(np.array([0]), ranges, np.array([[north, east + (5.0 if ray == 0 else -5.0)]]),
                         np.zeros(1), GOAL)
    hint = route.update(np.array([0]), NOTHING, np.array([[33.0, 0.0]]), np.zeros(1), GOAL)
    assert abs(_bearing_deg(hint)) > 90.0  # back towards the mouth, astern
    assert hint[0, 2] > 0.3


def test_a_new_goal_starts_a_fresh_grid_centred_on_it():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    _wall(route, 30.0, -20.0, 60.0)
    assert route.occupied.any()
    east_goal = np.array([[0.0, 100.0]])
    hint = route.update(np.array([0]), NOTHING, np.zeros((1, 2)), np.zeros(1), east_goal)
    np.testing.assert_array_equal(route.anchor_ne_m[0], east_goal[0])
    assert not route.occupied.any()
    assert _bearing_deg(hint) == pytest.approx(90.0, abs=1e-6) and hint[0, 2] == 0.0


def test_route_costs_from_a_planners_end_points_grow_behind_a_seen_wall():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    route.update(np.array([0]), NOTHING, np.zeros((1, 2)), np.zeros(1), GOAL)
    ends = np.array([[0.0, 0.0], [60.0, 0.0]])
    np.testing.assert_allclose(route.route_cost_m(0, ends), [100.0, 40.0], atol=0.5)  # open water: lengths
    _wall(route, 80.0, -40.0, 40.0)  # between the second end point and the goal
    before_wall, behind_wall = route.route_cost_m(0, ends)
    assert behind_wall > 40.0 + 10.0 and before_wall > 100.0


def test_off_the_grid_the_hint_falls_back_to_the_straight_bearing():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    far = ROUTE_GRID_CELLS * 2.0  # farther from the goal than the grid reaches
    hint = route.update(np.array([0]), NOTHING, np.array([[100.0, far]]), np.zeros(1), GOAL)
    assert _bearing_deg(hint) == pytest.approx(-90.0, abs=1e-6) and hint[0, 2] == 0.0


def test_the_route_hint_appends_to_the_observation_and_changes_nothing_before_it():
    plain = USVNavBatch("advanced", 4, seeds=[1, 2, 3, 4])
    hinted = USVNavBatch("advanced", 4, seeds=[1, 2, 3, 4], memory=MemoryConfig(route=True))
    a, _ = plain.reset()
    b, _ = hinted.reset()
    assert b.shape == (4, 16 + 3)
    rng = np.random.default_rng(0)
    detour = 0.0
    for _ in range(60):
        np.testing.assert_array_equal(a, b[:, :16])
        actions = rng.integers(0, 13, 4)
        a, *_ = plain.step(actions)
        b, *_ = hinted.step(actions)
        detour = max(detour, float(b[:, -1].max()))
    assert detour > 0  # somewhere the seen obstacles lengthened the way


def test_networks_checkpoints_and_evaluation_carry_the_route_hint(tmp_path: Path):
    torch.manual_seed(0)
    for algo in ("uanoa", "dqn"):
        net = build_net(algo, NetConfig(route_hint=True, memory_sectors=4))
        obs = torch.zeros(2, 1, 16 + 4 + 3)
        obs[:, :, 15] = obs[:, :, -2] = 1.0  # goal and route ahead
        obs[1, :, -3:] = torch.tensor([1.0, 0.0, 0.5])  # the route turns to starboard
        q, _ = net(obs, net.initial_hidden(2))
        assert not torch.allclose(q[0], q[1])
        with pytest.raises(ValueError, match="route hint"):
            net(obs[..., :-3], net.initial_hidden(2))
    cfg = NetConfig(route_hint=True)
    QPolicy("uanoa", build_net("uanoa", cfg), cfg).save(tmp_path / "r.pt")
    policy = QPolicy.load(tmp_path / "r.pt")
    assert policy.memory == MemoryConfig(route=True)
    records, _, _ = run_episodes(policy, "primary", [0, 1])  # would fail on a 16-wide observation
    assert len(records) == 2


def test_companion_runtime_builds_the_route_hint_as_the_env_does():
    memory = MemoryConfig(sectors=8, route=True)
    env = USVNavBatch("advanced", 1, seeds=[7], memory=memory)
    env.sensors = SensorConfig()  # noise-free, so the env's measured position is the true one
    obs, _ = env.reset()
    cfg = NetConfig(memory_sectors=8, route_hint=True)
    runtime = PolicyRuntime(QPolicy("uanoa", build_net("uanoa", cfg), cfg))
    goal, detour = env.worlds.goal_ne_m[0], 0.0
    for k, action in enumerate([6] * 20 + [12] * 10 + [0] * 10):
        eta = env.state.eta[0]
        ours = runtime.observe(env.ranges_m[0], eta[:2], float(eta[2]), goal)
        np.testing.assert_allclose(ours[0], obs[0], atol=1e-5, err_msg=f"decision {k}")
        detour = max(detour, float(ours[0, -1]))
        obs, _, term, trunc, _ = env.step(np.array([action]))
        if term[0] or trunc[0]:
            break
    assert k >= 10
    runtime.reset()
    assert not runtime.encoder.route.occupied.any()


def test_an_exported_route_policy_keeps_its_hint_and_its_decisions(tmp_path: Path):
    from companion.deploy.export import TorchScriptPolicy, export_torchscript

    cfg = NetConfig(route_hint=True)
    torch.manual_seed(1)
    QPolicy("uanoa", build_net("uanoa", cfg), cfg).save(tmp_path / "r.pt")
    original = QPolicy.load(tmp_path / "r.pt")
    exported = TorchScriptPolicy.load(export_torchscript(tmp_path / "r.pt"))
    assert exported.memory == MemoryConfig(route=True) and exported.obs_size == 16 + 3
    obs = np.random.default_rng(0).random((5, 19)).astype(np.float32)
    a, _ = original.act(obs, original.initial_state(5))
    b, _ = exported.act(obs, exported.initial_state(5))
    np.testing.assert_array_equal(a, b)


def test_the_route_length_runs_from_the_boat_and_grows_round_a_seen_wall():
    route = SeenRoute(1, OFFSETS_RAD, 30.0)
    boat = np.array([[0.7, -0.4]])  # off its cell's centre
    route.update(np.array([0]), NOTHING, boat, np.zeros(1), GOAL)
    assert route.length_m[0] == pytest.approx(np.hypot(*(GOAL - boat)[0]), abs=1.0)
    _wall(route, 30.0, -20.0, 60.0)
    route.update(np.array([0]), NOTHING, boat, np.zeros(1), GOAL)
    assert route.length_m[0] > np.hypot(*(GOAL - boat)[0]) + 3.0


def test_the_route_reward_pays_progress_along_the_hint_and_needs_the_hint():
    from policies.train import TrainConfig, config_problem
    from sim.vector_env import REWARD_PRESETS

    with pytest.raises(ValueError, match="route=True"):
        USVNavBatch("primary", 1, seeds=[0], reward=REWARD_PRESETS["route_clearance"])
    assert "--route-hint" in config_problem(TrainConfig(reward="route_clearance"))
    assert config_problem(TrainConfig(reward="route_clearance", route_hint=True)) is None
    # From the start, straight at the goal in open water, both potentials pay the same progress.
    straight = USVNavBatch("primary", 1, seeds=[3], reward=REWARD_PRESETS["potential"])
    routed = USVNavBatch("primary", 1, seeds=[3], memory=MemoryConfig(route=True),
                         reward=replace(REWARD_PRESETS["potential"], route=True))
    for env in (straight, routed):
        env.sensors = SensorConfig()  # noise-free
        env.reset()
    a = [straight.step(np.array([6]))[1][0] for _ in range(3)]
    b = [routed.step(np.array([6]))[1][0] for _ in range(3)]
    np.testing.assert_allclose(b, a, atol=0.04 * 1.5)  # within 1.5 m of progress a step
    assert min(b) > 0


def test_a_wall_that_lengthens_the_route_costs_the_route_reward_and_not_the_straight_one():
    from sim.vector_env import REWARD_PRESETS

    straight = USVNavBatch("primary", 1, seeds=[3], memory=MemoryConfig(route=True), reward=REWARD_PRESETS["potential"])
    routed = USVNavBatch("primary", 1, seeds=[3], memory=MemoryConfig(route=True),
                         reward=replace(REWARD_PRESETS["potential"], route=True))
    for env in (straight, routed):
        env.sensors = SensorConfig()
        env.reset()
        route = env.encoder.route
        boat, goal = env.state.eta[0, :2], env.worlds.goal_ne_m[0]
        along = (goal - boat) / np.linalg.norm(goal - boat)
        across = np.array([-along[1], along[0]])
        wall = (boat + 40.0 * along) + np.linspace(-30.0, 30.0, 61)[:, None] * across  # 60 m wide, 40 m ahead
        cells = route._cells(np.zeros(len(wall), dtype=int), wall[:, None, :])[:, 0, :]
        for dr in (-1, 0, 1):  # blocked three cells thick, as the fan's returns mark it
            for dc in (-1, 0, 1):
                route.occupied[0, cells[:, 0] + dr, cells[:, 1] + dc] = 2
    assert straight.step(np.array([6]))[1][0] > 0  # still metres gained on the goal
    assert routed.step(np.array([6]))[1][0] < -0.2  # the way round the wall is far longer


def test_gymnasium_env_with_the_route_hint_passes_the_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("uanoa/USVNav-v0", scenario="advanced", memory=MemoryConfig(route=True))
    assert env.observation_space.shape == (19,)
    assert env.observation_space.low[-3] == -1.0 and env.observation_space.low[-1] == 0.0
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    for _ in range(40):
        obs, _, terminated, truncated, _ = env.step(6)
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            break


def test_route_guidance_hands_the_policy_the_hints_bearing_as_its_goal_and_refuses_a_hinted_policy():
    import importlib.util

    spec = importlib.util.spec_from_file_location("route_guided", "scripts/route_guided.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    class Recorder:
        memory = MemoryConfig()

        def initial_state(self, n):
            return np.zeros((n, 1))

        def act(self, obs, state):
            self.seen = obs
            return np.zeros(len(obs), dtype=int), state

    inner = Recorder()
    guided = module.RouteGuided(inner)
    obs = np.zeros((1, 19), dtype=np.float32)
    obs[0, 13:16] = [0.5, 0.0, 1.0]  # goal ahead, 100 m
    obs[0, 16:] = [1.0, 0.0, 0.4]  # the route turns 90° to starboard
    guided.act(obs, guided.initial_state(1))
    np.testing.assert_array_equal(inner.seen[0, 13:], [0.5, 1.0, 0.0])
    assert inner.seen.shape == (1, 16) and guided.memory == MemoryConfig(route=True)
    inner.memory = MemoryConfig(route=True)
    with pytest.raises(ValueError, match="paper's inputs"):
        module.RouteGuided(inner)


def test_the_shield_takes_the_best_safe_command_and_the_greedy_one_when_none_is_safe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("shield_ceiling", "scripts/shield_ceiling.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    q = np.array([[0.0, 3.0, 2.0, 1.0], [0.0, 3.0, 2.0, 1.0]])
    touched = np.ones((2, 4 * 3), dtype=bool)  # 4 commands × 3 continuations
    touched[0, 2 * 3 + 1] = False  # boat 0: only command 2 has a safe continuation; boat 1: none
    np.testing.assert_array_equal(module.shielded_actions(q, touched), [2, 1])
    touched[0, 1 * 3 + 2] = False  # now the greedy command 1 is safe too: it wins
    np.testing.assert_array_equal(module.shielded_actions(q, touched), [1, 1])
