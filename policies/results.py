"""``uanoa-results``: regenerate docs/RESULTS.md and its figures from the shipped checkpoints.

For each evaluation scenario and policy: 1000 episodes on the fixed seeds 0…999 (the same maps for
every policy), the metrics of ``uanoa-eval``, the paper's success rates beside ours, the training
curves of the shipped checkpoints, a trajectory figure per scenario and bar charts. Takes a few
minutes on two cores.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import torch

from policies.agents import pretrained_path
from policies.evaluate import add_map_workers_argument, prefetch_maps, run_episodes, seed_chunks, summarise
from policies.plots import plot_bars, plot_training, read_train_log
from policies.registry import make_policy
from policies.train import TrainConfig
from sim.cli_paths import output_file
from sim.contact import OBSTACLE_KINDS
from sim.render import save_trajectory_png

log = logging.getLogger("uanoa.results")

SCENARIOS = ("primary", "medium", "advanced")
POLICIES = ("uanoa", "dqn", "apf", "gap", "random")
PAPER_SUCCESS = {  # Yan, Huang & Kong 2021, Table 2: success over 1000 test episodes
    "uanoa": {"primary": 0.95, "medium": 0.86, "advanced": 0.67},
    "dqn": {"primary": 0.91, "medium": 0.79, "advanced": 0.49},
    "random": {"primary": 0.0, "medium": 0.0, "advanced": 0.0},
}


def evaluate_all(episodes: int, seed: int, policies: tuple[str, ...], scenarios: tuple[str, ...],
                 fig_dir: Path, tracks_per_scenario: int = 3, map_workers: int = 0) -> dict:
    """Every policy on every scenario's seeded episodes (the maps drawn once per scenario, by
    ``map_workers`` processes while the first policy sails), and the trajectory figures."""
    table: dict[str, dict[str, dict]] = {}
    chunks = seed_chunks(episodes, seed)
    for scenario in scenarios:
        cache: dict = {}
        table[scenario] = {}
        shown: dict[str, list] = {}
        worlds = None
        with prefetch_maps(scenario, chunks, cache, map_workers) as prefetch:
            for name in policies:
                policy = make_policy(name, seed=seed)
                t0 = time.time()
                records: list[dict] = []
                for k, seeds in enumerate(chunks):
                    if prefetch is not None:
                        prefetch.fill(cache, seeds)
                    recs, tracks, w = run_episodes(policy, scenario, seeds, cache,
                                                   keep_tracks=tracks_per_scenario if k == 0 else 0)
                    records += recs
                    if k == 0:
                        shown[name], worlds = tracks, w
                table[scenario][name] = {**summarise(records), "wall_s": round(time.time() - t0, 1)}
                log.info("%s %s: success %.3f (%.1f s)", scenario, name, table[scenario][name]["success_rate"],
                         time.time() - t0)
        for k, world in enumerate(worlds or []):
            names = [n for n in policies if n != "random"]
            save_trajectory_png(fig_dir / f"trajectories_{scenario}_{k}.png", world, [shown[n][k] for n in names],
                                title=f"{scenario}, seed {seed + k}", labels=names)
    return table


def teacher_text(train_config: dict) -> str:
    """What a run took from the MPC teacher (``policies.teacher``), for the training table."""
    c = train_config
    drive = (c.get("teacher_drive_start", 0.0), c.get("teacher_drive_end", 0.0))
    parts = []
    chart = "; plans on the obstacles seen so far" if c.get("teacher_seen_only") else ""
    if c.get("imitation_weight", 0.0) > 0:
        boats = f" of {c['label_lanes']} boats" if c.get("label_lanes") else ""
        parts.append(f"MPC labels{boats}, DQfD margin {c.get('imitation_margin', 0.8):g} × {c['imitation_weight']:g}")
    if any(drive):
        parts.append(f"steers {100 * drive[0]:.0f} % → {100 * drive[1]:.0f} % of episodes")
    return "; ".join(parts) + chart if parts else "none"


def targets_text(train_config: dict) -> str:
    """The TD targets a run learned from (``policies.learner``), for the training table."""
    c = train_config
    steps = f", {c['n_step']}-step" if "n_step" in c else ""
    if c.get("quantiles", 0) > 0:
        return f"quantile regression ({c['quantiles']} quantiles), double-DQN selection{steps}"
    if c.get("munchausen_alpha", 0.0) > 0:
        return f"Munchausen (α {c['munchausen_alpha']:g}, τ {c.get('munchausen_tau', TrainConfig.munchausen_tau):g}){steps}"
    return ("DQN" if c.get("algo") == "dqn" else "double DQN") + steps


def exploration_text(train_config: dict) -> str:
    """How a run explored (``policies.exploration``): the ε schedule and how long a random command is held."""
    c = train_config
    repeat = c.get("explore_repeat_max", 1)
    kind = "ε-greedy" if repeat == 1 else f"ε-z-greedy, held ≤ {repeat} decisions"
    if "eps_decay_frac" not in c:
        return kind
    return (f"{kind}; ε {c.get('eps_start', TrainConfig.eps_start):g} → {c.get('eps_end', TrainConfig.eps_end):g} "
            f"over the first {100 * c['eps_decay_frac']:.0f} % of boat-steps")


def collision_lines(table: dict) -> list[str]:
    """The failure breakdown (``sim.contact``): per scenario and policy, the share of episodes that
    ended on each kind of obstacle and the share of collisions touched abaft the beam."""
    lines = ["", "## What the boats ran into", "",
             "Share of episodes that ended in a collision with each kind of obstacle (`sim/contact.py`: the "
             "obstacle nearest to the hull outline at contact), and the share of collisions touched more than "
             "90° off the bow, outside the forward fan.", "",
             "| scenario | policy | " + " | ".join(k.replace("_", " ") for k in OBSTACLE_KINDS) + " | abaft the beam |",
             "|---|---|" + "---|" * (len(OBSTACLE_KINDS) + 1)]
    for s, row in table.items():
        for p, m in row.items():
            if p == "random" or "collision_rate_by_obstacle" not in m:
                continue
            by = m["collision_rate_by_obstacle"]
            abaft = m["collisions_abaft_beam"]
            lines.append(f"| {s} | {p} | " + " | ".join(f"{100 * by[k]:.1f} %" for k in OBSTACLE_KINDS)
                         + (" | – |" if math.isnan(abaft) else f" | {100 * abaft:.0f} % |"))
    return lines


def shipped_training(algo: str) -> tuple[dict[str, dict], dict[str, Path]]:
    """The shipped ``algo``'s training summaries and logs by row name: ``algo``, or ``algo i/N`` for each
    training run of a shipped ensemble (``uanoa-ship RUN RUN …``)."""
    summary_path = pretrained_path(algo).with_name(f"{algo}_summary.json")
    if not summary_path.exists():
        return {}, {}
    summary = json.loads(summary_path.read_text())
    members = summary.get("members")
    if not members:
        log_csv = pretrained_path(algo).with_name(f"{algo}_train_log.csv")
        return {algo: summary}, ({algo: log_csv} if log_csv.exists() else {})
    names = [f"{algo} {i + 1}/{len(members)}" for i in range(len(members))]
    logs = {n: pretrained_path(algo).with_name(f"{algo}_train_log_{i + 1}.csv") for i, n in enumerate(names)}
    return dict(zip(names, members)), {n: p for n, p in logs.items() if p.exists()}


def write_markdown(table: dict, episodes: int, seed: int, training: dict, path: Path, fig_dir: Path) -> None:
    rel = fig_dir.relative_to(path.parent)
    lines = ["# Results", "",
             f"Generated by `uanoa-results` ({episodes} episodes per scenario and policy, seeds {seed}…"
             f"{seed + episodes - 1}; the same maps for every policy). Rerun it to reproduce.", "",
             "## Success rate against the paper", "",
             "| scenario | UANOA (ours) | UANOA (paper) | DQN (ours) | DQN (paper) | APF | gap follower | random |",
             "|---|---|---|---|---|---|---|---|"]
    for s, row in table.items():
        def pct(p: str) -> str:
            return f"{100 * row[p]['success_rate']:.1f} %" if p in row else "–"
        lines.append(f"| {s} | {pct('uanoa')} | {100 * PAPER_SUCCESS['uanoa'][s]:.0f} % | {pct('dqn')} | "
                     f"{100 * PAPER_SUCCESS['dqn'][s]:.0f} % | {pct('apf')} | {pct('gap')} | {pct('random')} |")
    lines += ["", "Paper: Yan, Huang & Kong 2021, Table 2 (their scenarios, not ours: the comparison is of "
              "difficulty class, not of identical maps).", "", "## All metrics", "",
              "| scenario | policy | success | collision | timeout | distance sailed (m) | closest to goal (m) "
              "| rudder switches / step | path efficiency |", "|---|---|---|---|---|---|---|---|---|"]
    for s, row in table.items():
        for p, m in row.items():
            lines.append(f"| {s} | {p} | {m['success_rate']:.3f} | {m['collision_rate']:.3f} | {m['timeout_rate']:.3f} "
                         f"| {m['mean_distance_sailed_m']:.1f} | {m['mean_closest_distance_to_goal_m']:.1f} | "
                         f"{m['rudder_switch_rate']:.3f} | {m['path_efficiency']:.3f} |")
    lines += collision_lines(table)
    lines += ["", "## Training of the shipped checkpoints", "",
              "| policy | seed | wall time (min) | episodes | boat-steps | gradient updates | targets | reward | batch | "
              "learning rate | exploration | teacher | boats stepped | shipped weights |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in training.items():
        c = t.get("train_config", {})
        lr = (f"{c['lr']:g} → {c['lr'] * c.get('lr_end_frac', 1.0):g}" if c.get("lr_end_frac", 1.0) != 1.0
              else f"{c.get('lr', float('nan')):g}")
        ema = c.get("ema_decay", 0.0)
        shipped = t.get("checkpoint", "final.pt")
        weights = shipped + (f" (EMA, decay {ema:g})" if "ema" in shipped else "")
        weights += "".join(f" + {name}" for name in t.get("snapshots", []))
        reward = (f"{c.get('reward', '?')}, collision {c.get('collision_reward', -2.0):g}, "
                  f"goal {c.get('goal_reward', 2.0):g}")
        stepped = "in an actor process" if c.get("actor_process") else "in the learner's process"
        teacher = teacher_text(c)
        lines.append(f"| {name} | {c.get('seed', '?')} | {t['wall_s'] / 60:.1f} | {t['episodes']} | {t['env_steps']} | {t['updates']} | "
                     f"{targets_text(c)} | {reward} | {c.get('batch', '?')} | {lr} | {exploration_text(c)} | {teacher} | {stepped} | {weights} |")
    ensembles = sorted({n.split()[0] for n, t in training.items() if " " in n or t.get("snapshots")})
    if ensembles:
        lines += ["", f"{', '.join(ensembles)} shipped as an ensemble (`uanoa-ship RUN … [--snapshots STEPS …]`, "
                  "`policies/ensemble.py`): the nets in the last column act together, taking the command of their "
                  "mean Q-value; one row per training run."]
    lines += ["", f"![training]({rel}/training.png)", "", "## Figures", "",
              f"![success]({rel}/success_bars.png)", "", f"![distance]({rel}/distance_bars.png)", "",
              f"![switches]({rel}/switch_bars.png)", ""]
    for s in table:
        lines.append(f"![{s}]({rel}/trajectories_{s}_0.png)")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uanoa-results", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per scenario and policy (default: 1000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first episode (default: 0)")
    ap.add_argument("--out", type=output_file(".md"), default="docs/RESULTS.md",
                    help="markdown to write; results.json and figures/ go beside it (default: docs/RESULTS.md)")
    ap.add_argument("--policies", default=",".join(POLICIES),
                    help=f"comma-separated policies to evaluate (default: {','.join(POLICIES)})")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    add_map_workers_argument(ap)
    ap.add_argument("--markdown-only", action="store_true",
                    help="rewrite OUT from the results.json beside it and the shipped summaries, evaluating nothing "
                         "(--episodes and --seed must then be those the JSON was made with)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.seed < 0 or args.threads < 1:
        ap.error("--episodes and --threads must be at least 1, --seed 0 or more")
    unknown = sorted({p for p in args.policies.split(",") if p} - set(POLICIES))
    if unknown:
        ap.error(f"--policies: unknown {', '.join(unknown)}; choose from {','.join(POLICIES)}")
    if not any(args.policies.split(",")) and not args.markdown_only:
        ap.error(f"--policies names no policy; give one or more of {','.join(POLICIES)}")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    out = args.out
    fig_dir = out.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    training, logs = {}, {}
    for algo in ("uanoa", "dqn"):
        summaries, csvs = shipped_training(algo)
        training.update(summaries)
        logs.update({name: read_train_log(path) for name, path in csvs.items()})
    results_json = out.parent / "results.json"
    if args.markdown_only:  # the tables again from the saved results, e.g. after a change of layout
        if not results_json.exists():
            print(f"uanoa-results: --markdown-only needs {results_json}; run uanoa-results without it first",
                  file=sys.stderr)
            return 2
        write_markdown(json.loads(results_json.read_text()), args.episodes, args.seed, training, out, fig_dir)
        log.info("wrote %s from %s", out, results_json)
        return 0
    policies = tuple(p for p in args.policies.split(",") if p)
    table = evaluate_all(args.episodes, args.seed, policies, SCENARIOS, fig_dir, map_workers=args.map_workers)
    if logs:
        plot_training(logs, fig_dir / "training.png")
    plot_bars(table, "success_rate", "success rate", fig_dir / "success_bars.png", PAPER_SUCCESS)
    plot_bars(table, "mean_distance_sailed_m", "distance sailed (m)", fig_dir / "distance_bars.png")
    plot_bars(table, "rudder_switch_rate", "rudder switches per step", fig_dir / "switch_bars.png")
    results_json.write_text(json.dumps(table, indent=2))
    write_markdown(table, args.episodes, args.seed, training, out, fig_dir)
    log.info("wrote %s", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
