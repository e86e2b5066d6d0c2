"""Learned agents (UANOA and DQN) behind the ``act`` interface of ``policies.base``."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from policies.base import N_ACTIONS, zero_rows
from policies.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from policies.networks import FeedForwardQNet, RecurrentQNet
from sim.memory import MemoryConfig
from sim.observation import observation_size
from sim.sensors import LASER_GEOMETRY_KEYS, SensorConfig

ALGOS = ("uanoa", "dqn")
PRETRAINED_DIR = Path(__file__).parent / "pretrained"
ENSEMBLE_KEY = "ensemble"
"""Key of a checkpoint's config that lists the configs of an ensemble's members (policies.ensemble)."""


@dataclass(frozen=True)
class NetConfig:
    n_rays: int = 13
    hidden: int = 128
    head_units: int = 64
    prev_action: bool = False  # UANOA only: previous rudder command into the GRU (R2D2)
    memory_sectors: int = 0  # sectors of remembered returns in the observation (sim.memory); 0 = paper's
    memory_steps: int = MemoryConfig.steps  # decisions the memory holds
    route_hint: bool = False  # the route hint round what the fan showed (sim.route; observation v3)
    dueling: bool = False  # value and advantage streams in the last layer (policies.networks)
    quantiles: int = 0  # UANOA only: quantiles of the return per command (QR-DQN; policies.networks); 0 = one Q
    aux_outputs: int = 0  # UANOA only: auxiliary head for training (uanoa-train --aux-seen-rays); unused to act
    decision_periods: int = 1  # decision periods (0.5 s) each command is held: the net decides this seldom
    # The laser fan the net was trained on (sim.sensors.SensorConfig, with n_rays); None in checkpoints
    # written before checkpoints recorded it.
    laser_span_deg: float | None = None
    laser_range_m: float | None = None
    laser_beam_width_deg: float | None = None

    @classmethod
    def for_sensors(cls, sensors: SensorConfig, **fields) -> "NetConfig":
        """The config of a net that reads ``sensors``' fan (its geometry recorded); ``fields`` set the rest."""
        geometry = sensors.laser_geometry()
        return cls(n_rays=geometry.pop("laser_rays"), **geometry, **fields)

    @property
    def trained_laser(self) -> dict[str, float] | None:
        """``SensorConfig.laser_geometry()`` of the training laser; None where the checkpoint did not record it."""
        if self.laser_range_m is None:
            return None
        return {k: self.n_rays if k == "laser_rays" else getattr(self, k) for k in LASER_GEOMETRY_KEYS}

    @property
    def memory(self) -> MemoryConfig:
        """The observation memory the net was trained with; environments must build the same."""
        return MemoryConfig(self.memory_sectors, self.memory_steps, self.route_hint)

    @property
    def obs_size(self) -> int:
        return observation_size(self.n_rays, self.memory_sectors, self.route_hint)


def net_config_from(raw: object, path: str | Path) -> NetConfig:
    """The ``NetConfig`` saved in ``path``; CheckpointError where it is missing or from a newer version."""
    if not isinstance(raw, dict):
        raise CheckpointError(f"{path} lacks its network config; it is damaged: retrain (or export it again)")
    unknown = sorted(set(raw) - set(NetConfig.__dataclass_fields__))
    if unknown:
        raise CheckpointError(f"{path} was written by a newer version of this project (network settings "
                              f"{', '.join(unknown)} unknown here); update the project, or retrain")
    try:
        return NetConfig(**raw)
    except TypeError as exc:
        raise CheckpointError(f"{path}: network config unreadable ({exc}); it is damaged, retrain") from exc


def build_net(algo: str, cfg: NetConfig) -> torch.nn.Module:
    if algo == "uanoa":
        return RecurrentQNet(cfg.n_rays, N_ACTIONS, cfg.hidden, cfg.head_units, cfg.prev_action, cfg.memory_sectors,
                             cfg.dueling, cfg.route_hint, cfg.aux_outputs, cfg.quantiles)
    if algo == "dqn":
        return FeedForwardQNet(cfg.n_rays, N_ACTIONS, cfg.hidden, cfg.head_units, cfg.memory_sectors, cfg.dueling,
                               cfg.route_hint)
    raise ValueError(f"unknown algo {algo!r}; choose one of {ALGOS}")


class QPolicy:
    """Greedy (or ε-greedy) actions from a Q-network; the state is the GRU hidden state (N, H)."""

    def __init__(self, algo: str, net: torch.nn.Module, net_config: NetConfig, epsilon: float = 0.0,
                 seed: int = 0) -> None:
        self.name = algo
        self.algo = algo
        self.net = net.eval()
        self.net_config = net_config
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)
        self.memory = net_config.memory
        self.trained_laser = net_config.trained_laser
        self.n_rays = net_config.n_rays
        self.decision_periods = net_config.decision_periods

    @property
    def rows_independent(self) -> bool:
        """Greedy: a boat's command and state do not depend on the others in the batch (``policies.base``).
        Exploring draws one random stream over all rows, so it does."""
        return self.epsilon == 0

    def initial_state(self, n: int) -> np.ndarray:
        return self.net.initial_hidden(n)[0].numpy()

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return zero_rows(state, mask)

    def q_values(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = torch.as_tensor(np.atleast_2d(observation), dtype=torch.float32)[:, None, :]
        with torch.no_grad():
            q, h = self.net(obs, torch.as_tensor(state, dtype=torch.float32)[None])
        return q[:, 0].numpy(), h[0].numpy()

    def act(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, h = self.q_values(observation, state)
        actions = q.argmax(axis=1)
        if self.epsilon > 0:
            explore = self.rng.random(len(actions)) < self.epsilon
            actions = np.where(explore, self.rng.integers(0, N_ACTIONS, len(actions)), actions)
            h = self.net.with_action(torch.as_tensor(h)[None], torch.as_tensor(actions))[0].numpy()
        return actions, h

    def save(self, path: str | Path, train_config: dict | None = None, extra: dict | None = None) -> Path:
        config = {"net": asdict(self.net_config), "train": train_config or {}}
        return save_checkpoint(path, self.algo, config, self.net.state_dict(), extra)

    @classmethod
    def load(cls, path: str | Path, epsilon: float = 0.0) -> "QPolicy":
        return cls.from_payload(load_checkpoint(path), path, epsilon)

    @classmethod
    def from_payload(cls, payload: dict, path: str | Path, epsilon: float = 0.0) -> "QPolicy":
        """The policy of a checkpoint's contents (``load_checkpoint``); ``path`` names it in errors."""
        algo = payload["algo"]
        if algo not in ALGOS:
            raise CheckpointError(f"{path} holds algo {algo!r}; this version knows {ALGOS}")
        if isinstance(payload["config"], dict) and ENSEMBLE_KEY in payload["config"]:
            raise CheckpointError(f"{path} holds an ensemble of {len(payload['config'][ENSEMBLE_KEY])} nets, not one: "
                                  "load it with policies.ensemble.load_q_policy (uanoa-eval and the companion do)")
        net_cfg = net_config_from(payload["config"].get("net") if isinstance(payload["config"], dict) else None,
                                  path)
        net = build_net(algo, net_cfg)
        try:
            net.load_state_dict(payload["model"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: weights do not fit the {algo} network ({exc}); retrain") from exc
        return cls(algo, net, net_cfg, epsilon)


def pretrained_path(algo: str) -> Path:
    return PRETRAINED_DIR / f"{algo}.pt"
