"""Fakes for the companion's unit tests: a link that records what is sent, and a small vehicle.

``FakeVehicle`` answers what the companion asks (parameters, home, mission download, mode and arming
commands) and produces its sensor messages at 10 Hz from a simple kinematic boat (position, heading,
speed, rudder read back from the override). Time is a ``ManualClock`` moved by ``Harness.run``.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.clock import ManualClock
from companion.controller import Companion, CompanionConfig
from companion.policy_runtime import PolicyRuntime
from sim.geodesy import DEFAULT_ORIGIN, GeoOrigin

MANUAL, HOLD = 0, 4


class FakeLink:
    """Records every message the companion sends, with the sysid it was sent as."""

    def __init__(self) -> None:
        self.generation = 1
        self.source = (255, 191)
        self.sent: list[tuple[tuple[int, int], object]] = []
        self.inbox: deque = deque()

    def set_source(self, sysid: int, compid: int | None = None) -> None:
        self.source = (sysid, self.source[1] if compid is None else compid)

    def send(self, msg) -> None:
        self.sent.append((self.source, msg))

    def recv(self, timeout_s: float):
        return self.inbox.popleft() if self.inbox else None

    def close(self) -> None:
        pass

    def of_type(self, kind: str, since: int = 0) -> list:
        return [m for _, m in self.sent[since:] if m.get_type() == kind]


class FixedPolicy:
    """Always the same rudder index; counts its resets (to check memory handling)."""

    name = "fixed"

    def __init__(self, action: int = 6) -> None:
        self.action = action
        self.resets = 0
        self.observations: list[np.ndarray] = []

    def initial_state(self, n: int) -> np.ndarray:
        self.resets += 1
        return np.zeros(n)

    def reset_state(self, state, mask):
        return np.zeros_like(state)

    def act(self, observation, state):
        self.observations.append(np.array(observation))
        return np.full(np.atleast_2d(observation).shape[0], self.action), state + 1


class SeekGoalPolicy:
    """Pure pursuit: rudder = bearing of the goal off the bow (deg), saturated and quantised."""

    name = "seek"

    def initial_state(self, n: int) -> None:
        return None

    def reset_state(self, state, mask):
        return None

    def act(self, observation, state):
        from policies.base import split_observation
        from sim.vector_env import RUDDER_ACTIONS_DEG

        _, _, bearing = split_observation(observation)
        rudder = np.clip(np.rad2deg(bearing), -30.0, 30.0)
        return np.rint((rudder - RUDDER_ACTIONS_DEG[0]) / 5.0).astype(int), None


class FakeVehicle:
    """Sysid 1 / compid 1 Rover (boat). Kinematic: heading rate = speed · rudder / 5 m (turning radius 9.5 m at 30°)."""

    def __init__(self, origin: GeoOrigin = DEFAULT_ORIGIN, sysid: int = 1) -> None:
        self.tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.fan_tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=158)  # the fan: its own component
        self.rx = mavlink2.MAVLink(None)
        self.sysid = sysid
        self.origin = origin
        self.mode = MANUAL
        self.armed = False
        self.params = {"SYSID_MYGCS": 255.0, "RC1_MIN": 1000.0, "RC1_TRIM": 1500.0, "RC1_MAX": 2000.0,
                       "RC1_DZ": 30.0, "RC1_REVERSED": 0.0, "RC3_MIN": 1000.0, "RC3_TRIM": 1500.0,
                       "RC3_MAX": 2000.0, "RC3_DZ": 30.0, "RC3_REVERSED": 0.0, "CRUISE_THROTTLE": 27.67,
                       "RC_OVERRIDE_TIME": 3.0}
        self.ne = np.array([0.0, 0.0])
        self.heading = 0.0
        self.speed = 0.0
        self.moving = False  # kinematics on: speed 5 m/s while overridden
        self.ranges_m = np.full(13, np.inf)
        self.mission: list[tuple[float, float]] = []  # waypoints (north, east) m; item 0 is home
        self.rudder_deg = 0.0
        self.overrides: list = []
        self.commands: list = []
        self.send_ranges = True
        self.unmeasured_rays: set[int] = set()  # fan elements sent as 65535 (unused: a narrower sensor)
        self.send_heartbeat = True
        self.send_position = True
        self.position_every = 1  # GLOBAL_POSITION_INT with every n-th sensor frame (10 Hz / n)
        self._sensor_frames = 0
        self.gnss_offset = np.zeros(2)
        self.gps_fix_type: int | None = None  # GPS_RAW_INT's fix_type; None: GPS_RAW_INT not sent
        self.frozen_ne: np.ndarray | None = None  # GLOBAL_POSITION_INT's position, when held (ArduPilot without a fix)
        self.ignore_mode_commands = False
        self.refuse_arm = False  # ARM answered FAILED (a PreArm check fails)
        self.yaw_rate = 0.0

    # ----------------------------------------------------------------------------------- messages
    def make(self, name: str, *args, tx=None, **kw):
        """The message ``name`` as the autopilot sends it (or as the encoder ``tx``), decoded as received."""
        tx = tx or self.tx
        msg = getattr(tx, name + "_encode")(*args, **kw)
        return self.rx.decode(bytearray(msg.pack(tx)))

    def heartbeat(self):
        base = 1 | (64 if self.mode == MANUAL else 0) | (128 if self.armed else 0)
        return self.make("heartbeat", 11, 3, base, self.mode, 4)

    def obstacle_distance(self, t_s: float):
        d = [65535] * 72
        for i, r in enumerate(self.ranges_m):
            d[i] = 65535 if i in self.unmeasured_rays else 3001 if not np.isfinite(r) else int(round(r * 100))
        return self.make("obstacle_distance", int(t_s * 1e6), 0, d, 15, 20, 3000, 15.0, -90.0, 12, tx=self.fan_tx)

    def global_position_int(self, t_s: float):
        ne = self.frozen_ne if self.frozen_ne is not None else self.ne + self.gnss_offset
        lat, lon = self.origin.to_latlon_e7(*ne)
        v = self.speed * np.array([np.cos(self.heading), np.sin(self.heading)]) * 100
        hdg = int(round(np.rad2deg(self.heading) % 360 * 100)) % 36000
        return self.make("global_position_int", int(t_s * 1000), lat, lon, 0, 0, int(v[0]), int(v[1]), 0, hdg)

    def attitude(self, t_s: float):
        yaw = (self.heading + np.pi) % (2 * np.pi) - np.pi
        return self.make("attitude", int(t_s * 1000), 0.0, 0.0, yaw, 0.0, 0.0, self.yaw_rate)

    def sensors(self, t_s: float) -> list:
        out = [self.attitude(t_s)]
        self._sensor_frames += 1
        if self.send_position and self._sensor_frames % self.position_every == 0:
            out.append(self.global_position_int(t_s))
        if self.gps_fix_type is not None:
            out.append(self.make("gps_raw_int", int(t_s * 1e6), self.gps_fix_type, 0, 0, 0, 65535, 65535, 0, 65535, 12))
        if self.send_ranges:
            out.append(self.obstacle_distance(t_s))
        return out

    # --------------------------------------------------------------------------------- answering
    def answer(self, msg) -> list:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                return [self.make("param_value", name.encode(), self.params[name], 9, len(self.params), 0)]
        elif kind == "COMMAND_LONG":
            self.commands.append(msg)
            if msg.command == 176 and not self.ignore_mode_commands:
                self.mode = int(msg.param2)
                if self.mode != MANUAL:
                    self.moving, self.speed, self.yaw_rate = False, 0.0, 0.0
            elif msg.command == 400 and not (self.refuse_arm and msg.param1):
                self.armed = bool(msg.param1)
            elif msg.command == 512 and int(msg.param1) == 242:
                lat, lon = self.origin.to_latlon_e7(0.0, 0.0)
                return [self.make("home_position", lat, lon, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)]
            refused = (msg.command == 176 and self.ignore_mode_commands) or (msg.command == 400 and self.refuse_arm)
            return [self.make("command_ack", msg.command, 4 if refused else 0, 0, 0, msg.get_srcSystem(),
                              msg.get_srcComponent())]
        elif kind == "MISSION_REQUEST_LIST":
            return [self.make("mission_count", msg.get_srcSystem(), msg.get_srcComponent(), len(self.mission) + 1, 0)]
        elif kind == "MISSION_REQUEST_INT":
            seq = msg.seq
            ne = (0.0, 0.0) if seq == 0 else self.mission[seq - 1]
            lat, lon = self.origin.to_latlon_e7(*ne)
            return [self.make("mission_item_int", msg.get_srcSystem(), msg.get_srcComponent(), seq, 6, 16, 0, 1,
                              0.0, 0.0, 0.0, 0.0, lat, lon, 0.0, 0)]
        elif kind == "RC_CHANNELS_OVERRIDE":
            self.overrides.append(msg)
            if msg.chan1_raw not in (0, 65535) and self.armed and self.mode == MANUAL:
                c = msg.chan1_raw
                self.rudder_deg = 30.0 * (max(c - 1530, 0) / 470 + min(c - 1470, 0) / 470)
                self.speed = 5.0 if self.moving else self.speed
            elif msg.chan1_raw == 0:
                self.rudder_deg = 0.0
        return []

    def advance(self, dt_s: float) -> None:
        if self.moving and self.armed and self.mode == MANUAL:
            self.yaw_rate = self.speed * np.deg2rad(self.rudder_deg) / 5.0
            self.heading += self.yaw_rate * dt_s
            self.ne = self.ne + self.speed * dt_s * np.array([np.cos(self.heading), np.sin(self.heading)])


class Harness:
    """A companion wired to a FakeVehicle through a FakeLink, on a manual clock."""

    def __init__(self, cfg: CompanionConfig = CompanionConfig(), policy=None, vehicle: FakeVehicle | None = None,
                 heard_disarmed: bool = True):
        self.clock = ManualClock(100.0)
        self.link = FakeLink()
        self.vehicle = vehicle or FakeVehicle()
        self.policy = policy or FixedPolicy()
        self.companion = Companion(cfg, self.link, self.clock, PolicyRuntime(self.policy))
        if heard_disarmed:  # the companion is up before the pilot arms (one that starts on an armed boat waits)
            armed, self.vehicle.armed = self.vehicle.armed, False
            self.companion.handle(self.vehicle.heartbeat())
            self.vehicle.armed = armed
        self._answered = 0
        self._next_sensor = self.clock.now()
        self._next_hb = self.clock.now()

    def deliver(self, msg) -> None:
        self.companion.handle(msg)
        self.companion.tick()
        self._answer()

    def _answer(self) -> None:
        while self._answered < len(self.link.sent):
            _, msg = self.link.sent[self._answered]
            self._answered += 1
            for reply in self.vehicle.answer(msg):
                self.companion.handle(reply)

    def run(self, duration_s: float, dt_s: float = 0.01) -> None:
        """Advance time; heartbeat at 1 Hz and sensors at 10 Hz from the vehicle."""
        end = self.clock.now() + duration_s
        while self.clock.now() < end - 1e-9:
            self.clock.advance(dt_s)
            self.vehicle.advance(dt_s)
            now = self.clock.now()
            if now >= self._next_hb - 1e-9:
                self._next_hb += 1.0
                if self.vehicle.send_heartbeat:
                    self.deliver(self.vehicle.heartbeat())
            if now >= self._next_sensor - 1e-9:
                self._next_sensor += 0.1
                for msg in self.vehicle.sensors(now):
                    self.deliver(msg)
            self.companion.tick()
            self._answer()
