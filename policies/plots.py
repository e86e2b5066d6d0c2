"""Figures of the paper's kind: training curves (Yan et al. 2021, Figs. 8-9), trajectories (Fig. 11)
and per-scenario bars (Fig. 12, Table 2)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_train_log(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a ``train_log.csv`` as arrays (outcome as strings)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    cols = {k: [r[k] for r in rows] for k in rows[0]} if rows else {}
    out = {}
    for k, v in cols.items():
        try:
            out[k] = np.array(v, dtype=float)
        except ValueError:
            out[k] = np.array(v)
    return out


def own_episodes(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The rows of a training log that the net steered itself (all of them in a log without the
    ``teacher_driven`` column)."""
    if "teacher_driven" not in log:
        return log
    own = log["teacher_driven"] == 0
    return {k: v[own] for k, v in log.items()}


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) < window:
        return x
    return np.convolve(x, np.ones(window) / window, mode="valid")


def plot_training(logs: dict[str, dict[str, np.ndarray]], path: str | Path, window: int = 200) -> Path:
    """Four panels over training episodes: return, average reward per step, distance sailed,
    rudder-switch frequency (switches per step); moving averages over ``window`` episodes. Episodes that
    the training's teacher steered (column ``teacher_driven``) are left out: the curves are the net's."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), dpi=100)
    panels = [("return", "episode return"), ("avg_reward", "average reward per step"),
              ("distance_sailed_m", "distance sailed (m)"), ("switch_rate", "rudder switches per step")]
    for name, log in logs.items():
        log = own_episodes(log)
        steps = np.maximum(log["steps"], 1)
        series = {"return": log["return"], "avg_reward": log["return"] / steps,
                  "distance_sailed_m": log["distance_sailed_m"], "switch_rate": log["rudder_switches"] / steps}
        for ax, (key, label) in zip(axes.flat, panels):
            y = _smooth(series[key], window)
            ax.plot(np.arange(len(y)) + window, y, label=name)
            ax.set_ylabel(label)
            ax.set_xlabel("training episode")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Training (moving average over {window} episodes)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_bars(table: dict[str, dict[str, dict]], metric: str, ylabel: str, path: str | Path,
              paper: dict[str, dict[str, float]] | None = None) -> Path:
    """Grouped bars: one group per scenario, one bar per policy; paper values as black ticks."""
    scenarios = list(table)
    policies = list(next(iter(table.values())))
    width = 0.8 / len(policies)
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    for j, pol in enumerate(policies):
        vals = [table[s][pol][metric] for s in scenarios]
        xs = np.arange(len(scenarios)) + (j - (len(policies) - 1) / 2) * width
        ax.bar(xs, vals, width, label=pol)
        if paper and pol in paper:
            ax.plot(xs, [paper[pol][s] for s in scenarios], "k_", ms=14, mew=2)
    ax.set_xticks(np.arange(len(scenarios)), scenarios)
    ax.set_ylabel(ylabel)
    if paper:
        ax.plot([], [], "k_", ms=14, mew=2, label="paper")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
