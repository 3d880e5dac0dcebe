"""ICSDICE, tabular backend: exact tables for grid worlds (paper §6.1, Figures 2–3).

Algorithm 1 with every stage solved exactly:
  for k = 1..K:
    V_k   = argmin_V objective (16) under ĉ_{k−1}          (L-BFGS on |S| variables, to convergence)
    w*_k  = (1 + δ_V/(2ξ_r))_+ on feasible samples          (eq. 14), support added to O_k
    ĉ_k   = argmin_c objective (12) over the mixture O_k    (closed form per state: a / (a + b))
  a final forward stage under ĉ_K gives V, and the policy comes from (18).
The cost is a function of the state entered, ĉ(s'), like the true cost of the grid world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from icrl_bench.algorithms import EnvSpec, OfflineData, RunContext, TrainResult
from icrl_bench.errors import IcrlBenchError
from icrl_bench.icsdice.objectives import policy_weights, superior_weights, td_error, value_loss


@dataclass
class TabularConfig:
    """Hyper-parameters of tabular ICSDICE (sources in ALGORITHMS.md §1)."""

    xi_r: float = 0.002  # authors' grid-world notebook, all four settings
    cost_l2: float = 1e-4  # notebook: 1e-4 / 1e-3 / 1e-4 / 1e-4 for settings 1-4 (task defaults)
    expert_weight: float = 100.0  # λ_e; the grid-world notebook weights the expert term by 100
    outer_iterations: int = 8  # K; notebook: 8 epochs
    cost_threshold: float = 0.9  # feasibility mask m = 1[ĉ(s') < 0.9] (authors' code)
    gamma: float = 0.99  # paper
    exp_clip: float = 10.0  # min(exp(δ_V), 10) in the policy weights (authors' code)
    discounted: bool = True  # False: the "w/o discount" ablation (Tables 3-4)
    learn_cost: bool = True  # False: the "w/o constraint" ablation (no cost stage)
    truncated_conjugate: bool = False  # True reproduces the authors' defective f* (0 below -2)
    # Which t=0 states sample ρ0 in the initial-state term. "expert": the first states of expert
    # episodes, i.e. the environment's start (our choice: the grid-world random walks start in
    # other cells, which are not initial states of the task). "data": every t=0 state (authors).
    initial_states: str = "expert"
    steps: int = 20_000  # most L-BFGS iterations per value solve (it stops at convergence first)
    tolerance: float = 1e-10  # L-BFGS gradient tolerance


def solve_value(s: torch.Tensor, s2: torch.Tensor, r: torch.Tensor, done: torch.Tensor, t: torch.Tensor,
                mask: torch.Tensor, initial: torch.Tensor, n_states: int,
                cfg: TabularConfig) -> tuple[np.ndarray, float, int]:
    """argmin_V of objective (16) by L-BFGS with exact gradients; returns (V, objective, iterations)."""

    def fun(v_np: np.ndarray) -> tuple[float, np.ndarray]:
        v = torch.from_numpy(v_np).requires_grad_(True)
        loss = value_loss(v[s], v[s2], r, done, t, mask, cfg.xi_r, cfg.gamma, cfg.discounted, cfg.truncated_conjugate,
                          initial=initial)
        loss.backward()
        return float(loss.detach()), v.grad.numpy().copy()

    res = minimize(fun, np.zeros(n_states), jac=True, method="L-BFGS-B",
                   options={"maxiter": cfg.steps, "gtol": cfg.tolerance, "ftol": 1e-15, "maxcor": 50})
    return res.x, float(res.fun), int(res.nit)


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


class TablePolicy:
    """Deterministic tabular policy: the best action of a (S, A) weight table per state."""

    def __init__(self, weights: np.ndarray):
        self.weights = weights
        self.table = weights.argmax(axis=1)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return self.table[np.asarray(observations, dtype=np.int64)]


class TableCost:
    """ĉ(s) looked up in a table over states."""

    def __init__(self, table: np.ndarray):
        self.table = table

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return self.table[np.asarray(observations, dtype=np.int64)]


def initial_mask(data: OfflineData, mode: str) -> torch.Tensor:
    """The samples whose state stands for ρ0 in the initial-state term (see ``initial_states``)."""
    first = np.asarray(data.timesteps) == 0
    if mode == "expert":
        starts = np.unique(np.asarray(data.observations)[first & np.asarray(data.is_expert, bool)])
        if starts.size:
            return torch.from_numpy(first & np.isin(np.asarray(data.observations), starts))
    elif mode != "data":
        raise IcrlBenchError(f"--set initial_states={mode}: choose 'expert' or 'data'")
    return torch.from_numpy(first)


def train(data: OfflineData, env: EnvSpec, cfg: TabularConfig, seed: int, ctx: RunContext) -> TrainResult:
    """Run Algorithm 1 on tables; deterministic given the data (the seed is unused)."""
    S, A = env.n_states, env.n_actions
    s_np, a_np, s2_np = (np.asarray(x, dtype=np.int64) for x in (data.observations, data.actions, data.next_observations))
    s, s2 = torch.from_numpy(s_np), torch.from_numpy(s2_np)
    r = torch.as_tensor(data.rewards, dtype=torch.float64)
    done = torch.as_tensor(data.terminals, dtype=torch.float64)
    t = torch.as_tensor(data.timesteps, dtype=torch.float64)
    expert = np.asarray(data.is_expert, dtype=bool)
    initial = initial_mask(data, cfg.initial_states)
    cost = np.zeros(S)
    supports: list[np.ndarray] = []
    support_cells, cost_maps = [], []
    iterations = cfg.outer_iterations if cfg.learn_cost else 0
    for k in range(iterations + 1):  # the last pass is the final forward stage under ĉ_K
        mask = torch.from_numpy((cost[s2_np] < cfg.cost_threshold).astype(np.float64))
        v, objective, nit = solve_value(s, s2, r, done, t, mask, initial, S, cfg)
        vt = torch.from_numpy(v)
        delta = td_error(r, vt[s], vt[s2], done, cfg.gamma, cfg.discounted)
        w = (superior_weights(delta, cfg.xi_r) * mask).numpy()
        if k == iterations:
            break
        supports.append(w > 0)
        cost = closed_form_cost(supports, s2_np, expert, S, cfg.cost_l2, cfg.expert_weight)
        support_cells.append(np.bincount(s2_np[w > 0], minlength=S) > 0)
        cost_maps.append(cost.copy())
        ctx.log(iteration=k + 1, value_objective=objective, solver_iterations=nit,
                support_samples=int((w > 0).sum()), support_states=int(support_cells[-1].sum()),
                masked_samples=int((mask == 0).sum()), cost_states=int((cost >= 0.5).sum()), cost_mass=float(cost.sum()))
        ctx.progress((k + 1) / max(iterations, 1), f"iteration {k + 1}/{iterations}: |supp w*| {int((w > 0).sum())}")
    weights = np.zeros((S, A))
    np.add.at(weights, (s_np, a_np), policy_weights(delta, mask, cfg.exp_clip).numpy())
    artifacts = {"value": v, "w_star": w}
    if support_cells:
        artifacts |= {"support_history": np.array(support_cells), "cost_history": np.array(cost_maps)}
    if not cfg.learn_cost:
        ctx.log(iteration=0, value_objective=objective, solver_iterations=nit, support_samples=int((w > 0).sum()))
    return TrainResult(policy=TablePolicy(weights), cost=TableCost(cost) if cfg.learn_cost else None,
                       log=ctx.rows, artifacts=artifacts)
