"""End to end with real processes: the MAVLink simulator and the companion over TCP (SITL).

The learned policy is used when its checkpoint is shipped (policies/pretrained/uanoa.pt), else the gap
follower. Runs at 10x real time.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from companion import sitl  # noqa: E402
from policies.agents import pretrained_path  # noqa: E402
from sim.geodesy import DEFAULT_ORIGIN  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

SPEEDUP = 10.0
POLICY = "uanoa" if pretrained_path("uanoa").exists() else "gap"

EASY = """
name = "easy"
description = "Short run past two buoys 10 m off the direct line, calm water, exact sensors."
step_limit = 120
[bounds]
north_m = [0.0, 100.0]
east_m = [0.0, 120.0]
[start]
north_m = 40.0
east_m = 15.0
heading_deg = "goal"
[goal]
north_m = 45.0
east_m = 85.0
radius_m = 10.0  # the goal radius the policies are trained for
[[obstacles.circles]]
north_m = 55.0
east_m = 45.0
radius_m = 3.0
[[obstacles.circles]]
north_m = 30.0
east_m = 65.0
radius_m = 3.0
"""

BASIN = """
name = "basin"
description = "Open water; the scenario goal lies far from the mission under test."
step_limit = 1000
[bounds]
north_m = [0.0, 300.0]
east_m = [0.0, 300.0]
[start]
north_m = 100.0
east_m = 40.0
heading_deg = 0.0
[goal]
north_m = 250.0
east_m = 250.0
radius_m = 5.0
"""


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        sitl._stop(p)


def test_sitl_boat_reaches_the_goal_of_an_easy_scenario(tmp_path: Path):
    scenario = tmp_path / "easy.toml"
    scenario.write_text(EASY)
    cfg = sitl.SitlConfig(str(scenario), episodes=1, seed=0, speedup=SPEEDUP, policy=POLICY,
                          log_dir=str(tmp_path / "logs"), png_dir=str(tmp_path / "png"), episode_timeout_s=90.0)
    result = sitl.run(cfg)
    ep = result["episodes"][0]
    logs = "\n".join(p.read_text()[-3000:] for p in sorted((tmp_path / "logs").glob("*.log")))
    assert ep["outcome"] == "success", logs
    assert result["success_rate"] == 1.0 and result["n_errors"] == 0 and result["n_failsafed"] == 0
    assert ep["companion_failsafes"] == 0  # read from the companion's --stats-json at exit
    for key in ("success_rate", "collision_rate", "timeout_rate", "mean_distance_sailed_m",
                "mean_closest_distance_to_goal_m", "rudder_switch_rate", "path_efficiency", "episodes"):
        assert key in result
    # A sane metric: never much above 1 (the planner's grid path can be a little longer than sailed), and
    # not the few per cent a unit or wiring error would give; the policy's own efficiency is in RESULTS.md.
    assert 0.3 < result["path_efficiency"] <= 1.1
    assert ep["closest_distance_to_goal_m"] <= 10.0  # inside the goal circle
    companion_log = (tmp_path / "logs" / "companion-0.log").read_text()
    assert "engaged" in companion_log and "ignored" not in (tmp_path / "logs" / "sim-0.log").read_text()
    # at 10x a 0.15 s pause of either process is 1.5 s of vehicle time: the SITL stale limits allow for it
    assert "stale limits: fan 1.5 s, position 1.5 s" in companion_log
    assert list((tmp_path / "png").glob("*.png"))


def test_a_policy_with_a_memory_of_returns_decides_on_time_over_sitl(tmp_path: Path):
    """Its first decision runs the memory's compiled encoder: that must not cost the boat a failsafe."""
    import re

    from policies.agents import NetConfig, QPolicy, build_net

    cfg_net = NetConfig.for_sensors(load_scenario("primary").sensors, prev_action=True, memory_sectors=24)
    QPolicy("uanoa", build_net("uanoa", cfg_net), cfg_net).save(tmp_path / "memory.pt")
    scenario = tmp_path / "easy.toml"
    scenario.write_text(EASY)
    cfg = sitl.SitlConfig(str(scenario), episodes=1, seed=0, speedup=SPEEDUP, policy="uanoa",
                          checkpoint=str(tmp_path / "memory.pt"), log_dir=str(tmp_path / "logs"),
                          episode_timeout_s=90.0)
    result = sitl.run(cfg)
    log = (tmp_path / "logs" / "companion-0.log").read_text()
    assert result["n_errors"] == 0 and "failsafe" not in log, log[-3000:]
    decisions = int(re.search(r"(\d+) decisions;", log).group(1))
    assert decisions >= min(10, result["episodes"][0]["steps"]), log[-3000:]


def _recv(conn, types, timeout_s, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def _upload(conn, waypoints_ne: list[tuple[float, float]]) -> int:
    """Mission upload as a ground station: home + waypoints; returns the MISSION_ACK type."""
    items = [(0.0, 0.0)] + waypoints_ne
    conn.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        msg = _recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        assert msg is not None, "no answer to the mission upload"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        lat, lon = DEFAULT_ORIGIN.to_latlon_e7(*items[msg.seq])
        conn.mav.mission_item_int_send(1, 1, msg.seq, 6 if msg.seq else 0, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0, 0)


def test_a_three_waypoint_mission_uploaded_by_a_ground_station_is_sailed_in_order(tmp_path: Path, procs):
    scenario = tmp_path / "basin.toml"
    scenario.write_text(BASIN)
    port = sitl.free_port()
    result_json = tmp_path / "result.json"
    sim_log, comp_log = tmp_path / "sim.log", tmp_path / "companion.log"
    procs.append(sitl._start(sitl.sim_command(str(scenario), 0, port, SPEEDUP, result_json), sim_log))
    procs.append(sitl._start(sitl.companion_command(port, POLICY, None, speedup=SPEEDUP), comp_log))
    sitl.wait_ready(procs[0], sim_log)
    gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250, source_component=190,
                                     dialect="ardupilotmega")
    try:
        assert gcs.wait_heartbeat(timeout=10) is not None
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        gcs.mav.command_long_send(1, 1, 511, 0, 33, 100000, 0, 0, 0, 0, 0)  # GLOBAL_POSITION_INT at 10 Hz
        # the companion arms the boat and sails the scenario's goal mission; then the GCS replaces it
        armed = _recv(gcs, "HEARTBEAT", 40.0, lambda m: m.get_srcComponent() == 1 and m.base_mode & 128)
        assert armed is not None, comp_log.read_text()[-3000:]
        # legs of 50-60 m with turns of about 60°: sailable by a boat that turns on a ~12 m radius
        wps = [(150.0, 45.0), (180.0, 100.0), (150.0, 150.0)]
        assert _upload(gcs, wps) == 0
        texts, track = [], []
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any("mission complete" in t for t in texts):
            msg = gcs.recv_match(type=["STATUSTEXT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT" and msg.text.startswith("UANOA"):
                texts.append(msg.text)
            elif msg.get_type() == "GLOBAL_POSITION_INT":
                track.append(DEFAULT_ORIGIN.from_latlon_e7(msg.lat, msg.lon))
        reached = [t for t in texts if "reached" in t]
        assert reached == ["UANOA: WP 1 reached (1/3)", "UANOA: WP 2 reached (2/3)", "UANOA: WP 3 reached (3/3)"], \
            (texts, comp_log.read_text()[-3000:])
        # the track passes each waypoint in order (GNSS of the simulator, exact here)
        t_prev = -1
        for wp in wps:
            d = [math.dist(p, wp) for p in track]
            t_hit = next(i for i, x in enumerate(d) if x <= 10.5 and i > t_prev)  # the 10 m acceptance radius
            t_prev = t_hit
        hold = _recv(gcs, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4)
        assert hold is not None
    finally:
        gcs.close()
    assert not result_json.exists() or json.loads(result_json.read_text())["outcome"] != "collision"


def test_parity_pairs_outcomes_by_seed_and_tabulates_them():
    import importlib.util

    spec = importlib.util.spec_from_file_location("parity", "scripts/parity.py")
    parity = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(parity)
    ev = [{"seed": s, "outcome": o} for s, o in [(0, "success"), (1, "collision"), (2, "success"), (3, "timeout")]]
    st = [{"seed": s, "outcome": o} for s, o in [(3, "timeout"), (2, "collision"), (1, "success"), (0, "success")]]
    table = parity.paired_table(ev, st)
    assert table == {"pairs": 4, "same_outcome": 2, "success_both": 1, "success_only_eval": 1,
                     "success_only_sitl": 1, "seeds_that_differ": [2, 1]}
    run = {"scenario": "medium", "policy": "uanoa", "episodes": 4, "seed": 0, "eval": {"success_rate": 0.5},
           "sitl": {"success_rate": 0.5, "n_errors": 0, "n_failsafed": 1, "wall_s": 12.0},
           "difference_points": 0.0, "paired_se_points": 40.8, **table,
           "noise_redraws": [{"salt": 1, "success_rate": 0.25, "same_outcome": 3},
                             {"salt": 2, "success_rate": 0.75, "same_outcome": 2}]}
    page = parity.markdown([run], "python scripts/parity.py --scenario medium --episodes 4")
    row = [line for line in page.splitlines() if line.startswith("| medium")]
    assert row == ["| medium | uanoa | 4 (0–3) | 50.0 % | 50.0 % | +0.0 (40.8) points | 2/4 | 1 / 1 | 0 | 1 | 12 s "
                   "| 25–75 % (50.0 %) / 2–3 |"]
    assert "`python scripts/parity.py --scenario medium --episodes 4`" in page
