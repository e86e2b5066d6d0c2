"""MAVLink vocabulary of the companion: ids, ArduPilot Rover mode numbers, and message builders.

Builders return pymavlink message objects (MAVLink 2, ``ardupilotmega`` dialect); the link packs them
with the companion's own sysid/compid. Numbers: MAVLink common.xml and ArduPilot Rover/mode.h
(see /work/shared/MAVLINK-ROVER.md §1, §7, §9).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

# Identity of the companion (MAVLINK-ROVER.md §9)
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

# Rover custom modes (Rover/mode.h)
ROVER_MODES = {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW", 7: "SIMPLE",
               8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL", 12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"}
MODE_MANUAL, MODE_HOLD = 0, 4

# Commands
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_RESULT_ACCEPTED = 0

# Message ids the companion asks for
MSG_HEARTBEAT, MSG_GLOBAL_POSITION_INT, MSG_MISSION_CURRENT, MSG_VFR_HUD = 0, 33, 42, 74
MSG_ATTITUDE, MSG_DISTANCE_SENSOR, MSG_HOME_POSITION, MSG_OBSTACLE_DISTANCE = 30, 132, 242, 330
MSG_GPS_RAW_INT = 24
GPS_FIX_TYPE_3D = 3  # GPS_RAW_INT fix_type from which a fix counts (3D, DGPS, RTK float and fixed are 3-6)

# Severities (MAV_SEVERITY)
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6

# Parameters
GCS_SYSID_PARAMS = ("SYSID_MYGCS", "MAV_GCS_SYSID")
"""The one sysid whose RC overrides ArduPilot obeys, by its name before 4.7 and since (ArduPilot's
"Parameter Name Changes" page, 4.6 → 4.7: SYSID_MYGCS → MAV_GCS_SYSID). The companion and preflight ask
for both and file the answer under the first."""

UINT16_MAX = 65535
RC_LEAVE = UINT16_MAX  # ch1-8: leave unchanged
RC_RELEASE = 0  # ch1-8: hand back to the radio
STATUSTEXT_MAX_CHARS = 50


def canonical_param(name: str) -> str:
    """A parameter's name as the companion files it: MAV_GCS_SYSID (ArduPilot ≥ 4.7) as SYSID_MYGCS."""
    return GCS_SYSID_PARAMS[0] if name in GCS_SYSID_PARAMS else name


def mode_name(custom_mode: int) -> str:
    return ROVER_MODES.get(int(custom_mode), f"mode {int(custom_mode)}")


class MessageBuilder:
    """Builds the messages the companion sends (an encoder without a file)."""

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None)

    def heartbeat(self, active: bool) -> mavlink2.MAVLink_message:
        return self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                         MAV_STATE_ACTIVE if active else MAV_STATE_STANDBY)

    def rc_override(self, target_system: int, target_component: int, ch1_us: int = RC_LEAVE,
                    ch3_us: int = RC_LEAVE) -> mavlink2.MAVLink_message:
        """Steering on ch1 and throttle on ch3; ch2, ch4-8 left (65535), ch9-18 left (0)."""
        return self.mav.rc_channels_override_encode(target_system, target_component, int(ch1_us), RC_LEAVE,
                                                    int(ch3_us), RC_LEAVE, RC_LEAVE, RC_LEAVE, RC_LEAVE, RC_LEAVE)

    def rc_release(self, target_system: int, target_component: int) -> mavlink2.MAVLink_message:
        """0 on ch1 and ch3, the channels the companion drives: they go back to the radio. Every other
        channel is left (65535 on ch2, ch4-8, 0 on ch9-18), so an override of another sender and the mode
        switch on ch8 stay as they are (MAVLINK-ROVER.md §7)."""
        return self.rc_override(target_system, target_component, RC_RELEASE, RC_RELEASE)

    def statustext(self, severity: int, text: str) -> mavlink2.MAVLink_message:
        return self.mav.statustext_encode(severity, text[:STATUSTEXT_MAX_CHARS].encode())

    def named_value_float(self, time_boot_ms: int, name: str, value: float) -> mavlink2.MAVLink_message:
        return self.mav.named_value_float_encode(int(time_boot_ms) & 0xFFFFFFFF, name[:10].encode(), float(value))

    def command_long(self, target_system: int, target_component: int, command: int,
                     *params: float) -> mavlink2.MAVLink_message:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self.mav.command_long_encode(target_system, target_component, command, 0, *p)

    def set_mode(self, target_system: int, target_component: int, custom_mode: int) -> mavlink2.MAVLink_message:
        return self.command_long(target_system, target_component, MAV_CMD_DO_SET_MODE,
                                 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def arm(self, target_system: int, target_component: int) -> mavlink2.MAVLink_message:
        return self.command_long(target_system, target_component, MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def set_message_interval(self, target_system: int, target_component: int, msg_id: int,
                             interval_s: float) -> mavlink2.MAVLink_message:
        return self.command_long(target_system, target_component, MAV_CMD_SET_MESSAGE_INTERVAL, msg_id,
                                 interval_s * 1e6)

    def request_message(self, target_system: int, target_component: int, msg_id: int) -> mavlink2.MAVLink_message:
        return self.command_long(target_system, target_component, MAV_CMD_REQUEST_MESSAGE, msg_id)

    def param_request_read(self, target_system: int, target_component: int, name: str) -> mavlink2.MAVLink_message:
        return self.mav.param_request_read_encode(target_system, target_component, name.encode(), -1)

    def mission_request_list(self, target_system: int, target_component: int) -> mavlink2.MAVLink_message:
        return self.mav.mission_request_list_encode(target_system, target_component, 0)

    def mission_request_int(self, target_system: int, target_component: int, seq: int) -> mavlink2.MAVLink_message:
        return self.mav.mission_request_int_encode(target_system, target_component, seq, 0)

    def mission_ack(self, target_system: int, target_component: int, result: int = 0) -> mavlink2.MAVLink_message:
        return self.mav.mission_ack_encode(target_system, target_component, result, 0)
