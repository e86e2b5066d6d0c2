"""Telemetry scheduling per link, in simulation time.

Stream groups as Rover/GCS_Mavlink.cpp lays them out (REQUEST_DATA_STREAM ids), 1 Hz each by default.
Each endpoint is MAVLink channel n, in the order given (SERIALn in ArduPilot SITL), and a link starts at
the group rates of the SRn_ parameters (Hz, 0 = off). REQUEST_DATA_STREAM sets a whole group (id 0 =
every group; start_stop 0 = off, 1 = on, anything else ignored) and, as Rover persists stream rates, its
SRn_ parameter too. MAV_CMD_SET_MESSAGE_INTERVAL sets one message (µs; 0 = back to its group's rate,
−1 = stop). OBSTACLE_DISTANCE
is not the autopilot's (ArduPilot only receives it): the laser fan's own component sends each scan
(``links.LIDAR_COMPID``, rate ``SIM_LASER_HZ``), and SET_MESSAGE_INTERVAL for it is refused as ArduPilot
refuses a message it has no id for. HEARTBEAT is not scheduled here (always 1 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# message ids
SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 1, 2, 24, 30, 32, 33
SERVO_OUTPUT_RAW, MISSION_CURRENT, NAV_CONTROLLER_OUTPUT, RC_CHANNELS, VFR_HUD = 36, 42, 62, 65, 74
DISTANCE_SENSOR, BATTERY_STATUS, EKF_STATUS_REPORT = 132, 147, 193

# MAV_DATA_STREAM ids
RAW_SENSORS, EXTENDED_STATUS, RC_CHANNELS_STREAM, RAW_CONTROLLER = 1, 2, 3, 4
POSITION, EXTRA1, EXTRA2, EXTRA3 = 6, 10, 11, 12
GROUPS: dict[int, tuple[int, ...]] = {
    EXTENDED_STATUS: (SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT, NAV_CONTROLLER_OUTPUT),
    POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    RC_CHANNELS_STREAM: (SERVO_OUTPUT_RAW, RC_CHANNELS),
    EXTRA1: (ATTITUDE,),
    EXTRA2: (VFR_HUD,),
    EXTRA3: (DISTANCE_SENSOR, SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT),
}
GROUP_DEFAULT_HZ = 1.0
MAX_RATE_HZ = 50.0

# stream id → suffix of its SRn_ parameter (GCS_MAVLINK_Parameters, streamRates[0..7]); RAW_SENSORS and
# RAW_CONTROLLER carry no message here but keep their rate as ArduPilot does
SR_SUFFIX: dict[int, str] = {RAW_SENSORS: "RAW_SENS", EXTENDED_STATUS: "EXT_STAT", RC_CHANNELS_STREAM: "RC_CHAN",
                             RAW_CONTROLLER: "RAW_CTRL", POSITION: "POSITION", EXTRA1: "EXTRA1", EXTRA2: "EXTRA2",
                             EXTRA3: "EXTRA3"}
SR_CHANNELS = 7  # SR0_ … SR6_, as Rover/Parameters.cpp declares them


def rate_param(channel: int, stream_id: int) -> str:
    """Name of the parameter holding ``stream_id``'s rate on MAVLink channel ``channel``: SR0_POSITION."""
    return f"SR{channel}_{SR_SUFFIX[stream_id]}"


def data_stream_ids(stream_id: int) -> list[int]:
    """Stream ids a REQUEST_DATA_STREAM of ``stream_id`` sets: every one for 0, none for an unknown id."""
    return list(SR_SUFFIX) if stream_id == 0 else [stream_id] if stream_id in SR_SUFFIX else []


def request_rate_hz(rate_hz: float, start_stop: int) -> float | None:
    """GCS_MAVLINK::handle_request_data_stream: start_stop 1 → the rate, 0 → off (0 Hz), else ignored."""
    return {0: 0.0, 1: min(float(rate_hz), MAX_RATE_HZ)}.get(int(start_stop))


def _interval_s(rate_hz: float) -> float | None:
    return 1.0 / min(rate_hz, MAX_RATE_HZ) if rate_hz > 0 else None


@dataclass
class StreamSchedule:
    """Intervals and next due times (simulation seconds) of one link's streamed messages."""

    group_hz: dict[int, float] = field(default_factory=dict)  # stream id → Hz (0 = off); unnamed: default
    intervals: dict[int, float | None] = field(init=False)
    next_due: dict[int, float] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.group_hz = {g: float(self.group_hz.get(g, GROUP_DEFAULT_HZ)) for g in SR_SUFFIX}
        self.intervals = {m: _interval_s(self.group_hz[g]) for g, msgs in GROUPS.items() for m in msgs}

    def supported(self, msgid: int) -> bool:
        return msgid in self.intervals

    def request_data_stream(self, stream_id: int, rate_hz: float, now_s: float) -> list[int]:
        """Set the groups of a REQUEST_DATA_STREAM to ``rate_hz`` (0 = off, see ``request_rate_hz``);
        returns the message ids changed (empty for an unknown group or one without messages here)."""
        changed = []
        for g in data_stream_ids(stream_id):
            self.group_hz[g] = float(rate_hz)
            for m in GROUPS.get(g, ()):
                self._set(m, _interval_s(rate_hz), now_s)
                changed.append(m)
        return changed

    def set_interval(self, msgid: int, interval_us: float, now_s: float) -> bool:
        """Apply MAV_CMD_SET_MESSAGE_INTERVAL; False if ``msgid`` is not a streamed message."""
        if msgid not in self.intervals:
            return False
        if interval_us == 0:  # back to its group's rate (get_default_interval_for_ap_message)
            group = next(g for g, msgs in GROUPS.items() if msgid in msgs)
            self._set(msgid, _interval_s(self.group_hz[group]), now_s)
        elif interval_us == -1:
            self._set(msgid, None, now_s)
        else:  # GCS_MAVLINK::set_message_interval: under 1 ms (other negatives too) is 1 ms, at most 60 s
            self._set(msgid, max(min(max(interval_us, 1000.0), 60e6) * 1e-6, 1.0 / MAX_RATE_HZ), now_s)
        return True

    def interval_us(self, msgid: int) -> int:
        """For MESSAGE_INTERVAL: µs, −1 when stopped, 0 when not available."""
        if msgid not in self.intervals:
            return 0
        interval = self.intervals[msgid]
        return -1 if interval is None else int(round(interval * 1e6))

    def _set(self, msgid: int, interval_s: float | None, now_s: float) -> None:
        self.intervals[msgid] = interval_s
        if interval_s is None:
            self.next_due.pop(msgid, None)
        else:
            due = self.next_due.get(msgid)
            # the first message of a changed stream goes out at once, later ones on the new period
            self.next_due[msgid] = now_s if due is None else min(due, now_s + interval_s)

    def due(self, now_s: float) -> list[int]:
        """Message ids to send at ``now_s``; advances their due times by one interval each.

        A stream that fell behind by more than one interval (a stalled loop) restarts from ``now_s``
        instead of sending a burst.
        """
        out = []
        for msgid, interval in self.intervals.items():
            if interval is None:
                continue
            due = self.next_due.get(msgid)
            if due is None:
                self.next_due[msgid] = now_s
                due = now_s
            if now_s + 1e-9 >= due:
                out.append(msgid)
                nxt = due + interval
                self.next_due[msgid] = nxt if nxt > now_s else now_s + interval
        return out

    def next_time(self) -> float | None:
        """Earliest due time of any running stream (s), None if all are off."""
        return min(self.next_due.values()) if self.next_due else None
