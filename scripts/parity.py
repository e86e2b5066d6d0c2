"""Parity of the policy over MAVLink and inside the simulator: ``uanoa-sitl`` against ``uanoa-eval``.

Runs the same policy on the same scenario and seeds both ways and prints both success rates, their
difference, and the episode-by-episode agreement (the maps, currents and wave strengths of seed s are
the same both ways; sensor noise and timing are not, so marginal episodes can go either way).

    .venv/bin/python scripts/parity.py --scenario primary --episodes 100 --jobs 2 --json out/parity.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion import sitl  # noqa: E402
from policies.evaluate import evaluate_policy  # noqa: E402
from policies.registry import POLICY_NAMES, make_policy  # noqa: E402


def paired_table(eval_eps: list[dict], sitl_eps: list[dict]) -> dict:
    """Outcome agreement of two runs over the same seeds (dicts with ``seed`` and ``outcome``)."""
    by_seed = {e["seed"]: e["outcome"] for e in eval_eps}
    pairs = [(by_seed[s["seed"]], s.get("outcome")) for s in sitl_eps if s["seed"] in by_seed]
    both = sum(a == "success" and b == "success" for a, b in pairs)
    only_eval = sum(a == "success" and b != "success" for a, b in pairs)
    only_sitl = sum(a != "success" and b == "success" for a, b in pairs)
    differ = [s["seed"] for s in sitl_eps if s["seed"] in by_seed and by_seed[s["seed"]] != s.get("outcome")]
    return {"pairs": len(pairs), "same_outcome": sum(a == b for a, b in pairs), "success_both": both,
            "success_only_eval": only_eval, "success_only_sitl": only_sitl, "seeds_that_differ": differ}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="primary")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", choices=POLICY_NAMES, default="uanoa")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--jobs", type=int, default=2, help="SITL episodes at once (each is two processes)")
    ap.add_argument("--json", default=None, help="write both runs' metrics and the paired table here")
    args = ap.parse_args(argv)

    t0 = time.monotonic()
    ev = evaluate_policy(make_policy(args.policy, args.checkpoint), args.scenario, args.episodes, args.seed)
    eval_s = time.monotonic() - t0
    print(f"uanoa-eval: success {ev['success_rate']:.3f} ({eval_s:.0f} s)", flush=True)
    cfg = sitl.SitlConfig(args.scenario, episodes=args.episodes, seed=args.seed, speedup=args.speedup,
                          policy=args.policy, checkpoint=args.checkpoint, jobs=args.jobs)
    st = sitl.run(cfg)
    print(f"uanoa-sitl: success {st['success_rate']:.3f} ({st['wall_s']:.0f} s, {st['n_errors']} errors, "
          f"{st['n_failsafed']} failsafed)")
    table = paired_table(ev["episodes"], st["episodes"])
    diff = st["success_rate"] - ev["success_rate"]
    # Paired standard error of the difference of two success rates over the same seeds.
    d = np.array([(s.get("outcome") == "success") - (e["outcome"] == "success")
                  for e, s in zip(sorted(ev["episodes"], key=lambda r: r["seed"]),
                                  sorted(st["episodes"], key=lambda r: r["seed"]))], dtype=float)
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    print(f"difference sitl - eval: {100 * diff:+.1f} points (paired s.e. {100 * se:.1f}); "
          f"same outcome in {table['same_outcome']}/{table['pairs']} episodes; success only in eval "
          f"{table['success_only_eval']}, only in sitl {table['success_only_sitl']}")
    print(f"seeds whose outcome differs (replay one with uanoa-sitl --seed S --episodes 1): {table['seeds_that_differ']}")
    if args.json:
        out = {"scenario": args.scenario, "episodes": args.episodes, "seed": args.seed, "policy": args.policy,
               "eval": {k: v for k, v in ev.items() if k != "episodes"},
               "sitl": {k: v for k, v in st.items() if k != "episodes"},
               "difference_points": round(100 * diff, 2), "paired_se_points": round(100 * se, 2), **table}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
