"""The one interface every policy offers, so that evaluation and the companion treat them alike.

``act(observation, state) -> (action, state)``: ``observation`` is a batch (N, obs_size) of encoded
observations (``sim.observation``, version ``OBS_ENCODING_VERSION``), ``action`` an int array (N,) of
rudder indices into ``sim.vector_env.RUDDER_ACTIONS_DEG``. ``state`` is the policy's memory (a GRU
hidden state, or None for stateless policies); ``initial_state(n)`` gives a fresh one and
``reset_state(state, mask)`` clears the rows of boats that start a new episode or a new goal.
A policy that reads the remembered-return sectors of observation v2 (``sim.memory``) says how they
are built in a ``memory`` attribute (``observation_memory``); the others see the paper's inputs.
A policy whose ``rows_independent`` attribute is true gives each row the command and state it would
give it in any other batch (of 16 rows or more, ``policies.evaluate.MIN_ACTING_ROWS``), so evaluation
may leave finished boats out of the batch; without it every call gets every boat.
A learned policy records the laser fan it was trained on in a ``trained_laser`` attribute
(``sim.sensors.SensorConfig.laser_geometry``); ``laser_mismatch`` compares it with a scenario's.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from sim.memory import MemoryConfig
from sim.sensors import SensorConfig
from sim.vector_env import RUDDER_ACTIONS_DEG

N_ACTIONS = len(RUDDER_ACTIONS_DEG)
POLICY_NAMES = ("uanoa", "dqn", "random", "apf", "gap")
"""Every policy a command can name: the learned nets (``policies.agents.ALGOS``), then the baselines
(``policies.registry.make_policy`` builds each; kept here, where no torch is imported)."""


class Policy(Protocol):
    name: str

    def initial_state(self, n: int) -> Any: ...

    def reset_state(self, state: Any, mask: np.ndarray) -> Any: ...

    def act(self, observation: np.ndarray, state: Any) -> tuple[np.ndarray, Any]: ...


def observation_memory(policy: Policy) -> MemoryConfig:
    """The observation memory ``policy`` expects (none unless it has a ``memory`` attribute)."""
    return getattr(policy, "memory", MemoryConfig())


def zero_rows(state: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A copy of a learned policy's state (N, S) with the rows of ``mask`` zeroed: a fresh memory there."""
    state = state.copy()
    state[np.asarray(mask, dtype=bool)] = 0.0
    return state


def decision_periods(policy: Policy) -> int:
    """How many decision periods (``sim.vector_env.DECISION_PERIOD_S`` each) ``policy`` holds a command:
    its ``decision_periods`` attribute (a learned policy trained with ``uanoa-train --decision-periods``), else 1."""
    return int(getattr(policy, "decision_periods", 1))


def laser_mismatch(policy: Policy, sensors: SensorConfig) -> str | None:
    """Why ``policy``'s scores on a fan like ``sensors`` may not be its own, or None where nothing is amiss.

    A learned policy sees only the fan it was trained on: the same weights lose about 9 points on the
    medium maps when ideal rays turn into 15° beams (docs/EXPERIMENTS.md). Classical policies read any fan. Raises
    ValueError where the policy cannot read the fan at all (another number of rays).
    """
    if not hasattr(policy, "trained_laser"):
        return None
    n_rays = getattr(policy, "n_rays", sensors.laser_rays)
    if n_rays != sensors.laser_rays:
        raise ValueError(f"the policy reads {n_rays} rays but the scenario's laser has {sensors.laser_rays} "
                         f"(laser_rays): give it a scenario with {n_rays} rays, or retrain on this one")
    trained = policy.trained_laser
    if trained is None:
        return ("the checkpoint does not record the laser it was trained on (written before checkpoints did); "
                "make sure the scenario's [sensors] laser_* keys are those of its training scenario")
    here = sensors.laser_geometry()
    diffs = [f"{k} {trained[k]:g} (scenario {here[k]:g})" for k in here if float(trained[k]) != float(here[k])]
    if not diffs:
        return None
    return ("the policy was trained on another laser: " + ", ".join(diffs) + "; its scores here are not those "
            "on its own sensor: set the scenario's [sensors] to match, or retrain on this laser")


class StatelessPolicy:
    """Base for policies without memory."""

    name = "stateless"

    def initial_state(self, n: int) -> None:
        return None

    def reset_state(self, state: None, mask: np.ndarray) -> None:
        return None


class RandomPolicy(StatelessPolicy):
    """Uniformly random rudder commands (the paper's random baseline)."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray, state: None) -> tuple[np.ndarray, None]:
        return self.rng.integers(0, N_ACTIONS, size=np.atleast_2d(observation).shape[0]), None


def split_observation(observation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode (N, R+3) observations into proximities (N, R), goal distance fraction (N,), and the goal
    bearing relative to the heading (N,) in rad (positive = starboard)."""
    obs = np.atleast_2d(observation)
    r = obs.shape[1] - 3
    return obs[:, :r], obs[:, r], np.arctan2(obs[:, r + 1], obs[:, r + 2])
