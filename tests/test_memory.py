"""The memory of laser returns (sim.memory): geometry of the sectors, forgetting, and the same encoding
in the env, the gymnasium wrapper, the networks, evaluation and the companion's runtime."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from companion.controller import CompanionConfig
from companion.policy_runtime import PolicyRuntime
from companion_fakes import FakeVehicle, Harness
from policies.agents import NetConfig, QPolicy, build_net
from policies.evaluate import run_episodes
from policies.train import config_problem, TrainConfig
from sim.memory import MemoryConfig, ObstacleMemory
from sim.sensors import SensorConfig
from sim.vector_env import USVNavBatch

torch.set_num_threads(1)
OFFSETS_RAD = SensorConfig().ray_offsets_rad  # 13 rays, −90…+90°


def _one_hit(ray: int, range_m: float) -> np.ndarray:
    ranges = np.full((1, 13), np.inf)
    ranges[0, ray] = range_m
    return ranges


def test_a_return_lands_in_the_sector_of_its_bearing_with_its_proximity():
    memory = ObstacleMemory(1, MemoryConfig(sectors=24, steps=5), OFFSETS_RAD, 30.0)
    # ray 10 looks 60° to starboard; heading 90° (east): the point lies at bearing 150° from north
    out = memory.update(np.array([0]), _one_hit(10, 12.0), np.array([[5.0, 7.0]]), np.array([np.pi / 2]))
    expected = np.zeros(24)
    expected[4] = 1.0 - 12.0 / 30.0  # sector 4 covers 52.5…67.5° to starboard of the bow
    np.testing.assert_allclose(out[0], expected, atol=1e-9)


def test_a_return_stays_in_view_after_the_boat_turns_away_and_is_forgotten_after_steps():
    memory = ObstacleMemory(1, MemoryConfig(sectors=8, steps=3), OFFSETS_RAD, 30.0)
    boat, ahead = np.array([[0.0, 0.0]]), np.array([0.0])
    memory.update(np.array([0]), _one_hit(6, 10.0), boat, ahead)  # dead ahead, 10 m north
    nothing = np.full((1, 13), np.inf)
    # turned to head south and moved 2 m south: the point is now astern, 12 m away
    out = memory.update(np.array([0]), nothing, np.array([[-2.0, 0.0]]), np.array([np.pi]))
    assert out[0, 4] == pytest.approx(1.0 - 12.0 / 30.0)  # sector 4 of 8: dead astern
    assert np.count_nonzero(out[0]) == 1
    out = memory.update(np.array([0]), nothing, np.array([[-2.0, 0.0]]), np.array([np.pi]))
    assert out[0, 4] > 0  # still one of the last 3 decisions
    out = memory.update(np.array([0]), nothing, np.array([[-2.0, 0.0]]), np.array([np.pi]))
    assert not out.any()  # four decisions later it has gone


def test_returns_beyond_the_range_and_no_returns_leave_the_sectors_empty_and_reset_forgets():
    memory = ObstacleMemory(2, MemoryConfig(sectors=12, steps=10), OFFSETS_RAD, 30.0)
    memory.update(np.array([0, 1]), np.vstack([_one_hit(3, 5.0), _one_hit(3, 5.0)]), np.zeros((2, 2)), np.zeros(2))
    # 40 m away from where it was seen: out of range
    far = memory.update(np.array([1]), np.full((1, 13), np.inf), np.array([[0.0, 40.0]]), np.zeros(1))
    assert not far.any()
    memory.reset(np.array([0]))
    assert not memory.update(np.array([0]), np.full((1, 13), np.inf), np.zeros((1, 2)), np.zeros(1)).any()


def test_memory_appends_to_the_papers_observation_and_changes_nothing_before_it():
    plain = USVNavBatch("advanced", 4, seeds=[1, 2, 3, 4])
    with_memory = USVNavBatch("advanced", 4, seeds=[1, 2, 3, 4], memory=MemoryConfig(sectors=24, steps=20))
    a, _ = plain.reset()
    b, _ = with_memory.reset()
    assert b.shape == (4, 16 + 24)
    rng = np.random.default_rng(0)
    seen_abeam = 0.0
    for _ in range(30):
        np.testing.assert_array_equal(a, b[:, :16])
        actions = rng.integers(0, 13, 4)
        a, *_ = plain.step(actions)
        b, *_ = with_memory.step(actions)
        seen_abeam = max(seen_abeam, float(b[:, 16 + 6:16 + 19].max()))  # sectors 90…270° off the bow
    assert seen_abeam > 0  # the memory shows what the forward fan no longer can


def test_gymnasium_env_with_memory_passes_the_checker():
    env = gym.make("uanoa/USVNav-v0", scenario="primary", memory=MemoryConfig(sectors=16))
    assert env.observation_space.shape == (32,)
    check_env(env.unwrapped, skip_render_check=True)


def test_networks_read_the_memory_sectors_behind_the_position_input():
    torch.manual_seed(0)
    for algo in ("uanoa", "dqn"):
        net = build_net(algo, NetConfig(memory_sectors=8))
        obs = torch.zeros(2, 1, 16 + 8)
        obs[:, :, 15] = 1.0  # goal ahead
        obs[1, :, 16 + 2] = 0.9  # something remembered to starboard
        q, _ = net(obs, net.initial_hidden(2))
        assert not torch.allclose(q[0], q[1])


def test_checkpoint_carries_the_memory_and_evaluation_builds_the_same(tmp_path: Path):
    cfg = NetConfig(memory_sectors=12, memory_steps=30)
    QPolicy("uanoa", build_net("uanoa", cfg), cfg).save(tmp_path / "m.pt")
    policy = QPolicy.load(tmp_path / "m.pt")
    assert policy.memory == MemoryConfig(12, 30)
    records, _, _ = run_episodes(policy, "primary", [0, 1])  # would fail on a 16-wide observation
    assert len(records) == 2


def test_companion_runtime_encodes_a_voyage_as_the_env_does():
    memory = MemoryConfig(sectors=24, steps=6)
    env = USVNavBatch("advanced", 1, seeds=[7], memory=memory)
    env.sensors = SensorConfig()  # noise-free, so the env's measured position is the true one
    obs, _ = env.reset()
    policy = QPolicy("uanoa", build_net("uanoa", NetConfig(memory_sectors=24, memory_steps=6)),
                     NetConfig(memory_sectors=24, memory_steps=6))
    runtime = PolicyRuntime(policy)
    goal, seen = env.worlds.goal_ne_m[0], 0.0
    for k, action in enumerate([6] * 5 + [12] * 10 + [0] * 5):
        eta = env.state.eta[0]
        ours = runtime.observe(env.ranges_m[0], eta[:2], float(eta[2]), goal)
        np.testing.assert_allclose(ours[0], obs[0], atol=1e-5, err_msg=f"decision {k}")
        seen = max(seen, float(ours[0, 16:].max()))
        obs, _, term, trunc, _ = env.step(np.array([action]))
        if term[0] or trunc[0]:
            break
    assert k >= 10 and seen > 0
    runtime.reset()
    assert not runtime.encoder.returns.update(np.array([0]), np.full((1, 13), np.inf), eta[None, :2], eta[2:3]).any()


def test_companion_feeds_a_memory_policy_its_wider_observation():
    cfg = NetConfig(memory_sectors=16)
    policy = QPolicy("uanoa", build_net("uanoa", cfg), cfg)
    vehicle = FakeVehicle()
    vehicle.ranges_m = np.where(np.arange(13) == 6, 8.0, np.inf)
    vehicle.mission = [(200.0, 0.0)]
    vehicle.armed = True
    h = Harness(CompanionConfig(), policy, vehicle)
    h.run(1.5)
    assert h.companion.engaged
    obs = h.companion.last_observation
    assert obs.shape == (32,)
    assert obs[16] == pytest.approx(1.0 - 8.0 / 30.0, abs=1e-3)  # the buoy ahead, in sector 0


def test_training_rejects_a_negative_memory():
    assert "--memory-sectors" in config_problem(TrainConfig(memory_sectors=-1))
    assert "--memory-steps" in config_problem(TrainConfig(memory_steps=0))


def test_an_exported_memory_policy_keeps_its_memory_and_its_decisions(tmp_path: Path):
    from companion.deploy.export import TorchScriptPolicy, export_torchscript

    cfg = NetConfig(memory_sectors=12, memory_steps=30)
    torch.manual_seed(1)
    QPolicy("uanoa", build_net("uanoa", cfg), cfg).save(tmp_path / "m.pt")
    original = QPolicy.load(tmp_path / "m.pt")
    exported = TorchScriptPolicy.load(export_torchscript(tmp_path / "m.pt"))
    assert exported.memory == MemoryConfig(12, 30) and exported.obs_size == 16 + 12
    obs = np.random.default_rng(0).random((5, 28)).astype(np.float32)
    a, _ = original.act(obs, original.initial_state(5))
    b, _ = exported.act(obs, exported.initial_state(5))
    np.testing.assert_array_equal(a, b)
