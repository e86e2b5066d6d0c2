"""The companion's core: from vehicle messages to RC overrides, with its engagement rules and failsafes.

``Companion.handle(msg)`` takes every message from the link; ``Companion.tick()`` runs the timed work
(heartbeat, stream and parameter requests, mission download, decisions, overrides at >= 10 Hz,
failsafe checks). Time comes from a clock in vehicle seconds (``companion.clock``), I/O from a link
(``companion.link``); both are injected, so tests drive the core with fakes.

Rules (MAVLINK-ROVER.md §7, §9):
- it steers only while the vehicle is armed in MANUAL, has a goal, and rangefinder and position are
  fresh; with ``arm`` it sets MANUAL and arms once by itself when everything else is ready;
- a mode change by the pilot (or disarming) releases its channels at once (0 on ch1 and ch3) and it stands by;
- rangefinder older than ``sensor_stale_s`` or position older than ``position_stale_s``: rudder amidships, HOLD, channels released,
  STATUSTEXT; it steers again only after the pilot leaves MANUAL and selects it again;
- at the last waypoint it releases and sets HOLD; ``shutdown`` releases whatever way the process ends.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from companion import protocol as P
from companion.estimator import PSI, BoatEKF, EstimatorConfig
from companion.goals import GoalSequence, MissionDownload, Waypoint, waypoints_from_items
from companion.perception import BODY_FRAMES, FanConfig, Perception
from companion.policy_runtime import PolicyRuntime
from sim.geodesy import GeoOrigin
from sim.mavlink.rc import ChannelCal, rudder_deg_to_pwm, throttle_pct_to_pwm

log = logging.getLogger(__name__)

STREAMS_HZ = {P.MSG_GLOBAL_POSITION_INT: 10.0, P.MSG_ATTITUDE: 10.0, P.MSG_HEARTBEAT: 1.0, P.MSG_VFR_HUD: 5.0,
              P.MSG_DISTANCE_SENSOR: 10.0, P.MSG_MISSION_CURRENT: 1.0, P.MSG_GPS_RAW_INT: 2.0}
"""Message rates the companion asks the autopilot for with MAV_CMD_SET_MESSAGE_INTERVAL (Hz, vehicle time).
OBSTACLE_DISTANCE is not among them: ArduPilot does not send it (it refuses the request), the proximity
sensor does at its own rate, and its frames, routed on by the autopilot, carry the sensor's component id."""
STREAM_NAMES = {P.MSG_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT", P.MSG_ATTITUDE: "ATTITUDE",
                P.MSG_HEARTBEAT: "HEARTBEAT", P.MSG_VFR_HUD: "VFR_HUD", P.MSG_DISTANCE_SENSOR: "DISTANCE_SENSOR",
                P.MSG_MISSION_CURRENT: "MISSION_CURRENT", P.MSG_GPS_RAW_INT: "GPS_RAW_INT"}
REQUIRED_STREAMS = (P.MSG_GLOBAL_POSITION_INT, P.MSG_ATTITUDE, P.MSG_HEARTBEAT)
FAN_SOURCE_ANY_COMPONENT = ("OBSTACLE_DISTANCE",)
"""Messages taken from a component of the vehicle's system other than the autopilot: the fan's proximity
sensor is a component of its own (the simulator's is ``sim.mavlink.links.LIDAR_COMPID``)."""
FAN_SOURCE_TIMEOUT_S = 2.0
"""Silence (vehicle s) after which another component's fan is taken instead."""
PARAMS = (*P.GCS_SYSID_PARAMS, "RC1_MIN", "RC1_TRIM", "RC1_MAX", "RC1_DZ", "RC1_REVERSED", "RC3_MIN", "RC3_TRIM",
          "RC3_MAX", "RC3_DZ", "RC3_REVERSED", "CRUISE_THROTTLE", "RC_OVERRIDE_TIME", "SIM_SPEEDUP")
CALIBRATION_PARAMS = ("RC1_MIN", "RC1_TRIM", "RC1_MAX", "RC1_REVERSED", "RC3_MIN", "RC3_TRIM", "RC3_MAX",
                      "RC3_REVERSED")
"""Asked until they come: the companion does not steer without them (a reversed ch1 taken as normal
would mirror every rudder command). The rest of PARAMS fall back to ArduPilot's defaults after
``param_timeout_s``."""
DEFAULT_CRUISE_THROTTLE_PCT = 50.0  # ArduPilot Rover's CRUISE_THROTTLE default
VEHICLE_TIMEOUT_S = 3.0  # heartbeat silence after which the vehicle counts as gone (MAVSDK's figure)
HEADING_KNOWN_VAR = 0.1  # rad², heading variance below which the estimate may steer
HOLD_RETRIES, HOLD_RETRY_S = 3, 1.0  # after a stop, HOLD is asked again up to 3 times, 1 s apart
DRY_RUN_RESUME_S = 5.0  # dry run: after a stop it decides along again once the data are back, this much later
ARM_ATTEMPTS = 10  # --arm: commands (MANUAL, then ARM) sent at most, one a second, before it gives up
PREFIX = "UANOA: "
PWM_LIMITS_US = (1000, 2000)
"""Every steering and throttle value the companion sends lies here (also the preflight's RC limits)."""
GPS_FIX_MAX_AGE_S = 3.0
"""Once GPS_RAW_INT has been heard, GLOBAL_POSITION_INT counts as a fix only while a GPS_RAW_INT this
recent reports a 3D fix: without one ArduPilot keeps sending GLOBAL_POSITION_INT with its last location
("we send stale data", GCS_Common.cpp), so the message's age alone would not reveal the loss."""
GPS_RAW_INT_REREQUEST_S = 1.5  # GPS_RAW_INT silent this long: asked for again (each second)
MAX_SPEED_MPS = 50.0  # speeds over ground beyond this are corrupt input, not a boat
MAX_YAW_RATE_RADPS = 10.0


def safe_pwm(us: float) -> int:
    """The last guard before a PWM leaves: an integer within PWM_LIMITS_US (trim if it is not a number)."""
    if not np.isfinite(us):
        return 1500
    return int(min(max(round(float(us)), PWM_LIMITS_US[0]), PWM_LIMITS_US[1]))


def latlon_e7_valid(lat_e7: int, lon_e7: int) -> bool:
    return abs(int(lat_e7)) <= 900_000_000 and abs(int(lon_e7)) <= 1_800_000_000


def param_plausible(name: str, value: float) -> bool:
    """Is a PARAM_VALUE the companion reads usable? (finite and in the range the parameter can have)"""
    if not np.isfinite(value):
        return False
    if name == "SYSID_MYGCS":
        return 1 <= value <= 255 and value == int(value)
    if name.endswith(("_MIN", "_TRIM", "_MAX")):
        return 800 <= value <= 2200
    if name.endswith("_DZ"):
        return 0 <= value <= 200
    if name.endswith("_REVERSED"):
        return value in (0, 1)
    if name == "CRUISE_THROTTLE":
        return 0 <= value <= 100
    if name == "SIM_SPEEDUP":
        return 0 < value <= 1000
    return True


SIM_WALL_PAUSE_S = 0.15
"""Wall-clock pause of a process that a shared machine may cause (on this project's 2-core machine,
pauses of 50–60 ms, minutes apart, failsafed 3 of 80 parity episodes at 10× with 0.5 s limits;
docs/companion.md). At a simulator's speed-up k a pause lasts k times as long in vehicle time."""


def stale_limit_s(speedup: float, field_limit_s: float = 0.5) -> float:
    """A stale limit (vehicle s) against a simulator at ``speedup``: the field's, or ``SIM_WALL_PAUSE_S`` of
    wall time at this speed-up if that is longer, so the failsafe catches a sensor that stops, not the
    scheduler."""
    return max(field_limit_s, SIM_WALL_PAUSE_S * speedup)


GOAL_HOLD_MARGIN_M = 5.0
"""Against the simulator (a vehicle that reports SIM_SPEEDUP), a switch to HOLD this close beyond the last
waypoint's radius is the mission's end, not a pilot taking over: the simulator holds the boat once its
true position is inside the goal radius, which the companion's filtered one may still be a few metres
short of (GNSS noise, the filter's lag). A real boat's HOLD there is the pilot's or a failsafe's."""


@dataclass(frozen=True)
class CompanionConfig:
    """Everything the companion is told at start (``uanoa-companion`` options)."""

    goal_latlon: tuple[float, float] | None = None
    arm: bool = False
    sysid: int | None = None  # None: send as the vehicle's SYSID_MYGCS
    wp_radius_m: float = 10.0  # the goal radius of the training scenarios (sim/scenarios/*.toml)
    decision_period_s: float | None = None  # None: the policy's (PolicyRuntime.decision_period_s)
    override_period_s: float = 0.05  # 20 Hz, twice the 10 Hz minimum
    sensor_stale_s: float = 0.5
    position_stale_s: float = 0.5
    stale_follows_speedup: bool = False  # at a simulator's SIM_SPEEDUP k, both limits at least stale_limit_s(k)
    cruise_throttle_pct: float | None = None  # None: the vehicle's CRUISE_THROTTLE
    dry_run: bool = False  # decide and report, but never touch the sticks (no overrides, no arming)
    compid: int = P.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int | None = None  # None: the first autopilot heard
    target_component: int | None = None
    heartbeat_period_s: float = 1.0
    param_timeout_s: float = 3.0
    home_wait_s: float = 2.0
    mission_poll_s: float = 20.0
    time_scale: float | None = None  # None: the vehicle's SIM_SPEEDUP if it has one, else 1
    use_gnss_velocity: bool = True
    fan: FanConfig = field(default_factory=FanConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)


class Companion:
    """One companion attached to one vehicle."""

    def __init__(self, cfg: CompanionConfig, link, clock, runtime: PolicyRuntime) -> None:
        self.cfg = cfg
        self.link = link
        self.clock = clock
        self.runtime = runtime
        self.decision_period_s = cfg.decision_period_s or runtime.decision_period_s  # s between two decisions
        self.build = P.MessageBuilder()
        self.perception = Perception(cfg.fan, cfg.sensor_stale_s)
        self.ekf = BoatEKF(cfg.estimator)
        t0 = clock.now()
        self._t0 = t0
        # identity
        self.sysid = cfg.sysid if cfg.sysid is not None else 255
        self._set_source(self.sysid)
        self.vehicle: tuple[int, int] | None = None
        self.mode: int | None = None
        self.armed = False
        self.vehicle_hb_s = -np.inf
        self._catching_up = False  # True while recover_from_pause waits for fresh inputs
        self.params: dict[str, float] = {}  # by canonical name (protocol.canonical_param)
        self._gcs_param = P.GCS_SYSID_PARAMS[0]  # the name this vehicle answered to, for messages
        self._param_tries: dict[str, int] = {}
        self._param_first_s: float | None = None
        self._param_sent_s = -np.inf
        self._sysid_warned_s = -np.inf
        self._param_defaults_logged = False
        self._not_ready_reason, self._not_ready_noted_s = "", -np.inf
        self._hold_retries, self._hold_retry_s = 0, np.inf  # HOLD asked again after a stop (_hold_tick)
        # link setup
        self._link_generation = getattr(link, "generation", 0)
        self._setup_due = True
        self._stream_seen_s: dict[int, float] = {}
        self._stream_counts: dict[int, int] = {}  # messages of each id since the last stream check
        self.fan_source: tuple[int, int] | None = None  # (sysid, compid) the fan comes from
        self._stream_check_s = -np.inf
        self._home_request_s = -np.inf
        self._heartbeat_s = -np.inf
        # estimation
        self.origin: GeoOrigin | None = None
        self._first_fix_s: float | None = None
        self.position_s = -np.inf
        self._compass: tuple[float, float] | None = None  # (yaw rad, time)
        self._gps_fix: tuple[int, float] | None = None  # (GPS_RAW_INT fix_type, time); None: none heard yet
        self._gps_request_s = -np.inf
        self._velocity_s = -np.inf
        # goals
        self._cli_goal = cfg.goal_latlon
        self._waypoints: list[Waypoint] | None = (
            [Waypoint(0, cfg.goal_latlon[0], cfg.goal_latlon[1], cfg.wp_radius_m)] if cfg.goal_latlon else None)
        self.goals: GoalSequence | None = None
        self.download: MissionDownload | None = None
        self._mission_reread = cfg.goal_latlon is None
        self._mission_total: int | None = None
        self._mission_read_s = -np.inf
        self._uploaded = False  # a ground station's upload was acknowledged since the last read
        # engagement and output
        self.engaged = False
        self.latched = False  # after a failsafe or the mission end: wait for the pilot to leave MANUAL
        self._latch_reason, self._latch_noted_s = "", -np.inf
        self._dry_run_resume_s = -np.inf  # dry run: when it may decide along again after a stop
        self._arm_done = not cfg.arm or cfg.dry_run
        self._arm_cmd_s = -np.inf
        self._arm_attempts = 0
        self._arm_saw_manual = False
        self.rudder_deg = 0.0
        self.steer_pwm = 1500
        self.throttle_pwm = 1500
        self._override_s = -np.inf
        self._overriding = False
        self._release_left = 0
        self._release_next_s = 0.0
        self.decision_due_s = np.inf
        self.last_observation: np.ndarray | None = None
        self.latencies_s: deque[float] = deque(maxlen=100_000)
        self.events: list[tuple[float, str]] = []
        self.failsafes = 0
        self.handler_errors = 0
        self._handler_error_logged_s = -np.inf
        self.bad_inputs: dict[str, int] = {}
        self._bad_input_logged_s: dict[str, float] = {}
        self._update_output_calibration()

    # ============================================================================= identity and output
    def _set_source(self, sysid: int) -> None:
        if hasattr(self.link, "set_source"):
            self.link.set_source(sysid, self.cfg.compid)

    def _send(self, msg) -> None:
        if self.cfg.dry_run and msg.get_type() in ("RC_CHANNELS_OVERRIDE", "COMMAND_LONG") and \
                (msg.get_type() == "RC_CHANNELS_OVERRIDE" or msg.command in (P.MAV_CMD_DO_SET_MODE,
                                                                             P.MAV_CMD_COMPONENT_ARM_DISARM)):
            return  # dry run: the sticks and the mode stay the pilot's
        self.link.send(msg)

    def _status(self, severity: int, text: str) -> None:
        full = PREFIX + text
        (log.warning if severity <= P.SEV_WARNING else log.info)(full)
        self.events.append((self.clock.now(), text))
        self._send(self.build.statustext(severity, full))

    def _time_boot_ms(self, now: float) -> int:
        return int((now - self._t0) * 1000)

    # =============================================================================== message intake
    def handle(self, msg, now: float | None = None) -> None:
        """Take one message from the link. ``now``: the vehicle time (s) to judge it at (default the clock's;
        the event loop passes the time it was in hand, so that a pause after its receipt does not age it)."""
        now = self.clock.now() if now is None else now
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, src, now)
            if src == self.vehicle:
                self._count_stream(msg.get_msgId(), now)
            return
        if kind in FAN_SOURCE_ANY_COMPONENT and self.vehicle is not None and src[0] == self.vehicle[0]:
            if not self._fan_source_ok(src, now):
                return
        elif src != self.vehicle:
            return  # only the autopilot locked onto at start (and its fan): not a second vehicle or a GCS
        self._count_stream(msg.get_msgId(), now)
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            try:
                handler(msg, now)
            except Exception:  # a malformed message must not end the companion; the failsafes still watch
                self.handler_errors += 1
                if now - self._handler_error_logged_s > 10.0:
                    self._handler_error_logged_s = now
                    log.exception("error handling %s from the vehicle; message ignored", kind)

    def _count_stream(self, msg_id: int, now: float) -> None:
        self._stream_seen_s[msg_id] = now
        self._stream_counts[msg_id] = self._stream_counts.get(msg_id, 0) + 1

    def _fan_source_ok(self, src: tuple[int, int], now: float) -> bool:
        """Is ``src`` the fan's component? The first component of the vehicle's system to send the fan is
        taken, and kept while it sends: a second source would interleave its scans with the first's. One
        silent for ``FAN_SOURCE_TIMEOUT_S`` gives way to the next that sends."""
        if src != self.fan_source and now - self._stream_seen_s.get(P.MSG_OBSTACLE_DISTANCE, -np.inf) \
                <= FAN_SOURCE_TIMEOUT_S:
            return False
        if src != self.fan_source:
            log.info("rangefinder fan (OBSTACLE_DISTANCE) from sysid %d compid %d", *src)
            self.fan_source = src
        return True

    def _on_heartbeat(self, msg, src: tuple[int, int], now: float) -> None:
        if msg.autopilot == P.MAV_AUTOPILOT_INVALID or msg.type in (P.MAV_TYPE_GCS, P.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        if self.vehicle is None:
            if (self.cfg.target_system is not None and src[0] != self.cfg.target_system) or \
                    (self.cfg.target_component is not None and src[1] != self.cfg.target_component):
                return
            self.vehicle = src
            log.info("vehicle sysid %d compid %d (type %d)", src[0], src[1], msg.type)
        if src != self.vehicle:
            return
        if now - self.vehicle_hb_s > VEHICLE_TIMEOUT_S:
            self._setup_due = True
        self.vehicle_hb_s = now
        first = self.mode is None
        self.mode = int(msg.custom_mode)
        self.armed = bool(msg.base_mode & P.MAV_MODE_FLAG_SAFETY_ARMED)
        if first and self.armed and self.mode == P.MODE_MANUAL and not self.cfg.arm:
            self._latch_at_start()
        self._update_engagement(now)

    def _latch_at_start(self) -> None:
        """A boat first heard armed in MANUAL is the pilot's: this process may be a restart (systemd after
        a crash, a cable plugged back in) onto a boat the radio has taken back, so it stands by, as after a
        failsafe, until the pilot leaves MANUAL and selects it again (``--arm`` asks to sail at once)."""
        if self.cfg.dry_run:
            return  # shadow mode takes no helm: it decides along from the start
        self.latched = True
        self._latch_reason = "started with the boat already armed in MANUAL"
        self._latch_noted_s = self.clock.now()  # the pilot is told here; the reminder follows in 30 s
        self._status(P.SEV_WARNING, "armed in MANUAL at start: standing by")
        log.warning("the boat was armed in MANUAL when this companion started: it steers once the pilot leaves "
                    "MANUAL and selects it again")

    def _bad_input(self, what: str, now: float, detail: str = "") -> None:
        """Count a field the companion refuses to use (NaN, inf, out of range); log each kind every 10 s."""
        self.bad_inputs[what] = self.bad_inputs.get(what, 0) + 1
        if now - self._bad_input_logged_s.get(what, -np.inf) >= 10.0:
            self._bad_input_logged_s[what] = now
            log.warning("ignored %s%s (%d so far)", what, f": {detail}" if detail else "", self.bad_inputs[what])

    def _on_param_value(self, msg, now: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="ignore")
        name = name.rstrip("\x00")
        if name not in PARAMS:
            return
        value = float(msg.param_value)
        if not param_plausible(P.canonical_param(name), value):
            self._bad_input(f"parameter {name}", now, f"{value!r} is not a usable value")
            return
        if name in P.GCS_SYSID_PARAMS:
            self._gcs_param = name
        name = P.canonical_param(name)
        self.params[name] = value
        if name == "SYSID_MYGCS":
            self._check_sysid(now)
        elif name == "SIM_SPEEDUP":
            if self.cfg.time_scale is None and abs(self.clock.scale - value) > 1e-6:
                log.info("vehicle runs at SIM_SPEEDUP %.3g: companion periods follow", value)
                self.clock.set_scale(value)
            self._stale_limits_follow(self.clock.scale)
        elif name.startswith(("RC1_", "RC3_", "CRUISE_THROTTLE")):
            self._update_output_calibration()

    def _stale_limits_follow(self, speedup: float) -> None:
        """With ``stale_follows_speedup``: widen both stale limits to ``stale_limit_s(speedup)``."""
        sensor_s, position_s = (stale_limit_s(speedup, limit) for limit in
                                (CompanionConfig.sensor_stale_s, CompanionConfig.position_stale_s))
        if not self.cfg.stale_follows_speedup or (sensor_s, position_s) == (self.cfg.sensor_stale_s,
                                                                            self.cfg.position_stale_s):
            return
        log.info("stale limits %g s (fan) and %g s (position) at the simulator's %.3g× speed-up: %g s of wall time",
                 sensor_s, position_s, speedup, SIM_WALL_PAUSE_S)
        self.cfg = replace(self.cfg, sensor_stale_s=sensor_s, position_stale_s=position_s)
        self.perception.max_age_s = sensor_s

    def _check_sysid(self, now: float) -> None:
        gcs, param = int(self.params["SYSID_MYGCS"]), self._gcs_param
        if self.cfg.sysid is None:
            if gcs != self.sysid:
                log.info("sending as sysid %d, the vehicle's %s (RC overrides are accepted only from it)", gcs, param)
                self.sysid = gcs
                self._set_source(gcs)
                if self.download is not None:
                    self.download = None
                    self._mission_reread = True
        elif gcs != self.sysid and now - self._sysid_warned_s > 30.0:
            self._sysid_warned_s = now
            self._status(P.SEV_WARNING, f"set {param}={self.sysid} (is {gcs})")
            log.warning("the vehicle obeys RC overrides only from sysid %d (%s) but this companion sends as %d: set "
                        "the parameter %s=%d on the vehicle, or run with --sysid %d",
                        gcs, param, self.sysid, param, self.sysid, gcs)

    def _update_output_calibration(self) -> None:
        cal3 = ChannelCal.from_params(self.params, 3)
        pct = self.cfg.cruise_throttle_pct
        if pct is None:
            pct = self.params.get("CRUISE_THROTTLE", DEFAULT_CRUISE_THROTTLE_PCT)
        self.throttle_pwm = throttle_pct_to_pwm(pct, cal3)

    def _on_home_position(self, msg, now: float) -> None:
        if self.origin is None and (msg.latitude or msg.longitude):
            if not latlon_e7_valid(msg.latitude, msg.longitude):
                self._bad_input("HOME_POSITION", now, f"lat/lon {msg.latitude}, {msg.longitude}")
                return
            self._set_origin(GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3), "home")

    def _set_origin(self, origin: GeoOrigin, why: str) -> None:
        self.origin = origin
        log.info("local frame origin (%s): %.7f, %.7f", why, origin.lat_deg, origin.lon_deg)
        self._build_goals()

    def _on_gps_raw_int(self, msg, now: float) -> None:
        fix_type = int(msg.fix_type)
        if self._gnss_fix_ok(now) and fix_type < P.GPS_FIX_TYPE_3D:
            log.warning("GPS fix lost (GPS_RAW_INT fix_type %d): the autopilot's position is not used until it is back",
                        fix_type)
        self._gps_fix = (fix_type, now)

    def _gnss_fix_ok(self, now: float) -> bool:
        return self._gnss_fix_problem(now) is None

    def _gnss_fix_problem(self, now: float) -> str | None:
        """Why the receiver's fix is not known good (``GPS_FIX_MAX_AGE_S``), or None; None until GPS_RAW_INT
        is first heard."""
        if self._gps_fix is None:
            return None
        fix_type, heard_s = self._gps_fix
        if now - heard_s > GPS_FIX_MAX_AGE_S:
            return f"no GPS_RAW_INT for {now - heard_s:.0f}s"
        return None if fix_type >= P.GPS_FIX_TYPE_3D else "no GPS fix"

    def _on_global_position_int(self, msg, now: float) -> None:
        if msg.lat == 0 and msg.lon == 0:
            return  # no fix
        if not self._gnss_fix_ok(now):
            return  # the autopilot's last location, sent on without a fix: not a position
        if not latlon_e7_valid(msg.lat, msg.lon):
            self._bad_input("GLOBAL_POSITION_INT position", now, f"lat/lon {msg.lat}, {msg.lon}")
            return
        hdg = int(msg.hdg)
        if hdg != P.UINT16_MAX and hdg >= 36000:
            self._bad_input("GLOBAL_POSITION_INT hdg", now, str(hdg))
            hdg = P.UINT16_MAX
        velocity_ok = np.hypot(msg.vx, msg.vy) / 100.0 <= MAX_SPEED_MPS
        if not velocity_ok:
            self._bad_input("GLOBAL_POSITION_INT velocity", now, f"{msg.vx}, {msg.vy} cm/s")
        if self.origin is None:
            if self._first_fix_s is None:
                self._first_fix_s = now
            if now - self._first_fix_s < self.cfg.home_wait_s:
                return
            self._set_origin(GeoOrigin(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3), "first fix")
        ne = np.array(self.origin.from_latlon_e7(msg.lat, msg.lon))
        self.position_s = now
        if not self.ekf.initialised:
            compass = self._compass if self._compass and now - self._compass[1] < 1.0 else None
            if compass is None and hdg != P.UINT16_MAX:
                compass = (np.deg2rad(hdg / 100.0), now)
            speed = float(np.hypot(msg.vx, msg.vy)) / 100.0 if velocity_ok else 0.0
            self.ekf.initialise(ne, now, compass[0] if compass else 0.0, speed, heading_known=compass is not None)
            return
        self.ekf.update_position(ne, now)
        if self.cfg.use_gnss_velocity and velocity_ok:
            self.ekf.update_velocity(msg.vx / 100.0, msg.vy / 100.0, now)
            self._velocity_s = now
        if hdg != P.UINT16_MAX and (self._compass is None or now - self._compass[1] > 1.0):
            self.ekf.update_heading(np.deg2rad(hdg / 100.0), now)
        if self.engaged:
            self._check_waypoint(now)

    def _on_attitude(self, msg, now: float) -> None:
        yaw, rate = float(msg.yaw), float(msg.yawspeed)
        if np.isfinite(yaw) and abs(yaw) <= 2 * np.pi + 1e-6:
            self._compass = (yaw, now)
            self.ekf.update_heading(yaw, now)
        else:
            self._bad_input("ATTITUDE yaw", now, repr(yaw))
        if np.isfinite(rate) and abs(rate) <= MAX_YAW_RATE_RADPS:
            self.ekf.update_yaw_rate(rate, now)
        else:
            self._bad_input("ATTITUDE yawspeed", now, repr(rate))

    def _on_vfr_hud(self, msg, now: float) -> None:
        speed = float(msg.groundspeed)
        if not (np.isfinite(speed) and 0.0 <= speed <= MAX_SPEED_MPS):
            self._bad_input("VFR_HUD groundspeed", now, repr(speed))
            return
        if now - self._velocity_s > 1.0:
            self.ekf.update_speed(speed, now)

    def _heading_deg(self) -> float | None:
        if self.ekf.initialised and self.ekf.P[PSI, PSI] < HEADING_KNOWN_VAR:
            return float(np.rad2deg(self.ekf.heading_rad()))
        return float(np.rad2deg(self._compass[0])) if self._compass else None

    def _on_obstacle_distance(self, msg, now: float) -> None:
        if self.perception.handle_obstacle_distance(msg, now, self._heading_deg()):
            self._on_new_ranges(now)
        elif msg.frame in BODY_FRAMES or self._heading_deg() is not None:
            self._bad_input("OBSTACLE_DISTANCE", now, f"increment {msg.increment_f!r}/{msg.increment}, angle_offset "
                                                      f"{msg.angle_offset!r}, max_distance {msg.max_distance}")

    def _on_distance_sensor(self, msg, now: float) -> None:
        if self.perception.handle_distance_sensor(msg, now) and now - self.perception.obstacle_time_s > self.cfg.sensor_stale_s:
            self._on_new_ranges(now)

    def _on_new_ranges(self, now: float) -> None:
        rx_perf = time.perf_counter()
        if self.engaged and not self._catching_up and now >= self.decision_due_s - 0.02:
            self._check_failsafe(now)
            if self.engaged:
                self._decide(now, fan_rx_perf=rx_perf)

    def _on_mission_count(self, msg, now: float) -> None:
        if self.download is not None and msg.target_system in (0, self.sysid):
            self.download.handle(msg, now)
            self._after_download(now)

    def _on_mission_item_int(self, msg, now: float) -> None:
        self._on_mission_count(msg, now)

    _on_mission_item = _on_mission_item_int

    def _on_mission_current(self, msg, now: float) -> None:
        # ArduPilot's item count leaves home out, so a cleared mission reads 0 (a firmware without the
        # field sends 0 throughout, which never changes)
        total = int(getattr(msg, "total", 0))
        if self._cli_goal is None and self._mission_total is not None and total != self._mission_total:
            self._mission_reread = True
        self._mission_total = total

    def _on_mission_ack(self, msg, now: float) -> None:
        # An upload by a ground station ends with the vehicle's ACCEPTED ack to it.
        if self._cli_goal is None and msg.type == 0 and (msg.target_system, msg.target_component) != \
                (self.sysid, self.cfg.compid) and getattr(msg, "mission_type", 0) == 0:
            self._mission_reread = True
            self._uploaded = True  # a finished mission uploaded again is sailed again

    def _on_command_ack(self, msg, now: float) -> None:
        if msg.command == P.MAV_CMD_DO_SET_MODE and msg.result == P.MAV_RESULT_ACCEPTED:
            self._hold_retries = 0  # the mode change was taken: whatever the pilot selects next stands
        if msg.target_system in (0, self.sysid) and msg.result != P.MAV_RESULT_ACCEPTED:
            # SET_MESSAGE_INTERVAL for HEARTBEAT is refused by ArduPilot (it is always 1 Hz): not news
            (log.debug if msg.command == P.MAV_CMD_SET_MESSAGE_INTERVAL else log.info)(
                "command %d answered with result %d", msg.command, msg.result)

    def _on_statustext(self, msg, now: float) -> None:
        log.debug("vehicle: %s", msg.text)

    # ======================================================================================= goals
    def _after_download(self, now: float) -> None:
        d = self.download
        if d is None or not (d.done or d.failed):
            return
        self.download = None
        if d.failed:
            return
        self._mission_read_s = now
        wps = waypoints_from_items(d.items, self.cfg.wp_radius_m)
        uploaded, self._uploaded = self._uploaded, False
        if uploaded and self.goals is not None and self.goals.finished:
            log.info("a ground station uploaded a mission after the last one was finished: sailing it from WP 1")
            self.goals = None  # nothing to resume: the new upload starts over, even if it is the same
        elif self._waypoints is not None and wps == self._waypoints and self.goals is not None:
            return
        self._waypoints = wps
        log.info("mission: %d waypoint(s)", len(wps))
        self._build_goals()

    def _build_goals(self) -> None:
        if self.origin is None or self._waypoints is None:
            return
        previous, self.goals = self.goals, GoalSequence(self._waypoints, self.origin.to_ne)
        if previous is not None:
            self.goals.resume_after(previous)  # an edited mission does not send the boat back to WP 1
            if self.goals.index:
                log.info("mission edited: %d waypoint(s) already reached, sailing to WP %s", self.goals.index,
                         self.goals.current.seq if self.goals.current else "-")
        same_goal = previous is not None and previous.current is not None and self.goals.current is not None \
            and np.allclose(previous.current_ne(), self.goals.current_ne(), atol=0.01)
        if not same_goal:
            self.runtime.reset()  # a new goal starts a new episode for the policy's memory
        if self.engaged and self.goals.finished:  # cleared, or edited down to waypoints already reached
            self._failsafe_like_stop("mission complete, HOLD" if len(self.goals) else "mission cleared, HOLD",
                                     severity=P.SEV_INFO)

    def _check_waypoint(self, now: float) -> None:
        if self.goals is None or self.goals.finished:
            return
        self.ekf.predict_to(now)
        if not self.goals.reached(self.ekf.position_ne()):
            return
        wp = self.goals.current
        self.goals.advance()
        label = f"WP {wp.seq}" if wp.seq else "goal"
        self._status(P.SEV_INFO, f"{label} reached ({self.goals.index}/{len(self.goals)})")
        self.runtime.reset()
        if self.goals.finished:
            self._failsafe_like_stop("mission complete, HOLD", severity=P.SEV_INFO)

    # ================================================================================ engagement
    def _ready(self, now: float) -> tuple[bool, str]:
        """Can the policy steer now (apart from mode and arming)? (ok, reason if not)."""
        if self.goals is None or self.goals.finished:
            return False, "no goal"
        problem = self.perception.problem(now)
        if problem is not None:
            return False, problem
        if not self.ekf.initialised or now - self.position_s > self.cfg.position_stale_s:
            return False, self._gnss_fix_problem(now) or "no fresh position"
        if self.ekf.P[PSI, PSI] >= HEADING_KNOWN_VAR:
            return False, "no heading"
        if not self._params_ready(now):
            missing = self._missing_params(CALIBRATION_PARAMS) or self._missing_params(PARAMS)
            return False, "waiting for " + (missing[0] if len(missing) == 1 else f"{len(missing)} parameters")
        if not self.cfg.dry_run:  # overrides the vehicle would ignore: the ground station must not see "engaged"
            gcs = self.params.get("SYSID_MYGCS")
            if gcs is not None and int(gcs) != self.sysid:
                return False, f"{self._gcs_param} is {int(gcs)}, not {self.sysid}"
            if self.params.get("RC_OVERRIDE_TIME") == 0:
                return False, "RC_OVERRIDE_TIME is 0"  # 0: overrides disabled
        return True, ""

    def _near_last_waypoint(self, now: float) -> bool:
        """Against the simulator: is the boat sailing to the last waypoint and within ``GOAL_HOLD_MARGIN_M``
        beyond its radius?"""
        if "SIM_SPEEDUP" not in self.params or self.goals is None or self.goals.finished or self.goals.index != len(self.goals) - 1:
            return False
        self.ekf.predict_to(now)
        distance_m = float(np.hypot(*(self.goals.current_ne() - self.ekf.position_ne())))
        return distance_m <= self.goals.current.radius_m + GOAL_HOLD_MARGIN_M

    def _update_engagement(self, now: float) -> None:
        in_manual = self.mode == P.MODE_MANUAL
        if self.engaged:
            if self.mode == P.MODE_HOLD and self.armed and self._near_last_waypoint(now):
                self.goals.advance()
                self._status(P.SEV_INFO, f"goal reached ({self.goals.index}/{len(self.goals)}): the vehicle holds")
                self._disengage("mission complete", severity=P.SEV_INFO)
            elif not in_manual or not self.armed:  # the pilot's, or a failsafe's of the vehicle: it does not say
                self._disengage("disarmed" if in_manual else f"mode {P.mode_name(self.mode)}")
            return
        if self.mode is not None and not in_manual:
            self.latched = False
        resumable = self.goals is not None and not self.goals.finished  # nothing to resume after the mission
        if in_manual and self.armed and self.latched and resumable and now - self._latch_noted_s > 30.0:
            self._latch_noted_s = now  # the pilot armed, or stays, in MANUAL after a stop: say why nothing happens
            log.info("standing by after '%s': the pilot re-engages by leaving MANUAL and selecting it again",
                     self._latch_reason)
            self._status(P.SEV_NOTICE, "standing by: leave MANUAL, then select it")
        if in_manual and self.armed and not self.latched and now - self.vehicle_hb_s <= VEHICLE_TIMEOUT_S \
                and now >= self._dry_run_resume_s:
            ok, reason = self._ready(now)
            if ok:
                self._engage(now)
            elif (reason != self._not_ready_reason and now - self._not_ready_noted_s > 2.0) or \
                    now - self._not_ready_noted_s > 30.0:  # the pilot armed in MANUAL: say why not (at most every 2 s)
                self._not_ready_reason, self._not_ready_noted_s = reason, now
                self._status(P.SEV_NOTICE, f"not steering: {reason}")
                if reason.startswith("waiting for"):
                    log.info("parameters not answered yet: %s", ", ".join(self._missing_params(PARAMS)))

    def _engage(self, now: float) -> None:
        self.engaged = True
        self._hold_retries = 0
        self._arm_done = True
        self.runtime.reset()
        self.decision_due_s = now
        self._release_left = 0
        wp = self.goals.current
        self._status(P.SEV_NOTICE, f"engaged, {self.runtime.name} to WP {wp.seq} "
                                   f"({self.goals.index + 1}/{len(self.goals)})" if wp.seq else
                     f"engaged, {self.runtime.name} to goal")
        self._decide(now)

    def _disengage(self, why: str, severity: int = P.SEV_NOTICE) -> None:
        """Stop steering and give the channels back at once (the mode changed, or the boat was disarmed)."""
        self.engaged = False
        self.decision_due_s = np.inf
        self._release(self.clock.now())
        self._status(severity, f"disengaged: {why}"[:P.STATUSTEXT_MAX_CHARS - len(PREFIX)])

    def _release(self, now: float, repeats: int = 3) -> None:
        """0 on ch1 and ch3 now and ``repeats - 1`` more times one override period apart (lossy links)."""
        if self.vehicle is None:
            return
        self._send(self.build.rc_release(*self.vehicle))
        self._overriding = False
        self._release_left = repeats - 1
        self._release_next_s = now + self.cfg.override_period_s

    def _failsafe_like_stop(self, why: str, severity: int = P.SEV_CRITICAL) -> None:
        """Rudder amidships, HOLD, channels released, latched until the pilot re-engages. In a dry run none
        of it reaches the vehicle, so it says so and does not latch: shadow mode decides along again once
        the data are back, as the pilot never leaves MANUAL."""
        now = self.clock.now()
        if self.cfg.dry_run:
            self.engaged = False
            self.decision_due_s = np.inf
            self._dry_run_resume_s = now + DRY_RUN_RESUME_S  # a fault that repeats is told every few s
            self._status(severity, "dry run: " + why.removesuffix(", HOLD"))
            return
        cal1, cal3 = ChannelCal.from_params(self.params, 1), ChannelCal.from_params(self.params, 3)
        self._send(self.build.rc_override(*self.vehicle, safe_pwm(cal1.trim_us), safe_pwm(cal3.trim_us)))
        self._send(self.build.set_mode(*self.vehicle, P.MODE_HOLD))
        self._hold_retries, self._hold_retry_s = HOLD_RETRIES, now + HOLD_RETRY_S
        self.engaged = False
        self.latched = True
        self._latch_reason, self._latch_noted_s = why, -np.inf
        self.decision_due_s = np.inf
        self._release(now)
        self._status(severity, why)

    def _check_failsafe(self, now: float) -> None:
        if not self.engaged:
            return
        why = self.perception.problem(now)
        if why is None and now - self.position_s > self.cfg.position_stale_s:
            why = self._gnss_fix_problem(now) or f"position {now - self.position_s:.1f}s old"
        if why is not None:
            self.failsafes += 1
            self._failsafe_like_stop(f"failsafe: {why}, HOLD")

    # ===================================================================================== decide
    def _decide(self, now: float, fan_rx_perf: float | None = None) -> None:
        """One decision and its override; ``fan_rx_perf``: when the fan frame it answers came
        (``time.perf_counter``), for the latency figures. An error in it fails safe: the boat must not sail
        on under the last command while the data stay fresh."""
        try:
            self._decide_once(now, fan_rx_perf)
        except Exception:
            log.exception("decision failed")
            self.failsafes += 1
            self._failsafe_like_stop("failsafe: decision error, HOLD")

    def _decide_once(self, now: float, fan_rx_perf: float | None) -> None:
        self.ekf.predict_to(now)
        self._check_waypoint(now)
        if not self.engaged:
            return
        ranges = self.perception.ranges(now)
        pos = self.ekf.position_ne()
        heading = self.ekf.heading_rad()
        goal = self.goals.current_ne()
        obs = self.runtime.observe(ranges, pos, heading, goal)
        if not np.all(np.isfinite(obs)):  # cannot happen with the checks on every input; never let it through
            self.failsafes += 1
            self.ekf.t_s = None  # start the estimate again from the next good fix
            self._failsafe_like_stop("failsafe: invalid estimate, HOLD")
            return
        action = self.runtime.decide(obs[0])
        self.last_observation = obs[0]
        self.rudder_deg = self.runtime.rudder_deg(action)
        # every decision at INFO in a dry run: shadow mode's log is the record to compare with the pilot's
        log.log(logging.INFO if self.cfg.dry_run else logging.DEBUG,
                "decision t=%.2f pos=(%.1f, %.1f) psi=%.1f° goal=(%.1f, %.1f) ranges=%s -> rudder %+.0f°", now,
                pos[0], pos[1], np.rad2deg(heading), goal[0], goal[1], np.round(ranges, 1).tolist(), self.rudder_deg)
        self.steer_pwm = rudder_deg_to_pwm(self.rudder_deg, ChannelCal.from_params(self.params, 1))
        self._send_override(now)
        if fan_rx_perf is not None:  # only a decision on a frame just in times the companion's own work
            self.latencies_s.append(time.perf_counter() - fan_rx_perf)
        finite = ranges[np.isfinite(ranges)]
        t_ms = self._time_boot_ms(now)
        self._send(self.build.named_value_float(t_ms, "rudder", self.rudder_deg))
        self._send(self.build.named_value_float(t_ms, "near_rng",
                                                float(finite.min()) if len(finite) else self.cfg.fan.max_range_m))
        self.decision_due_s += self.decision_period_s
        if self.decision_due_s <= now:
            self.decision_due_s = now + self.decision_period_s

    def _send_override(self, now: float) -> None:
        self._send(self.build.rc_override(*self.vehicle, safe_pwm(self.steer_pwm), safe_pwm(self.throttle_pwm)))
        self._override_s = now
        self._overriding = True

    # ======================================================================================= tick
    def _missing_params(self, names: tuple[str, ...]) -> list[str]:
        """Which of ``names`` the vehicle has not answered (the two names of the GCS sysid count as one)."""
        missing = {P.canonical_param(n) for n in names if n != "SIM_SPEEDUP"} - set(self.params)
        return sorted(missing)

    def _params_ready(self, now: float) -> bool:
        """The calibration has come, and the rest too or ``param_timeout_s`` has passed (defaults, logged)."""
        if self._missing_params(CALIBRATION_PARAMS):
            return False
        missing = self._missing_params(PARAMS)
        if not missing:
            return True
        if self._param_first_s is None or now - self._param_first_s < self.cfg.param_timeout_s:
            return False
        if not self._param_defaults_logged:
            self._param_defaults_logged = True
            log.warning("no answer for %s after %.0f s: using ArduPilot's defaults for them", ", ".join(missing),
                        self.cfg.param_timeout_s)
        return True

    def recover_from_pause(self, pause_s: float, since_s: float, max_messages: int) -> None:
        """The process stood still for ``pause_s`` (vehicle s) from ``since_s`` on, perhaps with the vehicle
        (the whole machine under SITL); the loop has handled, at ``since_s``, what it held before the pause.
        A heartbeat due meanwhile could not be read, so its silence counts from after the pause. Then
        receive, without deciding, until the rangefinder and the position have both been updated after
        ``since_s``, for at most the longer stale limit (at most ``max_messages``): a fresh fan handled
        before the position would otherwise be judged against the old one. A real outage is judged as
        before, that much later."""
        self.vehicle_hb_s = min(self.vehicle_hb_s + pause_s, self.clock.now())
        if self._gps_fix is not None:  # the fix report due meanwhile could not be read either
            self._gps_fix = (self._gps_fix[0], min(self._gps_fix[1] + pause_s, self.clock.now()))
        deadline_s = self.clock.now() + max(self.cfg.sensor_stale_s, self.cfg.position_stale_s)
        self._catching_up = True
        try:
            for _ in range(max_messages):
                if min(self.perception.last_update_s(), self.position_s) > since_s or self.clock.now() >= deadline_s:
                    return
                msg = self.link.recv(self.clock.to_wall_s(deadline_s - self.clock.now()))
                if msg is not None:
                    self.handle(msg)
        finally:
            self._catching_up = False

    def next_event_s(self) -> float:
        """Vehicle time of the next timed action (for the receive timeout)."""
        t = [self._heartbeat_s + self.cfg.heartbeat_period_s]
        if self.engaged:
            t += [self._override_s + self.cfg.override_period_s, self.decision_due_s + 0.1,
                  self.position_s + self.cfg.position_stale_s,
                  self.perception.last_update_s() + self.cfg.sensor_stale_s]
        if self._release_left > 0:
            t.append(self._release_next_s)
        return min(t)

    def tick(self, now: float | None = None) -> None:
        """Timed work; call it after every message and at least every override period. ``now``: the vehicle
        time to judge at (default the clock's; the event loop passes the time it last checked for a pause)."""
        now = self.clock.now() if now is None else now
        if now - self._heartbeat_s >= self.cfg.heartbeat_period_s:
            self._send(self.build.heartbeat(self.engaged))
            self._heartbeat_s = now
        if self._release_left > 0 and now >= self._release_next_s:
            self._send(self.build.rc_release(*self.vehicle))
            self._release_left -= 1
            self._release_next_s = now + self.cfg.override_period_s
        if self.vehicle is None:
            return
        generation = getattr(self.link, "generation", 0)
        if generation != self._link_generation:
            self._link_generation = generation
            self._setup_due = True
        if self._setup_due:
            self._setup_link(now)
        self._request_missing(now)
        self._mission_tick(now)
        self._hold_tick(now)
        if self.engaged:
            self._check_failsafe(now)
        if self.engaged and now - self.vehicle_hb_s > VEHICLE_TIMEOUT_S:
            self.failsafes += 1
            self._failsafe_like_stop("failsafe: vehicle heartbeat lost")
        self._update_engagement(now)
        if self.engaged and now >= self.decision_due_s + 0.1:
            self._decide(now)  # no new rangefinder frame came: decide on the latest fresh one
        if self.engaged and now - self._override_s >= self.cfg.override_period_s:
            self._send_override(now)
        self._arm_tick(now)

    def _hold_tick(self, now: float) -> None:
        """Ask for HOLD again while the boat stays in MANUAL after a stop (a lost or refused command);
        a mode the pilot selects ends the retries."""
        if self._hold_retries == 0 or now < self._hold_retry_s:
            return
        if self.mode != P.MODE_MANUAL or self.engaged or not self.latched:
            self._hold_retries = 0
            return
        self._hold_retries -= 1
        self._hold_retry_s = now + HOLD_RETRY_S
        self._send(self.build.set_mode(*self.vehicle, P.MODE_HOLD))
        if self._hold_retries == 0:
            silent_s = now - self.vehicle_hb_s
            if silent_s > VEHICLE_TIMEOUT_S:
                log.warning("no word from the vehicle for %.0f s: the %d requests for HOLD may not have reached it; "
                            "its own failsafes and the pilot's radio have the boat", silent_s, HOLD_RETRIES + 1)
            else:
                log.warning("the vehicle stayed in MANUAL after %d requests for HOLD: the pilot's radio has the boat",
                            HOLD_RETRIES + 1)

    def _setup_link(self, now: float) -> None:
        self._setup_due = False
        for msg_id, hz in STREAMS_HZ.items():
            self._send(self.build.set_message_interval(*self.vehicle, msg_id, 1.0 / hz))
        self._stream_check_s, self._stream_counts = now, {}
        self._send(self.build.request_message(*self.vehicle, P.MSG_HOME_POSITION))
        self._home_request_s = now
        self._param_tries.clear()
        self._param_sent_s = -np.inf
        # after a silence the autopilot may have been reflashed, swapped or reconfigured over USB: what
        # the overrides rest on is read again before the companion steers (a mirrored RC1_REVERSED would
        # turn every command into its opposite), so a link reopened while steering stops first
        if self.engaged:
            self.failsafes += 1
            self._failsafe_like_stop("failsafe: link reopened, HOLD")
        for name in (*CALIBRATION_PARAMS, "SYSID_MYGCS", "RC_OVERRIDE_TIME"):
            self.params.pop(name, None)
        self._param_first_s, self._param_defaults_logged = None, False  # their timeout starts again
        if self._cli_goal is None:
            self._mission_reread = True

    def _request_missing(self, now: float) -> None:
        if now - self._stream_check_s >= 5.0:
            window_s, self._stream_check_s = now - self._stream_check_s, now
            counts, self._stream_counts = self._stream_counts, {}
            for msg_id, hz in STREAMS_HZ.items():
                # a ground station's REQUEST_DATA_STREAM on the same port sets the rate of a whole stream
                # group in ArduPilot, over the interval asked here: ask again when it came at under half
                slow = counts.get(msg_id, 0) < 0.5 * hz * window_s
                if now - self._stream_seen_s.get(msg_id, -np.inf) > 2.0 or slow:
                    if msg_id in REQUIRED_STREAMS:
                        log.info("%s %s: requesting %g Hz again", STREAM_NAMES[msg_id],
                                 f"at {counts.get(msg_id, 0) / window_s:.1f} Hz" if slow else "absent for 2 s", hz)
                    self._send(self.build.set_message_interval(*self.vehicle, msg_id, 1.0 / hz))
            if now - self._stream_seen_s.get(P.MSG_OBSTACLE_DISTANCE, -np.inf) > 2.0:
                fallback = self.perception.ranges(now) is not None
                log.warning("no OBSTACLE_DISTANCE from system %d for 2 s (the proximity sensor sends it, not the "
                            "autopilot: check that it runs and that its frames are routed to this link); %s",
                            self.vehicle[0], "steering on DISTANCE_SENSOR's 45° sectors, coarser than the fan the "
                            "policy was trained on" if fallback else "DISTANCE_SENSOR does not make a whole fan either")
        # GPS_RAW_INT gates the position (GPS_FIX_MAX_AGE_S): ask for it again well before that runs out
        if self._gps_fix is not None and now - self._gps_fix[1] > GPS_RAW_INT_REREQUEST_S \
                and now - self._gps_request_s >= 1.0:
            self._gps_request_s = now
            self._send(self.build.set_message_interval(*self.vehicle, P.MSG_GPS_RAW_INT,
                                                       1.0 / STREAMS_HZ[P.MSG_GPS_RAW_INT]))
        if self.origin is None and now - self._home_request_s >= 1.0:
            self._send(self.build.request_message(*self.vehicle, P.MSG_HOME_POSITION))
            self._home_request_s = now
        if now - self._param_sent_s >= 1.0:
            self._param_sent_s = now
            if self._param_first_s is None:
                self._param_first_s = now
            old_name_asked = self._param_tries.get(P.GCS_SYSID_PARAMS[0], 0) > 0
            for name in PARAMS:
                if name == P.GCS_SYSID_PARAMS[1] and not old_name_asked:
                    continue  # the 4.7 name only once the old one has gone unanswered for a second
                tries_left = name in CALIBRATION_PARAMS or self._param_tries.get(name, 0) < 3
                if P.canonical_param(name) not in self.params and tries_left:
                    self._param_tries[name] = self._param_tries.get(name, 0) + 1
                    self._send(self.build.param_request_read(*self.vehicle, name))
            if self.cfg.sysid is not None and self.params.get("SYSID_MYGCS", self.sysid) != self.sysid \
                    and now - self._sysid_warned_s > 10.0:
                self._send(self.build.param_request_read(*self.vehicle, self._gcs_param))

    def _mission_tick(self, now: float) -> None:
        if self._cli_goal is not None:
            return
        if self.download is None:
            poll = self.cfg.mission_poll_s > 0 and now - self._mission_read_s >= self.cfg.mission_poll_s
            if self._mission_reread or poll:
                self._mission_reread = False
                self.download = MissionDownload(self.build, *self.vehicle, self._send, now)
        else:
            self.download.tick(now)
            self._after_download(now)

    def _arm_tick(self, now: float) -> None:
        """``--arm``: select MANUAL and arm, once. It is done when the boat is armed in MANUAL, and gives up
        when someone else takes the mode away from MANUAL on the way or the vehicle keeps refusing, so that
        a pilot's or a failsafe's HOLD or disarm before engagement is not undone."""
        if self._arm_done or self.engaged or now - self._arm_cmd_s < 1.0:
            return
        if now - self.vehicle_hb_s > VEHICLE_TIMEOUT_S or self.mode is None:
            return
        if self.mode == P.MODE_MANUAL and self.armed:
            self._arm_done = True  # what --arm asked for; a later HOLD or disarm is the pilot's
            return
        if self._arm_saw_manual and self.mode != P.MODE_MANUAL:
            self._give_up_arm(f"mode changed to {P.mode_name(self.mode)}")
            return
        self._arm_saw_manual |= self.mode == P.MODE_MANUAL
        if not self._ready(now)[0]:
            return
        if self._arm_attempts >= ARM_ATTEMPTS:
            self._give_up_arm(f"not armed after {ARM_ATTEMPTS} tries")
            return
        self._arm_cmd_s = now
        self._arm_attempts += 1
        if self.mode != P.MODE_MANUAL:
            log.info("--arm: setting MANUAL")
            self._send(self.build.set_mode(*self.vehicle, P.MODE_MANUAL))
        elif not self.armed:
            log.info("--arm: arming")
            self._send(self.build.arm(*self.vehicle))

    def _give_up_arm(self, why: str) -> None:
        self._arm_done = True
        log.warning("--arm gives up (%s): arm in MANUAL from the radio or the ground station, whose PreArm "
                    "messages say what the vehicle refuses", why)
        self._status(P.SEV_WARNING, f"--arm gave up: {why}")

    def stats(self) -> dict:
        """Counters and the decision latency (sensor frame handled → override sent), for logs and benchmarks."""
        lat = np.array(self.latencies_s) * 1e3
        out = {"decisions": self.runtime.decisions, "failsafes": self.failsafes,
               "ekf_rejected": dict(self.ekf.rejected), "ekf_accepted": dict(self.ekf.accepted),
               "latency_ms": None, "latency_samples_ms": [round(float(x), 4) for x in lat]}
        if len(lat):
            out["latency_ms"] = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                                 "max": float(lat.max()), "n": int(len(lat))}
        return out

    # =================================================================================== shutdown
    def shutdown(self, why: str = "exiting", hold: bool = False) -> None:
        """Release every channel if the companion has been steering (call it in ``finally``); with ``hold``
        (the companion failed) rudder amidships and HOLD first, so that the boat stops rather than follows
        whatever the sticks say."""
        was = self.engaged or self._overriding
        self.engaged = False
        if was and self.vehicle is not None:
            if hold:
                cal1, cal3 = ChannelCal.from_params(self.params, 1), ChannelCal.from_params(self.params, 3)
                self._send(self.build.rc_override(*self.vehicle, safe_pwm(cal1.trim_us), safe_pwm(cal3.trim_us)))
                for _ in range(3):
                    self._send(self.build.set_mode(*self.vehicle, P.MODE_HOLD))
            for _ in range(3):
                self._send(self.build.rc_release(*self.vehicle))
            self._overriding = False
            held = hold and not self.cfg.dry_run  # a dry run sends neither HOLD nor overrides
            self._status(P.SEV_CRITICAL if hold else P.SEV_NOTICE,
                         f"{why}, HOLD, channels released" if held else f"{why}, channels released")
