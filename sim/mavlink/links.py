"""MAVLink links over our own sockets: TCP servers (one link per client), UDP outputs and UDP inputs.

Encoding and decoding use pymavlink's MAVLink object (dialect ardupilotmega, MAVLink 2 from the first
frame). Framing is done here so that bad input costs as little as possible: the receive buffer is
scanned for frame markers, each candidate frame must pass pymavlink's decode (length, CRC, known id),
and a candidate that fails costs one byte, not a whole frame, so the next good message is found even
inside the span of a corrupt one. A partial candidate that never completes is skipped as soon as a
complete, valid frame follows it.

Sockets are non-blocking; one ``select`` serves every link. Output is buffered per link and a link
whose client stops reading drops its oldest telemetry beyond ``MAX_OUT_BYTES`` instead of stalling
the simulator.

Endpoints: ``tcp:HOST:PORT`` (listen; also ``tcpin:``), ``udp:HOST:PORT`` / ``udpout:HOST:PORT``
(send to a GCS, answer on the same socket), ``udpin:HOST:PORT`` (listen; answer the last sender).
"""

from __future__ import annotations

import errno
import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.mavlink.signing import Signing
from sim.mavlink.streams import StreamSchedule

log = logging.getLogger(__name__)

MAX_OUT_BYTES = 1 << 20
RECV_BYTES = 65536
MAX_RX_BUFFER = 1 << 16
V1, V2 = 0xFE, 0xFD


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "tcp", "udpout", "udpin"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str, default_kind: str = "tcp") -> Endpoint:
    """``tcp:0.0.0.0:5760``, ``udp:127.0.0.1:14550``, ``udpin:0.0.0.0:14551`` → Endpoint."""
    parts = text.strip().split(":")
    if len(parts) == 2:
        parts = [default_kind] + parts
    if len(parts) != 3:
        raise ValueError(f"bad endpoint {text!r}: expected KIND:HOST:PORT, e.g. tcp:0.0.0.0:5760")
    kind, host, port = parts[0].lower(), parts[1] or "0.0.0.0", parts[2]
    kind = {"tcp": "tcp", "tcpin": "tcp", "udp": "udpout", "udpout": "udpout", "udpin": "udpin"}.get(kind)
    if kind is None:
        raise ValueError(f"bad endpoint {text!r}: kind must be tcp, udp, udpout or udpin")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"bad endpoint {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"bad endpoint {text!r}: port out of range")
    return Endpoint(kind, host, number)


class _Sink:
    """File-like object that pymavlink's ``MAVLink.send`` writes into: the link's output buffer."""

    def __init__(self, link: "Link") -> None:
        self.link = link

    def write(self, data: bytes) -> None:
        self.link.queue(data)


LIDAR_COMPID = 158
"""MAV_COMP_ID_PERIPHERAL: the laser fan as a MAVLink proximity sensor of the vehicle's system. ArduPilot only
receives OBSTACLE_DISTANCE (from a PRX1_TYPE=2 sensor) and routes it on to its other links with the
sensor's own ids (MAVLINK-ROVER.md §8); the simulator sends it the same way, with no HEARTBEAT of its own
so that clients locking onto the first heartbeat still find the autopilot."""


class Link:
    """One MAVLink channel: encoders (own sequence numbers for the autopilot and for the laser fan's
    component), decoder, buffers and its stream rates."""

    _next_id = 0

    def __init__(self, name: str, sysid: int, compid: int, signing: Signing | None = None) -> None:
        Link._next_id += 1
        self.id = Link._next_id
        self.name = name
        self.tx = mavlink.MAVLink(_Sink(self), srcSystem=sysid, srcComponent=compid)
        self.lidar_tx = mavlink.MAVLink(_Sink(self), srcSystem=sysid, srcComponent=LIDAR_COMPID)
        self.rx = mavlink.MAVLink(None)
        self.signing: Signing | None = None
        if signing is not None:
            self.set_signing(signing)
        self.rxbuf = bytearray()
        self.outbuf = bytearray()
        self.channel: int | None = None  # MAVLink channel (endpoint order), set by LinkManager
        self.streams = StreamSchedule()
        self.param_queue: list[int] = []
        self.closed = False
        self.bad_bytes = 0
        self.bad_frames = 0
        self._bad_logged_at = 0.0
        self._bad_logged_bytes = 0
        self.dropped_bytes = 0
        self.received = 0
        self.peer_seen = False

    def __repr__(self) -> str:
        return f"link{self.id}({self.name})"

    def set_signing(self, signing: Signing | None) -> None:
        """Sign everything sent with ``signing`` from now on and check what comes in, taking every frame and
        letting the autopilot decide on unsigned ones (it looks at msg.get_signed() and the message kind);
        None: plain MAVLink 2 again."""
        self.signing = signing
        for mav, accept in ((self.tx, None), (self.lidar_tx, None), (self.rx, lambda mav, msg_id: True)):
            if signing is None:
                mav.signing = mavlink.MAVLinkSigning()
                mav.__dict__.pop("check_signature", None)  # back to pymavlink's own method
            else:
                signing.attach(mav, self.id, accept)

    # ------------------------------------------------------------------------------------ output
    def send(self, msg) -> None:
        """Encode and queue ``msg`` (a pymavlink message object) as the autopilot."""
        self._send_with(self.tx, msg)

    def send_as_lidar(self, msg) -> None:
        """Encode and queue ``msg`` as the laser fan's component (``LIDAR_COMPID``)."""
        self._send_with(self.lidar_tx, msg)

    def _send_with(self, encoder, msg) -> None:
        if not self.closed:
            if self.signing is not None:
                self.signing.keep_up(encoder)
            encoder.send(msg)

    def queue(self, data: bytes) -> None:
        if self.closed:
            return
        self.outbuf += data
        if len(self.outbuf) > MAX_OUT_BYTES:
            drop = len(self.outbuf) - MAX_OUT_BYTES // 2
            # cut at a frame start so the reader resynchronises at once
            cut = self.outbuf.find(bytes([V2]), drop)
            cut = len(self.outbuf) if cut < 0 else cut
            self.dropped_bytes += cut
            del self.outbuf[:cut]
            log.warning("%s: client is not reading; dropped %d bytes of output", self, cut)

    def wants_write(self) -> bool:
        return bool(self.outbuf) and not self.closed

    def flush(self) -> None:
        raise NotImplementedError

    def fileno(self) -> int:
        raise NotImplementedError

    def close(self) -> None:
        self.closed = True

    # ------------------------------------------------------------------------------------- input
    def feed(self, data: bytes) -> list:
        """Append received bytes; return the messages decoded (bad data is counted and skipped)."""
        self.rxbuf += data
        msgs, consumed, junk, bad_frames = split_frames(self.rx, self.rxbuf)
        del self.rxbuf[:consumed]
        if len(self.rxbuf) > MAX_RX_BUFFER:  # cannot happen with valid framing; guard anyway
            junk += len(self.rxbuf)
            self.rxbuf.clear()
        if junk or bad_frames:
            self.bad_bytes += junk
            self.bad_frames += bad_frames
            now = time.monotonic()
            if now - self._bad_logged_at > 2.0:
                log.warning("%s: skipped %d bytes of bad data (bad CRC, unknown message id or noise); "
                            "%d skipped in total", self, self.bad_bytes - self._bad_logged_bytes, self.bad_bytes)
                self._bad_logged_at = now
                self._bad_logged_bytes = self.bad_bytes
        self.received += len(msgs)
        return msgs


def _frame_length(buf: bytearray, i: int) -> int | None:
    """Length of the candidate frame at ``i`` (None if its header is not complete yet)."""
    if buf[i] == V2:
        if len(buf) - i < 3:
            return None
        return buf[i + 1] + 12 + (13 if buf[i + 2] & 0x01 else 0)
    if len(buf) - i < 2:
        return None
    return buf[i + 1] + 8


def _try_decode(mav, buf: bytearray, i: int, length: int):
    try:
        msg = mav.decode(bytearray(buf[i:i + length]))
    except Exception:  # MAVError and anything a corrupt frame may raise inside pymavlink
        return None
    if msg is None or isinstance(msg, (mavlink.MAVLink_unknown, mavlink.MAVLink_bad_data)):
        return None
    return msg


def split_frames(mav, buf: bytearray) -> tuple[list, int, int, int]:
    """Decode every frame in ``buf``: (messages, bytes consumed, junk bytes, bad candidate frames)."""
    msgs, junk, bad = [], 0, 0
    i, n = 0, len(buf)
    while i < n:
        b = buf[i]
        if b != V1 and b != V2:
            i += 1
            junk += 1
            continue
        length = _frame_length(buf, i)
        if length is None or n - i < length:
            found = _next_valid_frame(mav, buf, i + 1)
            if found is None:
                break  # wait for the rest of the frame
            j, length, msg = found
            junk += j - i
            bad += 1
            msgs.append(msg)  # decoded once: a signed frame's timestamp may be checked only once
            i = j + length
            continue
        msg = _try_decode(mav, buf, i, length)
        if msg is None:
            i += 1
            junk += 1
            bad += 1
            continue
        msgs.append(msg)
        i += length
    return msgs, i, junk, bad


def _next_valid_frame(mav, buf: bytearray, start: int):
    """(index, length, message) of the first complete, valid frame at or after ``start``, or None."""
    n = len(buf)
    i = start
    while i < n:
        if buf[i] == V1 or buf[i] == V2:
            length = _frame_length(buf, i)
            if length is not None and n - i >= length:
                msg = _try_decode(mav, buf, i, length)
                if msg is not None:
                    return i, length, msg
        i += 1
    return None


class TcpLink(Link):
    def __init__(self, sock: socket.socket, addr, server: "TcpServer", sysid: int, compid: int,
                 signing: Signing | None = None) -> None:
        super().__init__(f"tcp {addr[0]}:{addr[1]} on :{server.port}", sysid, compid, signing)
        self.sock = sock
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def fileno(self) -> int:
        return self.sock.fileno()

    def flush(self) -> None:
        while self.outbuf and not self.closed:
            try:
                sent = self.sock.send(self.outbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.info("%s: send failed (%s); closing", self, exc)
                self.close()
                return
            if sent <= 0:
                return
            del self.outbuf[:sent]

    def read(self) -> bytes | None:
        """Bytes received, b"" if none now, None when the peer closed."""
        try:
            data = self.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionResetError:
            return None  # the peer closed with data unread: an ordinary disconnect
        except OSError as exc:
            log.info("%s: receive failed (%s)", self, exc)
            return None
        return data if data else None

    def close(self) -> None:
        if not self.closed:
            super().close()
            try:
                self.sock.close()
            except OSError:
                pass


class UdpLink(Link):
    """``udpout``: fixed peer; ``udpin``: answers whoever sent last (no output before the first packet)."""

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int, signing: Signing | None = None) -> None:
        super().__init__(str(endpoint), sysid, compid, signing)
        self.endpoint = endpoint
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if endpoint.kind == "udpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((endpoint.host, endpoint.port))
            self.peer = None
        else:
            self.peer = (endpoint.host, endpoint.port)
        self.datagrams: list[bytes] = []

    def fileno(self) -> int:
        return self.sock.fileno()

    def queue(self, data: bytes) -> None:
        # one datagram per message, like ArduPilot and MAVProxy; bounded like the TCP buffer
        if self.peer is None or self.closed:
            return
        self.datagrams.append(bytes(data))
        if len(self.datagrams) > 4096:
            self.dropped_bytes += sum(len(d) for d in self.datagrams[:2048])
            del self.datagrams[:2048]

    def wants_write(self) -> bool:
        return bool(self.datagrams) and not self.closed

    def flush(self) -> None:
        while self.datagrams and self.peer is not None:
            try:
                self.sock.sendto(self.datagrams[0], self.peer)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                # ECONNREFUSED etc.: nobody listens yet; drop and go on
                if exc.errno not in (errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH):
                    log.debug("%s: sendto failed: %s", self, exc)
            self.datagrams.pop(0)

    def read(self) -> bytes:
        chunks = []
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # ICMP port unreachable from an earlier send; ignore
            if self.endpoint.kind == "udpin":
                if self.peer != addr:
                    log.info("%s: peer is now %s:%d", self, *addr)
                self.peer = addr
            chunks.append(data)
        return b"".join(chunks)

    def close(self) -> None:
        if not self.closed:
            super().close()
            self.sock.close()


class TcpServer:
    """A listening TCP socket; every accepted client becomes a TcpLink."""

    def __init__(self, endpoint: Endpoint, channel: int) -> None:
        self.endpoint = endpoint
        self.channel = channel
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((endpoint.host, endpoint.port))
        except OSError as exc:
            self.sock.close()
            if exc.errno != errno.EADDRINUSE:
                raise
            raise OSError(exc.errno, f"{endpoint}: port {endpoint.port} is already in use (another uanoa-sim or "
                                     "ArduPilot SITL?); stop that one, or listen elsewhere with --master "
                                     f"tcp:{endpoint.host}:PORT") from None
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


class LinkManager:
    """All servers and links; ``poll`` moves bytes and returns decoded (link, message) pairs.

    Endpoints are MAVLink channels 0, 1, … in the order opened; every client of a TCP server shares its
    channel. ``stream_rates(channel)`` gives a new link its group rates (stream id → Hz).
    """

    def __init__(self, sysid: int, compid: int, signing: Signing | None = None,
                 stream_rates: Callable[[int], dict[int, float]] = lambda channel: {}) -> None:
        self.sysid = sysid
        self.compid = compid
        self.signing = signing
        self.stream_rates = stream_rates
        self.servers: list[TcpServer] = []
        self.links: list[Link] = []
        self.closed_links: list[Link] = []
        self._channels = 0

    def set_signing(self, signing: Signing | None) -> None:
        """Every link, and every link opened from now on, signs with ``signing`` (None: none)."""
        self.signing = signing
        for link in self.links:
            link.set_signing(signing)

    def open(self, endpoint: Endpoint) -> str:
        """Open a server or UDP link; returns a description with the real port."""
        channel = self._channels
        if endpoint.kind == "tcp":
            server = TcpServer(endpoint, channel)
            self.servers.append(server)
            desc = f"tcp:{endpoint.host}:{server.port}"
        else:
            self._add(UdpLink(endpoint, self.sysid, self.compid, self.signing), channel)
            desc = str(endpoint)
        self._channels += 1
        return desc

    def _add(self, link: Link, channel: int) -> None:
        link.channel = channel
        link.streams = StreamSchedule(self.stream_rates(channel))
        self.links.append(link)

    def poll(self, timeout_s: float) -> list[tuple[Link, object]]:
        """Wait up to ``timeout_s`` for input, accept clients, read, decode and flush."""
        readers = [s.sock for s in self.servers] + [l for l in self.links if not l.closed]
        writers = [l for l in self.links if l.wants_write()]
        try:
            readable, writable, _ = select.select(readers, writers, [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            readable, writable = [], []
            self._drop_closed()
        out: list[tuple[Link, object]] = []
        for r in readable:
            server = next((s for s in self.servers if s.sock is r), None)
            if server is not None:
                self._accept(server)
                continue
            link = r
            data = link.read()
            if data is None:
                log.info("%s: client disconnected", link)
                link.close()
                continue
            if data:
                out.extend((link, m) for m in link.feed(data))
        for w in writable:
            w.flush()
        self._drop_closed()
        return out

    def flush(self) -> None:
        for link in self.links:
            if link.wants_write():
                link.flush()
        self._drop_closed()

    def _accept(self, server: TcpServer) -> None:
        while True:
            try:
                sock, addr = server.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("accept on :%d failed: %s", server.port, exc)
                return
            link = TcpLink(sock, addr, server, self.sysid, self.compid, self.signing)
            self._add(link, server.channel)
            log.info("%s: client connected", link)

    def _drop_closed(self) -> None:
        gone = [l for l in self.links if l.closed]
        if gone:
            self.links = [l for l in self.links if not l.closed]
            self.closed_links.extend(gone)

    def take_closed(self) -> list[Link]:
        gone, self.closed_links = self.closed_links, []
        return gone

    def close(self) -> None:
        for link in self.links:
            link.flush()
            link.close()
        for s in self.servers:
            s.close()
