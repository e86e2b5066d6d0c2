"""MAVLink 2 message signing, shared by the simulator (``uanoa-sim --signing-key``) and the companion.

Key files: exactly 32 bytes is the raw secret key; anything else is a passphrase (one line of text, the
trailing newline dropped) whose SHA-256 is the key, as MAVProxy's ``signing setup PASSPHRASE`` derives it.
An all-zero key (ArduPilot's "signing off") and an empty passphrase are refused.

``Signing`` holds one process's key and the timestamps of every signed stream it has heard
(link id, sysid, compid), shared by all its links as ArduPilot shares them between its channels, so a
frame replayed on another or a new connection is refused too. ``attach(mav, link_id, accept_unsigned)``
sets a pymavlink ``MAVLink`` object up to sign what it sends and to check what it receives with
``check_signature``, which verifies the signature *before* it records the timestamp (pymavlink's own
check records the timestamp of any frame first, so one forged frame with a far-future timestamp would
shut out the genuine sender). Timestamps are 10 µs units since 2015-01-01 (the MAVLink signing spec);
outgoing ones are kept at least at the wall clock, so a receiver that joins late accepts the stream.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import struct
import time
from pathlib import Path
from typing import Callable

log = logging.getLogger(__name__)

KEY_BYTES = 32
EPOCH_2015_S = 1420070400
NEW_STREAM_WINDOW = 60 * 100_000
"""A stream not heard before is accepted when its timestamp is at most 60 s behind ours (pymavlink's rule)."""
UNSIGNED_OK = frozenset({"HEARTBEAT", "RADIO_STATUS", "RADIO"})
"""What a keyed vehicle still takes unsigned: radio reports (ArduPilot's accept list) and heartbeats, which
command nothing."""


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message says why."""


def key_from_passphrase(passphrase: str) -> bytes:
    """MAVProxy's key: SHA-256 of the passphrase (UTF-8)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key in ``path`` (raw key or passphrase file); SigningKeyError if it is unusable."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key file {p}: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        key = data
    else:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise SigningKeyError(f"signing key file {p} has {len(data)} bytes: write either exactly 32 raw "
                                  "bytes or a passphrase (one line of text)") from None
        text = text.rstrip("\r\n")
        if not text.strip():
            raise SigningKeyError(f"signing key file {p} is empty: write a passphrase or 32 raw bytes")
        if "\n" in text:
            raise SigningKeyError(f"signing key file {p} has several lines: a passphrase is one line")
        key = key_from_passphrase(text)
    if not any(key):
        raise SigningKeyError(f"signing key file {p} holds the all-zero key, which means 'signing off'")
    try:
        mode = p.stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("signing key file %s can be read by other users (mode %o): chmod 600 it", p,
                        stat.S_IMODE(mode))
    except OSError:
        pass
    return key


def now_timestamp() -> int:
    """The wall clock as a signing timestamp (10 µs units since 2015-01-01)."""
    return int((max(time.time(), EPOCH_2015_S) - EPOCH_2015_S) * 100_000)


class Signing:
    """One process's signing state: key, and the last timestamp of every stream heard on any link."""

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key has 32 bytes, not {len(key)}")
        self.key = bytes(key)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = now_timestamp()
        self.good = 0
        self.bad = 0

    def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """True if the signed frame ``msgbuf`` carries our key's signature and a fresh timestamp."""
        if len(msgbuf) < 13 + 12:
            self.bad += 1
            return False
        expected = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self.bad += 1
            return False
        link_id = msgbuf[-13]
        low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        ts = low | (high << 32)
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.bad += 1
                return False  # replayed or reordered
        elif ts + NEW_STREAM_WINDOW < max(self.timestamp, now_timestamp()):
            self.bad += 1
            return False  # a stream that starts with an old timestamp: a recording
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        self.good += 1
        return True

    def attach(self, mav, link_id: int, accept_unsigned: Callable[[object, int], bool] | None) -> None:
        """Make pymavlink ``mav`` sign with our key as ``link_id`` and check incoming frames with it.

        ``accept_unsigned(mav, msg_id)`` decides about unsigned (or wrongly signed) frames, as pymavlink's
        ``allow_unsigned_callback``; None refuses them all.
        """
        mav.signing.secret_key = self.key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = int(link_id) & 0xFF
        mav.signing.timestamp = max(self.timestamp, now_timestamp())
        mav.signing.allow_unsigned_callback = accept_unsigned
        mav.signing.stream_timestamps = self.streams
        mav.check_signature = self.check_signature  # instance attribute: decode() calls this one

    def keep_up(self, mav) -> None:
        """Before sending: our timestamp never lags the wall clock (pymavlink adds only 1 per frame) nor the
        newest timestamp heard from the other side. A companion computer without a real-time clock (a
        Raspberry Pi) may boot with its clock behind the autopilot's, which refuses a new stream more than a
        minute older than its own time; the autopilot's own frames tell us its time."""
        floor = max(now_timestamp(), self.timestamp)
        if mav.signing.timestamp < floor:
            mav.signing.timestamp = floor


def is_signed(msgbuf: bytes | bytearray) -> bool:
    """True if a MAVLink 2 frame has the SIGNED incompat flag."""
    return len(msgbuf) > 2 and msgbuf[0] == 0xFD and bool(msgbuf[2] & 0x01)
