"""COMMAND_LONG / COMMAND_INT (and legacy SET_MODE): execution and COMMAND_ACK.

Every command gets one COMMAND_ACK addressed to its sender (target_system/component = the sender's
ids). A retry (the same command and parameters from the same sender with confirmation > 0 within
``DUPLICATE_WINDOW_S``) is answered with the first answer and not executed again, except a request for a
message (``REQUESTS``), which sends the message again; a repeat with
confirmation 0 runs again, and as the commands are idempotent (arming an armed boat, entering the
current mode) it gets the same answer, as in ArduPilot. Unknown commands are UNSUPPORTED; non-finite or absurd parameters
are DENIED/FAILED; nothing here raises into the main loop.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.mavlink import vehicle as vh

log = logging.getLogger(__name__)

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_ARM, FORCE_DISARM = 2989, 21196
DUPLICATE_WINDOW_S = 1.5

CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_HOME = 179
CMD_DO_FLIGHTTERMINATION = 185
CMD_DO_REPOSITION = 192
CMD_DO_SET_MISSION_CURRENT = 224
CMD_MISSION_START = 300
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_DO_SEND_BANNER = 42428
REQUESTS = frozenset({CMD_GET_HOME_POSITION, CMD_GET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE,
                      CMD_REQUEST_AUTOPILOT_CAPABILITIES})
"""Commands that ask for a message: a retry runs again, since the retry most likely means the message was lost."""
SET_MODE_MSG = 11


@dataclass(frozen=True)
class Command:
    """A command with COMMAND_LONG semantics; ``lat``/``lon`` (deg) from param5/6 or COMMAND_INT x/y."""

    command: int
    params: tuple[float, ...]  # param1 … param7
    confirmation: int
    sysid: int
    compid: int
    is_int: bool = False
    frame: int = 0

    @classmethod
    def from_msg(cls, msg) -> "Command":
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
            return cls(int(msg.command), tuple(float(p) for p in params), 0, msg.get_srcSystem(),
                       msg.get_srcComponent(), True, int(msg.frame))
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return cls(int(msg.command), tuple(float(p) for p in params), int(msg.confirmation), msg.get_srcSystem(),
                   msg.get_srcComponent())

    def p(self, i: int) -> float:
        return self.params[i - 1]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class CommandHandler:
    """Runs commands against the autopilot core (vehicle, plant, telemetry, links)."""

    def __init__(self, core) -> None:
        self.core = core
        self.recent: dict[tuple, tuple[float, int]] = {}
        self.table = {
            CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            CMD_DO_SET_MODE: self.do_set_mode,
            CMD_NAV_RETURN_TO_LAUNCH: lambda link, c: self._mode(vh.RTL, c),
            CMD_MISSION_START: self.mission_start,
            CMD_DO_CHANGE_SPEED: self.change_speed,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.capabilities,
            CMD_REQUEST_MESSAGE: self.request_message,
            CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            CMD_GET_HOME_POSITION: self.get_home,
            CMD_DO_SET_HOME: self.set_home,
            CMD_DO_REPOSITION: self.reposition,
            CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            CMD_DO_SEND_BANNER: self.banner,
            CMD_DO_FLIGHTTERMINATION: self.terminate,
        }

    # ------------------------------------------------------------------------------------ entry
    def handle(self, link, msg) -> None:
        try:
            cmd = Command.from_msg(msg)
        except Exception:  # pragma: no cover - pymavlink gives numbers
            log.warning("%s: undecodable command %s ignored", link, msg)
            return
        self.run(link, cmd)

    def handle_set_mode(self, link, msg) -> None:
        """Legacy SET_MODE (11): acked with command = 11."""
        cmd = Command(SET_MODE_MSG, (float(msg.base_mode), float(msg.custom_mode), 0, 0, 0, 0, 0), 0,
                      msg.get_srcSystem(), msg.get_srcComponent())
        self.run(link, cmd, lambda l, c: self.do_set_mode(l, c))

    def run(self, link, cmd: Command, fn=None) -> None:
        now = time.monotonic()
        self.recent = {k: v for k, v in self.recent.items() if now - v[0] < DUPLICATE_WINDOW_S}
        key = (link.id, cmd.sysid, cmd.compid, cmd.command, cmd.params)
        if key in self.recent and cmd.confirmation > 0 and cmd.command not in REQUESTS:
            result = self.recent[key][1]
            log.debug("%s: duplicate of command %d answered again with %d", link, cmd.command, result)
            self.ack(link, cmd, result)
            return
        fn = fn or self.table.get(cmd.command)
        if fn is None:
            result = UNSUPPORTED
            log.info("%s: command %d from %d/%d not supported", link, cmd.command, cmd.sysid, cmd.compid)
        else:
            try:
                result = fn(link, cmd)
            except Exception:
                log.exception("%s: command %d failed with an exception", link, cmd.command)
                result = FAILED
        self.recent[key] = (now, result)
        self.ack(link, cmd, result)
        self.core.after_command(link, cmd, result)

    def ack(self, link, cmd: Command, result: int) -> None:
        link.send(mavlink.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.sysid, cmd.compid))

    # -------------------------------------------------------------------------------- commands
    def arm_disarm(self, link, c: Command) -> int:
        if not _finite(c.p(1), c.p(2)):
            return DENIED
        v = self.core.vehicle
        if c.p(1) == 1.0:
            ok = v.arm(force=round(c.p(2)) == FORCE_ARM, gps_ok=self.core.gps_ok)
        elif c.p(1) == 0.0:
            ok = v.disarm(force=round(c.p(2)) == FORCE_DISARM)
        else:
            return UNSUPPORTED
        self.core.process_events()
        return ACCEPTED if ok else FAILED

    def do_set_mode(self, link, c: Command) -> int:
        if not _finite(c.p(1), c.p(2)) or abs(c.p(1)) > 255 or abs(c.p(2)) > 1e6:
            return FAILED
        if not int(c.p(1)) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED  # GCS_MAVLINK::_set_mode_common: only custom modes are accepted
        return self._mode(int(c.p(2)), c)

    def _mode(self, mode: int, c: Command) -> int:
        ok = self.core.vehicle.set_mode(mode, f"command {c.command} from {c.sysid}/{c.compid}")
        self.core.process_events()
        return ACCEPTED if ok else FAILED

    def mission_start(self, link, c: Command) -> int:
        """AUTO. First and last items (param1, param2) are not supported: DENIED unless both are 0 (NaN too),
        as Rover's handle_command_int_packet."""
        if c.p(1) != 0 or c.p(2) != 0:
            return DENIED
        return self._mode(vh.AUTO, c)

    def change_speed(self, link, c: Command) -> int:
        """As GCS_MAVLINK_Rover::handle_command_int_packet (Rover/GCS_MAVLink_Rover.cpp): speed types 2-4
        (climb, descent) are DENIED; FAILED where the mode takes no speed or below 0.05 m/s, so −1 ("no
        change") and −2 ("default") too: Rover has neither. Any faster speed is taken, as by
        AR_WPNav::set_speed_max. The speed holds until the next mode change."""
        speed_type, speed = c.p(1), c.p(2)
        if not _finite(speed_type, speed) or int(speed_type) in (2, 3, 4):
            return DENIED
        if not self.core.vehicle.set_desired_speed(speed):
            return FAILED
        log.info("speed set to %.1f m/s by %d/%d", speed, c.sysid, c.compid)
        return ACCEPTED

    def capabilities(self, link, c: Command) -> int:
        if c.p(1) != 1.0:  # GCS_MAVLINK::handle_command_request_autopilot_capabilities
            return FAILED
        self.core.send_deferred(link, 148)
        return ACCEPTED

    def request_message(self, link, c: Command) -> int:
        if not _finite(c.p(1)) or not 0 <= c.p(1) < 2 ** 24:
            return DENIED
        msgid = int(c.p(1))
        if msgid not in self.core.telemetry.builders:
            return FAILED  # GCS_MAVLINK::handle_command_request_message: no ap_message for the id
        if msgid == 242 and self.core.vehicle.home_ne is None:
            return FAILED
        self.core.send_deferred(link, msgid)
        return ACCEPTED

    def set_message_interval(self, link, c: Command) -> int:
        if not _finite(c.p(1), c.p(2)) or not 0 <= c.p(1) < 2 ** 24:
            return DENIED
        msgid, interval = int(c.p(1)), c.p(2)
        if not link.streams.set_interval(msgid, interval, self.core.clock_s):
            if msgid not in self.core.telemetry.builders:  # as GCS_MAVLINK::set_mavlink_message_id_interval
                self.core.statustext(6, f"No ap_message for mavlink id ({msgid})")
                return DENIED
            return FAILED
        log.info("%s: message %d interval set to %s", link, msgid,
                 "default" if interval == 0 else "off" if interval < 0 else f"{interval:.0f} us")
        return ACCEPTED

    def get_message_interval(self, link, c: Command) -> int:
        """As GCS_MAVLINK::handle_command_get_message_interval: a message this vehicle cannot send is
        answered with interval 0 and FAILED, one it sends but does not stream with −1 (disabled)."""
        if not _finite(c.p(1)) or not 0 <= c.p(1) < 2 ** 24:
            return DENIED
        msgid = int(c.p(1))
        streamed_us = link.streams.interval_us(msgid)  # 0: not one of the streams
        if msgid == 0:
            us = 1_000_000  # HEARTBEAT
        elif streamed_us != 0:
            us = streamed_us
        else:
            us = -1 if msgid in self.core.telemetry.builders else 0
        self.core.send_deferred(link, mavlink.MAVLink_message_interval_message(msgid, us))
        return FAILED if us == 0 else ACCEPTED

    def get_home(self, link, c: Command) -> int:
        if self.core.vehicle.home_ne is None:
            return FAILED
        self.core.send_deferred(link, 242)
        self.core.send_deferred(link, 49)  # GPS_GLOBAL_ORIGIN with it, as handle_command_get_home_position
        return ACCEPTED

    def set_home(self, link, c: Command) -> int:
        v = self.core.vehicle
        if c.p(1) == 1.0:
            if not self.core.gps_ok:
                return FAILED
            v.set_home(tuple(self.core.plant.position_ne_m))
        else:
            lat, lon = c.p(5), c.p(6)
            if not _finite(lat, lon) or not (-90 <= lat <= 90 and -180 <= lon <= 180) or (lat == 0 and lon == 0):
                return DENIED
            v.set_home(self.core.origin.to_ne(lat, lon))
        self.core.process_events()
        return ACCEPTED

    def reposition(self, link, c: Command) -> int:
        """As GCS_MAVLINK_Rover::handle_command_int_do_reposition: DENIED outside GUIDED without the
        change-mode flag (param2 bit 0) and for a bad or 0, 0 position; param1 > 0 sets the speed (m/s)."""
        lat, lon = c.p(5), c.p(6)
        v = self.core.vehicle
        change_mode = _finite(c.p(2)) and int(c.p(2)) & 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if v.mode != vh.GUIDED and not change_mode:
            return DENIED
        if not _finite(lat, lon) or not (-90 <= lat <= 90 and -180 <= lon <= 180) or (lat == 0 and lon == 0):
            return DENIED
        if v.mode != vh.GUIDED and not v.set_mode(vh.GUIDED, f"reposition from {c.sysid}/{c.compid}"):
            return FAILED
        if not v.set_guided_target(self.core.origin.to_ne(lat, lon)):
            return FAILED
        # the speed after the target: Rover sets it first, which a freshly entered GUIDED (its loiter
        # submode) accepts, where this simulator's GUIDED takes a speed only once it has a target
        if _finite(c.p(1)) and c.p(1) > 0 and not v.set_desired_speed(c.p(1)):
            return FAILED
        self.core.process_events()
        return ACCEPTED

    def set_mission_current(self, link, c: Command) -> int:
        if not _finite(c.p(1)) or not self.core.vehicle.set_mission_current(int(c.p(1))):
            return DENIED
        self.core.process_events()
        return ACCEPTED

    def banner(self, link, c: Command) -> int:
        for m in self.core.telemetry.banner():
            link.send(m)
        return ACCEPTED

    def terminate(self, link, c: Command) -> int:
        if c.p(1) > 0.5:
            self.core.vehicle.disarm(force=True)
            self.core.process_events()
        return ACCEPTED
