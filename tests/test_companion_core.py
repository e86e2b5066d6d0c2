"""The companion core against a fake vehicle: encoder parity, engagement rules, failsafes, missions,
sysid handling and release on every kind of exit."""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from companion import cli
from companion.controller import CompanionConfig
from companion_fakes import HOLD, MANUAL, FakeLink, FakeVehicle, FixedPolicy, Harness, SeekGoalPolicy
from policies.agents import NetConfig, QPolicy, build_net
from sim.vector_env import RUDDER_ACTIONS_DEG, USVNavBatch

torch.set_num_threads(1)


def _steering(msgs) -> list:
    return [m for m in msgs if m.chan1_raw not in (0, 65535)]


def _is_release(m) -> bool:
    """0 on the companion's channels (ch1 steering, ch3 throttle), the others left: ch8 is the mode switch."""
    left = (2, 4, 5, 6, 7, 8)
    return (m.chan1_raw, m.chan3_raw) == (0, 0) and all(getattr(m, f"chan{i}_raw") == 65535 for i in left)


def _engaged_harness(cfg=CompanionConfig(), policy=None, moving=False) -> Harness:
    h = Harness(cfg, policy)
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.armed = True
    h.vehicle.moving = moving
    h.run(2.0)
    assert h.companion.engaged, h.companion._ready(h.clock.now())
    return h


# ------------------------------------------------------------------------------------ encoder parity
NOISE_FREE = """
name = "parity"
step_limit = 50
[start]
north_m = 20.0
east_m = 20.0
heading_deg = 40.0
[goal]
north_m = 110.0
east_m = 95.0
[[obstacles.circles]]
north_m = 40.0
east_m = 38.0
radius_m = 4.0
[[obstacles.polygons]]
vertices_ne_m = [[30.0, 45.0], [36.0, 45.0], [36.0, 52.0]]
"""


def test_companion_and_env_encode_the_same_situation_identically(tmp_path: Path):
    scenario = tmp_path / "parity.toml"
    scenario.write_text(NOISE_FREE)
    env = USVNavBatch(str(scenario), 1, seeds=[0])
    env.reset()
    for a in (8, 8, 6):  # a few steps so that the obstacles are in view at an angle
        env.step(np.array([a]))
    eta, ranges, goal = env.state.eta[0].copy(), env.ranges_m[0].copy(), env.worlds.goal_ne_m[0].copy()
    assert np.isfinite(ranges).sum() >= 2
    net_cfg = NetConfig()
    torch.manual_seed(0)
    qpolicy = QPolicy("uanoa", build_net("uanoa", net_cfg), net_cfg)

    vehicle = FakeVehicle()
    vehicle.ne, vehicle.heading, vehicle.ranges_m = eta[:2], float(eta[2]), ranges
    vehicle.mission = [tuple(goal)]
    vehicle.armed = True
    h = Harness(CompanionConfig(), qpolicy, vehicle)
    h.run(1.5)
    assert h.companion.engaged
    obs_companion = h.companion.last_observation
    np.testing.assert_allclose(obs_companion, env.obs[0], atol=1e-3)
    # and the same network acts the same on both
    a_env, _ = qpolicy.act(env.obs[:1], qpolicy.initial_state(1))
    a_comp, _ = qpolicy.act(obs_companion[None], qpolicy.initial_state(1))
    assert int(a_env[0]) == int(a_comp[0])


# ---------------------------------------------------------------------------------- output format
def test_override_carries_rudder_and_cruise_throttle_at_20_hz_and_leaves_other_channels():
    policy = FixedPolicy(action=9)  # +15°
    h = _engaged_harness(policy=policy)
    start = len(h.link.sent)
    h.run(2.0)
    ov = h.link.of_type("RC_CHANNELS_OVERRIDE", start)
    assert len(ov) >= 2.0 * 10 * 1.5  # well above the 10 Hz that RC_OVERRIDE_TIME needs
    m = ov[-1]
    assert (m.target_system, m.target_component) == (1, 1)
    assert m.chan1_raw == round(1530 + 0.5 * 470)  # 15° through the 30 µs dead zone
    assert m.chan3_raw == round(1530 + 0.2767 * 470)  # CRUISE_THROTTLE 27.67 %
    assert all(getattr(m, f"chan{i}_raw") == 65535 for i in (2, 4, 5, 6, 7, 8))
    assert all(getattr(m, f"chan{i}_raw") == 0 for i in range(9, 19))
    names = {bytes(x.name).rstrip(b"\0").decode() if isinstance(x.name, bytes) else x.name
             for x in h.link.of_type("NAMED_VALUE_FLOAT", start)}
    assert names == {"rudder", "near_rng"}
    assert RUDDER_ACTIONS_DEG[9] == 15.0


def test_decisions_every_half_second_and_memory_reset_on_engagement():
    policy = FixedPolicy()
    h = _engaged_harness(policy=policy)
    n0, resets0 = len(policy.observations), policy.resets
    h.run(5.0)
    assert len(policy.observations) - n0 == pytest.approx(10, abs=1)
    assert policy.resets == resets0


# ------------------------------------------------------------------------------------- engagement
def test_nothing_is_sent_to_the_sticks_before_the_boat_is_armed_in_manual():
    h = Harness()
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.mode = HOLD
    h.vehicle.armed = True
    h.run(3.0)
    h.vehicle.mode, h.vehicle.armed = MANUAL, False
    h.run(3.0)
    assert h.link.of_type("RC_CHANNELS_OVERRIDE") == []
    assert all(m.command not in (176, 400) for m in h.link.of_type("COMMAND_LONG"))  # no --arm: no commands
    h.vehicle.armed = True
    h.deliver(h.vehicle.heartbeat())
    assert h.companion.engaged and _steering(h.link.of_type("RC_CHANNELS_OVERRIDE"))


def test_a_mode_change_releases_every_channel_within_one_decision_period():
    h = _engaged_harness()
    start = len(h.link.sent)
    h.vehicle.mode = HOLD
    t_change = h.clock.now()
    h.deliver(h.vehicle.heartbeat())
    h.run(0.5)
    ov = h.link.of_type("RC_CHANNELS_OVERRIDE", start)
    assert ov and _is_release(ov[0]) and not _steering(ov)
    first = next(i for i in range(start, len(h.link.sent)) if h.link.sent[i][1].get_type() == "RC_CHANNELS_OVERRIDE")
    assert first == start  # sent straight away, while handling the heartbeat
    assert h.clock.now() - t_change <= 0.5 + 1e-9
    assert not h.companion.engaged
    texts = [m.text for m in h.link.of_type("STATUSTEXT", start)]
    assert any("disengaged" in t and "HOLD" in t for t in texts)
    # the pilot hands back: MANUAL again → steering again
    h.vehicle.mode = MANUAL
    h.deliver(h.vehicle.heartbeat())
    assert h.companion.engaged


@pytest.mark.parametrize("goal_north_m, simulator, complete", [(13.0, True, True), (30.0, True, False),
                                                               (13.0, False, False)])
def test_hold_just_short_of_the_last_waypoint_is_the_missions_end(goal_north_m, simulator, complete):
    """The simulator holds the boat at its goal, by its true position, while the companion's filtered one
    may be a few metres short of the radius (10 m here): that HOLD ends the mission, a HOLD far off is a
    pilot's, and so is any HOLD on a real boat (no SIM_SPEEDUP)."""
    vehicle = FakeVehicle()
    if simulator:
        vehicle.params["SIM_SPEEDUP"] = 1.0
    h = Harness(CompanionConfig(), vehicle=vehicle)
    h.vehicle.mission = [(goal_north_m, 0.0)]
    h.vehicle.armed = True
    h.run(2.0)
    assert h.companion.engaged
    start = len(h.link.sent)
    h.vehicle.mode = HOLD
    h.deliver(h.vehicle.heartbeat())
    h.run(0.5)
    texts = [m.text for m in h.link.of_type("STATUSTEXT", start)]
    assert not h.companion.engaged and h.companion.goals.finished == complete, texts
    assert any("goal reached (1/1)" in t for t in texts) == complete
    assert any("disengaged: mode HOLD" in t for t in texts) != complete
    h.vehicle.mode = MANUAL  # after the mission's end nothing is left to steer to
    h.deliver(h.vehicle.heartbeat())
    assert h.companion.engaged != complete


def test_disarming_releases_too_and_arm_flag_arms_only_once():
    h = Harness(CompanionConfig(arm=True))
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.mode = HOLD
    h.run(4.0)
    assert h.vehicle.armed and h.vehicle.mode == MANUAL and h.companion.engaged
    start = len(h.link.sent)
    h.vehicle.armed = False
    h.deliver(h.vehicle.heartbeat())
    h.run(4.0)
    ov = h.link.of_type("RC_CHANNELS_OVERRIDE", start)
    assert _is_release(ov[0]) and not _steering(ov)
    assert not h.vehicle.armed  # the pilot disarmed: the companion does not arm again
    assert all(m.command != 400 for m in h.link.of_type("COMMAND_LONG", start))


@pytest.mark.parametrize("abort", ["refused", "pilot_holds"])
def test_arm_flag_gives_up_rather_than_undo_the_pilot_or_insist(abort):
    h = Harness(CompanionConfig(arm=True))
    h.vehicle.mission, h.vehicle.mode, h.vehicle.refuse_arm = [(200.0, 0.0)], HOLD, True
    h.run(2.5)
    assert h.vehicle.mode == MANUAL and not h.vehicle.armed  # MANUAL selected, the arming refused
    if abort == "pilot_holds":
        h.vehicle.mode = HOLD  # the pilot aborts before the boat is armed
        h.run(3.0)
        assert h.vehicle.mode == HOLD  # not taken back to MANUAL
        why = "--arm gave up: mode changed to HOLD"
    else:
        h.run(12.0)
        why = "--arm gave up: not armed after 10 tries"
    start = len(h.link.sent)
    h.run(3.0)
    arming = [m for m in h.link.of_type("COMMAND_LONG") if m.command == 400]
    assert len(arming) <= 10 and not any(m.command in (176, 400) for m in h.link.of_type("COMMAND_LONG", start))
    assert any(m.text == "UANOA: " + why for m in h.link.of_type("STATUSTEXT")), why
    assert not h.companion.engaged


# --------------------------------------------------------------------------------------- failsafes
@pytest.mark.parametrize("lost", ["ranges", "position"])
def test_stale_sensor_failsafe_centres_the_rudder_holds_releases_and_waits_for_the_pilot(lost):
    h = _engaged_harness()
    start = len(h.link.sent)
    setattr(h.vehicle, f"send_{lost}", False)
    t_lost = h.clock.now()
    h.run(1.0)
    sent = [m for _, m in h.link.sent[start:]]
    kinds = [m.get_type() for m in sent]
    i_centre = next(i for i, m in enumerate(sent) if kinds[i] == "RC_CHANNELS_OVERRIDE" and m.chan1_raw == 1500
                    and m.chan3_raw == 1500)
    i_hold = next(i for i, m in enumerate(sent) if kinds[i] == "COMMAND_LONG" and m.command == 176 and m.param2 == HOLD)
    i_rel = next(i for i, m in enumerate(sent) if kinds[i] == "RC_CHANNELS_OVERRIDE" and _is_release(m))
    assert i_centre < i_hold < i_rel
    assert not _steering([m for k, m in zip(kinds[i_rel:], sent[i_rel:]) if k == "RC_CHANNELS_OVERRIDE"])
    word = "rangefinder" if lost == "ranges" else "position"
    assert any(word in m.text and "failsafe" in m.text for m in sent if m.get_type() == "STATUSTEXT")
    assert h.companion.failsafes == 1 and not h.companion.engaged
    assert h.vehicle.mode == HOLD
    # the failsafe fired between 0.5 s and 0.6 s (two sensor periods) after the last message
    fs_time = next(t for t, text in h.companion.events if "failsafe" in text)
    assert 0.5 <= fs_time - t_lost <= 0.65
    # sensors back, still HOLD: stands by; pilot selects MANUAL: steers again
    setattr(h.vehicle, f"send_{lost}", True)
    h.run(1.0)
    assert not h.companion.engaged
    h.vehicle.mode = MANUAL
    h.deliver(h.vehicle.heartbeat())
    assert h.companion.engaged


@pytest.mark.parametrize("arm", [False, True])
def test_a_companion_started_on_a_boat_armed_in_manual_waits_for_the_pilot_unless_asked_to_arm(arm):
    """A restart (systemd after a crash, the autopilot's cable plugged back in) must not take the helm back
    from a pilot who has the boat on the radio: it stands by until MANUAL is selected again. ``--arm``
    (the companion starts the boat itself) engages at once."""
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], True
    h = Harness(CompanionConfig(arm=arm), vehicle=vehicle, heard_disarmed=False)
    h.run(3.0)
    assert h.companion.engaged == arm
    if arm:
        return
    assert not _steering(h.link.of_type("RC_CHANNELS_OVERRIDE"))
    assert any(m.text == "UANOA: armed in MANUAL at start: standing by" for m in h.link.of_type("STATUSTEXT"))
    h.vehicle.mode = HOLD
    h.run(1.0)
    assert not h.companion.engaged
    h.vehicle.mode = MANUAL
    h.run(1.0)
    assert h.companion.engaged


def test_a_vehicle_whose_heartbeat_stops_is_given_up_after_three_seconds_and_counted_as_a_failsafe():
    """Sensors still stream, heartbeats stop (an autopilot whose main loop hangs): steering on would
    command a vehicle that may not obey, so the companion stops after VEHICLE_TIMEOUT_S."""
    h = _engaged_harness()
    h.vehicle.send_heartbeat = False
    h.run(2.0)
    assert h.companion.engaged
    h.run(2.0)
    texts = [t for _, t in h.companion.events]
    assert not h.companion.engaged and h.companion.failsafes == 1
    assert any("vehicle heartbeat lost" in t for t in texts), texts


def test_a_paused_companion_reads_the_frames_that_came_meanwhile_before_judging_them_stale():
    """A loaded onboard computer pauses the process for 0.7 s while the vehicle keeps sending: the next
    pass handles the backlog (ATTITUDE first, the fresh fan behind it) before the failsafe check."""
    h = _engaged_harness()
    h.clock.advance(0.7)
    h.vehicle.advance(0.7)
    h.link.inbox.extend(h.vehicle.sensors(h.clock.now()))  # attitude, position, then the fan
    cli.run(h.companion, h.link, h.clock, max_passes=1)
    assert h.companion.engaged and h.companion.failsafes == 0 and not h.link.inbox
    h.clock.advance(0.7)  # a real outage: nothing arrives
    cli.run(h.companion, h.link, h.clock, max_passes=1)
    assert not h.companion.engaged and h.companion.failsafes == 1


def _freeze_whole_machine(h, freeze_s: float, vehicle_resumes: bool) -> None:
    """The next receive returns after ``freeze_s`` with nothing: vehicle and companion stood still
    together. Then the vehicle's next frames come (``vehicle_resumes``; the fan before the position, and
    no heartbeat yet) or nothing ever does."""
    calls = {"n": 0}

    def recv(timeout_s: float):
        calls["n"] += 1
        if calls["n"] == 1:
            h.clock.advance(freeze_s)
            return None
        if calls["n"] == 2 and vehicle_resumes:
            h.vehicle.advance(0.02)
            h.link.inbox.extend(reversed(h.vehicle.sensors(h.clock.advance(0.02))))
        if h.link.inbox:
            return h.link.inbox.popleft()
        h.clock.advance(timeout_s)
        return None

    h.link.recv = recv


@pytest.mark.parametrize("freeze_s", [0.7, 3.5])
def test_a_pause_of_the_whole_machine_waits_for_the_vehicles_next_frames_before_judging_them_stale(freeze_s):
    """Under SITL the vehicle stands still with the companion: after the freeze the last fan is old by the
    freeze, but nothing new could have come yet. The pass waits for the next fan and position, deciding
    only once both are in, instead of failsafing. After 3.5 s the heartbeat is also older than its 3 s
    limit, and that silence is excused too."""
    h = _engaged_harness()
    _freeze_whole_machine(h, freeze_s, vehicle_resumes=True)
    cli.run(h.companion, h.link, h.clock, max_passes=1)
    assert h.companion.engaged and h.companion.failsafes == 0


def _freeze_inside(h, freeze_s: float, where: str | int) -> dict:
    """The whole machine stands still for ``freeze_s`` inside the companion's first ``where`` ("tick":
    the timed work, after its judgement; "handle": amid a backlog of frames that came before the pause),
    or inside receive number ``where`` (an int: the pause falls while it hands over a frame that was
    already waiting). Then the vehicle's next frames come, the fan before the position. Returns the
    state: ``resumed`` once they came."""
    state = {"frozen": False, "resumed": False, "receives": 0}

    def freeze() -> None:
        if not state["frozen"]:
            state["frozen"] = True
            h.clock.advance(freeze_s)

    if isinstance(where, str):
        original = getattr(h.companion, where)

        def frozen(*args, **kwargs):
            result = original(*args, **kwargs)
            freeze()
            return result

        setattr(h.companion, where, frozen)

    def recv(timeout_s: float):
        state["receives"] += 1
        if state["receives"] == where:
            freeze()
        if h.link.inbox:
            return h.link.inbox.popleft()
        if state["frozen"] and not state["resumed"]:
            state["resumed"] = True
            h.vehicle.advance(0.02)
            h.link.inbox.extend(reversed(h.vehicle.sensors(h.clock.advance(0.02))))
            return h.link.inbox.popleft()
        h.clock.advance(timeout_s)
        return None

    h.link.recv = recv
    return state


@pytest.mark.parametrize("where", ["tick", "handle"])
def test_a_pause_of_the_whole_machine_inside_a_pass_is_seen_before_the_next_judgement(where):
    """A pause that falls in the timed work or amid the backlog, not in the wait for a message (seen on
    CI: a SIGSTOP of both processes ended in a failsafe on an 8 s old fan), is recovered from as one in
    the wait is."""
    h = _engaged_harness()
    if where == "handle":  # attitude, the fan, then the position: the fan must not be judged on the old one
        h.vehicle.advance(0.02)
        attitude, position, fan = h.vehicle.sensors(h.clock.advance(0.02))
        h.link.inbox.extend([attitude, fan, position])
    _freeze_inside(h, 3.5, where)
    cli.run(h.companion, h.link, h.clock, max_passes=3)
    assert h.companion.engaged and h.companion.failsafes == 0


@pytest.mark.parametrize("frozen_receive", [1, 2])
def test_a_pause_inside_the_receive_of_a_waiting_frame_does_not_age_that_frame(frozen_receive):
    """The frames (attitude, fan, position) were waiting before the whole machine stood still, and the
    pause falls inside the receive that hands one of them over (the pass's first receive, or one amid
    the backlog; seen on CI as a failsafe on an 8 s old position, with no pause logged). The fan is
    judged as of before the pause, not against a position aged by it, and the pass recovers."""
    h = _engaged_harness()
    h.vehicle.advance(0.02)
    attitude, position, fan = h.vehicle.sensors(h.clock.advance(0.02))
    h.link.inbox.extend([attitude, fan, position] if frozen_receive == 2 else [fan, attitude, position])
    state = _freeze_inside(h, 3.5, frozen_receive)
    cli.run(h.companion, h.link, h.clock, max_passes=3)
    assert h.companion.engaged and h.companion.failsafes == 0
    assert state["resumed"]


def test_a_pause_of_the_whole_machine_still_failsafes_when_no_frame_follows():
    h = _engaged_harness()
    _freeze_whole_machine(h, 0.7, vehicle_resumes=False)
    t0 = h.clock.now()
    cli.run(h.companion, h.link, h.clock, max_passes=1)
    assert not h.companion.engaged and h.companion.failsafes == 1
    assert h.clock.now() - t0 == pytest.approx(0.7 + h.companion.cfg.sensor_stale_s, abs=0.03)


def test_failsafe_stays_latched_while_the_mode_never_left_manual():
    h = _engaged_harness()
    h.vehicle.ignore_mode_commands = True  # HOLD refused: the vehicle stays in MANUAL
    h.vehicle.send_ranges = False
    h.run(1.0)
    assert h.vehicle.mode == MANUAL and not h.companion.engaged
    h.vehicle.send_ranges = True
    h.run(2.0)
    assert not h.companion.engaged
    h.vehicle.mode = HOLD
    h.run(1.1)
    h.vehicle.mode = MANUAL
    h.run(1.1)
    assert h.companion.engaged


# ----------------------------------------------------------------------------------------- missions
def test_a_three_waypoint_mission_is_sailed_in_order_then_hold():
    h = Harness(CompanionConfig(arm=True), SeekGoalPolicy())
    h.vehicle.mission = [(40.0, 0.0), (40.0, 40.0), (0.0, 40.0)]
    h.vehicle.moving = True
    h.run(60.0, dt_s=0.02)
    texts = [t for _, t in h.companion.events]
    reached = [t for t in texts if "reached" in t]
    assert reached[:3] == ["WP 1 reached (1/3)", "WP 2 reached (2/3)", "WP 3 reached (3/3)"], texts
    assert any("mission complete" in t for t in texts)
    assert h.vehicle.mode == HOLD and not h.companion.engaged
    ov = h.link.of_type("RC_CHANNELS_OVERRIDE")
    assert _is_release(ov[-1])


def test_a_finished_mission_uploaded_again_by_a_ground_station_is_sailed_again():
    h = Harness(CompanionConfig(), SeekGoalPolicy())
    h.vehicle.mission, h.vehicle.armed, h.vehicle.moving = [(40.0, 0.0)], True, True
    h.run(20.0, dt_s=0.02)
    assert h.companion.goals.finished and h.vehicle.mode == HOLD
    h.vehicle.ne[:] = 0.0  # back at the start, the same mission is uploaded again
    h.run(25.0, dt_s=0.05)  # a poll of the unchanged mission does not restart it
    assert h.companion.goals.finished
    h.deliver(h.vehicle.make("mission_ack", 255, 190, 0, 0))  # the vehicle's ACCEPTED to the ground station
    h.run(1.0)
    assert not h.companion.goals.finished and h.companion.goals.index == 0
    h.vehicle.mode = MANUAL
    h.run(1.0)
    assert h.companion.engaged


def test_a_new_mission_is_read_and_restarts_the_goals():
    h = _engaged_harness()
    assert h.companion.goals.current.seq == 1
    h.deliver(h.vehicle.make("mission_current", 1, 1, 0, 0))
    h.vehicle.mission = [(0.0, 80.0), (80.0, 80.0)]
    h.deliver(h.vehicle.make("mission_current", 0, 2, 0, 0))
    h.run(1.0)
    np.testing.assert_allclose(h.companion.goals.current_ne(), [0.0, 80.0], atol=0.05)
    assert len(h.companion.goals) == 2 and h.companion.engaged


def test_an_edited_mission_keeps_the_waypoints_already_reached_and_a_cleared_one_is_noticed_at_once():
    h = Harness(CompanionConfig(arm=True), SeekGoalPolicy())
    h.vehicle.mission = [(40.0, 0.0), (40.0, 40.0)]
    h.vehicle.moving = True
    h.deliver(h.vehicle.make("mission_current", 1, 2, 0, 0))
    for _ in range(60):
        h.run(0.5, dt_s=0.02)
        if h.companion.goals is not None and h.companion.goals.index:
            break
    assert h.companion.goals.index == 1 and h.companion.engaged  # WP 1 reached, sailing to WP 2
    decisions = h.companion.runtime.decisions
    h.vehicle.mission = [(40.0, 0.0), (40.0, 40.0), (0.0, 40.0)]  # a GCS appends a waypoint
    h.deliver(h.vehicle.make("mission_current", 2, 3, 0, 0))
    h.run(1.0, dt_s=0.02)
    assert len(h.companion.goals) == 3 and h.companion.goals.index == 1  # still to WP 2, not back to WP 1
    assert h.companion.runtime.decisions > decisions and h.companion.engaged
    h.vehicle.mission = []  # cleared: ArduPilot's MISSION_CURRENT counts 0 items (home left out)
    h.deliver(h.vehicle.make("mission_current", 0, 0, 1, 0))
    h.run(1.0, dt_s=0.02)
    assert not h.companion.engaged and h.vehicle.mode == HOLD  # stopped as at the mission's end
    assert any("mission cleared, HOLD" in t for _, t in h.companion.events)


def test_an_edit_that_keeps_the_goal_keeps_the_policys_memory_and_one_that_leaves_nothing_ends_the_mission():
    h = _engaged_harness()
    h.vehicle.mission = [(200.0, 0.0), (200.0, 200.0)]
    resets = []
    h.companion.runtime.reset = lambda: resets.append(h.clock.now())
    h.deliver(h.vehicle.make("mission_current", 1, 1, 0, 0))
    h.deliver(h.vehicle.make("mission_current", 1, 2, 0, 0))  # a waypoint appended: the goal stays WP 1
    h.run(1.0)
    assert len(h.companion.goals) == 2 and h.companion.engaged and not resets
    h.companion.goals.advance()  # as if WP 1 had been reached
    h.vehicle.mission = [(200.0, 0.0)]  # the unreached WP 2 deleted: nothing is left to sail
    h.deliver(h.vehicle.make("mission_current", 1, 1, 0, 0))
    h.run(1.0)
    assert not h.companion.engaged and h.vehicle.mode == HOLD  # stopped as at the mission's end
    assert any("mission complete, HOLD" in t for _, t in h.companion.events)


def test_goal_from_the_command_line_overrides_the_mission():
    from sim.geodesy import DEFAULT_ORIGIN

    lat, lon = DEFAULT_ORIGIN.to_latlon(30.0, -20.0)
    h = Harness(CompanionConfig(goal_latlon=(lat, lon)))
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.armed = True
    h.run(2.0)
    assert h.companion.engaged
    np.testing.assert_allclose(h.companion.goals.current_ne(), [30.0, -20.0], atol=0.02)
    assert h.link.of_type("MISSION_REQUEST_LIST") == []


# ------------------------------------------------------------------------------------------- sysid
def _vehicle_with_gcs_sysid(name: str, value: float) -> FakeVehicle:
    """A vehicle whose override sysid parameter has ``name``: SYSID_MYGCS, or MAV_GCS_SYSID from ArduPilot 4.7."""
    v = FakeVehicle()
    del v.params["SYSID_MYGCS"]
    v.params[name] = value
    v.mission, v.armed = [(200.0, 0.0)], True
    return v


@pytest.mark.parametrize("name", ["SYSID_MYGCS", "MAV_GCS_SYSID"])
def test_companion_sends_as_the_vehicles_sysid_mygcs(name):
    h = Harness(CompanionConfig(), vehicle=_vehicle_with_gcs_sysid(name, 42.0))
    h.run(2.0)
    srcs = {src for src, m in h.link.sent if m.get_type() == "RC_CHANNELS_OVERRIDE"}
    assert srcs == {(42, 191)}


@pytest.mark.parametrize("name", ["SYSID_MYGCS", "MAV_GCS_SYSID"])
def test_a_sysid_the_vehicle_ignores_is_reported_with_the_parameter_to_set(caplog, name):
    h = Harness(CompanionConfig(sysid=7), vehicle=_vehicle_with_gcs_sysid(name, 255.0))
    with caplog.at_level("WARNING"):
        h.run(2.0)
    assert any(m.text == f"UANOA: set {name}=7 (is 255)" for m in h.link.of_type("STATUSTEXT"))
    assert any(f"{name}=7" in r.getMessage() and "--sysid 255" in r.getMessage() for r in caplog.records)


def test_heartbeat_identifies_an_onboard_controller():
    h = Harness()
    h.run(1.5)
    hb = h.link.of_type("HEARTBEAT")
    assert hb and (hb[0].type, hb[0].autopilot) == (18, 8)
    assert {src[1] for src, _ in h.link.sent} == {191}
    ids = {int(m.param1) for m in h.link.of_type("COMMAND_LONG") if m.command == 511}
    assert {33, 30, 0} <= ids and 330 not in ids  # OBSTACLE_DISTANCE is the sensor's, not asked of the autopilot


# ------------------------------------------------------------------------------------------- exits
class LiveFakeLink(FakeLink):
    """A FakeLink on wall time for ``cli.main``: answers what was sent and streams the vehicle's
    messages; once steering has started it ends the process the way ``exit`` says."""

    def __init__(self, exit_how: str) -> None:
        super().__init__()
        self.vehicle = FakeVehicle()
        self.vehicle.mission = [(200.0, 0.0)]  # armed by the pilot after the first heartbeat
        self.exit_how = exit_how
        self._answered = 0
        self._queue: list = []
        self._k = 0
        self.closed = False

    def recv(self, timeout_s: float):
        import time

        while self._answered < len(self.sent):
            self._queue += self.vehicle.answer(self.sent[self._answered][1])
            self._answered += 1
        if _steering(self.of_type("RC_CHANNELS_OVERRIDE")):
            if self.exit_how == "sigterm":
                os.kill(os.getpid(), signal.SIGTERM)
            elif self.exit_how == "keyboard":
                raise KeyboardInterrupt
            else:
                raise RuntimeError("boom")
        if self._queue:
            return self._queue.pop(0)
        time.sleep(0.002)
        self._k += 1
        if self._k % 20 == 0:
            heartbeat = self.vehicle.heartbeat()
            self.vehicle.armed = True
            return heartbeat
        return self.vehicle.sensors(self._k * 0.01)[self._k % 3]

    def close(self) -> None:
        self.closed = True


@pytest.mark.parametrize("exit_how,code", [("keyboard", 0), ("sigterm", 0), ("exception", 1)])
def test_every_way_out_releases_the_channels(monkeypatch, exit_how, code):
    links = []

    def make_link(*args, **kw):
        links.append(LiveFakeLink(exit_how))
        return links[-1]

    monkeypatch.setattr(cli, "MavlinkLink", make_link)
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
    try:
        assert cli.main(["--connect", "tcp:fake:1", "--policy", "random"]) == code
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    link = links[0]
    ov = link.of_type("RC_CHANNELS_OVERRIDE")
    assert _steering(ov) and _is_release(ov[-1])
    last_steer = max(i for i, m in enumerate(ov) if m.chan1_raw not in (0, 65535))
    assert all(_is_release(m) for m in ov[last_steer + 1:])
    assert any("released" in m.text for m in link.of_type("STATUSTEXT"))
    assert link.closed
    # a crash asks for HOLD (rudder amidships first) so the boat stops; a stop on purpose gives it back
    holds = [m for m in link.of_type("COMMAND_LONG") if m.command == 176 and m.param2 == HOLD]
    assert bool(holds) == (exit_how == "exception")
    if holds:
        assert (ov[last_steer].chan1_raw, ov[last_steer].chan3_raw) == (1500, 1500)
        assert any(m.text == "UANOA: companion failed, HOLD, channels released" for m in link.of_type("STATUSTEXT"))


def test_an_error_in_a_decision_fails_safe_instead_of_sailing_on_the_last_command():
    class BrokenPolicy(FixedPolicy):
        calls = 0

        def act(self, observation, state):
            BrokenPolicy.calls += 1
            if BrokenPolicy.calls > 3:
                raise RuntimeError("boom")
            return super().act(observation, state)

    h = Harness(CompanionConfig(), policy=BrokenPolicy(action=12))
    h.vehicle.mission, h.vehicle.armed = [(200.0, 0.0)], True
    h.run(3.0)
    assert not h.companion.engaged and h.companion.failsafes == 1 and h.vehicle.mode == HOLD
    texts = [m.text for m in h.link.of_type("STATUSTEXT")]
    assert "UANOA: failsafe: decision error, HOLD" in texts
    assert any(m.command == 176 and m.param2 == HOLD for m in h.link.of_type("COMMAND_LONG"))
    assert _is_release(h.link.of_type("RC_CHANNELS_OVERRIDE")[-1])


def test_the_log_file_rolls_over_instead_of_filling_the_disk(monkeypatch, tmp_path):
    monkeypatch.setattr(cli, "LOG_FILE_BYTES", 300)
    monkeypatch.setattr(cli, "MavlinkLink", lambda *a, **k: LiveFakeLink("keyboard"))
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    root.handlers[:] = []  # as in a fresh process, so that the companion's own handlers are installed
    try:
        assert cli.main(["--connect", "tcp:fake:1", "--policy", "random", "--log-dir", str(tmp_path),
                         "--log-level", "DEBUG"]) == 0
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for h in root.handlers:
            h.close()
        root.handlers[:] = handlers
        root.setLevel(level)
    logs = sorted(p.name for p in tmp_path.glob("companion.log*"))
    assert "companion.log" in logs and "companion.log.1" in logs and len(logs) <= 1 + cli.LOG_FILE_BACKUPS
    assert all(p.stat().st_size <= 300 + 400 for p in tmp_path.glob("companion.log*"))  # plus at most a line


# ----------------------------------------------------------------------------------- field options
def test_dry_run_decides_and_reports_but_never_touches_sticks_mode_or_arming(caplog):
    h = Harness(CompanionConfig(dry_run=True, arm=True))
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.mode = HOLD
    h.run(3.0)
    assert h.vehicle.mode == HOLD and not h.vehicle.armed  # --arm ignored in a dry run
    h.vehicle.mode, h.vehicle.armed = MANUAL, True
    with caplog.at_level("INFO", logger="companion.controller"):
        h.run(3.0)
    assert h.companion.engaged and h.companion.runtime.decisions >= 5
    logged = [r for r in caplog.records if r.getMessage().startswith("decision t=")]
    assert len(logged) >= 5  # shadow mode's record of its decisions, at INFO
    assert all(r.levelname == "INFO" and "-> rudder" in r.getMessage() for r in logged)
    assert h.link.of_type("NAMED_VALUE_FLOAT")
    assert h.link.of_type("RC_CHANNELS_OVERRIDE") == []
    assert all(m.command not in (176, 400) for m in h.link.of_type("COMMAND_LONG"))


@pytest.mark.parametrize("armed_at_start", [False, True])
def test_dry_run_decides_along_again_after_a_dropout_and_from_a_boat_armed_at_start(armed_at_start):
    # The pilot drives in MANUAL throughout: nothing would ever "leave MANUAL" to end a latch, so shadow
    # mode must neither latch after a failsafe nor stand by when started on a boat already armed in MANUAL.
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], armed_at_start
    h = Harness(CompanionConfig(dry_run=True), vehicle=vehicle, heard_disarmed=not armed_at_start)
    h.vehicle.armed = True
    h.run(2.0)
    assert h.companion.engaged
    start = len(h.link.sent)
    h.vehicle.send_ranges = False
    h.run(1.0)
    assert not h.companion.engaged and h.companion.failsafes == 1
    texts = [m.text for m in h.link.of_type("STATUSTEXT", start)]
    assert any(t.startswith("UANOA: dry run: failsafe: rangefinder") for t in texts), texts
    assert not any("HOLD" in t for t in texts)  # no HOLD was sent, none is reported
    decisions = h.companion.runtime.decisions
    h.vehicle.send_ranges = True
    h.run(6.0)  # decides along again, a few seconds after the stop
    assert h.companion.engaged and h.companion.runtime.decisions > decisions
    assert h.link.of_type("RC_CHANNELS_OVERRIDE") == []


def test_a_decision_error_that_repeats_in_a_dry_run_is_told_every_few_seconds_not_every_message():
    class BrokenPolicy(FixedPolicy):
        def act(self, observation, state):
            raise RuntimeError("boom")

    h = Harness(CompanionConfig(dry_run=True), policy=BrokenPolicy())
    h.vehicle.mission, h.vehicle.armed = [(200.0, 0.0)], True
    h.run(11.0)
    texts = [m.text for m in h.link.of_type("STATUSTEXT")]
    errors = [t for t in texts if t == "UANOA: dry run: failsafe: decision error"]
    assert 2 <= len(errors) <= 3, texts  # at the first engagement, then every 5 s


def test_a_link_reopened_while_steering_stops_until_the_calibration_is_read_again():
    h = _engaged_harness()
    h.link.generation = getattr(h.link, "generation", 0) + 1  # the link dropped and opened again at once
    h.run(0.2)
    assert not h.companion.engaged and h.companion.failsafes == 1
    assert "UANOA: failsafe: link reopened, HOLD" in [m.text for m in h.link.of_type("STATUSTEXT")]
    assert "RC1_REVERSED" in h.companion.params  # asked again and answered by the vehicle


def test_cruise_throttle_option_overrides_the_parameter():
    h = _engaged_harness(CompanionConfig(cruise_throttle_pct=50.0))
    assert h.link.of_type("RC_CHANNELS_OVERRIDE")[-1].chan3_raw == 1530 + 235


def test_target_system_picks_the_vehicle_among_several():
    other = FakeVehicle(sysid=7)
    h = Harness(CompanionConfig(target_system=1))
    h.deliver(other.heartbeat())
    h.run(1.5)
    assert h.companion.vehicle == (1, 1)


def test_the_fan_is_taken_from_the_vehicles_sensor_component_and_not_from_another_system():
    """ArduPilot routes a MAVLink proximity sensor's OBSTACLE_DISTANCE on with the sensor's own ids: the
    companion steers on it (FakeVehicle sends it as compid 158), but a fan from another system is not this
    boat's and leaves it to the rangefinder failsafe."""
    h = _engaged_harness()
    assert h.vehicle.obstacle_distance(0.0).get_srcComponent() != h.companion.vehicle[1]
    c, now = h.companion, h.clock.now()
    assert c.fan_source == (1, 158)
    assert not c._fan_source_ok((1, 197), now)  # a second source is not mixed in while the first sends
    assert c._fan_source_ok((1, 197), now + 2.5) and c.fan_source == (1, 197)  # one silent for 2 s gives way
    assert c._fan_source_ok((1, 158), now + 5.0)
    other = FakeVehicle(sysid=7)
    h.vehicle.send_ranges = False
    for k in range(10):
        h.deliver(other.obstacle_distance(h.clock.now()))
        h.run(0.1)
    assert not h.companion.engaged and h.companion.failsafes == 1
    assert any("rangefinder" in t for _, t in h.companion.events)


def test_a_lost_gps_fix_is_a_position_failsafe_though_the_autopilot_sends_its_last_location_on():
    """ArduPilot keeps sending GLOBAL_POSITION_INT without a fix (its last location); GPS_RAW_INT says so."""
    h = _engaged_harness()
    h.vehicle.gps_fix_type = 3
    h.run(1.0)
    assert h.companion.engaged
    h.vehicle.frozen_ne = h.vehicle.ne.copy()
    h.vehicle.gps_fix_type = 1  # NO_FIX
    t_lost = h.clock.now()
    h.run(1.0)
    assert not h.companion.engaged and h.companion.failsafes == 1
    fs_time, text = next((t, text) for t, text in h.companion.events if "failsafe" in text)
    assert "no GPS fix" in text and 0.5 <= fs_time - t_lost <= 0.7
    h.vehicle.gps_fix_type, h.vehicle.frozen_ne = 3, None
    h.run(1.0)
    assert h.companion._ready(h.clock.now()) == (True, "")  # fix back: ready once the pilot selects MANUAL again
    h.vehicle.gps_fix_type = None  # GPS_RAW_INT stops (a GCS turned its stream group off)
    start = len(h.link.sent)
    h.run(2.0)
    asked = [m for m in h.link.of_type("COMMAND_LONG", start) if m.command == 511 and m.param1 == 24]
    assert asked  # asked for again well before its silence refuses the position
    h.run(2.0)
    assert h.companion._ready(h.clock.now()) == (False, "no GPS_RAW_INT for 4s")


def test_a_fan_with_unmeasured_rays_is_no_fan_before_and_after_engaging():
    # A 120° sensor leaves the outer rays of the trained 180° fan unmeasured: they must not read as
    # open water. The companion does not engage and says why; losing rays while steering fails safe.
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], True
    vehicle.unmeasured_rays = {0, 1, 11, 12}
    h = Harness(CompanionConfig(), vehicle=vehicle)
    h.run(3.0)
    assert not h.companion.engaged
    assert h.companion._ready(h.clock.now()) == (False, "fan lacks 4/13 rays")
    assert any(m.text == "UANOA: not steering: fan lacks 4/13 rays" for m in h.link.of_type("STATUSTEXT"))
    vehicle.unmeasured_rays = set()
    h.run(1.0)
    assert h.companion.engaged
    start = len(h.link.sent)
    vehicle.unmeasured_rays = {12}  # the starboard beam's element stops being filled
    h.run(1.0)
    assert not h.companion.engaged and h.companion.failsafes == 1
    texts = [m.text for m in h.link.of_type("STATUSTEXT", start)]
    assert any(t.startswith("UANOA: failsafe: rangefinder") for t in texts), texts
    assert any(m.command == 176 and m.param2 == HOLD for m in h.link.of_type("COMMAND_LONG", start))


@pytest.mark.parametrize("param, bad, good, reason", [
    ("SYSID_MYGCS", 42.0, 255.0, "SYSID_MYGCS is 42, not 255"),
    ("RC_OVERRIDE_TIME", 0.0, 3.0, "RC_OVERRIDE_TIME is 0"),
])
def test_it_does_not_engage_while_the_vehicle_would_ignore_its_overrides(param, bad, good, reason):
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], True
    vehicle.params[param] = bad
    h = Harness(CompanionConfig(sysid=255), vehicle=vehicle)
    h.run(4.0)
    assert not h.companion.engaged and not _steering(h.link.of_type("RC_CHANNELS_OVERRIDE"))
    assert h.companion._ready(h.clock.now()) == (False, reason)
    assert any(m.text == "UANOA: not steering: " + reason for m in h.link.of_type("STATUSTEXT"))
    vehicle.params[param] = good  # set on the vehicle: the companion asks again and engages
    h.deliver(vehicle.make("param_value", param.encode(), good, 9, len(vehicle.params), 0))
    h.run(1.0)
    assert h.companion.engaged


def test_after_a_silence_of_the_vehicle_the_rc_calibration_is_read_again():
    # the autopilot was swapped or reconfigured while it was silent: the old RC1_REVERSED must not be used
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], True
    h = Harness(CompanionConfig(), policy=FixedPolicy(action=12), vehicle=vehicle)  # +30°: hard to starboard
    h.run(2.0)
    assert h.companion.engaged and h.link.of_type("RC_CHANNELS_OVERRIDE")[-1].chan1_raw == 2000
    vehicle.send_heartbeat, vehicle.send_ranges, vehicle.send_position = False, False, False
    h.run(4.0)
    assert not h.companion.engaged
    vehicle.params["RC1_REVERSED"] = 1.0
    vehicle.send_heartbeat, vehicle.send_ranges, vehicle.send_position = True, True, True
    vehicle.mode = HOLD  # the pilot hands back to the companion: out of MANUAL and in again
    h.run(1.0)
    vehicle.mode = MANUAL
    h.run(3.0)
    assert h.companion.params["RC1_REVERSED"] == 1.0
    assert h.companion.engaged and h.link.of_type("RC_CHANNELS_OVERRIDE")[-1].chan1_raw == 1000


def test_it_does_not_steer_without_the_rc_calibration_but_takes_defaults_for_the_rest():
    vehicle = FakeVehicle()
    vehicle.mission, vehicle.armed = [(200.0, 0.0)], True
    reversed_ch1 = vehicle.params.pop("RC1_REVERSED")  # its answers lost (a busy link, a router that drops them)
    cruise = vehicle.params.pop("CRUISE_THROTTLE")
    h = Harness(CompanionConfig(), vehicle=vehicle)
    h.run(8.0)  # well past param_timeout_s
    assert not h.companion.engaged
    assert h.companion._ready(h.clock.now()) == (False, "waiting for RC1_REVERSED")
    asked = [m for m in h.link.of_type("PARAM_REQUEST_READ") if m.param_id == "RC1_REVERSED"]
    assert len(asked) >= 6  # asked again each second, not given up after three tries
    assert any(m.text == "UANOA: not steering: waiting for RC1_REVERSED" for m in h.link.of_type("STATUSTEXT"))
    vehicle.params["RC1_REVERSED"] = reversed_ch1
    h.run(1.5)
    assert h.companion.engaged  # CRUISE_THROTTLE never came: ArduPilot's default stands in
    assert "CRUISE_THROTTLE" not in h.companion.params and cruise > 0


def test_a_stream_slowed_by_a_ground_stations_request_is_asked_for_again():
    """A GCS's REQUEST_DATA_STREAM sets a whole stream group's rate in ArduPilot, over the companion's."""
    h = _engaged_harness()
    h.vehicle.position_every = 5  # GLOBAL_POSITION_INT at 2 Hz instead of the 10 asked
    start = len(h.link.sent)
    h.run(10.5)  # two stream checks, 5 s apart
    asked = [m for m in h.link.of_type("COMMAND_LONG", start) if m.command == 511 and m.param1 == 33]
    assert asked and asked[0].param2 == pytest.approx(100_000)  # µs: 10 Hz again
    h.vehicle.position_every = 1
    h.run(5.0)
    start = len(h.link.sent)
    h.run(5.0)
    assert not [m for m in h.link.of_type("COMMAND_LONG", start) if m.command == 511 and m.param1 == 33]


def test_latency_is_timed_only_for_decisions_on_a_fan_frame_just_in():
    """The decision at engagement answers an older frame: its age is no processing latency."""
    h = _engaged_harness()
    h.run(5.0)
    h.vehicle.mode = HOLD
    h.deliver(h.vehicle.heartbeat())
    h.vehicle.mode = MANUAL
    h.deliver(h.vehicle.heartbeat())  # engaged again: one more decision off a frame
    h.run(2.0)
    assert len(h.companion.latencies_s) == h.companion.runtime.decisions - 2  # both engagements untimed


@pytest.mark.parametrize("pilot_selects_loiter", [False, True])
def test_hold_is_asked_again_while_the_boat_stays_in_manual_after_a_failsafe(pilot_selects_loiter):
    h = _engaged_harness()
    h.vehicle.ignore_mode_commands = True  # DO_SET_MODE lost (or refused)
    start = len(h.link.sent)
    h.vehicle.send_ranges = False
    h.run(1.7)  # the failsafe at 0.5 s, a retry at 1.5 s
    if pilot_selects_loiter:
        h.vehicle.mode = 5
        h.deliver(h.vehicle.heartbeat())
    h.run(4.0)
    holds = [m for m in h.link.of_type("COMMAND_LONG", start) if m.command == 176 and m.param2 == HOLD]
    assert len(holds) == (2 if pilot_selects_loiter else 4)  # once, then up to three retries 1 s apart


def test_position_staleness_has_its_own_limit():
    h = _engaged_harness(CompanionConfig(position_stale_s=1.5))
    h.vehicle.send_position = False
    h.run(1.0)
    assert h.companion.engaged
    h.run(1.0)
    assert not h.companion.engaged and h.companion.failsafes == 1


@pytest.mark.parametrize("follows", [True, False])
def test_stale_limits_follow_a_simulators_speed_up_unless_given(follows):
    """uanoa-companion by hand against the simulator at 10×: 0.15 s of wall time is 1.5 s of the boat's, so
    without --sensor-stale/--position-stale both limits widen to that; given ones stay."""
    h = Harness(CompanionConfig(stale_follows_speedup=follows))
    h.vehicle.params["SIM_SPEEDUP"] = 10.0
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.armed = True
    h.run(2.0)
    assert h.companion.engaged
    limit = 1.5 if follows else 0.5
    assert (h.companion.cfg.sensor_stale_s, h.companion.cfg.position_stale_s) == (limit, limit)
    assert h.companion.perception.max_age_s == limit
    h.vehicle.send_ranges = False
    h.run(1.0)
    assert h.companion.engaged == follows
    h.run(1.0)
    assert not h.companion.engaged and h.companion.failsafes == 1


@pytest.mark.parametrize("periods", [1, 2])
def test_the_companion_decides_as_often_as_its_policy_was_trained_to(periods):
    """A policy trained with uanoa-train --decision-periods k holds each command k × 0.5 s: the companion
    asks it once per k periods, and keeps the override stream going in between."""
    policy = FixedPolicy()
    policy.decision_periods = periods
    h = _engaged_harness(policy=policy)
    first = h.companion.runtime.decisions
    h.run(10.0)
    assert h.companion.decision_period_s == pytest.approx(0.5 * periods)
    assert abs((h.companion.runtime.decisions - first) - 20 / periods) <= 1
    assert len(_steering(h.vehicle.overrides)) >= 150  # 20 Hz whatever the decision rate


def test_a_latched_companion_tells_the_pilot_why_it_does_not_steer():
    """After a failsafe the boat may stay in MANUAL (a HOLD that never arrived, a link that came back): the
    pilot is told at once, then every 30 s, what brings the companion back."""
    h = _engaged_harness()
    h.vehicle.ignore_mode_commands = True
    start = len(h.link.sent)
    h.vehicle.send_ranges = False
    h.run(1.0)
    h.vehicle.send_ranges = True
    assert h.companion.failsafes == 1 and h.companion.latched and h.vehicle.mode == MANUAL
    h.run(40.0)
    reminders = [t for t, text in h.companion.events if text == "standing by: leave MANUAL, then select it"]
    assert len(reminders) == 2 and reminders[1] - reminders[0] == pytest.approx(30.0, abs=0.2), h.companion.events
    assert all(len(m.text) <= 50 for m in h.link.of_type("STATUSTEXT", start))
    assert not h.companion.engaged


def test_hold_requests_into_a_silent_link_are_not_reported_as_refused(caplog):
    h = _engaged_harness()
    h.vehicle.send_heartbeat = h.vehicle.send_ranges = h.vehicle.send_position = False  # the link is gone
    h.vehicle.ignore_mode_commands = True  # (the fake still answers commands: as refused, not taken)
    with caplog.at_level("WARNING", logger="companion.controller"):
        h.run(6.0)
    assert h.companion.failsafes == 1
    assert any("may not have reached it" in r.message for r in caplog.records), caplog.text
    assert not any("stayed in MANUAL" in r.message for r in caplog.records)


def test_no_stand_by_reminder_once_the_mission_is_done():
    h = Harness(CompanionConfig())
    h.vehicle.mission = [(13.0, 0.0)]
    h.vehicle.armed = h.vehicle.moving = True
    h.vehicle.ignore_mode_commands = True  # the HOLD after the last waypoint never arrives
    h.run(2.0)
    h.run(40.0)
    texts = [text for _, text in h.companion.events]
    assert any(t.startswith("mission complete") for t in texts), texts
    assert not any(t.startswith("standing by") for t in texts), texts
