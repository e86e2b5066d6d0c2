"""Choose a training run's weights on held-out maps: evaluate checkpoints on every evaluation scenario.

Each argument is a checkpoint (.pt) or a run folder of ``uanoa-train`` (its ``final.pt``,
``final_ema.pt`` and ``snapshots/*.pt``). Every checkpoint meets the same maps: ``--episodes`` seeded
episodes per scenario from ``--seed``. Keep these seeds apart from the ones you report (RESULTS.md uses
0…999), or the choice leaks into the figures. Prints one row per checkpoint, best mean success first::

    python scripts/select_snapshot.py runs/uanoa --episodes 300 --seed 5000 --json runs/uanoa/select.json

With ``--ensemble`` the checkpoints given (files, not run folders) are scored together as one policy that
takes the command of their mean Q-value (``policies.ensemble.QEnsemble``)::

    python scripts/select_snapshot.py --ensemble runs/a/final_ema.pt runs/b/final_ema.pt --seed 6000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from policies.checkpoint import CheckpointError
from policies.ensemble import QEnsemble, load_q_policy
from policies.evaluate import add_map_workers_argument, evaluate_policy
from policies.results import SCENARIOS


def checkpoints_of(path: Path) -> list[Path]:
    """The checkpoint itself, or a run folder's final weights and snapshots (sorted)."""
    if path.is_file():
        return [path]
    found = [p for p in (path / "final.pt", path / "final_ema.pt") if p.exists()]
    found += sorted((path / "snapshots").glob("*.pt"))
    if not found:
        raise FileNotFoundError(f"{path}: no final.pt, final_ema.pt or snapshots/*.pt "
                                "(is it a uanoa-train run folder?)")
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", type=Path, help="checkpoints or uanoa-train run folders")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per scenario (default 300)")
    ap.add_argument("--seed", type=int, default=5000, help="first seed (default 5000, apart from RESULTS.md's 0…999)")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--json", type=Path, help="also write every checkpoint's success rates here")
    add_map_workers_argument(ap)
    ap.add_argument("--ensemble", action="store_true",
                    help="score the checkpoints together, as one policy voting by mean Q-value")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        paths = [c for p in args.paths for c in checkpoints_of(p)]
    except FileNotFoundError as exc:
        print(f"select_snapshot: {exc}", file=sys.stderr)
        return 2
    if args.ensemble:
        try:
            candidates = [(" + ".join(map(str, paths)), QEnsemble.load(paths))]
        except (CheckpointError, ValueError) as exc:
            print(f"select_snapshot: {exc}", file=sys.stderr)
            return 2
    else:
        candidates = []
        for path in paths:
            try:
                candidates.append((path, load_q_policy(path)))
            except CheckpointError as exc:
                print(f"select_snapshot: skipping {path}: {exc}", file=sys.stderr)
    rows = []
    maps: dict[str, dict] = {s: {} for s in args.scenarios}  # drawn for the first checkpoint, kept for the others
    for path, policy in candidates:
        success = {s: evaluate_policy(policy, s, args.episodes, args.seed, maps[s], map_workers=args.map_workers)
                   ["success_rate"] for s in args.scenarios}
        rows.append({"checkpoint": str(path), "success": success, "mean": sum(success.values()) / len(success)})
        print(f"{path}: " + " ".join(f"{s} {v:.1%}" for s, v in success.items()), file=sys.stderr, flush=True)
    rows.sort(key=lambda r: -r["mean"])
    print("| checkpoint | " + " | ".join(args.scenarios) + " | mean |")
    print("|---" * (len(args.scenarios) + 2) + "|")
    for r in rows:
        print(f"| {r['checkpoint']} | " + " | ".join(f"{r['success'][s]:.1%}" for s in args.scenarios)
              + f" | {r['mean']:.1%} |")
    if args.json:
        args.json.write_text(json.dumps({"episodes": args.episodes, "seed": args.seed, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
