"""Telemetry messages built from the simulator's state, one builder per message id.

What a client sees is what ArduPilot Rover sends (Rover/GCS_Mavlink.cpp, GCS_Common.cpp), with the
simulated sensors behind it: GNSS position (scenario noise, held between fixes at SIM_GPS_HZ) in
GPS_RAW_INT, GLOBAL_POSITION_INT and LOCAL_POSITION_NED; compass heading (with noise) in ATTITUDE,
GLOBAL_POSITION_INT and VFR_HUD; the laser fan as DISTANCE_SENSOR per 45° sector that has held an
obstacle (id 10 + orientation; a clear one reads max_distance), as ArduPilot reports its proximity sensor. ``obstacle_distance`` builds the fan's own
OBSTACLE_DISTANCE (§8 of MAVLINK-ROVER.md: BODY_FRD, angle_offset −span/2, increment_f span/(rays−1),
centimetres, max+1 = nothing seen, 65535 = unused), which the autopilot does not send: its proximity
sensor's component does, once a scan (``links.LIDAR_COMPID``).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.mavlink import streams as st
from sim.mavlink.rc import RUDDER_MAX_DEG

FIRMWARE_VERSION = (4, 5, 7)
FIRMWARE_NAME = "ArduRover"
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
"""No MAV_PROTOCOL_CAPABILITY_FTP: MAVLink FTP requests are refused (sim.mavlink.ftp)."""

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
           | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
EKF_OK_FLAGS = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
                | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
                | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS)
LASER_MIN_CM = 10
PROXIMITY_SENSOR_ID0 = 10
PROXIMITY_TIMEOUT_S = 0.5  # AP_Proximity_MAV.cpp PROXIMITY_MAV_TIMEOUT_MS
BATTERY_MV = 12600


def flight_sw_version() -> int:
    major, minor, patch = FIRMWARE_VERSION
    return major << 24 | minor << 16 | patch << 8 | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL


def _cdeg(rad: float) -> int:
    return int(round(math.degrees(rad) * 100.0)) % 36000


class Telemetry:
    """Builds messages from ``core`` (the autopilot core: plant, vehicle, params, origin, clock)."""

    def __init__(self, core) -> None:
        self.core = core
        self._last_fix_latlon_e7 = (0, 0)  # the last position sent with a fix (degE7), for when it is lost
        self._proximity_ever_valid: set[int] = set()  # 45° sectors that have held an obstacle (send_proximity)
        self.builders = {
            st.SYS_STATUS: self.sys_status, st.SYSTEM_TIME: self.system_time, st.GPS_RAW_INT: self.gps_raw_int,
            st.ATTITUDE: self.attitude, st.LOCAL_POSITION_NED: self.local_position_ned,
            st.GLOBAL_POSITION_INT: self.global_position_int, st.SERVO_OUTPUT_RAW: self.servo_output_raw,
            st.MISSION_CURRENT: self.mission_current, st.NAV_CONTROLLER_OUTPUT: self.nav_controller_output,
            st.RC_CHANNELS: self.rc_channels, st.VFR_HUD: self.vfr_hud, st.DISTANCE_SENSOR: self.distance_sensor,
            st.BATTERY_STATUS: self.battery_status, st.EKF_STATUS_REPORT: self.ekf_status_report,
            0: self.heartbeat, 148: self.autopilot_version,
            242: self.home_position, 49: self.gps_global_origin,
        }

    # ---------------------------------------------------------------------------------- helpers
    @property
    def boot_ms(self) -> int:
        return int(self.core.clock_s * 1000.0) & 0xFFFFFFFF

    @property
    def usec(self) -> int:
        return int(self.core.clock_s * 1e6)

    def build(self, msgid: int) -> list:
        """Messages for ``msgid`` now (possibly none, e.g. positions without a fix)."""
        builder = self.builders.get(msgid)
        if builder is None:
            return []
        out = builder()
        if out is None:
            return []
        return out if isinstance(out, list) else [out]

    # ------------------------------------------------------------------------------------ status
    def heartbeat(self):
        v = self.core.vehicle
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 v.base_mode, v.mode, v.system_status, 3)

    def sys_status(self):
        """Sensor bits as GCS::update_sensor_status_flags: PREARM_CHECK enabled unless ARMING_CHECK is 0,
        healthy while armed or while the pre-arm checks pass; GEOFENCE healthy (no fence is breached)
        though not present, or MAVProxy reports a fence breach."""
        c = self.core
        enabled = SENSORS
        health = SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE
        if c.params["ARMING_CHECK"] == 0:
            enabled &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not c.gps_ok:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not c.vehicle.armed and c.vehicle.prearm_failure(c.gps_ok) is not None:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if c.vehicle.failsafe_radio:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        current_ca = int(abs(c.vehicle.throttle_pct) * 10)  # cA: 0…10 A with throttle (cosmetic)
        return mavlink.MAVLink_sys_status_message(SENSORS, enabled, health, 200, BATTERY_MV, current_ca, 100,
                                                  0, 0, 0, 0, 0, 0)

    def system_time(self):
        return mavlink.MAVLink_system_time_message(int((self.core.boot_unix_s + self.core.clock_s) * 1e6), self.boot_ms)

    def battery_status(self):
        volts = [BATTERY_MV] + [65535] * 9
        return mavlink.MAVLink_battery_status_message(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                                      32767, volts, int(abs(self.core.vehicle.throttle_pct) * 10), -1, -1,
                                                      100)

    def ekf_status_report(self):
        flags = EKF_OK_FLAGS if self.core.gps_ok else (mavlink.EKF_ATTITUDE | mavlink.EKF_CONST_POS_MODE)
        return mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.02, 0.02, 0.02, 0.0, 0.0)

    def autopilot_version(self):
        c = self.core
        custom = list(b"75a2d3c1")  # 8 bytes of a git hash; clients print it
        uid = (0x55414E4F41000000 | (c.plant.base_seed & 0xFFFFFF)) & 0xFFFFFFFFFFFFFFFF
        return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, flight_sw_version(), 0, 0, 0, custom,
                                                         [0] * 8, [0] * 8, 0, 0, uid)

    # ---------------------------------------------------------------------------------- position
    def _gnss_latlon_e7(self) -> tuple[int, int]:
        n, e = self.core.plant.gnss_ne_m
        return self.core.origin.to_latlon_e7(n, e)

    def gps_raw_int(self):
        c = self.core
        origin_alt_mm = int(round(c.origin.alt_m * 1000))
        if not c.gps_ok:
            return mavlink.MAVLink_gps_raw_int_message(self.usec, 1, 0, 0, 0, 65535, 65535, 0, 65535, 0)
        lat, lon = self._last_fix_latlon_e7 = self._gnss_latlon_e7()
        vn, ve = c.plant.velocity_ne_mps
        speed = math.hypot(vn, ve)
        cog = _cdeg(math.atan2(ve, vn)) if speed > 0.2 else 0
        h_acc = int(max(c.plant.sensors.gnss_noise_std_m, 0.01) * 1000) if c.noise_on else 10
        return mavlink.MAVLink_gps_raw_int_message(self.usec, 3, lat, lon, origin_alt_mm, 121, 200,
                                                   int(round(speed * 100)), cog, 12, origin_alt_mm, h_acc,
                                                   2 * h_acc, 100, 0, 0)

    def global_position_int(self):
        """Also without a fix, as ArduPilot: its last location (0, 0 before the first fix) and no velocity."""
        c = self.core
        if c.gps_ok:
            self._last_fix_latlon_e7 = self._gnss_latlon_e7()
        lat, lon = self._last_fix_latlon_e7
        vn, ve = c.plant.velocity_ne_mps if c.gps_ok else (0.0, 0.0)
        return mavlink.MAVLink_global_position_int_message(self.boot_ms, lat, lon, int(round(c.origin.alt_m * 1000)),
                                                           0, int(round(vn * 100)), int(round(ve * 100)), 0,
                                                           _cdeg(c.plant.compass_rad))

    def local_position_ned(self):
        c = self.core
        if not c.gps_ok:
            return None
        n, e = c.plant.gnss_ne_m
        vn, ve = c.plant.velocity_ne_mps
        return mavlink.MAVLink_local_position_ned_message(self.boot_ms, float(n), float(e), 0.0, float(vn),
                                                          float(ve), 0.0)

    def attitude(self):
        p = self.core.plant
        return mavlink.MAVLink_attitude_message(self.boot_ms, 0.0, 0.0, float(p.compass_rad), 0.0, 0.0,
                                                float(p.state.nu[0, 2]))

    def vfr_hud(self):
        c = self.core
        vn, ve = c.plant.velocity_ne_mps
        speed = float(math.hypot(vn, ve))
        heading = int(round(math.degrees(c.plant.compass_rad))) % 360
        # throttle signed, −100…100, as Rover's vfr_hud_throttle (motors' get_throttle): reverse reads negative
        return mavlink.MAVLink_vfr_hud_message(speed, speed, heading, int(round(c.vehicle.throttle_pct)),
                                               float(c.origin.alt_m), 0.0)

    def home_position(self):
        c = self.core
        home = c.vehicle.home_ne
        if home is None:
            return None
        lat, lon = c.origin.to_latlon_e7(*home)
        return mavlink.MAVLink_home_position_message(lat, lon, int(round(c.origin.alt_m * 1000)), float(home[0]),
                                                     float(home[1]), 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                     self.usec)

    def gps_global_origin(self):
        o = self.core.origin
        return mavlink.MAVLink_gps_global_origin_message(int(round(o.lat_deg * 1e7)), int(round(o.lon_deg * 1e7)),
                                                         int(round(o.alt_m * 1000)), self.usec)

    # ------------------------------------------------------------------------------------ mission
    def mission_current(self, seq: int | None = None):
        """MISSION_CURRENT; ``seq`` in place of the current item (MISSION_SET_CURRENT's echo)."""
        v = self.core.vehicle
        items = len(self.core.missions.mission)
        if items <= 1:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif v.mission_complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif v.mode == 10:
            state = mavlink.MISSION_STATE_ACTIVE
        else:  # AP_Mission stopped (GCS_MAVLINK::mission_state has no PAUSED)
            state = mavlink.MISSION_STATE_NOT_STARTED
        return mavlink.MAVLink_mission_current_message(v.mission_seq if seq is None else seq, max(items - 1, 0), state,
                                                       1 if v.mode == 10 else 0)

    def nav_controller_output(self):
        """As GCS_MAVLINK_Rover::send_nav_controller_output: roll 0, and since this autopilot steers
        straight for its target, the desired heading (nav_bearing) is the target's bearing (deg)."""
        v = self.core.vehicle
        if v.nav_target is None:
            return None
        bearing = int(round(v.nav_bearing_deg)) % 360
        return mavlink.MAVLink_nav_controller_output_message(0.0, 0.0, bearing, bearing,
                                                             int(min(round(v.nav_dist_m), 65535)), 0.0, 0.0, 0.0)

    # ----------------------------------------------------------------------------------- outputs
    def servo_output_raw(self):
        v = self.core.vehicle
        steer = int(round(1500 + 500 * v.rudder_cmd_deg / RUDDER_MAX_DEG))
        thr = int(round(1500 + 5 * v.throttle_pct))
        return mavlink.MAVLink_servo_output_raw_message(self.usec & 0xFFFFFFFF, 0, steer, 0, thr, 0, 0, 0, 0, 0)

    def rc_channels(self):
        c = self.core
        enabled = c.params["RC_OVERRIDE_TIME"] != 0
        chans = [c.rc.value_us(ch, enabled) for ch in range(1, 17)] + [65535, 65535]
        rssi = 0 if c.vehicle.failsafe_radio else 255 if c.params["SIM_RC_FAIL"] == 1 else 200
        return mavlink.MAVLink_rc_channels_message(self.boot_ms, 16, *chans, rssi)

    # ------------------------------------------------------------------------------------- laser
    def obstacle_distance(self):
        c = self.core
        cfg = c.plant.sensors
        max_cm = int(round(cfg.laser_range_m * 100))
        ranges = c.plant.ranges_m
        dist = [65535] * 72
        for i, r in enumerate(ranges[:72]):
            dist[i] = max_cm + 1 if not np.isfinite(r) else int(min(max(round(r * 100), LASER_MIN_CM), max_cm))
        inc = cfg.laser_span_deg / (cfg.laser_rays - 1) if cfg.laser_rays > 1 else 0.0
        return mavlink.MAVLink_obstacle_distance_message(self.usec, mavlink.MAV_DISTANCE_SENSOR_LASER, dist,
                                                         int(round(inc)) if abs(inc - round(inc)) < 1e-9 else 0,
                                                         LASER_MIN_CM, max_cm, float(inc),
                                                         float(-cfg.laser_span_deg / 2.0), mavlink.MAV_FRAME_BODY_FRD)

    def distance_sensor(self):
        """One DISTANCE_SENSOR per 45° sector of the fan that has ever held an obstacle within range, a clear
        one at max_distance, while the last scan is under PROXIMITY_TIMEOUT_S old and holds an obstacle in
        some sector (AP_Proximity_MAV: no data after 500 ms; GCS_MAVLINK::send_proximity sends only good
        data, none when no sector is valid, and skips a sector never valid)."""
        c = self.core
        if c.t - c.last_laser_s > PROXIMITY_TIMEOUT_S + 1e-9:
            return []
        cfg = c.plant.sensors
        max_cm = int(round(cfg.laser_range_m * 100))
        angles = np.rad2deg(cfg.ray_offsets_rad)
        sectors: dict[int, float] = {}
        for a, r in zip(angles, c.plant.ranges_m):
            s = int(round(a / 45.0)) % 8
            sectors[s] = min(sectors.get(s, math.inf), r)
        valid = {s for s, r in sectors.items() if np.isfinite(r)}
        if not valid:  # get_horizontal_distances fails on a scan without a valid sector: nothing is sent
            return []
        self._proximity_ever_valid |= valid
        out = []
        for s in sorted(self._proximity_ever_valid & set(sectors)):
            r = sectors[s]
            d = max_cm if not np.isfinite(r) else int(min(max(round(r * 100), LASER_MIN_CM), max_cm))
            out.append(mavlink.MAVLink_distance_sensor_message(self.boot_ms, LASER_MIN_CM, max_cm, d,
                                                               mavlink.MAV_DISTANCE_SENSOR_LASER,
                                                               PROXIMITY_SENSOR_ID0 + s, s, 0))
        return out

    # -------------------------------------------------------------------------------------- text
    @staticmethod
    def statustext(severity: int, text: str):
        return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])

    def banner(self) -> list:
        major, minor, patch = FIRMWARE_VERSION
        c = self.core
        return [self.statustext(6, f"{FIRMWARE_NAME} V{major}.{minor}.{patch} (75a2d3c1) uanoa-sim"),
                self.statustext(6, f"Scenario {c.plant.scenario.name} seed {c.plant.seed} episode {c.plant.episode}"),
                self.statustext(6, "Frame: BOAT")]
