"""The real pymavlink link: MAVLink 2 frames as the companion's sysid/compid, and reconnection."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.cli import main as companion_main
from companion.link import MavlinkLink, connection_problem
from companion.protocol import MessageBuilder


def _server() -> tuple[socket.socket, int]:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(2)
    srv.settimeout(5.0)
    return srv, srv.getsockname()[1]


def _heartbeat_bytes() -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return mav.heartbeat_encode(11, 3, 1, 0, 4).pack(mav)


def _recv_type(link: MavlinkLink, kind: str, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv(0.05)
        if msg is not None and msg.get_type() == kind:
            return msg
    return None


def test_link_sends_mavlink2_as_the_companion_and_reconnects_after_the_peer_closes():
    srv, port = _server()
    link = MavlinkLink(f"tcp:127.0.0.1:{port}", 42, 191, silence_timeout_s=0)
    try:
        peer, _ = srv.accept()
        assert link.generation == 1
        link.send(MessageBuilder().heartbeat(False))
        peer.settimeout(5.0)
        frame = peer.recv(1024)
        assert frame[0] == 0xFD  # MAVLink 2 from the first frame
        msg = mavlink2.MAVLink(None).parse_char(frame)
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.type) == (42, 191, 18)
        peer.sendall(_heartbeat_bytes())
        assert _recv_type(link, "HEARTBEAT") is not None
        peer.close()  # the vehicle goes away ...
        deadline = time.monotonic() + 5.0
        while link.generation == 1 and time.monotonic() < deadline:
            link.recv(0.05)
        peer2, _ = srv.accept()  # ... and the link is open again by itself
        assert link.generation == 2
        peer2.sendall(_heartbeat_bytes())
        assert _recv_type(link, "HEARTBEAT") is not None
        peer2.close()
    finally:
        link.close()
        srv.close()


def test_link_keeps_trying_while_nothing_listens():
    srv, port = _server()
    srv.close()  # nothing listens on the port now
    link = MavlinkLink(f"tcp:127.0.0.1:{port}", 255, 191)
    assert link.conn is None and link.generation == 0
    assert link.recv(0.01) is None
    srv2 = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv2.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv2.bind(("127.0.0.1", port))
    srv2.listen(1)
    try:
        deadline = time.monotonic() + 5.0
        while link.generation == 0 and time.monotonic() < deadline:
            link.recv(0.1)
        assert link.generation == 1
    finally:
        link.close()
        srv2.close()


def test_malformed_connection_strings_are_refused_at_start(capsys, tmp_path):
    for bad in ("tcp:localhost", "udp:1.2.3", "udpin:0.0.0.0:99999", "udpout::14550", "tcp:host:port"):
        assert "HOST:PORT" in connection_problem(bad), bad
    assert "MAVSDK URL" in connection_problem("udp://:14540")
    for url, form in (("udp://:14540", "udpin:0.0.0.0:14540"), ("udpin://0.0.0.0:14550", "udpin:0.0.0.0:14550"),
                      ("udpout://10.0.0.2:14551", "udpout:10.0.0.2:14551"), ("tcp://127.0.0.1:5762", "tcp:127.0.0.1:5762"),
                      ("tcpin://:5770", "tcpin:0.0.0.0:5770"), ("serial:///dev/ttyACM0:57600", "/dev/ttyACM0,57600"),
                      ("serial:///dev/ttyAMA0", "/dev/ttyAMA0"), ("serial://COM3:115200", "COM3,115200")):
        assert connection_problem(url).endswith(f'"{form}"'), url  # the user's own device, host and port
        assert connection_problem(form) is None, form
    assert "HOST:PORT" in connection_problem("foo:bar:baz")  # a colon and no prefix: pymavlink's UDP
    for bad in ("nonsense", "ttyUSB0", "COM", str(tmp_path / "no-pty")):
        assert "no serial device" in connection_problem(bad), bad
    (tmp_path / "pty").touch()  # a socat pty outside /dev
    for good in ("tcp:127.0.0.1:5760", "udpin:0.0.0.0:14550", "/dev/ttyUSB0,921600", "/dev/serial/by-id/usb-x",
                 "COM3", "com3,57600", "\\\\.\\COM10", "127.0.0.1:14550", "mcast:", "ws:127.0.0.1:5760",
                 str(tmp_path / "pty")):
        assert connection_problem(good) is None, good
    with pytest.raises(SystemExit) as exit_:  # before any connection attempt: nothing retries for ever
        companion_main(["--connect", "tcp:localhost"])
    assert exit_.value.code == 2 and "--connect: expected tcp:HOST:PORT" in capsys.readouterr().err
    # a serial device's baud rate: a number the autopilot offers, after the comma or with --baud
    assert "must be the baud rate, e.g. /dev/ttyUSB0,921600" in connection_problem("/dev/ttyUSB0,abc")
    assert "not a rate the autopilot offers" in connection_problem("/dev/ttyUSB0,12345")
    assert "shorthand for 921600" in connection_problem("COM3,921")
    for argv, error in ((["--connect", "/dev/ttyUSB0,abc"], "must be the baud rate"),
                        (["--connect", "/dev/ttyUSB0", "--baud", "-9"], "--baud: -9 is not a rate"),
                        (["--connect", "/dev/ttyUSB0", "--baud", "fast"], "expected a baud rate such as 921600")):
        with pytest.raises(SystemExit) as exit_:
            companion_main(argv)
        assert exit_.value.code == 2 and error in capsys.readouterr().err, argv


def test_a_serial_port_held_by_another_program_is_left_alone_and_a_claimed_one_is_exclusive():
    """Two programs on one tty disturb each other (pymavlink resets the speed on open): the companion and
    preflight do not open a device another process holds, and the companion's own port gets TIOCEXCL."""
    import os
    import subprocess

    from companion import serial_port
    from companion.deploy import preflight as pf

    master, slave = os.openpty()
    device = os.ttyname(slave)
    holder = subprocess.Popen(["sleep", "30"], stdin=slave)
    try:
        assert serial_port.holders(device) == [holder.pid]
        link = MavlinkLink(f"{device},57600", 255, 191)
        assert link.conn is None  # not opened; it tries again later
        probe = pf.probe_vehicle(pf.PreflightOptions(f"{device},57600", timeout_s=1.0))
        assert probe.error and str(holder.pid) in probe.error and "systemctl stop" in probe.error
    finally:
        holder.kill()
        holder.wait()
    assert serial_port.holders(device) == []
    link = MavlinkLink(f"{device},57600", 255, 191)
    try:
        assert link.conn is not None and serial_port.claim(link.conn)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_a_link_that_keeps_failing_to_open_logs_once_then_a_count(monkeypatch, caplog):
    import companion.link as link_module

    monkeypatch.setattr(link_module, "RECONNECT_BACKOFF_S", 0.02)
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        dead_port = probe.getsockname()[1]
    with caplog.at_level("INFO", logger="companion.link"):
        link = MavlinkLink(f"tcp:127.0.0.1:{dead_port}", 255, 191)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            link.recv(0.01)
        assert link._failed_opens >= 5
        assert sum("cannot open" in r.getMessage() for r in caplog.records) == 1  # not one per attempt
        monkeypatch.setattr(link_module, "OPEN_FAILURE_LOG_S", 0.0)
        link.recv(0.05)
        assert "attempts so far" in caplog.records[-1].getMessage()  # the reminder carries the count
        link.close()
