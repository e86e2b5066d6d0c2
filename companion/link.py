"""The companion's only hardware I/O: one pymavlink connection that reopens itself.

Connection strings pass through to ``pymavlink.mavutil.mavlink_connection`` unchanged
(``tcp:HOST:PORT``, ``udpin:0.0.0.0:PORT``, ``udpout:HOST:PORT``, ``/dev/ttyUSB0,921600``, …). Tests use
any object with the same three methods (``recv``, ``send``, ``close``) and a ``generation`` counter.

Signing (``signing_key``, MAVLink 2 message signing, ``sim.mavlink.signing``): every frame sent is signed;
frames from the vehicle are checked against the key, and with ``require_signing`` unsigned or wrongly
signed ones are dropped (counted, and logged once per kind every 10 s) before the companion sees them.
Without ``require_signing`` they are taken as unsigned traffic (for a vehicle not yet keyed).
"""

from __future__ import annotations

import logging
import os
import re
import time
from typing import Any, Protocol

from companion import serial_port
from sim.mavlink.signing import Signing

log = logging.getLogger(__name__)

RECONNECT_BACKOFF_S = 0.5
"""Wall-clock pause between two attempts to (re)open the connection."""
OPEN_FAILURE_LOG_S = 30.0
"""After the first, a connection that keeps failing to open is logged at most this often (wall s)."""


NETWORK_PREFIXES = ("tcp:", "tcpin:", "udp:", "udpin:", "udpout:", "udpbcast:")
"""pymavlink's network connection forms; each takes HOST:PORT after the prefix."""
OTHER_PREFIXES = ("mcast:", "uds:", "unix:", "ws:", "wss:", "wsserver:")
"""pymavlink's other connection forms (multicast, Unix sockets, WebSockets), passed through unchecked."""
MAVSDK_SCHEMES = {"serial": "", "udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcp": "tcp",
                  "tcpin": "tcpin"}
"""MAVSDK connection URL schemes, which users bring from MAVSDK examples, and pymavlink's form of each
(serial: a bare device); MAVSDK's udp:// listens and its tcp:// connects."""
MAVSDK_PREFIXES = tuple(f"{scheme}://" for scheme in MAVSDK_SCHEMES)
_MAVSDK_DEFAULT_PORT = {"udpin": 14540, "udpout": 14540, "tcp": 5760, "tcpin": 5760}


def pymavlink_form(mavsdk_url: str) -> str:
    """The pymavlink string for a MAVSDK URL (one of ``MAVSDK_PREFIXES``), keeping its device, host and
    port: serial:///dev/ttyACM0:57600 → /dev/ttyACM0,57600; udpin://0.0.0.0:14550 → udpin:0.0.0.0:14550."""
    scheme, _, rest = mavsdk_url.partition("://")
    form = MAVSDK_SCHEMES[scheme]
    if not form:
        device, colon, baud = rest.rpartition(":")
        return f"{device},{baud}" if colon and device and baud.isdigit() else rest or "/dev/ttyUSB0,921600"
    host, colon, port = rest.rpartition(":")
    if not colon:
        host, port = rest, ""
    host = host or ("0.0.0.0" if form in ("udpin", "tcpin") else "HOST")
    return f"{form}:{host}:{port or _MAVSDK_DEFAULT_PORT[form]}"


STANDARD_BAUDS = (9600, 19200, 38400, 57600, 111100, 115200, 230400, 256000, 460800, 500000, 921600, 1500000,
                  2000000)
"""Rates ArduPilot's SERIALn_BAUD offers (its values 9, 19, 38, 57, 111, 115, 230, 256, 460, 500, 921, 1500, 2000)."""


def baud_problem(baud: int) -> str | None:
    """What is wrong with a serial baud rate, or None for one of ``STANDARD_BAUDS``."""
    if baud in STANDARD_BAUDS:
        return None
    shorthand = {int(str(b)[:-3]) if b != 111100 else 111: b for b in STANDARD_BAUDS}
    hint = f"; {baud} is ArduPilot's SERIALn_BAUD shorthand for {shorthand[baud]}" if baud in shorthand else ""
    return f"{baud} is not a rate the autopilot offers ({', '.join(map(str, STANDARD_BAUDS))}){hint}"


def _baud_suffix_problem(connection: str) -> str | None:
    """What is wrong with the baud rate after a serial device's comma (``/dev/ttyUSB0,921600``), if any."""
    device, comma, baud = connection.partition(",")
    if not comma:
        return None
    if not (baud.isascii() and baud.isdigit()):
        return f"the part after ',' must be the baud rate, e.g. {device},921600"
    return baud_problem(int(baud))


def connection_problem(connection: str) -> str | None:
    """What is wrong with a connection string, or None, by the rules of pymavlink's
    ``mavlink_connection``: a MAVSDK URL, a network form whose HOST:PORT is malformed (a string with a
    colon and no known prefix is UDP there too), or a serial device that is neither under /dev/ nor a
    Windows COM port nor an existing file (pymavlink would retry each of those for ever). A device under
    /dev/ is taken even when absent, since a USB adapter may be plugged in later."""
    if connection.startswith(MAVSDK_PREFIXES):
        return f"that is a MAVSDK URL; the companion uses pymavlink strings: \"{pymavlink_form(connection)}\""
    if connection.startswith(OTHER_PREFIXES):
        return None
    if connection.startswith("/dev/"):
        return _baud_suffix_problem(connection)
    prefix = next((p for p in NETWORK_PREFIXES if connection.startswith(p)), None)
    if prefix is not None or (":" in connection and not re.match(r"\\\\\.\\", connection)):
        host, _, port = connection[len(prefix or ""):].rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            return (f"expected {prefix or ''}HOST:PORT with a port from 1 to 65535 "
                    "(e.g. tcp:127.0.0.1:5760, udpin:0.0.0.0:14550)")
        return None
    device = connection.split(",", 1)[0]
    problem = _baud_suffix_problem(connection)
    if problem:
        return problem
    if re.fullmatch(r"(\\\\\.\\)?COM\d+", device, re.IGNORECASE) \
            or os.path.exists(device):
        return None
    return (f"no serial device {device!r}; expected one under /dev/ (e.g. /dev/ttyUSB0,921600), a COM port, "
            "or tcp:HOST:PORT, udpin:0.0.0.0:PORT, udpout:HOST:PORT")


def serial_device(connection: str) -> str | None:
    """The serial device a connection string names (``/dev/ttyUSB0`` from ``/dev/ttyUSB0,921600``, ``COM3``),
    or None for a network, socket or WebSocket one (the forms of ``connection_problem``)."""
    if connection.startswith(NETWORK_PREFIXES + OTHER_PREFIXES + MAVSDK_PREFIXES):
        return None
    if not connection.startswith("/dev/") and ":" in connection and not re.match(r"\\\\\.\\", connection):
        return None  # bare HOST:PORT is UDP to pymavlink
    return connection.split(",", 1)[0]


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
                 silence_timeout_s: float = 5.0, signing_key: bytes | None = None,
                 require_signing: bool = False) -> None:
        if require_signing and signing_key is None:
            raise ValueError("require_signing needs a signing key")
        self.connection = connection
        self.source_system = int(source_system)
        self.source_component = int(source_component)
        self.baud = baud
        self.silence_timeout_s = silence_timeout_s
        self.signing = Signing(signing_key) if signing_key is not None else None
        self.require_signing = require_signing
        self.refused: dict[int, int] = {}  # message id -> unsigned frames dropped
        self._refused_logged: dict[int, float] = {}
        self.unsigned_accepted = 0
        self.generation = 0
        self.conn = None
        self._next_attempt = 0.0
        self._failed_opens = 0
        self._open_failure_logged_s = -float("inf")
        self._last_rx = 0.0
        self._last_parse_error = -1e9
        self.parse_errors = 0
        self._open()

    def _open(self) -> None:
        # MAVLink 2 from the first frame (RC override extensions, OBSTACLE_DISTANCE); pymavlink reads
        # the dialect choice from the environment when it builds a connection.
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        self._next_attempt = time.monotonic() + RECONNECT_BACKOFF_S
        device = serial_device(self.connection)
        others = serial_port.holders(device) if device else []
        if others:  # opening would reset its speed under the other program and split the bytes with it
            self._open_failed(logging.ERROR, f"{device} is open in process {', '.join(map(str, others))} (a second "
                              "companion, or uanoa-deploy preflight?): not opening it")
            return
        try:
            conn = mavutil.mavlink_connection(self.connection, baud=self.baud, source_system=self.source_system,
                                              source_component=self.source_component, autoreconnect=False,
                                              retries=0)
        except (OSError, ValueError) as exc:
            self._open_failed(logging.WARNING, f"cannot open {self.connection}: {exc}")
            return
        serial_port.claim(conn)  # TIOCEXCL: a later open of the port by another program fails
        if hasattr(conn, "handle_eof"):  # TCP: make a closed peer visible instead of spinning
            conn.handle_eof = self._peer_closed
            conn.handle_disconnect = self._peer_closed
        if self.signing is not None:
            # one stream table for every reconnection: a recording replayed on a new connection is refused
            self.signing.attach(conn.mav, 0, self._accept_unsigned)
        self.conn = conn
        self.generation += 1
        self._last_rx = time.monotonic()
        log.info("link %s open (generation %d%s)", self.connection, self.generation,
                 f", after {self._failed_opens} failed attempts" if self._failed_opens else "")
        self._failed_opens = 0

    def _open_failed(self, level: int, problem: str) -> None:
        """Log a failed open: the first at once, then at most every OPEN_FAILURE_LOG_S with a count (a
        network link to an autopilot that is down retries twice a second)."""
        self.conn = None
        self._failed_opens += 1
        now = time.monotonic()
        if self._failed_opens == 1 or now - self._open_failure_logged_s >= OPEN_FAILURE_LOG_S:
            self._open_failure_logged_s = now
            more = f" ({self._failed_opens} attempts so far)" if self._failed_opens > 1 else ""
            log.log(level, "%s; retrying every %g s%s", problem, RECONNECT_BACKOFF_S, more)

    def _accept_unsigned(self, mav, msg_id: int) -> bool:
        """pymavlink's allow_unsigned_callback: unsigned (or wrongly signed) frame ``msg_id`` in or out?"""
        if not self.require_signing:
            if self.unsigned_accepted == 0:
                log.warning("the vehicle link carries unsigned messages; they are accepted (run with "
                            "--require-signing once the autopilot signs)")
            self.unsigned_accepted += 1
            return True
        n = self.refused[msg_id] = self.refused.get(msg_id, 0) + 1
        now = time.monotonic()
        if now - self._refused_logged.get(msg_id, -1e9) >= 10.0:
            self._refused_logged[msg_id] = now
            from pymavlink.dialects.v20 import ardupilotmega as mavlink2

            kind = mavlink2.mavlink_map[msg_id].msgname if msg_id in mavlink2.mavlink_map else f"message {msg_id}"
            log.warning("ignored unsigned or wrongly signed %s from the link (--require-signing); %d so far",
                        kind, n)
        return False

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
        except Exception as exc:  # pymavlink tripping over a malformed frame must not end the companion
            self.parse_errors += 1
            now = time.monotonic()
            if now - self._last_parse_error > 10.0:
                self._last_parse_error = now
                log.warning("link %s: malformed input skipped (%s: %s)", self.connection, type(exc).__name__, exc)
            mav = self.conn.mav  # start parsing afresh after what tripped it
            mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, 8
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
            if self.signing is not None:
                self.signing.keep_up(self.conn.mav)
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
