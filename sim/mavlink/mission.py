"""Mission storage and the MAVLink mission protocol (upload, download, clear), per mission type.

Behaviour follows ArduPilot's GCS_MAVLink/MissionItemProtocol.cpp:
- item 0 of a mission is home; downloads serve the current home there;
- upload: MISSION_COUNT → the vehicle requests each item with MISSION_REQUEST_INT (MISSION_ITEM and
  MISSION_ITEM_INT are both accepted) → MISSION_ACK ACCEPTED; an item is re-requested after 1 s
  without progress and the transfer is cancelled (OPERATION_CANCELLED) after 8 s; an item out of order is
  answered with INVALID_SEQUENCE and the expected one requested again; a second client's MISSION_COUNT
  or item during a transfer is DENIED, and an item while no transfer runs is an ERROR;
- MISSION_CLEAR_ALL is refused (MAV_MISSION_ERROR) during an upload and while the mission runs (AUTO
  until the mission completes), as AP_Mission::clear() refuses;
- the stored mission changes only when an upload completes, so an aborted upload (timeout, error,
  client gone) keeps the previous mission;
- download: MISSION_REQUEST_LIST → MISSION_COUNT, then MISSION_REQUEST_INT / MISSION_REQUEST → item.
Fence and rally lists are stored and served the same way (they have no effect on navigation).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

MISSION, FENCE, RALLY = 0, 1, 2
MISSION_TYPES = (MISSION, FENCE, RALLY)
RETRY_S = 1.0
TIMEOUT_S = 8.0
MAX_ITEMS = 700  # ArduPilot SITL's storage holds about this many items
LEGACY_WARNINGS = {"MISSION_ITEM": "got MISSION_ITEM; GCS should send MISSION_ITEM_INT",
                   "MISSION_REQUEST": "got MISSION_REQUEST; use MISSION_REQUEST_INT!"}
"""STATUSTEXT (severity WARNING) of ArduPilot's MissionItemProtocol for a GCS using the float messages."""

# Navigation commands whose x/y are a position (MAV_CMD)
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED = 16, 17, 20, 178
NAV_COMMANDS_WITH_POSITION = frozenset({16, 17, 18, 19, 21, 31, 82})
"""NAV_WAYPOINT, LOITER_UNLIM/TURNS/TIME, LAND, LOITER_TO_ALT, SPLINE_WAYPOINT: the commands the simulator
sails to whose x/y is a latitude/longitude (AP_Mission::stored_in_location)."""
GLOBAL_FRAMES = (0, 2, 3, 5, 6, 10, 11)
"""GLOBAL, MISSION (taken as GLOBAL, as AP_Mission::mavlink_int_to_mission_cmd does), GLOBAL_RELATIVE_ALT,
the *_INT forms and TERRAIN_ALT(_INT)."""


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x, y: lat, lon in 1e-7 degrees)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg) -> "MissionItem":
        """From a MISSION_ITEM_INT or a (float, degrees) MISSION_ITEM."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = _deg_to_e7(msg.x), _deg_to_e7(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                   float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y,
                   float(msg.z), int(getattr(msg, "mission_type", 0)))

    @property
    def is_position(self) -> bool:
        """A navigation command that carries a latitude/longitude (others, NAV_DELAY say, take any frame)."""
        return self.command in NAV_COMMANDS_WITH_POSITION

    def to_int_msg(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
            self.mission_type)

    def to_float_msg(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x * 1e-7, self.y * 1e-7,
            self.z, self.mission_type)


NAN_PARAMS_OK = {16: (4,), 21: (4,), 22: (4,), 84: (4,), 85: (3, 4)}
"""Params (1-based) that may be NaN, by command: NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, NAV_VTOL_TAKEOFF, NAV_VTOL_LAND."""
INVALID_PARAM = {1: mavlink.MAV_MISSION_INVALID_PARAM1, 2: mavlink.MAV_MISSION_INVALID_PARAM2,
                 3: mavlink.MAV_MISSION_INVALID_PARAM3, 4: mavlink.MAV_MISSION_INVALID_PARAM4}


def _deg_to_e7(value: float) -> int:
    if not math.isfinite(value):
        return 2 ** 31 - 1  # rejected by the validation below
    return int(round(max(min(value, 1.0e3), -1.0e3) * 1e7))


def validate_item(item: MissionItem, guided: bool = False) -> int:
    """MAV_MISSION_RESULT for one uploaded item, or for a ``guided`` goto (current = 2, any seq) whose x/y
    is always the target (0 = accepted)."""
    # MissionItemProtocol_Waypoints::sanity_check_params: no infinities, and NaN only where a command
    # allows it (an unset yaw, param4, of a waypoint, a landing or a take-off)
    nan_ok = NAN_PARAMS_OK.get(item.command, ())
    for i, value in enumerate((item.param1, item.param2, item.param3, item.param4), start=1):
        if math.isinf(value) or (math.isnan(value) and i not in nan_ok):
            return INVALID_PARAM[i]
    if not math.isfinite(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    if guided or (item.mission_type == MISSION and item.seq > 0 and item.is_position):
        # AP_Mission::mavlink_int_to_mission_cmd: latitude, longitude, then the frame
        if not -900_000_000 <= item.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    return mavlink.MAV_MISSION_ACCEPTED


class MissionStore:
    """The stored lists, one per mission type; ``version`` grows on every change of the mission;
    ``running()`` is AP_Mission's MISSION_RUNNING (the vehicle installs it)."""

    def __init__(self) -> None:
        self.lists: dict[int, list[MissionItem]] = {t: [] for t in MISSION_TYPES}
        self.version = 0
        self.running: Callable[[], bool] = lambda: False

    @property
    def mission(self) -> list[MissionItem]:
        return self.lists[MISSION]

    def replace(self, mission_type: int, items: list[MissionItem]) -> None:
        self.lists[mission_type] = [replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)]
        if mission_type == MISSION:
            self.version += 1

    def clear(self, mission_type: int) -> None:
        self.replace(mission_type, [])

    def count(self, mission_type: int) -> int:
        return len(self.lists[mission_type])

    def has_navigation(self) -> bool:
        """True if the mission holds an item besides home (AUTO needs one)."""
        return len(self.mission) > 1


@dataclass
class _Upload:
    """A transfer into the vehicle: items ``start`` … ``count`` − 1 (a whole list has start 0; a partial
    write, MISSION_WRITE_PARTIAL_LIST, replaces that range of the stored list)."""

    link: object
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list
    next_seq: int
    last_progress_s: float
    last_request_s: float
    start: int = 0
    partial: bool = False


class MissionProtocol:
    """Runs the transfers. ``send(link, msg)`` transmits; ``home_item()`` gives the current home item;
    ``on_mission_changed()`` is called after the mission (type 0) was replaced or cleared; ``warn(text)``
    sends a STATUSTEXT warning (the first legacy MISSION_ITEM or MISSION_REQUEST of each mission type)."""

    def __init__(self, store: MissionStore, send: Callable, home_item: Callable[[], MissionItem],
                 on_mission_changed: Callable[[], None], warn: Callable[[str], None] = lambda text: None) -> None:
        self.store = store
        self.send = send
        self.home_item = home_item
        self.on_mission_changed = on_mission_changed
        self.warn = warn
        self.uploads: dict[int, _Upload] = {}  # by mission type
        self._legacy_warned: set[tuple[str, int]] = set()  # (message, mission type) already warned about

    # ------------------------------------------------------------------------------------- helpers
    def _ack(self, link, sysid: int, compid: int, mission_type: int, result: int) -> None:
        self.send(link, mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _text(self, link, severity: int, text: str) -> None:
        """A STATUSTEXT to one link (ArduPilot's ``GCS_MAVLINK::send_text`` on the uploader's channel)."""
        self.send(link, mavlink.MAVLink_statustext_message(severity, text.encode()))

    def _request(self, up: _Upload, now_s: float) -> None:
        self.send(up.link, mavlink.MAVLink_mission_request_int_message(up.sysid, up.compid, up.next_seq,
                                                                         up.mission_type))
        up.last_request_s = now_s

    def _warn_legacy(self, kind: str, mission_type: int) -> None:
        """MissionItemProtocol: one warning per mission type for each float-coordinate message a GCS uses."""
        if (kind, mission_type) in self._legacy_warned:
            return
        self._legacy_warned.add((kind, mission_type))
        self.warn(LEGACY_WARNINGS[kind])

    def item(self, mission_type: int, seq: int) -> MissionItem:
        if mission_type == MISSION and seq == 0:
            return replace(self.home_item(), seq=0)
        return self.store.lists[mission_type][seq]

    # ------------------------------------------------------------------------------------- handlers
    def handle(self, link, msg, now_s: float) -> bool:
        """Handle a mission message addressed to us; returns False if ``msg`` is not a mission message."""
        kind = msg.get_type()
        mission_type = int(getattr(msg, "mission_type", 0))
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "MISSION_ACK":
            return True  # end of a download; nothing to do
        if kind not in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST",
                        "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST"):
            return False
        if mission_type not in MISSION_TYPES and not (kind == "MISSION_CLEAR_ALL" and mission_type == 255):
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return True
        if kind == "MISSION_COUNT":
            self._count(link, sysid, compid, mission_type, int(msg.count), now_s)
        elif kind == "MISSION_WRITE_PARTIAL_LIST":
            self._write_partial(link, sysid, compid, mission_type, int(msg.start_index), int(msg.end_index), now_s)
        elif kind in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            self._item(link, msg, sysid, compid, mission_type, now_s)
        elif kind == "MISSION_REQUEST_LIST":
            count = self.store.count(mission_type)
            if mission_type == MISSION:
                count = max(count, 1)  # home is always there
            self.send(link, mavlink.MAVLink_mission_count_message(sysid, compid, count, mission_type))
        elif kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            seq = int(msg.seq)
            count = max(self.store.count(mission_type), 1 if mission_type == MISSION else 0)
            if not 0 <= seq < count:
                self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
                return True
            item = self.item(mission_type, seq)
            if kind == "MISSION_REQUEST":
                self._warn_legacy(kind, mission_type)
            out = item.to_int_msg(sysid, compid) if kind == "MISSION_REQUEST_INT" else item.to_float_msg(sysid, compid)
            self.send(link, out)
        elif kind == "MISSION_CLEAR_ALL":
            types = MISSION_TYPES if mission_type == 255 else (mission_type,)
            # MissionItemProtocol::handle_mission_clear_all: ERROR while receiving or when AP_Mission::clear()
            # refuses, which it does while the mission runs
            busy = "an upload" if any(t in self.uploads for t in types) else \
                "the mission" if MISSION in types and self.store.running() else None
            if busy is not None:
                log.info("mission clear (type %s) from %d/%d refused: %s is running", mission_type, sysid, compid,
                         busy)
                self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ERROR)
                return True
            for t in types:
                self.store.clear(t)
            log.info("mission cleared (type %s) by %d/%d", mission_type, sysid, compid)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            if MISSION in types:
                self.on_mission_changed()
        return True

    def _busy(self, link, sysid: int, compid: int, mission_type: int) -> bool:
        """True (and DENIED sent) while another sender's upload of this type runs."""
        busy = self.uploads.get(mission_type)
        if busy is not None and (busy.link is not link or busy.sysid != sysid or busy.compid != compid):
            log.info("mission upload from %d/%d denied: an upload from %d/%d is in progress",
                     sysid, compid, busy.sysid, busy.compid)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_DENIED)
            return True
        return False

    def _stored(self, mission_type: int) -> list[MissionItem]:
        """The list as a download gives it: the mission always starts with home."""
        items = list(self.store.lists[mission_type])
        if mission_type == MISSION:
            items[:1] = [replace(self.home_item(), seq=0)]
        return items

    def _write_partial(self, link, sysid: int, compid: int, mission_type: int, start: int, end: int,
                       now_s: float) -> None:
        """MissionItemProtocol::handle_mission_write_partial_list: items start … end (inclusive) are sent
        again and replace those stored (end may be the list's length: one item appended); ERROR for a
        range outside the list, DENIED during any upload of that type."""
        if mission_type in self.uploads:
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_DENIED)
            return
        count = len(self._stored(mission_type))
        if not 0 <= start <= end <= count:
            log.info("partial mission write %d..%d from %d/%d rejected: the list has %d items", start, end, sysid,
                     compid, count)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ERROR)
            return
        up = _Upload(link, sysid, compid, mission_type, end + 1, [None] * (end + 1 - start), start, now_s, now_s,
                     start=start, partial=True)
        self.uploads[mission_type] = up
        log.info("partial mission write (type %d) of items %d..%d from %d/%d started", mission_type, start, end,
                 sysid, compid)
        self._request(up, now_s)

    def _count(self, link, sysid: int, compid: int, mission_type: int, count: int, now_s: float) -> None:
        if self._busy(link, sysid, compid, mission_type):
            return
        if count > MAX_ITEMS:
            self.uploads.pop(mission_type, None)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_NO_SPACE)
            return
        if count == 0:
            self.uploads.pop(mission_type, None)
            self.store.clear(mission_type)
            log.info("mission (type %d) cleared by an empty upload from %d/%d", mission_type, sysid, compid)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            if mission_type == MISSION:
                self.on_mission_changed()
            return
        up = _Upload(link, sysid, compid, mission_type, count, [None] * count, 0, now_s, now_s)
        self.uploads[mission_type] = up
        log.info("mission upload (type %d) of %d items from %d/%d started", mission_type, count, sysid, compid)
        self._request(up, now_s)

    def _item(self, link, msg, sysid: int, compid: int, mission_type: int, now_s: float) -> None:
        if msg.get_type() == "MISSION_ITEM":
            self._warn_legacy("MISSION_ITEM", mission_type)
        up = self.uploads.get(mission_type)
        if up is None:
            # GCS_MAVLINK::handle_mission_item: an item while no transfer of its type runs is an ERROR
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ERROR)
            return
        if up.link is not link or up.sysid != sysid or up.compid != compid:
            # MissionItemProtocol::handle_mission_item: an item from anyone but the uploader is DENIED
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_DENIED)
            return
        item = MissionItem.from_msg(msg)
        if item.seq != up.next_seq:
            if item.seq < up.next_seq:
                return  # a duplicate of an item we already hold (our request crossed its resend)
            self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            self._request(up, now_s)
            return
        result = validate_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            del self.uploads[mission_type]
            log.info("mission upload from %d/%d rejected at item %d (MAV_MISSION_RESULT %d); previous "
                     "mission kept", sysid, compid, item.seq, result)
            self._ack(link, sysid, compid, mission_type, result)
            return
        up.items[item.seq - up.start] = item
        up.next_seq += 1
        up.last_progress_s = now_s
        if up.next_seq < up.count:
            self._request(up, now_s)
            return
        del self.uploads[mission_type]
        if up.partial:
            stored = self._stored(mission_type)
            self.store.replace(mission_type, stored[:up.start] + up.items + stored[up.count:])
        else:
            self.store.replace(mission_type, up.items)
        log.info("mission upload (type %d) of %d items from %d/%d accepted", mission_type, up.count, sysid, compid)
        self._ack(link, sysid, compid, mission_type, mavlink.MAV_MISSION_ACCEPTED)
        if mission_type == MISSION:
            self._text(link, mavlink.MAV_SEVERITY_INFO, "Flight plan received")  # MissionItemProtocol_Waypoints::complete
            self.on_mission_changed()

    # --------------------------------------------------------------------------------- housekeeping
    def tick(self, now_s: float) -> None:
        """Re-request stalled items and cancel transfers without progress (wall-clock seconds)."""
        for mission_type, up in list(self.uploads.items()):
            if now_s - up.last_progress_s > TIMEOUT_S:
                del self.uploads[mission_type]
                log.warning("mission upload from %d/%d timed out at item %d of %d; previous mission kept",
                            up.sysid, up.compid, up.next_seq, up.count)
                self._ack(up.link, up.sysid, up.compid, mission_type, mavlink.MAV_MISSION_OPERATION_CANCELLED)
                if mission_type == MISSION:
                    self._text(up.link, mavlink.MAV_SEVERITY_WARNING, "Mission upload timeout")
            elif now_s - up.last_request_s >= RETRY_S:
                self._request(up, now_s)

    def link_closed(self, link) -> None:
        """Abort transfers whose client went away."""
        for mission_type, up in list(self.uploads.items()):
            if up.link is link:
                del self.uploads[mission_type]
                log.warning("mission upload from %d/%d aborted at item %d of %d: client disconnected; previous "
                            "mission kept", up.sysid, up.compid, up.next_seq, up.count)


def read_waypoints(path) -> list[MissionItem]:
    """A QGC WPL 110 file (QGroundControl / MAVProxy ``wp save``) → mission items, home first."""
    from pathlib import Path

    lines = [l.strip() for l in Path(path).read_text().splitlines() if l.strip()]
    if not lines or not lines[0].startswith("QGC WPL"):
        raise ValueError(f"{path}: not a QGC WPL waypoint file (first line must be 'QGC WPL 110')")
    items = []
    for lineno, line in enumerate(lines[1:], 2):
        f = line.split()
        if len(f) < 12:
            raise ValueError(f"{path}:{lineno}: expected 12 fields, got {len(f)}")
        try:
            items.append(MissionItem(int(f[0]), int(f[2]), int(f[3]), int(f[1]), int(float(f[11])),
                                     float(f[4]), float(f[5]), float(f[6]), float(f[7]),
                                     _deg_to_e7(float(f[8])), _deg_to_e7(float(f[9])), float(f[10])))
        except ValueError as exc:
            raise ValueError(f"{path}:{lineno}: {exc}") from None
    return items


def write_waypoints(path, items: list[MissionItem]) -> None:
    """Mission items → a QGC WPL 110 file."""
    from pathlib import Path

    rows = ["QGC WPL 110"]
    for it in items:
        rows.append("\t".join(str(v) for v in (it.seq, it.current, it.frame, it.command, it.param1, it.param2,
                                               it.param3, it.param4, f"{it.x * 1e-7:.7f}", f"{it.y * 1e-7:.7f}",
                                               it.z, it.autocontinue)))
    Path(path).write_text("\n".join(rows) + "\n")
