"""Behaviour cloning (Table 1 "BC"): maximum likelihood of the labelled expert actions.

A tanh-Gaussian policy minimises −E_{D^E}[log π(a|s)]. No reward, no cost: ``cost`` is None.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from icrl_bench.algorithms import (POLICY_TASK_DEFAULTS, EnvSpec, OfflineData, RunContext, TrainResult,
                                  continuous_method, non_negative, positive)
from icrl_bench.nets import MemberPolicy, TanhGaussianPolicy, action_scale
from icrl_bench.sampling import MixtureSampler, generators, require_expert, transitions
from icrl_bench.training import Device, Precision, optimizer, precision, resolve_device, train_loop


@dataclass
class BCConfig:
    """Hyper-parameters of BC (the paper's Table 5 unless noted)."""

    actor_hidden: tuple[int, ...] = (256, 256)  # Table 5: two layers of 256 units (tanh-Gaussian head)
    lr: float = positive(3e-4)  # Table 5: policy learning rate 3e-4 (Adam)
    batch: int = positive(256)  # paper Table 5 (batch size 256)
    steps: int = positive(1_000_000)  # our choice: ICSDICE's gradient-step budget (ICSDICE authors' Ant(LS) run)
    precision: Precision = "fp32"  # or "bf16" autocast (icrl_bench.training.precision)
    device: Device = "auto"  # auto | cpu | cuda: where training runs (evaluation: the CPU); not part of a run's identity
    #: The policy's log-std floor: the authors' −20; the driving tasks raise it (algorithms.DRIVING_LOG_STD_MIN)
    log_std_min: float = -20.0
    curve_episodes: int = non_negative(3)  # our choice: roll-outs every steps/10 for the learning curve (0: none)
    log_every: int = positive(1000)  # our choice


def train_members(datas: Sequence[OfflineData], env: EnvSpec, cfg: BCConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext]) -> list[TrainResult]:
    """BC for M members at once (datas differ only in their expert labels)."""
    require_expert(datas, "bc", "to clone")
    dev = resolve_device(cfg.device)
    obs, _, act, _, _ = transitions(datas[0], dev)
    M = len(seeds)
    sampler = MixtureSampler([d.is_expert for d in datas], generators(seeds, salt=1, device=dev))
    actor = TanhGaussianPolicy(M, obs.shape[1], act.shape[1], cfg.actor_hidden, generators(seeds, salt=2),
                               action_scale(env), cfg.log_std_min).to(dev)
    opt = optimizer(actor.parameters(), cfg.lr)

    def step() -> dict[str, torch.Tensor]:
        idx = sampler.expert(cfg.batch)
        with precision(cfg.precision, dev):
            loss = -actor.log_prob(obs[idx], act[idx]).mean(-1)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        opt.step()
        return {"bc_loss": loss.detach()}

    train_loop(ctxs, cfg.steps, step, cfg.log_every, actor, cfg.curve_episodes)
    return [TrainResult(policy=MemberPolicy(actor, m), cost=None, log=ctx.rows,
                        cost_note="BC learns no cost") for m, ctx in enumerate(ctxs)]


BC = continuous_method("bc", "Behaviour cloning of the labelled expert data (tanh-Gaussian NLL, Table 1)", BCConfig,
                       train_members, task_defaults=POLICY_TASK_DEFAULTS)
train = BC.train  # one seed: the same code path as a batched run
