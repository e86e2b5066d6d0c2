"""Start the MAVLink boat simulator (``python -m sim.mavlink.cli``) as a real subprocess for tests.

``SitlProcess`` picks a free TCP port, starts the simulator on it, waits until it accepts
connections and kills it at ``stop()`` (the ``sitl`` pytest fixture in each test module stops every
process it started, pass or fail). ``gcs()`` opens a pymavlink ground-station connection.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[1]
OPEN_WATER = str(REPO / "tests" / "data" / "open_water.toml")


def free_port() -> int:
    """A TCP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SitlProcess:
    """One simulator process on 127.0.0.1:``port``; its log goes to ``log_path``."""

    def __init__(self, tmp_dir: Path, *args: str, scenario: str = OPEN_WATER, seed: int = 0,
                 speedup: float | None = None, port: int | None = None, name: str = "sitl") -> None:
        self.port = port or free_port()
        self.tmp_dir = Path(tmp_dir)
        self.log_path = self.tmp_dir / f"{name}-{self.port}.log"
        self.cmd = [sys.executable, "-m", "sim.mavlink.cli", "--scenario", scenario, "--seed", str(seed),
                    "--master", f"tcp:127.0.0.1:{self.port}", *args]
        if speedup is not None:
            self.cmd += ["--speedup", str(speedup)]
        self.proc: subprocess.Popen | None = None
        self._log = None
        self._gcs: list = []  # connections handed out by gcs(), closed by stop()

    def start(self, timeout_s: float = 30.0) -> "SitlProcess":
        self._log = open(self.log_path, "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(self.cmd, cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"simulator exited with {self.proc.returncode}:\n{self.log()}")
            if "ready:" in self.log():
                try:
                    with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                        return self
                except OSError:
                    pass
            time.sleep(0.05)
        self.stop()
        raise TimeoutError(f"simulator did not accept connections within {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        """SIGTERM (clean shutdown), then SIGKILL after 5 s."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if self._log is not None:
            self._log.close()
            self._log = None
        for conn in self._gcs:
            conn.close()
        self._gcs.clear()

    def gcs(self, source_system: int = 255, source_component: int = 190, heartbeat_timeout_s: float = 10.0):
        """A pymavlink connection as a ground station, after the first HEARTBEAT; ``stop`` closes it."""
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.port}", source_system=source_system,
                                          source_component=source_component, dialect="ardupilotmega",
                                          autoreconnect=False)
        hb = conn.wait_heartbeat(timeout=heartbeat_timeout_s)
        if hb is None:
            conn.close()
            raise TimeoutError(f"no HEARTBEAT from the simulator:\n{self.log()}")
        self._gcs.append(conn)
        return conn


class SitlFactory:
    """Starts simulators for one test and stops them all afterwards."""

    def __init__(self, tmp_dir: Path) -> None:
        self.tmp_dir = Path(tmp_dir)
        self.procs: list[SitlProcess] = []

    def __call__(self, *args: str, **kwargs) -> SitlProcess:
        p = SitlProcess(self.tmp_dir, *args, **kwargs)
        self.procs.append(p)
        return p.start()

    def stop_all(self) -> None:
        for p in self.procs:
            p.stop()


def start_companion(port: int, log_dir: Path, *extra: str, policy: str = "random",
                    arm: bool = True) -> subprocess.Popen:
    """``python -m companion.cli`` on 127.0.0.1:``port``, logging to ``log_dir/companion.log`` (and stdout.log)."""
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "companion.cli", "--connect", f"tcp:127.0.0.1:{port}", "--policy", policy,
           "--log-dir", str(log_dir), *(["--arm"] if arm else []), *extra]
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    with open(log_dir / "stdout.log", "ab") as out:
        return subprocess.Popen(cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)


# ---------------------------------------------------------------------------------- GCS helpers
def recv(conn, types, timeout_s: float = 5.0, cond=None):
    """Next message of ``types`` (str or list) satisfying ``cond``; None after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        msg = conn.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if msg is not None and (cond is None or cond(msg)):
            return msg


def command(conn, cmd: int, *params: float, timeout_s: float = 3.0, target_component: int = 1):
    """COMMAND_LONG; returns its COMMAND_ACK (or None)."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system or 1, target_component, cmd, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)


def set_mode(conn, custom_mode: int):
    return command(conn, 176, 1, custom_mode)


def arm(conn, on: bool = True, force: bool = False):
    return command(conn, 400, 1 if on else 0, (2989 if on else 21196) if force else 0)


def arm_when_ready(conn, timeout_s: float = 10.0):
    """Arm as a ground-station user does: retry while a pre-arm check (GPS lock, home) still fails."""
    deadline = time.monotonic() + timeout_s
    ack = arm(conn)
    while (ack is None or ack.result != 0) and time.monotonic() < deadline:
        time.sleep(0.3)
        ack = arm(conn)
    return ack


def set_param(conn, name: str, value: float, ptype: int = 9, timeout_s: float = 3.0):
    conn.mav.param_set_send(conn.target_system or 1, 1, name.encode(), value, ptype)
    return recv(conn, "PARAM_VALUE", timeout_s, lambda m: m.param_id == name)


def wait_gps(conn, timeout_s: float = 10.0) -> bool:
    """Until GPS_RAW_INT reports a 3D fix."""
    return recv(conn, "GPS_RAW_INT", timeout_s, lambda m: m.fix_type >= 3) is not None
