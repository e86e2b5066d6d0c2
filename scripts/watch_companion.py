"""Watch the companion from the ground: its STATUSTEXT lines and its per-decision NAMED_VALUE_FLOATs.

MAVProxy shows only the messages of the vehicle it locked onto (sysid 1, compid 1), and the companion
sends as the ground-station sysid the autopilot obeys (SYSID_MYGCS, 255 by default) with compid 191,
so its ``UANOA:`` lines do not appear there. This listener prints every STATUSTEXT of the link with its
source, and the companion's ``rudder`` (deg) and ``near_rng`` (m) values at most every ``--every`` s.
It sends a ground-station HEARTBEAT each second: an autopilot (ArduPilot, and the simulator) forwards
other components' messages only to links it has heard from.

    .venv/bin/python scripts/watch_companion.py --connect udpin:0.0.0.0:14550      # the demo's UDP output
    .venv/bin/python scripts/watch_companion.py --connect tcp:127.0.0.1:5763 --seconds 60
"""

from __future__ import annotations

import argparse
import time

from pymavlink import mavutil

from companion.link import connection_problem

GCS_SYSID, GCS_COMPID = 255, 190  # a ground station's ids (MAV_COMP_ID_MISSIONPLANNER)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink connection string")
    ap.add_argument("--seconds", type=float, default=0.0, help="stop after this long (default 0: until Ctrl-C)")
    ap.add_argument("--every", type=float, default=1.0, help="print the companion's values at most this often (s)")
    args = ap.parse_args(argv)
    problem = connection_problem(args.connect)
    if problem:
        ap.error(f"--connect {args.connect}: {problem}")
    conn = mavutil.mavlink_connection(args.connect, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                      dialect="ardupilotmega", autoreconnect=True)
    end = time.monotonic() + args.seconds if args.seconds > 0 else float("inf")
    next_hb = printed_at = 0.0
    values: dict[str, float] = {}
    try:
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            msg = conn.recv_match(type=["STATUSTEXT", "NAMED_VALUE_FLOAT"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            source = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
            if msg.get_type() == "STATUSTEXT":
                print(f"{time.strftime('%H:%M:%S')} {source} {msg.text}", flush=True)
                continue
            values[msg.name] = msg.value
            if now - printed_at >= args.every:
                printed_at = now
                print(f"{time.strftime('%H:%M:%S')} {source} "
                      + " ".join(f"{name} {value:.1f}" for name, value in sorted(values.items())), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
