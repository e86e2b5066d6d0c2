"""Ground truth of one episode: statistics, outcome and the result file.

An episode starts at the first arming. Every physics step adds the distance sailed and updates the
closest distance to the goal; every decision period (``DECISION_PERIOD_S`` = 0.5 s) counts one step,
records [north, east, psi] and counts a rudder switch when the commanded rudder's 5° bucket
(round(command / 5°), the action index of the training env) differs from the previous period's.
The episode ends at the goal (distance ≤ goal radius), on hull contact, or after
``step_limit`` decision periods (timeout), like ``sim.vector_env``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sim.atomic_file import write_text_atomic

RUDDER_BUCKET_DEG = 5.0


class EpisodeRecorder:
    """Statistics of the running episode (local metres, simulation seconds)."""

    def __init__(self, step_limit: int, start_ne_m: np.ndarray, goal_ne_m: np.ndarray) -> None:
        self.step_limit = int(step_limit)
        self.start_ne_m = np.asarray(start_ne_m, dtype=float).copy()
        self.goal_ne_m = np.asarray(goal_ne_m, dtype=float).copy()
        self.started = False
        self.start_time_s = math.nan
        self.end_time_s = math.nan
        self.outcome: str | None = None
        self.steps = 0
        self.sailed_m = 0.0
        self.closest_m = float(np.linalg.norm(self.goal_ne_m - self.start_ne_m))
        self.switches = 0
        self.last_bucket: int | None = None
        self.trajectory: list[list[float]] = []
        self.physics_steps = 0
        self._last_ne = self.start_ne_m.copy()

    @property
    def running(self) -> bool:
        return self.started and self.outcome is None

    def start(self, now_s: float, eta: np.ndarray) -> None:
        self.started = True
        self.start_time_s = now_s
        self._last_ne = np.asarray(eta[:2], dtype=float).copy()
        self.trajectory.append(_pose(eta))

    def after_physics_step(self, eta: np.ndarray, decision_steps: int, rudder_cmd_deg: float) -> None:
        """Account one physics step; every ``decision_steps`` of them close a decision period."""
        if not self.running:
            return
        ne = np.asarray(eta[:2], dtype=float)
        self.sailed_m += float(np.linalg.norm(ne - self._last_ne))
        self._last_ne = ne.copy()
        self.closest_m = min(self.closest_m, float(np.linalg.norm(self.goal_ne_m - ne)))
        self.physics_steps += 1
        if self.physics_steps % decision_steps == 0:
            self.steps += 1
            self.trajectory.append(_pose(eta))
            bucket = int(round(rudder_cmd_deg / RUDDER_BUCKET_DEG))
            if self.last_bucket is not None and bucket != self.last_bucket:
                self.switches += 1
            self.last_bucket = bucket

    def check_end(self, now_s: float, collided: bool, at_goal: bool) -> str | None:
        """Outcome if the episode ends now (collision beats goal, as in the training env)."""
        if not self.running:
            return None
        if collided:
            self.outcome = "collision"
        elif at_goal:
            self.outcome = "success"
        elif self.steps >= self.step_limit:
            self.outcome = "timeout"
        if self.outcome is not None:
            self.end_time_s = now_s
        return self.outcome

    def result(self, **extra) -> dict:
        """The result dictionary (JSON-ready)."""
        out = {
            "outcome": self.outcome,
            "distance_sailed_m": round(self.sailed_m, 3),
            "closest_distance_to_goal_m": round(self.closest_m, 3),
            "rudder_switches": self.switches,
            "steps": self.steps,
            "step_limit": self.step_limit,
            "sim_time_s": round(self.end_time_s - self.start_time_s, 3) if self.started else 0.0,
            "start_ne_m": [float(v) for v in self.start_ne_m],
            "goal_ne_m": [float(v) for v in self.goal_ne_m],
            "trajectory": self.trajectory,
        }
        out.update(extra)
        return out


def _pose(eta: np.ndarray) -> list[float]:
    return [round(float(eta[0]), 3), round(float(eta[1]), 3), round(float(eta[2]), 5)]


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (NaN/inf become null)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_clean(data), indent=1)
    write_text_atomic(path, text)


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value
