"""The ICSDICE objectives, shared by the tabular and the neural backend (torch tensors).

Notation as in the paper: δ_V(s,a) = r + γV(s') − V(s); ξ_r the regularisation temperature;
f(x) = (x − 1)² (χ²) with conjugate f* and optimal correction w* = f*'.

Batches are (..., B): the losses reduce over the last axis only, so a leading member axis (M, B)
gives one independent loss per member (sum them for one optimiser step); ξ_r may be a float or a
(M, 1) tensor (a sweep over members).
"""

from __future__ import annotations

import torch


def f_star(y: torch.Tensor, truncated: bool = False) -> torch.Tensor:
    """Convex conjugate of f(x) = (x−1)² on x ≥ 0: y + y²/4 for y ≥ −2, and −1 below.

    ``truncated=True`` reproduces the authors' released code, which writes 0 below −2: the
    objective then jumps by 1 at y = −2 (kept only to reproduce their runs).
    """
    low = torch.zeros_like(y) if truncated else -torch.ones_like(y)
    return torch.where(y >= -2.0, y + 0.25 * y * y, low)


def superior_weights(delta: torch.Tensor, xi: float) -> torch.Tensor:
    """w*(s,a) = (1 + δ_V / (2ξ_r))_+ (eq. 14): zero exactly where δ_V ≤ −2ξ_r."""
    return torch.clamp(1.0 + delta / (2.0 * xi), min=0.0)


def td_error(reward: torch.Tensor, v_s: torch.Tensor, v_next: torch.Tensor, done: torch.Tensor,
             gamma: float, discounted: bool) -> torch.Tensor:
    """δ_V. Discounted form: s' of a terminal step is an absorbing state with its own value V(s_T)
    (eq. 17); the "w/o discount" ablation bootstraps with (1 − done) as usual."""
    if discounted:
        return reward + gamma * v_next - v_s
    return reward + gamma * (1.0 - done) * v_next - v_s


def value_loss(v_s: torch.Tensor, v_next: torch.Tensor, reward: torch.Tensor, done: torch.Tensor,
               timestep: torch.Tensor, mask: torch.Tensor, xi: float, gamma: float,
               discounted: bool = True, truncated_conjugate: bool = False,
               initial: torch.Tensor | None = None, initial_share: torch.Tensor | None = None) -> torch.Tensor:
    """Objective (16) as the authors implement it, for one batch (to be minimised over V).

    - initial-state term (1−γ)·E[1[t=0] V(s)] / P(t=0) over the batch's initial states (``initial``;
      default: every sample with t = 0, as the authors' code). With ``initial_share`` (P(t=0) under
      the sampling scheme, (M, 1)) it is the authors' unbiased importance-weighted estimate; without,
      the self-normalised mean of V over the batch's initial states (0 for a batch that holds none);
    - discounted term ξ Σ m γ^t f*(δ/ξ), m = 1[ĉ(s') < threshold] the feasibility mask;
    - absorbing term ξ Σ m·done·γ^{t+1}/(1−γ)·f*((γ−1)V(s')/ξ) for terminal steps;
    - both sums divided by Σ m + Σ m·done.
    Without discount: no γ^t weights, no absorbing term, the sum divided by Σ m.
    """
    first = (timestep == 0 if initial is None else initial).to(v_s.dtype)
    init = initial_term(v_s, first, gamma, initial_share)
    delta = td_error(reward, v_s, v_next, done, gamma, discounted)
    fs = lambda y: f_star(y, truncated_conjugate)  # noqa: E731
    if discounted:
        disc = gamma ** timestep.to(v_s.dtype)
        main = (mask * disc * fs(delta / xi)).sum(-1, keepdim=True)
        absorbing = (mask * done * disc * gamma / (1.0 - gamma) * fs((gamma - 1.0) * v_next / xi)).sum(-1, keepdim=True)
        total = (mask.sum(-1, keepdim=True) + (mask * done).sum(-1, keepdim=True)).clamp(min=1.0)
        return init + (xi * (main + absorbing) / total).squeeze(-1)
    return init + (xi * (mask * fs(delta / xi)).sum(-1, keepdim=True) / mask.sum(-1, keepdim=True).clamp(min=1.0)).squeeze(-1)


def initial_term(v_s: torch.Tensor, first: torch.Tensor, gamma: float,
                 share: torch.Tensor | None = None) -> torch.Tensor:
    """(1−γ) E_ρ0[V(s0)] from a batch: importance-weighted mean(first · V) / P(first) when ``share``
    (P, (M, 1) or a float) is given, else the self-normalised mean of V over the batch's first rows."""
    if share is not None:
        return (1.0 - gamma) * (first * v_s).mean(-1) / torch.as_tensor(share).reshape(-1).clamp(min=1e-12)
    return (1.0 - gamma) * (first * v_s).sum(-1) / first.sum(-1).clamp(min=1.0)


def cost_loss(c_offline: torch.Tensor, superior: torch.Tensor, c_expert: torch.Tensor,
              cost_l2: float, expert_weight: float) -> torch.Tensor:
    """Objective (12) as the authors implement it, for one batch (to be minimised over ĉ).

    ``superior`` is 1 on offline samples in the support of a past superior distribution d* ∈ O_k
    (target 1), ``c_expert`` the cost on expert samples (target 0, weight λ_e), plus
    ``cost_l2``·mean(ĉ²) on the offline batch.
    """
    sup = (superior * (c_offline - 1.0) ** 2).mean(-1)
    return sup + cost_l2 * (c_offline ** 2).mean(-1) + expert_weight * (c_expert ** 2).mean(-1)


def policy_weights(delta: torch.Tensor, mask: torch.Tensor, clip: float = 10.0) -> torch.Tensor:
    """Advantage weights of the policy extraction (18): m · min(exp(δ_V), clip)."""
    return mask * torch.clamp(torch.exp(delta), max=clip)
