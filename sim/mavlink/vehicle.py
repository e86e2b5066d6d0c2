"""The rover autopilot: modes, arming and pre-arm checks, RC input, radio failsafe and navigation.

Behaviour of ArduPilot Rover 4.5 (Rover/mode*.cpp, AP_Arming_Rover.cpp, failsafe.cpp), reduced to
what a boat SITL needs:
- sticks (ch1 steering, ch3 throttle, RC overrides included) act in MANUAL, ACRO, STEERING and SIMPLE;
  AUTO, GUIDED, RTL, SMART_RTL, LOITER and HOLD ignore them;
- AUTO, GUIDED, RTL (SMART_RTL = RTL here) and LOITER steer straight for their target: the desired
  turn rate is ATC_STR_ANG_P × heading error (limited to ATC_STR_RAT_MAX), the rudder follows from
  feedforward plus a P term on the turn-rate error; throttle holds the target speed (CRUISE_THROTTLE
  feedforward plus ATC_SPEED_P). No obstacle avoidance (that is the companion's job);
- a waypoint counts as reached within WP_RADIUS or once the boat has passed the line through it
  square to the leg (ArduPilot's "past the finish line"); at the end of GUIDED, RTL and LOITER legs the
  boat brakes (reverse thrust) and then idles until it has drifted REAPPROACH_M beyond the radius, then
  it motors back (the Viknes turns wide at low speed, so a short re-approach would only circle);
- a DO_CHANGE_SPEED holds until the next mode change (every mode's entry resets the speed, as Rover's
  wp_nav.init() does) or a mission RTL; only AUTO, RTL, SMART_RTL and GUIDED take one, and not while
  they loiter;
- radio failsafe: no RC frame for 0.5 s, or throttle PWM below FS_THR_VALUE, for FS_TIMEOUT s
  → FS_ACTION (clears overrides; fires when disarmed too), except in RTL and HOLD; with FS_THR_ENABLE 2
  AUTO carries on with its mission.
Side effects for the link layer (STATUSTEXT, MISSION_ITEM_REACHED, home changes) are queued in
``events`` as (kind, payload) and sent by the autopilot core.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from sim.geodesy import GeoOrigin
from sim.mavlink import mission as ms
from sim.mavlink.params import ParamStore
from sim.mavlink.rc import RUDDER_MAX_DEG, ChannelCal, RcInput, pwm_to_control

log = logging.getLogger(__name__)

MANUAL, ACRO, STEERING, HOLD, LOITER, FOLLOW, SIMPLE, DOCK, CIRCLE = 0, 1, 3, 4, 5, 6, 7, 8, 9
AUTO, RTL, SMART_RTL, GUIDED, INITIALISING = 10, 11, 12, 15, 16
MODE_NAMES = {MANUAL: "MANUAL", ACRO: "ACRO", STEERING: "STEERING", HOLD: "HOLD", LOITER: "LOITER",
              FOLLOW: "FOLLOW", SIMPLE: "SIMPLE", DOCK: "DOCK", CIRCLE: "CIRCLE", AUTO: "AUTO", RTL: "RTL",
              SMART_RTL: "SMART_RTL", GUIDED: "GUIDED", INITIALISING: "INITIALISING"}
SUPPORTED_MODES = {MANUAL, ACRO, STEERING, HOLD, LOITER, SIMPLE, AUTO, RTL, SMART_RTL, GUIDED}
STICK_MODES = {MANUAL, ACRO, STEERING, SIMPLE}
MANUAL_INPUT_FLAG_MODES = {MANUAL, ACRO, STEERING, INITIALISING}
GUIDED_FLAG_MODES = {AUTO, GUIDED, RTL, SMART_RTL, LOITER, FOLLOW}
NOT_ARMABLE = {RTL, SMART_RTL, INITIALISING}
NEEDS_POSITION = {AUTO, GUIDED, RTL, SMART_RTL, LOITER}
# Modes that need neither a position nor a velocity estimate (Rover's Mode::requires_position and
# requires_velocity, both false only in ModeManual and ModeHold; ACRO and STEERING need a velocity on a boat)
GPS_FREE_MODES = {MANUAL, HOLD}
INITIALISING_S = 0.5
NO_RC_FRAME_S = 0.5
DECEL_MPS2 = 0.5
ARRIVAL_MARGIN_M = 3.0  # a final target passed abeam closer than radius + this counts as reached
REAPPROACH_M = 10.0  # a held final target is approached again beyond radius + this (the boat turns wide)
MAX_SPEED_MPS = 20.0  # the simulator's limit on a commanded speed (ArduPilot takes any, the hull cannot)
WP_SPEED_MIN_MPS = 0.05  # AR_WPNav::set_speed_max refuses slower speeds (AR_WPNAV_SPEED_MIN)
# Radio failsafe (Rover::failsafe_trigger, Rover/failsafe.cpp): FS_ACTION → the modes tried in turn; SMART_RTL
# is RTL here and can be entered wherever RTL can. 0 does nothing, 5 (Terminate) disarms.
FS_ACTION_MODES = {1: (RTL, HOLD), 2: (HOLD,), 3: (SMART_RTL, RTL, HOLD), 4: (SMART_RTL, HOLD), 6: (LOITER, HOLD)}
FS_ACTION_TERMINATE = 5
FS_THR_ENABLED_CONTINUE_MISSION = 2

# MAV_STATE
STANDBY, ACTIVE, CALIBRATING, CRITICAL = 3, 4, 2, 5


@dataclass
class Kinematics:
    """What the autopilot's estimator knows (here: the truth) in local NED."""

    north_m: float
    east_m: float
    psi_rad: float
    speed_mps: float  # surge
    yaw_rate_radps: float
    gps_ok: bool


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Vehicle:
    """Mode logic and controllers. Call ``update`` once per physics step."""

    def __init__(self, params: ParamStore, missions: ms.MissionStore, rc: RcInput, origin: GeoOrigin) -> None:
        self.p = params
        self.missions = missions
        self.rc = rc
        self.origin = origin
        self.mode = INITIALISING
        self.armed = False
        self.events: list[tuple[str, object]] = []
        self.home_ne: tuple[float, float] | None = None
        self.failsafe_radio = False
        self._fs_bad_since: float | None = None
        self.mission_seq = 0
        self.mission_complete = False
        self.leg_origin: tuple[float, float] | None = None
        self.guided_target: tuple[float, float] | None = None
        self.loiter_point: tuple[float, float] | None = None
        self.speed_override_mps: float | None = None
        self.rudder_cmd_deg = 0.0
        self.throttle_pct = 0.0
        self.nav_target: tuple[float, float] | None = None
        self.nav_bearing_deg = 0.0
        self.nav_dist_m = 0.0
        self.nav_err_deg = 0.0
        self._arrived_at: tuple[float, float] | None = None
        self.loiter_target: tuple[float, float] | None = None  # a held target once reached (Rover: loiter submode)
        self._k: Kinematics | None = None
        missions.running = self.mission_running

    # ---------------------------------------------------------------------------------- helpers
    def notify(self, severity: int, text: str) -> None:
        self.events.append(("statustext", (severity, text)))

    @staticmethod
    def mode_name(mode: int) -> str:
        return MODE_NAMES.get(mode, f"MODE{mode}")

    def stick(self, ch: int) -> float:
        """Control in [−1, 1] of RC channel ``ch`` (override or radio), reversal applied."""
        enabled = self.p["RC_OVERRIDE_TIME"] != 0
        return pwm_to_control(self.rc.value_us(ch, enabled), ChannelCal.from_params(self.p, ch))

    @property
    def base_mode(self) -> int:
        flags = 1
        if self.mode in MANUAL_INPUT_FLAG_MODES:
            flags |= 64
        if self.mode in GUIDED_FLAG_MODES:
            flags |= 8
        if self.armed:
            flags |= 128
        return flags

    @property
    def system_status(self) -> int:
        if self.failsafe_radio:
            return CRITICAL
        if self.mode == INITIALISING:
            return CALIBRATING
        if self.mode == HOLD:
            return STANDBY
        return ACTIVE

    def ne_of(self, item: ms.MissionItem) -> tuple[float, float] | None:
        """Local position of a mission item (None for 0, 0: "here")."""
        if item.x == 0 and item.y == 0:
            return None
        return self.origin.from_latlon_e7(item.x, item.y)

    # ---------------------------------------------------------------------------------- arming
    def prearm_failure(self, gps_ok: bool) -> str | None:
        """Text of the first failing pre-arm check, None when all pass (ARMING_CHECK 0: none run)."""
        if self.p["ARMING_CHECK"] == 0:
            return None
        # AP_Arming_Rover::gps_checks: a mode that needs no position or velocity skips the GPS and position checks
        needs_gps = self.mode not in GPS_FREE_MODES
        if needs_gps and not gps_ok:
            return "GPS 1: Bad fix"
        # AP_Arming::manual_transmitter_checks reads the flag Rover::radio_failsafe_check sets as soon as the
        # radio is bad (Rover/radio.cpp), before FS_TIMEOUT and in RTL or HOLD too
        if self._fs_bad_since is not None:
            return "Radio failsafe on"
        if needs_gps and self.home_ne is None:
            return "Need Position Estimate"
        return None

    def arm(self, force: bool, gps_ok: bool) -> bool:
        if self.armed:
            return True
        if self.mode in NOT_ARMABLE:
            self.notify(3, "PreArm: Mode not armable")
            return False
        if not force:
            failure = self.prearm_failure(gps_ok)
            if failure is not None:
                self.notify(3, f"PreArm: {failure}")
                return False
        self.armed = True
        if gps_ok and self._k is not None:
            self.set_home((self._k.north_m, self._k.east_m))  # ArduPilot resets home at arming
        self.notify(6, "Throttle armed")
        self.events.append(("armed", True))
        log.info("armed%s in %s", " (forced)" if force else "", self.mode_name(self.mode))
        return True

    def disarm(self, force: bool = False) -> bool:
        if not self.armed:
            return True
        self.armed = False
        self.notify(6, "Throttle disarmed")
        self.events.append(("armed", False))
        log.info("disarmed%s", " (forced)" if force else "")
        return True

    def set_home(self, ne: tuple[float, float]) -> None:
        self.home_ne = (float(ne[0]), float(ne[1]))
        self.events.append(("home", self.home_ne))

    # ------------------------------------------------------------------------------------ modes
    def set_mode(self, mode: int, reason: str = "GCS") -> bool:
        """Enter ``mode``; False (with a STATUSTEXT where ArduPilot sends one) if it cannot be entered."""
        k = self._k
        if mode == self.mode:
            return True
        if mode not in SUPPORTED_MODES:  # Rover::set_mode: a number no mode has is notify_no_such_mode's
            self.notify(4, "Flight mode change failed" if mode in MODE_NAMES else f"No such mode {mode}")
            log.info("mode change to %s refused: not supported", self.mode_name(mode))
            return False
        # Mode::enter checks the estimate only while armed ("we rely on the arming check"); disarmed, only
        # LOITER's own _enter needs a position (its stopping point)
        no_position = k is None or not k.gps_ok
        if no_position and mode not in GPS_FREE_MODES and (k is None or self.armed or mode == LOITER):
            self.notify(4, "Flight mode change failed")
            log.info("mode change to %s refused: no position estimate", self.mode_name(mode))
            return False
        if mode in (RTL, SMART_RTL) and self.home_ne is None:
            self.notify(4, "Flight mode change failed")
            return False
        if mode == AUTO:
            if not self.missions.has_navigation():
                self.notify(5, "No Mission. Can't set AUTO.")  # ModeAuto::_enter, then Rover::set_mode's
                self.notify(4, "Flight mode change failed")
                log.info("mode change to AUTO refused: no mission")
                return False
            if self.mission_complete or self.mission_seq < 1 or self.mission_seq >= len(self.missions.mission):
                self.mission_seq = 1
                self.mission_complete = False
            self.leg_origin = (k.north_m, k.east_m)
        if mode == GUIDED:
            self.guided_target = None
        if mode == LOITER:
            self.loiter_point = (k.north_m, k.east_m)
        if mode in (RTL, SMART_RTL):
            self.leg_origin = (k.north_m, k.east_m)
        old = self.mode
        self.mode = mode
        self._arrived_at = self.loiter_target = None
        self.speed_override_mps = None  # ModeAuto/ModeGuided/ModeRTL::_enter: g2.wp_nav.init() → default speed
        self.events.append(("mode", (old, mode)))
        log.info("mode %s -> %s (%s)", self.mode_name(old), self.mode_name(mode), reason)
        return True

    def set_guided_target(self, ne: tuple[float, float]) -> bool:
        """A GUIDED position target; False unless in GUIDED (ArduPilot's rule)."""
        if self.mode != GUIDED:
            return False
        k = self._k
        self.guided_target = (float(ne[0]), float(ne[1]))
        self.leg_origin = (k.north_m, k.east_m) if k is not None else self.guided_target
        self._arrived_at = self.loiter_target = None
        return True

    def set_desired_speed(self, speed_mps: float) -> bool:
        """DO_CHANGE_SPEED (command or mission item); False where Rover's set_desired_speed fails: in a
        mode that does not override Mode's (MANUAL, HOLD, LOITER, …), while GUIDED (before its first
        target, or once a boat has reached it) or AUTO (once at a NAV_LOITER_UNLIM's point) loiters, as
        ModeLoiter takes no speed (on the way there both are in their WP submode, which does), or below
        WP_SPEED_MIN_MPS (AR_WPNav::set_speed_max, which has no upper limit; the boat holds at most
        MAX_SPEED_MPS)."""
        items = self.missions.mission
        loitering = (self.mode == GUIDED and (self.guided_target is None or self.loiter_target == self.guided_target)) \
            or (self.mode == AUTO and not self.mission_complete and self.mission_seq < len(items)
                and items[self.mission_seq].command == ms.NAV_LOITER_UNLIM
                and self.loiter_target is not None and self.loiter_target == self.ne_of(items[self.mission_seq]))
        if self.mode not in (AUTO, RTL, SMART_RTL, GUIDED) or loitering or not speed_mps >= WP_SPEED_MIN_MPS:
            return False
        self.speed_override_mps = float(min(speed_mps, MAX_SPEED_MPS))
        return True

    def mission_running(self) -> bool:
        """AP_Mission's MISSION_RUNNING: from entering AUTO until the mission completes or AUTO is left."""
        return self.mode == AUTO and not self.mission_complete

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.missions.mission):
            return False
        self.mission_seq = max(seq, 1) if len(self.missions.mission) > 1 else 0
        self.mission_complete = False
        if self._k is not None:
            self.leg_origin = (self._k.north_m, self._k.east_m)
        if self.mode == AUTO:
            self._item_started()
        self.events.append(("mission_current", self.mission_seq))
        return True

    def mission_changed(self) -> None:
        """After an upload or clear. A mission running in AUTO keeps its place, as ArduPilot's upload only
        truncates the stored list (AP_Mission::truncate leaves the current command's index), so a live edit
        does not send the boat back to item 1; a place beyond the new mission's end completes it. Otherwise
        it starts again at item 1 (or stops if no navigation is left)."""
        running = self.mode == AUTO and not self.mission_complete and self.mission_seq >= 1
        if running and self.missions.has_navigation():
            if self.mission_seq < len(self.missions.mission):  # beyond the end, AUTO completes and says so
                self.events.append(("mission_current", self.mission_seq))
            return
        self.mission_seq = 1 if self.missions.has_navigation() else 0
        self.mission_complete = False
        if self._k is not None:
            self.leg_origin = (self._k.north_m, self._k.east_m)
        self.events.append(("mission_current", self.mission_seq))

    # ----------------------------------------------------------------------------------- update
    def observe(self, k: Kinematics) -> None:
        """The state after a physics step: commands handled before the next control step (mode changes,
        arming) judge by it, as the telemetry just sent does. Home is set at the first GNSS fix."""
        self._k = k
        if self.home_ne is None and k.gps_ok:
            self.set_home((k.north_m, k.east_m))
            self.notify(6, "EKF3 IMU0 is using GPS")

    def update(self, now_s: float, k: Kinematics, radio_frames: bool) -> None:
        """One control step: mode transitions, RC expiry, failsafe, then rudder (deg) and throttle (%)."""
        self.observe(k)
        if self.mode == INITIALISING and now_s >= INITIALISING_S:
            initial = int(self.p["INITIAL_MODE"])
            self.mode = initial if initial in SUPPORTED_MODES - NEEDS_POSITION else MANUAL
            self.events.append(("mode", (INITIALISING, self.mode)))
            log.info("initialised: mode %s", self.mode_name(self.mode))
        for ch in self.rc.expire(now_s, self.p["RC_OVERRIDE_TIME"], radio_frames):
            log.info("RC override of ch%d expired (RC_OVERRIDE_TIME %.1f s)%s", ch + 1, self.p["RC_OVERRIDE_TIME"],
                     "" if radio_frames else ": no radio frames, it holds its last value")
        self._failsafe(now_s, radio_frames)
        rudder, throttle = self._control(k)
        self.rudder_cmd_deg = float(min(max(rudder, -RUDDER_MAX_DEG), RUDDER_MAX_DEG))
        throttle = float(min(max(throttle, -100.0), 100.0))
        if not self.armed and self.p["ARMING_REQUIRE"] != 0:
            throttle = 0.0
        self.throttle_pct = throttle

    def _failsafe(self, now_s: float, radio_frames: bool) -> None:
        """Rover::radio_failsafe_check and Rover::failsafe_trigger (Rover/radio.cpp, Rover/failsafe.cpp)."""
        if self.p["FS_THR_ENABLE"] == 0:
            self._fs_bad_since = None
            self.failsafe_radio = False
            return
        # without the radio only a held override is RC input; RC_OVERRIDE_TIME 0 disables overrides
        if radio_frames:
            last_frame = now_s
        else:
            last_frame = self.rc.last_override_s if self.p["RC_OVERRIDE_TIME"] != 0 else -1e9
        thr_ch = int(self.p["RCMAP_THROTTLE"])
        bad = (now_s - last_frame > NO_RC_FRAME_S) or self.rc.value_us(thr_ch, self.p["RC_OVERRIDE_TIME"] != 0) < \
            self.p["FS_THR_VALUE"]
        if not bad:
            self._fs_bad_since = None
            if self.failsafe_radio:
                self.failsafe_radio = False
                self.notify(6, "Radio Failsafe Cleared")
                log.info("radio failsafe cleared")
            return
        if self._fs_bad_since is None:
            self._fs_bad_since = now_s
        # No trigger in RTL, nor in HOLD (FS_OPTIONS bit 0, "active in Hold", is not simulated); it triggers on
        # leaving them if the radio is still bad. Like ArduPilot it ignores arming, so it fires disarmed too, as
        # spec §7 says; the spec names neither this exemption nor FS_THR_ENABLE 2 and FS_ACTION other than 2.
        if self.failsafe_radio or now_s - self._fs_bad_since < self.p["FS_TIMEOUT"] or self.mode in (RTL, HOLD):
            return
        self.failsafe_radio = True
        self.rc.clear_overrides()
        self.notify(4, "Radio Failsafe")
        action = int(self.p["FS_ACTION"])
        log.warning("radio failsafe: no RC for %.1f s (FS_ACTION %d)", now_s - self._fs_bad_since, action)
        if self.mode == AUTO and int(self.p["FS_THR_ENABLE"]) == FS_THR_ENABLED_CONTINUE_MISSION:
            self.notify(4, "Failsafe - Continuing Auto Mode")
        elif action == FS_ACTION_TERMINATE:
            self.disarm()
        else:
            for mode in FS_ACTION_MODES.get(action, ()):  # on to the next where entering fails (FALLTHROUGH)
                if self.set_mode(mode, "radio failsafe"):
                    break

    # ---------------------------------------------------------------------------------- control
    def _control(self, k: Kinematics) -> tuple[float, float]:
        self.nav_target = None
        m = self.mode
        if m in (MANUAL, SIMPLE):
            return self.stick(int(self.p["RCMAP_ROLL"])) * RUDDER_MAX_DEG, self.stick(int(self.p["RCMAP_THROTTLE"])) * 100
        if m in (ACRO, STEERING):
            steer, thr = self.stick(int(self.p["RCMAP_ROLL"])), self.stick(int(self.p["RCMAP_THROTTLE"]))
            if m == ACRO:
                rate = steer * math.radians(self.p["ACRO_TURN_RATE"])
            else:
                rate = steer * self.p["TURN_MAX_G"] * 9.81 / max(abs(k.speed_mps), 1.0)
            return self._rate_to_rudder(rate, k), self._speed_to_throttle(thr * self.p["CRUISE_SPEED"], k)
        if m == AUTO:
            return self._auto(k)
        if m == GUIDED and self.guided_target is not None:
            return self._goto(self.guided_target, k, final=True, hold_radius=self.p["WP_RADIUS"])
        if m in (RTL, SMART_RTL) and self.home_ne is not None:
            return self._goto(self.home_ne, k, final=True, hold_radius=self.p["WP_RADIUS"])
        if m == LOITER and self.loiter_point is not None:
            return self._goto(self.loiter_point, k, final=True, hold_radius=self.p["LOIT_RADIUS"])
        return 0.0, 0.0  # HOLD, GUIDED without target, INITIALISING

    def _target_speed(self) -> float:
        if self.speed_override_mps is not None:
            return self.speed_override_mps
        wp = self.p["WP_SPEED"]
        return wp if wp > 0 else self.p["CRUISE_SPEED"]

    def _rate_to_rudder(self, rate_radps: float, k: Kinematics) -> float:
        limit = math.radians(self.p["ATC_STR_RAT_MAX"])
        rate = min(max(rate_radps, -limit), limit)
        steer = self.p["ATC_STR_RAT_FF"] * rate + self.p["ATC_STR_RAT_P"] * (rate - k.yaw_rate_radps)
        return min(max(steer, -1.0), 1.0) * RUDDER_MAX_DEG

    def _speed_to_throttle(self, speed_mps: float, k: Kinematics) -> float:
        cruise = max(self.p["CRUISE_SPEED"], 0.1)
        ff = self.p["CRUISE_THROTTLE"] * speed_mps / cruise
        return ff + 100.0 * self.p["ATC_SPEED_P"] * (speed_mps - k.speed_mps)

    def _steer_to(self, target: tuple[float, float], k: Kinematics, speed_mps: float) -> tuple[float, float]:
        dn, de = target[0] - k.north_m, target[1] - k.east_m
        self.nav_target = target
        self.nav_dist_m = math.hypot(dn, de)
        self.nav_bearing_deg = math.degrees(math.atan2(de, dn)) % 360.0
        err = wrap_pi(math.atan2(de, dn) - k.psi_rad)
        self.nav_err_deg = math.degrees(err)
        rudder = self._rate_to_rudder(self.p["ATC_STR_ANG_P"] * err, k)
        return rudder, self._speed_to_throttle(speed_mps, k)

    def _reached(self, target: tuple[float, float], k: Kinematics, radius_m: float) -> bool:
        dn, de = target[0] - k.north_m, target[1] - k.east_m
        if math.hypot(dn, de) <= radius_m:
            return True
        if self.leg_origin is None:
            return False
        ln, le = target[0] - self.leg_origin[0], target[1] - self.leg_origin[1]
        length = math.hypot(ln, le)
        if length <= radius_m:
            return False
        along = ((k.north_m - self.leg_origin[0]) * ln + (k.east_m - self.leg_origin[1]) * le) / length
        return along >= length  # past the finish line

    def _goto(self, target: tuple[float, float], k: Kinematics, final: bool, hold_radius: float) -> tuple[float, float]:
        """Steer for ``target``; a ``final`` target is held: once reached (within ``hold_radius`` or past the
        finish line, at most ARRIVAL_MARGIN_M outside it) the boat brakes and idles until it has drifted
        REAPPROACH_M beyond ``hold_radius``, then comes back."""
        dist = math.hypot(target[0] - k.north_m, target[1] - k.east_m)
        if final:
            if self._arrived_at == target:
                if dist <= hold_radius + REAPPROACH_M:
                    self.nav_target, self.nav_dist_m = target, dist
                    return 0.0, min(self._speed_to_throttle(0.0, k), 0.0)  # brake (reverse), then idle
                self._arrived_at = None
                self.leg_origin = (k.north_m, k.east_m)
            elif hold_radius > 0 and dist <= hold_radius + ARRIVAL_MARGIN_M and self._reached(target, k, hold_radius):
                self._arrived_at = self.loiter_target = target
                self.nav_target, self.nav_dist_m = target, dist
                return 0.0, min(self._speed_to_throttle(0.0, k), 0.0)
        speed = self._target_speed()
        if final:
            speed = min(speed, math.sqrt(2.0 * DECEL_MPS2 * max(dist - 0.5 * hold_radius, 0.0)))
        return self._steer_to(target, k, speed)

    def _auto(self, k: Kinematics) -> tuple[float, float]:
        items = self.missions.mission
        for _ in range(len(items) + 1):  # DO items are consumed without waiting
            if self.mission_complete or self.mission_seq >= len(items):
                if not self.mission_complete and items:
                    self.mission_complete = True
                    self.mission_seq = len(items) - 1
                    self.notify(6, "Mission Complete")
                    self.events.append(("mission_current", self.mission_seq))
                return 0.0, 0.0
            item = items[self.mission_seq]
            if item.command in ms.NAV_COMMANDS_WITH_POSITION or item.command == ms.NAV_RETURN_TO_LAUNCH:
                if item.command == ms.NAV_RETURN_TO_LAUNCH:
                    target = self.home_ne or (k.north_m, k.east_m)
                else:
                    target = self.ne_of(item) or (k.north_m, k.east_m)
                last_nav = not any(it.command in ms.NAV_COMMANDS_WITH_POSITION or it.command == ms.NAV_RETURN_TO_LAUNCH
                                   for it in items[self.mission_seq + 1:])
                if item.command == ms.NAV_LOITER_UNLIM:
                    return self._goto(target, k, final=True, hold_radius=self.p["LOIT_RADIUS"])
                if self._reached(target, k, self.p["WP_RADIUS"]):
                    dist = math.hypot(target[0] - k.north_m, target[1] - k.east_m)
                    self.events.append(("item_reached", self.mission_seq))
                    self.notify(6, f"Reached waypoint #{self.mission_seq} dist {dist:.0f}m")
                    self.leg_origin = target
                    self._advance()
                    continue
                return self._goto(target, k, final=last_nav, hold_radius=0.0)
            if item.command == ms.DO_CHANGE_SPEED:
                self.set_desired_speed(item.param2)  # ModeAuto::do_change_speed
            self._advance()
        return 0.0, 0.0

    def _advance(self) -> None:
        self.mission_seq += 1
        if self.mission_seq < len(self.missions.mission):
            self._item_started()
            self.events.append(("mission_current", self.mission_seq))

    def _item_started(self) -> None:
        """A mission RTL runs RTL inside AUTO, whose entry resets the speed (ModeAuto::do_RTL → ModeRTL::_enter)."""
        if self.missions.mission[self.mission_seq].command == ms.NAV_RETURN_TO_LAUNCH:
            self.speed_override_mps = None
