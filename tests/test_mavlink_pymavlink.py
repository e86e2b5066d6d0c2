"""The simulator as a real subprocess, driven by a pymavlink ground station: identity, commands,
parameters (and their persistence across a restart), missions, stream rates, episode results."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.geodesy import DEFAULT_ORIGIN
from sim.mavlink.params import ParamStore
from sitl_helpers import (OPEN_WATER, SitlFactory, arm, arm_when_ready, command, free_port, recv, set_mode,
                          set_param, wait_gps)

REQUIRED = ("FRAME_CLASS", "SYSID_THISMAV", "SYSID_MYGCS", "RC_OVERRIDE_TIME", "RC1_MIN", "RC1_TRIM", "RC1_MAX",
            "RC3_MIN", "RC3_TRIM", "RC3_MAX", "FS_THR_ENABLE", "FS_TIMEOUT", "FS_ACTION", "CRUISE_SPEED",
            "CRUISE_THROTTLE", "SIM_SPEEDUP")


@pytest.fixture
def sitl(tmp_path):
    factory = SitlFactory(tmp_path)
    yield factory
    factory.stop_all()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One simulator at 5× for the read-mostly tests of this module (with a UDP output to a GCS)."""
    factory = SitlFactory(tmp_path_factory.mktemp("shared"))
    udp_port = free_udp_port()
    proc = factory("--out", f"udp:127.0.0.1:{udp_port}", speedup=5)
    proc.udp_port = udp_port
    conn = proc.gcs()
    assert wait_gps(conn)
    yield proc, conn
    conn.close()
    factory.stop_all()


def drain(conn, seconds: float, types=None) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(type=types, blocking=True, timeout=0.1)
        if m is not None:
            out.append(m)
    return out


def test_first_frame_is_mavlink2_and_heartbeat_says_ardupilot_boat(shared):
    proc, conn = shared
    with socket.create_connection(("127.0.0.1", proc.port), timeout=5) as s:
        first = s.recv(1)
    assert first == b"\xfd"
    assert conn.mavlink20()
    hb = recv(conn, "HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert hb.base_mode == 1 | 64 and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)


def test_autopilot_version_home_and_acks_addressed_to_sender(shared):
    _, conn = shared
    ack = command(conn, 512, 148)
    assert (ack.result, ack.target_system, ack.target_component) == (0, 255, 190)
    av = recv(conn, "AUTOPILOT_VERSION", 3)
    for bit in (1, 2, 4, 8, 256, 8192, 16384, 32768):
        assert av.capabilities & bit, bit
    assert not av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert av.flight_sw_version >> 24 == 4 and av.flight_sw_version & 0xFF == 255
    assert command(conn, 520, 1).result == 0 and recv(conn, "AUTOPILOT_VERSION", 3) is not None
    assert command(conn, 410).result == 0
    home = recv(conn, "HOME_POSITION", 3)
    start_lat, start_lon = DEFAULT_ORIGIN.to_latlon_e7(150.0, 40.0)  # open_water start
    assert abs(home.latitude - start_lat) <= 2 and abs(home.longitude - start_lon) <= 2
    assert command(conn, 31337).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_params_list_read_and_set_rules(shared):
    _, conn = shared
    conn.mav.param_request_list_send(1, 0)
    seen, counts = {}, set()
    end = time.monotonic() + 10
    total = len(ParamStore())
    while len(seen) < total and time.monotonic() < end:
        m = recv(conn, "PARAM_VALUE", 2)
        if m is None:
            break
        seen[m.param_index] = m.param_id
        counts.add(m.param_count)
    assert counts == {total} and sorted(seen) == list(range(total))
    assert set(REQUIRED) <= set(seen.values())
    assert any(n.startswith("SIM_") for n in seen.values())
    conn.mav.param_request_read_send(1, 1, b"FRAME_CLASS", -1)
    m = recv(conn, "PARAM_VALUE", 3, lambda m: m.param_id == "FRAME_CLASS")
    assert m.param_value == 2 and m.param_type == mavlink.MAV_PARAM_TYPE_INT8
    assert m.param_index == 65535  # a read by name: ArduPilot copies the request's index (−1) back
    conn.mav.param_request_read_send(1, 1, b"", 0)
    assert recv(conn, "PARAM_VALUE", 3, lambda m: m.param_index == 0) is not None
    m = set_param(conn, "WP_RADIUS", 3.25)
    assert m.param_value == 3.25 and m.param_index == 65535  # ArduPilot answers a set with index −1
    m = set_param(conn, "SYSID_MYGCS", 254.6, mavlink.MAV_PARAM_TYPE_INT16)  # integer type: truncated as AP_Param
    assert m.param_value == 254.0 and m.param_type == mavlink.MAV_PARAM_TYPE_INT16
    assert set_param(conn, "SYSID_MYGCS", 254.995, mavlink.MAV_PARAM_TYPE_INT16).param_value == 255.0  # +0.01
    assert set_param(conn, "NO_SUCH_PARAM", 1.0, timeout_s=1.0) is None  # unknown name: no answer
    set_param(conn, "WP_RADIUS", 2.0)


def test_commands_modes_arming_and_prearm_failures(shared):
    _, conn = shared
    assert set_mode(conn, 99).result == mavlink.MAV_RESULT_FAILED
    assert command(conn, 176, 0, 4).result == mavlink.MAV_RESULT_DENIED  # custom-mode flag missing
    assert set_mode(conn, 4).result == 0
    assert recv(conn, "HEARTBEAT", 3, lambda m: m.custom_mode == 4 and m.system_status == 3) is not None
    conn.mav.set_mode_send(1, 1, 0)  # legacy SET_MODE → MANUAL, acked as command 11
    assert recv(conn, "COMMAND_ACK", 3, lambda m: m.command == 11).result == 0
    assert command(conn, 178, 1, 2.0).result == mavlink.MAV_RESULT_FAILED  # DO_CHANGE_SPEED: MANUAL has no speed
    assert set_mode(conn, 11).result == 0  # RTL is not armable
    ack = arm(conn)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    set_param(conn, "SIM_GPS_DISABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
    assert set_mode(conn, 15).result == 0  # disarmed, GUIDED is entered without a position (Mode::enter)
    assert recv(conn, "SYS_STATUS", 4, lambda m: not m.onboard_control_sensors_health & 0x10000020) is not None
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    msgs = drain(conn, 1.5, ["COMMAND_ACK", "STATUSTEXT"])
    assert any(m.get_type() == "COMMAND_ACK" and m.result == mavlink.MAV_RESULT_FAILED for m in msgs)
    assert any(m.get_type() == "STATUSTEXT" and m.text == "PreArm: GPS 1: Bad fix" for m in msgs)
    assert set_mode(conn, 0).result == 0  # MANUAL arms without a fix: its pre-arm checks pass
    assert recv(conn, "SYS_STATUS", 4, lambda m: m.onboard_control_sensors_health & 0x10000020 == 0x10000000)
    set_param(conn, "SIM_GPS_DISABLE", 0, mavlink.MAV_PARAM_TYPE_INT8)
    assert recv(conn, "SYS_STATUS", 4, lambda m: m.onboard_control_sensors_health & 0x10000020 == 0x10000020)
    # a retry of the same command (confirmation 1) gets the same answer
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 1, 400, 1, 1, 0, 0, 0, 0, 0, 0)
    msgs = drain(conn, 1.5, ["COMMAND_ACK", "STATUSTEXT"])
    assert [m.result for m in msgs if m.get_type() == "COMMAND_ACK"] == [0, 0]
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Throttle armed" for m in msgs)
    assert recv(conn, "HEARTBEAT", 3, lambda m: m.base_mode & 128) is not None
    assert arm(conn, False).result == 0


def test_mission_download_upload_clear(shared):
    _, conn = shared

    def download():
        conn.mav.mission_request_list_send(1, 1)
        n = recv(conn, "MISSION_COUNT", 3).count
        items = []
        for seq in range(n):
            conn.mav.mission_request_int_send(1, 1, seq)
            items.append(recv(conn, "MISSION_ITEM_INT", 3, lambda m, s=seq: m.seq == s))
        return items

    items = download()
    goal_lat, goal_lon = DEFAULT_ORIGIN.to_latlon_e7(150.0, 200.0)
    assert len(items) == 2 and items[1].command == 16 and items[1].param2 == 5.0
    assert abs(items[1].x - goal_lat) <= 1 and abs(items[1].y - goal_lon) <= 1
    lat0, lon0 = items[0].x, items[0].y
    plan = [(lat0, lon0), (lat0 + 3000, lon0), (lat0 + 3000, lon0 + 5000)]
    conn.mav.mission_count_send(1, 1, len(plan))
    for seq, (lat, lon) in enumerate(plan):
        req = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST"], 3)
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == seq
        conn.mav.mission_item_int_send(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 0)
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_ACCEPTED
    got = download()
    assert [(m.x, m.y) for m in got[1:]] == plan[1:]
    assert recv(conn, "MISSION_CURRENT", 3).total == 2
    assert set_mode(conn, 10).result == 0
    conn.mav.mission_clear_all_send(1, 1)
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_ERROR  # as ArduPilot: AUTO runs the mission
    assert set_mode(conn, 0).result == 0
    conn.mav.mission_clear_all_send(1, 1)
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(download()) == 1  # home only
    assert set_mode(conn, 10).result == mavlink.MAV_RESULT_FAILED


def _rate_hz(msgs, time_attr: str, scale: float) -> float:
    t = [getattr(m, time_attr) * scale for m in msgs]
    return (len(t) - 1) / (t[-1] - t[0])


def test_stream_rates_in_simulation_time(shared):
    _, conn = shared
    assert command(conn, 511, 30, 200_000).result == 0  # ATTITUDE at 5 Hz
    conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
    assert command(conn, 511, 74, -1).result == 0  # VFR_HUD off
    drain(conn, 0.5)
    msgs = drain(conn, 3.0)  # about 15 s of simulation time at 5×
    by = {}
    for m in msgs:
        by.setdefault(m.get_type(), []).append(m)
    assert _rate_hz(by["ATTITUDE"], "time_boot_ms", 1e-3) == pytest.approx(5.0, rel=0.2)
    assert _rate_hz(by["GLOBAL_POSITION_INT"], "time_boot_ms", 1e-3) == pytest.approx(4.0, rel=0.2)
    assert _rate_hz(by["OBSTACLE_DISTANCE"], "time_usec", 1e-6) == pytest.approx(10.0, rel=0.2)
    # the fan is its own component (a MAVLink proximity sensor), with its own sequence and no heartbeat
    fan = by["OBSTACLE_DISTANCE"]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in fan} == {(1, 158)}
    assert all((b.get_seq() - a.get_seq()) % 256 == 1 for a, b in zip(fan, fan[1:]))
    assert {m.get_srcComponent() for m in by["HEARTBEAT"]} == {1}
    assert command(conn, 511, 330, 100_000).result == mavlink.MAV_RESULT_DENIED  # as ArduPilot: not its message
    sim_s = (by["ATTITUDE"][-1].time_boot_ms - by["ATTITUDE"][0].time_boot_ms) * 1e-3
    assert len(by["SYS_STATUS"]) == pytest.approx(sim_s * 1.0, rel=0.2)  # EXT_STAT stays at its default 1 Hz
    assert "VFR_HUD" not in by
    assert command(conn, 510, 30).result == 0
    assert recv(conn, "MESSAGE_INTERVAL", 3, lambda m: m.message_id == 30).interval_us == 200_000
    assert command(conn, 510, 242).result == 0  # HOME_POSITION: sent on request only, so disabled (−1)
    assert recv(conn, "MESSAGE_INTERVAL", 3, lambda m: m.message_id == 242).interval_us == -1
    assert command(conn, 510, 9999).result == mavlink.MAV_RESULT_FAILED  # not a message it can send: 0
    assert recv(conn, "MESSAGE_INTERVAL", 3, lambda m: m.message_id == 9999).interval_us == 0
    assert command(conn, 511, 30, -5).result == 0  # as ArduPilot: under 1 ms (−1 apart) is the fastest rate
    assert command(conn, 512, 9999).result == mavlink.MAV_RESULT_FAILED  # REQUEST_MESSAGE: no such message
    command(conn, 511, 74, 0)  # back to default
    command(conn, 511, 30, 0)


def test_params_persist_across_a_restart(sitl, tmp_path):
    path = tmp_path / "sitl.parm"
    proc = sitl("--params", str(path), speedup=5)
    conn = proc.gcs()
    assert set_param(conn, "CRUISE_SPEED", 4.5).param_value == 4.5
    assert set_param(conn, "SYSID_MYGCS", 200, mavlink.MAV_PARAM_TYPE_INT16).param_value == 200
    conn.close()
    assert "CRUISE_SPEED,4.5" in path.read_text() and "SYSID_MYGCS,200" in path.read_text()
    proc.stop()
    proc2 = sitl("--params", str(path), speedup=5)
    conn = proc2.gcs()
    conn.mav.param_request_read_send(1, 1, b"CRUISE_SPEED", -1)
    assert recv(conn, "PARAM_VALUE", 3, lambda m: m.param_id == "CRUISE_SPEED").param_value == 4.5
    conn.mav.param_request_read_send(1, 1, b"SYSID_MYGCS", -1)
    assert recv(conn, "PARAM_VALUE", 3, lambda m: m.param_id == "SYSID_MYGCS").param_value == 200
    conn.close()


def _sim_rate_hz(conn, kind: str, seconds: float = 2.0) -> float:
    """Rate of ``kind`` in simulation time over ``seconds`` of wall time; 0 when none or one came."""
    msgs = drain(conn, seconds, kind)
    return _rate_hz(msgs, "time_boot_ms", 1e-3) if len(msgs) > 1 else 0.0


def _read_param(conn, name: str) -> float:
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(conn, "PARAM_VALUE", 3, lambda m: m.param_id == name).param_value


def test_stream_rates_are_the_srn_params_of_each_endpoint(sitl, tmp_path):
    """Endpoint n is MAVLink channel n: its links start at the SRn_ rates, and REQUEST_DATA_STREAM saves
    them, as Rover persists stream rates; another channel keeps its own."""
    path, second = tmp_path / "sitl.parm", free_port()
    proc = sitl("--params", str(path), "--master", f"tcp:127.0.0.1:{second}", speedup=5)
    conn = proc.gcs()
    conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
    conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 3, 7)  # start_stop 7: ignored
    drain(conn, 0.3)
    assert _sim_rate_hz(conn, "GLOBAL_POSITION_INT") == pytest.approx(5.0, rel=0.2)
    assert _read_param(conn, "SR0_POSITION") == 5 and _read_param(conn, "SR0_EXTRA1") == 1
    assert "SR0_POSITION,5" in path.read_text()
    other = mavutil.mavlink_connection(f"tcp:127.0.0.1:{second}", source_system=254, dialect="ardupilotmega",
                                       autoreconnect=False)
    assert other.wait_heartbeat(timeout=10) is not None
    assert _sim_rate_hz(other, "GLOBAL_POSITION_INT") == pytest.approx(1.0, rel=0.3)  # channel 1: SR1_ untouched
    assert set_param(other, "SR1_EXTRA1", 0, mavlink.MAV_PARAM_TYPE_INT16).param_value == 0
    other.close()
    conn.close()
    proc.stop()

    proc2 = sitl("--params", str(path), "--master", f"tcp:127.0.0.1:{second}", speedup=5)
    conn = proc2.gcs()
    assert _sim_rate_hz(conn, "GLOBAL_POSITION_INT") == pytest.approx(5.0, rel=0.2)  # without asking again
    other = mavutil.mavlink_connection(f"tcp:127.0.0.1:{second}", source_system=254, dialect="ardupilotmega",
                                       autoreconnect=False)
    assert other.wait_heartbeat(timeout=10) is not None
    got = {m.get_type() for m in drain(other, 1.5)}
    assert "VFR_HUD" in got and "ATTITUDE" not in got  # SR1_EXTRA1 0 from the start
    other.close()
    conn.close()


def test_auto_to_goal_writes_the_result_and_holds(sitl, tmp_path):
    result = tmp_path / "result.json"
    proc = sitl("--result-json", str(result), speedup=25)
    conn = proc.gcs()
    assert wait_gps(conn)
    assert set_mode(conn, 10).result == 0 and arm_when_ready(conn).result == 0
    text = recv(conn, "STATUSTEXT", 20, lambda m: m.text.startswith("SIM:"))
    assert text is not None and text.text.startswith("SIM: goal reached"), proc.log()[-2000:]
    assert recv(conn, "HEARTBEAT", 3, lambda m: m.custom_mode == 4) is not None
    for _ in range(50):
        if result.exists():
            break
        time.sleep(0.05)
    r = json.loads(result.read_text())
    assert r["outcome"] == "success" and r["closest_distance_to_goal_m"] <= 5.0
    assert r["goal_ne_m"] == [150.0, 200.0] and r["start_ne_m"] == [150.0, 40.0]
    assert 150 < r["distance_sailed_m"] < 260 and r["shortest_path_m"] == pytest.approx(155.0, abs=3)
    assert len(r["trajectory"]) == r["steps"] + 1 and r["rudder_switches"] >= 1
    assert r["goal_lat_deg"] == pytest.approx(DEFAULT_ORIGIN.to_latlon(150.0, 200.0)[0])
    assert r["episodes"][0]["outcome"] == "success"


def test_timeout_and_restart(sitl, tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(Path(OPEN_WATER).read_text().replace("step_limit = 400", "step_limit = 10"))
    result = tmp_path / "result.json"
    proc = sitl("--result-json", str(result), "--on-end", "restart", scenario=str(scenario), seed=4, speedup=10)
    conn = proc.gcs()
    assert wait_gps(conn)
    assert arm(conn).result == 0  # MANUAL with sticks at neutral: drifts, 10 steps = 5 s
    texts = []
    while "SIM: episode 1 (seed 5) ready" not in texts:
        m = recv(conn, "STATUSTEXT", 5)
        assert m is not None, texts
        texts.append(m.text)
    assert any(t.startswith("SIM: timeout after 10 steps") for t in texts), texts
    assert "SIM: episode 1 (seed 5) ready" in texts
    assert recv(conn, "HEARTBEAT", 3, lambda m: not m.base_mode & 128) is not None  # disarmed for the next one
    r = json.loads(result.read_text())
    assert r["outcome"] == "timeout" and r["steps"] == 10 and r["seed"] == 4 and len(r["episodes"]) == 1


def test_udp_output_reaches_a_gcs_and_its_requests_are_answered(shared):
    proc, _ = shared
    udp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{proc.udp_port}", source_system=254, source_component=190,
                                     dialect="ardupilotmega")
    try:
        assert udp.wait_heartbeat(timeout=5) is not None
        udp.mav.param_request_read_send(1, 1, b"FRAME_CLASS", -1)
        m = recv(udp, "PARAM_VALUE", 3, lambda m: m.param_id == "FRAME_CLASS")
        assert m is not None and m.param_value == 2
    finally:
        udp.close()


def test_messages_are_routed_between_links_like_ardupilot(shared):
    proc, gcs = shared
    companion = mavutil.mavlink_connection(f"tcp:127.0.0.1:{proc.port}", source_system=1, source_component=191,
                                           dialect="ardupilotmega")
    try:
        assert companion.wait_heartbeat(timeout=5) is not None
        # like ArduPilot, broadcasts go to links where some system has been seen: the GCS says hello first
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        time.sleep(0.2)
        companion.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        hb = recv(gcs, "HEARTBEAT", 3, lambda m: (m.get_srcSystem(), m.get_srcComponent()) == (1, 191))
        assert hb is not None and hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER  # forwarded to the GCS
        gcs.mav.command_long_send(1, 191, 31000, 0, 7, 0, 0, 0, 0, 0, 0)  # for the companion, not the autopilot
        fwd = recv(companion, "COMMAND_LONG", 3, lambda m: m.command == 31000)
        assert fwd is not None and fwd.param1 == 7 and fwd.get_srcSystem() == 255
        assert recv(gcs, "COMMAND_ACK", 1.0, lambda m: m.command == 31000) is None  # the autopilot stays out
    finally:
        companion.close()


def test_a_new_plant_has_its_physics_compiled_before_the_first_moving_step():
    """In a fresh process, building a Plant compiles (or loads) the numba kernels that a moving boat runs,
    so the first step after arming does not stall the simulator's streams."""
    probe = ("from sim.mavlink.plant import Plant\n"
             "from sim.scenario import load_scenario\n"
             "from sim.boat import _integrate\n"
             "from sim.geometry import _hull_collides\n"
             "assert not _integrate.signatures\n"
             "Plant(load_scenario('primary'), 0)\n"
             "print(len(_integrate.signatures), len(_hull_collides.signatures))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert all(int(n) >= 1 for n in out.stdout.split())


def test_watch_companion_shows_what_mavproxy_hides(sitl, tmp_path):
    """scripts/watch_companion.py on the simulator's UDP output prints a companion's (255/191) STATUSTEXT
    and NAMED_VALUE_FLOATs, which the simulator forwards once the watcher's heartbeat has been heard."""
    udp = free_udp_port()
    proc = sitl("--out", f"udp:127.0.0.1:{udp}", speedup=1)
    watcher = subprocess.Popen([sys.executable, "scripts/watch_companion.py", "--connect", f"udpin:127.0.0.1:{udp}",
                                "--seconds", "6", "--every", "0.5"], cwd=Path(__file__).resolve().parents[1],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    companion = proc.gcs(source_system=255, source_component=191)
    try:
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            companion.mav.heartbeat_send(18, 8, 0, 0, 4)
            companion.mav.statustext_send(6, b"UANOA: engaged: policy steering")
            companion.mav.named_value_float_send(0, b"rudder", 12.5)
            companion.mav.named_value_float_send(0, b"near_rng", 30.0)
            time.sleep(0.25)
        out, _ = watcher.communicate(timeout=20)
    finally:
        watcher.kill()
    assert "255/191 UANOA: engaged: policy steering" in out, out
    assert "near_rng 30.0 rudder 12.5" in out, out
