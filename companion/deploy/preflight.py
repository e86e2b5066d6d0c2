"""``uanoa-deploy preflight``: what must hold on the live vehicle before the companion may steer it.

One pymavlink connection as the companion (its sysid, compid 191) listens for the autopilot's
HEARTBEAT, asks for GPS_RAW_INT at 5 Hz (MAV_CMD_SET_MESSAGE_INTERVAL), reads the parameters below with
PARAM_REQUEST_READ (re-asked while unanswered) and measures the rate of OBSTACLE_DISTANCE over a window,
from any component of the vehicle's system as the companion takes it: the proximity sensor sends it at
its own rate, and ArduPilot routes it on (it neither sends it nor takes a rate request for it). Nothing
else on the vehicle is changed; no RC override is sent. Every receive has a timeout and the whole probe
ends by ``timeout_s``. Each check comes back PASS or FAIL with
the fix. Figures: MAVLINK-ROVER.md §1 (identity), §5 (parameters), §7 (RC override), §8 (rangefinder),
ArduPilot Rover's MODE_CH / MODE1..MODE6 (Rover/Parameters.cpp).
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from companion import serial_port
from companion.link import serial_device
from companion.perception import BODY_FRAMES, FanConfig, ranges_from_obstacle_distance, reaches_fan
from companion.protocol import GCS_SYSID_PARAMS
from sim.mavlink.rc import RC_OPTIONS_IGNORE_OVERRIDES

MAV_TYPE_SURFACE_BOAT = 11
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_INVALID = 3, 8
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_GPS_RAW_INT = 24
GPS_FIX_3D = 3
FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D fix", 3: "3D fix", 4: "DGPS", 5: "RTK float", 6: "RTK fixed",
             7: "static", 8: "PPP"}
MAV_TYPES = {0: "generic", 1: "fixed wing", 2: "quadrotor", 10: "ground rover", 11: "surface boat", 12: "submarine"}
MODE_MANUAL, MODE_HOLD = 0, 4
ROVER_MODES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
               8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}
MODE_PARAMS = tuple(f"MODE{i}" for i in range(1, 7))
PARAMS = ("FRAME_CLASS", *GCS_SYSID_PARAMS, "RC_OVERRIDE_TIME", "RC_OPTIONS", "FS_GCS_ENABLE", "RC1_MIN",
          "RC1_TRIM", "RC1_MAX", "RC1_DZ", "RC3_MIN", "RC3_TRIM", "RC3_MAX", "RC3_DZ", "RCMAP_ROLL", "RCMAP_THROTTLE",
          "MODE_CH", *MODE_PARAMS)
OPTIONAL_PARAMS = ("RC1_DZ", "RC3_DZ", "RCMAP_ROLL", "RCMAP_THROTTLE", "RC_OPTIONS", "FS_GCS_ENABLE")
"""Read when the vehicle has them; their absence is no failure (their defaults are what the companion assumes)."""
RC_OVERRIDE_TIME_RANGE_S = (0.5, 10.0)
"""Below 0.5 s a few lost frames on the telemetry link already drop the override (the companion sends at
20 Hz); above 10 s the boat keeps the last rudder that long after the companion stops. ArduPilot: 3 s."""
PWM_RANGE_US = (1000, 2000)
STEERING_CH, THROTTLE_CH = 1, 3
PARAM_RETRY_S = 0.7
PARAM_TRIES = 3
STREAM_WAIT_S = 3.0
"""How long a message type may stay away after it was requested before it counts as absent."""


@dataclass(frozen=True)
class PreflightOptions:
    connection: str
    baud: int = 921600
    companion_sysid: int = 255
    companion_compid: int = MAV_COMP_ID_ONBOARD_COMPUTER
    vehicle_sysid: int | None = None  # None: the first autopilot heard
    vehicle_compid: int = 1
    policy: str = "uanoa"
    checkpoint: str | None = None
    timeout_s: float = 10.0
    rate_window_s: float = 1.5
    min_rate_hz: float = 8.0
    decision_budget_s: float = 0.5  # the decision period (sim.vector_env.DECISION_PERIOD_S)
    signing_key: str | None = None  # key file: sign what preflight sends, as the companion will
    max_range_m: float | None = None  # the companion's --max-range ([policy] max_range_m)


@dataclass
class CheckResult:
    name: str
    ok: bool
    detail: str
    fix: str = ""

    def lines(self) -> list[str]:
        out = [f"{'PASS' if self.ok else 'FAIL'}  {self.name:<18} {self.detail}"]
        if not self.ok and self.fix:
            out.append(f"      {'':<18} fix: {self.fix}")
        return out


@dataclass
class Probe:
    """What the vehicle said during the probe."""

    error: str | None = None
    heartbeat: object | None = None
    other_heartbeats: list[tuple[int, int, int, int]] = field(default_factory=list)  # sysid, compid, type, ap
    params: dict[str, float] = field(default_factory=dict)
    gps: list = field(default_factory=list)
    obstacle_times: list[float] = field(default_factory=list)
    obstacle_last: object | None = None
    window_start: float | None = None
    elapsed_s: float = 0.0


def _fmt(v: float) -> str:
    return f"{v:g}"


def probe_vehicle(opts: PreflightOptions, clock: Callable[[], float] = time.monotonic) -> Probe:
    """Listen to the vehicle for at most ``opts.timeout_s`` (wall clock)."""
    os.environ["MAVLINK20"] = "1"  # MAVLink 2 from the first frame (OBSTACLE_DISTANCE needs it)
    from pymavlink import mavutil

    probe = Probe()
    t_start = clock()
    deadline = t_start + opts.timeout_s
    signing = None
    if opts.signing_key:
        from sim.mavlink.signing import Signing, SigningKeyError, load_key

        try:
            signing = Signing(load_key(opts.signing_key))
        except SigningKeyError as exc:
            probe.error = str(exc)
            return probe
    device = serial_device(opts.connection)
    others = serial_port.holders(device) if device else []
    if others:
        probe.error = (f"{device} is open in process {', '.join(map(str, others))} (the companion service?): two "
                       "programs on one serial port disturb each other; stop it first (sudo systemctl stop "
                       "uanoa-companion)")
        return probe
    try:
        conn = mavutil.mavlink_connection(opts.connection, baud=opts.baud, source_system=opts.companion_sysid,
                                          source_component=opts.companion_compid, dialect="ardupilotmega",
                                          autoreconnect=False, retries=0)
    except Exception as exc:  # serial.SerialException, OSError, ValueError from pymavlink's many transports
        probe.error = f"cannot open {opts.connection}: {exc}"
        return probe
    serial_port.claim(conn)
    if signing is not None:  # a keyed autopilot ignores unsigned requests; accept whatever it sends
        signing.attach(conn.mav, 0, lambda mav, msg_id: True)
    try:
        _listen(conn, opts, probe, clock, deadline)
    except (OSError, ConnectionError) as exc:
        probe.error = f"link {opts.connection} failed: {exc}"
    finally:
        try:
            conn.close()
        except OSError:
            pass
    probe.elapsed_s = clock() - t_start
    return probe


def _is_vehicle(msg, opts: PreflightOptions) -> bool:
    return (msg.autopilot != MAV_AUTOPILOT_INVALID and msg.get_srcComponent() == opts.vehicle_compid
            and (opts.vehicle_sysid is None or msg.get_srcSystem() == opts.vehicle_sysid))


def _listen(conn, opts: PreflightOptions, probe: Probe, clock, deadline: float) -> None:
    mav = conn.mav
    own_hb_s = -math.inf

    def own_heartbeat(now: float) -> float:
        mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 4)
        return now

    # 1. the autopilot's heartbeat
    while probe.heartbeat is None:
        now = clock()
        if now >= deadline:
            return
        if now - own_hb_s >= 1.0:
            own_hb_s = own_heartbeat(now)
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(0.25, deadline - now))
        if msg is None:
            continue
        if _is_vehicle(msg, opts):
            probe.heartbeat = msg
        elif msg.autopilot != MAV_AUTOPILOT_INVALID:
            seen = (msg.get_srcSystem(), msg.get_srcComponent(), msg.type, msg.autopilot)
            if seen not in probe.other_heartbeats:
                probe.other_heartbeats.append(seen)
    target = (probe.heartbeat.get_srcSystem(), probe.heartbeat.get_srcComponent())

    # 2. requests
    mav.command_long_send(*target, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_GPS_RAW_INT, 1e6 / 5.0, 0, 0, 0, 0, 0)
    t_req = clock()
    sent: dict[str, tuple[int, float]] = {}  # name -> (tries, last sent)

    def have(name: str) -> bool:  # either name of the override sysid will do
        return name in probe.params or (name in GCS_SYSID_PARAMS and any(p in probe.params for p in GCS_SYSID_PARAMS))

    def ask_params(now: float) -> None:
        for name in PARAMS:
            if have(name):
                continue
            if name == GCS_SYSID_PARAMS[1] and now - sent.get(GCS_SYSID_PARAMS[0], (0, math.inf))[1] < PARAM_RETRY_S:
                continue  # the 4.7 name only once the old one has gone unanswered
            tries, last = sent.get(name, (0, -math.inf))
            if tries < PARAM_TRIES and now - last >= PARAM_RETRY_S:
                mav.param_request_read_send(target[0], target[1], name.encode(), -1)
                sent[name] = (tries + 1, now)

    def params_done(now: float) -> bool:
        return all(have(n) or (sent.get(n, (0, 0))[0] >= PARAM_TRIES and now - sent[n][1] >= PARAM_RETRY_S)
                   for n in PARAMS)

    def obstacle_done(now: float) -> bool:
        if probe.window_start is None:
            return now - t_req >= STREAM_WAIT_S
        return now >= probe.window_start + opts.rate_window_s

    def gps_done(now: float) -> bool:
        if any(m.fix_type >= GPS_FIX_3D for m in probe.gps):
            return True
        return not probe.gps and now - t_req >= STREAM_WAIT_S  # no GPS_RAW_INT at all; otherwise wait for a fix

    # 3. listen until everything is in (or the deadline)
    settle_s = 0.3  # let the new message interval take effect before the rate window opens
    while True:
        now = clock()
        ask_params(now)
        if now - own_hb_s >= 1.0:
            own_hb_s = own_heartbeat(now)
        if (params_done(now) and obstacle_done(now) and gps_done(now)) or now >= deadline:
            return
        msg = conn.recv_match(type=["HEARTBEAT", "PARAM_VALUE", "GPS_RAW_INT", "OBSTACLE_DISTANCE"],
                              blocking=True, timeout=min(0.1, max(deadline - now, 0.0)))
        if msg is None or msg.get_srcSystem() != target[0]:
            continue
        t = clock()
        kind = msg.get_type()
        if kind == "PARAM_VALUE":
            name = msg.param_id.decode("latin-1") if isinstance(msg.param_id, bytes) else str(msg.param_id)
            name = name.split("\x00", 1)[0].strip()
            probe.params[name] = float(msg.param_value)
        elif kind == "GPS_RAW_INT":
            probe.gps.append(msg)
        elif kind == "OBSTACLE_DISTANCE":
            if probe.obstacle_last is not None and msg.get_srcComponent() != probe.obstacle_last.get_srcComponent():
                continue  # the companion takes the first component's fan, not a mix of two sources
            probe.obstacle_last = msg
            if probe.window_start is None and t - t_req >= settle_s:
                probe.window_start = t
            if probe.window_start is not None and t < probe.window_start + opts.rate_window_s:
                probe.obstacle_times.append(t)
        elif kind == "HEARTBEAT" and _is_vehicle(msg, opts):
            probe.heartbeat = msg


# ------------------------------------------------------------------------------------------ checks
def _link_fix(opts: PreflightOptions) -> str:
    if opts.connection.startswith(("tcp", "udp")):
        return (f"is the autopilot (or mavlink-router/MAVProxy) serving {opts.connection}? Check the address, "
                "the port and the firewall")
    return (f"check the cable and the port ({opts.connection}), baud {opts.baud} against the autopilot's "
            "SERIAL2_BAUD (921 = 921600), SERIAL2_PROTOCOL=2 (MAVLink 2), and that no other program "
            "(ModemManager, a stopped companion) holds the port")


def check_link(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "link/heartbeat"
    if probe.error:
        return CheckResult(name, False, probe.error, _link_fix(opts))
    hb = probe.heartbeat
    if hb is None:
        heard = ", ".join(f"sysid {s}/compid {c} (type {t}, autopilot {a})" for s, c, t, a in probe.other_heartbeats)
        want = (f"sysid {opts.vehicle_sysid}/compid {opts.vehicle_compid}" if opts.vehicle_sysid is not None
                else f"compid {opts.vehicle_compid}")
        detail = f"no HEARTBEAT from an autopilot ({want}) within {opts.timeout_s:g} s"
        if heard:
            return CheckResult(name, False, f"{detail}; heard {heard}",
                               "set [vehicle] sysid and compid in the config to the autopilot's")
        return CheckResult(name, False, detail, _link_fix(opts))
    who = f"vehicle {hb.get_srcSystem()}/{hb.get_srcComponent()}"
    kind = MAV_TYPES.get(hb.type, f"MAV_TYPE {hb.type}")
    ap = "ArduPilot" if hb.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else f"autopilot {hb.autopilot}"
    mode = ROVER_MODES.get(hb.custom_mode, str(hb.custom_mode))
    armed = "armed" if hb.base_mode & 128 else "disarmed"
    detail = f"{who}: {kind}, {ap}, mode {mode}, {armed}"
    if hb.type != MAV_TYPE_SURFACE_BOAT:
        return CheckResult(name, False, detail + " (not a surface boat)",
                           "flash ArduPilot Rover and set FRAME_CLASS=2 (boat); the policy was trained for a boat")
    if hb.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
        return CheckResult(name, False, detail, "the companion speaks ArduPilot Rover's MAVLink (modes, parameters); "
                                                "use ArduPilot Rover firmware")
    return CheckResult(name, True, detail)


def check_gnss(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "GNSS fix"
    if not probe.gps:
        return CheckResult(name, False, "no GPS_RAW_INT received (requested at 5 Hz)",
                           "connect and configure the GNSS receiver (GPS_TYPE), check the stream rates (SR2_*)")
    best = max(probe.gps, key=lambda m: m.fix_type)
    last = probe.gps[-1]
    detail = (f"fix_type {last.fix_type} ({FIX_NAMES.get(last.fix_type, '?')}), {last.satellites_visible} "
              f"satellites, HDOP {last.eph / 100:.1f}" if last.eph != 65535 else
              f"fix_type {last.fix_type} ({FIX_NAMES.get(last.fix_type, '?')}), {last.satellites_visible} satellites")
    if best.fix_type >= GPS_FIX_3D:
        return CheckResult(name, True, detail)
    return CheckResult(name, False, detail + f" after {probe.elapsed_s:.0f} s",
                       "wait for a 3D fix under open sky (rerun preflight), check the antenna")


def _fan_coverage(msg, fan: FanConfig = FanConfig()) -> tuple[int, str]:
    """How many rays of the fan the message measures, read as the companion reads it
    (``companion.perception``; a reach short of the fan's leaves open water unmeasured), and its layout."""
    inc = float(msg.increment_f) if msg.increment_f > 0 else float(msg.increment)
    used = sum(d != 65535 for d in msg.distances)
    layout = (f"increment {inc:g}°, offset {msg.angle_offset:g}°, frame {msg.frame}, {used} elements, "
              f"max {msg.max_distance / 100:g} m")
    if msg.frame not in BODY_FRAMES:
        return 0, layout
    ranges = ranges_from_obstacle_distance(msg, fan)
    return (0 if ranges is None else int(np.sum(~np.isnan(ranges)))), layout


def measured_rate_hz(times: list[float], window_s: float) -> float:
    """Messages per second in a window: from the spacing when the arrivals span most of the window, else
    the count over the window (messages that stopped early must not look fast)."""
    n = len(times)
    if n >= 3 and times[-1] - times[0] >= 0.8 * window_s:
        return (n - 1) / (times[-1] - times[0])
    return n / window_s


def preflight_fan(opts: PreflightOptions) -> FanConfig:
    """The fan the companion will read for this policy (``policy_fan``), or the paper's if it does not load
    (the policy check then says why)."""
    from companion.policy_runtime import PolicyLoadError, policy_fan

    try:
        return policy_fan(load_like_companion(opts.policy, opts.checkpoint), opts.max_range_m)
    except PolicyLoadError:
        fan = FanConfig()
        return fan if opts.max_range_m is None else FanConfig(fan.n_rays, fan.span_deg, opts.max_range_m)


def check_rangefinder(probe: Probe, opts: PreflightOptions, fan: FanConfig = FanConfig()) -> CheckResult:
    name = "rangefinder rate"
    fix = ("check the proximity sensor driver (PRX1_TYPE) or the program that sends OBSTACLE_DISTANCE, and that "
           "the autopilot forwards it to this port")
    if probe.obstacle_last is None:
        return CheckResult(name, False, "no OBSTACLE_DISTANCE received from any component of the vehicle's system",
                           fix)
    rate = measured_rate_hz(probe.obstacle_times, opts.rate_window_s)
    covered, layout = _fan_coverage(probe.obstacle_last, fan)
    detail = (f"OBSTACLE_DISTANCE from compid {probe.obstacle_last.get_srcComponent()}: {rate:.1f} Hz over "
              f"{opts.rate_window_s:g} s ({layout}; {covered}/{fan.n_rays} rays covered)")
    if rate < opts.min_rate_hz:
        return CheckResult(name, False, detail + f", below {opts.min_rate_hz:g} Hz",
                           "the sensor sets its own rate: raise it in its driver, or use a faster link "
                           "(SERIAL2_BAUD=921) or a faster sensor; the policy decides on 10 Hz data")
    if not reaches_fan(probe.obstacle_last.max_distance, fan):
        return CheckResult(name, False, detail, f"the companion reads a {fan.max_range_m:g} m fan for this policy: "
                                                "use a sensor that reaches as far, or accept the shorter reach with "
                                                "[policy] max_range_m (--max-range; ranges the policy never saw in "
                                                "training)")
    if covered < fan.n_rays:
        return CheckResult(name, False, detail, "the sensor must cover -90°..+90° from the bow in the body frame "
                                                "(MAV_FRAME_BODY_FRD); check its orientation settings")
    return CheckResult(name, True, detail)


def _missing(probe: Probe, names) -> list[str]:
    return [n for n in names if n not in probe.params]


def check_frame_class(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "FRAME_CLASS"
    if "FRAME_CLASS" not in probe.params:
        return CheckResult(name, False, "parameter FRAME_CLASS not reported", "use ArduPilot Rover (4.x) firmware")
    v = probe.params["FRAME_CLASS"]
    if v == 2:
        return CheckResult(name, True, "2 (boat)")
    return CheckResult(name, False, f"{_fmt(v)} (1 rover, 2 boat, 3 balance bot)",
                       "set FRAME_CLASS=2 (boat) and reboot the autopilot")


def check_sysid(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "SYSID_MYGCS"
    param = next((p for p in GCS_SYSID_PARAMS if p in probe.params), None)
    if param is None:
        return CheckResult(name, False, f"neither {' nor '.join(GCS_SYSID_PARAMS)} reported",
                           "use ArduPilot Rover firmware (it obeys RC overrides only from SYSID_MYGCS, called "
                           "MAV_GCS_SYSID from 4.7 on)")
    v = int(probe.params[param])
    if v == opts.companion_sysid:
        return CheckResult(name, True, f"{param} {v}, the companion's sysid: its RC overrides are obeyed")
    return CheckResult(name, False, f"{param} {v}, but the companion sends as sysid {opts.companion_sysid}: the "
                       "autopilot would ignore its RC overrides",
                       f"set {param}={opts.companion_sysid} on the autopilot, or [companion] sysid = {v} in the "
                       "config")


def check_rc_options(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "RC_OPTIONS"
    if name not in probe.params:
        return CheckResult(name, True, "not reported: RC overrides are obeyed")
    v = int(probe.params[name])
    if v & RC_OPTIONS_IGNORE_OVERRIDES:
        return CheckResult(name, False, f"{v}: bit 1 (ignore MAVLink overrides) is set, so the boat would never "
                           "obey the companion", f"set RC_OPTIONS={v & ~RC_OPTIONS_IGNORE_OVERRIDES} (bit 1 cleared)")
    return CheckResult(name, True, f"{v}: RC overrides are obeyed")


def check_override_time(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "RC_OVERRIDE_TIME"
    fix = "set RC_OVERRIDE_TIME=3 (ArduPilot's default: an override lapses 3 s after the companion's last one)"
    if "RC_OVERRIDE_TIME" not in probe.params:
        return CheckResult(name, False, "parameter RC_OVERRIDE_TIME not reported", "use ArduPilot Rover 4.x firmware")
    v = probe.params["RC_OVERRIDE_TIME"]
    lo, hi = RC_OVERRIDE_TIME_RANGE_S
    if v == 0:
        return CheckResult(name, False, "0: RC overrides are disabled, the companion cannot steer", fix)
    if v < 0:
        return CheckResult(name, False, f"{_fmt(v)}: overrides never lapse; if the companion dies the last rudder "
                           "holds until the pilot takes over", fix)
    if v < lo:
        return CheckResult(name, False, f"{_fmt(v)} s: a few lost frames already drop the override (below {lo:g} s)",
                           fix)
    if v > hi:
        return CheckResult(name, False, f"{_fmt(v)} s: the boat keeps the last rudder that long after the companion "
                           f"stops (above {hi:g} s)", fix)
    detail = f"{_fmt(v)} s"
    if probe.params.get("FS_GCS_ENABLE") == 0:
        detail += ("; FS_GCS_ENABLE 0: if the companion dies the boat is back on the radio's sticks after it, "
                   "FS_GCS_ENABLE=1 would hold it instead")
    return CheckResult(name, True, detail)


def check_rc_channel(probe: Probe, opts: PreflightOptions, ch: int, role: str, rcmap: str) -> CheckResult:
    name = f"RC{ch} ({role})"
    keys = [f"RC{ch}_MIN", f"RC{ch}_TRIM", f"RC{ch}_MAX"]
    missing = _missing(probe, keys)
    if missing:
        return CheckResult(name, False, f"parameters {', '.join(missing)} not reported",
                           f"calibrate the radio (it writes RC{ch}_MIN/TRIM/MAX) on ArduPilot Rover firmware")
    lo, trim, hi = (probe.params[k] for k in keys)
    dz = probe.params.get(f"RC{ch}_DZ", 0.0)
    detail = f"MIN/TRIM/MAX {_fmt(lo)}/{_fmt(trim)}/{_fmt(hi)} µs, DZ {_fmt(dz)}"
    mapped = probe.params.get(rcmap)
    if mapped is not None and int(mapped) != ch:
        return CheckResult(name, False, f"{rcmap}={_fmt(mapped)}: {role} is not on channel {ch}",
                           f"set {rcmap}={ch}; the companion sends {role} on channel {ch}")
    if not (PWM_RANGE_US[0] <= lo < trim < hi <= PWM_RANGE_US[1]):
        return CheckResult(name, False, detail + f" (need {PWM_RANGE_US[0]} <= MIN < TRIM < MAX <= {PWM_RANGE_US[1]})",
                           f"recalibrate the radio, or set RC{ch}_MIN=1000 RC{ch}_TRIM=1500 RC{ch}_MAX=2000")
    if trim - lo <= dz or hi - trim <= dz:
        return CheckResult(name, False, detail + " (dead zone wider than one side of the travel)",
                           f"set RC{ch}_DZ=30 or recalibrate")
    return CheckResult(name, True, detail)


def check_mode_switch(probe: Probe, opts: PreflightOptions) -> CheckResult:
    name = "mode switch"
    how = ("set MODE_CH to the radio's mode-switch channel (e.g. 8) and MODE1..MODE6 (its six positions) so that one "
           "selects MANUAL (0, the companion steers) and one HOLD (4, the pilot stops it), e.g. MODE1=0 MODE6=4")
    if "MODE_CH" not in probe.params:
        return CheckResult(name, False, "parameter MODE_CH not reported", how)
    ch = int(probe.params["MODE_CH"])
    if ch <= 0:
        return CheckResult(name, False, "MODE_CH=0: no mode switch, the pilot cannot take over from the radio", how)
    if ch in (STEERING_CH, THROTTLE_CH):
        return CheckResult(name, False, f"MODE_CH={ch}: the companion overrides that channel",
                           "move the mode switch to another channel (MODE_CH=8) " + how[how.index("and MODE1"):])
    missing = _missing(probe, MODE_PARAMS)
    if missing:
        return CheckResult(name, False, f"MODE_CH={ch}, but {', '.join(missing)} not reported", how)
    modes = [int(probe.params[p]) for p in MODE_PARAMS]
    detail = f"MODE_CH={ch}; positions " + ", ".join(f"{i + 1} {ROVER_MODES.get(m, m)}" for i, m in enumerate(modes))
    if MODE_HOLD not in modes:
        return CheckResult(name, False, detail + ": no position selects HOLD, the pilot cannot stop the companion "
                           "from the radio", "set one of MODE1..MODE6 to 4 (HOLD), e.g. MODE6=4")
    if MODE_MANUAL not in modes:
        return CheckResult(name, False, detail + ": no position selects MANUAL, where the companion steers",
                           "set one of MODE1..MODE6 to 0 (MANUAL), e.g. MODE1=0")
    return CheckResult(name, True, detail)


def load_like_companion(name: str, checkpoint: str | None):
    """The policy exactly as ``uanoa-companion`` loads it (``companion.policy_runtime.load_policy``);
    raises PolicyLoadError with the checkpoint loader's message (CheckpointError) inside."""
    from companion.policy_runtime import load_policy

    return load_policy(name, checkpoint)


def check_policy(opts: PreflightOptions) -> CheckResult:
    """Load the policy as the companion will and time a few decisions."""
    name = "policy/checkpoint"
    import numpy as np

    from companion.deploy.export import is_torchscript
    from companion.policy_runtime import PolicyLoadError, PolicyRuntime

    try:
        policy = load_like_companion(opts.policy, opts.checkpoint)
    except PolicyLoadError as exc:
        fix = "pass a checkpoint written by uanoa-train or uanoa-deploy export ([policy] checkpoint)"
        if opts.checkpoint and is_torchscript(opts.checkpoint):
            fix = ("export the TorchScript file again with `uanoa-deploy export`, or give the .pt checkpoint it "
                   "was exported from")
        return CheckResult(name, False, f"{opts.policy}: {exc}", fix)
    what = opts.checkpoint or ("shipped checkpoint" if opts.policy in ("uanoa", "dqn") else "no checkpoint needed")
    runtime = PolicyRuntime(policy)
    nothing_m = np.full(runtime.fan.n_rays, np.inf)
    obs = runtime.observe(nothing_m, np.zeros(2), 0.0, np.array([100.0, 0.0]))  # goal dead ahead, nothing in sight
    state = policy.initial_state(1)
    times = []
    try:
        for _ in range(10):
            t = time.perf_counter()
            action, state = policy.act(obs, state)
            times.append(time.perf_counter() - t)
    except Exception as exc:  # a damaged module can fail only when run
        return CheckResult(name, False, f"{opts.policy} ({what}) loads but fails to decide: {exc}",
                           "export or retrain the checkpoint")
    a = int(np.asarray(action).reshape(-1)[0])
    ms = statistics.median(times) * 1e3
    detail = f"{opts.policy} ({Path(what).name if opts.checkpoint else what}): decision in {ms:.1f} ms, action {a}"
    if not 0 <= a < 13:
        return CheckResult(name, False, detail + " (not a rudder index 0..12)", "retrain with this version")
    if ms > opts.decision_budget_s * 1e3:
        return CheckResult(name, False, detail + f", slower than the {opts.decision_budget_s:g} s decision period",
                           "use a faster computer, or export to TorchScript (uanoa-deploy export)")
    return CheckResult(name, True, detail)


def run_preflight(opts: PreflightOptions, clock: Callable[[], float] = time.monotonic) -> list[CheckResult]:
    """Every check, vehicle first, then the policy."""
    probe = probe_vehicle(opts, clock)
    link = check_link(probe, opts)
    vehicle_checks = [
        lambda: check_gnss(probe, opts), lambda: check_rangefinder(probe, opts, preflight_fan(opts)),
        lambda: check_frame_class(probe, opts), lambda: check_sysid(probe, opts),
        lambda: check_override_time(probe, opts), lambda: check_rc_options(probe, opts),
        lambda: check_rc_channel(probe, opts, STEERING_CH, "steering", "RCMAP_ROLL"),
        lambda: check_rc_channel(probe, opts, THROTTLE_CH, "throttle", "RCMAP_THROTTLE"),
        lambda: check_mode_switch(probe, opts)]
    names = ["GNSS fix", "rangefinder rate", "FRAME_CLASS", "SYSID_MYGCS", "RC_OVERRIDE_TIME", "RC_OPTIONS",
             "RC1 (steering)", "RC3 (throttle)", "mode switch"]
    results = [link]
    if probe.heartbeat is None:
        results += [CheckResult(n, False, "not checked: no link to the vehicle", "fix the link first")
                    for n in names]
    else:
        results += [c() for c in vehicle_checks]
    results.append(check_policy(opts))
    return results


def report(results: list[CheckResult]) -> str:
    lines = [line for r in results for line in r.lines()]
    failed = sum(not r.ok for r in results)
    if failed:
        lines.append(f"preflight: {failed} of {len(results)} checks FAILED; do not let the companion steer until "
                     "every check passes")
    else:
        lines.append(f"preflight: all {len(results)} checks passed")
    return "\n".join(lines)
