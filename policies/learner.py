"""Q-learning updates on replayed sequences: double-DQN targets (van Hasselt et al. 2016) for UANOA,
vanilla DQN targets (Mnih et al. 2015) for the comparison."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from policies.replay import SequenceBatch


def td_targets(rewards: torch.Tensor, terminated: torch.Tensor, q_online_next: torch.Tensor,
               q_target_next: torch.Tensor, gamma: float, double: bool) -> torch.Tensor:
    """One-step targets y = r + γ (1 − terminated) Q_target(s', a'), elementwise over leading dims.

    Double DQN: a' = argmax Q_online(s'), valued by the target net. DQN: the target net's own max.
    """
    if double:
        a_next = q_online_next.argmax(dim=-1, keepdim=True)
        v_next = q_target_next.gather(-1, a_next).squeeze(-1)
    else:
        v_next = q_target_next.max(dim=-1).values
    return rewards + gamma * (1.0 - terminated) * v_next


def sequence_loss(online: torch.nn.Module, target: torch.nn.Module, batch: SequenceBatch, gamma: float,
                  double: bool) -> tuple[torch.Tensor, dict]:
    """Huber TD loss over the trained steps of a batch of sequences.

    Both nets start from the stored actor state and run over the whole sequence (burn-in included, as
    R2D2 does); a step is trained only if its successor is in the same episode or it ended the episode.
    """
    obs = torch.as_tensor(batch.obs)
    h0 = torch.as_tensor(batch.hidden0)[None]
    q_online, _ = online(obs, h0)
    with torch.no_grad():
        q_target, _ = target(obs, h0)
    actions = torch.as_tensor(batch.actions)
    rewards = torch.as_tensor(batch.rewards)
    term = torch.as_tensor(batch.terminated)
    mask = torch.as_tensor(batch.mask)
    learn = torch.as_tensor(batch.learn)[:, :-1]
    y = td_targets(rewards[:, :-1], term[:, :-1], q_online[:, 1:].detach(), q_target[:, 1:], gamma, double)
    weight = learn * torch.maximum(mask[:, 1:], term[:, :-1])
    q_taken = q_online[:, :-1].gather(-1, actions[:, :-1, None]).squeeze(-1)
    per_step = F.smooth_l1_loss(q_taken, y, reduction="none")
    n = weight.sum().clamp(min=1.0)
    loss = (per_step * weight).sum() / n
    return loss, {"loss": float(loss.detach()), "q_mean": float((q_taken.detach() * weight).sum() / n), "trained_steps": float(n)}
