"""The gymnasium env (sim.env) and the batched env (sim.vector_env): API, determinism, outcomes, rewards."""

from __future__ import annotations

import gc
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.boat import CRUISE_SPEED_MPS, BoatParams
from sim.env import USVNavEnv
from sim.render import save_trajectory_png
from sim.vector_env import (DECISION_PERIOD_S, REWARD_PRESETS, RUDDER_ACTIONS_DEG, SUBSTEPS, RewardWeights,
                             USVNavBatch)
from sim.world import World

AMIDSHIPS = int(np.flatnonzero(RUDDER_ACTIONS_DEG == 0.0)[0])
STEP_M = CRUISE_SPEED_MPS * DECISION_PERIOD_S  # 2.5 m per decision at cruise
P = BoatParams()
CALM = """
name = "calm"
step_limit = {step_limit}
[start]
north_m = 20.0
east_m = 20.0
heading_deg = 0.0
[goal]
north_m = 130.0
east_m = 130.0
"""
INFO_KEYS = {"position_ne_m", "heading_rad", "speed_mps", "distance_to_goal_m", "rudder_deg", "ranges_m", "outcome"}


@pytest.fixture
def calm_path(tmp_path):
    """A scenario without obstacles, current, waves or sensor noise."""
    path = tmp_path / "calm.toml"
    path.write_text(CALM.format(step_limit=300))
    return path


def hand_world(circles=(), polygons=(), start=(20.0, 20.0), heading_rad=0.0, goal=(130.0, 130.0),
               goal_radius_m=5.0) -> World:
    return World((0.0, 150.0), (0.0, 150.0), np.asarray(circles, float).reshape(-1, 3),
                 [np.asarray(p, float) for p in polygons], np.asarray(start, float), heading_rad,
                 np.asarray(goal, float), goal_radius_m)


def run_until_done(batch: USVNavBatch, action: int, max_steps: int = 200):
    rewards = []
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = batch.step(np.array([action]))
        rewards.append(float(reward[0]))
        if terminated[0] or truncated[0]:
            return rewards, terminated[0], truncated[0], info
    raise AssertionError("episode did not end")


# ------------------------------------------------------------------------------------ API
def test_registered_and_check_env_without_warnings():
    assert sim.ENV_ID in gym.registry
    gc.collect()  # finalise what earlier tests left for the cycle collector, outside the recording
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(sim.ENV_ID)
        check_env(env.unwrapped)
        check_env(gym.make(sim.ENV_ID, scenario="advanced").unwrapped)
    # The env opens no sockets: an unclosed-socket warning is an earlier MAVLink test's object being
    # collected here, not a warning of the env or of check_env.
    messages = [f"{w.category.__name__}: {w.message}" for w in caught
                if not (issubclass(w.category, ResourceWarning) and "socket" in str(w.message))]
    assert messages == []


def test_spaces():
    env = USVNavEnv("primary")
    assert env.action_space == gym.spaces.Discrete(13)
    assert env.observation_space.shape == (16,) and env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and isinstance(reward, float)
        if terminated or truncated:
            break
    with pytest.raises(ValueError):
        env.core.step(np.array([13]))


def test_same_seed_same_episode():
    def episode(env, seed):
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(99)
        out_obs, out_rew = [obs], []
        for _ in range(60):
            obs, reward, terminated, truncated, _ = env.step(int(rng.integers(13)))
            out_obs.append(obs)
            out_rew.append(reward)
            if terminated or truncated:
                break
        return np.array(out_obs), np.array(out_rew)

    a, b = USVNavEnv("advanced"), USVNavEnv("advanced")  # noisy sensors, current, waves
    obs_a, rew_a = episode(a, 5)
    obs_b, rew_b = episode(b, 5)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    obs_c, rew_c = episode(a, 5)  # the same env, reseeded, after an episode
    np.testing.assert_array_equal(obs_a, obs_c)
    np.testing.assert_array_equal(rew_a, rew_c)
    obs_d, _ = episode(b, 6)
    assert not np.array_equal(obs_a[0], obs_d[0])


def test_different_seeds_different_maps():
    env = USVNavEnv("train")
    maps = []
    for seed in range(5):
        env.reset(seed=seed)
        w = env.world
        maps.append((w.start_ne_m.tobytes(), w.goal_ne_m.tobytes(), w.circles.tobytes()))
    assert len(set(maps)) == 5
    env.reset(seed=3)
    assert (env.world.start_ne_m.tobytes(), env.world.goal_ne_m.tobytes(), env.world.circles.tobytes()) == maps[3]


@pytest.mark.parametrize("scenario", ["train", "advanced"])
def test_vector_equals_single(scenario):
    seeds = [11, 12, 13, 14]
    n_steps = 120
    batch = USVNavBatch(scenario, 4, seeds=seeds)
    b_obs, _ = batch.reset()
    singles = [USVNavEnv(scenario) for _ in seeds]
    s_obs = [env.reset(seed=s)[0] for env, s in zip(singles, seeds)]
    np.testing.assert_array_equal(b_obs, np.array(s_obs))
    rng = np.random.default_rng(0)
    episodes_ended = 0
    for _ in range(n_steps):
        actions = rng.integers(0, 13, 4)
        b_obs, b_rew, b_term, b_trunc, info = batch.step(actions)
        for i, env in enumerate(singles):
            obs, reward, terminated, truncated, s_info = env.step(int(actions[i]))
            assert reward == b_rew[i] and terminated == b_term[i] and truncated == b_trunc[i]
            assert s_info["outcome"] == info["outcome"][i]
            if terminated or truncated:
                episodes_ended += 1
                np.testing.assert_array_equal(info["final_observation"][i], obs)
                assert info["final"]["steps"][i] == s_info["steps"]
                assert info["final"]["distance_sailed_m"][i] == s_info["distance_sailed_m"]
                obs, s_info = env.reset()  # batched autoreset happens within the same step
            np.testing.assert_array_equal(b_obs[i], obs)
            np.testing.assert_array_equal(info["position_ne_m"][i], s_info["position_ne_m"])
    assert episodes_ended >= 4


def test_without_autoreset_an_ended_boat_waits_and_the_others_sail_as_if_alone():
    """A boat whose episode is over is neither sailed nor sensed again; the boats still sailing get
    the same observations, rewards and outcomes, bit for bit, as each one sailing alone."""
    seeds = [21, 22, 23, 24, 25]
    batch = USVNavBatch("advanced", len(seeds), seeds=seeds, autoreset=False)
    alone = [USVNavBatch("advanced", 1, seeds=[s], autoreset=False) for s in seeds]
    b_obs, _ = batch.reset(seeds=seeds)
    a_obs = [env.reset(seeds=[s])[0][0] for env, s in zip(alone, seeds)]
    rng = np.random.default_rng(5)
    ended_at: dict[int, tuple] = {}
    for _ in range(400):
        actions = rng.integers(0, 13, len(seeds))
        b_obs, b_rew, b_term, b_trunc, info = batch.step(actions)
        for i, env in enumerate(alone):
            if i in ended_at:  # waits where it ended, neither terminated nor truncated again
                assert not (b_term[i] or b_trunc[i]) and b_rew[i] == 0.0 and info["outcome"][i] is None
                assert info["rudder_switches"][i] == ended_at[i][3]
                np.testing.assert_array_equal(b_obs[i], ended_at[i][0])
                np.testing.assert_array_equal(info["position_ne_m"][i], ended_at[i][1])
                assert info["steps"][i] == ended_at[i][2]
                continue
            obs, reward, term, trunc, a_info = env.step(actions[i:i + 1])
            np.testing.assert_array_equal(b_obs[i], obs[0])
            assert b_rew[i] == reward[0] and b_term[i] == term[0] and b_trunc[i] == trunc[0]
            np.testing.assert_array_equal(info["position_ne_m"][i], a_info["position_ne_m"][0])
            if term[0] or trunc[0]:
                assert info["outcome"][i] == a_info["outcome"][0]
                ended_at[i] = (b_obs[i].copy(), info["position_ne_m"][i].copy(), info["steps"][i],
                               info["rudder_switches"][i])
        if len(ended_at) == len(seeds):
            break
    assert len(ended_at) == len(seeds)
    batch.reset_boat(0, seeds[0])  # a reset boat sails again
    _, _, _, _, info = batch.step(np.full(len(seeds), 6))
    assert info["steps"][0] == 1 and info["steps"][1] == ended_at[1][2]


def test_stepping_on_after_every_boat_has_ended_keeps_them_as_they_ended():
    """With nothing left to sense, a step (here of a memory observation) changes nothing."""
    from sim.memory import MemoryConfig

    env = USVNavEnv("primary", memory=MemoryConfig(sectors=16))
    obs, _ = env.reset(seed=2)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(0)  # hard to port: ends soon
        done = terminated or truncated
    again, reward, terminated, truncated, later = env.step(6)
    np.testing.assert_array_equal(again, obs)
    assert (reward, terminated, truncated) == (0.0, False, False)
    assert later["position_ne_m"].tolist() == info["position_ne_m"].tolist()


def test_info_keys_and_values(calm_path):
    env = USVNavEnv(calm_path)
    obs, info = env.reset(seed=0)
    assert INFO_KEYS <= set(info)
    np.testing.assert_allclose(info["position_ne_m"], [20.0, 20.0])
    assert info["heading_rad"] == 0.0 and info["speed_mps"] == pytest.approx(CRUISE_SPEED_MPS)
    assert info["distance_to_goal_m"] == pytest.approx(110.0 * np.sqrt(2))
    assert info["outcome"] is None and info["rudder_deg"] == 0.0
    # One decision at +30° from amidships: the rate-limited lag, integrated by hand at dt = 0.1 s.
    obs, reward, terminated, truncated, info = env.step(12)
    assert INFO_KEYS <= set(info)
    d = 0.0
    for _ in range(5):
        d += 0.1 * max(-30.0, min(30.0, (30.0 - d) / BoatParams().rudder_time_constant_s))
    assert info["rudder_deg"] == pytest.approx(d, abs=1e-9) and 0.0 < d < 30.0
    assert info["heading_rad"] > 0  # turning to starboard
    assert info["distance_to_goal_m"] == pytest.approx(np.linalg.norm(np.array([130.0, 130.0]) - info["position_ne_m"]))
    assert info["steps"] == 1 and info["outcome"] is None
    assert info["ranges_m"].shape == (13,)


def test_laser_sees_a_hand_placed_obstacle(calm_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0])
    batch.reset()
    batch.set_world(0, hand_world(circles=[(40.0, 20.0, 5.0)]))
    obs, *_ , info = batch.step(np.array([AMIDSHIPS]))
    # Boat now at north 22.5 heading north; the centre ray (index 6) meets the circle at 35 m north.
    assert info["ranges_m"][0, 6] == pytest.approx(35.0 - 22.5, abs=1e-6)
    assert obs[0, 6] == pytest.approx(1.0 - 12.5 / 30.0, abs=1e-6)
    assert info["ranges_m"][0, 0] == pytest.approx(20.0, abs=1e-6)  # port beam ray: the west bound
    assert np.isinf(info["ranges_m"][0, 12]) and obs[0, 12] == 0.0  # starboard beam: nothing in 30 m


# ------------------------------------------------------------------------------------ outcomes and rewards
def test_collision_outcome_and_reward(calm_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0], autoreset=False)
    batch.reset()
    batch.set_world(0, hand_world(circles=[(40.0, 20.0, 5.0)]))
    rewards, terminated, truncated, info = run_until_done(batch, AMIDSHIPS)
    # The bow (4.15 m ahead of the centre) reaches the circle's edge at north 35 after 10.85 m: step 5.
    assert len(rewards) == int(np.ceil((35.0 - 20.0 - 0.5 * P.length_m) / STEP_M))
    assert terminated and not truncated and info["outcome"][0] == "collision"
    assert rewards[-1] == pytest.approx(-2.0)


def test_collision_with_world_bound(calm_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0], autoreset=False)
    batch.reset()
    batch.set_world(0, hand_world(start=(130.0, 20.0), goal=(20.0, 130.0)))
    rewards, terminated, truncated, info = run_until_done(batch, AMIDSHIPS)
    assert terminated and info["outcome"][0] == "collision" and rewards[-1] == pytest.approx(-2.0)
    assert len(rewards) == int(np.ceil((150.0 - 130.0 - 0.5 * P.length_m) / STEP_M))


def test_success_outcome_and_rewards(calm_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0], autoreset=False)
    batch.reset()
    batch.set_world(0, hand_world(goal=(71.0, 20.0), goal_radius_m=5.0))  # 51 m dead ahead
    rewards, terminated, truncated, info = run_until_done(batch, AMIDSHIPS)
    # Within 5 m once 46 m are sailed: step ceil(46 / 2.5) = 19.
    assert len(rewards) == 19
    assert terminated and not truncated and info["outcome"][0] == "success"
    assert rewards[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(rewards[:-1], 0.1 - 0.01, atol=1e-6)  # closing each step, −0.01 per step
    # The episode ends at the physics step (0.5 m at cruise) that enters the circle: 46 m sailed, 5 m left.
    assert info["closest_distance_to_goal_m"][0] == pytest.approx(5.0, abs=1e-6)
    assert info["distance_sailed_m"][0] == pytest.approx(46.0, abs=1e-6)


def test_opening_distance_reward(calm_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0], autoreset=False)
    batch.reset()
    batch.set_world(0, hand_world(start=(20.0, 20.0), goal=(10.0, 20.0)))  # goal astern
    rewards = [float(batch.step(np.array([AMIDSHIPS]))[1][0]) for _ in range(5)]
    np.testing.assert_allclose(rewards, -0.1 - 0.01, atol=1e-6)


def test_reward_weights_are_configurable(calm_path):
    weights = RewardWeights(goal=5.0, step=-0.05, closer=0.2)
    batch = USVNavBatch(calm_path, 1, seeds=[0], reward=weights, autoreset=False)
    batch.reset()
    batch.set_world(0, hand_world(goal=(41.0, 20.0)))
    rewards, terminated, _, info = run_until_done(batch, AMIDSHIPS)
    assert info["outcome"][0] == "success" and rewards[-1] == pytest.approx(5.0)
    assert rewards[0] == pytest.approx(0.15, abs=1e-6)


def test_clearance_reward_charges_only_near_obstacles(calm_path):
    # A buoy 7 m to starboard of the track (surface 5 m off the boat's centre line) sailed past at
    # cruise: the clearance preset differs from the paper's reward only while the nearest return is
    # under 10 m, by −0.1 × (1 − range / 10 m).
    world = hand_world(circles=[(50.0, 27.0, 2.0)], goal=(120.0, 20.0))
    runs = {}
    for name in ("paper", "clearance"):
        batch = USVNavBatch(calm_path, 1, seeds=[0], reward=REWARD_PRESETS[name], autoreset=False)
        batch.reset()
        batch.set_world(0, world)
        runs[name] = [(float(r[0]), float(np.min(info["ranges_m"][0])))
                      for _, r, _, _, info in (batch.step(np.array([AMIDSHIPS])) for _ in range(24))]
    extra = np.array([c[0] - p[0] for p, c in zip(runs["paper"], runs["clearance"])])
    nearest = np.array([rng for _, rng in runs["clearance"]])
    expected = np.where(nearest < 10.0, -0.1 * (1.0 - nearest / 10.0), 0.0)
    np.testing.assert_allclose(extra, expected, atol=1e-6)
    assert (extra < -0.01).sum() >= 2 and (extra == 0.0).sum() >= 10  # charged abeam, free elsewhere


def test_geodesic_reward_does_not_pay_for_sailing_into_a_trap(calm_path):
    # A U trap open towards the start on the direct line: sailing straight into it closes the straight
    # distance to the goal, so the potential_clearance reward pays for it, but the way round the trap
    # grows, so the geodesic reward charges for it. Elsewhere both pay the same progress.
    u = np.array([[60.0, 10.0], [72.0, 10.0], [72.0, 30.0], [60.0, 30.0],
                  [60.0, 28.5], [70.5, 28.5], [70.5, 11.5], [60.0, 11.5]])
    world = hand_world(polygons=[u], goal=(130.0, 20.0))
    gained = {}
    for name in ("potential_clearance", "geodesic_clearance"):
        batch = USVNavBatch(calm_path, 1, seeds=[0], reward=REWARD_PRESETS[name], autoreset=False)
        batch.reset()
        batch.set_world(0, world)
        rewards, _, _, info = run_until_done(batch, AMIDSHIPS)
        assert info["outcome"][0] == "collision"  # into the bottom of the U
        gained[name] = np.array(rewards[:-1])
    assert gained["potential_clearance"][:3] == pytest.approx(gained["geodesic_clearance"][:3], abs=0.01)
    assert gained["potential_clearance"][-3:].min() > 0.0  # still paid: the goal is straight ahead
    assert gained["geodesic_clearance"][-3:].max() < -0.05  # charged inside the U: the way out grows


def test_timeout_at_step_limit(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(CALM.format(step_limit=4))
    env = USVNavEnv(path)
    env.reset(seed=0)
    for k in range(4):
        obs, reward, terminated, truncated, info = env.step(AMIDSHIPS)
        assert not terminated
        assert truncated == (k == 3)
    assert info["outcome"] == "timeout" and info["steps"] == 4
    assert reward == pytest.approx(0.1 - 0.01, abs=1e-6)  # closing on the goal, no terminal bonus


def test_batched_autoreset_reports_final_episode(calm_path):
    batch = USVNavBatch(calm_path, 2, seeds=[0, 1])
    batch.reset()
    batch.set_world(0, hand_world(circles=[(30.0, 20.0, 2.0)]))  # boat 0 hits it at step 2
    for _ in range(3):
        obs, reward, terminated, truncated, info = batch.step(np.array([AMIDSHIPS, AMIDSHIPS]))
        if terminated[0]:
            break
    assert terminated[0] and not terminated[1]
    assert info["final"]["outcome"][0] == "collision" and info["outcome"][0] == "collision"
    assert info["final"]["steps"][0] == 2 and batch.steps[0] == 0  # boat 0 restarted in this step
    # Contact when the bow (4.15 m ahead of centre) reaches the circle at 28 m north: 3.85 m sailed, so
    # at the 8th physics step of 0.5 m; the boat stops there.
    assert info["final"]["distance_sailed_m"][0] == pytest.approx(8 * STEP_M / SUBSTEPS)
    np.testing.assert_allclose(info["position_ne_m"][0], [20.0, 20.0])  # back at the calm start
    assert len(batch.worlds.worlds[0].circles) == 0  # on a freshly generated map


# ------------------------------------------------------------------------------------ rendering
def test_render_rgb_array():
    env = USVNavEnv("primary", render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(3):
        env.step(AMIDSHIPS)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 100 and frame.shape[1] > 100
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3  # a picture, not a blank
    assert USVNavEnv("primary").render() is None  # no render mode, no frame


def test_save_trajectory_png(tmp_path):
    env = USVNavEnv("medium")
    env.reset(seed=2)
    for _ in range(10):
        env.step(AMIDSHIPS)
    path = save_trajectory_png(tmp_path / "sub" / "run.png", env.world, [np.array(env.trajectory)],
                               title="test", labels=["amidships"])
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert len(env.trajectory) == 11


def test_a_noise_salt_keeps_the_maps_and_draws_the_noise_anew():
    plain = USVNavBatch("medium", 3, seeds=[4, 5, 6], autoreset=False)
    salted = USVNavBatch("medium", 3, seeds=[4, 5, 6], autoreset=False, noise_salt=1)
    other = USVNavBatch("medium", 3, seeds=[4, 5, 6], autoreset=False, noise_salt=2)
    obs = [env.reset(seeds=[4, 5, 6])[0] for env in (plain, salted, other)]
    for env in (salted, other):
        np.testing.assert_array_equal(env.worlds.circles, plain.worlds.circles)
        np.testing.assert_array_equal(env.worlds.goal_ne_m, plain.worlds.goal_ne_m)
        np.testing.assert_array_equal(env.current_mean, plain.current_mean)
        np.testing.assert_array_equal(env.tau_env_std, plain.tau_env_std)
    # the noisy goal bearing (GNSS and compass noise) differs with the salt, and differs between salts
    assert not np.allclose(obs[1][:, 13:], obs[0][:, 13:]) and not np.allclose(obs[2][:, 13:], obs[1][:, 13:])
    again = USVNavBatch("medium", 3, seeds=[4, 5, 6], autoreset=False, noise_salt=1)
    np.testing.assert_array_equal(again.reset(seeds=[4, 5, 6])[0], obs[1])  # a salt is repeatable
    for env in (plain, salted):  # the waves and the current's variation are drawn anew too
        for _ in range(5):
            env.step(np.full(3, 6))
    assert not np.allclose(salted.tau_env, plain.tau_env) and not np.allclose(salted.current_var, plain.current_var)


# ------------------------------------------------------------------------------ held decisions
def test_a_held_decision_sails_as_the_same_command_given_period_by_period():
    """decision_periods=k: one step is k periods of one command, rewards summed (progress and the
    per-period terms); the same seeds give the same voyage as k steps of k=1."""
    seeds = [3, 4, 5]
    single = USVNavBatch("medium", 3, seeds=seeds, autoreset=False, reward=REWARD_PRESETS["potential_clearance"])
    held = USVNavBatch("medium", 3, seeds=seeds, autoreset=False, reward=REWARD_PRESETS["potential_clearance"],
                       decision_periods=2)
    single.reset(seeds=seeds), held.reset(seeds=seeds)
    plan = [4, 4, 8, 8, 6, 6]
    summed = np.zeros(3)
    for a in plan:
        _, r, *_ = single.step(np.full(3, a))
        summed += r
    total = np.zeros(3)
    for a in plan[::2]:
        obs, r, _, _, info = held.step(np.full(3, a))
        total += r
    np.testing.assert_allclose(held.state.eta, single.state.eta)
    np.testing.assert_allclose(obs, single.obs)
    assert (info["steps"] == 6).all() and (info["rudder_switches"] == 2).all()
    # Progress and the step cost add up exactly; the clearance cost is charged on the last fan only.
    np.testing.assert_allclose(total, summed, atol=0.05)


def test_a_held_decision_stops_at_contact_and_at_the_step_limit(calm_path, tmp_path):
    batch = USVNavBatch(calm_path, 1, seeds=[0], autoreset=False, decision_periods=2)
    batch.reset()
    batch.set_world(0, hand_world(circles=[(40.0, 20.0, 5.0)]))
    rewards, terminated, _, info = run_until_done(batch, AMIDSHIPS)
    # Contact in period 5 (test_collision_outcome_and_reward): in the third held decision, stopped there.
    assert len(rewards) == 3 and terminated and info["steps"][0] == 5 and rewards[-1] == pytest.approx(-2.0)
    assert batch.state.eta[0, 0] == pytest.approx(40.0 - 5.0 - 0.5 * P.length_m, abs=0.6)
    short = tmp_path / "short.toml"
    short.write_text(CALM.format(step_limit=5))
    batch = USVNavBatch(short, 1, seeds=[0], autoreset=False, decision_periods=2)
    batch.reset()
    rewards, terminated, truncated, info = run_until_done(batch, AMIDSHIPS)
    assert len(rewards) == 3 and truncated and not terminated and info["steps"][0] == 5
    assert info["distance_sailed_m"][0] == pytest.approx(5 * STEP_M, rel=0.02)
    env = USVNavEnv(short, decision_periods=2)
    env.reset(seed=0)
    assert [env.step(AMIDSHIPS)[3] for _ in range(3)] == [False, False, True]
    with pytest.raises(ValueError, match="whole number"):
        USVNavBatch(calm_path, 1, decision_periods=0)
