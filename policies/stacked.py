"""Several recurrent Q-nets of one shape run as one: each layer's weights stacked along a member axis.

An ensemble (``policies.ensemble.QEnsemble``) that loops over its members pays the per-call cost of
every layer once per member, which dominates at the companion's batch of one boat. ``StackedQNets``
copies M ``RecurrentQNet`` members into tensors (M, in, out) and runs each layer once for all of them
with a batched matrix product (``torch.baddbmm``), and the GRU step with PyTorch's gate equations
(r, z, n; ``torch.nn.GRU``'s documentation). It runs one decision step; training never uses it. The
members must share the architecture (``architecture``); ``stackable`` says whether they do.

At one boat, eager PyTorch's cost per operation is a large part of a decision, so ``traced_vote``
records the vote once with TorchScript's tracer and freezes it: the same values, about a quarter
sooner (``scripts/bench_policy.py`` times both in one run), for a trace of a few hundredths of a
second when the companion starts (``QEnsemble.warm_up``).
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from typing import Iterator, List, Tuple

import torch
from torch import nn

from policies.networks import DuelingOutput, QuantileOutput, RecurrentQNet, split_inputs
from sim.observation import observation_size


@contextmanager
def quiet_jit() -> Iterator[None]:
    """torch 2.13 marks torch.jit as deprecated (in favour of torch.export); it works, and libtorch and
    small boards still run TorchScript, so its warnings are kept out of the companion's log."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*torch\.jit.*")
        # the input-size check of networks.split_inputs, fixed for a given net
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning, message=r".*Python boolean.*")
        yield


class StackedLinear(nn.Module):
    """M ``nn.Linear`` layers of one shape: (M, B, in) -> (M, B, out)."""

    def __init__(self, layers: List[nn.Linear]) -> None:
        super().__init__()
        self.weight_t = nn.Parameter(torch.stack([l.weight.detach().t() for l in layers]), requires_grad=False)
        self.bias = nn.Parameter(torch.stack([l.bias.detach() for l in layers])[:, None, :], requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight_t)


class StackedDueling(nn.Module):
    """M ``DuelingOutput`` layers: Q = V + A − mean(A), per member."""

    def __init__(self, layers: List[DuelingOutput]) -> None:
        super().__init__()
        self.value = StackedLinear([l.value for l in layers])
        self.advantage = StackedLinear([l.advantage for l in layers])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        advantage = self.advantage(x)
        return self.value(x) + advantage - advantage.mean(dim=-1, keepdim=True)


class StackedQuantileMean(nn.Module):
    """M ``QuantileOutput`` layers, each giving the mean of its quantiles: (M, B, in) -> (M, B, A)."""

    def __init__(self, layers: List[QuantileOutput]) -> None:
        super().__init__()
        self.linear = StackedLinear([l.linear for l in layers])
        self.n_actions, self.n_quantiles = layers[0].n_actions, layers[0].n_quantiles

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.linear(x)
        return z.view(z.shape[0], z.shape[1], self.n_actions, self.n_quantiles).mean(dim=-1)


def _stack_sequential(stacks: List[nn.Sequential]) -> nn.Sequential:
    """The layers of M ``nn.Sequential`` of Linear / ReLU / DuelingOutput / QuantileOutput, stacked position by position."""
    layers: List[nn.Module] = []
    for group in zip(*stacks):
        if isinstance(group[0], nn.Linear):
            layers.append(StackedLinear(list(group)))
        elif isinstance(group[0], DuelingOutput):
            layers.append(StackedDueling(list(group)))
        elif isinstance(group[0], QuantileOutput):
            layers.append(StackedQuantileMean(list(group)))
        elif isinstance(group[0], nn.ReLU):
            layers.append(nn.ReLU())
        else:
            raise TypeError(f"cannot stack a {type(group[0]).__name__} layer")
    return nn.Sequential(*layers)


def architecture(net: RecurrentQNet) -> tuple:
    """What nets must share to run stacked: their inputs and the shapes of the layers that act."""
    shapes = tuple((k, tuple(v.shape)) for k, v in net.state_dict().items() if not k.startswith("aux_head"))
    return net.prev_action, net.memory_sectors, net.route, shapes


def stackable(nets: list) -> bool:
    """Whether these nets can run as one ``StackedQNets``: two or more ``RecurrentQNet`` of one architecture."""
    return (len(nets) > 1 and all(type(n) is RecurrentQNet for n in nets)
            and len({architecture(n) for n in nets}) == 1)


class StackedQNets(nn.Module):
    """One decision step of M ``RecurrentQNet`` of one architecture.

    ``forward(obs (B, D), state (B, M·S))`` -> ``(q (M, B, A), gru_state (M, B, H))``, where ``state``
    holds the members' recurrent states side by side (each S = H + the previous-command one-hot where
    the nets take it), as ``QEnsemble`` keeps them. Values equal each member's own forward pass (test).
    The weights are copied when it is built: later changes to the members do not reach it.
    """

    def __init__(self, nets: List[RecurrentQNet]) -> None:
        super().__init__()
        if not stackable(nets):
            raise ValueError("only two or more RecurrentQNet of one architecture can be stacked")
        first = nets[0]
        self.members = len(nets)
        self.n_rays, self.memory_sectors, self.route = first.n_rays, first.memory_sectors, first.route
        self.hidden, self.n_actions, self.prev_action = first.hidden, first.n_actions, first.prev_action
        self.state_size = first.state_size
        self.embed = _stack_sequential([n.embed for n in nets])
        self.head = _stack_sequential([n.head for n in nets])
        grus = [n.gru for n in nets]
        self.w_ih_t = nn.Parameter(torch.stack([g.weight_ih_l0.detach().t() for g in grus]), requires_grad=False)
        self.w_hh_t = nn.Parameter(torch.stack([g.weight_hh_l0.detach().t() for g in grus]), requires_grad=False)
        self.b_ih = nn.Parameter(torch.stack([g.bias_ih_l0.detach() for g in grus])[:, None, :], requires_grad=False)
        self.b_hh = nn.Parameter(torch.stack([g.bias_hh_l0.detach() for g in grus])[:, None, :], requires_grad=False)

    def forward(self, obs: torch.Tensor, state: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h_next = self.gru_step(obs, state)
        return self.head(h_next), h_next

    def gru_step(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The members' GRU states (M, B, H) after one step from ``state`` (B, M·S), before the head."""
        batch = obs.shape[0]
        laser, position = split_inputs(obs, self.n_rays, self.memory_sectors, self.route)
        states = state.reshape(batch, self.members, self.state_size).transpose(0, 1)  # (M, B, S)
        h = states[..., : self.hidden]
        parts = [self.embed(laser.expand(self.members, -1, -1)), position.expand(self.members, -1, -1)]
        if self.prev_action:
            parts.append(states[..., self.hidden:])
        gates_x = torch.baddbmm(self.b_ih, torch.cat(parts, dim=-1), self.w_ih_t)
        gates_h = torch.baddbmm(self.b_hh, h, self.w_hh_t)
        xr, xz, xn = gates_x.chunk(3, dim=-1)
        hr, hz, hn = gates_h.chunk(3, dim=-1)
        reset = torch.sigmoid(xr + hr)
        update = torch.sigmoid(xz + hz)
        new = torch.tanh(xn + reset * hn)
        return new + update * (h - new)

    def vote(self, obs: torch.Tensor, state: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The members' mean Q-values (B, A) and their states side by side (B, M·S) after the command
        of that mean, which every member is given."""
        q, gru_state = self.forward(obs, state)
        mean = q.mean(dim=0)
        return mean, self.with_action(gru_state, mean.argmax(dim=-1))

    def with_action(self, gru_state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The members' states side by side (B, M·S): each GRU state with the command taken (B,)."""
        parts = [gru_state]
        if self.prev_action:
            onehot = nn.functional.one_hot(actions.long(), self.n_actions).to(gru_state.dtype)
            parts.append(onehot.expand(self.members, -1, -1))
        return torch.cat(parts, dim=-1).transpose(0, 1).reshape(gru_state.shape[1], -1)


class _Vote(nn.Module):
    """``StackedQNets.vote`` as a module's forward, for the tracer."""

    def __init__(self, stacked: StackedQNets) -> None:
        super().__init__()
        self.stacked = stacked

    def forward(self, obs: torch.Tensor, state: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        return self.stacked.vote(obs, state)


def traced_vote(stacked: StackedQNets) -> torch.jit.ScriptModule:
    """``stacked.vote`` traced at one boat and frozen: ``(obs (B, D), state (B, M·S)) -> (mean q (B, A),
    state (B, M·S))`` with the eager values (test), for any B. Later changes to ``stacked`` do not reach it."""
    obs = torch.zeros(1, observation_size(stacked.n_rays, stacked.memory_sectors, stacked.route))
    state = torch.zeros(1, stacked.members * stacked.state_size)
    with quiet_jit(), torch.no_grad():
        return torch.jit.freeze(torch.jit.trace(_Vote(stacked).eval(), (obs, state), check_trace=False).eval())
