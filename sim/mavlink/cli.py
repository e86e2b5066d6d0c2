"""``uanoa-sim``: run the boat simulator as an ArduPilot-Rover-like MAVLink vehicle (SITL).

Example::

    uanoa-sim --scenario primary --seed 3 --master tcp:0.0.0.0:5760 --out udp:127.0.0.1:14550 \\
              --speedup 5 --params sitl.parm --result-json result.json

Then connect a ground station (``mavproxy.py --master tcp:127.0.0.1:5760``, QGroundControl on UDP
14550) or the companion.
"""

from __future__ import annotations

import argparse
import faulthandler
import logging
import signal
import sys

from sim.mavlink.autopilot import DEFAULT_MASTERS, RoverSitl, SitlConfig, install_signal_handlers
from sim.mavlink.signing import SigningKeyError
from sim.cli_paths import output_file
from sim.scenario import ScenarioError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uanoa-sim", description="Run the boat simulator as an ArduPilot Rover "
                                "(boat frame) MAVLink vehicle for SITL: ground stations and the companion connect "
                                "over TCP (and UDP).")
    p.add_argument("--scenario", default="primary", help="shipped scenario name or path of a .toml file (default: primary)")
    p.add_argument("--seed", type=int, default=0,
                   help="map seed: the map equals USVNavEnv.reset(seed=SEED)'s; episode k uses SEED + k (default: 0)")
    p.add_argument("--master", action="append", metavar="ENDPOINT",
                   help=f"listening endpoint, repeatable: tcp:HOST:PORT or udpin:HOST:PORT "
                        f"(default: {' '.join(DEFAULT_MASTERS)}, like ArduPilot SITL)")
    p.add_argument("--out", action="append", default=[], metavar="ENDPOINT",
                   help="output to a ground station, repeatable: udp:HOST:PORT")
    p.add_argument("--speedup", type=float, default=None,
                   help="simulation speed over real time (default: SIM_SPEEDUP parameter, 1)")
    p.add_argument("--params", default=None, metavar="FILE",
                   help="parameter file (ArduPilot .parm): loaded at start, rewritten on every PARAM_SET")
    p.add_argument("--wipe", action="store_true", help="ignore the values in --params (start from defaults)")
    p.add_argument("--result-json", type=output_file(), default=None, metavar="FILE",
                   help="write the episode result here")
    p.add_argument("--on-end", choices=("hold", "restart"), default="hold",
                   help="after goal/collision/timeout: hold (default), or restart with the next map")
    p.add_argument("--max-episodes", type=int, default=None, help="with --on-end restart: stop restarting after N")
    p.add_argument("--home", default=None, metavar="LAT,LON[,ALT]",
                   help="latitude, longitude (deg) and altitude (m) of the world's local origin (0, 0) "
                        "(default: SIM_OPOS_* parameters, Trondheimsfjord)")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="QGC WPL 110 waypoint file loaded as the mission (default: home + scenario goal)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: key file (32 raw bytes, or a passphrase line hashed with SHA-256 as "
                        "MAVProxy does). Everything sent is signed; unsigned RC overrides, commands, mode, "
                        "parameter and mission messages are refused (heartbeats and radio status pass)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger("uanoa-sim")
    if args.speedup is not None and not args.speedup > 0:
        log.error("--speedup must be positive")
        return 2
    if args.seed < 0:
        log.error("--seed must be 0 or more")
        return 2
    if args.max_episodes is not None and (args.max_episodes < 1 or args.on_end != "restart"):
        log.error("--max-episodes N (N at least 1) limits the restarts of --on-end restart; give both, or neither")
        return 2
    cfg = SitlConfig(scenario=args.scenario, seed=args.seed, masters=tuple(args.master or DEFAULT_MASTERS),
                     outs=tuple(args.out), speedup=args.speedup, params_path=args.params,
                     result_json=args.result_json, on_end=args.on_end, home=args.home, mission_path=args.mission,
                     wipe=args.wipe, max_episodes=args.max_episodes, signing_key=args.signing_key)
    try:
        sim = RoverSitl(cfg)
        sim.start()
    except (ScenarioError, SigningKeyError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    install_signal_handlers(sim)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack to the log
    sim.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
