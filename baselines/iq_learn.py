"""Offline IQ-Learn on tables (Garg et al. 2021), the grid-world baselines of Figure 2.

Minimises over a Q table, with V(s) = τ·logsumexp(Q(s,·)/τ) and x = Q(s,a) − γ(1−d)V(s'):

    L(Q) = −E_E[x] + E_D[V(s) − γ(1−d)V(s')] + ½ E_E[x²]

``offline-il`` learns a reward x with no knowledge of r. ``offline-il-rewards`` (paper A.4) models
the learned reward as r + c, so x − r is the learned cost term c and enters the loss instead of x.
Neither learns a cost in the ICRL sense. As the paper does for Figure 2, we read the learned value
per cell; the harness scores ĉ(cell) = min–max normalised −V(cell) over the cells in the data
(0 for cells the data never visits), so low value reads as high cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from icrl_bench.algorithms import (EnvSpec, Method, OfflineData, RunContext, TableCost, TablePolicy, TrainResult,
                                  positive, unit_interval)
from icrl_bench.rundir import VALUE


@dataclass
class TabularIQConfig:
    """Hyper-parameters of tabular offline IQ-Learn (Garg et al. 2021), Figure 2's "Offline IL" baselines."""

    tau: float = positive(0.01)  # soft-value temperature (IQ-Learn's official discrete soft-Q init_temp)
    gamma: float = unit_interval(0.99)  # paper
    with_rewards: bool = False  # offline-il-rewards: the learned reward is r + c (paper A.4)
    value_on_offline: bool = True  # value term over D^O ∪ D^E (our choice; IQ-Learn offline uses D^E only)
    q_bound: float = 200.0  # box on Q, as LS-IQ's Q_max (keeps unseen actions finite)
    steps: int = positive(20_000)  # most L-BFGS iterations (stops at convergence first)


def train(data: OfflineData, env: EnvSpec, cfg: TabularIQConfig, seed: int, ctx: RunContext) -> TrainResult:
    """Solve the IQ-Learn objective on the table to convergence (L-BFGS-B)."""
    S, A = env.n_states, env.n_actions
    s = torch.as_tensor(np.asarray(data.observations), dtype=torch.long)
    a = torch.as_tensor(np.asarray(data.actions), dtype=torch.long)
    s2 = torch.as_tensor(np.asarray(data.next_observations), dtype=torch.long)
    r = torch.as_tensor(data.rewards, dtype=torch.float64)
    notdone = 1.0 - torch.as_tensor(data.terminals, dtype=torch.float64)
    expert = torch.as_tensor(np.asarray(data.is_expert, dtype=bool))
    value_rows = torch.ones_like(expert) if cfg.value_on_offline else expert

    def learned(q: torch.Tensor) -> torch.Tensor:
        v = cfg.tau * torch.logsumexp(q / cfg.tau, dim=1)
        x = q[s, a] - cfg.gamma * notdone * v[s2]
        return (x - r if cfg.with_rewards else x), v

    def fun(q_np: np.ndarray) -> tuple[float, np.ndarray]:
        q = torch.from_numpy(q_np.reshape(S, A)).requires_grad_(True)
        x, v = learned(q)
        xe = x[expert]
        td = (v[s] - cfg.gamma * notdone * v[s2])[value_rows]
        loss = -xe.mean() + td.mean() + 0.5 * (xe ** 2).mean()
        loss.backward()
        return float(loss.detach()), q.grad.numpy().ravel().copy()

    res = minimize(fun, np.zeros(S * A), jac=True, method="L-BFGS-B",
                   bounds=[(-cfg.q_bound, cfg.q_bound)] * (S * A),
                   options={"maxiter": cfg.steps, "gtol": 1e-9, "ftol": 1e-15, "maxcor": 50})
    q = res.x.reshape(S, A)
    x, v = learned(torch.from_numpy(q))
    value = v.detach().numpy()
    seen = np.zeros(S, dtype=bool)
    seen[s.numpy()] = seen[s2.numpy()] = True
    neg = -value[seen]
    cost = np.zeros(S)
    if neg.max() > neg.min():
        cost[seen] = (neg - neg.min()) / (neg.max() - neg.min())
    ctx.log(iteration=1, objective=float(res.fun), solver_iterations=int(res.nit), converged=bool(res.success))
    ctx.progress(1.0, "solved")
    return TrainResult(policy=TablePolicy(q), cost=TableCost(cost), log=ctx.rows,
                       artifacts={"q": q, VALUE: value, "learned_reward": x.detach().numpy()},
                       cost_note="min-max normalised -V(s) over the cells in the data (IQ-Learn learns no cost)")


OFFLINE_IL = Method("offline-il", "Offline IQ-Learn (Garg et al. 2021): imitation, no reward, no cost (grid world)",
                    {"tabular": TabularIQConfig}, train)
OFFLINE_IL_REWARDS = Method("offline-il-rewards", "Offline IQ-Learn with the learned reward modelled as r + c (paper A.4)",
                            {"tabular": TabularIQConfig}, train, fixed={"with_rewards": True})
