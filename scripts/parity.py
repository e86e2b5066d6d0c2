"""Parity of the policy over MAVLink and inside the simulator: ``uanoa-sitl`` against ``uanoa-eval``.

Runs the same policy on the same scenario and seeds both ways and prints both success rates, their
difference, and the episode-by-episode agreement (the maps, currents and wave strengths of seed s are
the same both ways; sensor noise and timing are not, so marginal episodes can go either way).

    .venv/bin/python scripts/parity.py --scenario primary --episodes 100 --jobs 2 --json out/parity.json
    .venv/bin/python scripts/parity.py --scenario primary,medium,advanced --episodes 100 --jobs 1 \\
        --markdown docs/PARITY.md
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion import sitl  # noqa: E402
from policies.evaluate import default_map_workers, evaluate_policy  # noqa: E402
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


def compare(scenario: str, args: argparse.Namespace) -> dict:
    """Both runs of ``scenario`` over the same seeds, their difference and the paired table; prints them."""
    t0 = time.monotonic()
    maps: dict = {}  # drawn once, for the runs with the noise drawn anew too
    ev = evaluate_policy(make_policy(args.policy, args.checkpoint), scenario, args.episodes, args.seed, maps,
                         map_workers=default_map_workers())
    eval_s = time.monotonic() - t0
    print(f"{scenario}: uanoa-eval success {ev['success_rate']:.3f} ({eval_s:.0f} s)", flush=True)
    cfg = sitl.SitlConfig(scenario, episodes=args.episodes, seed=args.seed, speedup=args.speedup,
                          policy=args.policy, checkpoint=args.checkpoint, jobs=args.jobs)
    st = sitl.run(cfg)
    print(f"{scenario}: uanoa-sitl success {st['success_rate']:.3f} ({st['wall_s']:.0f} s, {st['n_errors']} errors, "
          f"{st['n_failsafed']} failsafed)")
    table = paired_table(ev["episodes"], st["episodes"])
    diff = st["success_rate"] - ev["success_rate"]
    # Paired standard error of the difference of two success rates over the same seeds.
    d = np.array([(s.get("outcome") == "success") - (e["outcome"] == "success")
                  for e, s in zip(sorted(ev["episodes"], key=lambda r: r["seed"]),
                                  sorted(st["episodes"], key=lambda r: r["seed"]))], dtype=float)
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    print(f"{scenario}: difference sitl - eval {100 * diff:+.1f} points (paired s.e. {100 * se:.1f}); "
          f"same outcome in {table['same_outcome']}/{table['pairs']} episodes; success only in eval "
          f"{table['success_only_eval']}, only in sitl {table['success_only_sitl']}")
    print(f"{scenario}: seeds whose outcome differs (replay one with uanoa-sitl --seed S --episodes 1): "
          f"{table['seeds_that_differ']}", flush=True)
    redraws = noise_redraws(scenario, args, ev["episodes"], maps)
    if redraws:
        print(f"{scenario}: uanoa-eval with the noise drawn anew ({len(redraws)} times): success (mean) / "
              f"episodes with the first run's outcome: {_redraw_cell(redraws)}", flush=True)
    return {"noise_redraws": redraws, "scenario": scenario, "episodes": args.episodes, "seed": args.seed, "policy": args.policy,
            "eval": {k: v for k, v in ev.items() if k != "episodes"}, "eval_wall_s": round(eval_s, 1),
            "sitl": {k: v for k, v in st.items() if k != "episodes"},
            "difference_points": round(100 * diff, 2), "paired_se_points": round(100 * se, 2), **table}


def noise_redraws(scenario: str, args: argparse.Namespace, eval_episodes: list[dict], maps: dict) -> list[dict]:
    """``uanoa-eval`` again ``args.noise_redraws`` times on the same maps (and current means and wave
    strengths) with everything else drawn anew (``USVNavBatch(noise_salt=k)``): how much a seed's outcome
    moves with the noise alone, the yardstick for the SITL run, whose noise draws differ too. ``maps`` is
    the first run's world cache, so the maps are not drawn again."""
    policy = make_policy(args.policy, args.checkpoint)
    out = []
    for salt in range(1, args.noise_redraws + 1):
        again = evaluate_policy(policy, scenario, args.episodes, args.seed, maps, noise_salt=salt)
        out.append({"salt": salt, "success_rate": again["success_rate"],
                    "same_outcome": paired_table(eval_episodes, again["episodes"])["same_outcome"]})
    return out


def markdown(runs: list[dict], command: str) -> str:
    """The parity table of ``runs`` (``compare`` results) as a markdown page."""
    lines = ["# Parity: the policy over MAVLink against the policy in the simulator", "",
             f"Generated by `{command}`; rerun it to refresh this page. Each row sails the same seeds twice:",
             "inside the batched simulator (`uanoa-eval`) and as two processes talking MAVLink over TCP, the",
             "simulator as an ArduPilot Rover and the companion steering by RC override (`uanoa-sitl`). Maps,",
             "currents and waves of a seed are the same both ways; sensor noise draws and timing are not, so",
             "marginal episodes can go either way (`same outcome` counts the episodes that ended alike).",
             f"Measured {time.strftime('%Y-%m-%d')} on {os.cpu_count()} CPU cores.", "",
             "| scenario | policy | episodes (seeds) | uanoa-eval | uanoa-sitl | sitl − eval (paired s.e.) "
             "| same outcome | success only eval / only sitl | errors | failsafed | sitl wall "
             "| uanoa-eval, noise redrawn: success (mean) / same outcome |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['scenario']} | {r['policy']} | {r['episodes']} ({r['seed']}–{r['seed'] + r['episodes'] - 1}) "
                     f"| {100 * r['eval']['success_rate']:.1f} % | {100 * r['sitl']['success_rate']:.1f} % "
                     f"| {r['difference_points']:+.1f} ({r['paired_se_points']:.1f}) points "
                     f"| {r['same_outcome']}/{r['pairs']} | {r['success_only_eval']} / {r['success_only_sitl']} "
                     f"| {r['sitl']['n_errors']} | {r['sitl'].get('n_failsafed', 0)} | {r['sitl']['wall_s']:.0f} s "
                     f"| {_redraw_cell(r.get('noise_redraws') or [])} |")
    lines += ["", "The last column runs `uanoa-eval` again on the same maps, current means and wave strengths",
              "with the sensor noise, current variation and waves drawn anew (`--noise-redraws` times): the",
              "range of its success (and mean), and of its agreement with the first run. A SITL run inside",
              "those ranges differs from the simulator by no more than the noise does."]
    return "\n".join(lines) + "\n"


def _redraw_cell(redraws: list[dict]) -> str:
    """Range (and mean) of the redraws' success and range of their agreement with the first run."""
    if not redraws:
        return "–"
    rates = [100 * r["success_rate"] for r in redraws]
    same = [r["same_outcome"] for r in redraws]
    return (f"{min(rates):.0f}–{max(rates):.0f} % ({sum(rates) / len(rates):.1f} %) / "
            f"{min(same)}–{max(same)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="primary", help="scenario, or several separated by commas (default: primary)")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per scenario (default: 100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first episode (default: 0)")
    ap.add_argument("--policy", choices=POLICY_NAMES, default="uanoa", help="(default: uanoa)")
    ap.add_argument("--checkpoint", default=None, help="for uanoa/dqn (default: the shipped one)")
    ap.add_argument("--speedup", type=float, default=10.0, help="SITL speed over real time (default: 10)")
    ap.add_argument("--jobs", type=int, default=2, help="SITL episodes at once, each two processes (default: 2)")
    ap.add_argument("--noise-redraws", type=int, default=10,
                    help="uanoa-eval runs on the same maps with the noise drawn anew, the yardstick (default: 10)")
    ap.add_argument("--json", default=None, help="write every run's metrics and paired table here")
    ap.add_argument("--markdown", default=None, help="write the parity table as a markdown page here "
                    "(docs/PARITY.md is made this way)")
    args = ap.parse_args(argv)
    if args.episodes < 2 or args.seed < 0 or args.jobs < 1 or not args.speedup > 0 or args.noise_redraws < 0:
        ap.error("--episodes must be at least 2, --seed and --noise-redraws 0 or more, --jobs at least 1, "
                 "--speedup above 0")
    runs = [compare(scenario, args) for scenario in args.scenario.split(",") if scenario]
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(runs if len(runs) > 1 else runs[0], indent=2))
    if args.markdown:
        command = "python scripts/parity.py " + " ".join(argv if argv is not None else sys.argv[1:])
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(markdown(runs, command))
    return 0


if __name__ == "__main__":
    sys.exit(main())
