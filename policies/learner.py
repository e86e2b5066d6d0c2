"""Q-learning updates on replayed sequences: double-DQN targets (van Hasselt et al. 2016) for UANOA,
vanilla DQN targets (Mnih et al. 2015) for the comparison, Munchausen targets (Vieillard et al. 2020)
and quantile regression of the return (QR-DQN, Dabney et al. 2018) as options, and DQfD's large-margin imitation term (Hester et al. 2018) on steps that a teacher
labelled."""

from __future__ import annotations

import dataclasses

import numpy as np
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


MUNCHAUSEN_LOG_PI_FLOOR = -1.0
"""Lower clip l0 of the scaled log-policy bonus τ·ln π (Vieillard et al. 2020, §3: l0 = −1)."""


def munchausen_targets(returns: torch.Tensor, boot: torch.Tensor, q_target_taken_state: torch.Tensor,
                       actions: torch.Tensor, q_target_next: torch.Tensor, discount: float, alpha: float,
                       tau: float) -> torch.Tensor:
    """Munchausen-DQN targets (Vieillard et al. 2020, eq. 2) on n-step returns, elementwise over leading dims.

    y = G + α·clip(τ·ln π(a|s), l0, 0) + discount·boot·Σ_a' π(a'|s')·(Q_target(s', a') − τ·ln π(a'|s')),
    with π = softmax(Q_target / τ). ``returns`` G and ``boot`` come from ``n_step_returns`` (``discount``
    = γ^n); the bonus rewards the command taken at the first step of the window by the target net's own
    soft policy there (``q_target_taken_state`` (…, A), ``actions`` (…)), as Dopamine's n-step version
    does. As τ → 0 the soft value becomes the target net's max and the bonus 0 on its greedy command.
    """
    log_pi = F.log_softmax(q_target_taken_state / tau, dim=-1).gather(-1, actions[..., None]).squeeze(-1)
    bonus = alpha * (tau * log_pi).clamp(min=MUNCHAUSEN_LOG_PI_FLOOR, max=0.0)
    log_pi_next = F.log_softmax(q_target_next / tau, dim=-1)
    soft_value = (log_pi_next.exp() * (q_target_next - tau * log_pi_next)).sum(dim=-1)
    return returns + bonus + discount * boot * soft_value


def quantile_huber(predicted: torch.Tensor, target: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """QR-DQN's quantile Huber loss (Dabney et al. 2018, eq. 10) per step: ``predicted`` (…, N) quantiles at
    the midpoints τ_i = (2i + 1) / 2N, ``target`` (…, N') samples of the target return; the mean over
    every pair (i, j) of |τ_i − 1{u < 0}| · Huber_κ(u) / κ with u = target_j − predicted_i (…)."""
    n = predicted.shape[-1]
    tau = (torch.arange(n, dtype=predicted.dtype) + 0.5) / n
    u = target[..., None, :] - predicted[..., :, None]  # (…, N, N')
    huber = torch.where(u.abs() <= kappa, 0.5 * u ** 2, kappa * (u.abs() - 0.5 * kappa))
    return ((tau[:, None] - (u.detach() < 0).to(u.dtype)).abs() * huber / kappa).mean(dim=(-2, -1))


def n_step_returns(rewards: torch.Tensor, terminated: torch.Tensor, mask: torch.Tensor, gamma: float,
                   n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """n-step returns over (B, T) sequences, for the first T−n steps k.

    Returns G_k = Σ_{j<n} γ^j r_{k+j} (stopping after a termination), ``boot`` = 1 where the target
    bootstraps from step k+n (no termination in the window and k+n stored in the same episode), and
    ``complete`` = 1 where the target is exact: a termination inside the window, or ``boot``.
    """
    T = rewards.shape[1] - n
    g = torch.zeros_like(rewards[:, :T])
    alive = torch.ones_like(g)
    ended = torch.zeros_like(g)
    for j in range(n):
        valid = mask[:, j:j + T]
        g = g + alive * valid * (gamma ** j) * rewards[:, j:j + T]
        ended = torch.maximum(ended, alive * valid * terminated[:, j:j + T])
        alive = alive * valid * (1.0 - terminated[:, j:j + T])
    boot = alive * mask[:, n:n + T]
    return g, boot, torch.maximum(ended, boot)


def margin_loss(q: torch.Tensor, teacher_actions: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's supervised term per step: max_a [Q(s, a) + margin·(a ≠ a_E)] − Q(s, a_E) (≥ 0; 0 once the
    teacher's command a_E leads every other by ``margin``). ``q`` (..., A), ``teacher_actions`` (...)
    with −1 where there is no label (those steps give 0)."""
    labelled = teacher_actions >= 0
    a_e = teacher_actions.clamp(min=0)[..., None]
    bonus = torch.full_like(q, margin).scatter(-1, a_e, 0.0)
    per_step = (q + bonus).max(dim=-1).values - q.gather(-1, a_e).squeeze(-1)
    return per_step * labelled


def online_q(online: torch.nn.Module, obs: torch.Tensor, h0: torch.Tensor, actions: torch.Tensor,
             graph_steps: int, aux: bool = False, quantiles: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The online net's Q-values (B, T, A) over whole sequences, with autograd over the first
    ``graph_steps`` steps only; with ``aux``, also its auxiliary head's predictions (B, graph_steps, K)
    over those steps, with ``quantiles`` its quantiles (B, graph_steps, A, N) there (else None).

    The later steps (the n-step look-ahead) only pick the double-DQN command, detached, so they run
    without a graph from the state the earlier steps reach, with the command actually taken as the
    previous-action input: the same values and gradients as one pass over the sequence, and no backward
    work for those steps (5 of the shipped recipe's 20; time it with scripts/bench_update.py).
    """
    head_obs, head_actions = obs[:, :graph_steps], actions[:, :graph_steps]
    if aux:
        q_head, aux_pred, state = online.q_and_aux(head_obs, h0, head_actions)
    elif quantiles:
        q_head, aux_pred, state = online.q_and_quantiles(head_obs, h0, head_actions)
    else:
        (q_head, state), aux_pred = online(head_obs, h0, head_actions), None
    if graph_steps >= obs.shape[1]:
        return q_head, aux_pred
    with torch.no_grad():
        state = online.with_action(state.detach(), actions[:, graph_steps - 1])
        q_tail, _ = online(obs[:, graph_steps:], state, actions[:, graph_steps:])
    return torch.cat([q_head, q_tail], dim=1), aux_pred


def burn_in_without_graph(online: torch.nn.Module, target: torch.nn.Module,
                          batch: SequenceBatch) -> tuple[SequenceBatch, torch.Tensor, torch.Tensor]:
    """R2D2's burn-in without gradients (Kapturowski et al. 2019): each net runs without autograd
    from the stored state through each row's ``burn_steps`` burn-in steps, and the batch is cut to
    start at each row's first trained step. Returns the cut batch (B, T − max burn steps) and the
    online and target nets' states (1, B, S) at its first step. The Q-values of the trained steps
    are those of one pass over the whole sequence; only the gradient stops at the burn-in."""
    k = batch.burn_steps
    width = int(k.max())
    columns = k[:, None] + np.arange(batch.obs.shape[1] - width)[None, :]
    rows = np.arange(len(k))[:, None]
    cut = dataclasses.replace(
        batch, **{name: getattr(batch, name)[rows, columns] for name in SequenceBatch.STEP_FIELDS},
        burn_steps=np.zeros_like(k))
    obs = torch.as_tensor(batch.obs[:, :width])
    actions = torch.as_tensor(batch.actions[:, :width])
    h0 = torch.as_tensor(batch.hidden0)[None]
    steps = torch.as_tensor(k)
    with torch.no_grad():
        states = [net.state_after(obs, h0, actions, steps) for net in (online, target)]
    return cut, states[0], states[1]


def sequence_loss(online: torch.nn.Module, target: torch.nn.Module, batch: SequenceBatch, gamma: float,
                  double: bool, n_step: int = 1, imitation_weight: float = 0.0,
                  imitation_margin: float = 0.8, aux_weight: float = 0.0,
                  teacher_aux_weight: float = 0.0, detach_burn_in: bool = False,
                  aux_over_look_ahead: bool = False, munchausen_alpha: float = 0.0,
                  munchausen_tau: float = 0.03) -> tuple[torch.Tensor, dict]:
    """Huber TD loss over the trained steps of a batch of sequences, with ``n_step`` returns.

    Both nets start from the stored actor state and run over the whole sequence, burn-in included; by
    default the gradient flows back through the burn-in too (R2D2 stops it there: ``detach_burn_in``).
    A step is trained only if its n-step target is complete: the episode terminated inside the window,
    or step k+n is stored in the same episode (targets cut by a time limit are skipped).
    Each sequence's loss is scaled by its importance-sampling weight; ``stats["priority"]`` (B,) is
    R2D2's new priority per sequence, 0.9·max + 0.1·mean of |TD error| over its trained steps.
    With ``imitation_weight`` λ > 0, λ times the mean ``margin_loss`` over the trained steps that carry a
    teacher's label is added (DQfD, Hester et al. 2018, who use λ = 1 and a margin of 0.8).
    With ``aux_weight`` > 0 (a net with an auxiliary head), that weight times the mean squared error of
    the head's predictions of ``batch.aux_targets`` over the stored steps before the look-ahead is added.
    With ``teacher_aux_weight`` > 0 the auxiliary head's outputs are instead logits of the teacher's
    command: that weight times their cross-entropy over those steps with a label is added. The
    Q-values are left to the TD loss, unlike the margin term (policy distillation as an auxiliary task).
    The look-ahead steps then run without autograd, as without an auxiliary term (``online_q``);
    ``aux_over_look_ahead`` keeps them in the graph and in the auxiliary terms (the rule of the runs
    saved before that option existed).
    With ``detach_burn_in`` the burn-in runs without autograd (``burn_in_without_graph``): the same loss
    value, a gradient that stops at the first trained step, and auxiliary terms over the steps from
    there on only.
    With ``munchausen_alpha`` α > 0 the targets are Munchausen ones (``munchausen_targets``, temperature
    ``munchausen_tau``) in place of the double-DQN or DQN ones.
    A net with a quantile head (``quantiles`` > 0) fits its quantiles of the command taken to the target
    net's quantiles of the double-DQN command, shifted and scaled by the n-step return (QR-DQN with
    double-DQN selection, ``quantile_huber``) in place of the Huber loss on Q; |TD error| is then taken
    between the means. Neither the auxiliary terms nor Munchausen targets go with it.
    """
    n = n_step
    h0_online = h0_target = torch.as_tensor(batch.hidden0)[None]
    if detach_burn_in and batch.burn_steps.max() > 0:
        batch, h0_online, h0_target = burn_in_without_graph(online, target, batch)
    obs = torch.as_tensor(batch.obs)
    actions = torch.as_tensor(batch.actions)
    aux = aux_weight > 0 or teacher_aux_weight > 0
    distributional = getattr(online, "quantiles", 0) > 0
    if distributional and (aux or munchausen_alpha > 0):
        raise ValueError("a quantile head trains without auxiliary terms or Munchausen targets: drop one")
    aux_steps = obs.shape[1] if aux_over_look_ahead else obs.shape[1] - n
    q_online, extra = online_q(online, obs, h0_online, actions, aux_steps if aux else obs.shape[1] - n, aux,
                               distributional)
    aux_pred, z_online = (None, extra) if distributional else (extra, None)
    with torch.no_grad():
        if distributional:
            q_target, z_target, _ = target.q_and_quantiles(obs, h0_target, actions)
        else:
            q_target, _ = target(obs, h0_target, actions)
    rewards = torch.as_tensor(batch.rewards)
    term = torch.as_tensor(batch.terminated)
    mask = torch.as_tensor(batch.mask)
    T = obs.shape[1] - n
    learn = torch.as_tensor(batch.learn)[:, :T]
    g, boot, complete = n_step_returns(rewards, term, mask, gamma, n)
    weight = learn * complete
    q_taken = q_online[:, :T].gather(-1, actions[:, :T, None]).squeeze(-1)
    if distributional:
        a_next = q_online[:, n:].detach().argmax(dim=-1) if double else q_target[:, n:].argmax(dim=-1)
        z_next = z_target[:, n:].gather(2, a_next[..., None, None].expand(-1, -1, 1, z_target.shape[-1])).squeeze(2)
        z_y = g[..., None] + (gamma ** n) * boot[..., None] * z_next  # (B, T, N): samples of the target return
        z_taken = z_online.gather(2, actions[:, :T, None, None].expand(-1, -1, 1, z_next.shape[-1])).squeeze(2)
        per_step, y = quantile_huber(z_taken, z_y), z_y.mean(dim=-1)
    else:
        if munchausen_alpha > 0:
            y = munchausen_targets(g, boot, q_target[:, :T], actions[:, :T], q_target[:, n:], gamma ** n,
                                   munchausen_alpha, munchausen_tau)
        else:
            y = td_targets(g, 1.0 - boot, q_online[:, n:].detach(), q_target[:, n:], gamma ** n, double)
        per_step = F.smooth_l1_loss(q_taken, y, reduction="none")
    n = weight.sum().clamp(min=1.0)
    loss = (per_step * weight * torch.as_tensor(batch.weight)[:, None]).sum() / n
    td = (q_taken.detach() - y).abs() * weight
    priority = 0.9 * td.max(dim=1).values + 0.1 * td.sum(dim=1) / weight.sum(dim=1).clamp(min=1.0)
    stats = {"q_mean": float((q_taken.detach() * weight).sum() / n), "trained_steps": float(n),
             "priority": priority.numpy()}
    if imitation_weight > 0:
        teacher = torch.as_tensor(batch.teacher_actions)[:, :T]
        labelled = learn * (teacher >= 0)
        imitation = (margin_loss(q_online[:, :T], teacher, imitation_margin) * labelled).sum() \
            / labelled.sum().clamp(min=1.0)
        loss = loss + imitation_weight * imitation
        stats["imitation_loss"] = float(imitation.detach())
        agree = (q_online[:, :T].detach().argmax(dim=-1) == teacher).float()
        stats["teacher_agreement"] = float((agree * labelled).sum() / labelled.sum().clamp(min=1.0))
    if aux_weight > 0:
        mask_all = torch.as_tensor(batch.mask)[:, :aux_steps]
        aux_error = ((aux_pred - torch.as_tensor(batch.aux_targets)[:, :aux_steps]) ** 2).mean(dim=-1)
        aux_loss = (aux_error * mask_all).sum() / mask_all.sum().clamp(min=1.0)
        loss = loss + aux_weight * aux_loss
        stats["aux_loss"] = float(aux_loss.detach())
    if teacher_aux_weight > 0:
        teacher = torch.as_tensor(batch.teacher_actions)[:, :aux_steps]
        labelled = torch.as_tensor(batch.mask)[:, :aux_steps] * (teacher >= 0)
        ce = F.cross_entropy(aux_pred.flatten(0, 1), teacher.clamp(min=0).flatten(), reduction="none")
        teacher_loss = (ce.view_as(labelled) * labelled).sum() / labelled.sum().clamp(min=1.0)
        loss = loss + teacher_aux_weight * teacher_loss
        stats["teacher_aux_loss"] = float(teacher_loss.detach())
        agree = (aux_pred.detach().argmax(dim=-1) == teacher).float()
        stats["teacher_agreement"] = float((agree * labelled).sum() / labelled.sum().clamp(min=1.0))
    stats["loss"] = float(loss.detach())
    return loss, stats
