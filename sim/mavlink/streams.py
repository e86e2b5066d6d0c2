"""Telemetry scheduling per link, in simulation time.

Stream groups as Rover/GCS_Mavlink.cpp lays them out (REQUEST_DATA_STREAM ids), default 1 Hz each.
REQUEST_DATA_STREAM sets a whole group (id 0 = every group; start_stop 0 = off);
MAV_CMD_SET_MESSAGE_INTERVAL sets one message (µs; 0 = back to default, −1 = stop). OBSTACLE_DISTANCE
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
EXTENDED_STATUS, RC_CHANNELS_STREAM, POSITION, EXTRA1, EXTRA2, EXTRA3 = 2, 3, 6, 10, 11, 12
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


def default_intervals() -> dict[int, float | None]:
    """Message id → interval (s) or None (off), as a fresh link starts."""
    return {m: 1.0 / GROUP_DEFAULT_HZ for msgs in GROUPS.values() for m in msgs}


@dataclass
class StreamSchedule:
    """Intervals and next due times (simulation seconds) of one link's streamed messages."""

    intervals: dict[int, float | None] = field(default_factory=default_intervals)
    next_due: dict[int, float] = field(default_factory=dict)

    def supported(self, msgid: int) -> bool:
        return msgid in self.intervals

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool, now_s: float) -> list[int]:
        """Apply a REQUEST_DATA_STREAM; returns the message ids changed (empty for an unknown group)."""
        groups = list(GROUPS) if stream_id == 0 else [stream_id] if stream_id in GROUPS else []
        rate = min(float(rate_hz), MAX_RATE_HZ) if start else 0.0
        changed = []
        for g in groups:
            for m in GROUPS[g]:
                self._set(m, 1.0 / rate if rate > 0 else None, now_s)
                changed.append(m)
        return changed

    def set_interval(self, msgid: int, interval_us: float, now_s: float) -> bool:
        """Apply MAV_CMD_SET_MESSAGE_INTERVAL; False if ``msgid`` is not a streamed message."""
        if msgid not in self.intervals:
            return False
        if interval_us == 0:
            self._set(msgid, default_intervals()[msgid], now_s)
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
