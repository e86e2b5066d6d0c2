"""Faults and bad input: what the companion does when the link, the sensors or its own process fail.

- 10,000 malformed frames (random bytes, truncated frames, bad CRCs, valid frames of random message ids
  with random payloads, fields set to NaN/inf/out of range) go through the companion's real receive path
  (``MavlinkLink`` over pymavlink's parser, fed from memory) between a fake vehicle's own messages: no
  crash, no handler error, every override within 1000-2000 µs on ch1/ch3 (65535/0 elsewhere) or a full
  release, never a NaN in front of the policy;
- each kind of bad field on its own: refused, counted and logged; the companion steers on or stops with
  the failsafe of the sensor it lost, never on the bad value;
- a 50 m GNSS jump moves the estimate by less than 3 m; a rangefinder dropout gives the failsafe
  (amidships, HOLD, released, STATUSTEXT);
- with real processes: the link cut and restored mid-mission (a TCP proxy in the test), a corrupted
  checkpoint at start, SIGTERM and SIGKILL of a steering companion, and strays on the link.

Each test prints its figures on lines starting with ``FIGURE`` (``pytest -s``); ``scripts/fault_suite.py``
runs this file and lists them.
"""

from __future__ import annotations

import os
import re
import select
import signal
import socket
import struct
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.clock import ManualClock
from companion.controller import PARAMS, Companion, CompanionConfig
from companion.goals import waypoints_from_items
from companion.link import MavlinkLink
from companion.policy_runtime import PolicyRuntime
from companion_fakes import HOLD, MANUAL, FakeVehicle, FixedPolicy, Harness, SeekGoalPolicy
from sim.mavlink.rc import throttle_pct_to_pwm
from sitl_helpers import SitlFactory, command, free_port, recv, set_mode, start_companion, wait_gps

NAN, INF = float("nan"), float("inf")
SPEEDUP = 5.0
# The signal tests sail at 2x with 2 s stale limits (vehicle s; 1 s wall). They were slowed when they
# failed together on about one CI run in three, then thought to be a loaded host; the cause proved to be
# the simulator's path search on this 3 km chart holding the GIL for over 10 s (fixed in sim.planning by
# capping the search grid, MAX_SEARCH_CELLS). The slower boat is kept as margin, not as the fix.
SIGNALS_SPEEDUP = 2.0
SIGNALS_STALE_S = 2.0
SIGNALS_COMPANION = ("--sensor-stale", str(SIGNALS_STALE_S), "--position-stale", str(SIGNALS_STALE_S))
CRUISE_PWM = throttle_pct_to_pwm(27.67)
LEAVE, RELEASE = 65535, 0


def figure(name: str, value, unit: str = "") -> None:
    print(f"FIGURE {name}: {value}{(' ' + unit) if unit else ''}")


def override_problems(overrides) -> list[str]:
    """Every RC_CHANNELS_OVERRIDE must give ch1 and ch3 both back (0) or both in 1000-2000, with 65535 on
    ch2, ch4-8 and 0 on ch9-18."""
    bad = []
    for m in overrides:
        ch = [getattr(m, f"chan{i}_raw") for i in range(1, 19)]
        ours = (ch[0], ch[2]) == (RELEASE, RELEASE) or (1000 <= ch[0] <= 2000 and 1000 <= ch[2] <= 2000)
        ok = ours and all(ch[i] == LEAVE for i in (1, 3, 4, 5, 6, 7)) and all(c == 0 for c in ch[8:])
        if not ok:
            bad.append(str(ch))
    return bad


class RecordingRandomPolicy:
    """Random rudder (so every PWM is exercised); keeps every observation it is shown."""

    name = "recording-random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.observations: list[np.ndarray] = []

    def initial_state(self, n: int):
        return None

    def reset_state(self, state, mask):
        return None

    def act(self, observation, state):
        self.observations.append(np.array(observation, dtype=float))
        return self.rng.integers(0, 13, size=np.atleast_2d(observation).shape[0]), None


# ================================================================ the real receive path, fed from memory
class MemoryMavfile(mavutil.mavfile):
    """A pymavlink connection whose wire is two byte buffers: ``inbox`` (to the companion), ``outbox``."""

    def __init__(self, source_system: int = 255, source_component: int = 0) -> None:
        self.inbox = bytearray()
        self.outbox = bytearray()
        super().__init__(None, "memory", source_system=source_system, source_component=source_component)

    def recv(self, n=None) -> bytes:
        n = len(self.inbox) if n is None else n
        out = bytes(self.inbox[:n])
        del self.inbox[:n]
        return out

    def write(self, buf) -> None:
        self.outbox += buf

    def select(self, timeout) -> bool:
        return bool(self.inbox)

    def close(self) -> None:
        pass


def frame(msgid: int, payload: bytes, src=(1, 1), seq: int = 0) -> bytes:
    """A MAVLink 2 frame with a correct CRC for any payload."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, src[0], src[1], msgid & 0xFFFF,
                         msgid >> 16)
    crc = mavlink2.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink2.mavlink_map[msgid].crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def bad_field_messages(v: FakeVehicle, t_s: float) -> list:
    """The vehicle's own message kinds with one field NaN, infinite or out of its range."""
    ms = int(t_s * 1000)
    lat, lon = v.origin.to_latlon_e7(*v.ne)
    dist = [500] * 13 + [65535] * 59
    od = lambda inc, off, mx=3000, frame=12: v.make("obstacle_distance", int(t_s * 1e6), 0, dist, 15, 20, mx,  # noqa
                                                    inc, off, frame)
    gpi = lambda la, lo, vx=0, vy=0, hdg=0: v.make("global_position_int", ms, la, lo, 0, 0, vx, vy, 0, hdg)  # noqa
    par = lambda name, val: v.make("param_value", name.encode(), val, 9, 20, 0)  # noqa
    out = [v.make("attitude", ms, 0.0, 0.0, yaw, 0.0, 0.0, rate)
           for yaw, rate in ((NAN, 0.0), (INF, 0.0), (-INF, 0.0), (1e30, 0.0), (0.0, NAN), (0.0, -INF), (0.0, 1e9))]
    out += [gpi(2**31 - 1, lon), gpi(lat, -2**31), gpi(lat, lon, hdg=40000), gpi(lat, lon, vx=32767, vy=-32768)]
    out += [od(NAN, -90.0), od(INF, -90.0), od(-15.0, -90.0), od(15.0, NAN), od(15.0, INF), od(15.0, -1e9),
            od(15.0, -90.0, mx=0)]
    out += [v.make("vfr_hud", 0.0, g, 0, 0, 0.0, 0.0) for g in (NAN, INF, -3.0, 1e6)]
    out += [par(n, x) for n in ("RC1_TRIM", "RC1_MIN", "RC1_MAX", "RC3_TRIM", "RC1_DZ", "CRUISE_THROTTLE",
                                "SIM_SPEEDUP", "SYSID_MYGCS", "RC1_REVERSED") for x in (NAN, INF, -INF, 1e9, -5.0)]
    out += [v.make("home_position", 2**31 - 1, lon, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
            v.make("distance_sensor", ms, 20, 0, 5, 0, 200, 0, 0),
            v.make("mission_item_int", 255, 191, 1, 6, 16, 0, 1, NAN, INF, 0.0, 0.0, 2**31 - 1, lon, 0.0, 0),
            v.make("mission_item", 255, 191, 1, 6, 16, 0, 1, NAN, INF, 0.0, 0.0, NAN, INF, 0.0, 0),
            v.make("mission_count", 255, 191, 65535, 0)]
    return out


class FuzzRig:
    """Companion ← MavlinkLink ← pymavlink parser ← bytes: the vehicle's frames with the fuzz between them."""

    def __init__(self, monkeypatch, seed: int = 1) -> None:
        monkeypatch.setattr(mavutil, "mavlink_connection",
                            lambda *a, **k: MemoryMavfile(k.get("source_system", 255), k.get("source_component", 0)))
        self.link = MavlinkLink("memory", 255, 191, silence_timeout_s=0)
        self.conn: MemoryMavfile = self.link.conn
        self.clock = ManualClock(100.0)
        self.vehicle = FakeVehicle()
        self.vehicle.mission = [(400.0, 0.0), (400.0, 400.0)]
        self.vehicle.armed = True
        self.vehicle.moving = True
        self.vehicle.gps_fix_type = 3  # GPS_RAW_INT with a 3D fix, as a Rover streams it
        self.policy = RecordingRandomPolicy(seed)
        self.companion = Companion(CompanionConfig(), self.link, self.clock, PolicyRuntime(self.policy))
        self.vehicle.armed = False  # heard first disarmed: a companion started on an armed boat waits for the pilot
        self.companion.handle(self.vehicle.heartbeat())
        self.vehicle.armed = True
        self.parser = mavlink2.MAVLink(None)  # reads what the companion sends
        self.sent: list = []
        self.rng = np.random.default_rng(seed)
        self.counts = dict.fromkeys(("random_bytes", "truncated", "bad_crc", "random_payload", "bad_fields"), 0)
        self.genuine = 0
        self.steering_s = 0.0
        self._next_hb = self._next_sensor = self.clock.now()
        self._not_manual_since: float | None = None
        self._ids = sorted(mavlink2.mavlink_map)

    # ------------------------------------------------------------------------------------ the fuzz
    def _genuine_frame(self) -> bytes:
        return bytes(self.vehicle.sensors(self.clock.now())[self.rng.integers(0, 3)].get_msgbuf())

    def garbage(self) -> bytes:
        kind = list(self.counts)[self.rng.integers(0, len(self.counts))]
        self.counts[kind] += 1
        rng = self.rng
        if kind == "random_bytes":
            blob = rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes()
            return (b"\xfd" + blob) if rng.random() < 0.3 else blob
        if kind == "truncated":
            f = self._genuine_frame()
            return f[:rng.integers(1, len(f))]
        if kind == "bad_crc":
            f = bytearray(self._genuine_frame())
            i = int(rng.integers(1, len(f)))
            f[i] ^= 1 << int(rng.integers(0, 8))
            return bytes(f)
        if kind == "random_payload":
            msgid = int(self._ids[rng.integers(0, len(self._ids))])
            size = mavlink2.mavlink_map[msgid].unpacker.size
            payload = rng.integers(0, 256, int(rng.integers(1, size + 1)), dtype=np.uint8).tobytes()
            src = (1, 1) if rng.random() < 0.8 else (int(rng.integers(0, 256)), int(rng.integers(0, 256)))
            return frame(msgid, payload, src, int(rng.integers(0, 256)))
        msgs = bad_field_messages(self.vehicle, self.clock.now())
        return bytes(msgs[rng.integers(0, len(msgs))].get_msgbuf())

    # ------------------------------------------------------------------------------------ the loop
    def step(self, dt_s: float, n_garbage: int) -> None:
        v, c = self.vehicle, self.companion
        self.clock.advance(dt_s)
        v.advance(dt_s)
        now = self.clock.now()
        frames = []
        if now >= self._next_hb - 1e-9:
            self._next_hb += 1.0
            frames.append(bytes(v.heartbeat().get_msgbuf()))
        if now >= self._next_sensor - 1e-9:
            self._next_sensor += 0.1
            frames += [bytes(m.get_msgbuf()) for m in v.sensors(now)]
        self.genuine += len(frames)
        for _ in range(n_garbage):
            frames.insert(int(self.rng.integers(0, len(frames) + 1)), self.garbage())
        self.conn.inbox += b"".join(frames)
        for _ in range(100_000):
            msg = self.link.recv(0.0002)
            if msg is not None:
                c.handle(msg)
                c.tick()
            elif not self.conn.inbox:
                break
        c.tick()
        out, self.conn.outbox = bytes(self.conn.outbox), bytearray()
        for msg in self.parser.parse_buffer(out) or []:
            self.sent.append(msg)
            for reply in v.answer(msg):
                self.conn.inbox += bytes(reply.get_msgbuf())
        # the pilot: after a failsafe HOLD, back to MANUAL two seconds later
        if v.mode != MANUAL:
            self._not_manual_since = self._not_manual_since or now
            if now - self._not_manual_since > 2.0:
                v.mode, self._not_manual_since = MANUAL, None
        if c.engaged:
            self.steering_s += dt_s


def test_ten_thousand_malformed_frames_through_the_real_parser_never_crash_or_steer_wrong(monkeypatch):
    rig = FuzzRig(monkeypatch)
    t0 = time.perf_counter()
    for _ in range(300):  # 3 s of clean traffic: the companion engages
        rig.step(0.01, 0)
    assert rig.companion.engaged
    while sum(rig.counts.values()) < 10_000:
        rig.step(0.01, 1)
    for _ in range(100):
        rig.step(0.01, 0)
    wall = time.perf_counter() - t0
    c = rig.companion
    overrides = [m for m in rig.sent if m.get_type() == "RC_CHANNELS_OVERRIDE"]
    bad = override_problems(overrides)
    obs = np.array([np.ravel(o) for o in rig.policy.observations])
    steer = [m for m in overrides if m.chan1_raw not in (0, LEAVE)]
    figure("fuzz frames fed", f"{sum(rig.counts.values())} malformed ({rig.counts}) among {rig.genuine} genuine")
    figure("fuzz parser errors (BAD_DATA)", rig.conn.mav.total_receive_errors)
    figure("fuzz crashes / handler errors / link parse exceptions", f"0 / {c.handler_errors} / {rig.link.parse_errors}")
    figure("fuzz overrides sent / out of range", f"{len(overrides)} / {len(bad)}")
    figure("fuzz rudder PWMs used", sorted({m.chan1_raw for m in steer}))
    figure("fuzz decisions / non-finite observations", f"{len(obs)} / {int((~np.isfinite(obs)).any(axis=1).sum())}")
    figure("fuzz fields refused", dict(sorted(c.bad_inputs.items())))
    figure("fuzz time steering", f"{rig.steering_s:.0f} of {rig.clock.now() - 100:.0f} vehicle s; wall {wall:.1f} s")
    assert sum(rig.counts.values()) >= 10_000 and min(rig.counts.values()) >= 1500
    assert c.handler_errors == 0
    assert not bad, bad[:5]
    assert len(obs) >= 100 and np.isfinite(obs).all()
    assert np.isfinite(c.ekf.x).all() and np.isfinite(c.ekf.P).all()
    assert len({m.chan1_raw for m in steer}) >= 5  # it really steered through the fuzz
    assert c.bad_inputs  # and the targeted fields did reach its handlers (and were refused)


# ========================================================================== one bad field at a time
class CorruptingVehicle(FakeVehicle):
    """Its sensor messages of one kind carry a bad field while ``corrupting``; re-encoded, then parsed."""

    def __init__(self, kind: str, fields: dict) -> None:
        super().__init__()
        self.kind, self.fields = kind, fields
        self.corrupting = False
        self.corrupted = 0

    def sensors(self, t_s: float) -> list:
        out = super().sensors(t_s)
        if self.kind == "VFR_HUD":
            out.append(self.make("vfr_hud", 0.0, self.speed, 0, 0, 0.0, 0.0))
        if not self.corrupting:
            return out
        return [self._corrupt(m) if m.get_type() == self.kind else m for m in out]

    def _corrupt(self, msg):
        values = {f: getattr(msg, f) for f in msg.fieldnames}
        values.update(self.fields)
        self.corrupted += 1
        tx = self.fan_tx if msg.get_srcComponent() == self.fan_tx.srcComponent else self.tx  # from the same sender
        return self.rx.decode(bytearray(type(msg)(**values).pack(tx)))


CASES = [  # kind, bad fields, what the companion refuses, what it does when the field stays bad for 1.5 s
    ("ATTITUDE", {"yaw": NAN}, "ATTITUDE yaw", "steers"),  # the GNSS course takes over as heading
    ("ATTITUDE", {"yaw": INF}, "ATTITUDE yaw", "steers"),
    ("ATTITUDE", {"yawspeed": NAN}, "ATTITUDE yawspeed", "steers"),
    ("ATTITUDE", {"yawspeed": -INF}, "ATTITUDE yawspeed", "steers"),
    ("GLOBAL_POSITION_INT", {"lat": 2**31 - 1}, "GLOBAL_POSITION_INT position", "failsafe: position"),
    ("GLOBAL_POSITION_INT", {"lon": -2**31}, "GLOBAL_POSITION_INT position", "failsafe: position"),
    ("GLOBAL_POSITION_INT", {"hdg": 40000}, "GLOBAL_POSITION_INT hdg", "steers"),
    ("GLOBAL_POSITION_INT", {"vx": 32767, "vy": -32768}, "GLOBAL_POSITION_INT velocity", "steers"),
    ("OBSTACLE_DISTANCE", {"angle_offset": NAN}, "OBSTACLE_DISTANCE", "failsafe: rangefinder"),
    ("OBSTACLE_DISTANCE", {"increment_f": INF}, "OBSTACLE_DISTANCE", "failsafe: rangefinder"),
    ("OBSTACLE_DISTANCE", {"increment_f": NAN, "increment": 0}, "OBSTACLE_DISTANCE", "failsafe: rangefinder"),
    ("OBSTACLE_DISTANCE", {"max_distance": 0}, "OBSTACLE_DISTANCE", "failsafe: rangefinder"),
    ("VFR_HUD", {"groundspeed": NAN}, "VFR_HUD groundspeed", "steers"),
    ("PARAM_VALUE", {"RC1_TRIM": NAN}, "parameter RC1_TRIM", "steers"),
    ("PARAM_VALUE", {"RC1_MAX": 1e9}, "parameter RC1_MAX", "steers"),
    ("PARAM_VALUE", {"CRUISE_THROTTLE": INF}, "parameter CRUISE_THROTTLE", "steers"),
    ("PARAM_VALUE", {"SYSID_MYGCS": NAN}, "parameter SYSID_MYGCS", "steers"),
    ("PARAM_VALUE", {"SIM_SPEEDUP": INF}, "parameter SIM_SPEEDUP", "steers"),
]


@pytest.mark.parametrize("kind, fields, refused, outcome", CASES,
                         ids=[f"{k}-{'-'.join(f'{a}={b}' for a, b in f.items())}" for k, f, _, _ in CASES])
def test_a_bad_field_is_refused_and_never_reaches_the_policy_or_the_sticks(kind, fields, refused, outcome, caplog):
    policy = RecordingRandomPolicy()
    vehicle = CorruptingVehicle(kind, fields)
    vehicle.mission, vehicle.armed, vehicle.moving = [(400.0, 0.0)], True, True
    h = Harness(CompanionConfig(), policy, vehicle)
    h.run(3.0)
    c = h.companion
    assert c.engaged
    start, n_obs, pwm0 = len(h.link.sent), len(policy.observations), (c.steer_pwm, c.throttle_pwm, c.clock.scale)
    vehicle.corrupting = True
    with caplog.at_level("WARNING"):
        for _ in range(15):  # 1.5 s of the bad field (params: an unsolicited PARAM_VALUE every 0.1 s)
            if kind == "PARAM_VALUE":
                for name, value in fields.items():
                    vehicle.corrupted += 1
                    h.deliver(vehicle.make("param_value", name.encode(), value, 9, len(PARAMS), 0))
            h.run(0.1)
    overrides = h.link.of_type("RC_CHANNELS_OVERRIDE", start)
    obs = np.array([np.ravel(o) for o in policy.observations[n_obs:]])
    assert c.handler_errors == 0
    assert not override_problems(overrides)
    assert obs.size == 0 or np.isfinite(obs).all()
    assert c.bad_inputs.get(refused, 0) >= 1 and any(f"ignored {refused}" in r.getMessage() for r in caplog.records)
    if outcome == "steers":
        assert c.engaged and c.failsafes == 0 and len(obs) >= 2
        if kind == "PARAM_VALUE":  # the calibration, throttle and clock stayed as they were
            assert (c.throttle_pwm, c.clock.scale) == pwm0[1:] and c.sysid == 255
    else:
        word = outcome.split(": ")[1]
        assert not c.engaged and c.failsafes == 1
        assert any(word in m.text and "failsafe" in m.text for m in h.link.of_type("STATUSTEXT", start))
    figure(f"bad field {kind} {fields}", f"{vehicle.corrupted} sent, {c.bad_inputs.get(refused, 0)} refused -> "
                                         f"{'steers on' if c.engaged else 'failsafe'}")


def test_waypoints_without_a_usable_position_or_radius_are_not_sailed():
    def item(x, y, p2=0.0, kind="MISSION_ITEM"):
        cls = (mavlink2.MAVLink_mission_item_message if kind == "MISSION_ITEM"
               else mavlink2.MAVLink_mission_item_int_message)
        return cls(255, 191, 1, 6, 16, 0, 1, 0.0, p2, 0.0, 0.0, x, y, 0.0, 0)

    items = [item(NAN, 10.0), item(63.0, INF), item(95.0, 10.0), item(2**31 - 1, 0, kind="MISSION_ITEM_INT"),
             item(63.0, 10.0, NAN), item(63.0, 10.0, INF), item(63.0, 10.0, 7.0)]
    wps = waypoints_from_items(items, 5.0)
    assert [(w.lat_deg, w.lon_deg, w.radius_m) for w in wps] == [(63.0, 10.0, 5.0)] * 2 + [(63.0, 10.0, 7.0)]


# ============================================================================ estimator and sensors
def test_a_50_m_gnss_jump_is_rejected_by_the_estimate():
    h = Harness(CompanionConfig(), SeekGoalPolicy())
    h.vehicle.mission = [(400.0, 0.0)]
    h.vehicle.armed = h.vehicle.moving = True
    h.run(5.0)
    c = h.companion
    assert c.engaged
    h.vehicle.gnss_offset = np.array([50.0, 0.0])  # every fix 50 m north of the truth for 2 s
    errors = []
    for _ in range(20):
        h.run(0.1)
        errors.append(float(np.hypot(*(c.ekf.position_ne() - h.vehicle.ne))))
    h.vehicle.gnss_offset = np.zeros(2)
    h.run(2.0)
    after = float(np.hypot(*(c.ekf.position_ne() - h.vehicle.ne)))
    figure("GNSS 50 m jump for 2 s: largest estimate error", f"{max(errors):.2f}", "m")
    figure("GNSS jump: fixes rejected", c.ekf.rejected["position"])
    assert max(errors) < 3.0 and after < 1.0
    assert c.ekf.rejected["position"] >= 15 and c.engaged and c.failsafes == 0


def test_rangefinder_dropout_gives_the_failsafe_in_order():
    h = Harness(CompanionConfig(), FixedPolicy(action=12))  # hard to starboard until the fan goes
    h.vehicle.mission, h.vehicle.armed = [(400.0, 0.0)], True
    h.run(3.0)
    start, t_lost = len(h.link.sent), h.clock.now()
    h.vehicle.send_ranges = False
    h.run(1.0)
    sent = [m for _, m in h.link.sent[start:]]
    kinds = [m.get_type() for m in sent]
    i_centre = next(i for i, m in enumerate(sent) if kinds[i] == "RC_CHANNELS_OVERRIDE" and m.chan1_raw == 1500)
    i_hold = next(i for i, m in enumerate(sent) if kinds[i] == "COMMAND_LONG" and m.command == 176 and m.param2 == HOLD)
    i_release = next(i for i, m in enumerate(sent) if kinds[i] == "RC_CHANNELS_OVERRIDE" and m.chan1_raw == 0)
    i_text = next(i for i, m in enumerate(sent) if kinds[i] == "STATUSTEXT" and "failsafe: rangefinder" in m.text)
    t_fs = next(t for t, text in h.companion.events if "failsafe" in text)
    figure("rangefinder dropout -> failsafe", f"{t_fs - t_lost:.2f}", "s (limit 0.5 s + one sensor period)")
    assert i_centre < i_hold < i_release < i_text
    assert 0.5 <= t_fs - t_lost <= 0.65 and h.vehicle.mode == HOLD and not h.companion.engaged


# ====================================================================================== real processes
LONG_RUN = """
name = "long_run"
description = "Open water far from everything: the episode outlasts every test."
step_limit = 100000
[bounds]
north_m = [0.0, 3000.0]
east_m = [0.0, 3000.0]
[start]
north_m = 1500.0
east_m = 1500.0
heading_deg = 0.0
[goal]
north_m = 2900.0
east_m = 2900.0
radius_m = 5.0
"""


@pytest.fixture(scope="module")
def long_run(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("scenario") / "long_run.toml"
    path.write_text(LONG_RUN)
    return str(path)


def watch_gcs(sim):
    """A GCS straight on the simulator: heard (so it gets the others' broadcasts), RC_CHANNELS at 10 Hz."""
    gcs = sim.gcs()
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert wait_gps(gcs)
    assert command(gcs, 511, 65, 100_000).result == 0
    return gcs


def drain(conn):
    """The newest RC_CHANNELS already received (reading everything waiting)."""
    newest = None
    while (m := conn.recv_match(blocking=False)) is not None:
        if m.get_type() == "RC_CHANNELS":
            newest = m
    return newest or recv(conn, "RC_CHANNELS", 2.0)


def wait_steering(gcs, timeout_s: float = 40.0):
    return recv(gcs, "RC_CHANNELS", timeout_s, lambda m: m.chan3_raw == CRUISE_PWM)


def log_text(log_dir: Path) -> str:
    try:
        return (Path(log_dir) / "companion.log").read_text()
    except FileNotFoundError:
        return ""


class TcpProxy:
    """127.0.0.1:``port`` → the simulator; ``cut()`` closes every connection and stops listening,
    ``restore()`` listens again on the same port."""

    def __init__(self, target_port: int) -> None:
        self.target = ("127.0.0.1", target_port)
        self.port = free_port()
        self.lock = threading.Lock()
        self.pairs: list[tuple[socket.socket, socket.socket]] = []
        self.accepted_at: list[float] = []
        self.listener: socket.socket | None = None
        self.running = True
        self.restore()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def restore(self) -> None:
        with self.lock:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", self.port))
            s.listen(4)
            self.listener = s

    def cut(self) -> None:
        with self.lock:
            for s in [self.listener, *[x for pair in self.pairs for x in pair]]:
                if s is not None:
                    s.close()
            self.listener, self.pairs = None, []

    def close(self) -> None:
        self.running = False
        self.cut()
        self.thread.join(2.0)

    def _loop(self) -> None:
        while self.running:
            with self.lock:
                socks = ([self.listener] if self.listener else []) + [x for pair in self.pairs for x in pair]
            try:
                readable, _, _ = select.select(socks, [], [], 0.02)
            except (OSError, ValueError):
                continue  # cut() closed a socket under us
            with self.lock:
                for s in readable:
                    if s is self.listener:
                        client, _ = s.accept()
                        upstream = socket.create_connection(self.target, timeout=2.0)
                        client.setblocking(True)
                        upstream.settimeout(None)
                        self.pairs.append((client, upstream))
                        self.accepted_at.append(time.monotonic())
                        continue
                    pair = next((p for p in self.pairs if s in p), None)
                    if pair is None:
                        continue
                    other = pair[1] if s is pair[0] else pair[0]
                    try:
                        data = s.recv(65536)
                        if data:
                            other.sendall(data)
                    except OSError:
                        data = b""
                    if not data:
                        for x in pair:
                            x.close()
                        self.pairs.remove(pair)


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait(5)


def test_link_cut_mid_mission_reconnects_and_waits_for_the_pilot(tmp_path, factory, procs, long_run):
    sim = factory(scenario=long_run, speedup=SPEEDUP)
    gcs = watch_gcs(sim)
    proxy = TcpProxy(sim.port)
    try:
        procs.append(start_companion(proxy.port, tmp_path / "comp"))
        assert wait_steering(gcs) is not None, log_text(tmp_path / "comp")[-3000:]
        t_cut = time.monotonic()
        proxy.cut()  # the radio link goes
        expired = recv(gcs, "RC_CHANNELS", 5.0, lambda m: m.chan3_raw == 1500)
        t_expired = time.monotonic()
        time.sleep(max(0.0, 2.0 - (time.monotonic() - t_cut)))  # 2 s wall = 10 s of vehicle time without link
        proxy.restore()
        t_restore = time.monotonic()
        deadline = t_restore + 10.0
        while not [t for t in proxy.accepted_at if t >= t_restore] and time.monotonic() < deadline:
            time.sleep(0.01)
        reconnected = [t for t in proxy.accepted_at if t >= t_restore]
        assert reconnected, log_text(tmp_path / "comp")[-2000:]
        # back on the link, heard by the vehicle, but it does not steer: the pilot has not re-engaged it
        assert recv(gcs, "HEARTBEAT", 10.0, lambda m: m.get_srcComponent() == 191 and m.get_srcSystem() == 255)
        t_back = time.monotonic()
        channels, modes = [], set()
        while time.monotonic() < t_back + 3.0:  # 15 s of vehicle time
            m = recv(gcs, ["RC_CHANNELS", "HEARTBEAT"], 1.0)
            if m is None:
                continue
            if m.get_type() == "RC_CHANNELS":
                channels.append((m.chan1_raw, m.chan3_raw))
            elif m.get_srcComponent() == 1:
                modes.add((m.custom_mode, bool(m.base_mode & 128)))
        assert channels and set(channels) == {(1500, 1500)}
        assert modes == {(MANUAL, True)}  # armed in MANUAL all along: only the latch keeps it off the sticks
        text = log_text(tmp_path / "comp")
        assert "generation 2" in text and "failsafe" in text and "standing by after" in text
        # the pilot flips to HOLD and back to MANUAL: it steers again
        assert set_mode(gcs, HOLD).result == 0
        time.sleep(0.3)
        t_pilot = time.monotonic()
        assert set_mode(gcs, MANUAL).result == 0
        assert wait_steering(gcs, 10.0) is not None, log_text(tmp_path / "comp")[-2000:]
        t_steer = time.monotonic()
    finally:
        proxy.close()
    figure("link cut: overrides expired on the vehicle after", f"{t_expired - t_cut:.2f}",
           f"s wall ({(t_expired - t_cut) * SPEEDUP:.1f} s vehicle, RC_OVERRIDE_TIME 3 s)")
    figure("link restored -> companion reconnected", f"{reconnected[0] - t_restore:.2f}", "s wall")
    figure("pilot re-engages (MANUAL) -> steering", f"{t_steer - t_pilot:.2f}", "s wall")
    assert expired is not None


def test_a_corrupted_checkpoint_is_a_clear_error_at_start_and_nothing_is_sent(tmp_path, procs):
    from policies.agents import NetConfig, QPolicy, build_net  # a real checkpoint, then cut in half

    good = QPolicy("uanoa", build_net("uanoa", NetConfig()), NetConfig()).save(tmp_path / "good.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    vehicle.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.listen(1)
    vehicle.settimeout(0.1)
    received = bytearray()
    t0 = time.monotonic()
    p = start_companion(vehicle.getsockname()[1], tmp_path / "comp", "--checkpoint", str(bad), policy="uanoa")
    procs.append(p)
    conns = []
    while p.poll() is None and time.monotonic() - t0 < 60:
        try:
            conns.append(vehicle.accept()[0])
        except socket.timeout:
            pass
    for c in conns:
        c.settimeout(0.5)
        try:
            received += c.recv(65536)
        except OSError:
            pass
    vehicle.close()
    code = p.wait(5)
    t_exit = time.monotonic() - t0
    out = (tmp_path / "comp" / "stdout.log").read_text()
    msgs = mavlink2.MAVLink(None).parse_buffer(bytes(received)) or []
    figure("corrupted checkpoint: exit status", code, f"after {t_exit:.1f} s wall, {len(conns)} connections, "
                                                      f"{len(received)} bytes sent")
    assert code == 2
    assert "corrupted" in out and str(bad) in out and "Traceback" not in out
    assert not [m for m in msgs if m.get_type() == "RC_CHANNELS_OVERRIDE"] and not conns  # it never even connected


@pytest.fixture(scope="module")
def boat(tmp_path_factory, long_run):
    """One simulator for the signal tests, a GCS on it, and a first companion steering it."""
    tmp = tmp_path_factory.mktemp("signals")
    factory = SitlFactory(tmp)
    sim = factory(scenario=long_run, speedup=SIGNALS_SPEEDUP)
    gcs = watch_gcs(sim)
    comp = start_companion(sim.port, tmp / "comp1", *SIGNALS_COMPANION)
    yield dict(sim=sim, gcs=gcs, comp=comp, tmp=tmp)
    for p in (comp,):
        if p.poll() is None:
            p.kill()
            p.wait(5)
    gcs.close()
    factory.stop_all()


def test_strays_on_a_real_link_change_nothing(boat):
    sim, gcs, tmp = boat["sim"], boat["gcs"], boat["tmp"]
    assert wait_steering(gcs) is not None, log_text(tmp / "comp1")[-3000:]
    stray = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sim.port}", source_system=2, source_component=1,
                                       dialect="ardupilotmega", autoreconnect=False)
    mav = stray.mav
    ranges = [100] * 13 + [65535] * 59  # an obstacle a metre off every ray
    seen, texts, nearest = [], [], []
    end = time.monotonic() + 10.0 / SIGNALS_SPEEDUP  # 10 s of vehicle time: 20 decisions
    while time.monotonic() < end:
        for src in ((2, 1), (1, 100), (255, 190)):  # another boat, another component, a ground station
            mav.srcSystem, mav.srcComponent = src
            mav.heartbeat_send(11, 3, 1, HOLD, 4)  # "disarmed, in HOLD"
            mav.obstacle_distance_send(0, 0, ranges, 15, 20, 3000, 15.0, -90.0, 12)
            mav.global_position_int_send(0, 634000000, 103000000, 0, 0, 500, 0, 0, 9000)
            mav.mission_count_send(255, 191, 9, 0)
        t_next = time.monotonic() + 0.05
        while time.monotonic() < t_next:
            m = recv(gcs, ["RC_CHANNELS", "STATUSTEXT", "NAMED_VALUE_FLOAT"], 0.02)
            if m is None:
                continue
            if m.get_type() == "RC_CHANNELS":
                seen.append(m.chan3_raw)
            elif m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m.name == "near_rng":
                nearest.append(round(m.value, 1))  # the companion's nearest return at each decision
    stray.close()
    figure("strays on the link: RC_CHANNELS reports while they sent / with the override", f"{len(seen)} / "
           f"{sum(1 for s in seen if s == CRUISE_PWM)}; decisions {len(nearest)}, nearest returns {set(nearest)} m")
    assert seen and set(seen) == {CRUISE_PWM}
    assert len(nearest) >= 10 and set(nearest) == {30.0}  # open water: the strays' 1 m obstacles never counted
    assert not [t for t in texts if t.startswith("UANOA") and ("disengaged" in t or "failsafe" in t)], texts
    assert "disengaged" not in log_text(tmp / "comp1")


def test_a_pause_of_the_simulator_and_the_companion_together_is_not_an_outage(boat):
    """A loaded machine, or a debugger, stops every process at once. Afterwards the last fan is
    as old as the pause, but the vehicle could not have sent a newer one: the companion waits for it
    (``companion.cli.run``) instead of failsafing, and steers on."""
    sim, gcs, comp, tmp = boat["sim"], boat["gcs"], boat["comp"], boat["tmp"]
    assert wait_steering(gcs) is not None, log_text(tmp / "comp1")[-3000:]
    failsafes = log_text(tmp / "comp1").count("failsafe: ")
    for pid in (sim.proc.pid, comp.pid):
        os.kill(pid, signal.SIGSTOP)
    pause_s = 4 * SIGNALS_STALE_S  # vehicle time: four times the companion's stale limits
    time.sleep(pause_s / SIGNALS_SPEEDUP)
    for pid in (comp.pid, sim.proc.pid):  # the companion first, so it wakes before any new frame
        os.kill(pid, signal.SIGCONT)
    time.sleep(1.0)
    after = drain(gcs)
    text = log_text(tmp / "comp1")
    figure(f"whole-machine pause of {pause_s / SIGNALS_SPEEDUP:.1f} s wall ({pause_s:.0f} s vehicle): failsafes",
           text.count("failsafe: ") - failsafes)
    assert text.count("failsafe: ") == failsafes, text[-2000:]
    assert after is not None and after.chan3_raw == CRUISE_PWM


def _log_lines(log_dir: Path) -> list[str]:
    return log_text(log_dir).splitlines()


def test_sigterm_releases_the_channels_and_completes_the_log(boat):
    sim, gcs, comp, tmp = boat["sim"], boat["gcs"], boat["comp"], boat["tmp"]
    assert wait_steering(gcs) is not None, log_text(tmp / "comp1")[-3000:]
    before = drain(gcs)
    assert before.chan3_raw == CRUISE_PWM
    n_expired = sim.log().count("expired")
    comp.send_signal(signal.SIGTERM)
    released = recv(gcs, "RC_CHANNELS", 5.0, lambda m: (m.chan1_raw, m.chan3_raw) == (1500, 1500))
    code = comp.wait(10)
    assert released is not None
    dt_sim = (released.time_boot_ms - before.time_boot_ms) / 1000.0
    figure("SIGTERM -> channels released on the vehicle", f"{dt_sim:.2f}", "s vehicle time (override expiry: 3 s)")
    lines = _log_lines(tmp / "comp1")
    assert code == 0
    assert dt_sim < 1.0 and sim.log().count("expired") == n_expired  # released by the companion, not expired
    assert any("channels released" in line for line in lines) and "stopping (SIGTERM)" in log_text(tmp / "comp1")
    assert lines[-1].endswith("companion stopped (exit status 0)")


def test_sigkill_leaves_the_boat_to_the_override_timeout_and_the_log_is_flushed(boat):
    sim, gcs, tmp = boat["sim"], boat["gcs"], boat["tmp"]
    comp = start_companion(sim.port, tmp / "comp2", "--log-level", "DEBUG", *SIGNALS_COMPANION)
    try:
        assert wait_steering(gcs) is not None, log_text(tmp / "comp2")[-3000:]
        time.sleep(1.0)
        before = drain(gcs)
        assert before.chan3_raw == CRUISE_PWM
        t_kill_wall = datetime.now()
        comp.kill()
        comp.wait(5)
    finally:
        if comp.poll() is None:
            comp.kill()
    reports = []
    while not reports or (reports[-1].chan1_raw, reports[-1].chan3_raw) != (1500, 1500):
        m = recv(gcs, "RC_CHANNELS", 10.0)
        assert m is not None
        reports.append(m)
    recovery = (reports[-1].time_boot_ms - before.time_boot_ms) / 1000.0
    held = [m for m in reports if m.time_boot_ms < before.time_boot_ms + 2700]
    figure("SIGKILL -> overrides gone on the vehicle (RC_OVERRIDE_TIME)", f"{recovery:.2f}",
           f"s vehicle time ({recovery / SIGNALS_SPEEDUP:.2f} s wall)")
    assert held and all(m.chan3_raw == CRUISE_PWM for m in held)  # still overridden for most of the 3 s ...
    assert 2.7 <= recovery <= 3.8  # ... and back to the radio (trim) when RC_OVERRIDE_TIME ran out
    assert "expired (RC_OVERRIDE_TIME 3.0 s)" in sim.log()
    text = log_text(tmp / "comp2")
    assert text.endswith("\n") and "engaged" in text  # nothing half-written
    last = re.match(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})", text.splitlines()[-1])
    lag = (t_kill_wall - datetime.strptime(last.group(1), "%Y-%m-%d %H:%M:%S,%f")).total_seconds()
    figure("SIGKILL: newest line in the log file before the kill", f"{lag:.2f}", "s (each line is flushed)")
    # a decision is logged every 0.5 s vehicle (0.25 s wall here); a block buffer would hold seconds of them
    assert lag < 3 * 0.5 / SIGNALS_SPEEDUP
