"""``uanoa-companion``: run the companion against a vehicle (real autopilot or the bundled simulator).

    uanoa-companion --connect tcp:127.0.0.1:5760 --policy uanoa --arm
    uanoa-companion --connect /dev/ttyAMA0,921600 --policy uanoa          # on the boat

The loop: receive with a timeout up to the next timed action, hand the message to the core, run
the timed work. Whatever ends the process (Ctrl-C, SIGTERM, SIGHUP, an exception), the ``finally``
block releases the RC channels.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import logging.handlers
import signal
import sys

from companion.clock import Clock
from companion.controller import Companion, CompanionConfig
from companion.help_format import (DefaultsHelpFormatter, baud_rate, mavlink_id, positive_float, stale_seconds,
                                   throttle_percent)
from companion.link import MavlinkLink, connection_problem
from companion.perception import FanConfig
from companion.policy_runtime import POLICY_NAMES, PolicyLoadError, PolicyRuntime, load_policy, policy_fan
from companion.protocol import MAV_COMP_ID_ONBOARD_COMPUTER
from sim.atomic_file import write_text_atomic
from sim.cli_paths import output_file, output_folder
from sim.mavlink.signing import SigningKeyError, load_key

log = logging.getLogger("companion")
MAX_WAIT_S = 0.02
"""Longest receive wait (vehicle seconds) between two passes of the timed work."""
MAX_BACKLOG_MESSAGES = 200
"""Most messages handled in one pass before the timed work runs again: about 4 vehicle seconds of the
streams the companion takes in (``companion.controller.STREAMS_HZ``, 37 Hz in all, and the fan's
OBSTACLE_DISTANCE at 10 Hz)."""
LOG_FILE_BYTES, LOG_FILE_BACKUPS = 20_000_000, 4
"""companion.log rolls over at 20 MB and keeps 4 old files (companion.log.1 …): at most 100 MB on a boat's SD
card, about three days of DEBUG lines."""
PAUSE_DETECT_WALL_S = 0.05
"""A pass that ends this many wall seconds after its receive wait should have: the process, or the whole
machine with the vehicle on it (SITL), stood still."""


def parse_latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from None
    if not (-90 < lat < 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"{text!r} is not a latitude,longitude pair")
    return lat, lon


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uanoa-companion", description=__doc__.split("\n\n")[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--connect", required=True,
                   help="pymavlink connection string: tcp:HOST:PORT, udpin:0.0.0.0:PORT, udpout:HOST:PORT, "
                        "/dev/ttyUSB0,921600")
    p.add_argument("--policy", choices=POLICY_NAMES, default="uanoa", help="which policy steers")
    p.add_argument("--checkpoint", help="checkpoint for uanoa/dqn (default: policies/pretrained/{policy}.pt)")
    p.add_argument("--goal", type=parse_latlon, metavar="LAT,LON",
                   help="sail to this point instead of the vehicle's mission")
    p.add_argument("--arm", action="store_true", help="set MANUAL and arm the vehicle once everything is ready")
    p.add_argument("--sysid", type=mavlink_id, default=None,
                   help="sysid to send as (default: the vehicle's SYSID_MYGCS, the only sysid whose RC "
                        "overrides it obeys)")
    p.add_argument("--baud", type=baud_rate, default=921600, help="serial baud rate when not given in --connect")
    p.add_argument("--wp-radius", type=positive_float, default=10.0, help="waypoint acceptance radius (m) when the "
                                                                "mission item gives none")
    p.add_argument("--time-scale", type=positive_float, default=None,
                   help="vehicle seconds per wall second (default: the vehicle's SIM_SPEEDUP, else 1)")
    p.add_argument("--max-range", type=positive_float, default=None,
                   help="range (m) beyond which a return reads 'nothing seen' (default: the range the "
                        f"checkpoint was trained with, else {FanConfig.max_range_m:g})")
    p.add_argument("--seed", type=int, default=0, help="seed of the random policy")
    p.add_argument("--cruise-throttle", type=throttle_percent, default=None, metavar="PCT",
                   help="throttle (%%) to hold while steering (default: the vehicle's CRUISE_THROTTLE)")
    p.add_argument("--sensor-stale", type=stale_seconds, default=None, metavar="S",
                   help="rangefinder age (s) that triggers the failsafe (default: 0.5, or against a simulator "
                        "at SIM_SPEEDUP k, and without --position-stale, 0.15 s of wall time if longer)")
    p.add_argument("--position-stale", type=stale_seconds, default=None, metavar="S",
                   help="position age (s) that triggers the failsafe (default: 0.5, widened against a simulator "
                        "as --sensor-stale's when neither is given)")
    p.add_argument("--compid", type=mavlink_id, default=MAV_COMP_ID_ONBOARD_COMPUTER, help="component id to send as")
    p.add_argument("--target-system", type=mavlink_id, default=None,
                   help="sysid of the vehicle to steer (default: the first autopilot heard)")
    p.add_argument("--target-component", type=mavlink_id, default=None, help="compid of the vehicle's autopilot")
    p.add_argument("--dry-run", action="store_true",
                   help="decide and report (STATUSTEXT, NAMED_VALUE_FLOAT) but send no RC override, mode or arm command")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing: sign every message with the key in FILE (32 raw bytes, or a passphrase "
                        "line hashed with SHA-256 as MAVProxy does); the vehicle must have the same key")
    p.add_argument("--require-signing", action="store_true",
                   help="with --signing-key: ignore every unsigned or wrongly signed message from the link")
    p.add_argument("--log-dir", type=output_folder, default=None, help="also write the log to DIR/companion.log")
    p.add_argument("--stats-json", type=output_file(), metavar="FILE",
                   help="at exit, write counters and decision latencies here")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


class _Terminate(BaseException):
    """Raised by the signal handler so that ``finally`` runs (SIGTERM, SIGHUP)."""


def _on_signal(signum, frame) -> None:
    raise _Terminate(signal.Signals(signum).name)


def run(companion: Companion, link, clock, max_wait_s: float = MAX_WAIT_S, max_passes: int | None = None) -> None:
    """The event loop (until interrupted, or for ``max_passes`` passes). Each pass handles every message
    already received before the timed work, so a process that was paused (a loaded onboard computer)
    catches up on the frames that arrived meanwhile before it judges them stale. When the vehicle stood
    still too (the whole machine paused under SITL), nothing new has arrived yet: the pass then waits for
    the next rangefinder frame and position, for up to the longer stale limit, and counts the heartbeat's
    silence from after the pause (``Companion.recover_from_pause``). Every read of the clock is held
    against the one before it, so a pause is seen wherever in the pass it fell: in the wait, amid the
    backlog or in the timed work."""
    passes = 0
    last_s = clock.now()
    while max_passes is None or passes < max_passes:
        passes += 1
        wait = min(max(companion.next_event_s() - last_s, 0.0), max_wait_s)
        due_s = last_s + wait  # the receive returns by then, unless the process stood still in it
        stood_still_from_s = _handle_received(companion, link, clock, link.recv(clock.to_wall_s(wait)), due_s)
        last_s = _after_pause(companion, clock, due_s if stood_still_from_s is None else stood_still_from_s)
        companion.tick(last_s)
        last_s = _after_pause(companion, clock, last_s)


def _after_pause(companion: Companion, clock, expected_s: float) -> float:
    """The clock's time (vehicle s), once the companion has recovered where the loop stood still past
    ``expected_s``, the time this read was due."""
    now = clock.now()
    late_s = now - expected_s
    if companion.engaged and clock.to_wall_s(late_s) > PAUSE_DETECT_WALL_S:
        log.info("the loop stood still for %.2f s (vehicle time); waiting for a new fan and position", late_s)
        companion.recover_from_pause(late_s, expected_s, MAX_BACKLOG_MESSAGES)
        now = clock.now()
    return now


def _handle_received(companion: Companion, link, clock, msg, due_s: float) -> float | None:
    """Handle ``msg`` and every message already waiting behind it (at most ``MAX_BACKLOG_MESSAGES``), each
    judged at the clock's time as it is taken up. ``due_s``: the time (vehicle s) by which ``msg`` was in
    hand. Where the process stood still before a message was taken up (in the receive, or in the handling
    of the one before), that message came before the pause: it is judged at the time the pause began, the
    rest are left for after the recovery, and that time is returned; else None."""
    for _ in range(MAX_BACKLOG_MESSAGES):
        if msg is None:
            return None
        now = clock.now()
        if clock.to_wall_s(now - due_s) > PAUSE_DETECT_WALL_S:
            companion.handle(msg, due_s)
            return due_s
        companion.handle(msg, now)
        due_s = now
        msg = link.recv(0.0)
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.require_signing and not args.signing_key:
        parser.error("--require-signing needs --signing-key FILE")
    problem = connection_problem(args.connect)
    if problem:
        parser.error(f"--connect: {problem}")
    handlers: list[logging.Handler] = [logging.StreamHandler()]
    if args.log_dir:
        args.log_dir.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.handlers.RotatingFileHandler(args.log_dir / "companion.log", maxBytes=LOG_FILE_BYTES,
                                                             backupCount=LOG_FILE_BACKUPS))
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        handlers=handlers)
    try:
        key = load_key(args.signing_key) if args.signing_key else None
    except SigningKeyError as exc:
        log.error("%s", exc)
        return 2
    try:
        policy = load_policy(args.policy, args.checkpoint, args.seed)
    except PolicyLoadError as exc:
        log.error("%s", exc)
        return 2
    fan = policy_fan(policy, args.max_range)
    cfg = CompanionConfig(goal_latlon=args.goal, arm=args.arm, sysid=args.sysid, wp_radius_m=args.wp_radius,
                          time_scale=args.time_scale, fan=fan,
                          sensor_stale_s=args.sensor_stale or CompanionConfig.sensor_stale_s,
                          position_stale_s=args.position_stale or CompanionConfig.position_stale_s,
                          stale_follows_speedup=args.sensor_stale is None and args.position_stale is None,
                          cruise_throttle_pct=args.cruise_throttle, dry_run=args.dry_run, compid=args.compid,
                          target_system=args.target_system, target_component=args.target_component)
    clock = Clock(args.time_scale or 1.0)
    link = MavlinkLink(args.connect, args.sysid or 255, args.compid, baud=args.baud, signing_key=key,
                       require_signing=args.require_signing)
    companion = Companion(cfg, link, clock, PolicyRuntime(policy, cfg.fan))
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack to stderr
    log.info("companion up: policy %s, link %s%s%s; stale limits: fan %g s, position %g s", args.policy,
             args.connect, " (dry run)" if args.dry_run else "",
             (", signed, unsigned input ignored" if args.require_signing else ", signed") if key else "",
             cfg.sensor_stale_s, cfg.position_stale_s)
    if args.dry_run and args.arm:
        log.warning("--arm does nothing with --dry-run, which sends no command: arm the boat from the radio or "
                    "the ground station and the companion will decide and report")
    code = 0
    try:
        run(companion, link, clock)
    except (KeyboardInterrupt, _Terminate) as exc:
        log.info("stopping (%s)", type(exc).__name__ if isinstance(exc, KeyboardInterrupt) else exc)
    except Exception:
        log.exception("companion failed")
        code = 1
    finally:
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)  # let the release go out whole
        try:
            companion.shutdown("companion failed" if code else "exiting", hold=code != 0)
        except Exception:  # noqa: BLE001 - the link itself may be what failed
            log.exception("could not release the channels")
        link.close()
        stats = companion.stats()
        if stats["latency_ms"]:
            lat = stats["latency_ms"]
            log.info("%d decisions; sensor frame in -> override out: p50 %.2f ms, p99 %.2f ms, max %.2f ms",
                     stats["decisions"], lat["p50"], lat["p99"], lat["max"])
        if args.stats_json:
            write_text_atomic(args.stats_json, json.dumps(stats, indent=1))
        log.info("companion stopped (exit status %d)", code)
    return code


if __name__ == "__main__":
    sys.exit(main())
