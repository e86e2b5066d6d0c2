"""``uanoa-ship RUN_DIR [RUN_DIR …]``: copy a training run's checkpoint into ``policies/pretrained/`` for shipping.

What is there is the embedded default of every command, so replacing it takes ``--force``; ``--out DIR``
ships elsewhere (a folder to pass to ``--checkpoint DIR/ALGO.pt``).

Writes ``ALGO.pt`` (weights, config and encoding version only: no optimiser or target net),
``ALGO_train_log.csv`` and ``ALGO_summary.json`` (wall time, episodes, steps, updates, and the
command that produced the run). Given several runs, ``ALGO.pt`` is their ensemble
(``policies.ensemble.QEnsemble``: the command of the nets' mean Q-value), the summary lists each run
under ``members`` and the logs are ``ALGO_train_log_1.csv``, ``ALGO_train_log_2.csv``, …. With
``--snapshots STEPS …`` each run's snapshots after those boat-steps vote beside its checkpoint
(a snapshot ensemble, Huang et al. 2017: more nets from the same training time); its summary names them
under ``snapshots``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from policies.agents import PRETRAINED_DIR, QPolicy
from policies.checkpoint import CheckpointError, load_checkpoint
from policies.ensemble import QEnsemble


def default_checkpoint(run_dir: Path) -> str:
    """The run's averaged weights (``final_ema.pt``) where it kept them, else ``final.pt``."""
    return "final_ema.pt" if (run_dir / "final_ema.pt").exists() else "final.pt"


def snapshot_name(checkpoint: str, steps: int) -> str:
    """The run-folder path of the snapshot after ``steps`` boat-steps, averaged (``_ema``) where
    ``checkpoint`` is."""
    return f"snapshots/steps_{steps:08d}{'_ema' if 'ema' in Path(checkpoint).name else ''}.pt"


def _read_run(run_dir: Path, checkpoint: str | None, snapshot_steps: list[int]) -> tuple[list[QPolicy], dict]:
    """A finished run's nets (its checkpoint, then the snapshots asked for) and summary (with the
    shipped checkpoints' names and the training config)."""
    checkpoint = checkpoint or default_checkpoint(run_dir)
    for needed in ("train_log.csv", "summary.json"):
        if not (run_dir / needed).is_file():
            raise FileNotFoundError(f"{run_dir / needed} is missing: ship a finished uanoa-train run (it writes "
                                    "summary.json when it ends)")
    snapshots = [snapshot_name(checkpoint, n) for n in snapshot_steps]
    for name in snapshots:
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir / name} is missing: --snapshots takes boat-step counts at which the run "
                                    f"kept weights (ls {run_dir / 'snapshots'}; uanoa-train --snapshot-every-steps)")
    payload = load_checkpoint(run_dir / checkpoint)
    policies = [QPolicy.from_payload(payload, run_dir / checkpoint)]
    policies += [QPolicy.from_payload(load_checkpoint(run_dir / name), run_dir / name) for name in snapshots]
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["checkpoint"] = checkpoint
    if snapshots:
        summary["snapshots"] = snapshots
    summary["train_config"] = payload["config"]["train"]
    summary["run"] = run_dir.name
    return policies, summary


def ship(run_dir: Path | list[Path], checkpoint: str | None = None, dest: Path = PRETRAINED_DIR,
         snapshot_steps: list[int] | None = None, replace: bool = True) -> Path:
    """Copy the run's weights, log and summary into ``dest``; several runs, or ``snapshot_steps`` (the
    snapshots after those boat-steps join each run's checkpoint), ship as their ensemble. Reads and
    checks everything first, so a run that is unfinished or damaged leaves ``dest`` as it was
    (CheckpointError / FileNotFoundError / ValueError), as does one that would replace ``dest/ALGO.pt``
    without ``replace`` (FileExistsError)."""
    runs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    read = [_read_run(r, checkpoint, list(snapshot_steps or [])) for r in runs]
    policies = [p for nets, _ in read for p in nets]
    configs = [s["train_config"] for nets, s in read for _ in nets]
    summaries = [s for _, s in read]
    algo = policies[0].algo
    ensemble = QEnsemble(policies) if len(policies) > 1 else None  # ValueError where the nets do not fit together
    if not replace and (dest / f"{algo}.pt").exists():
        default = " (the embedded default of every command)" if dest.resolve() == PRETRAINED_DIR.resolve() else ""
        raise FileExistsError(f"{dest / f'{algo}.pt'} exists{default}; pass --force to replace it, or --out DIR to "
                              "ship elsewhere")
    logs = {f"{algo}_train_log.csv": runs[0] / "train_log.csv"} if len(runs) == 1 else \
        {f"{algo}_train_log_{i + 1}.csv": r / "train_log.csv" for i, r in enumerate(runs)}
    summary = summaries[0] if len(runs) == 1 else {"members": summaries}
    dest.mkdir(parents=True, exist_ok=True)
    for name, source in logs.items():
        shutil.copyfile(source, dest / f"{name}.tmp")
    (dest / f"{algo}_summary.json.tmp").write_text(json.dumps(summary, indent=2))
    out = (policies[0].save(dest / f"{algo}.pt", configs[0]) if ensemble is None  # atomic
           else ensemble.save(dest / f"{algo}.pt", configs))
    for stale in [dest / f"{algo}_train_log.csv", *dest.glob(f"{algo}_train_log_*.csv")]:
        if stale.name not in logs:
            stale.unlink(missing_ok=True)  # the logs of what shipped before
    for name in logs:
        (dest / f"{name}.tmp").replace(dest / name)
    (dest / f"{algo}_summary.json.tmp").replace(dest / f"{algo}_summary.json")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uanoa-ship", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, nargs="+",
                    help="a folder written by uanoa-train; several: ship their ensemble (nets voting by mean Q)")
    ap.add_argument("--checkpoint", help="which checkpoint of the run, a name in it or a path below it "
                    "(default final_ema.pt where the run kept an EMA, else final.pt)")
    ap.add_argument("--snapshots", type=int, nargs="+", default=[], metavar="STEPS",
                    help="also ship each run's snapshots after these boat-steps (uanoa-train "
                    "--snapshot-every-steps), all voting with its checkpoint: a snapshot ensemble")
    ap.add_argument("--out", type=Path, default=PRETRAINED_DIR, metavar="DIR",
                    help="where to ship (default: policies/pretrained/, what every command loads by default)")
    ap.add_argument("--force", action="store_true", help="replace a checkpoint of the same algorithm in --out")
    args = ap.parse_args(argv)
    try:
        print(ship(args.run_dir, args.checkpoint, args.out, args.snapshots, replace=args.force))
    except (CheckpointError, OSError, json.JSONDecodeError, ValueError) as exc:
        print(f"uanoa-ship: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
