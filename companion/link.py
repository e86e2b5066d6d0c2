"""The companion's only hardware I/O: one pymavlink connection that reopens itself.

Connection strings pass through to ``pymavlink.mavutil.mavlink_connection`` unchanged
(``tcp:HOST:PORT``, ``udpin:0.0.0.0:PORT``, ``udpout:HOST:PORT``, ``/dev/ttyUSB0,921600``, …). Tests use
any object with the same three methods (``recv``, ``send``, ``close``) and a ``generation`` counter.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any, Protocol

log = logging.getLogger(__name__)

RECONNECT_BACKOFF_S = 0.5
"""Wall-clock pause between two attempts to (re)open the connection."""


class Link(Protocol):
    generation: int
    """Incremented every time the connection is (re)opened: the companion then redoes its link setup."""

    def recv(self, timeout_s: float) -> Any | None: ...

    def send(self, msg: Any) -> None: ...

    def close(self) -> None: ...


class LinkBroken(ConnectionError):
    """Raised inside pymavlink's receive path when the peer closed the connection."""


class MavlinkLink:
    """A pymavlink connection as sysid/compid of the companion, reopened after any failure."""

    def __init__(self, connection: str, source_system: int, source_component: int, baud: int = 921600,
                 silence_timeout_s: float = 5.0) -> None:
        self.connection = connection
        self.source_system = int(source_system)
        self.source_component = int(source_component)
        self.baud = baud
        self.silence_timeout_s = silence_timeout_s
        self.generation = 0
        self.conn = None
        self._next_attempt = 0.0
        self._last_rx = 0.0
        self._open()

    def _open(self) -> None:
        # MAVLink 2 from the first frame (RC override extensions, OBSTACLE_DISTANCE); pymavlink reads
        # the dialect choice from the environment when it builds a connection.
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        self._next_attempt = time.monotonic() + RECONNECT_BACKOFF_S
        try:
            conn = mavutil.mavlink_connection(self.connection, baud=self.baud, source_system=self.source_system,
                                              source_component=self.source_component, autoreconnect=False,
                                              retries=0)
        except (OSError, ValueError) as exc:
            log.warning("cannot open %s: %s (retrying)", self.connection, exc)
            self.conn = None
            return
        if hasattr(conn, "handle_eof"):  # TCP: make a closed peer visible instead of spinning
            conn.handle_eof = self._peer_closed
            conn.handle_disconnect = self._peer_closed
        self.conn = conn
        self.generation += 1
        self._last_rx = time.monotonic()
        log.info("link %s open (generation %d)", self.connection, self.generation)

    @staticmethod
    def _peer_closed() -> None:
        raise LinkBroken("peer closed the connection")

    def set_source(self, source_system: int, source_component: int | None = None) -> None:
        self.source_system = int(source_system)
        if source_component is not None:
            self.source_component = int(source_component)
        if self.conn is not None:
            self.conn.mav.srcSystem = self.source_system
            self.conn.mav.srcComponent = self.source_component

    def _drop(self, why: str) -> None:
        log.warning("link %s lost (%s); reconnecting", self.connection, why)
        try:
            if self.conn is not None:
                self.conn.close()
        except OSError:
            pass
        self.conn = None

    def recv(self, timeout_s: float) -> Any | None:
        """The next valid message, or None after ``timeout_s`` (wall clock)."""
        if self.conn is None:
            wait = self._next_attempt - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, max(timeout_s, 0.0)))
                return None
            self._open()
            if self.conn is None:
                return None
        try:
            msg = self.conn.recv_match(blocking=True, timeout=max(timeout_s, 0.0))
        except (LinkBroken, OSError) as exc:
            self._drop(str(exc))
            return None
        now = time.monotonic()
        if msg is None:
            if self.silence_timeout_s > 0 and now - self._last_rx > self.silence_timeout_s:
                self._drop(f"nothing received for {self.silence_timeout_s:.0f} s")
                self._last_rx = now
            return None
        if msg.get_type() == "BAD_DATA":
            return None
        self._last_rx = now
        return msg

    def send(self, msg: Any) -> None:
        if self.conn is None:
            return
        try:
            self.conn.mav.send(msg)
        except (LinkBroken, OSError) as exc:
            self._drop(str(exc))

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self.conn = None
