"""MAVProxy 1.8 (headless, driven through stdin) connects, recognises an ArduPilot rover, fetches
every parameter, lists the waypoints (home + the scenario goal) and leaves its stream rate in SR0_."""

from __future__ import annotations

import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim.geodesy import DEFAULT_ORIGIN
from sim.mavlink.params import ParamStore
from sitl_helpers import SitlFactory

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


def _reader(stream, lines: queue.Queue) -> None:
    for line in stream:
        lines.put(line.rstrip("\n"))


def _wait_line(lines: queue.Queue, seen: list, pred, timeout_s: float) -> str | None:
    end = time.monotonic() + timeout_s
    for line in seen:
        if pred(line):
            return line
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        if pred(line):
            return line
    return None


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None, reason="MAVProxy not installed")
def test_mavproxy_reads_params_and_lists_waypoints(tmp_path):
    factory = SitlFactory(tmp_path)
    exe = str(MAVPROXY if MAVPROXY.exists() else shutil.which("mavproxy.py"))
    proc = None
    try:
        sitl = factory(speedup=2)
        proc = subprocess.Popen([sys.executable, exe, "--master", f"tcp:127.0.0.1:{sitl.port}", "--no-state",
                                 "--default-modules=", "--cmd", "module load wp; module load param"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path,
                                text=True, bufsize=1)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True).start()
        seen: list[str] = []
        total = len(ParamStore())
        assert _wait_line(lines, seen, lambda l: "online system 1" in l, 20), seen
        got = _wait_line(lines, seen, lambda l: "Received" in l and "parameters" in l, 30)
        assert got is not None and f"Received {total} parameters" in got, seen
        assert any("ArduRover V4" in l for l in seen)
        proc.stdin.write("wp list\n")
        proc.stdin.flush()
        goal_lat, goal_lon = DEFAULT_ORIGIN.to_latlon(150.0, 200.0)
        wp = _wait_line(lines, seen, lambda l: l.split("> ")[-1].startswith("16 3 "), 15)
        assert wp is not None, seen
        lat, lon = map(float, wp.split("> ")[-1].split()[2:4])
        assert lat == pytest.approx(goal_lat, abs=1e-6) and lon == pytest.approx(goal_lon, abs=1e-6)
        proc.stdin.write("param show SYSID_MYGCS\n")
        proc.stdin.flush()
        assert _wait_line(lines, seen, lambda l: "SYSID_MYGCS" in l and "255" in l, 10), seen
        # MAVProxy asks every stream at its --streamrate (4 Hz) once it is connected; Rover keeps that in SR0_
        end = time.monotonic() + 20
        while "data stream 0 started at 4 Hz" not in sitl.log() and time.monotonic() < end:
            time.sleep(0.2)
        proc.stdin.write("param fetch SR0_POSITION\n")
        proc.stdin.flush()
        assert _wait_line(lines, seen, lambda l: l.split("> ")[-1].startswith("SR0_POSITION = 4"), 10), \
            [l for l in seen if "SR0" in l]
    finally:
        if proc is not None:
            proc.kill()  # MAVProxy tries to reconnect on SIGTERM; it holds no state worth a clean exit here
            proc.wait(10)
        factory.stop_all()
    assert "parameter list requested" in sitl.log()
