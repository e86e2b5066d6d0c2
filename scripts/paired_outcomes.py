"""Set two policies' episodes on the same maps side by side: which maps one sails and the other does not.

Each argument is a JSON file of ``uanoa-eval --json`` (or of ``scripts/teacher_ceiling.py --json-dir``)
for one scenario; both must hold the same seeds. Prints a 2 × 2 table of arrivals (both, first only,
second only, neither) and, for the maps that only one of them sails, how the other's episode ended
(timeout, or the obstacle kind it touched)::

    python scripts/teacher_ceiling.py --episodes 300 --seed 5000 --scenarios advanced --seen-only --json-dir runs/seen
    uanoa-eval --policy uanoa --scenario advanced --episodes 300 --seed 5000 --json runs/uanoa_advanced.json
    python scripts/paired_outcomes.py runs/seen/advanced.json runs/uanoa_advanced.json --names planner uanoa

The maps the first sails and the second does not are where the second has room to learn from the first.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

from sim.contact import OBSTACLE_KINDS


def load_episodes(path: Path) -> dict[int, dict]:
    """The per-episode records of an evaluation JSON, by seed; ValueError naming the fix if unusable."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable JSON file ({exc})") from exc
    episodes = data.get("episodes") if isinstance(data, dict) else None
    if not isinstance(episodes, list) or not all(isinstance(e, dict) and "seed" in e and "outcome" in e
                                                 for e in episodes):
        raise ValueError(f"{path}: no per-episode records; write it with uanoa-eval --json or "
                         "scripts/teacher_ceiling.py --json-dir")
    return {int(e["seed"]): e for e in episodes}


def ending(record: dict) -> str:
    """How an episode that did not arrive ended: 'timeout' or the obstacle kind touched."""
    return record.get("contact_obstacle", "collision") if record["outcome"] == "collision" else record["outcome"]


def paired_table(first: dict[int, dict], second: dict[int, dict], names: tuple[str, str]) -> str:
    """Markdown: the 2 × 2 table of arrivals, then the other's endings on the maps only one sails."""
    if set(first) != set(second):
        raise ValueError(f"the two files hold different seeds ({len(set(first) ^ set(second))} differ); "
                         "evaluate both with the same --episodes and --seed")
    a, b = names
    n = len(first)
    won_a = {s for s, r in first.items() if r["outcome"] == "success"}
    won_b = {s for s, r in second.items() if r["outcome"] == "success"}
    only_a, only_b = won_a - won_b, won_b - won_a
    lines = [f"{n} maps: {a} arrives on {len(won_a) / n:.1%}, {b} on {len(won_b) / n:.1%}", "",
             f"| | {b} arrives | {b} does not |", "|---|---|---|",
             f"| {a} arrives | {len(won_a & won_b)} | {len(only_a)} |",
             f"| {a} does not | {len(only_b)} | {n - len(won_a | won_b)} |", ""]
    kinds = [*OBSTACLE_KINDS, "timeout"]
    lines += ["| maps | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    for maps, sailer, loser, run in ((only_a, a, b, second), (only_b, b, a, first)):
        counts = Counter(ending(run[s]) for s in maps)
        lines.append(f"| {len(maps)} that only {sailer} sails: {loser} ended on | "
                     + " | ".join(str(counts.get(k, 0)) for k in kinds) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("first", type=Path, help="evaluation JSON of the first policy")
    ap.add_argument("second", type=Path, help="evaluation JSON of the second, on the same seeds")
    ap.add_argument("--names", nargs=2, default=("first", "second"), metavar=("FIRST", "SECOND"),
                    help="what to call them in the table")
    args = ap.parse_args(argv)
    try:
        print(paired_table(load_episodes(args.first), load_episodes(args.second), tuple(args.names)))
    except ValueError as exc:
        print(f"paired_outcomes: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
