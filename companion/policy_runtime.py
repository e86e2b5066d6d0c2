"""The policy on board: loading it by name and stepping it one decision at a time with its memory.

Every policy offers ``act(observation, state) -> (action, state)`` (``policies.base``); the
recurrent state (UANOA's GRU hidden state, the gap follower's side memory) is carried from one decision
to the next and cleared when a new goal starts, as an episode starts in training. So is the memory of
laser returns (``sim.memory``) and the route hint (``sim.route``) of a policy trained with them: the
runtime encodes the observation with the env's own ``sim.observation.ObservationEncoder``.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.perception import FanConfig
from policies.base import POLICY_NAMES, decision_periods, observation_memory
from sim.observation import ObservationEncoder
from sim.sensors import BEAM_RESOLUTION_DEG
from sim.vector_env import DECISION_PERIOD_S, RUDDER_ACTIONS_DEG

log = logging.getLogger("companion")


class PolicyLoadError(RuntimeError):
    """The policy cannot be built; the message says what to pass instead."""


def load_policy(name: str, checkpoint: str | Path | None = None, seed: int = 0) -> Any:
    """A policy by name (``policies.registry``); learned ones from ``checkpoint`` or the shipped
    ``policies/pretrained/{name}.pt``. Raises PolicyLoadError with what to pass instead."""
    import torch

    from policies.checkpoint import CheckpointError
    from policies.registry import make_policy

    torch.set_num_threads(1)  # a small net on a shared onboard CPU: one thread is fastest
    if name not in POLICY_NAMES:
        raise PolicyLoadError(f"unknown policy {name!r}: choose one of {', '.join(POLICY_NAMES)}")
    try:
        if checkpoint is not None:
            # TorchScript exports (``uanoa-deploy export``) load too, through the same interface
            from companion.deploy.export import load_any_policy

            return load_any_policy(name, checkpoint, seed)
        return make_policy(name, checkpoint, seed)
    except (CheckpointError, ValueError, FileNotFoundError, RuntimeError) as exc:
        hint = " (or use --policy gap/apf, which need no checkpoint)" if name in ("uanoa", "dqn") else ""
        raise PolicyLoadError(f"{exc}{hint}") from exc


def policy_fan(policy: Any, max_range_m: float | None = None) -> FanConfig:
    """The fan ``policy`` was trained on (its ``trained_laser``; else the paper's 13 × 15° to 30 m), with
    ``max_range_m`` overriding the range. Logs a warning where the companion cannot give the policy the
    readings it was trained on."""
    trained = getattr(policy, "trained_laser", None)
    fan = (FanConfig(int(trained["laser_rays"]), float(trained["laser_span_deg"]), float(trained["laser_range_m"]))
           if trained else FanConfig())
    if hasattr(policy, "trained_laser") and trained is None:
        log.warning("the checkpoint does not record the laser it was trained on; the companion reads the paper's "
                    "fan, each ray the nearest return within its %g° sector", fan.spacing_deg)
    if trained and abs(float(trained["laser_beam_width_deg"]) - fan.spacing_deg) > BEAM_RESOLUTION_DEG:
        log.warning("the policy was trained on %g° beams, but this companion reads each of its rays as the "
                    "nearest return within a %g° sector (companion.perception): retrain on %g° beams "
                    "(scenario laser_beam_width_deg)", float(trained["laser_beam_width_deg"]), fan.spacing_deg,
                    fan.spacing_deg)
    if max_range_m is None or max_range_m == fan.max_range_m:
        return fan
    if trained:
        log.warning("--max-range %g m differs from the %g m the policy was trained with: it will read ranges "
                    "it never saw in training", max_range_m, fan.max_range_m)
    return replace(fan, max_range_m=max_range_m)


class PolicyRuntime:
    """One boat's policy with its memory between decisions; ``fan`` defaults to ``policy_fan(policy)``."""

    def __init__(self, policy: Any, fan: FanConfig | None = None) -> None:
        fan = policy_fan(policy) if fan is None else fan
        self.policy = policy
        self.fan = fan
        self.name = getattr(policy, "name", type(policy).__name__)
        self.state = policy.initial_state(1)
        self.encoder = ObservationEncoder(1, observation_memory(policy), np.deg2rad(fan.bearings_deg), fan.max_range_m)
        if self.encoder.remembers:  # compile (or load) the memory's encoder now, not in the first decision,
            self.observe(np.full(fan.n_rays, np.inf), np.zeros(2), 0.0, np.zeros(2))  # which has 0.5 s
            self.reset()
        if hasattr(policy, "warm_up"):  # likewise a learned ensemble's one-boat vote (policies.stacked)
            policy.warm_up()
        self.decisions = 0
        # A policy trained to hold each command k periods (uanoa-train --decision-periods) decides every k.
        self.decision_period_s = DECISION_PERIOD_S * decision_periods(policy)

    def reset(self) -> None:
        """Fresh memory: a new goal (or a new engagement) starts."""
        self.state = self.policy.initial_state(1)
        self.encoder.reset(np.array([0]))

    def observe(self, ranges_m: np.ndarray, position_ne_m: np.ndarray, heading_rad: float,
                goal_ne_m: np.ndarray) -> np.ndarray:
        """This decision's fan (R,) m (inf = no return), estimated position (2,) m, heading (rad) and
        goal (2,) m → the observation (1, obs_size) the policy was trained on (``sim.observation``)."""
        pos, heading = np.asarray(position_ne_m, dtype=float)[None], np.array([heading_rad], dtype=float)
        return self.encoder.encode(np.array([0]), ranges_m[None], pos, heading, np.asarray(goal_ne_m, dtype=float)[None])

    def decide(self, observation: np.ndarray) -> int:
        """Observation (obs_size,) or (1, obs_size) → rudder index into ``RUDDER_ACTIONS_DEG``."""
        action, self.state = self.policy.act(np.atleast_2d(observation), self.state)
        self.decisions += 1
        return int(np.asarray(action).reshape(-1)[0])

    @staticmethod
    def rudder_deg(action: int) -> float:
        return float(RUDDER_ACTIONS_DEG[action])
