"""Bad input does not hurt the simulator: random bytes, bad CRCs, unknown message ids, truncated
frames, absurd command and parameter values and a client that disconnects in the middle of a
mission upload. After each, the simulator keeps running, answers the next good message, logs a clear
line, and has lost no mission item and no parameter."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_helpers import SitlFactory, command, recv, set_param, wait_gps

NAN = float("nan")


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    factory = SitlFactory(tmp_path_factory.mktemp("robust"))
    proc = factory(speedup=5)
    conn = proc.gcs()
    assert wait_gps(conn)
    yield proc, conn
    conn.close()
    factory.stop_all()


def frame(msg, sysid: int = 255, compid: int = 190) -> bytes:
    return msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def read_request(conn, name: str = "WP_RADIUS", timeout_s: float = 2.0):
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(conn, "PARAM_VALUE", timeout_s, lambda m: m.param_id == name)


def test_random_bytes_bad_crc_unknown_ids_and_truncated_frames(sim):
    proc, conn = sim
    rng = np.random.default_rng(11)
    conn.write(bytes(rng.integers(0, 256, 20_000, dtype=np.uint8)))
    good = frame(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    bad = bytearray(good)
    bad[-2] ^= 0x5A  # CRC broken: must not arm
    conn.write(bytes(bad))
    conn.write(bytes([0xFD, 9, 0, 0, 7, 255, 190, 0x21, 0x43, 0x0B]) + bytes(11))  # unknown id 0x0B4321
    conn.write(bytes([0xFD, 255, 0, 0, 0, 255, 190, 0, 0, 0]))  # promises 255 bytes that never come
    assert read_request(conn) is not None  # the next good message is answered
    assert recv(conn, "COMMAND_ACK", 1.0) is None  # the corrupted arm was dropped, not executed
    hb = recv(conn, "HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
    assert not hb.base_mode & 128
    assert proc.alive() and "bytes of bad data" in proc.log()
    # a whole flood of garbage on a second connection does not disturb the first
    with socket.create_connection(("127.0.0.1", proc.port)) as s:
        s.sendall(bytes(rng.integers(0, 256, 200_000, dtype=np.uint8)))
    assert read_request(conn, timeout_s=5.0) is not None


def test_absurd_command_and_parameter_values_are_refused(sim):
    proc, conn = sim
    assert command(conn, 176, NAN, NAN).result == mavlink.MAV_RESULT_FAILED
    assert command(conn, 176, 1, 1e30).result == mavlink.MAV_RESULT_FAILED
    assert command(conn, 176, 1, -7).result == mavlink.MAV_RESULT_FAILED
    assert command(conn, 400, 5).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert command(conn, 400, NAN).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, 511, -5, 1000).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, 511, 30, NAN).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, 512, 99_999_999).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, 192, -1, 1, 0, 0, 1000, 2000).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, 178, 0, 1e9).result == mavlink.MAV_RESULT_FAILED  # MANUAL takes no speed
    assert command(conn, 178, NAN, 2).result == mavlink.MAV_RESULT_DENIED
    conn.mav.mission_item_int_send(1, 1, 0, 3, 16, 2, 1, 0, 0, 0, 0, 950_000_000, 0, 0)  # guided goto to 95°
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    conn.mav.mission_item_send(1, 1, 0, 3, 16, 2, 1, 0, 0, 0, 0, 63.4, NAN, 0)  # MISSION_ITEM, longitude NaN
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_INVALID_PARAM6_Y
    assert command(conn, 179, 0, 0, 0, 0, NAN, 10).result == mavlink.MAV_RESULT_DENIED
    conn.mav.command_int_send(1, 1, 6, 192, 0, 0, -1, 1, 0, 0, 2**31 - 1, -2**31, 0)  # COMMAND_INT, lat 214°
    assert recv(conn, "COMMAND_ACK", 3, lambda m: m.command == 192).result == mavlink.MAV_RESULT_DENIED
    before = read_request(conn, "CRUISE_SPEED").param_value
    m = set_param(conn, "CRUISE_SPEED", NAN)
    assert m.param_value == before  # refused: the reply carries the value still held
    assert set_param(conn, "CRUISE_SPEED", 1e12).param_value == 20.0  # clamped to the range
    set_param(conn, "CRUISE_SPEED", before)
    conn.mav.rc_channels_override_send(1, 1, 60000, 1, 65534, 0, 0, 0, 0, 0)
    conn.mav.request_data_stream_send(1, 1, 200, 255, 1)
    conn.mav.mission_set_current_send(1, 1, 999)
    assert read_request(conn) is not None
    assert proc.alive() and "Traceback" not in proc.log()


def test_disconnect_mid_mission_upload_keeps_the_mission_and_params(sim):
    proc, conn = sim
    assert set_param(conn, "WP_RADIUS", 2.5).param_value == 2.5
    conn.mav.mission_request_list_send(1, 1)
    before = recv(conn, "MISSION_COUNT", 3).count
    with socket.create_connection(("127.0.0.1", proc.port)) as s:
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        s.sendall(mavlink.MAVLink_mission_count_message(1, 1, 5, 0).pack(mav))
        time.sleep(0.3)
        for seq in range(2):
            s.sendall(mavlink.MAVLink_mission_item_int_message(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 634450000 + seq,
                                                               103760000, 0, 0).pack(mav))
            time.sleep(0.1)
        s.sendall(bytes([0xFD, 40, 0, 0]))  # and half a frame, then gone
    deadline = time.monotonic() + 5
    while "client disconnected; previous mission kept" not in proc.log() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "mission upload from 250/190 aborted at item 2 of 5: client disconnected" in proc.log()
    conn.mav.mission_request_list_send(1, 1)
    assert recv(conn, "MISSION_COUNT", 3).count == before
    conn.mav.mission_request_int_send(1, 1, 1)
    item = recv(conn, "MISSION_ITEM_INT", 3)
    assert item.seq == 1 and item.param2 == 5.0  # still the goal waypoint
    # the next upload, from the remaining client, goes through
    conn.mav.mission_count_send(1, 1, 2)
    for seq in range(2):
        req = recv(conn, "MISSION_REQUEST_INT", 3)
        assert req.seq == seq
        conn.mav.mission_item_int_send(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 634450000, 103770000 + seq, 0)
    assert recv(conn, "MISSION_ACK", 3).type == mavlink.MAV_MISSION_ACCEPTED
    assert read_request(conn).param_value == 2.5
    assert proc.alive() and "Traceback" not in proc.log()
