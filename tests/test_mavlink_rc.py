"""RC overrides as ArduPilot Rover takes them: the boat turns the commanded way, an override acts
only from SYSID_MYGCS and only in the stick modes, 65535 leaves and 0 releases a channel, and a channel
falls back to the radio RC_OVERRIDE_TIME (3 s, simulation time) after its last override. Without
radio, losing the overrides triggers the radio failsafe (HOLD)."""

from __future__ import annotations

import math
import time

import pytest

from sim.mavlink.params import ParamStore
from sim.mavlink.rc import rudder_deg_to_pwm, throttle_pct_to_pwm
from sitl_helpers import SitlFactory, arm_when_ready, command, recv, set_mode, set_param, wait_gps

SPEEDUP = 5
CRUISE_PWM = throttle_pct_to_pwm(ParamStore()["CRUISE_THROTTLE"])
LEAVE = 65535


@pytest.fixture(scope="module")
def boat(tmp_path_factory):
    factory = SitlFactory(tmp_path_factory.mktemp("rc"))
    proc = factory(speedup=SPEEDUP)
    conn = proc.gcs()
    assert wait_gps(conn)
    assert command(conn, 511, 36, 100_000).result == 0  # SERVO_OUTPUT_RAW at 10 Hz
    assert command(conn, 511, 30, 100_000).result == 0  # ATTITUDE at 10 Hz
    yield proc, conn
    conn.close()
    factory.stop_all()


def override(conn, ch1: int, ch3: int = LEAVE, sysid: int = 255) -> None:
    conn.mav.srcSystem = sysid
    conn.mav.rc_channels_override_send(1, 1, ch1, LEAVE, ch3, LEAVE, LEAVE, LEAVE, LEAVE, LEAVE)
    conn.mav.srcSystem = 255


def steer(conn, ch1: int, ch3: int, wall_s: float, kind: str = "ATTITUDE") -> list:
    """Send overrides at 20 Hz (wall) for ``wall_s``; return the ``kind`` messages seen meanwhile."""
    seen, end = [], time.monotonic() + wall_s
    while time.monotonic() < end:
        override(conn, ch1, ch3)
        t_next = time.monotonic() + 0.05
        while time.monotonic() < t_next:
            m = conn.recv_match(blocking=True, timeout=0.01)
            if m is not None and m.get_type() == kind:
                seen.append(m)
    return seen


def servo1(conn, timeout_s: float = 2.0) -> int:
    recv(conn, "SERVO_OUTPUT_RAW", timeout_s)  # skip one already in the pipe
    return recv(conn, "SERVO_OUTPUT_RAW", timeout_s).servo1_raw


def test_rudder_override_turns_the_boat_the_commanded_way_then_expires(boat):
    _, conn = boat
    assert set_mode(conn, 0).result == 0 and arm_when_ready(conn).result == 0
    att = steer(conn, rudder_deg_to_pwm(20), CRUISE_PWM, 10.0 / SPEEDUP)  # 10 s of starboard rudder
    assert att[0].yaw == pytest.approx(0.0, abs=0.05)  # open_water starts heading north
    assert math.degrees(att[-1].yaw) > 15 and att[-1].yawspeed > 0.05  # clockwise = to starboard
    att = steer(conn, rudder_deg_to_pwm(-20), CRUISE_PWM, 6.0 / SPEEDUP)
    assert att[-1].yawspeed < -0.05  # port rudder turns it back
    port_pwm = 1500 - 500 * 20 / 30
    fresh = None
    while (m := conn.recv_match(type="SERVO_OUTPUT_RAW", blocking=False)) is not None or fresh is None:
        fresh = m or recv(conn, "SERVO_OUTPUT_RAW", 2)  # the newest servo report before the last override
    t_before = fresh.time_usec * 1e-6  # the last override reaches the simulator at or after this time
    override(conn, rudder_deg_to_pwm(-20), CRUISE_PWM)
    servo = []
    while not servo or servo[-1].servo1_raw != 1500:
        m = recv(conn, "SERVO_OUTPUT_RAW", 10)
        assert m is not None
        servo.append(m)
    t_release = servo[-1].time_usec * 1e-6
    held = [m for m in servo if m.time_usec * 1e-6 < t_before + 2.8]
    assert held and all(m.servo1_raw == pytest.approx(port_pwm, abs=2) for m in held)  # still overridden
    # RC_OVERRIDE_TIME = 3 s after the last override (stamped at the physics step, up to 0.1 s before a report)
    assert t_before + 2.85 <= t_release <= t_before + 3.6
    rc = recv(conn, "RC_CHANNELS", 5)
    assert rc.chan1_raw == 1500


def test_leave_release_sysid_and_mode_rules(boat):
    _, conn = boat
    assert set_mode(conn, 0).result == 0
    override(conn, 1800, 1500)
    held = servo1(conn)
    assert held == pytest.approx(1500 + 500 * (1800 - 1530) / 470, abs=2)  # dead zone 30 µs
    override(conn, LEAVE, 1500)  # 65535: ch1 unchanged
    assert servo1(conn) == held
    override(conn, 0, 1500)  # 0: back to the radio at once
    assert servo1(conn) == 1500
    override(conn, 1900, 1500, sysid=200)  # not SYSID_MYGCS
    assert servo1(conn) == 1500
    set_param(conn, "RC_OPTIONS", 2, 6)  # bit 1: ignore MAVLink overrides
    override(conn, 1900, 1500)
    assert servo1(conn) == 1500
    set_param(conn, "RC_OPTIONS", 0, 6)
    assert set_mode(conn, 4).result == 0
    override(conn, 1900, 1500)  # HOLD ignores sticks
    assert servo1(conn) == 1500
    override(conn, 0, 0)
    assert set_mode(conn, 0).result == 0


def test_radio_failsafe_without_rc_frames_holds(boat):
    proc, conn = boat
    assert set_mode(conn, 0).result == 0
    set_param(conn, "SIM_RC_FAIL", 1, 2)  # the simulated radio sends no pulses; overrides are all there is
    text = recv(conn, "STATUSTEXT", 5, lambda m: "Failsafe" in m.text)
    assert text is not None and text.text == "Radio Failsafe"
    hb = recv(conn, "HEARTBEAT", 3, lambda m: m.custom_mode == 4)
    assert hb is not None and hb.system_status == 5  # HOLD, CRITICAL
    texts = steer(conn, 1500, 1500, 1.0, "STATUSTEXT")  # overrides are RC frames: the failsafe clears
    assert "Radio Failsafe Cleared" in [m.text for m in texts]
    set_param(conn, "SIM_RC_FAIL", 0, 2)
    assert "radio failsafe" in proc.log()
