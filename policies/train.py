"""``uanoa-train``: train UANOA (GRU double DQN) or the DQN baseline on batched boats.

Resumable: the run folder holds ``config.json``, ``last.pt`` (weights, target, optimiser, counters;
written every ``--checkpoint-every-s``), ``best.pt``, ``final.pt`` (with ``--ema-decay`` also
``final_ema.pt``, the exponential moving average of the weights), ``train_log.csv`` (one row per
finished episode) and, with ``--snapshot-every-steps N``, ``snapshots/steps_XXXXXXXX.pt`` (and
``…_ema.pt``) every N boat-steps, for choosing weights on held-out maps (``scripts/select_snapshot.py``);
with ``--tensorboard`` also TensorBoard event files in ``tensorboard/`` (view them with
``tensorboard --logdir DIR/tensorboard``). Re-running the same command continues from ``last.pt`` (a
larger ``--env-steps`` extends a finished run); the replay memory is not saved, it refills after the
warm-up.

With ``--actor-process`` the boats sail in a second process while this one learns (``policies.actor``),
so two cores work at once; ``--updates-per-step`` stays the replay ratio, but the run is no longer
bit-for-bit repeatable (without the option, the same command gives the same weights).

``--teacher-drive-start``/``--teacher-drive-end`` and ``--imitation-weight`` bring in the privileged MPC
teacher of ``policies.teacher``: it steers a share of the episodes (demonstrations in the replay), and
with an imitation weight every step also carries its command for DQfD's margin loss. Neither is in the
shipped recipe (docs/EXPERIMENTS.md: what they scored).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from policies.agents import ALGOS, NetConfig, QPolicy, build_net, net_config_from
from policies.base import N_ACTIONS
from policies.actor import WEIGHT_SYNC_UPDATES, ActorProcess
from policies.learner import sequence_loss
from policies.networks import cpu_has_native_bf16
from policies.replay import SequenceReplay
from policies.rollout import Episode, Rollout
from policies.teacher import MPCTeacher
from sim.atomic_file import write_text_atomic
from sim.cli_paths import output_folder
from sim.memory import MemoryConfig
from sim.scenario import ScenarioError, load_scenario
from sim.vector_env import REWARD_PRESETS, RewardWeights

log = logging.getLogger("uanoa.train")


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (saved beside every checkpoint)."""

    algo: str = "uanoa"
    scenario: str = "train"
    seed: int = 0
    reward: str = "potential_clearance"  # a key of sim.vector_env.REWARD_PRESETS
    collision_reward: float = -2.0  # replaces the preset's collision term (the paper's −2, §4.1)
    goal_reward: float = 2.0  # replaces the preset's goal term (the paper gives no value)
    env_steps: int = 2_400_000  # boat-steps (decisions) collected
    lanes: int = 64  # boats stepped together
    replay_steps: int = 4000  # time steps kept per lane
    warmup_steps: int = 20_000  # boat-steps in the replay before learning starts (again after a resume)
    batch: int = 32  # sequences per update
    burn_in: int = 5
    learn_len: int = 10  # UANOA: trained steps per sequence (DQN: 1)
    align_windows: bool = False  # training windows tile each episode, so its opening steps are trained
    #                              as often as the rest (policies.replay)
    detach_burn_in: bool = False  # run the burn-in without autograd, as R2D2 (policies.learner)
    updates_per_step: float = 2.0  # gradient updates per batched env step (the replay ratio; 1 until December 2026)
    gamma: float = 0.99
    lr: float = 3e-4
    lr_end_frac: float = 0.1  # learning rate at the end of the run, as a fraction of lr (linear decay; 1 = constant)
    grad_clip: float = 10.0
    target_sync_updates: int = 250
    n_step: int = 5  # n-step returns (R2D2 uses 5)
    priority_exponent: float = 0.0  # α of prioritised sequence replay (0 = uniform; R2D2 uses 0.9)
    priority_is_start: float = 0.4  # importance-sampling exponent β, rising linearly to 1 over the run
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_decay_frac: float = 0.3  # fraction of env_steps over which ε decays linearly
    explore_repeat_max: int = 10  # > 1: ε-z-greedy, random commands held up to this many decisions
    #                               (policies.exploration); 1 = plain ε-greedy
    ema_decay: float = 0.999  # > 0: also keep an exponential moving average of the online weights, per update
    head_units: int = 64
    prev_action: bool = True  # UANOA: previous rudder command into the GRU (see policies/networks.py)
    threads: int = 1
    checkpoint_every_s: float = 120.0
    snapshot_every_steps: int = 0  # > 0: also keep the weights (and EMA) every this many boat-steps in snapshots/
    actor_process: bool = False  # step the boats in a second process while this one learns (policies.actor)
    imitation_weight: float = 0.0  # > 0: label every step with the MPC teacher's command and add λ times
    #                                DQfD's margin loss (policies.teacher, policies.learner)
    imitation_margin: float = 0.8  # DQfD's margin (Hester et al. 2018)
    teacher_drive_start: float = 0.0  # chance that the teacher steers an episode, moving linearly to
    teacher_drive_end: float = 0.0  # this one as ε decays (policies.rollout)
    teacher_seen_only: bool = False  # the teacher plans on the obstacles the fan has shown (SeenChart)
    label_lanes: int = 0  # with imitation: lanes whose every step the teacher labels (0 = all)
    memory_sectors: int = 0  # > 0: remembered laser returns in this many sectors round the boat join the
    #                          observation (sim.memory; observation v2)
    memory_steps: int = MemoryConfig.steps  # decisions the memory holds
    route_hint: bool = False  # the way round what the fan has shown joins the observation (sim.route; v3)
    dueling: bool = False  # value and advantage streams in the net's last layer (policies.networks)
    aux_seen_rays: int = 0  # > 0: UANOA also learns to predict the seen chart's proximities on this many
    #                         rays all round the boat (policies.seen_chart, policies.learner)
    aux_weight: float = 1.0  # weight of that auxiliary loss beside the TD loss
    aux_range_m: float = 0.0  # reach of those rays (0 = the laser's range)
    aux_true_chart: bool = False  # the rays see the whole true chart, not only what the fan has shown
    aux_over_look_ahead: bool = False  # the auxiliary loss also covers the n-step look-ahead steps (and
    #                                    they keep autograd; the rule before this option)
    decision_periods: int = 1  # each decision holds its command this many 0.5 s periods (action repeat)
    teacher_aux_weight: float = 0.0  # > 0: an auxiliary head on the GRU learns the MPC teacher's command
    #                                  (cross-entropy, this weight beside the TD loss; policies.learner)
    quantiles: int = 0  # > 0: the net gives this many quantiles of the return per command and learns them by
    #                     quantile regression (QR-DQN, Dabney et al. 2018, who use 200; policies.learner)
    munchausen_alpha: float = 0.0  # > 0: Munchausen targets with this weight of the log-policy bonus
    #                                (Vieillard et al. 2020 use 0.9) in place of the double-DQN ones
    munchausen_tau: float = 0.03  # their soft policy's temperature, in units of Q (Vieillard et al.: 0.03)
    bf16_embedding: bool = False  # the nets' embedding layers multiply in bfloat16 (policies.networks)

    @property
    def double(self) -> bool:
        return self.algo == "uanoa"


BEFORE_OPTION = {"lr_end_frac": 1.0, "priority_exponent": 0.0, "priority_is_start": 0.4, "ema_decay": 0.0,
                 "align_windows": False, "detach_burn_in": False, "explore_repeat_max": 1, "collision_reward": -2.0,
                 "goal_reward": 2.0,
                 "snapshot_every_steps": 0, "actor_process": False, "imitation_weight": 0.0,
                 "imitation_margin": 0.8, "teacher_drive_start": 0.0, "teacher_drive_end": 0.0,
                 "teacher_seen_only": False, "label_lanes": 0, "memory_sectors": 0, "memory_steps": MemoryConfig.steps,
                 "dueling": False, "route_hint": False, "aux_seen_rays": 0, "aux_weight": 1.0,
                 "aux_range_m": 0.0, "aux_true_chart": False, "aux_over_look_ahead": True, "decision_periods": 1,
                 "teacher_aux_weight": 0.0, "munchausen_alpha": 0.0, "munchausen_tau": 0.03,
                 "quantiles": 0, "bf16_embedding": False}
"""How runs saved before an option existed behaved (their config.json lacks the key)."""


TENSORBOARD_LOG_EVERY_UPDATES = 100
"""Learner scalars (loss, mean Q, ε, learning rate, recent success) go to TensorBoard this often."""


RECENT_EPISODES = 500
"""Episodes the running success rate (progress bar, best.pt, TensorBoard, summary) is taken over."""


def summary_writer_class():
    """``torch.utils.tensorboard.SummaryWriter``; a clear error if the tensorboard package is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:  # torch imports the tensorboard package lazily, here
        raise RuntimeError("--tensorboard needs the tensorboard package: pip install tensorboard "
                           "(or pip install -e '.[tensorboard]')") from exc
    return SummaryWriter


def success_rate(outcomes: deque[str]) -> float:
    """Fraction of "success" among the outcomes (0 when there are none)."""
    return outcomes.count("success") / max(1, len(outcomes))


def epsilon_at(cfg: TrainConfig, env_steps: int) -> float:
    """ε after ``env_steps`` boat-steps: linear from ``eps_start`` to ``eps_end`` over ``eps_decay_frac``."""
    frac = min(1.0, env_steps / max(1.0, cfg.eps_decay_frac * cfg.env_steps))
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def teacher_drive_at(cfg: TrainConfig, env_steps: int) -> float:
    """Chance that an episode starting after ``env_steps`` boat-steps is steered by the teacher."""
    frac = min(1.0, env_steps / max(1.0, cfg.eps_decay_frac * cfg.env_steps))
    return cfg.teacher_drive_start + frac * (cfg.teacher_drive_end - cfg.teacher_drive_start)


def training_reward(cfg: TrainConfig) -> RewardWeights:
    """The reward preset named by ``cfg.reward`` with its collision and goal terms set to
    ``cfg.collision_reward`` and ``cfg.goal_reward``."""
    return replace(REWARD_PRESETS[cfg.reward], collision=cfg.collision_reward, goal=cfg.goal_reward)


def uses_teacher(cfg: TrainConfig) -> bool:
    """Whether the run asks the MPC teacher for labels or demonstrations."""
    return cfg.imitation_weight > 0 or cfg.teacher_drive_start > 0 or cfg.teacher_drive_end > 0 \
        or cfg.teacher_aux_weight > 0


def labels_every_step(cfg: TrainConfig) -> bool:
    """Whether the teacher labels every step of ``--label-lanes`` boats (imitation terms need labels)."""
    return cfg.imitation_weight > 0 or cfg.teacher_aux_weight > 0


def training_rollout(cfg: TrainConfig, net: torch.nn.Module, rng: np.random.Generator) -> Rollout:
    """The boats of a run, acting with ``net`` and exploring with ``rng``."""
    return Rollout(cfg.scenario, cfg.lanes, cfg.seed, training_reward(cfg), net, cfg.explore_repeat_max, rng,
                   MPCTeacher() if uses_teacher(cfg) else None,
                   label_lanes=(cfg.label_lanes or cfg.lanes) if labels_every_step(cfg) else 0,
                   seen_only=cfg.teacher_seen_only,
                   memory=MemoryConfig(cfg.memory_sectors, cfg.memory_steps, cfg.route_hint),
                   aux_rays=cfg.aux_seen_rays, aux_range_m=cfg.aux_range_m, aux_true_chart=cfg.aux_true_chart,
                   decision_periods=cfg.decision_periods)


LOG_COLUMNS = ["episode", "env_steps", "wall_s", "outcome", "return", "steps", "distance_sailed_m",
               "closest_distance_to_goal_m", "rudder_switches", "epsilon", "loss", "teacher_driven"]


def resume_log(path: Path, episodes: int) -> deque[str]:
    """Ready ``train_log.csv`` for a run at ``episodes`` finished episodes: rows past that count (played
    after the last checkpoint, then lost with the interruption) are dropped, so the log matches the state
    training goes on from. Returns the outcomes of the net's own last RECENT_EPISODES episodes, the
    running success rate's window."""
    recent: deque[str] = deque(maxlen=RECENT_EPISODES)
    if not path.exists():
        return recent
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    cut = bool(lines) and not lines[-1].endswith("\n")  # the last row, cut short by the interruption
    rows = list(csv.DictReader(lines[:-1] if cut else lines))
    kept = [r for r in rows if None not in r.values() and r["episode"].isdigit() and int(r["episode"]) <= episodes]
    if cut or len(kept) < len(rows):
        log.warning("%s: %d rows after the checkpoint's episode %d, or cut short, dropped; those episodes are "
                    "played again", path, len(rows) - len(kept) + cut, episodes)
        out = io.StringIO()
        writer = csv.DictWriter(out, LOG_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(kept)
        write_text_atomic(path, out.getvalue())
    recent.extend(r["outcome"] for r in kept if r["teacher_driven"] != "1")
    return recent


class Trainer:
    def __init__(self, cfg: TrainConfig, out_dir: Path, tensorboard: bool = False) -> None:
        self.cfg = cfg
        self.out = out_dir
        self.writer_class = summary_writer_class() if tensorboard else None  # fails early if missing
        self.tb = None  # the TensorBoard writer, open while run() runs
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        sensors = load_scenario(cfg.scenario).sensors
        self.net_cfg = NetConfig.for_sensors(sensors, head_units=cfg.head_units,
                                             prev_action=cfg.prev_action and cfg.algo == "uanoa",
                                             memory_sectors=cfg.memory_sectors, memory_steps=cfg.memory_steps,
                                             route_hint=cfg.route_hint, dueling=cfg.dueling,
                                             quantiles=cfg.quantiles,
                                             aux_outputs=N_ACTIONS if cfg.teacher_aux_weight > 0 else cfg.aux_seen_rays,
                                             decision_periods=cfg.decision_periods)
        self.online = build_net(cfg.algo, self.net_cfg)
        self.target = build_net(cfg.algo, self.net_cfg)
        self.target.load_state_dict(self.online.state_dict())
        self.online.bf16_embedding = self.target.bf16_embedding = cfg.bf16_embedding
        self.opt = torch.optim.Adam(self.online.parameters(), lr=cfg.lr, fused=True)  # one kernel for all tensors
        # Polyak averaging of the weights (torch.optim.swa_utils): an evaluation policy that averages out
        # the update-to-update noise of the online net; it never acts during training.
        self.ema = (torch.optim.swa_utils.AveragedModel(self.online, multi_avg_fn=torch.optim.swa_utils
                                                        .get_ema_multi_avg_fn(cfg.ema_decay))
                    if cfg.ema_decay > 0 else None)
        hidden = self.online.initial_hidden(1).shape[-1]
        self.replay = SequenceReplay(cfg.replay_steps, cfg.lanes, self.net_cfg.obs_size, hidden,
                                     cfg.priority_exponent, cfg.aux_seen_rays)
        self.env_steps = 0
        self.updates = 0
        self.episodes = 0
        self.wall_s = 0.0
        self.best_score = -np.inf
        self.updates_at_start = 0  # updates when run() began (after a resume, those of the earlier runs)

    # ------------------------------------------------------------------------------ checkpoints
    def policy(self) -> QPolicy:
        return QPolicy(self.cfg.algo, self.online, self.net_cfg)

    def save(self, name: str) -> Path:
        extra = {"target": self.target.state_dict(), "optimizer": self.opt.state_dict(),
                 "counters": {"env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                              "wall_s": self.wall_s, "best_score": self.best_score}}
        if self.ema is not None:
            extra["ema"] = self.ema.state_dict()
        path = QPolicy(self.cfg.algo, self.online, self.net_cfg).save(self.out / name, asdict(self.cfg), extra)
        self.online.train()
        return path

    def save_weights(self, module: torch.nn.Module, path: Path) -> Path:
        """``module``'s weights as a policy checkpoint (loads like any other; no optimiser or target)."""
        path = QPolicy(self.cfg.algo, module, self.net_cfg).save(path, asdict(self.cfg))
        module.train()
        return path

    def save_snapshot(self) -> None:
        """The weights now (and their EMA) in ``snapshots/``, named by boat-steps."""
        folder = self.out / "snapshots"
        folder.mkdir(exist_ok=True)
        self.save_weights(self.online, folder / f"steps_{self.env_steps:08d}.pt")
        if self.ema is not None:
            self.save_weights(self.ema.module, folder / f"steps_{self.env_steps:08d}_ema.pt")

    def resume(self, path: Path) -> None:
        payload = torch.load(path, map_location="cpu", weights_only=False)
        started = net_config_from(payload["config"].get("net"), path)
        if started.trained_laser not in (None, self.net_cfg.trained_laser):
            raise ValueError(f"{path} was trained on the laser {started.trained_laser}, but scenario "
                             f"{self.cfg.scenario!r} now has {self.net_cfg.trained_laser}: resume with the "
                             "scenario the run started on, or start a new run")
        self.online.load_state_dict(payload["model"])
        self.target.load_state_dict(payload["target"])
        self.opt.load_state_dict(payload["optimizer"])
        if self.ema is not None:
            if "ema" not in payload:
                raise ValueError(f"{path} was saved without --ema-decay; resume with the same options")
            self.ema.load_state_dict(payload["ema"])
        c = payload["counters"]
        self.env_steps, self.updates, self.episodes = c["env_steps"], c["updates"], c["episodes"]
        self.wall_s, self.best_score = c["wall_s"], c["best_score"]
        self.updates_at_start = self.updates
        log.info("resumed from %s at %d env steps, %d updates", path, self.env_steps, self.updates)

    # ---------------------------------------------------------------------------------- loop
    def epsilon(self) -> float:
        return epsilon_at(self.cfg, self.env_steps)

    def run(self) -> Path:
        c = self.cfg
        torch.set_num_threads(c.threads)
        burn, learn = (c.burn_in, c.learn_len) if self.online.recurrent else (0, 1)
        self.out.mkdir(parents=True, exist_ok=True)
        log_path = self.out / "train_log.csv"
        recent = resume_log(log_path, self.episodes)
        log_file = open(log_path, "a", newline="")
        writer = csv.writer(log_file)
        if log_path.stat().st_size == 0:
            writer.writerow(LOG_COLUMNS)
        last_ckpt = time.time()
        t_start = time.time() - self.wall_s
        stats = {"loss": float("nan")}
        bar = tqdm(total=c.env_steps, initial=self.env_steps, unit="step", unit_scale=True, mininterval=5,
                   file=sys.stderr, disable=None)
        if self.writer_class is not None:
            self.tb = self.writer_class(log_dir=str(self.out / "tensorboard"))
        actor = ActorProcess(c, self.online, self.env_steps) if c.actor_process else None
        rollout = None if actor else training_rollout(c, self.online, self.rng)
        warm_batches = 0  # batched steps received since the replay was warm: they pay for the updates
        try:
            while self.env_steps < c.env_steps or (actor and self.updates < self.updates_allowed(warm_batches)):
                if actor is None:
                    eps = self.epsilon()
                    steps = [rollout.step(eps, teacher_drive_at(c, self.env_steps)) + (eps,)]
                elif warm_batches == 0 or self.updates >= self.updates_allowed(warm_batches):
                    # the updates have used up the steps received: take what the actor has queued (the
                    # bounded queue holds the actor back while the learner is busy)
                    steps = actor.receive(block=self.env_steps < c.env_steps)
                else:
                    steps = []
                for taken, finished, eps in steps:
                    self.replay.add(taken.obs, taken.hidden, taken.actions, taken.rewards, taken.terminated,
                                    taken.episode_id, taken.episode_step, taken.teacher_actions,
                                    taken.aux_targets)
                    for episode in finished:
                        self.episodes += 1
                        if not episode.teacher_driven:  # the running success rate is the net's own
                            recent.append(episode.outcome)
                        writer.writerow(self._log_row(episode, time.time() - t_start, eps, stats["loss"]))
                        if self.tb is not None:
                            self._tensorboard_episode(episode)
                    self.env_steps += c.lanes
                    bar.update(c.lanes)
                    if c.snapshot_every_steps and self.env_steps % c.snapshot_every_steps < c.lanes:
                        self.save_snapshot()
                    if len(self.replay) >= min(c.warmup_steps, c.replay_steps * c.lanes // 2):
                        warm_batches += 1
                    if recent and self.episodes % 50 < len(finished):
                        bar.set_postfix(eps=f"{eps:.2f}", success=f"{success_rate(recent):.2f}",
                                        loss=f"{stats['loss']:.4f}")
                if warm_batches:
                    self.online.train()
                    for _ in range(self.updates_due() if actor is None else
                                   int(self.updates < self.updates_allowed(warm_batches))):
                        stats = self.update(burn, learn)
                        if actor is not None and self.updates % WEIGHT_SYNC_UPDATES == 0:
                            actor.publish(self.online)
                        if self.tb is not None and self.updates % TENSORBOARD_LOG_EVERY_UPDATES == 0:
                            self._tensorboard_learner(stats, eps, recent)
                if time.time() - last_ckpt > c.checkpoint_every_s:
                    self.wall_s = time.time() - t_start
                    log_file.flush()
                    self.save("last.pt")
                    succ = success_rate(recent)
                    if len(recent) >= 200 and succ >= self.best_score:
                        self.best_score = succ
                        self.save("best.pt")
                    last_ckpt = time.time()
                    log.info("%d steps, %d episodes, %d updates, success(last %d) %.3f, eps %.2f, %.0f s%s",
                             self.env_steps, self.episodes, self.updates, len(recent), succ, eps, self.wall_s,
                             f", aux loss {stats['aux_loss']:.4f}" if "aux_loss" in stats else "")
        finally:
            if actor is not None:
                actor.close()
            bar.close()
            self.wall_s = time.time() - t_start
            log_file.close()
            if self.tb is not None:
                self.tb.close()
                self.tb = None
            self.save("last.pt")
        path = self.save("final.pt")
        if self.ema is not None:
            self.save_weights(self.ema.module, self.out / "final_ema.pt")
        summary = {"wall_s": round(self.wall_s, 1), "env_steps": self.env_steps, "episodes": self.episodes,
                   "updates": self.updates, "final_success_last_500": success_rate(recent)}
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        log.info("done: %s", summary)
        return path

    def updates_due(self) -> int:
        """Synchronous run: the updates after one batched step. The whole part of the rate is done every
        step and its fraction with that chance (1.5: one or two updates, two on half the steps), so the
        mean is the rate; a whole rate draws nothing."""
        whole = int(self.cfg.updates_per_step)
        fraction = self.cfg.updates_per_step - whole
        return whole + int(fraction > 0 and self.rng.random() < fraction)

    def updates_allowed(self, warm_batches: int) -> float:
        """Actor run: the updates the learner owes after ``warm_batches`` batched steps of a warm replay."""
        return self.updates_at_start + self.cfg.updates_per_step * warm_batches if warm_batches else 0

    def _log_row(self, episode: Episode, wall_s: float, eps: float, loss: float) -> list:
        """The ``train_log.csv`` row of a finished episode."""
        return [self.episodes, self.env_steps, round(wall_s, 1), episode.outcome, round(episode.episode_return, 3),
                episode.steps, round(episode.distance_sailed_m, 1), round(episode.closest_distance_to_goal_m, 1),
                episode.rudder_switches, round(eps, 3), round(loss, 5), int(episode.teacher_driven)]

    def _tensorboard_episode(self, episode: Episode) -> None:
        """One finished episode, on the boat-step axis (as the CSV log row)."""
        for tag, value in (("episode/return", episode.episode_return),
                           ("episode/success", episode.outcome == "success"),
                           ("episode/collision", episode.outcome == "collision"),
                           ("episode/distance_sailed_m", episode.distance_sailed_m),
                           ("episode/rudder_switch_rate", episode.rudder_switches / max(1, episode.steps))):
            self.tb.add_scalar(tag, float(value), self.env_steps)

    def _tensorboard_learner(self, stats: dict, eps: float, recent: deque[str]) -> None:
        for tag, value in (("train/loss", stats["loss"]), ("train/q_mean", stats["q_mean"]), ("train/epsilon", eps),
                           ("train/learning_rate", self.learning_rate()),
                           ("train/success_last_500", success_rate(recent))):
            self.tb.add_scalar(tag, float(value), self.env_steps)
        if "aux_loss" in stats:
            self.tb.add_scalar("train/aux_loss", stats["aux_loss"], self.env_steps)

    def learning_rate(self) -> float:
        c = self.cfg
        frac = min(1.0, self.env_steps / max(1, c.env_steps))
        return c.lr * (1.0 - frac * (1.0 - c.lr_end_frac))

    def update(self, burn: int, learn: int) -> dict:
        c = self.cfg
        for group in self.opt.param_groups:
            group["lr"] = self.learning_rate()
        frac = min(1.0, self.env_steps / max(1, c.env_steps))
        beta = c.priority_is_start + frac * (1.0 - c.priority_is_start)
        batch = self.replay.sample(self.rng, c.batch, burn, learn, c.n_step, beta, c.align_windows)
        loss, stats = sequence_loss(self.online, self.target, batch, c.gamma, c.double, c.n_step,
                                    c.imitation_weight, c.imitation_margin,
                                    c.aux_weight if c.aux_seen_rays else 0.0, c.teacher_aux_weight,
                                    detach_burn_in=c.detach_burn_in, aux_over_look_ahead=c.aux_over_look_ahead,
                                    munchausen_alpha=c.munchausen_alpha, munchausen_tau=c.munchausen_tau)
        if c.priority_exponent > 0:
            self.replay.update_priorities(batch.start, stats["priority"])
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.online.parameters(), c.grad_clip)
        self.opt.step()
        if self.ema is not None:
            self.ema.update_parameters(self.online)
        self.updates += 1
        if self.updates % c.target_sync_updates == 0:
            self.target.load_state_dict(self.online.state_dict())
        return stats


OPTION_HELP = {
    "env_steps": "boat-steps (decisions) to collect; a larger value extends a finished run ",
    "updates_per_step": "gradient updates per step of all --lanes boats (the replay ratio) ",
    "actor_process": "sail the boats in a second process while this one learns: two cores at once, "
                     "not bit-for-bit repeatable ",
    "snapshot_every_steps": "keep the weights every N boat-steps in OUT/snapshots (0 = none) ",
    "align_windows": "start training windows at multiples of --learn-len from the episode's first step, "
                     "so an episode's opening steps are trained on as often as the rest ",
    "detach_burn_in": "run the burn-in steps without autograd, as R2D2 does: the same loss, no backward work "
                      "for those steps, and no gradient into the state they reach ",
    "explore_repeat_max": "hold a random command for up to this many decisions (1 = plain epsilon-greedy) ",
    "goal_reward": "the reward for arriving, in place of the preset's (the paper gives no value) ",
    "ema_decay": "also keep an exponential moving average of the weights (0 = none) ",
    "imitation_weight": "label every step with a privileged MPC teacher's command and add this weight times "
                        "DQfD's margin loss (0 = none; the teacher costs about 1 ms per boat-step it labels, "
                        "scripts/teacher_ceiling.py) ",
    "imitation_margin": "how far the teacher's command must lead the others in Q (DQfD, Hester et al. 2018) ",
    "teacher_drive_start": "chance that the privileged MPC teacher, not the net, steers an episode at the start "
                           "of the run: demonstrations in the replay, learned from by TD (R2D3) ",
    "teacher_drive_end": "the same chance once epsilon has decayed (linear in between) ",
    "teacher_seen_only": "the teacher plans on the obstacles the boat's fan has shown so far, not the whole "
                         "chart (policies.seen_chart.SeenChart; about 3 ms per boat-step it serves) ",
    "label_lanes": "with --imitation-weight: the teacher labels the steps of this many of the boats (0 = all) ",
    "memory_sectors": "add a memory of the laser's recent returns, as the nearest one in each of this many "
                      "sectors round the boat, to the observation (sim.memory; 0 = the paper's inputs) ",
    "memory_steps": "decisions (of 0.5 s) the memory of returns holds ",
    "aux_seen_rays": "also train a head on the GRU to predict the proximities, on this many rays all round the "
                     "boat, of every obstacle its fan has shown this episode (privileged targets, training "
                     "only; 0 = none) ",
    "aux_weight": "weight of that auxiliary loss beside the TD loss ",
    "aux_range_m": "reach of the auxiliary rays in metres (0 = the laser's range) ",
    "aux_true_chart": "the auxiliary rays see the whole true chart instead of what the fan has shown ",
    "aux_over_look_ahead": "the auxiliary loss (--aux-seen-rays or --teacher-aux-weight) also covers the n-step "
                           "look-ahead steps, which then keep autograd (slower; the rule of runs saved "
                           "before this option) ",
    "teacher_aux_weight": "train an auxiliary head on the GRU to predict the MPC teacher's command in every "
                          "labelled step (cross-entropy, this weight beside the TD loss; the Q-values are left "
                          "to TD; training only, 0 = none); --label-lanes and --teacher-seen-only shape the teacher ",
    "decision_periods": "each decision holds its rudder command for this many 0.5 s periods (action repeat; "
                        "the checkpoint records it, and evaluation and the companion decide as often). "
                        "--gamma, --n-step, --burn-in, --learn-len and --explore-repeat-max count decisions ",
    "route_hint": "add the way to the goal round what the fan has shown this episode (A* on a grid of its "
                  "returns: bearing and detour, sim.route) to the observation ",
    "munchausen_alpha": "Munchausen targets (Vieillard et al. 2020) in place of the double-DQN ones: this weight "
                        "of the bonus tau*log pi for the command taken, under the target net's softmax policy, "
                        "with a soft value at the bootstrap (0 = off; they use 0.9) ",
    "quantiles": "learn this many quantiles of the return per command by quantile regression (QR-DQN, Dabney "
                 "et al. 2018) with double-DQN selection; the net acts on their mean (0 = one Q-value) ",
    "bf16_embedding": "multiply the nets' three embedding layers in bfloat16 under CPU autocast while training "
                      "(the GRU, head, loss and weights stay float32): faster on a CPU with AVX-512 BF16, "
                      "several times slower on one without (scripts/bench_update.py --bf16-embedding) ",
    "munchausen_tau": "temperature of that softmax policy, in units of Q ",
    "dueling": "split the net's last layer into a state value and advantages, Q = V + A - mean(A) "
               "(Wang et al. 2016; the paper's net has one output layer) ",
}
"""Help texts of the options whose name alone does not say enough (the rest show their default)."""


def parse_args(argv: list[str] | None) -> tuple[TrainConfig, Path, bool]:
    ap = argparse.ArgumentParser(prog="uanoa-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", choices=ALGOS, default="uanoa", help="uanoa: GRU double DQN; dqn: the baseline")
    ap.add_argument("--scenario", default="train", help="scenario name or .toml path (default: train)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=output_folder, required=True, help="run folder (created; re-run to resume)")
    ap.add_argument("--tensorboard", action="store_true",
                    help="also write TensorBoard event files to OUT/tensorboard (needs the tensorboard package)")
    defaults = TrainConfig()
    for f in fields(TrainConfig):
        if f.name in ("algo", "scenario", "seed"):
            continue
        if f.name == "reward":
            ap.add_argument("--reward", choices=sorted(REWARD_PRESETS), default=defaults.reward,
                            help="reward weights (sim.vector_env.REWARD_PRESETS; default potential_clearance)")
            continue
        kind = type(getattr(defaults, f.name))
        if kind is bool:
            ap.add_argument("--" + f.name.replace("_", "-"), action=argparse.BooleanOptionalAction,
                            default=getattr(defaults, f.name),
                            help=f"{OPTION_HELP.get(f.name, '')}(default {getattr(defaults, f.name)})")
            continue
        ap.add_argument("--" + f.name.replace("_", "-"), type=kind,
                        default=getattr(defaults, f.name),
                        help=f"{OPTION_HELP.get(f.name, '')}(default {getattr(defaults, f.name)})")
    args = vars(ap.parse_args(argv))
    out = Path(args.pop("out"))
    tensorboard = args.pop("tensorboard")
    return TrainConfig(**args), out, tensorboard


def config_problem(cfg: TrainConfig) -> str | None:
    """What is wrong with a config that argparse's types let through, phrased as the fix; None if fine."""
    for name, low in (("lanes", 1), ("batch", 1), ("threads", 1), ("n_step", 1), ("learn_len", 1),
                      ("burn_in", 0), ("target_sync_updates", 1)):
        if getattr(cfg, name) < low:
            return f"--{name.replace('_', '-')} must be at least {low}, got {getattr(cfg, name)}"
    if not cfg.lr > 0 or not 0.0 <= cfg.lr_end_frac <= 1.0 or not cfg.grad_clip > 0:
        return (f"--lr and --grad-clip must be above 0 and --lr-end-frac in [0, 1] (1 = constant), "
                f"got {cfg.lr}, {cfg.grad_clip} and {cfg.lr_end_frac}")
    if not 0.0 < cfg.gamma <= 1.0:
        return f"--gamma is a discount in (0, 1] (the recipe uses 0.99), got {cfg.gamma}"
    if not 0.0 <= cfg.eps_end <= cfg.eps_start <= 1.0 or not 0.0 <= cfg.eps_decay_frac <= 1.0:
        return (f"--eps-start and --eps-end are probabilities with 0 <= end <= start <= 1, and --eps-decay-frac "
                f"a fraction of the run in [0, 1]; got {cfg.eps_start}, {cfg.eps_end} and {cfg.eps_decay_frac}")
    if not 0.0 <= cfg.priority_exponent <= 1.0 or not 0.0 <= cfg.priority_is_start <= 1.0:
        return (f"--priority-exponent and --priority-is-start lie in [0, 1] (R2D2: 0.9 and 0.6), "
                f"got {cfg.priority_exponent} and {cfg.priority_is_start}")
    window = max(cfg.burn_in + cfg.learn_len + cfg.n_step, 4)
    if cfg.replay_steps < window:
        return (f"--replay-steps ({cfg.replay_steps}) must hold at least one sequence of --burn-in + --learn-len "
                f"+ --n-step steps per lane, and 4 at the least: {window}")
    if cfg.warmup_steps < 2 * cfg.lanes:
        return (f"--warmup-steps must be at least 2 steps of every lane, 2 x --lanes = {2 * cfg.lanes} boat-steps, "
                f"got {cfg.warmup_steps}")
    if not cfg.checkpoint_every_s > 0:
        return f"--checkpoint-every-s must be above 0, got {cfg.checkpoint_every_s}"
    if cfg.explore_repeat_max < 1:
        return f"--explore-repeat-max must be at least 1 (1 = plain epsilon-greedy), got {cfg.explore_repeat_max}"
    if not 0.0 <= cfg.ema_decay < 1.0:
        return (f"--ema-decay must be in [0, 1) (0 = no averaging; 0.999 averages about 1000 updates), "
                f"got {cfg.ema_decay}")
    if cfg.collision_reward > 0:
        return (f"--collision-reward is a penalty and must be 0 or below (the paper uses -2), "
                f"got {cfg.collision_reward}")
    if cfg.goal_reward < 0:
        return f"--goal-reward is a reward for arriving and must be 0 or above (default 2), got {cfg.goal_reward}"
    if cfg.snapshot_every_steps and cfg.snapshot_every_steps < cfg.lanes:
        return (f"--snapshot-every-steps must be 0 (none) or at least --lanes ({cfg.lanes}), "
                f"got {cfg.snapshot_every_steps}")
    if cfg.updates_per_step <= 0:
        return (f"--updates-per-step must be above 0 (1 = one update per step of the {cfg.lanes} boats), "
                f"got {cfg.updates_per_step}")
    if cfg.imitation_weight < 0 or cfg.imitation_margin < 0:
        return (f"--imitation-weight and --imitation-margin must be 0 or above (DQfD uses 1 and 0.8), "
                f"got {cfg.imitation_weight} and {cfg.imitation_margin}")
    if (cfg.teacher_seen_only or cfg.label_lanes) and not uses_teacher(cfg):
        return ("--teacher-seen-only and --label-lanes shape the MPC teacher; give --imitation-weight, "
                "--teacher-aux-weight or --teacher-drive-start/--teacher-drive-end as well")
    if not 0 <= cfg.label_lanes <= cfg.lanes:
        return f"--label-lanes must lie in 0 (all) … --lanes ({cfg.lanes}), got {cfg.label_lanes}"
    for name in ("teacher_drive_start", "teacher_drive_end"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            return f"--{name.replace('_', '-')} is a probability in [0, 1], got {getattr(cfg, name)}"
    if cfg.memory_sectors < 0 or cfg.memory_steps < 1:
        return (f"--memory-sectors must be 0 (no memory) or above and --memory-steps at least 1, "
                f"got {cfg.memory_sectors} and {cfg.memory_steps}")
    if REWARD_PRESETS[cfg.reward].route and not cfg.route_hint:
        return f"--reward {cfg.reward} measures progress along the route hint; give --route-hint as well"
    if cfg.aux_seen_rays < 0 or cfg.aux_weight < 0:
        return (f"--aux-seen-rays must be 0 (none) or above and --aux-weight 0 or above, "
                f"got {cfg.aux_seen_rays} and {cfg.aux_weight}")
    if cfg.aux_range_m < 0 or ((cfg.aux_range_m or cfg.aux_true_chart) and not cfg.aux_seen_rays):
        return "--aux-range-m (0 or above) and --aux-true-chart shape the auxiliary rays; give --aux-seen-rays K too"
    if cfg.aux_seen_rays and cfg.algo != "uanoa":
        return "--aux-seen-rays trains the GRU's memory; it needs --algo uanoa (the DQN has no memory to shape)"
    if cfg.teacher_aux_weight < 0 or (cfg.teacher_aux_weight > 0 and (cfg.aux_seen_rays or cfg.algo != "uanoa")):
        return ("--teacher-aux-weight must be 0 or above, and it trains the GRU's auxiliary head: it needs --algo "
                "uanoa and no --aux-seen-rays")
    if not 0.0 <= cfg.munchausen_alpha < 1.0 or cfg.munchausen_tau <= 0:
        return (f"--munchausen-alpha must lie in [0, 1) (0 = double-DQN targets; Vieillard et al. use 0.9) and "
                f"--munchausen-tau above 0 (they use 0.03), got {cfg.munchausen_alpha} and {cfg.munchausen_tau}")
    if cfg.quantiles < 0 or (cfg.quantiles and (cfg.algo != "uanoa" or cfg.dueling or cfg.munchausen_alpha
                                                  or cfg.aux_seen_rays or cfg.teacher_aux_weight)):
        return ("--quantiles must be 0 (one Q-value) or above, and a quantile head goes with --algo uanoa and "
                "none of --dueling, --munchausen-alpha, --aux-seen-rays or --teacher-aux-weight")
    if cfg.decision_periods < 1:
        return f"--decision-periods must be at least 1 (1 = a decision every 0.5 s), got {cfg.decision_periods}"
    if cfg.env_steps < cfg.lanes:
        return f"--env-steps ({cfg.env_steps}) must be at least --lanes ({cfg.lanes})"
    return None


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg, out, tensorboard = parse_args(argv)
    try:
        load_scenario(cfg.scenario)
    except ScenarioError as exc:
        print(f"uanoa-train: {exc}", file=sys.stderr)
        return 2
    problem = config_problem(cfg)
    if problem:
        print(f"uanoa-train: {problem}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if cfg_path.exists():
        saved = {**asdict(TrainConfig()), **BEFORE_OPTION, **json.loads(cfg_path.read_text())}
        if saved.get("env_steps") != cfg.env_steps and {**saved, "env_steps": cfg.env_steps} == asdict(cfg):
            log.info("extending the run's budget from %s to %d boat-steps", saved.get("env_steps"), cfg.env_steps)
        elif saved != asdict(cfg):
            changed = sorted(k for k in saved if saved.get(k) != asdict(cfg).get(k))
            print(f"uanoa-train: {out} holds a run with a different config ({', '.join(changed)}); "
                  "use another --out or the same options", file=sys.stderr)
            return 2
    cfg_path.write_text(json.dumps(asdict(cfg), indent=2))
    if cfg.bf16_embedding and not cpu_has_native_bf16():
        log.warning("--bf16-embedding: this CPU has no AVX-512 BF16 or AMX, so torch emulates bfloat16 and "
                    "each update runs several times slower (3.3-3.7x measured on an AVX2-only CPU); leave the "
                    "option out to train in float32 here (the nets act in float32 either way)")
    try:
        trainer = Trainer(cfg, out, tensorboard=tensorboard)
    except RuntimeError as exc:
        print(f"uanoa-train: {exc}", file=sys.stderr)
        return 2
    if (out / "last.pt").exists():
        try:
            trainer.resume(out / "last.pt")
        except ValueError as exc:  # CheckpointError among them
            print(f"uanoa-train: {exc}", file=sys.stderr)
            return 2
    trainer.run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
