"""The privileged MPC teacher, the simulator's look-ahead it plans with, and DQfD's imitation term."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies.agents import NetConfig, build_net
from policies.learner import margin_loss, sequence_loss
from policies.replay import SequenceReplay
from policies.rollout import Rollout
from policies.seen_chart import SeenChart, ring_depth
from policies.teacher import MPCTeacher
from sim.vector_env import RUDDER_ACTIONS_DEG, RewardWeights, USVNavBatch
from sim.world import World
from sitl_helpers import OPEN_WATER

torch.set_num_threads(1)
HARD_STARBOARD = int(np.argmax(RUDDER_ACTIONS_DEG))
AMIDSHIPS = int(np.flatnonzero(RUDDER_ACTIONS_DEG == 0.0)[0])


def _boat_state(batch: USVNavBatch) -> list[np.ndarray]:
    return [batch.state.eta.copy(), batch.state.nu.copy(), batch.state.rudder_rad.copy()]


def test_preview_predicts_where_sailing_ends_and_leaves_the_boat_where_it_was():
    batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)  # no current, waves or noise
    batch.reset(seeds=[0])
    before = _boat_state(batch)
    plans = np.deg2rad([[30.0] * 8, [0.0] * 8])
    end_ne_m, touched, arrival = batch.preview(np.array([0]), plans)
    for now, then in zip(_boat_state(batch), before):
        np.testing.assert_array_equal(now, then)
    assert not touched.any() and (arrival == 8).all()
    np.testing.assert_allclose(end_ne_m[0, 1], [170.0, 40.0], atol=1e-6)  # amidships: 4 s north at 5 m/s
    assert end_ne_m[0, 0, 1] > 42.0  # hard starboard swings east
    for _ in range(8):
        batch.step(np.array([HARD_STARBOARD]))
    np.testing.assert_allclose(batch.state.eta[0, :2], end_ne_m[0, 0], atol=1e-9)


def _world(circles: list[list[float]], goal_ne_m: tuple[float, float]) -> World:
    """150 m square chart, boat at (20, 75) m heading north."""
    return World((0.0, 150.0), (0.0, 150.0), np.asarray(circles, float).reshape(-1, 3), [],
                 np.array([20.0, 75.0]), 0.0, np.asarray(goal_ne_m, float), 10.0)


def test_preview_flags_a_plan_that_touches_and_the_period_a_plan_arrives():
    batch = USVNavBatch(OPEN_WATER, 2, seeds=[0, 1], autoreset=False)
    batch.reset(seeds=[0, 1])
    batch.set_world(0, _world([[40.0, 75.0, 4.0]], (130.0, 75.0)))  # a buoy 20 m dead ahead: the bow
    #                                                                    touches it after 12 m of the 20
    batch.set_world(1, _world([], (45.0, 75.0)))  # the goal circle's edge 15 m ahead: 6 periods of 2.5 m
    straight = np.zeros((1, 8))
    _, touched, arrival = batch.preview(np.array([0, 1]), straight)
    assert touched[0, 0] and arrival[0, 0] == 8
    assert not touched[1, 0] and arrival[1, 0] == 5


def test_preview_plans_against_the_obstacles_it_is_given():
    batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)
    batch.reset(seeds=[0])
    batch.set_world(0, _world([[40.0, 75.0, 4.0]], (130.0, 75.0)))
    straight = np.zeros((1, 8))
    nothing = (np.zeros((1, 0, 3)), np.zeros((1, 0, 4)))
    assert batch.preview(np.array([0]), straight)[1][0, 0]
    assert not batch.preview(np.array([0]), straight, nothing)[1][0, 0]


def test_seen_chart_holds_only_what_the_fan_has_shown():
    square = np.array([[33.0, 88.0], [33.0, 92.0], [37.0, 92.0], [37.0, 88.0]])  # 21 m off, 45° to starboard
    far = square + 90.0
    world = _world([[40.0, 75.0, 3.0], [5.0, 75.0, 3.0], [70.0, 75.0, 3.0]], (130.0, 75.0))
    world.polygons = [square, far]  # the buoys: 20 m ahead, 15 m astern, 50 m ahead (out of range)
    batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)
    batch.reset(seeds=[0])
    batch.set_world(0, world)
    chart = SeenChart(1)
    empty_field = chart.goal_field(batch, 0)
    chart.update(batch, np.array([0]))
    assert chart.circles[0] == {0} and chart.polygons[0] == {0}
    circles, segments = chart.obstacles(batch, np.array([0]))
    np.testing.assert_array_equal(circles[0, 0], [40.0, 75.0, 3.0])
    assert (circles[0, 1:, 0] > 1e6).all()  # the rest is padding that nothing touches
    assert len(world.polygons[0]) + 4 <= (segments[0, :, 0] < 1e6).sum() < len(world.segments())
    before_buoy = np.array([[33.0, 75.0]])  # the known buoy now blocks the straight way to the goal
    assert chart.goal_field(batch, 0).at(before_buoy)[0] > empty_field.at(before_buoy)[0] + 1.0
    chart.reset(np.array([0]))
    assert chart.circles[0] == set() and chart.polygons[0] == set()


def test_seen_chart_depth_rings_the_boat_with_what_it_has_seen_and_the_chart_edges():
    world = _world([[40.0, 75.0, 3.0], [5.0, 75.0, 3.0]], (130.0, 75.0))  # 17 m ahead, 12 m astern
    batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)
    batch.reset(seeds=[0])
    batch.set_world(0, world)
    chart = SeenChart(1)
    ahead, astern = 0, 12  # rays 15° apart from the bow
    before = chart.depth(batch, np.array([0]), 24, 30.0)[0]
    assert before[ahead] == 0.0  # nothing seen yet, and the chart's north edge lies 130 m ahead
    np.testing.assert_allclose(before[astern], 1.0 - 20.0 / 30.0, atol=1e-5)  # the south edge, 20 m astern
    chart.update(batch, np.array([0]))
    after = chart.depth(batch, np.array([0]), 24, 30.0)[0]
    np.testing.assert_allclose(after[ahead], 1.0 - 17.0 / 30.0, atol=1e-5)  # the buoy the fan has shown
    np.testing.assert_allclose(after[astern], before[astern])  # the buoy astern is outside the fan: unknown
    whole = ring_depth(batch, np.array([0]), 24, 30.0, (batch.worlds.circles, batch.worlds.segments))[0]
    np.testing.assert_allclose(whole[[ahead, astern]], [1.0 - 17.0 / 30.0, 1.0 - 12.0 / 30.0], atol=1e-5)


def test_seen_chart_takes_in_a_polygon_whole_once_one_edge_returns():
    wall = np.array([[39.0, 60.0], [39.0, 90.0], [41.0, 90.0], [41.0, 60.0]])  # across the bow, 19 m ahead
    world = _world([], (130.0, 75.0))
    world.polygons = [wall]
    batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)
    batch.reset(seeds=[0])
    batch.set_world(0, world)
    chart = SeenChart(1)
    chart.update(batch, np.array([0]))
    assert chart.polygons[0] == {0}
    _, segments = chart.obstacles(batch, np.array([0]))
    known = segments[0][segments[0, :, 0] < 1e6]
    assert len(known) == len(wall) + 4  # all four edges, the far one too, and the chart's edges
    assert any(np.allclose(seg, [41.0, 90.0, 41.0, 60.0]) for seg in known)  # the far side no ray reached


def _sail(batch: USVNavBatch, choose) -> str:
    for _ in range(300):
        _, _, term, trunc, info = batch.step(np.array([choose()]))
        if term[0] or trunc[0]:
            return str(info["outcome"][0])
    raise AssertionError("episode did not end")


def test_teacher_steers_round_an_obstacle_that_sailing_straight_hits():
    world = _world([[50.0, 75.0, 6.0], [80.0, 60.0, 5.0]], (130.0, 75.0))
    outcomes = {}
    teacher = MPCTeacher()
    for name, choose in (("straight", lambda: AMIDSHIPS),
                         ("teacher", lambda: int(teacher.actions(batch)[0]))):
        batch = USVNavBatch(OPEN_WATER, 1, seeds=[0], autoreset=False)
        batch.reset(seeds=[0])
        batch.set_world(0, world)
        outcomes[name] = _sail(batch, choose)
    assert outcomes == {"straight": "collision", "teacher": "success"}


def test_margin_loss_on_a_hand_made_q():
    q = torch.tensor([[1.0, 2.0, 0.5], [1.0, 2.0, 0.5], [1.0, 2.0, 0.5], [0.0, 0.0, 0.0]])
    teacher = torch.tensor([1, 0, -1, 2])
    loss = margin_loss(q, teacher, margin=0.8)
    # a_E = 1 leads by 1.0 > 0.8: 0; a_E = 0: max(1, 2.8, 1.3) − 1; no label: 0; a tie: the margin
    torch.testing.assert_close(loss, torch.tensor([0.0, 1.8, 0.0, 0.8]))


def test_imitation_term_teaches_the_net_the_teachers_commands():
    """Rewards carry nothing here: only the margin term can make the greedy command follow the label
    (the label is the input that is set among the first 13)."""
    rng = np.random.default_rng(0)
    lanes, obs_size = 8, 16
    net = build_net("uanoa", NetConfig(prev_action=True))
    target = build_net("uanoa", NetConfig(prev_action=True))
    hidden = net.initial_hidden(1).shape[-1]
    replay = SequenceReplay(capacity_steps=200, lanes=lanes, obs_size=obs_size, hidden_size=hidden)
    for t in range(200):
        label = rng.integers(0, 13, lanes)
        obs = rng.random((lanes, obs_size), dtype=np.float32) * 0.1
        obs[np.arange(lanes), label] = 1.0
        replay.add(obs, np.zeros((lanes, hidden), np.float32), rng.integers(0, 13, lanes), np.zeros(lanes, np.float32),
                   np.zeros(lanes, np.float32), np.arange(lanes) + lanes * (t // 20), np.full(lanes, t % 20),
                   label)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    agreement = []
    for _ in range(300):
        batch = replay.sample(rng, 32, 2, 6, 1)
        loss, stats = sequence_loss(net, target, batch, 0.99, True, 1, imitation_weight=1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        agreement.append(stats["teacher_agreement"])
    assert np.mean(agreement[:10]) < 0.25 and np.mean(agreement[-20:]) > 0.8


@pytest.mark.parametrize("label_lanes, seen_only", [(4, False), (0, False), (2, True)])
def test_rollout_labels_its_steps_and_the_teacher_steers_the_episodes_it_drives(label_lanes, seen_only):
    lanes = 4
    rollout = Rollout("primary", lanes, 0, RewardWeights(), build_net("uanoa", NetConfig(prev_action=True)),
                      1, np.random.default_rng(0), teacher=MPCTeacher(), label_lanes=label_lanes,
                      seen_only=seen_only)
    driven_steps, finished, fresh, charted_steps = 0, [], 0, 0
    for _ in range(120):
        driven = rollout.driven.copy()
        taken, ended = rollout.step(epsilon=1.0, teacher_drive=1.0)  # the net's own steps are all random
        labelled = taken.teacher_actions >= 0
        np.testing.assert_array_equal(labelled, (np.arange(lanes) < label_lanes) | driven)
        assert (taken.teacher_actions[labelled] < 13).all()
        np.testing.assert_array_equal(taken.actions[driven], taken.teacher_actions[driven])
        driven_steps += int(driven.sum())
        finished += ended
        if seen_only:  # the chart starts afresh with each episode and grows with what the fans show
            restarted = rollout.episode_step == 0
            assert not any(rollout.chart.circles[i] or rollout.chart.polygons[i] for i in np.flatnonzero(restarted))
            fresh += int(restarted.sum())
            charted_steps += sum(bool(c) for c in rollout.chart.circles)
    assert driven_steps > 100
    assert {e.teacher_driven for e in finished} == {False, True}  # first episodes random, then the teacher's
    assert any(e.outcome == "success" for e in finished if e.teacher_driven)
    if seen_only:
        assert charted_steps > 0 and fresh > 0


def test_label_lanes_out_of_range_is_refused_with_the_fix():
    from policies.train import TrainConfig, config_problem

    assert "--label-lanes" in config_problem(TrainConfig(label_lanes=65, lanes=64, imitation_weight=1.0))
    assert "--imitation-weight" in config_problem(TrainConfig(teacher_seen_only=True))  # no teacher asked for
    assert config_problem(TrainConfig(label_lanes=8, imitation_weight=1.0, teacher_seen_only=True)) is None


def _script(name: str):
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, f"scripts/{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_teacher_json_pairs_with_an_evaluation_on_the_same_maps(tmp_path, capsys):
    """teacher_ceiling --json-dir writes uanoa-eval's shape; paired_outcomes sets the two side by side."""
    from policies.evaluate import main as eval_main
    assert _script("teacher_ceiling").main(["--episodes", "4", "--seed", "7", "--scenarios", "advanced",
                                            "--json-dir", str(tmp_path / "teacher")]) == 0
    teacher = json.loads((tmp_path / "teacher" / "advanced.json").read_text())
    assert [e["seed"] for e in teacher["episodes"]] == [7, 8, 9, 10]
    assert teacher["success_rate"] == sum(e["outcome"] == "success" for e in teacher["episodes"]) / 4
    assert eval_main(["--policy", "random", "--scenario", "advanced", "--episodes", "4", "--seed", "7",
                      "--json", str(tmp_path / "random.json")]) == 0
    capsys.readouterr()
    paired = _script("paired_outcomes")
    assert paired.main([str(tmp_path / "teacher" / "advanced.json"), str(tmp_path / "random.json"),
                        "--names", "teacher", "random"]) == 0
    table = capsys.readouterr().out
    random_run = json.loads((tmp_path / "random.json").read_text())["episodes"]
    only_teacher = [e for e, r in zip(teacher["episodes"], random_run)
                    if e["outcome"] == "success" and r["outcome"] != "success"]
    assert f"| teacher arrives | {teacher['success_rate'] * 4 - len(only_teacher):.0f} | {len(only_teacher)} |" in table
    row = next(line for line in table.splitlines() if "that only teacher sails" in line)
    assert sum(int(c) for c in row.split("|")[2:-1]) == len(only_teacher)  # every such map's ending counted
    # files on different seeds, or without records, are refused with the fix named
    assert eval_main(["--policy", "random", "--scenario", "advanced", "--episodes", "3", "--seed", "7",
                      "--json", str(tmp_path / "short.json")]) == 0
    assert paired.main([str(tmp_path / "random.json"), str(tmp_path / "short.json")]) == 2
    (tmp_path / "bare.json").write_text(json.dumps({"success_rate": 0.5}))
    assert paired.main([str(tmp_path / "bare.json"), str(tmp_path / "random.json")]) == 2
    err = capsys.readouterr().err
    assert "same --episodes and --seed" in err and "uanoa-eval --json" in err


def test_the_onboard_chart_plans_on_the_returns_alone_and_one_chart_is_asked_for():
    """--onboard's chart holds circles only where the fan returned, and its plans' scores rise behind them."""
    module = _script("teacher_ceiling")
    env = USVNavBatch("advanced", 2, seeds=[3, 4], autoreset=False)
    env.reset(seeds=[3, 4])
    chart = module.OnboardChart(env, memory_steps=5)
    for _ in range(6):
        chart.update(env, np.arange(2))
        env.step(np.full(2, 6))
    circles, segments = chart.obstacles(env, np.arange(2))
    real = circles[..., 2] > 0
    assert circles.shape == (2, 5 * 13, 3) and segments.shape == (2, 1, 4)
    assert real.sum() == np.isfinite(chart.points.points_ne_m[..., 0]).sum()  # one circle per remembered return
    ends = env.worlds.goal_ne_m[:1] + np.array([[-30.0, -30.0]])
    assert chart.goal_field(env, 0).at(ends)[0] >= np.hypot(30.0, 30.0) - 3.0
    with pytest.raises(SystemExit):
        module.main(["--episodes", "1", "--seen-only", "--onboard"])
