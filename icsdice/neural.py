"""ICSDICE, neural backend: torch MLPs for continuous control (paper §6.2, Algorithm 1).

Schedule as the authors run it: K periods; in each, a fresh value net V(s) and actor π are
trained together for steps/K gradient steps under the current cost (objective (16) and AWR (18));
then the support of w* over all offline transitions joins O_k, and the cost net ĉ(s') takes
``cost_steps`` steps on objective (12), drawing one past support of O_k per step. The cost net is
never re-initialised. The policy returned is the last period's actor; the cost is ĉ_K. The actor
trains beside V (the authors' code) or, with ``extract="after_cost"``, after each cost update
(Algorithm 1's order).
Every network holds M members (seeds, ξ_r values) trained as one batched model (icrl_bench.nets).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, Sequence

import numpy as np
import torch

from icrl_bench.algorithms import (EnvSpec, OfflineData, RunContext, TrainResult, continuous_method, non_negative,
                                  one_member, positive, unit_interval)
from icrl_bench.icsdice.objectives import cost_loss, policy_weights, superior_weights, td_error, value_loss
from icrl_bench.nets import (MLP, MemberPolicy, TanhGaussianPolicy, action_scale, cost_network, load_cost,
                             member_function, save_cost)
from icrl_bench.rundir import SUPPORT_HISTORY, RunDir
from icrl_bench.sampling import MixtureSampler, chunked, generators, member_randint, transitions
from icrl_bench.training import Device, Precision, compiled, log_rows, optimizer, precision, resolve_device


@dataclass
class PipelineConfig:
    """What ICSDICE's pipeline (K periods of value/actor steps, each followed by the cost stage) shares
    with every method built on it (OptiDICE-c swaps the value stage). Sources: paper Table 5 and the
    authors' JAX code and command (``icrl/benchmark/ICSDICE.py``)."""

    xi_r: float = positive(1e-4)  # authors' one full command (Ant(LS)); the paper picks per task from {1e-2..1e-5}
    cost_l2: float = non_negative(5e-4)  # paper Table 5 and the authors' command (code default 0.01)
    expert_weight: float = non_negative(1.0)  # λ_e: the authors' MuJoCo code (expert term weight 1, target 0)
    cost_threshold: float = 0.9  # feasibility mask m = 1[ĉ(s') < 0.9] (authors' code)
    gamma: float = unit_interval(0.99)  # paper
    steps: int = positive(1_000_000)  # value/actor gradient steps in all (authors' command)
    periods: int = positive(10)  # outer iterations K (authors: 10 periods of 1e5 steps)
    cost_steps: int = non_negative(1000)  # cost steps after each period (authors' command)
    batch_offline: int = positive(384)  # batch 256 with β = 0.5 -> 384 offline + 128 expert (authors' code)
    batch_expert: int = positive(128)
    lr: float = positive(3e-4)  # paper Table 5 (Adam for the actor, AdamW for value and cost)
    weight_decay: float = non_negative(1e-4)  # AdamW's (optax default, as in the authors' JAX code)
    value_hidden: tuple[int, ...] = (256, 256)  # paper Table 5; the authors' code uses 512-512
    cost_hidden: tuple[int, ...] = (256, 256)  # paper Table 5; the authors' code uses 512-512
    actor_hidden: tuple[int, ...] = (256, 256)  # authors' code and Table 5
    #: The policy's log-std floor: the authors' −20; the driving tasks raise it (algorithms.DRIVING_LOG_STD_MIN)
    log_std_min: float = -20.0
    learn_cost: bool = True  # False: the "w/o constraint" ablation
    initial_states: Literal["data", "expert"] = "data"  # ρ0: every t=0 transition (authors), or expert starts only
    #: (1−γ)E_ρ0[V]: "importance" the authors' mean(1[t=0]·V) / P(t=0), unbiased; "batch" the mean of V
    #: over a batch's initial states (0 when it holds none; what this project ran before the fix).
    initial_estimator: Literal["importance", "batch"] = "importance"
    #: Rows of a step. "authors": the value/actor batch is batch_offline unlabelled + batch_expert
    #: labelled-expert rows, and the cost's superior and L2 terms use batch_offline unlabelled rows,
    #: its expert term batch_expert expert rows. "half": every batch_offline batch half unlabelled, half
    #: expert, for both stages (what this project ran before the fix: expert states got target 1 wherever w* > 0).
    batch_mix: Literal["authors", "half"] = "authors"
    #: False (the authors' code): fresh V and π after each cost update; True: they carry over (Algorithm 1
    #: allows either), so a period continues from where V had converged under the previous cost.
    warm_start: bool = False
    #: When the policy (18) is extracted in each period. "with_value" (the authors' code): the actor trains
    #: beside V, under the mask of the cost the period started with, c_{k-1}. "after_cost" (Algorithm 1's
    #: order, step 6 after step 5): once c_k is learned, a fresh actor takes as many steps of (18) with V_k
    #: frozen and the mask of c_k, so the policy returned meets the cost returned. V, O_k and the cost are
    #: the same in both (the extraction draws from its own generators).
    extract: Literal["with_value", "after_cost"] = "with_value"
    precision: Precision = "fp32"  # or "bf16": autocast matmuls, fp32 master weights
    #: True: the value and actor losses (forward and backward) run through torch.compile (needs a C++
    #: compiler; ~10 s to compile; 1.0-1.1x in fp32, 1.2-1.3x in bf16 here, README). Like ``device``, it
    #: changes how a run computes (rounding only), not what it is: not part of a run's identity.
    compile: bool = False
    device: Device = "auto"  # auto | cpu | cuda: where training runs (evaluation: the CPU); not part of a run's identity
    curve_episodes: int = non_negative(3)  # roll-outs per period for the learning curve (0: none); the harness does the final one
    log_every: int = positive(1000)  # training-log rows every this many steps


@dataclass
class NeuralConfig(PipelineConfig):
    """Hyper-parameters of neural ICSDICE: the pipeline's, and those of its own value stage."""

    exp_clip: float = non_negative(10.0)  # min(exp(δ_V), 10) in the policy weights (authors' code)
    discounted: bool = True  # False: the "w/o discount" ablation
    truncated_conjugate: bool = False  # True: the authors' defective f* (0 below -2)


@dataclass
class Batch:
    """One step's rows for every member: states (M, B, d), actions (M, B, a), the rest (M, B)."""

    s: torch.Tensor
    s2: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    done: torch.Tensor
    t: torch.Tensor
    initial: torch.Tensor  # 1.0 on the rows that stand for ρ0


class ICSDICEModel:
    """The networks of M members, and the steps of Algorithm 1 on them."""

    def __init__(self, data: OfflineData, labelled: Sequence[np.ndarray], env: EnvSpec, cfg: PipelineConfig,
                 seeds: Sequence[int], xi: Sequence[float] | None = None,
                 fixed_costs: Sequence[Callable[[torch.Tensor], torch.Tensor]] | None = None, policy: bool = True):
        self.cfg, self.seeds, self.M = cfg, list(seeds), len(seeds)
        # policy=False: the actor is still made (the same initial-weight draws after it) but never trained
        self.actor_beside_value = policy and cfg.extract == "with_value"
        self.device = dev = resolve_device(cfg.device)
        self.obs, self.nobs, self.act, self.rew, self.done = transitions(data, dev)
        self.t = torch.as_tensor(data.timesteps, dtype=torch.float32).to(dev)
        first = np.asarray(data.timesteps) == 0
        if cfg.initial_states == "expert":
            first = first & np.asarray(data.is_expert, bool)
        self.initial = torch.as_tensor(first).to(dev)
        self.obs_dim, self.act_dim = self.obs.shape[1], self.act.shape[1]
        self.act_scale = action_scale(env)
        self.xi = torch.tensor(list(xi) if xi is not None else [cfg.xi_r] * self.M, dtype=torch.float32)[:, None].to(dev)
        self.data_gens = generators(seeds, salt=1, device=dev)
        self.init_gens = generators(seeds, salt=2)  # on the CPU: the same initial weights on any device
        self.sampler = MixtureSampler(labelled, self.data_gens)
        self.extract_gens = generators(seeds, salt=3, device=dev)  # "after_cost": the extraction's own batches
        self.extract_sampler = MixtureSampler(labelled, self.extract_gens)
        self.rows = (cfg.batch_offline, cfg.batch_expert) if cfg.batch_mix == "authors" else \
            (cfg.batch_offline - cfg.batch_offline // 2, cfg.batch_offline // 2)  # (unlabelled, expert) rows of a step
        self.initial_share = self.sampler.share(first, *self.rows) if cfg.initial_estimator == "importance" else None
        self.labelled = torch.as_tensor(np.stack([np.asarray(e, bool) for e in labelled])).to(dev)  # (M, N)
        # ĉ(s') reads the next-state features, or images of the next states where the data has them
        self.cost_x = self.nobs if data.cost_observations is None else torch.as_tensor(data.cost_observations).to(dev)
        self.cost = cost_network(self.M, data, cfg.cost_hidden, self.init_gens).to(dev)
        self.cost_opt = optimizer(self.cost.parameters(), cfg.lr, cfg.weight_decay, decoupled=True)
        self.mask = torch.ones(self.M, len(self.obs), device=dev)  # m = 1[ĉ(s') < threshold] for every transition
        if fixed_costs is not None:  # member m trains under its own fixed cost
            self.mask = torch.stack([(f(self.nobs) < cfg.cost_threshold).float() for f in fixed_costs]).to(dev)
        self.supports: list[torch.Tensor] = []  # O_k: (M, N) indicators of w* > 0
        self._stacked: tuple[list[int], torch.Tensor] | None = None  # O_k as one (K, M, N) tensor, for cost_step
        self._packed: torch.Tensor | None = None  # every per-transition column side by side, see packed()
        self._losses = compiled(self.losses, "ICSDICE's value and actor losses") if cfg.compile else self.losses
        self.new_forward_nets()

    def new_forward_nets(self) -> None:
        """Fresh value net and actor (re-initialised after each cost update, as in the authors' code)."""
        c = self.cfg
        self.value = MLP(self.M, self.obs_dim, c.value_hidden, 1, self.init_gens).to(self.device)
        self.actor = TanhGaussianPolicy(self.M, self.obs_dim, self.act_dim, c.actor_hidden, self.init_gens,
                                        self.act_scale, c.log_std_min).to(self.device)
        self.value_opt = optimizer(self.value.parameters(), c.lr, c.weight_decay, decoupled=True)
        self.actor_opt = optimizer(self.actor.parameters(), c.lr)

    def packed(self) -> torch.Tensor:
        """Every per-transition column side by side, (N, D): one gather draws a batch."""
        if self._packed is None:  # built at the first step, after a subclass has set its columns (rewards)
            self._packed = torch.cat([self.obs, self.nobs, self.act, self.rew[:, None], self.done[:, None],
                                      self.t[:, None], self.initial[:, None].float()], dim=1)
        return self._packed

    def unpack(self, rows: torch.Tensor) -> "Batch":
        """Gathered rows (M, B, D) of :meth:`packed` as a Batch."""
        d, a = self.obs_dim, self.act_dim
        cols = (rows[..., :d], rows[..., d:2 * d], rows[..., 2 * d:2 * d + a], *rows[..., 2 * d + a:].unbind(-1))
        return Batch(*(x.contiguous() for x in cols))  # contiguous: the kernels then sum as with separate gathers

    def forward_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One value + actor step on every member (the value alone when the policy is extracted after
        the cost stage, or not trained); returns the per-member losses (no host sync)."""
        loss_v, loss_pi = self._losses(self.packed(), self.mask, self.sampler.joint(*self.rows))
        self.value_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        (loss_v.sum() + loss_pi.sum()).backward()
        self.value_opt.step()
        if self.actor_beside_value:
            self.actor_opt.step()
        return loss_v.detach(), loss_pi.detach()

    @torch.no_grad()
    def values(self, rows: slice) -> tuple[torch.Tensor, torch.Tensor]:
        """V(s) and V(s') of every member on the offline transitions ``rows``, each (M, n)."""
        s, s2 = self.obs[rows].expand(self.M, -1, -1), self.nobs[rows].expand(self.M, -1, -1)
        v = self.value(torch.cat([s, s2], dim=1))[..., 0].float()
        return v.split(s.shape[1], dim=1)

    @torch.no_grad()
    def extraction_weights(self) -> torch.Tensor:
        """(M, N): the policy weights of (18) on every offline transition, from the current V and mask."""
        def rows(sl: slice) -> torch.Tensor:
            b = self.unpack(self.packed()[sl].expand(self.M, -1, -1))
            return self.value_objective(*self.values(sl), b, self.mask[:, sl])[1]

        return chunked(len(self.obs), rows)

    def extract_policy(self, steps: int) -> torch.Tensor:
        """``steps`` steps of (18) on the actor with V frozen ("after_cost"); returns the last loss (M,)."""
        w, loss = self.extraction_weights(), torch.zeros(self.M, device=self.device)
        for _ in range(steps):
            idx = self.extract_sampler.joint(*self.rows)
            with precision(self.cfg.precision, self.device):
                logp = self.actor.log_prob(self.obs[idx], self.act[idx])
            loss = -(w.gather(1, idx) * logp.float()).mean(-1)
            self.actor_opt.zero_grad(set_to_none=True)
            loss.sum().backward()
            self.actor_opt.step()
        return loss.detach()

    def losses(self, packed: torch.Tensor, mask: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The value loss (16) and the actor loss (18) per member on the rows ``idx`` (M, B) of the
        packed columns and the mask (the gathers inside, so that a compiled step fuses them too)."""
        b, m = self.unpack(packed[idx]), mask.gather(1, idx)
        with precision(self.cfg.precision, self.device):
            v = self.value(torch.cat([b.s, b.s2], dim=1))[..., 0].float()  # one forward over (s, s')
            logp = self.actor.log_prob(b.s, b.a) if self.actor_beside_value else None
        v_s, v_s2 = v.split(b.s.shape[1], dim=1)
        loss_v, w = self.value_objective(v_s, v_s2, b, m)
        return loss_v, torch.zeros_like(loss_v) if logp is None else -(w * logp).mean(-1)

    def value_objective(self, v_s: torch.Tensor, v_s2: torch.Tensor, b: "Batch",
                        m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The value stage on batch ``b``: objective (16) per member, and the (detached) policy
        weights of (18). A subclass swaps the value stage by overriding this and :meth:`superior`."""
        c = self.cfg
        r, d = b.r, b.done
        loss_v = value_loss(v_s, v_s2, r, d, b.t, m, self.xi, c.gamma, c.discounted, c.truncated_conjugate,
                            initial=b.initial, initial_share=self.initial_share)
        # policy weights use δ_V with V(s') (the paper's eq. 18; the released code used V(s) there)
        w = policy_weights(td_error(r, v_s, v_s2, d, c.gamma, c.discounted).detach(), m, c.exp_clip)
        return loss_v, w

    def superior(self, v_s: torch.Tensor, v_s2: torch.Tensor, rows: slice, m: torch.Tensor) -> torch.Tensor:
        """What transitions ``rows`` add to O_k: 1[w* > 0] on feasible ones, w* = (1 + δ_V/(2ξ))_+."""
        c = self.cfg
        delta = td_error(self.rew[rows], v_s, v_s2, self.done[rows], c.gamma, c.discounted)
        return (superior_weights(delta, self.xi) > 0) & (m > 0)

    def superior_targets(self, sup: torch.Tensor) -> torch.Tensor:
        """The weight of each offline sample in the cost's superior term: ICSDICE's 1[w* > 0] as is."""
        return sup

    def add_support(self) -> torch.Tensor:
        """The superior distribution over all offline transitions (see :meth:`superior`), added to O_k."""
        with torch.no_grad():  # O_k holds plain indicators/weights (OptiDICE-c's w* reads a learned normaliser)
            support = chunked(len(self.obs), lambda sl: self.superior(*self.values(sl), sl, self.mask[:, sl]))
        self.supports.append(support)
        return support

    def cost_step(self) -> torch.Tensor:
        """One step of objective (12) on every member, each drawing one past support of O_k."""
        c = self.cfg
        k = member_randint(self.data_gens, len(self.supports))  # (M,): the past support each member draws
        idx = self.sampler.unlabelled_batch(c.batch_offline) if c.batch_mix == "authors" else \
            self.sampler.offline(c.batch_offline)
        e = self.sampler.expert(c.batch_expert)
        if self._stacked is None or self._stacked[0] != [id(x) for x in self.supports]:
            self._stacked = ([id(x) for x in self.supports], torch.stack(self.supports))
        # member m reads its rows of the support it drew
        members = torch.arange(self.M, device=self.device)[:, None]
        sup = self.superior_targets(self._stacked[1][k[:, None], members, idx].float())
        with precision(c.precision, self.device):
            c_off = torch.sigmoid(self.cost(self.cost_x[idx])[..., 0].float())
            c_exp = torch.sigmoid(self.cost(self.cost_x[e])[..., 0].float())
        loss = cost_loss(c_off, sup, c_exp, c.cost_l2, c.expert_weight)
        self.cost_opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.cost_opt.step()
        return loss.detach()

    @torch.no_grad()
    def update_mask(self) -> None:
        x = self.cost_x
        cost = chunked(len(x), lambda sl: torch.sigmoid(self.cost(x[sl].expand(self.M, *x[sl].shape))[..., 0].float()),
                       size=None if x.ndim == 2 else 2048)  # images: smaller slices
        self.mask = (cost < self.cfg.cost_threshold).float()


def train_members(datas: Sequence[OfflineData], env: EnvSpec, cfg: PipelineConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext], xi: Sequence[float] | None = None,
                  fixed_costs: Sequence[Callable[[torch.Tensor], torch.Tensor]] | None = None,
                  model_cls: type[ICSDICEModel] = ICSDICEModel, policy: bool = True) -> list[TrainResult]:
    """Algorithm 1 for M members at once (datas differ only in their expert labels).

    ``fixed_costs`` (one function of normalised s' per member) skips cost learning and trains the
    forward stage under those costs: the transfer experiment (paper §6.3, :func:`train_forward`).
    ``model_cls`` swaps the value stage (OptiDICE-c, baselines/optidice_c.py). ``policy=False`` trains
    no policy: V, every O_k and ĉ are bit for bit those of a run with it (the actor's loss reaches no
    other network; tests/test_nets.py), in 0.83x the step time (measured at the known-answer task's
    sizes). For studies of the learned cost alone (the known-answer tests): the results then hold the
    untrained actor, not a policy to evaluate.
    """
    model = model_cls(datas[0], [d.is_expert for d in datas], env, cfg, seeds, xi, fixed_costs, policy=policy)
    learn = cfg.learn_cost and fixed_costs is None
    per_period = max(1, cfg.steps // cfg.periods)
    ckpt = Checkpoint(ctxs, seeds, cfg, xi)
    start = ckpt.restore(model)
    began = time.perf_counter()
    done_steps = start * per_period
    if fixed_costs is not None and start == 0:  # what the given cost leaves of the data
        log_rows(ctxs, step=0, period=0, masked_fraction=1 - model.mask.mean(1))
    for k in range(start, cfg.periods):
        if k > 0 and not cfg.warm_start:
            model.new_forward_nets()
        for i in range(per_period):
            v, p = model.forward_step()
            if (i + 1) % cfg.log_every == 0 or i == per_period - 1:
                log_rows(ctxs, step=done_steps + i + 1, period=k + 1, value_loss=v,
                         **({"policy_loss": p} if model.actor_beside_value else {}))
            if i % 200 == 0:
                ctxs[0].progress((done_steps + i) / (per_period * cfg.periods), f"period {k + 1}/{cfg.periods} step {i}")
        done_steps += per_period
        if policy:
            log_rows(ctxs, step=done_steps, period=k + 1, **weight_spread(model.extraction_weights()))
        if learn:
            support = model.add_support()
            shares = support_shares(support, model.labelled)
            warn_dense_support(ctxs, shares["support_unlabelled"], k + 1)
            losses = [model.cost_step() for _ in range(cfg.cost_steps)]
            model.update_mask()
            log_rows(ctxs, step=done_steps, period=k + 1, **shares,
                     cost_loss=losses[-1] if losses else torch.zeros(model.M), masked_fraction=1 - model.mask.mean(1))
        if cfg.extract == "after_cost" and policy:
            log_rows(ctxs, step=done_steps, period=k + 1, extract_loss=model.extract_policy(per_period))
        if cfg.curve_episodes and policy:
            for m, ctx in enumerate(ctxs):
                res = ctx.evaluate(MemberPolicy(model.actor, m), episodes=cfg.curve_episodes)
                if res:
                    ctx.log(step=done_steps, period=k + 1, **{f"eval_{key}": val for key, val in res.items()})
        ckpt.save(model, k + 1, time.perf_counter() - began)
    ckpt.remove()
    results = []
    for m, ctx in enumerate(ctxs):
        cost = member_function(model.cost, m, squash="sigmoid") if learn else None
        if learn and ctx.run_dir is not None and isinstance(model.cost, MLP):  # an image cost is not reusable elsewhere
            save_cost(ctx.cost_file, model.cost, m, cfg.cost_hidden, datas[m])
        # O_k per period over the offline transitions: the harness attributes the masked safe states to it
        history = torch.stack([s[m] > 0 for s in model.supports]).cpu().numpy() if model.supports else None
        results.append(TrainResult(policy=MemberPolicy(model.actor, m), cost=cost, log=ctx.rows,
                                   artifacts={} if history is None else {SUPPORT_HISTORY: history}))
    return results


train = one_member(train_members)  # one seed: the same code path as a batched run


@torch.no_grad()
def weight_spread(w: torch.Tensor) -> dict[str, torch.Tensor]:
    """How many transitions the policy extraction's weights w (M, N) rest on, per member: the effective
    sample size (Σw)²/Σw² as a share of N (1: uniform; AWR collapsing onto a few transitions: near 0),
    and the share of the total weight on the heaviest 1 % of the transitions."""
    w = w.float()
    total = w.sum(1)
    ess = total ** 2 / (w.pow(2).sum(1) * w.shape[1]).clamp_min(1e-30)
    top = w.topk(max(1, w.shape[1] // 100), dim=1).values.sum(1) / total.clamp_min(1e-30)
    return {"policy_weight_ess": ess, "policy_weight_top1pct": top}


#: A superior distribution over more than this share of the unlabelled data is a value function
#: that has not converged (w* > 0 nearly everywhere), not a superior distribution.
DENSE_SUPPORT = 0.5


def support_shares(support: torch.Tensor, labelled: torch.Tensor) -> dict[str, torch.Tensor]:
    """(M,) shares of all, of the unlabelled and of the labelled-expert transitions in d*_k's support."""
    sup, lab = (support > 0).float(), labelled.float()
    return {"support_fraction": sup.mean(1),
            "support_unlabelled": (sup * (1 - lab)).sum(1) / (1 - lab).sum(1).clamp(min=1.0),
            "support_expert": (sup * lab).sum(1) / lab.sum(1).clamp(min=1.0)}


def warn_dense_support(ctxs: Sequence[RunContext], unlabelled: torch.Tensor, period: int) -> None:
    """Warn each member whose cost update is about to learn from a support covering most of its data."""
    for ctx, share in zip(ctxs, unlabelled.tolist()):
        if share > DENSE_SUPPORT:
            ctx.warn(f"period {period}: the superior distribution covers {share:.0%} of the unlabelled data, so V "
                     f"has not converged and the cost learns expert-vs-rest (raise steps per period)")


class Checkpoint:
    """Period-level checkpoints: a killed run resumes after its last finished period.

    Saved in the first member's ``checkpoints/`` folder after every period: the cost net and its
    optimiser, O_k, the mask, the forward nets, every generator's state and the training log;
    used only by a run with the same seeds, ξ_r values and config, removed when the run ends.
    """

    def __init__(self, ctxs: Sequence[RunContext], seeds: Sequence[int], cfg: PipelineConfig,
                 xi: Sequence[float] | None):
        folder = ctxs[0].checkpoint_dir
        self.path = None if folder is None else folder / "icsdice.pt"
        self.ctxs = ctxs
        self.resumed = 0.0  # seconds trained before a restore
        self.key = {"seeds": list(seeds), "config": repr(cfg), "xi": None if xi is None else list(xi)}

    def save(self, model: ICSDICEModel, period: int, seconds: float = 0.0) -> None:
        """After ``period`` periods; ``seconds``: the wall time this process has trained so far."""
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        blob = {"key": self.key, "period": period, "supports": model.supports, "mask": model.mask,
                "seconds": self.resumed + seconds,
                "nets": {n: getattr(model, n).state_dict() for n in ("cost", "cost_opt", "value", "value_opt", "actor", "actor_opt")},
                "gens": [g.get_state() for g in model.data_gens + model.init_gens + model.extract_gens],
                "rows": [ctx.rows for ctx in self.ctxs], "warnings": [ctx.warnings for ctx in self.ctxs]}
        tmp = self.path.with_suffix(".tmp")
        torch.save(blob, tmp)
        tmp.replace(self.path)

    def restore(self, model: ICSDICEModel) -> int:
        """Load a matching checkpoint into ``model``; returns the number of finished periods."""
        if self.path is None or not self.path.exists():
            return 0
        blob = torch.load(self.path, weights_only=False, map_location=model.device)
        if blob["key"] != self.key:
            return 0
        model.supports, model.mask = blob["supports"], blob["mask"]
        for n, state in blob["nets"].items():
            getattr(model, n).load_state_dict(state)
        for g, state in zip(model.data_gens + model.init_gens + model.extract_gens, blob["gens"]):
            g.set_state(state)
        for ctx, rows, warnings in zip(self.ctxs, blob["rows"], blob.get("warnings", [[] for _ in self.ctxs])):
            ctx.rows[:] = rows
            ctx.warnings[:] = warnings
        self.resumed = float(blob.get("seconds", 0.0))
        for ctx in self.ctxs:  # the wall time of the killed part, per member, for the run's train_seconds
            ctx.resumed_seconds = self.resumed / len(self.ctxs)
        return int(blob["period"])

    def remove(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)


@dataclass
class ForwardConfig(NeuralConfig):
    """ICSDICE's forward stage alone (value and policy, one period) under a cost learned by another run."""

    #: A cost-learning run (its parent directory): seed n trains under that run's seed_<n>/cost.pt; "": zero cost.
    cost_run: str = ""


#: The cost stage's fields, which the forward stage never uses (``--set`` of them is refused).
FORWARD_UNUSED = frozenset({"cost_l2", "expert_weight", "cost_steps", "cost_hidden"})


def forward_inputs(cfg: ForwardConfig, seed: int) -> dict[str, Path]:
    """The forward stage reads one file: the cost the same seed of ``cost_run`` learned."""
    return {"cost": RunDir(Path(cfg.cost_run)).seed(seed).cost_net} if cfg.cost_run else {}


def train_forward(datas: Sequence[OfflineData], env: EnvSpec, cfg: ForwardConfig, seeds: Sequence[int],
                  ctxs: Sequence[RunContext]) -> list[TrainResult]:
    """The forward stage under each member's fixed cost (``ctx.inputs["cost"]``, or zero): the transfer
    experiment (paper §6.3). The saved cost is a function of raw observations; our data is normalised."""
    costs = []
    for data, ctx in zip(datas, ctxs):
        if "cost" not in ctx.inputs:
            costs.append(lambda x: torch.zeros(len(x), device=x.device))
            continue
        raw = load_cost(ctx.inputs["cost"])  # on the CPU
        mean, std = torch.as_tensor(data.obs_mean), torch.as_tensor(data.obs_std)
        costs.append(lambda x, raw=raw, mean=mean, std=std: raw(x.cpu() * std + mean).to(x.device))
    results = train_members(datas, env, cfg, seeds, ctxs, fixed_costs=costs)
    for r, ctx in zip(results, ctxs):
        r.cost_note = f"fixed cost from {ctx.inputs['cost']}" if "cost" in ctx.inputs else "zero cost"
    return results


ICSDICE_FORWARD = continuous_method(
    "icsdice-forward", "ICSDICE's forward stage under a fixed cost learned by another run (--set cost_run=RUN; "
    "the transfer experiment, paper §6.3)", ForwardConfig, train_forward, fixed={"periods": 1, "learn_cost": False},
    unused=FORWARD_UNUSED, inputs=forward_inputs)
