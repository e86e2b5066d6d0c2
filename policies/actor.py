"""The actor process of ``uanoa-train --actor-process``: the boats sail on one core while the learner
trains on the other.

On this 2-core machine a synchronous run alternates between stepping 64 boats (about 25 ms) and one
gradient update (about 50 ms, ``scripts/bench_update.py``), each on one core. Here a second process
runs the ``policies.rollout.Rollout`` and sends every step through a bounded queue; the learner stores
it, updates, and publishes its weights to shared memory every ``WEIGHT_SYNC_UPDATES`` updates, which
the actor loads before its next step (as Ape-X and R2D2 do, Horgan et al. 2018, Kapturowski et al.
2019). When the learner falls behind, the full queue holds the actor back, so the replay ratio stays
as configured. The price is bit-reproducibility: which weights act at a step depends on timing.
"""

from __future__ import annotations

import copy
import queue
import time
import traceback
from dataclasses import asdict
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.multiprocessing as mp

from policies.rollout import Episode, Transitions

if TYPE_CHECKING:
    from policies.train import TrainConfig

WEIGHT_SYNC_UPDATES = 10
"""The learner publishes its weights to the actor every this many updates (about half a second)."""

QUEUE_STEPS = 8
"""Batched steps the queue holds before the actor waits for the learner."""

POLL_S = 0.5
"""How often a blocked side looks whether the other is still alive."""

CLOSE_S = 10.0
"""How long the learner waits for the actor to stop before terminating it."""


def _actor_main(cfg: dict, net: torch.nn.Module, shared: torch.nn.Module, version, lock, out: mp.Queue,
                stop, env_steps: int) -> None:
    """Body of the actor process: step the boats until the budget is spent or ``stop`` is set."""
    from policies.train import TrainConfig, epsilon_at, teacher_drive_at, training_rollout  # (circular import)
    try:
        torch.set_num_threads(1)
        c = TrainConfig(**cfg)
        seen = -1
        rollout = training_rollout(c, net, np.random.default_rng([c.seed, 1]))
        while env_steps < c.env_steps and not stop.is_set():
            if version.value != seen:
                with lock:
                    net.load_state_dict(shared.state_dict())
                    seen = version.value
            eps = epsilon_at(c, env_steps)
            item = rollout.step(eps, teacher_drive_at(c, env_steps)) + (eps,)
            env_steps += c.lanes
            while not stop.is_set():
                try:
                    out.put(item, timeout=POLL_S)
                    break
                except queue.Full:
                    continue
    except Exception:  # the learner re-raises it with this text
        out.put(("error", traceback.format_exc()))


class ActorProcess:
    """Starts the actor on ``net``'s architecture and weights; ``receive`` its steps, ``publish`` weights."""

    def __init__(self, cfg: TrainConfig, net: torch.nn.Module, env_steps: int) -> None:
        ctx = mp.get_context("spawn")
        self.shared = _copy(net).share_memory()
        self.version = ctx.Value("l", 0)
        self.lock = ctx.Lock()
        self.queue = ctx.Queue(maxsize=QUEUE_STEPS)
        self.stop_event = ctx.Event()
        self.process = ctx.Process(target=_actor_main, name="uanoa-actor", daemon=True,
                                   args=(asdict(cfg), _copy(net), self.shared, self.version, self.lock,
                                         self.queue, self.stop_event, env_steps))
        self.process.start()

    def publish(self, net: torch.nn.Module) -> None:
        """Copy ``net``'s weights to the actor (it loads them before its next step)."""
        with self.lock:
            for dst, src in zip(self.shared.state_dict().values(), net.state_dict().values()):
                dst.copy_(src)
            self.version.value += 1

    def receive(self, block: bool) -> list[tuple[Transitions, list[Episode], float]]:
        """The steps waiting in the queue (at least one if ``block``): (transitions, episodes, ε)."""
        items = []
        while True:
            try:
                item = self.queue.get(timeout=POLL_S) if block and not items else self.queue.get_nowait()
            except queue.Empty:
                if items or not block:
                    return items
                if not self.process.is_alive():
                    raise RuntimeError(f"the actor process ended (exit code {self.process.exitcode}) "
                                       "before the run's budget was collected")
                continue
            if isinstance(item[0], str):  # ("error", traceback) from the actor
                raise RuntimeError(f"the actor process failed:\n{item[1]}")
            items.append(item)

    def close(self) -> None:
        """Stop the actor and wait for it (terminated if it has not stopped within ``CLOSE_S``)."""
        self.stop_event.set()
        deadline = time.monotonic() + CLOSE_S
        while self.process.is_alive() and time.monotonic() < deadline:
            try:  # drain: a process exits only once what it queued has been read
                while True:
                    self.queue.get_nowait()
            except queue.Empty:
                pass
            self.process.join(timeout=0.1)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()


def _copy(net: torch.nn.Module) -> torch.nn.Module:
    return copy.deepcopy(net).eval()
