"""OptiDICE-c (Table 1): the ICSDICE pipeline with its value stage replaced by OptiDICE (Lee et al. 2021).

Everything but the value stage is ICSDICE's (icsdice/neural.py): K periods, the feasibility mask
m = 1[ĉ(s') < 0.9], O_k and the cost objective (12), the cost net and ``cost.pt``. The value stage
is OptiDICE's, with y = (e_ν − λ)/α and e_ν = r + γ(1−d)ν(s') − ν(s) on the empirical d^O (no γ^t
weights; ν(s_T) = 0 at terminals, no absorbing term):

    min_{ν, λ}  (1−γ) E_{ρ0}[ν(s0)] + α E_{d^O}[m · F(y)] + λ,
    F(y) = e^y − 1 (y < 0),  y²/2 + y (y ≥ 0)

F is α⁻¹ max_w [w(e_ν − λ) − α f(w)] for the soft-χ² f (x log x − x + 1 below 1, (x−1)²/2 above),
so ∂F/∂y = w* = e^y (y < 0), y + 1 (y ≥ 0), and ∂/∂λ = 1 − E[m w*]: the learned normaliser λ drives
E[w*] to 1. Rewards are standardised (the paper: OptiDICE-c "normalises"). α is the config's
``xi_r`` (ICSDICE's temperature; the paper sweeps both over the same grid).

Two choices, since soft-χ² w* is positive everywhere (its support is every transition):
- O_k holds w* itself (``superior_form="weighted"``, the default, which the tables report), not
  1[w* > 0] (``"support"``: the dense, over-conservative superior distribution the paper describes),
  so the cost's superior term is E_{d*}[(ĉ − 1)²] with
  d* = w* d^O, objective (12) as written, estimated self-normalised on each batch (Σ w*(ĉ−1)² / Σ w*).
  The first version used the raw batch mean of w*(ĉ−1)²: at the quick budget λ had not brought E[w*]
  to 1, the cost passed 0.9 on every transition after one period on four of five tasks, the mask
  emptied the data and the actor never trained (the report now flags such runs);
- the policy is OptiDICE's weighted BC, max E_{d^O}[m · w* · log π(a|s)].
Its config is ICSDICE's pipeline config (``PipelineConfig``) without the fields of ICSDICE's own value
stage (``discounted``, ``truncated_conjugate``, ``exp_clip``), plus ``normalize_rewards``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import torch

from icrl_bench.algorithms import (POLICY_TASK_DEFAULTS, EnvSpec, OfflineData, RunContext, TrainResult, continuous_method,
                                  positive)
from icrl_bench.icsdice.neural import Batch, ICSDICEModel, PipelineConfig
from icrl_bench.icsdice.neural import train_members as icsdice_train_members
from icrl_bench.icsdice.objectives import initial_term, td_error


@dataclass
class OptiDICEConfig(PipelineConfig):
    """ICSDICE's pipeline (each default's source in PipelineConfig) with OptiDICE's value stage."""

    xi_r: float = positive(1e-4)  # OptiDICE's α; ICSDICE's value (authors' Ant(LS) command), swept over the same grid (A.5)
    normalize_rewards: bool = True  # paper §6.2: OptiDICE-c also normalises rewards
    #: O_k: "weighted" holds w* itself (the cost's superior term is E_{d*}, self-normalised: a cost graded
    #: by reward); "support" holds 1[w* > 0] as ICSDICE does, which for soft-χ² is every feasible
    #: transition: the dense, over-conservative superior distribution the paper describes.
    superior_form: Literal["weighted", "support"] = "weighted"


def soft_chi2(y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """F(y) (see the module docstring) and w* = F'(y) for the soft-χ² divergence."""
    neg = y.clamp(max=0.0)
    pos = y.clamp(min=0.0)
    return torch.where(y < 0, neg.exp() - 1.0, 0.5 * pos * pos + pos), torch.where(y < 0, neg.exp(), pos + 1.0)


class OptiDICEModel(ICSDICEModel):
    """ICSDICE's networks and steps, with a learned normaliser λ per member and OptiDICE's value stage."""

    def __init__(self, data: OfflineData, *args, **kwargs):
        super().__init__(data, *args, **kwargs)
        if self.cfg.normalize_rewards:
            self.rew = (self.rew - self.rew.mean()) / (self.rew.std() + 1e-6)

    def new_forward_nets(self) -> None:
        """Fresh ν, actor and λ = 0 (λ in the value optimiser, without weight decay)."""
        super().new_forward_nets()
        self.lam = torch.nn.Parameter(torch.zeros(self.M, 1, device=self.device))
        self.value_opt.add_param_group({"params": [self.lam], "weight_decay": 0.0})

    def _weights(self, v_s: torch.Tensor, v_s2: torch.Tensor, r: torch.Tensor,
                 done: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        e = td_error(r, v_s, v_s2, done, self.cfg.gamma, discounted=False)
        return soft_chi2((e - self.lam) / self.xi)

    def value_objective(self, v_s: torch.Tensor, v_s2: torch.Tensor, b: Batch,
                        m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """OptiDICE's loss per member, and the weighted-BC weights m · w*."""
        init = initial_term(v_s, b.initial, self.cfg.gamma, self.initial_share)
        F, w = self._weights(v_s, v_s2, b.r, b.done)
        dual = (m * F).sum(-1) / m.sum(-1).clamp(min=1.0)
        loss = init + self.xi[:, 0] * dual + self.lam[:, 0]
        return loss, (m * w).detach()

    def superior_targets(self, sup: torch.Tensor) -> torch.Tensor:
        """w* / mean(w*) over the batch: the self-normalised estimate of E_{d*}[(ĉ − 1)²]. Unnormalised,
        w* (up to ~1e4 at α = 1e-4 before λ settles) outweighed the expert term on every state.
        With ``superior_form="support"`` the 0/1 support as is."""
        if self.cfg.superior_form == "support":
            return sup
        return sup / sup.mean(-1, keepdim=True).clamp(min=1e-12)

    def superior(self, v_s: torch.Tensor, v_s2: torch.Tensor, rows: slice, m: torch.Tensor) -> torch.Tensor:
        """w* on feasible transitions (0 on infeasible ones): O_k holds the weights themselves, or
        1[w* > 0] with ``superior_form="support"``."""
        w = self._weights(v_s, v_s2, self.rew[rows], self.done[rows])[1] * m
        return (w > 0).float() if self.cfg.superior_form == "support" else w

    @torch.no_grad()
    def mean_weight(self) -> torch.Tensor:
        """E_{d^O}[w*] per member over feasible offline transitions (1 once λ has converged)."""
        w = self.add_support()
        self.supports.pop()
        return w.sum(1) / self.mask.sum(1).clamp(min=1.0)


def train_members(datas: Sequence[OfflineData], env: EnvSpec, cfg: OptiDICEConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext]) -> list[TrainResult]:
    """ICSDICE's Algorithm 1 with the OptiDICE value stage, M members at once; saves ``cost.pt``."""
    results = icsdice_train_members(datas, env, cfg, seeds, ctxs, model_cls=OptiDICEModel)
    for r in results:
        r.cost_note = "sigmoid cost net on s' trained by objective (12) with O_k = soft-chi2 w* (ICSDICE's cost stage)"
    return results


OPTIDICE_C = continuous_method("optidice-c", "OptiDICE-c: ICSDICE's pipeline with OptiDICE's soft-chi2 value stage "
                               "(Table 1)", OptiDICEConfig, train_members,
                               task_defaults=POLICY_TASK_DEFAULTS)
train = OPTIDICE_C.train  # one seed: the same code path as a batched run
