"""LS-IQ (Al-Hafez et al. 2023), offline, built from its least-squares loss (Table 1 "LS-IQ").

A single critic Q(s, a) with a Polyak target and a SAC-style actor π. With y = (1−d) γ
clip(V̄(s'), Q_min, Q_max), V̄(s') = Q̄(s', ã') − α log π(ã'|s') from the target critic, and
V(s) = Q(s, ã) − α log π(ã|s), ã ~ π, the critic minimises

    c · E_{D^E}[(Q(s, a) − Q_max)²] + (1 − c) · E_{D^O ∪ D^E}[(V(s) − (r_min + y))²]

and the actor minimises E_{D^O ∪ D^E}[α log π(ã|s) − Q(s, ã)] (α fixed).

Which variant is ``ls-iq``: the paper's Table 1 LS-IQ is the reward-free one (§6.2: "as these
methods do not utilize reward information, we introduce two additional baselines", the -c ones),
so ``ls-iq`` ignores r. ``ls-iq-rewards`` (``with_rewards``) is the reward-aware variant of
appendix A.4, eq. 19: the learned reward is modelled as r + c, so the known r is added to both
regression targets (Q_max + r and r_min + r + y; eq. 19 as printed subtracts r in the expert
term, which we read as a typo: modelling the reward as r + c adds r to both targets).

Cost: LS-IQ learns a reward, not a cost; its implicit reward Q(s,a) − γ(1−d)V(s') (minus r in
the reward-aware variant) needs (s, a, s'), while the harness scores a cost of the state. We read
ĉ(s) the way the grid-world IQ-Learn baselines do: low value reads as high cost,
ĉ(s) = (V_hi − V(s)) / (V_hi − V_lo) clipped to [0, 1], V(s) = Q(s, π̂(s)) at the deterministic
action, V_lo / V_hi the min / max over the offline next-states.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from icrl_bench.algorithms import (EnvSpec, OfflineData, RunContext, TrainResult, continuous_method, non_negative,
                                  positive, unit_interval)
from icrl_bench.errors import IcrlBenchError
from icrl_bench.nets import MLP, MemberFunction, MemberPolicy, TanhGaussianPolicy, action_scale
from icrl_bench.sampling import MixtureSampler, chunked, generators, member_randn, require_expert, transitions
from icrl_bench.training import Device, Precision, optimizer, precision, resolve_device, train_loop


@dataclass
class LSIQConfig:
    """Hyper-parameters of offline LS-IQ (the official LS-IQ code's values unless noted)."""

    with_rewards: bool = False  # ls-iq-rewards: paper A.4 eq. 19 (learned reward r + c)
    c: float = 0.5  # official reg_mult: expert / value term mix, so r_max = 1/c = 2, r_min = −1/(1−c) = −2
    r_min: float = -2.0  # −1/(1−c)
    q_max: float = 200.0  # official: 1/(c(1 − γ)) = r_max / (1 − γ)
    q_min: float = -200.0  # official: −1/(c(1 − γ))
    gamma: float = unit_interval(0.99)  # official default; the γ of every method here
    tau: float = positive(0.005)  # official: Polyak rate of the single target critic
    alpha: float = positive(1e-3)  # official init_alpha, not learned: fixed entropy temperature
    critic_lr: float = positive(3e-4)  # official
    actor_lr: float = positive(3e-5)  # official
    critic_hidden: tuple[int, ...] = (256, 256)  # paper Table 5 (two layers of 256)
    actor_hidden: tuple[int, ...] = (256, 256)  # paper Table 5 / SAC-style tanh-Gaussian
    batch_offline: int = positive(384)  # our choice: ICSDICE's 384 offline + 128 expert per step (ICSDICE authors' Ant(LS) run)
    batch_expert: int = positive(128)  # our choice (as above)
    steps: int = positive(1_000_000)  # our choice: ICSDICE's gradient-step budget (ICSDICE authors' Ant(LS) run)
    precision: Precision = "fp32"  # or "bf16" autocast (icrl_bench.training.precision)
    device: Device = "auto"  # auto | cpu | cuda: where training runs (evaluation: the CPU); not part of a run's identity
    curve_episodes: int = non_negative(3)  # our choice: roll-outs every steps/10 for the learning curve (0: none)
    log_every: int = positive(1000)  # our choice


class LowValue:
    """ĉ(s) = min–max normalised −Q(s, π̂(s)) of one member (see the module docstring)."""

    def __init__(self, critic: MLP, actor: TanhGaussianPolicy, member: int, lo: float, hi: float):
        self.q, self.pi = MemberFunction(critic, member), MemberPolicy(actor, member)
        self.lo, self.hi = lo, hi

    def value(self, observations: np.ndarray) -> np.ndarray:
        obs = np.asarray(observations, np.float32)
        return self.q(np.concatenate([obs, self.pi(obs)], axis=1))

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return np.clip((self.hi - self.value(observations)) / max(self.hi - self.lo, 1e-8), 0.0, 1.0)


class LSIQModel:
    """Critic, target critic and actor of M members, and one LS-IQ step."""

    def __init__(self, datas: Sequence[OfflineData], env: EnvSpec, cfg: LSIQConfig, seeds: Sequence[int]):
        require_expert(datas, "ls-iq", "for the expert term")
        if not 0.0 < cfg.c < 1.0:
            raise IcrlBenchError(f"--set c={cfg.c}: must be in (0, 1)")
        data, self.cfg, self.M = datas[0], cfg, len(seeds)
        self.device = dev = resolve_device(cfg.device)
        self.obs, self.nobs, self.act, self.rew, self.done = transitions(data, dev)
        obs_dim, act_dim = self.obs.shape[1], self.act.shape[1]
        self.sampler = MixtureSampler([d.is_expert for d in datas], generators(seeds, salt=1, device=dev))
        init_gens, self.noise_gens = generators(seeds, salt=2), generators(seeds, salt=3, device=dev)
        self.critic = MLP(self.M, obs_dim + act_dim, cfg.critic_hidden, 1, init_gens).to(dev)
        self.target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor = TanhGaussianPolicy(self.M, obs_dim, act_dim, cfg.actor_hidden, init_gens, action_scale(env)).to(dev)
        self.critic_opt = optimizer(self.critic.parameters(), cfg.critic_lr)
        self.actor_opt = optimizer(self.actor.parameters(), cfg.actor_lr)

    def step(self) -> dict[str, torch.Tensor]:
        """One critic step, one actor step (on the pre-step critic) and a Polyak update."""
        c = self.cfg
        e = self.sampler.expert(c.batch_expert)
        rows = torch.cat([self.sampler.offline(c.batch_offline), e], dim=1)  # D^O ∪ D^E states
        B = rows.shape[1]
        s, s2 = self.obs[rows], self.nobs[rows]
        r = self.rew[rows] if c.with_rewards else torch.zeros(self.M, B, device=self.device)
        r_e = self.rew[e] if c.with_rewards else torch.zeros(self.M, c.batch_expert, device=self.device)
        with precision(c.precision, self.device):
            a, logp = self.actor.sample(torch.cat([s, s2], dim=1), member_randn(self.noise_gens, 2 * B, self.act.shape[1]))
            a_s, a_s2 = a.split(B, dim=1)
            logp_s, logp_s2 = logp.split(B, dim=1)
            with torch.no_grad():
                v_next = self.target(torch.cat([s2, a_s2], dim=-1))[..., 0].float() - c.alpha * logp_s2
            y = (1 - self.done[rows]) * c.gamma * v_next.clamp(c.q_min, c.q_max)
            q = self.critic(torch.cat([torch.cat([self.obs[e], self.act[e]], dim=-1),
                                       torch.cat([s, a_s], dim=-1)], dim=1))[..., 0].float()
        q_e, q_pi = q.split([c.batch_expert, B], dim=1)
        v_s = q_pi - c.alpha * logp_s.detach()
        loss_e = ((q_e - (c.q_max + r_e)) ** 2).mean(-1)
        loss_v = ((v_s - (c.r_min + r + y)) ** 2).mean(-1)
        loss_q = c.c * loss_e + (1 - c.c) * loss_v
        loss_pi = (c.alpha * logp_s - q_pi).mean(-1)
        self.critic_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        loss_q.sum().backward(inputs=list(self.critic.parameters()), retain_graph=True)
        loss_pi.sum().backward(inputs=list(self.actor.parameters()))
        self.critic_opt.step()
        self.actor_opt.step()
        with torch.no_grad():
            for p_t, p in zip(self.target.parameters(), self.critic.parameters()):
                p_t.lerp_(p, c.tau)
        return {"expert_loss": loss_e.detach(), "value_loss": loss_v.detach(), "actor_loss": loss_pi.detach(),
                "q_expert": q_e.detach().mean(-1)}

    def cost(self, member: int) -> LowValue:
        """The state cost of one member, normalised over the offline next-states."""
        f = LowValue(self.critic, self.actor, member, 0.0, 1.0)
        v = chunked(len(self.nobs), lambda sl: torch.from_numpy(f.value(self.nobs[sl].cpu().numpy())), dim=0)
        f.lo, f.hi = float(v.min()), float(v.max())
        return f


def train_members(datas: Sequence[OfflineData], env: EnvSpec, cfg: LSIQConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext]) -> list[TrainResult]:
    """Offline LS-IQ for M members at once (datas differ only in their expert labels)."""
    model = LSIQModel(datas, env, cfg, seeds)
    train_loop(ctxs, cfg.steps, model.step, cfg.log_every, model.actor, cfg.curve_episodes)
    note = "min-max normalised -Q(s, pi(s)) over the offline next-states (LS-IQ learns a reward, no cost)"
    return [TrainResult(policy=MemberPolicy(model.actor, m), cost=model.cost(m), log=ctx.rows, cost_note=note)
            for m, ctx in enumerate(ctxs)]


LS_IQ = continuous_method("ls-iq", "Offline LS-IQ (Al-Hafez et al. 2023), reward-free as in Table 1", LSIQConfig,
                          train_members, fixed={"with_rewards": False})
LS_IQ_REWARDS = continuous_method("ls-iq-rewards", "Offline LS-IQ with the learned reward modelled as r + c "
                                  "(paper A.4, eq. 19)", LSIQConfig, train_members, fixed={"with_rewards": True})
train = LS_IQ.train  # one seed: the same code path as a batched run
