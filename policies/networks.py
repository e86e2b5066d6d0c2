"""Q-networks. Layer sizes from Yan et al. 2021, Table 1.

UANOA: laser ranges → Linear 256 ReLU → Linear 256 ReLU → Linear 128 ReLU, concatenated with the
3-vector position input (131) → GRU 128 (tanh) → Linear 128 ReLU → Linear 64 ReLU → Linear 13.
The table gives 128 units for the seventh layer and the text 64; we follow the text (``head_units``
sets it). The paper's "softmax" on the output is dropped: Q-values are not probabilities, actions are
taken by argmax.

DQN (the paper's comparison): the same layers with the GRU removed.
"""

from __future__ import annotations

import torch
from torch import nn


def _embedding(n_rays: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_rays, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                         nn.Linear(256, 128), nn.ReLU())


def _head(n_in: int, head_units: int, n_actions: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, 128), nn.ReLU(), nn.Linear(128, head_units), nn.ReLU(),
                         nn.Linear(head_units, n_actions))


class RecurrentQNet(nn.Module):
    """UANOA network. ``forward(obs (B, T, R+3), h (1, B, 128)) -> (q (B, T, A), h)``."""

    recurrent = True

    def __init__(self, n_rays: int = 13, n_actions: int = 13, hidden: int = 128, head_units: int = 64) -> None:
        super().__init__()
        self.n_rays = n_rays
        self.hidden = hidden
        self.embed = _embedding(n_rays)
        self.gru = nn.GRU(128 + 3, hidden, batch_first=True)
        self.head = _head(hidden, head_units, n_actions)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, self.hidden)

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.embed(obs[..., : self.n_rays]), obs[..., self.n_rays:]], dim=-1)
        out, h = self.gru(x, h)
        return self.head(out), h


class FeedForwardQNet(nn.Module):
    """DQN network: UANOA's layers without the GRU. Same call signature; ``h`` is passed through."""

    recurrent = False

    def __init__(self, n_rays: int = 13, n_actions: int = 13, hidden: int = 128, head_units: int = 64) -> None:
        super().__init__()
        self.n_rays = n_rays
        self.hidden = hidden
        self.embed = _embedding(n_rays)
        self.head = _head(128 + 3, head_units, n_actions)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(1, batch, 1)

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.embed(obs[..., : self.n_rays]), obs[..., self.n_rays:]], dim=-1)
        return self.head(x), h
