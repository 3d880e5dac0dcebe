"""ICSDICE, tabular backend: exact tables for grid worlds (paper §6.1, Figures 2–3).

Algorithm 1 with every stage solved exactly:
  for k = 1..K:
    V_k   = argmin_V objective (16) under ĉ_{k−1}          (damped Newton on |S| variables, to convergence)
    w*_k  = (1 + δ_V/(2ξ_r))_+ on feasible samples          (eq. 14), support added to O_k
    ĉ_k   = argmin_c objective (12) over the mixture O_k    (closed form per state: a / (a + b))
  a final forward stage under ĉ_K gives V, and the policy comes from (18).
The cost is a function of the state entered, ĉ(s'), like the true cost of the grid world.

Everything here is numpy, so that a grid-world run does not import torch (1.8 s of a 5 s main job);
tests/ checks each formula against the shared torch objectives in :mod:`icrl_bench.icsdice.objectives`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from icrl_bench.algorithms import (EnvSpec, OfflineData, RunContext, TableCost, TablePolicy, TrainResult,
                                  non_negative, positive, unit_interval)
from icrl_bench.rundir import COST_HISTORY, SUPPORT_HISTORY, VALUE


@dataclass
class TabularConfig:
    """Hyper-parameters of tabular ICSDICE (each default's source is named beside it)."""

    xi_r: float = positive(0.002)  # authors' grid-world notebook, all four settings
    cost_l2: float = non_negative(1e-4)  # notebook: 1e-4 / 1e-3 / 1e-4 / 1e-4 for settings 1-4 (task defaults)
    expert_weight: float = non_negative(100.0)  # λ_e; the grid-world notebook weights the expert term by 100
    outer_iterations: int = positive(8)  # K; notebook: 8 epochs
    cost_threshold: float = 0.9  # feasibility mask m = 1[ĉ(s') < 0.9] (authors' code)
    gamma: float = unit_interval(0.99)  # paper
    exp_clip: float = non_negative(10.0)  # min(exp(δ_V), 10) in the policy weights (authors' code)
    # "awr": advantage-weighted regression (18), the paper's rule; "dice": π(a|s) ∝ d^O(s,a)·w*(s,a),
    # the exact policy of d* (§5.3, first formula), available on tables.
    policy_extraction: Literal["awr", "dice"] = "awr"
    discounted: bool = True  # False: the "w/o discount" ablation (Tables 3-4)
    learn_cost: bool = True  # False: the "w/o constraint" ablation (no cost stage)
    truncated_conjugate: bool = False  # True reproduces the authors' defective f* (0 below -2)
    # Which t=0 states sample ρ0 in the initial-state term. "expert": the first states of expert
    # episodes, i.e. the environment's start (our choice: the grid-world random walks start in
    # other cells, which are not initial states of the task). "data": every t=0 state (authors).
    initial_states: Literal["expert", "data"] = "expert"
    steps: int = positive(500)  # most Newton steps per value solve (it stops at convergence first)
    # The support of d* is {w* > support_tol}: the optimal V is not unique (flat directions of
    # f*), and optimal solutions differ by ~1e-6 in w*, so an exact "> 0" would count solver noise.
    support_tol: float = 1e-4
    tolerance: float = 1e-10  # stop when every component of the gradient is below this


def _td_terms(v: np.ndarray, r: np.ndarray, done: np.ndarray, t: np.ndarray, s: np.ndarray, s2: np.ndarray,
              mask: np.ndarray, cfg: TabularConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """What objective (16)'s value, gradient and Hessian share: per-sample γ^t weights, the bootstrap
    factor γ', δ_V and the normaliser (Σ m + Σ m·done, or Σ m without discount; at least 1)."""
    g = cfg.gamma ** t if cfg.discounted else np.ones_like(t)
    boot = cfg.gamma * (np.ones_like(done) if cfg.discounted else 1.0 - done)
    delta = r + boot * v[s2] - v[s]
    z = max((mask.sum() + (mask * done).sum()) if cfg.discounted else mask.sum(), 1.0)
    return g, boot, delta, z


def value_hessian(v: np.ndarray, s: np.ndarray, s2: np.ndarray, r: np.ndarray, done: np.ndarray, t: np.ndarray,
                  mask: np.ndarray, cfg: TabularConfig) -> np.ndarray:
    """Exact Hessian of objective (16) in V (piecewise constant: f*'' = 1/2 where y > −2, else 0).

    The main term is Σ c_i f*''(δ_i/ξ)/ξ · u_i u_iᵀ with u_i = γ'e_{s'} − e_s and c_i its sample
    weight; the absorbing term adds c'_i (γ−1)²/ξ · f*'' at (s', s'). tests/ checks it against
    torch.func.hessian of :func:`value_loss`.
    """
    g, boot, delta, z = _td_terms(v, r, done, t, s, s2, mask, cfg)
    c = mask * g * 0.5 * (delta / cfg.xi_r > -2.0) / (cfg.xi_r * z)
    n = len(v)
    h = np.zeros((n, n))
    np.add.at(h, (s, s), c)
    np.add.at(h, (s2, s2), c * boot * boot)
    np.add.at(h, (s, s2), -c * boot)
    np.add.at(h, (s2, s), -c * boot)
    if cfg.discounted:
        y_abs = (cfg.gamma - 1.0) * v[s2] / cfg.xi_r
        ca = mask * done * g * cfg.gamma / (1.0 - cfg.gamma) * 0.5 * (y_abs > -2.0) * (cfg.gamma - 1.0) ** 2
        np.add.at(h, (s2, s2), ca / (cfg.xi_r * z))
    return h


def value_and_gradient(v: np.ndarray, s: np.ndarray, s2: np.ndarray, r: np.ndarray, done: np.ndarray, t: np.ndarray,
                       mask: np.ndarray, initial: np.ndarray, cfg: TabularConfig) -> tuple[float, np.ndarray]:
    """Objective (16) in V and its exact gradient, in numpy: the solver calls it hundreds of times
    per solve, ~10x faster than autograd of :func:`value_loss` on these sizes (tests/ checks both
    against :func:`value_loss` and its autograd)."""
    xi, gamma = cfg.xi_r, cfg.gamma
    g, boot, delta, z = _td_terms(v, r, done, t, s, s2, mask, cfg)
    low = 0.0 if cfg.truncated_conjugate else -1.0

    def conj(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # f*(y) and f*'(y)
        inside = y >= -2.0
        return np.where(inside, y + 0.25 * y * y, low), np.where(inside, 1.0 + 0.5 * y, 0.0)

    first = initial.astype(float)
    n0 = max(first.sum(), 1.0)
    f_main, d_main = conj(delta / xi)
    value = (1.0 - gamma) * float((first * v[s]).sum()) / n0 + xi * float((mask * g * f_main).sum()) / z
    grad = np.zeros_like(v)
    np.add.at(grad, s, (1.0 - gamma) * first / n0 - mask * g * d_main / z)
    np.add.at(grad, s2, mask * g * d_main * boot / z)
    if cfg.discounted:
        c = mask * done * g * gamma / (1.0 - gamma)
        f_abs, d_abs = conj((gamma - 1.0) * v[s2] / xi)
        value += xi * float((c * f_abs).sum()) / z
        np.add.at(grad, s2, c * d_abs * (gamma - 1.0) / z)
    return value, grad


def solve_value(s: np.ndarray, s2: np.ndarray, r: np.ndarray, done: np.ndarray, t: np.ndarray,
                mask: np.ndarray, initial: np.ndarray, n_states: int,
                cfg: TabularConfig) -> tuple[np.ndarray, float, int]:
    """argmin_V of objective (16), solved to convergence; returns (V, objective, iterations).

    Damped Newton with a backtracking line search: the objective is convex and piecewise
    quadratic, so a few dozen steps reach the optimum to machine precision (value and gradient
    from :func:`value_and_gradient`, Hessian from :func:`value_hessian`).
    """
    arrays = [np.asarray(x) for x in (s, s2, r, done, t, mask)]
    first = np.asarray(initial)

    def fun(v_np: np.ndarray) -> tuple[float, np.ndarray]:
        return value_and_gradient(v_np, *arrays, first, cfg)

    v = np.zeros(n_states)
    f, g = fun(v)
    it = 0
    for it in range(1, cfg.steps + 1):
        if np.max(np.abs(g)) < cfg.tolerance:
            break
        h = value_hessian(v, *arrays, cfg)  # also used with the truncated f*: same quadratic part
        step = -np.linalg.solve(h + 1e-9 * (1.0 + np.trace(h) / n_states) * np.eye(n_states), g)
        slope = float(g @ step)
        if slope >= 0:  # not a descent direction (degenerate Hessian): fall back to the gradient
            step, slope = -g, -float(g @ g)
        a = 1.0
        while True:
            f_new, g_new = fun(v + a * step)
            if f_new <= f + 1e-4 * a * slope or a < 1e-12:
                break
            a *= 0.5
        if f - f_new < 1e-16 * max(1.0, abs(f)) and a < 1e-12:
            break
        v, f, g = v + a * step, f_new, g_new
    return v, f, it


def closed_form_cost(supports: list[np.ndarray], s2: np.ndarray, expert: np.ndarray, n_states: int,
                     cost_l2: float, expert_weight: float) -> np.ndarray:
    """Per-state minimiser of objective (12): ĉ(x) = a(x) / (a(x) + b(x)).

    a(x): mass of the superior supports at x (uniform mixture over the iterations in O_k);
    b(x): cost_l2 · offline mass at x + λ_e · expert mass at x. States never entered get 0.
    """
    n = len(s2)
    a = np.mean([np.bincount(s2[sup], minlength=n_states) / n for sup in supports], axis=0)
    b = cost_l2 * np.bincount(s2, minlength=n_states) / n
    if expert.any():
        b = b + expert_weight * np.bincount(s2[expert], minlength=n_states) / expert.sum()
    return np.divide(a, a + b, out=np.zeros(n_states), where=(a + b) > 0)


def superior_weights(delta: np.ndarray, xi: float) -> np.ndarray:
    """w* = (1 + δ_V / (2ξ_r))_+ (eq. 14), as :func:`icrl_bench.icsdice.objectives.superior_weights`."""
    return np.maximum(1.0 + delta / (2.0 * xi), 0.0)


def policy_weights(delta: np.ndarray, mask: np.ndarray, clip: float) -> np.ndarray:
    """m · min(exp(δ_V), clip) (18), as :func:`icrl_bench.icsdice.objectives.policy_weights`."""
    return mask * np.minimum(np.exp(delta), clip)


def initial_mask(data: OfflineData, mode: str) -> np.ndarray:
    """The samples whose state stands for ρ0 in the initial-state term (see ``initial_states``)."""
    first = np.asarray(data.timesteps) == 0
    if mode == "expert":
        starts = np.unique(np.asarray(data.observations)[first & np.asarray(data.is_expert, bool)])
        if starts.size:
            return first & np.isin(np.asarray(data.observations), starts)
    return first


def train(data: OfflineData, env: EnvSpec, cfg: TabularConfig, seed: int, ctx: RunContext) -> TrainResult:
    """Run Algorithm 1 on tables; deterministic given the data (the seed is unused)."""
    S, A = env.n_states, env.n_actions
    s_np, a_np, s2_np = (np.asarray(x, dtype=np.int64) for x in (data.observations, data.actions, data.next_observations))
    r, done, t = (np.asarray(x, dtype=np.float64) for x in (data.rewards, data.terminals, data.timesteps))
    expert = np.asarray(data.is_expert, dtype=bool)
    initial = initial_mask(data, cfg.initial_states)
    cost = np.zeros(S)
    supports: list[np.ndarray] = []
    support_cells, cost_maps = [], []
    iterations = cfg.outer_iterations if cfg.learn_cost else 0
    for k in range(iterations + 1):  # the last pass is the final forward stage under ĉ_K
        mask = (cost[s2_np] < cfg.cost_threshold).astype(np.float64)
        v, objective, nit = solve_value(s_np, s2_np, r, done, t, mask, initial, S, cfg)
        delta = _td_terms(v, r, done, t, s_np, s2_np, mask, cfg)[2]
        w = superior_weights(delta, cfg.xi_r) * mask
        if k == iterations:
            break
        support = w > cfg.support_tol
        supports.append(support)
        cost = closed_form_cost(supports, s2_np, expert, S, cfg.cost_l2, cfg.expert_weight)
        support_cells.append(np.bincount(s2_np[support], minlength=S) > 0)
        cost_maps.append(cost.copy())
        ctx.log(iteration=k + 1, value_objective=objective, solver_iterations=nit,
                support_samples=int(support.sum()), support_states=int(support_cells[-1].sum()),
                masked_samples=int((mask == 0).sum()), cost_states=int((cost >= 0.5).sum()), cost_mass=float(cost.sum()))
        ctx.progress((k + 1) / max(iterations, 1), f"iteration {k + 1}/{iterations}: |supp w*| {int(support.sum())}")
    per_sample = policy_weights(delta, mask, cfg.exp_clip) if cfg.policy_extraction == "awr" else w
    weights = np.zeros((S, A))
    np.add.at(weights, (s_np, a_np), per_sample)
    artifacts = {VALUE: v, "w_star": w}
    if support_cells:
        artifacts |= {SUPPORT_HISTORY: np.array(support_cells), COST_HISTORY: np.array(cost_maps)}
    if not cfg.learn_cost:
        ctx.log(iteration=0, value_objective=objective, solver_iterations=nit,
                support_samples=int((w > cfg.support_tol).sum()))
    return TrainResult(policy=TablePolicy(weights), cost=TableCost(cost) if cfg.learn_cost else None,
                       log=ctx.rows, artifacts=artifacts)
