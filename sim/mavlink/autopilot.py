"""The simulated ArduPilot Rover (boat frame): message dispatch, routing, timing and episodes.

``RoverSitl`` ties the pieces together: ``Plant`` (boat, world, sensors), ``Vehicle`` (modes,
arming, navigation), ``ParamStore``, ``MissionStore``/``MissionProtocol``, ``CommandHandler``,
``Telemetry`` and ``LinkManager``. One thread, one loop:

1. physics steps of ``PHYSICS_DT_S`` are taken while simulation time lags real time × SIM_SPEEDUP
   (a sleep-based scheduler: ``select`` waits for input until the next step or message is due; when the
   machine cannot keep up, it steps as fast as it can and message rates stay correct in simulation time);
2. every link's due telemetry is sent, right after the physics step it reports (so streams run at
   most at the physics rate, 10 Hz), HEARTBEAT at 1 Hz, and each new laser scan as OBSTACLE_DISTANCE
   from the fan's own component (``links.LIDAR_COMPID``, as a MAVLink proximity sensor's frames reach
   an ArduPilot's links);
3. received messages are routed (MAVLink routing as in ArduPilot: messages for other systems or
   components are forwarded to the link where that system was seen, broadcasts to every other link)
   and handled; a handler that fails is logged and the loop goes on.

An episode starts at the first arming and ends at the goal, on hull contact or at the scenario's step
limit; the outcome goes out as STATUSTEXT and into ``--result-json``; then the boat holds (HOLD mode,
aground after a collision) or, with ``on_end="restart"``, the next map (seed + 1) is loaded.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.boat import PHYSICS_DT_S
from sim.geodesy import DEFAULT_ORIGIN, GeoOrigin, parse_origin
from sim.mavlink import ftp
from sim.mavlink import mission as ms
from sim.mavlink import streams
from sim.mavlink import vehicle as vh
from sim.mavlink.commands import CommandHandler
from sim.mavlink.episode import EpisodeRecorder, write_json
from sim.mavlink.links import LIDAR_COMPID, Link, LinkManager, parse_endpoint
from sim.mavlink.params import ParamStore
from sim.mavlink.plant import DECISION_STEPS, Plant
from sim.mavlink.rc import RC_OPTIONS_IGNORE_OVERRIDES, RcInput
from sim.mavlink.signing import UNSIGNED_OK, Signing, load_key
from sim.mavlink.telemetry import Telemetry
from sim.scenario import load_scenario

log = logging.getLogger("sim.mavlink")

COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
MAX_STEPS_PER_ITERATION = 5
MAX_LAG_S = 0.5  # simulation seconds behind schedule before the scheduler stops catching up
PARAMS_PER_ITERATION = 40
DEFAULT_MASTERS = ("tcp:0.0.0.0:5760", "tcp:0.0.0.0:5762", "tcp:0.0.0.0:5763")


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``uanoa-sim`` is started with."""

    scenario: str = "primary"
    seed: int = 0
    masters: tuple[str, ...] = DEFAULT_MASTERS
    outs: tuple[str, ...] = ()
    speedup: float | None = None  # None: SIM_SPEEDUP as stored
    params_path: str | None = None
    result_json: str | None = None
    on_end: str = "hold"  # or "restart"
    home: str | None = None  # "LAT,LON[,ALT]" of local (0, 0)
    mission_path: str | None = None
    wipe: bool = False
    max_episodes: int | None = None  # with on_end="restart": stop after this many
    signing_key: str | None = None  # key file: sign everything, refuse unsigned commands (MAVLink 2 signing)


class RoverSitl:
    """The simulator process. ``start()`` opens the links, ``run()`` loops until ``stop()``."""

    def __init__(self, cfg: SitlConfig) -> None:
        if cfg.on_end not in ("hold", "restart"):
            raise ValueError(f"on_end must be 'hold' or 'restart', got {cfg.on_end!r}")
        self.cfg = cfg
        self.params = ParamStore(path=cfg.params_path)
        if cfg.params_path and not cfg.wipe:
            applied, warnings = self.params.load()
            for w in warnings:
                log.warning("%s", w)
            if applied:
                log.info("loaded %d parameters from %s", applied, cfg.params_path)
        if cfg.speedup is not None:
            self.params.set("SIM_SPEEDUP", cfg.speedup, persist=False)
        self.origin = self._origin(cfg)
        self.scenario = load_scenario(cfg.scenario)
        self.plant = Plant(self.scenario, cfg.seed)
        self.rc = RcInput()
        self.missions = ms.MissionStore()
        self.vehicle = vh.Vehicle(self.params, self.missions, self.rc, self.origin)
        self.telemetry = Telemetry(self)
        self.commands = CommandHandler(self)
        self.protocol = ms.MissionProtocol(self.missions, lambda link, msg: link.send(msg), self._home_item,
                                           self._mission_changed, lambda text: self.statustext(4, text))
        self.sysid = int(self.params["SYSID_THISMAV"])
        self.compid = COMPID
        self.signing = Signing(load_key(cfg.signing_key)) if cfg.signing_key else None
        self.links = LinkManager(self.sysid, self.compid, self.signing, self._stream_rates)
        self._refused: dict[str, list[float]] = {}  # kind -> [count, count at last log, time of last log]
        self.routes: dict[tuple[int, int], Link] = {}
        self.physics_steps = 0
        self.t = 0.0
        self.clock_s = 0.0
        self.boot_unix_s = time.time()
        self.boot_wall = time.monotonic()
        self.recorder = self._new_recorder()
        self.history: list[dict] = []
        self.deferred: list[tuple[Link, object]] = []
        self.stopping = False
        self._hb_sim = -math.inf
        self._hb_wall = -math.inf
        self._last_gps_s = -math.inf
        self.last_laser_s = -math.inf
        self._scan_unsent = False
        self._ignored_rc_from: set[int] = set()
        self._rc_options_warned = False
        self._anchor(time.monotonic())
        self._initial_mission()

    # ---------------------------------------------------------------------------------- set-up
    def _origin(self, cfg: SitlConfig) -> GeoOrigin:
        if cfg.home:
            origin = parse_origin(cfg.home)
        elif {"SIM_OPOS_LAT", "SIM_OPOS_LNG"} & self.params.stored:
            origin = GeoOrigin(self.params["SIM_OPOS_LAT"], self.params["SIM_OPOS_LNG"], self.params["SIM_OPOS_ALT"])
        else:
            origin = DEFAULT_ORIGIN
        for name, value in (("SIM_OPOS_LAT", origin.lat_deg), ("SIM_OPOS_LNG", origin.lon_deg),
                            ("SIM_OPOS_ALT", origin.alt_m)):
            if name not in self.params.stored:
                self.params.set(name, value, persist=False)
                self.params.stored.discard(name)
        return origin

    def _new_recorder(self) -> EpisodeRecorder:
        w = self.plant.world
        return EpisodeRecorder(self.scenario.step_limit, w.start_ne_m, w.goal_ne_m)

    def _home_item(self) -> ms.MissionItem:
        home = self.vehicle.home_ne or tuple(self.plant.world.start_ne_m)
        lat, lon = self.origin.to_latlon_e7(*home)
        return ms.MissionItem(0, mavlink.MAV_FRAME_GLOBAL, ms.NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon,
                              float(self.origin.alt_m))

    def goal_mission(self) -> list[ms.MissionItem]:
        """Home plus one waypoint at the scenario goal (param2 = acceptance radius = goal radius)."""
        w = self.plant.world
        lat, lon = self.origin.to_latlon_e7(*w.goal_ne_m)
        return [self._home_item(),
                ms.MissionItem(1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, ms.NAV_WAYPOINT, 0, 1, 0.0,
                               float(w.goal_radius_m), 0.0, 0.0, lat, lon, 0.0)]

    def _initial_mission(self) -> None:
        if self.cfg.mission_path:
            items = ms.read_waypoints(self.cfg.mission_path)
            self.missions.replace(ms.MISSION, items)
            log.info("mission of %d items loaded from %s", len(items), self.cfg.mission_path)
        elif self.params["SIM_GOAL_MISSION"]:
            self.missions.replace(ms.MISSION, self.goal_mission())
            log.info("mission: home + goal waypoint at %.7f, %.7f", *self.origin.to_latlon(*self.plant.world.goal_ne_m))
        self.vehicle.mission_changed()
        self.vehicle.events.clear()

    def _mission_changed(self) -> None:
        self.vehicle.mission_changed()
        self.process_events()

    def start(self) -> list[str]:
        """Open every endpoint; returns their descriptions (with the ports really bound)."""
        opened = []
        for text in self.cfg.masters:
            opened.append(self.links.open(parse_endpoint(text, "tcp")))
        for text in self.cfg.outs:
            opened.append(self.links.open(parse_endpoint(text, "udpout")))
        for desc in opened:
            log.info("listening on %s" if desc.startswith(("tcp", "udpin")) else "sending to %s", desc)
        if self.signing is not None:
            log.info("MAVLink 2 signing on (key from %s): everything sent is signed; unsigned messages other "
                     "than %s are refused", self.cfg.signing_key, "/".join(sorted(UNSIGNED_OK)))
        log.info("ready: sysid %d, scenario %s, seed %d, speed-up %g, origin %.7f, %.7f", self.sysid,
                 self.scenario.name, self.plant.seed, self.params["SIM_SPEEDUP"], self.origin.lat_deg,
                 self.origin.lon_deg)
        return opened

    def stop(self, *_args) -> None:
        self.stopping = True

    # ----------------------------------------------------------------------------------- state
    @property
    def gps_ok(self) -> bool:
        return self.params["SIM_GPS_DISABLE"] == 0 and self.t >= self.params["SIM_GPS_LCKTIME"]

    @property
    def noise_on(self) -> bool:
        return self.params["SIM_NOISE"] != 0

    def kinematics(self) -> vh.Kinematics:
        p = self.plant
        return vh.Kinematics(float(p.state.eta[0, 0]), float(p.state.eta[0, 1]), float(p.state.eta[0, 2]),
                             float(p.state.nu[0, 0]), float(p.state.nu[0, 2]), self.gps_ok)

    # ------------------------------------------------------------------------------------ loop
    def _anchor(self, now_wall: float) -> None:
        self._wall0 = now_wall
        self._sim0 = self.t
        self._speedup = float(self.params["SIM_SPEEDUP"])

    def run(self, duration_wall_s: float | None = None) -> None:
        """Loop until ``stop()`` (or for ``duration_wall_s``); closes the links at the end."""
        end = None if duration_wall_s is None else time.monotonic() + duration_wall_s
        self._anchor(time.monotonic())
        last_error = -math.inf
        try:
            while not self.stopping and (end is None or time.monotonic() < end):
                try:
                    self.iterate()
                except Exception:  # a bug must not take the vehicle down: log (at most every 5 s) and go on
                    if time.monotonic() - last_error > 5.0:
                        log.exception("error in the main loop; continuing")
                        last_error = time.monotonic()
                    time.sleep(0.01)
        finally:
            self.links.close()
            log.info("stopped at sim time %.1f s", self.t)

    def iterate(self) -> None:
        """One pass: physics due, telemetry due, then wait for input until the next deadline."""
        now = time.monotonic()
        if self.params["SIM_SPEEDUP"] != self._speedup:
            self._anchor(now)
        target = self._sim0 + (now - self._wall0) * self._speedup
        if target - self.t > MAX_LAG_S:
            self._sim0, self._wall0 = self.t, now  # cannot keep up: run flat out from here
            target = self.t
            behind = True
        else:
            behind = False
        steps = 0
        while self.t + PHYSICS_DT_S <= target + 1e-9 and steps < MAX_STEPS_PER_ITERATION:
            self.physics_step()
            steps += 1
        if behind or steps == MAX_STEPS_PER_ITERATION:
            self.clock_s = max(self.clock_s, self.t)
        else:
            self.clock_s = max(self.clock_s, min(target, self.t + PHYSICS_DT_S - 1e-6))
        self.send_telemetry()
        self.protocol.tick(now)
        self._send_params()
        wait = 0.0 if (behind or steps == MAX_STEPS_PER_ITERATION) else self._wait_s(now)
        for link, msg in self.links.poll(wait):
            self.handle(link, msg)
        for link in self.links.take_closed():
            self.protocol.link_closed(link)
            self.routes = {k: l for k, l in self.routes.items() if l is not link}
        self.links.flush()

    def _wait_s(self, now: float) -> float:
        """Real seconds until the next physics step (at most 50 ms); streams go out after steps."""
        next_sim = self.t + PHYSICS_DT_S
        wall_due = self._wall0 + (next_sim - self._sim0) / max(self._speedup, 1e-6)
        return min(max(wall_due - now, 0.0), 0.05)

    def physics_step(self) -> None:
        v, p = self.vehicle, self.plant
        if self.params["SIM_RC_FAIL"] == 2:
            self.rc.radio_us[2] = 900
        elif self.rc.radio_us[2] == 900:
            self.rc.radio_us[2] = 1500
        v.update(self.t, self.kinematics(), radio_frames=self.params["SIM_RC_FAIL"] != 1)
        if v.armed and not self.recorder.started:
            p.release(float(self.params["SIM_START_SPD"]))
            self.recorder.start(self.t, p.state.eta[0])
            log.info("episode %d started (first arming) at sim time %.1f s", p.episode, self.t)
        self.process_events()
        p.step(math.radians(v.rudder_cmd_deg), v.throttle_pct / 100.0, environment=self.params["SIM_ENV"] != 0)
        self.physics_steps += 1
        self.t = self.physics_steps * PHYSICS_DT_S
        if self.t - self._last_gps_s >= 1.0 / self.params["SIM_GPS_HZ"] - 1e-9:
            p.measure_gnss(noise=self.noise_on)
            self._last_gps_s = self.t
        if self.t - self.last_laser_s >= 1.0 / self.params["SIM_LASER_HZ"] - 1e-9:
            p.measure_laser(noise=self.noise_on)
            self.last_laser_s = self.t
            self._scan_unsent = True
        v.observe(self.kinematics())
        self.process_events()
        self.recorder.after_physics_step(p.state.eta[0], DECISION_STEPS, v.rudder_cmd_deg)
        outcome = self.recorder.check_end(self.t, p.collided, p.at_goal)
        if outcome is not None:
            self.end_episode(outcome)

    # ------------------------------------------------------------------------------- telemetry
    def send_telemetry(self) -> None:
        hb_due = self.clock_s - self._hb_sim >= 1.0 or time.monotonic() - self._hb_wall >= 1.0
        if hb_due:
            self._hb_sim, self._hb_wall = self.clock_s, time.monotonic()
            self.broadcast(self.telemetry.heartbeat())
        for link in self.links.links:
            # Streams are served right after the physics step whose state they report (so at most at
            # the physics rate, 10 Hz): a sensor frame is never a step old when it leaves, and a
            # companion that answers within a step has its command in the next step, as in training.
            for msgid in link.streams.due(self.t):
                for m in self.telemetry.build(msgid):
                    link.send(m)
        if self._scan_unsent:  # the fan's component sends each scan once, after the streams of its step
            self._scan_unsent = False
            scan = self.telemetry.obstacle_distance()
            for link in self.links.links:
                link.send_as_lidar(scan)

    def broadcast(self, msg) -> None:
        for link in self.links.links:
            link.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %s", text)
        self.broadcast(self.telemetry.statustext(severity, text))

    def send_deferred(self, link: Link, msgid_or_msg) -> None:
        """Send a message (or message id, built then) once on ``link`` after the current command's ACK."""
        self.deferred.append((link, msgid_or_msg))

    def after_command(self, link: Link, cmd, result: int) -> None:
        self._flush_deferred()

    def _flush_deferred(self) -> None:
        pending, self.deferred = self.deferred, []
        for link, what in pending:
            for m in self.telemetry.build(what) if isinstance(what, int) else [what]:
                link.send(m)

    def process_events(self) -> None:
        """Send what the vehicle queued: texts, reached items, home, mode and arming changes."""
        events, self.vehicle.events = self.vehicle.events, []
        heartbeat = False
        for kind, payload in events:
            if kind == "statustext":
                self.statustext(*payload)
            elif kind == "item_reached":
                self.broadcast(mavlink.MAVLink_mission_item_reached_message(int(payload)))
            elif kind == "home":  # HOME_POSITION and GPS_GLOBAL_ORIGIN, as AP_AHRS::set_home sends them
                home = self.telemetry.home_position()
                if home is not None:
                    self.broadcast(home)
                    self.broadcast(self.telemetry.gps_global_origin())
            elif kind == "mission_current":
                self.broadcast(self.telemetry.mission_current())
            elif kind in ("mode", "armed"):
                heartbeat = True
        if heartbeat:
            self.broadcast(self.telemetry.heartbeat())

    # -------------------------------------------------------------------------------- episodes
    def end_episode(self, outcome: str) -> None:
        p, w = self.plant, self.plant.world
        r = self.recorder
        goal_lat, goal_lon = self.origin.to_latlon(*w.goal_ne_m)
        start_lat, start_lon = self.origin.to_latlon(*w.start_ne_m)
        result = r.result(
            scenario=self.scenario.name, scenario_source=self.scenario.source, seed=p.seed, episode=p.episode,
            shortest_path_m=round(p.shortest_path_m(), 3), start_goal_distance_m=round(w.start_goal_distance_m, 3),
            goal_radius_m=float(w.goal_radius_m), goal_lat_deg=goal_lat, goal_lon_deg=goal_lon,
            start_lat_deg=start_lat, start_lon_deg=start_lon,
            origin={"lat_deg": self.origin.lat_deg, "lon_deg": self.origin.lon_deg, "alt_m": self.origin.alt_m},
            final_ne_m=[round(float(x), 3) for x in p.position_ne_m],
            final_distance_to_goal_m=round(p.distance_to_goal_m, 3),
            wall_time_s=round(time.monotonic() - self.boot_wall, 3),
        )
        texts = {"success": (5, f"SIM: goal reached: {r.steps} steps, {r.sailed_m:.0f} m sailed"),
                 "collision": (2, f"SIM: collision after {r.steps} steps at {p.position_ne_m[0]:.0f} "
                                  f"{p.position_ne_m[1]:.0f}"),
                 "timeout": (4, f"SIM: timeout after {r.steps} steps, {p.distance_to_goal_m:.0f} m to goal")}
        log.info("episode %d ended: %s (steps %d, sailed %.1f m, closest %.1f m, switches %d)", p.episode,
                 outcome, r.steps, r.sailed_m, r.closest_m, r.switches)
        self.statustext(*texts[outcome])
        summary = {k: v for k, v in result.items() if k != "trajectory"}
        self.history.append(summary)
        if self.cfg.result_json:
            write_json(self.cfg.result_json, {**result, "episodes": self.history})
            log.info("result written to %s", self.cfg.result_json)
        if outcome == "collision":
            p.moored = True  # aground: the hull stays where it hit
        if self.cfg.on_end == "restart" and (self.cfg.max_episodes is None or len(self.history) < self.cfg.max_episodes):
            self.restart_episode()
        else:
            self.vehicle.set_mode(vh.HOLD, f"episode {outcome}")
            self.process_events()
            if self.cfg.on_end == "restart":
                log.info("max_episodes reached; holding")

    def restart_episode(self) -> None:
        """Disarm, load the next map (seed + 1), reset home and the goal mission."""
        v = self.vehicle
        v.disarm(force=True)
        self.rc.clear_overrides()
        self.plant.new_episode(self.plant.episode + 1)
        self.recorder = self._new_recorder()
        v.set_home(tuple(self.plant.world.start_ne_m))
        if v.mode not in (vh.MANUAL, vh.HOLD):
            v.set_mode(vh.HOLD, "new episode")
        if self.params["SIM_GOAL_MISSION"] and not self.cfg.mission_path:
            self.missions.replace(ms.MISSION, self.goal_mission())
            v.mission_changed()
        self.process_events()
        self.statustext(6, f"SIM: episode {self.plant.episode} (seed {self.plant.seed}) ready")

    # -------------------------------------------------------------------------------- messages
    def route(self, link: Link, msg) -> bool:
        """Learn where the sender lives, forward what is not only ours; True if the message is for us."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src != (self.sysid, self.compid):
            self.routes[src] = link
        tsys = int(getattr(msg, "target_system", 0) or 0)
        tcomp = int(getattr(msg, "target_component", 0) or 0)
        if len(self.links.links) > 1 and not (tsys == self.sysid and tcomp == self.compid):
            dests = set()
            if tsys == 0:
                dests = {l for l in self.links.links if l is not link and l.peer_seen}
            else:
                dests = {l for (s, c), l in self.routes.items()
                         if s == tsys and (tcomp == 0 or c == tcomp) and l is not link}
            if dests:
                raw = bytes(msg.get_msgbuf())
                for l in dests:
                    l.queue(raw)
        return tsys in (0, self.sysid) and tcomp in (0, self.compid)

    def handle(self, link: Link, msg) -> None:
        kind = msg.get_type()
        if not link.peer_seen:
            link.peer_seen = True
            log.info("%s: first message from %d/%d (%s)", link, msg.get_srcSystem(), msg.get_srcComponent(), kind)
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() in (self.compid, LIDAR_COMPID):
            return  # our own echo
        if self.signing is not None and not msg.get_signed() and kind not in UNSIGNED_OK:
            self._refuse_unsigned(link, msg)
            return  # dropped like a bad frame: not handled, not routed, not acknowledged
        try:
            if not self.route(link, msg):
                return
            handler = self._handlers.get(kind)
            if handler is not None:
                handler(self, link, msg)
            elif kind.startswith("MISSION_"):
                self._on_mission(link, msg)
        except Exception:
            log.exception("%s: error handling %s from %d/%d; ignored", link, kind, msg.get_srcSystem(),
                          msg.get_srcComponent())
        self.process_events()
        self._flush_deferred()

    def _refuse_unsigned(self, link: Link, msg) -> None:
        """Count an unsigned (or wrongly signed) message; one log line per kind, then every 10 s at most."""
        kind = msg.get_type()
        entry = self._refused.setdefault(kind, [0, 0, -math.inf])
        entry[0] += 1
        now = time.monotonic()
        if now - entry[2] >= 10.0:
            how = "with a bad signature" if msg._header.incompat_flags & 0x01 else "unsigned"
            log.warning("%s: refused %s %s from %d/%d: signing is on (--signing-key) and it is not signed with "
                        "our key (%d refused, %d since the last report)", link, how, kind, msg.get_srcSystem(),
                        msg.get_srcComponent(), entry[0], entry[0] - entry[1])
            entry[1], entry[2] = entry[0], now

    # params
    def _param_value(self, name: str, index: int | None = None):
        """PARAM_VALUE of ``name``; a reply to PARAM_SET or to a read by name carries index 65535 (ArduPilot
        sends −1)."""
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), self.params[name], self.params.type_of(name),
                                                   len(self.params), self.params.index(name) if index is None else index)

    def _send_params(self) -> None:
        for link in self.links.links:
            if link.param_queue:
                batch, link.param_queue = link.param_queue[:PARAMS_PER_ITERATION], link.param_queue[PARAMS_PER_ITERATION:]
                for i in batch:
                    link.send(self._param_value(self.params.names[i]))

    def _on_param_request_list(self, link: Link, msg) -> None:
        for m in self.telemetry.banner():
            link.send(m)
        link.param_queue = list(range(len(self.params)))
        log.info("%s: parameter list requested by %d/%d (%d parameters)", link, msg.get_srcSystem(),
                 msg.get_srcComponent(), len(self.params))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, (bytes, bytearray)):
            raw = raw.decode("latin-1")
        return str(raw).split("\x00", 1)[0].strip().upper()

    def _on_param_request_read(self, link: Link, msg) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index < len(self.params):
                link.send(self._param_value(self.params.names[index]))
            return
        name = self._param_name(msg.param_id)
        if name in self.params:
            link.send(self._param_value(name, 65535))  # GCS_Param.cpp copies the request's index (−1) back
        else:
            log.info("%s: PARAM_REQUEST_READ of unknown parameter %r ignored", link, name)

    def _on_param_set(self, link: Link, msg) -> None:
        name = self._param_name(msg.param_id)
        if name not in self.params:
            log.info("%s: PARAM_SET of unknown parameter %r ignored", link, name)
            return
        value = float(msg.param_value)
        try:
            held = self.params.set(name, value)
        except ValueError as exc:
            log.warning("%s: PARAM_SET %s refused: %s", link, name, exc)
            held = self.params[name]
        except OSError as exc:
            held = self.params[name]
            log.error("could not save parameters to %s: %s", self.params.path, exc)
        else:
            log.info("param %s = %s (from %d/%d%s)", name, held, msg.get_srcSystem(), msg.get_srcComponent(),
                     f", saved to {self.params.path}" if self.params.path else "")
        self.broadcast(self._param_value(name, 65535))

    # commands and modes
    def _on_command(self, link: Link, msg) -> None:
        self.commands.handle(link, msg)

    def _on_set_mode(self, link: Link, msg) -> None:
        self.commands.handle_set_mode(link, msg)

    def _on_rc_override(self, link: Link, msg) -> None:
        sysid = msg.get_srcSystem()
        if sysid != int(self.params["SYSID_MYGCS"]):
            if sysid not in self._ignored_rc_from:
                self._ignored_rc_from.add(sysid)
                log.warning("%s: RC_CHANNELS_OVERRIDE from sysid %d ignored: SYSID_MYGCS is %d", link, sysid,
                            int(self.params["SYSID_MYGCS"]))
            return
        if int(self.params["RC_OPTIONS"]) & RC_OPTIONS_IGNORE_OVERRIDES:  # rc().ignore_overrides(), GCS_Common.cpp
            if not self._rc_options_warned:
                self._rc_options_warned = True
                log.warning("%s: RC_CHANNELS_OVERRIDE ignored: RC_OPTIONS has bit 1 (ignore MAVLink overrides)", link)
            return
        fields = [int(getattr(msg, f"chan{i}_raw", 0)) for i in range(1, 19)]
        self.rc.apply_override(fields, self.t)

    @staticmethod
    def _rate_params(channel: int | None, stream_ids) -> dict[int, str]:
        """Stream id → the SRn_ parameter holding its rate on ``channel``; none beyond SR6_ (or no channel)."""
        if channel is None or channel >= streams.SR_CHANNELS:
            return {}
        return {sid: streams.rate_param(channel, sid) for sid in stream_ids}

    def _stream_rates(self, channel: int) -> dict[int, float]:
        """Group rates (stream id → Hz) a new link on ``channel`` starts with: its SRn_ parameters."""
        return {sid: self.params[name] for sid, name in self._rate_params(channel, streams.SR_SUFFIX).items()}

    def _on_request_data_stream(self, link: Link, msg) -> None:
        stream_id = int(msg.req_stream_id)
        rate_hz = streams.request_rate_hz(msg.req_message_rate, msg.start_stop)
        if rate_hz is None:
            log.info("%s: REQUEST_DATA_STREAM with start_stop %d ignored (0 stops, 1 starts)", link, msg.start_stop)
            return
        changed = link.streams.request_data_stream(stream_id, rate_hz, self.clock_s)
        log.info("%s: data stream %d %s at %g Hz (%d messages)", link, stream_id,
                 "started" if rate_hz else "stopped", rate_hz, len(changed))
        names = self._rate_params(link.channel, streams.data_stream_ids(stream_id)).values()
        try:  # Rover persists stream rates (GCS_MAVLINK_Rover::persist_streamrates)
            self.params.set_and_save_if_changed({name: rate_hz for name in names})
        except OSError as exc:
            log.error("could not save parameters to %s: %s", self.params.path, exc)

    def _on_heartbeat(self, link: Link, msg) -> None:
        pass  # routes are learnt in route(); GCS failsafe is not simulated

    def _on_timesync(self, link: Link, msg) -> None:
        if msg.tc1 == 0:
            link.send(mavlink.MAVLink_timesync_message(int(self.clock_s * 1e9), msg.ts1))

    def _on_mission_set_current(self, link: Link, msg) -> None:
        """GCS_MAVLINK::handle_mission_set_current: MISSION_CURRENT with the asked seq, on the asking link
        (some ground stations take that echo as the acknowledgement, seq 0 too); nothing on failure."""
        if self.vehicle.set_mission_current(int(msg.seq)):
            link.send(self.telemetry.mission_current(int(msg.seq)))
            self.process_events()

    def _on_mission(self, link: Link, msg) -> None:
        kind = msg.get_type()
        if kind in ("MISSION_ITEM", "MISSION_ITEM_INT") and int(msg.current) == 2 and \
                int(getattr(msg, "mission_type", 0)) == ms.MISSION:
            # GCS_MAVLINK::handle_mission_item (GCS_Common.cpp): a guided goto is decoded as a mission item
            # (AP_Mission::mavlink_int_to_mission_cmd) and refused with its result, without moving; ERROR
            # outside GUIDED. It is a goto whether or not an upload runs, and leaves the upload alone.
            item = ms.MissionItem.from_msg(msg)
            result = ms.validate_item(item, guided=True)
            if result == mavlink.MAV_MISSION_ACCEPTED and \
                    not self.vehicle.set_guided_target(self.origin.from_latlon_e7(item.x, item.y)):
                result = mavlink.MAV_MISSION_ERROR
            link.send(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result))
            return
        self.protocol.handle(link, msg, time.monotonic())

    def _on_position_target_global(self, link: Link, msg) -> None:
        if int(msg.type_mask) & 0x7 == 0x7:
            return  # position ignored: velocity/attitude targets are not simulated
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if -90 <= lat <= 90 and -180 <= lon <= 180:
            self.vehicle.set_guided_target(self.origin.to_ne(lat, lon))

    def _on_position_target_local(self, link: Link, msg) -> None:
        if int(msg.type_mask) & 0x7 == 0x7 or not (math.isfinite(msg.x) and math.isfinite(msg.y)):
            return
        frame, x, y = int(msg.coordinate_frame), float(msg.x), float(msg.y)
        pos, psi = self.plant.position_ne_m, self.plant.heading_rad
        if frame == mavlink.MAV_FRAME_LOCAL_NED:
            target = (x, y)
        elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            target = (pos[0] + x, pos[1] + y)
        elif frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
            c, s = np.cos(psi), np.sin(psi)
            target = (pos[0] + c * x - s * y, pos[1] + s * x + c * y)
        else:
            return
        self.vehicle.set_guided_target(target)

    def _on_setup_signing(self, link: Link, msg) -> None:
        """SETUP_SIGNING (MAVProxy's ``signing setup``), as GCS_MAVLINK::handle_setup_signing: from now on the
        key signs and checks every link; the all-zero key turns signing off. Once keyed, only a frame signed
        with the key in force gets here (unsigned ones are refused first). It lasts until the simulator stops;
        ``--signing-key FILE`` starts it keyed."""
        key = bytes(msg.secret_key)
        self.signing = Signing(key) if any(key) else None
        if self.signing is not None:
            self.signing.timestamp = max(self.signing.timestamp, int(msg.initial_timestamp))
        self.links.set_signing(self.signing)
        log.warning("%s: signing %s by SETUP_SIGNING from %d/%d", link, "on" if self.signing else "off",
                    msg.get_srcSystem(), msg.get_srcComponent())

    def _on_file_transfer(self, link: Link, msg) -> None:
        payload = ftp.reply_payload(bytes(msg.payload))
        if payload is not None:
            link.send(mavlink.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                                     list(payload)))

    _handlers = {
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "SET_MODE": _on_set_mode,
        "RC_CHANNELS_OVERRIDE": _on_rc_override,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
        "HEARTBEAT": _on_heartbeat,
        "TIMESYNC": _on_timesync,
        "MISSION_SET_CURRENT": _on_mission_set_current,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_position_target_global,
        "SET_POSITION_TARGET_LOCAL_NED": _on_position_target_local,
        "SETUP_SIGNING": _on_setup_signing,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer,
    }


def install_signal_handlers(sim: RoverSitl) -> None:
    signal.signal(signal.SIGTERM, sim.stop)
    signal.signal(signal.SIGINT, sim.stop)
