"""Q-networks. Layer sizes from Yan et al. 2021, Table 1.

UANOA: laser ranges → Linear 256 ReLU → Linear 256 ReLU → Linear 128 ReLU, concatenated with the
3-vector position input (131) → GRU 128 (tanh) → Linear 128 ReLU → Linear 64 ReLU → Linear 13.
The table gives 128 units for the seventh layer and the text 64; we follow the text (``head_units``
sets it). The paper's "softmax" on the output is dropped: Q-values are not probabilities, actions are
taken by argmax.

Optionally (``prev_action=True``, as in R2D2, Kapturowski et al. 2019) the GRU also receives the
previous rudder command as a one-hot vector. The boat's rudder and yaw respond with a lag of seconds,
so the command given half a second ago is part of the state the policy has to remember; the
observation (ranges and goal, as in the paper) does not carry it. The recurrent state is then the GRU
state followed by that one-hot vector (zeros at the start of an episode), and ``forward`` returns the
state with the greedy action filled in; a caller that explores overwrites it with the action it took.

Optionally (``dueling=True``, Wang et al. 2016, as R2D2 uses) the last layer is split into a state
value V and 13 advantages A, and Q = V + A − mean(A). Neighbouring rudder commands differ little in
value, and the split lets every update move the shared V. The paper's layers are otherwise unchanged.

Optionally (``quantiles`` N > 0, QR-DQN, Dabney et al. 2018) the last layer gives N quantiles of the
return for each command instead of one value; Q is their mean, so acting, voting and export read Q
as before, and the learner fits the quantiles (``policies.learner.quantile_huber``).

DQN (the paper's comparison): the same layers with the GRU removed.

With ``memory_sectors`` S > 0 (observation v2, ``sim.memory``), the S remembered-return sectors that
follow the position input join the laser proximities at the input of the first layer, which then has
R + S inputs; the rest is unchanged. With ``route_hint`` (observation v3, ``sim.route``) its 3 values,
which come last, join the position input, which then has 6 values.

With ``aux_outputs`` K > 0 a linear head reads the GRU's outputs and predicts K auxiliary targets
(``uanoa-train --aux-seen-rays``: the proximities all round the boat of the obstacles its fan has shown,
``policies.seen_chart``), trained beside the Q-loss so that the GRU learns to hold a map of what it has
seen, as the auxiliary depth prediction of Mirowski et al. 2017 shapes a navigating agent's memory.
It takes no part in acting: ``forward`` and the exported network never call it.

With ``bf16_embedding`` set on a net (an attribute, not a layer: ``uanoa-train --bf16-embedding`` sets it on
the nets it trains; loaded nets never have it), the three embedding layers multiply in bfloat16 under CPU
autocast and hand float32 on; the GRU, the head and the loss stay float32. The embedding holds most of
the multiply-adds of a step, and CPUs with AVX-512 BF16 run them faster so (``scripts/bench_update.py
--bf16-embedding``); CPUs without it run them far slower (``cpu_has_native_bf16``). The weights stay
float32, so a checkpoint acts as any other.
"""

from __future__ import annotations

import torch
from torch import nn

from sim.route import ROUTE_FEATURES


def _embedding(n_inputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_inputs, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                         nn.Linear(256, 128), nn.ReLU())


class LaserEmbedding(nn.Module):
    """Base of the Q-nets: their ``embed`` layers applied to the laser input, float32 out, multiplied in
    bfloat16 under CPU autocast while ``bf16_embedding`` is set (module docstring). TorchScript skips the
    bfloat16 path (``torch.jit.is_scripting``), so an exported net has the float32 one only."""

    def __init__(self) -> None:
        super().__init__()
        self.bf16_embedding = False  # training sets it; never saved

    def embedded(self, laser: torch.Tensor) -> torch.Tensor:
        if self.bf16_embedding and not torch.jit.is_scripting():
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return self.embed(laser).float()
        return self.embed(laser)


def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 in hardware (AVX-512 BF16 or AMX, as torch reports it).

    Without it CPU autocast emulates the format: ``scripts/bench_update.py --bf16-embedding`` timed an
    update 3.3-3.7 times slower on an AVX2-only AMD EPYC (docs/EXPERIMENTS.md, "The embedding in bfloat16")."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")  # torch.cpu's own probes (private)
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def split_inputs(obs: torch.Tensor, n_rays: int, memory_sectors: int, route: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Observation (…, R+3+S+W) with ``route`` = W route-hint values (0 or 3) → the first layer's input
    (…, R+S) and the position input (…, 3+W)."""
    if obs.shape[-1] != n_rays + 3 + memory_sectors + route:
        raise ValueError("the observation's width is not this network's rays + 3 + memory sectors (+ route hint): "
                         "the fan or the memory differs from the one the network was trained on")
    position = obs[..., n_rays:n_rays + 3]
    if route:
        position = torch.cat([position, obs[..., obs.shape[-1] - route:]], dim=-1)
    if not memory_sectors:
        return obs[..., :n_rays], position
    return torch.cat([obs[..., :n_rays], obs[..., n_rays + 3:n_rays + 3 + memory_sectors]], dim=-1), position


class DuelingOutput(nn.Module):
    """Q = V + A − mean(A) from one feature vector (Wang et al. 2016): (…, n_in) → (…, n_actions)."""

    def __init__(self, n_in: int, n_actions: int) -> None:
        super().__init__()
        self.value = nn.Linear(n_in, 1)
        self.advantage = nn.Linear(n_in, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        advantage = self.advantage(x)
        return self.value(x) + advantage - advantage.mean(dim=-1, keepdim=True)


class QuantileOutput(nn.Module):
    """N quantiles of the return per command (QR-DQN, Dabney et al. 2018): ``quantiles`` gives
    (…, n_actions, N); ``forward`` gives their mean, the Q-values (…, n_actions)."""

    def __init__(self, n_in: int, n_actions: int, n_quantiles: int) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.n_quantiles = n_quantiles
        self.linear = nn.Linear(n_in, n_actions * n_quantiles)

    def quantiles(self, x: torch.Tensor) -> torch.Tensor:
        z = self.linear(x)
        return z.view(list(z.shape[:-1]) + [self.n_actions, self.n_quantiles])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.quantiles(x).mean(dim=-1)


def _head(n_in: int, head_units: int, n_actions: int, dueling: bool = False, quantiles: int = 0) -> nn.Sequential:
    if quantiles and dueling:
        raise ValueError("a quantile head has no dueling form here: choose one")
    if quantiles:
        output: nn.Module = QuantileOutput(head_units, n_actions, quantiles)
    else:
        output = DuelingOutput(head_units, n_actions) if dueling else nn.Linear(head_units, n_actions)
    return nn.Sequential(nn.Linear(n_in, 128), nn.ReLU(), nn.Linear(128, head_units), nn.ReLU(), output)


class RecurrentQNet(LaserEmbedding):
    """UANOA network. ``forward(obs (B, T, R+3), state (1, B, S), actions (B, T) | None) -> (q (B, T, A), state)``.

    ``actions`` (the commands taken at each step of a replayed sequence) feed the previous-action input
    from the second step on; without them only one step (T = 1) can be run with ``prev_action``.
    """

    recurrent = True

    def __init__(self, n_rays: int = 13, n_actions: int = 13, hidden: int = 128, head_units: int = 64,
                 prev_action: bool = False, memory_sectors: int = 0, dueling: bool = False,
                 route_hint: bool = False, aux_outputs: int = 0, quantiles: int = 0) -> None:
        super().__init__()
        self.n_rays = n_rays
        self.quantiles = quantiles
        self.memory_sectors = memory_sectors
        self.route = ROUTE_FEATURES if route_hint else 0
        self.n_actions = n_actions
        self.hidden = hidden
        self.prev_action = prev_action
        self.embed = _embedding(n_rays + memory_sectors)
        self.gru = nn.GRU(128 + 3 + self.route + (n_actions if prev_action else 0), hidden, batch_first=True)
        self.head = _head(hidden, head_units, n_actions, dueling, quantiles)
        if aux_outputs:
            self.aux_head = nn.Linear(hidden, aux_outputs)

    @property
    def state_size(self) -> int:
        return self.hidden + (self.n_actions if self.prev_action else 0)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, self.state_size)

    def forward(self, obs: torch.Tensor, state: torch.Tensor,
                actions: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        out, h = self._recur(obs, state, actions)
        q = self.head(out)
        return q, self._next_state(q, h)

    def q_and_aux(self, obs: torch.Tensor, state: torch.Tensor,
                  actions: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``forward``'s Q and state, with the auxiliary head's predictions (B, T, K) from the same GRU
        outputs between them (``aux_outputs`` > 0; training only, the policy never reads them)."""
        out, h = self._recur(obs, state, actions)
        q = self.head(out)
        return q, self.aux_head(out), self._next_state(q, h)

    def q_and_quantiles(self, obs: torch.Tensor, state: torch.Tensor,
                        actions: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``forward``'s Q and state, with the quantiles (B, T, A, N) that Q is the mean of between them
        (``quantiles`` > 0; the learner fits them)."""
        out, h = self._recur(obs, state, actions)
        z = self.head[-1].quantiles(self.head[:-1](out))
        q = z.mean(dim=-1)
        return q, z, self._next_state(q, h)

    def state_after(self, obs: torch.Tensor, state: torch.Tensor, actions: torch.Tensor,
                    steps: torch.Tensor) -> torch.Tensor:
        """The state (1, B, S) after the first ``steps[b]`` (0 … T) steps of each row b of a replayed
        sequence, the commands taken feeding the previous-action input (as ``forward`` over those steps
        with each row cut to its own length, then ``with_action`` of its last command taken)."""
        out, _ = self._recur(obs, state, actions)
        rows = torch.arange(obs.shape[0])
        h = torch.cat([state[0, :, : self.hidden].unsqueeze(1), out], dim=1)[rows, steps]  # (B, H)
        if not self.prev_action:
            return h[None]
        taken = nn.functional.one_hot(actions.clamp(min=0), self.n_actions).to(state.dtype)
        prev = torch.cat([state[0, :, self.hidden:].unsqueeze(1), taken], dim=1)[rows, steps]
        return torch.cat([h, prev], dim=-1)[None]

    def _recur(self, obs: torch.Tensor, state: torch.Tensor,
               actions: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """GRU outputs (B, T, hidden) and its last state (1, B, hidden)."""
        laser, position = split_inputs(obs, self.n_rays, self.memory_sectors, self.route)
        x = torch.cat([self.embedded(laser), position], dim=-1)
        h = state[..., : self.hidden].contiguous()
        if not self.prev_action:
            return self.gru(x, h)
        prev0 = state[0, :, self.hidden:].unsqueeze(1)  # (B, 1, A)
        steps = obs.shape[1]
        if steps > 1:
            if actions is None:
                raise ValueError("a sequence needs the actions taken for the previous-action input")
            later = nn.functional.one_hot(actions[:, : steps - 1].clamp(min=0), self.n_actions).to(obs.dtype)
            prev = torch.cat([prev0, later], dim=1)
        else:
            prev = prev0
        return self.gru(torch.cat([x, prev], dim=-1), h)

    def _next_state(self, q: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The recurrent state after the last step: the GRU's, then the greedy command's one-hot."""
        if not self.prev_action:
            return h
        greedy = nn.functional.one_hot(q[:, -1].argmax(dim=-1), self.n_actions).to(q.dtype)
        return torch.cat([h, greedy.unsqueeze(0)], dim=-1)

    def with_action(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``state`` (1, B, S) with its previous-action part set to ``actions`` (B,) (no-op without it)."""
        if not self.prev_action:
            return state
        onehot = nn.functional.one_hot(actions.long(), self.n_actions).to(state.dtype)
        return torch.cat([state[..., : self.hidden], onehot.unsqueeze(0)], dim=-1)


class FeedForwardQNet(LaserEmbedding):
    """DQN network: UANOA's layers without the GRU. Same call signature; ``h`` is passed through."""

    recurrent = False

    def __init__(self, n_rays: int = 13, n_actions: int = 13, hidden: int = 128, head_units: int = 64,
                 memory_sectors: int = 0, dueling: bool = False, route_hint: bool = False) -> None:
        super().__init__()
        self.n_rays = n_rays
        self.memory_sectors = memory_sectors
        self.route = ROUTE_FEATURES if route_hint else 0
        self.hidden = hidden
        self.embed = _embedding(n_rays + memory_sectors)
        self.head = _head(128 + 3 + self.route, head_units, n_actions, dueling)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, 1)

    def forward(self, obs: torch.Tensor, h: torch.Tensor,
                actions: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        laser, position = split_inputs(obs, self.n_rays, self.memory_sectors, self.route)
        return self.head(torch.cat([self.embedded(laser), position], dim=-1)), h

    def with_action(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return state
