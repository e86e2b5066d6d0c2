"""Classical baselines (policies.classical): steering decisions on hand-made fans, the turn-rate
estimate, batching, and a short closed-loop run against the random policy."""

from __future__ import annotations

import numpy as np
import pytest

from policies.base import RandomPolicy
from policies.classical import GapFollowerPolicy, HeadingLaw, PotentialFieldPolicy, decode_fan
from sim.observation import encode_observation
from sim.vector_env import RUDDER_ACTIONS_DEG

AMIDSHIPS = int(np.flatnonzero(RUDDER_ACTIONS_DEG == 0.0)[0])  # 6
N_RAYS = 13
POLICIES = (PotentialFieldPolicy, GapFollowerPolicy)


def observe(ranges: dict[int, float] | None = None, goal_bearing_deg: float = 0.0,
            goal_distance_m: float = 100.0) -> np.ndarray:
    """Encoded observation (1, 16) of a boat at the origin heading north: rays ``{index: range_m}``
    (others see nothing) and a goal at the given relative bearing (positive = starboard) and distance."""
    r = np.full((1, N_RAYS), np.inf)
    for i, value in (ranges or {}).items():
        r[0, i] = value
    b = np.deg2rad(goal_bearing_deg)
    goal = goal_distance_m * np.array([[np.cos(b), np.sin(b)]])
    return encode_observation(r, 30.0, np.zeros((1, 2)), np.zeros(1), goal)


def first_action(policy, obs: np.ndarray) -> int:
    action, _ = policy.act(obs, policy.initial_state(obs.shape[0]))
    return int(action[0])


@pytest.mark.parametrize("cls", POLICIES)
def test_clear_fan_steers_toward_the_goal(cls):
    p = cls()
    assert first_action(p, observe(goal_bearing_deg=40.0)) > AMIDSHIPS
    assert first_action(p, observe(goal_bearing_deg=-40.0)) < AMIDSHIPS
    assert first_action(p, observe(goal_bearing_deg=0.0)) == AMIDSHIPS


@pytest.mark.parametrize("cls", POLICIES)
@pytest.mark.parametrize("range_m", [12.0, 25.0])
def test_obstacle_dead_ahead_is_avoided(cls, range_m):
    # A buoy dead ahead (seen by the bow ray and its neighbours) with the goal straight behind it.
    obs = observe({5: range_m + 0.5, 6: range_m, 7: range_m + 0.5}, goal_bearing_deg=0.0)
    assert first_action(cls(), obs) != AMIDSHIPS


@pytest.mark.parametrize("cls", POLICIES)
def test_obstacles_to_port_turn_starboard_and_vice_versa(cls):
    port = {2: 12.0, 3: 10.0, 4: 9.0, 5: 10.0}  # a shore from −60° to −15°
    starboard = {12 - i: r for i, r in port.items()}
    assert first_action(cls(), observe(port)) > AMIDSHIPS
    assert first_action(cls(), observe(starboard)) < AMIDSHIPS


@pytest.mark.parametrize("cls", POLICIES)
def test_obstacle_beyond_the_goal_is_ignored(cls):
    # The goal is 8 m ahead; a wall 20 m ahead lies behind it and must not deflect the boat.
    obs = observe({5: 20.7, 6: 20.0, 7: 20.7}, goal_bearing_deg=0.0, goal_distance_m=8.0)
    assert first_action(cls(), obs) == AMIDSHIPS


def test_gap_follower_aims_through_the_gap():
    # A wall across the bow with an opening seen by the two rays at +15° and +30°.
    wall = {i: 14.0 for i in range(3, 11) if i not in (7, 8)}
    obs = observe(wall, goal_bearing_deg=0.0)
    p = GapFollowerPolicy()
    ranges, bearings, goal_m, goal_bearing = decode_fan(obs)
    heading, side = p.desired_heading(ranges, bearings, goal_m, goal_bearing, np.zeros(1, dtype=int))
    assert 15.0 <= np.rad2deg(heading[0]) <= 30.0
    assert side[0] == 1


def test_gap_follower_keeps_its_side():
    # An obstacle just to starboard of the goal line makes port the nearer detour; once committed to
    # starboard, the hysteresis keeps it there.
    obs = observe({6: 20.0, 7: 21.0}, goal_bearing_deg=0.0)
    p = GapFollowerPolicy(side_hysteresis_deg=90.0)
    fresh = p.initial_state(1)
    assert first_action(p, obs) < AMIDSHIPS
    committed = fresh.copy()
    committed[0, 3] = 1.0
    action, state = p.act(obs, committed)
    assert action[0] > AMIDSHIPS and state[0, 3] == 1.0
    assert p.reset_state(state, np.array([True]))[0, 3] == 0.0


def test_turn_rate_estimate_from_goal_bearing():
    law = HeadingLaw(heading_gain=1.0, turn_rate_gain_s=0.0)
    far = np.array([1e6])
    # The goal bearing falls by 5° in one 0.5 s period while the goal is far: turning 10°/s to starboard.
    rate = law.measured_turn_rate_radps(np.deg2rad([5.0]), np.deg2rad([10.0]), far)
    assert np.rad2deg(rate[0]) == pytest.approx(10.0, rel=1e-3)
    # Sailing straight past a goal abeam at 20 m: the bearing grows by U/d, which is not a turn.
    u, d = law.speed_mps, 20.0
    beta0 = np.pi / 2
    rate = law.measured_turn_rate_radps(np.array([beta0 + u / d * law.period_s]), np.array([beta0]), np.array([d]))
    assert abs(rate[0]) < np.deg2rad(0.5)
    # Wrapping: from +179° to −179° is a 2° change, not 358°.
    rate = law.measured_turn_rate_radps(np.deg2rad([-179.0]), np.deg2rad([179.0]), far)
    assert np.rad2deg(rate[0]) == pytest.approx(-4.0, rel=1e-3)


@pytest.mark.parametrize("cls", POLICIES)
def test_damping_eases_the_rudder_while_turning_toward_the_goal(cls):
    p = cls()
    obs0 = observe(goal_bearing_deg=12.0)
    _, state = p.act(obs0, p.initial_state(1))
    undamped, _ = p.act(observe(goal_bearing_deg=6.0), p.initial_state(1))
    damped, _ = p.act(observe(goal_bearing_deg=6.0), state)  # bearing closing fast: already turning
    assert damped[0] < undamped[0]


@pytest.mark.parametrize("cls", POLICIES)
def test_batch_outputs_are_valid_and_rowwise(cls):
    rng = np.random.default_rng(3)
    n = 64
    ranges = np.where(rng.random((n, N_RAYS)) < 0.4, rng.uniform(1.0, 29.0, (n, N_RAYS)), np.inf)
    theta = rng.uniform(-np.pi, np.pi, n)
    goal = rng.uniform(5.0, 250.0, n)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    obs = encode_observation(ranges, 30.0, np.zeros((n, 2)), np.zeros(n), goal)
    p = cls()
    state = p.initial_state(n)
    for _ in range(3):
        actions, state = p.act(obs, state)
        assert actions.shape == (n,) and np.issubdtype(actions.dtype, np.integer)
        assert ((actions >= 0) & (actions < len(RUDDER_ACTIONS_DEG))).all()
        assert np.shape(state)[0] == n
    # Each row is decided on its own: one boat alone gets what it got in the batch.
    single = [int(p.act(obs[i:i + 1], p.initial_state(1))[0][0]) for i in (0, 17, 63)]
    batch = p.act(obs, p.initial_state(n))[0][[0, 17, 63]]
    assert single == list(batch)
    cleared = p.reset_state(state, np.arange(n) < 5)
    np.testing.assert_array_equal(cleared[:5], p.initial_state(5))
    np.testing.assert_array_equal(cleared[5:], state[5:])


def test_both_beat_random_on_primary():
    from policies.evaluate import evaluate_policy

    episodes, seed = 30, 500
    random_rate = evaluate_policy(RandomPolicy(0), "primary", episodes, seed)["success_rate"]
    for policy in (PotentialFieldPolicy(), GapFollowerPolicy()):
        rate = evaluate_policy(policy, "primary", episodes, seed)["success_rate"]
        assert rate > random_rate + 0.15, (policy.name, rate, random_rate)
