"""``uanoa-ship RUN_DIR``: copy a training run's checkpoint into ``policies/pretrained/`` for shipping.

Writes ``ALGO.pt`` (weights, config and encoding version only: no optimiser or target net),
``ALGO_train_log.csv`` and ``ALGO_summary.json`` (wall time, episodes, steps, updates, and the
command that produced the run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from policies.agents import PRETRAINED_DIR, QPolicy
from policies.checkpoint import CheckpointError, load_checkpoint


def default_checkpoint(run_dir: Path) -> str:
    """The run's averaged weights (``final_ema.pt``) where it kept them, else ``final.pt``."""
    return "final_ema.pt" if (run_dir / "final_ema.pt").exists() else "final.pt"


def ship(run_dir: Path, checkpoint: str | None = None, dest: Path = PRETRAINED_DIR) -> Path:
    """Copy the run's weights, log and summary into ``dest``. Reads and checks everything first, so a
    run that is unfinished or damaged leaves ``dest`` as it was (CheckpointError / FileNotFoundError)."""
    checkpoint = checkpoint or default_checkpoint(run_dir)
    for needed in ("train_log.csv", "summary.json"):
        if not (run_dir / needed).is_file():
            raise FileNotFoundError(f"{run_dir / needed} is missing: ship a finished uanoa-train run (it writes "
                                    "summary.json when it ends)")
    payload = load_checkpoint(run_dir / checkpoint)
    algo = payload["algo"]
    policy = QPolicy.load(run_dir / checkpoint)
    train_cfg = payload["config"]["train"]
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["checkpoint"] = checkpoint
    summary["train_config"] = train_cfg
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "train_log.csv", dest / f"{algo}_train_log.csv.tmp")
    (dest / f"{algo}_summary.json.tmp").write_text(json.dumps(summary, indent=2))
    out = policy.save(dest / f"{algo}.pt", train_cfg)  # itself atomic; the other two follow at once
    (dest / f"{algo}_train_log.csv.tmp").replace(dest / f"{algo}_train_log.csv")
    (dest / f"{algo}_summary.json.tmp").replace(dest / f"{algo}_summary.json")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uanoa-ship", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a folder written by uanoa-train")
    ap.add_argument("--checkpoint", help="which checkpoint of the run, a name in it or a path below it "
                    "(default final_ema.pt where the run kept an EMA, else final.pt)")
    args = ap.parse_args(argv)
    try:
        print(ship(args.run_dir, args.checkpoint))
    except (CheckpointError, OSError, json.JSONDecodeError) as exc:
        print(f"uanoa-ship: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
