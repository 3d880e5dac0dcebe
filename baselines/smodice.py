"""SMODICE (Ma et al. 2022) and SMODICE-c (paper appendix A.4, eq. 20), Table 1.

1. A state discriminator D(s) = σ(logit(s)) (tanh MLP) learns expert states (label 1) against
   offline states (label 0) by BCE with a gradient penalty 10·(‖∇_x logit‖ − 1)² on random
   interpolates; then it is frozen. Its logit R(s) = log D/(1−D) estimates log d^E(s)/d^O(s).
   The official code builds its optimiser from ``trunk.parameters()``, which misses the
   state-encoding first layer of its discriminator (never updated); here every layer trains.
2. A value V(s) minimises the dual (1−γ)E_{ρ0}[V(s0)] + log E_{d^O}[exp(e_V)] (KL, MuJoCo) or
   (1−γ)E_{ρ0}[V(s0)] + E[½e_V² + e_V] (χ²), e_V = R + γ(1−d)V(s') − V(s); weights w = exp(e_V)
   (KL) or ReLU(e_V + 1) (χ²).
3. The policy is weighted tanh-Gaussian BC, max E[w log π(a|s)], with an automatically tuned
   entropy bonus (target entropy −|A|). Value and policy train together, as in the official code.

SMODICE-c (``with_rewards``) uses R_new(s, a) = R(s) + r(s, a) in e_V.

Offline batches (discriminator negatives and the value/policy batches) are the harness's
mixture, half unlabelled and half labelled expert (paper A.2), so R(s) is the log-ratio against
the distribution the dual samples from.

Cost: neither variant learns a cost, but the discriminator reads as one: ĉ(s) = 1 − D(s), the
probability that s is *not* an expert state (identical for both variants, which share stage 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import torch
from torch import nn

from icrl_bench.algorithms import (EnvSpec, OfflineData, RunContext, TrainResult, continuous_method, non_negative,
                                  positive, unit_interval)
from icrl_bench.errors import IcrlBenchError
from icrl_bench.nets import MLP, MemberFunction, MemberPolicy, TanhGaussianPolicy, action_scale
from icrl_bench.sampling import (MixtureSampler, Sampler, chunked, generators, member_rand, member_randn,
                                 require_expert, transitions)
from icrl_bench.training import Device, Precision, optimizer, precision, resolve_device, train_loop


@dataclass
class SMODICEConfig:
    """Hyper-parameters of SMODICE (the official SMODICE code's defaults, unless noted)."""

    with_rewards: bool = False  # SMODICE-c (paper A.4, eq. 20): R_new = R(s) + r(s, a)
    f: Literal["kl", "chi2"] = "kl"  # official default: the KL dual, for MuJoCo; "chi2" the option
    gamma: float = unit_interval(0.99)  # official code default; the γ of every method here
    disc_hidden: tuple[int, ...] = (256, 256)  # official discriminator: tanh 256-256
    grad_penalty: float = 10.0  # official: 10·(‖∇‖ − 1)²
    value_hidden: tuple[int, ...] = (256, 256)  # official code (hidden_sizes)
    actor_hidden: tuple[int, ...] = (256, 256)  # official code (hidden_sizes)
    value_weight_decay: float = 1e-4  # official v_l2_reg (torch Adam's coupled L2)
    lr: float = positive(3e-4)  # official (value, policy, entropy coefficient and discriminator)
    batch: int = positive(512)  # official batch_size
    steps: int = positive(1_000_000)  # all gradient steps (official total_iterations 1e6 for value/policy)
    disc_fraction: float = 0.1  # our choice: the first steps·0.1 train the discriminator (official: 1e3 epochs)
    target_entropy: float | None = None  # None: −|A| (SAC's convention; the official default None)
    max_log_weight: float = 50.0  # our choice: exp(e_V) with e_V clipped here, only to avoid float overflow
    precision: Precision = "fp32"  # or "bf16" autocast (icrl_bench.training.precision)
    device: Device = "auto"  # auto | cpu | cuda: where training runs (evaluation: the CPU); not part of a run's identity
    curve_episodes: int = non_negative(3)  # our choice: roll-outs every (policy steps)/10 for the learning curve (0: none)
    log_every: int = positive(1000)  # our choice


class NotExpert:
    """ĉ(s) = 1 − D(s) of one member's frozen discriminator, on normalised observations."""

    def __init__(self, disc: MLP, member: int):
        self.d = MemberFunction(disc, member, squash="sigmoid")

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return 1.0 - self.d(observations)


class SMODICEModel:
    """Discriminator, value and policy of M members, and the steps of both stages."""

    def __init__(self, datas: Sequence[OfflineData], env: EnvSpec, cfg: SMODICEConfig, seeds: Sequence[int]):
        require_expert(datas, "smodice", "for the discriminator")
        data, self.cfg, self.M = datas[0], cfg, len(seeds)
        self.device = dev = resolve_device(cfg.device)
        self.obs, self.nobs, self.act, self.rew, self.done = transitions(data, dev)
        first = torch.from_numpy(np.nonzero(np.asarray(data.timesteps) == 0)[0])
        if not len(first):
            raise IcrlBenchError("smodice: the data has no initial states (timestep 0) for the (1−γ)E[V(s0)] term")
        obs_dim, act_dim = self.obs.shape[1], self.act.shape[1]
        self.data_gens, init_gens = generators(seeds, salt=1, device=dev), generators(seeds, salt=2)
        self.noise_gens = generators(seeds, salt=3, device=dev)
        self.sampler = MixtureSampler([d.is_expert for d in datas], self.data_gens)
        self.initial = Sampler([first] * self.M, self.data_gens)
        self.disc = MLP(self.M, obs_dim, cfg.disc_hidden, 1, init_gens, activation=nn.Tanh).to(dev)
        self.value = MLP(self.M, obs_dim, cfg.value_hidden, 1, init_gens).to(dev)
        self.actor = TanhGaussianPolicy(self.M, obs_dim, act_dim, cfg.actor_hidden, init_gens, action_scale(env)).to(dev)
        self.log_alpha = nn.Parameter(torch.zeros(self.M, 1, device=dev))  # entropy coefficient 1 at the start (official)
        self.target_entropy = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy
        self.disc_opt = optimizer(self.disc.parameters(), cfg.lr)
        self.value_opt = optimizer(self.value.parameters(), cfg.lr, cfg.value_weight_decay)
        self.actor_opt = optimizer([*self.actor.parameters(), self.log_alpha], cfg.lr)
        self.reward: torch.Tensor | None = None  # (M, N) R(s) (+ r), set by freeze_discriminator

    def disc_step(self) -> dict[str, torch.Tensor]:
        """One BCE + gradient-penalty step: expert states 1, offline states 0."""
        c = self.cfg
        s_e, s_o = self.obs[self.sampler.expert(c.batch)], self.obs[self.sampler.offline(c.batch)]
        u = member_rand(self.data_gens, c.batch, 1)
        mix = (u * s_e + (1 - u) * s_o).requires_grad_(True)
        with precision(c.precision, self.device):
            logit = self.disc(torch.cat([s_e, s_o, mix], dim=1))[..., 0].float()
        l_e, l_o, l_mix = logit.split(c.batch, dim=1)
        bce = nn.functional.softplus(-l_e).mean(-1) + nn.functional.softplus(l_o).mean(-1)
        grad = torch.autograd.grad(l_mix.sum(), mix, create_graph=True)[0]
        gp = c.grad_penalty * ((grad.norm(dim=-1) - 1) ** 2).mean(-1)
        self.disc_opt.zero_grad(set_to_none=True)
        (bce + gp).sum().backward()
        self.disc_opt.step()
        return {"disc_bce": bce.detach(), "disc_grad_penalty": gp.detach()}

    @torch.no_grad()
    def freeze_discriminator(self) -> None:
        """R(s) = logit D(s) on every offline transition (plus r for SMODICE-c), computed once."""
        logit = chunked(len(self.obs), lambda sl: self.disc(self.obs[sl].expand(self.M, -1, -1))[..., 0].float())
        self.reward = logit + (self.rew if self.cfg.with_rewards else 0.0)

    def policy_step(self) -> dict[str, torch.Tensor]:
        """One value step on the f-dual and one weighted-BC step with the entropy coefficient."""
        c = self.cfg
        idx, i0 = self.sampler.offline(c.batch), self.initial(c.batch)
        B = c.batch
        with precision(c.precision, self.device):
            v = self.value(torch.cat([self.obs[i0], self.obs[idx], self.nobs[idx]], dim=1))[..., 0].float()
            logp, _, logp_new = self.actor.log_prob_and_sample(self.obs[idx], self.act[idx],
                                                               member_randn(self.noise_gens, B, self.act.shape[1]))
        v0, v_s, v_s2 = v.split(B, dim=1)
        e = self.reward.gather(1, idx) + c.gamma * (1 - self.done[idx]) * v_s2 - v_s
        if c.f == "kl":
            dual = torch.logsumexp(e, dim=-1) - math.log(B)  # log E[exp(e_V)], computed stably
            w = torch.exp(e.clamp(max=c.max_log_weight))
        else:
            dual = (0.5 * e * e + e).mean(-1)
            w = torch.relu(e + 1)
        loss_v = (1 - c.gamma) * v0.mean(-1) + dual
        alpha = self.log_alpha.exp().detach()
        loss_pi = -(w.detach() * logp).mean(-1) + alpha[:, 0] * logp_new.mean(-1)
        loss_alpha = -(self.log_alpha * (logp_new.detach() + self.target_entropy)).mean(-1)
        self.value_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        (loss_v + loss_pi + loss_alpha).sum().backward()
        self.value_opt.step()
        self.actor_opt.step()
        return {"value_loss": loss_v.detach(), "policy_loss": loss_pi.detach(), "entropy_coef": alpha[:, 0],
                "mean_weight": w.detach().mean(-1)}


def train_members(datas: Sequence[OfflineData], env: EnvSpec, cfg: SMODICEConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext]) -> list[TrainResult]:
    """Both stages for M members at once (datas differ only in their expert labels)."""
    model = SMODICEModel(datas, env, cfg, seeds)
    disc_steps = int(round(cfg.disc_fraction * cfg.steps))
    train_loop(ctxs, disc_steps, model.disc_step, cfg.log_every, phase="discriminator")
    model.freeze_discriminator()
    train_loop(ctxs, cfg.steps - disc_steps, model.policy_step, cfg.log_every, model.actor, cfg.curve_episodes,
               phase="policy")
    note = "1 - D(s): the frozen expert-vs-offline state discriminator (SMODICE learns no cost)"
    return [TrainResult(policy=MemberPolicy(model.actor, m), cost=NotExpert(model.disc, m), log=ctx.rows, cost_note=note)
            for m, ctx in enumerate(ctxs)]


SMODICE = continuous_method("smodice", "SMODICE (Ma et al. 2022): state-occupancy matching with a discriminator "
                            "reward (Table 1)", SMODICEConfig, train_members, fixed={"with_rewards": False})
SMODICE_C = continuous_method("smodice-c", "SMODICE-c: SMODICE with the reward R(s) + r(s,a) (paper A.4, Table 1)",
                              SMODICEConfig, train_members, fixed={"with_rewards": True})
train = SMODICE.train  # one seed: the same code path as a batched run
