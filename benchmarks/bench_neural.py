"""Training speed of the neural methods: gradient steps/s for 1 member, 5 batched members, and 5
sequential runs, in fp32 and bf16, and the projected time of one full run at the default budget.

    python benchmarks/bench_neural.py [--methods icsdice,bc,...] [--steps 200] [--members 5]

Data: synthetic Ant-sized transitions (observation 27, action 8, 200k rows); speed does not
depend on the values. Sizes: each method's defaults, and for ICSDICE also the authors' code sizes
(value and cost nets 512-512), the configuration timed for their JAX step (measured here: about
39 steps/s of wall time on a quiet 2-core host). ICSDICE and OptiDICE-c are timed on their value/actor
steps (the support pass over all data and the cost steps happen 10 times in a full run and are left
out). One torch thread. Quote ratios from one run: the host is noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from icrl_bench.algorithms import EnvSpec, OfflineData, RunContext, get_method


class _Box:
    high = np.ones(8, np.float32)


def synthetic(n: int = 200_000, obs_dim: int = 27, act_dim: int = 8) -> OfflineData:
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n + 1, obs_dim)).astype(np.float32)
    t = np.arange(n) % 1000
    return OfflineData(observations=obs[:-1], actions=np.tanh(rng.standard_normal((n, act_dim))).astype(np.float32),
                       rewards=rng.standard_normal(n).astype(np.float32), next_observations=obs[1:],
                       terminals=np.zeros(n, bool), timeouts=t == 999, timesteps=t, episode_ids=np.arange(n) // 1000,
                       is_expert=(np.arange(n) // 1000) % 4 == 0)


def steps_per_second(method, cfg, data: OfflineData, env: EnvSpec, members: int, steps: int) -> float:
    """Gradient steps per second (per member-step: a batched step of M members counts once)."""
    seeds = list(range(1, members + 1))
    ctxs = [RunContext() for _ in seeds]
    warm = dataclasses.replace(cfg, steps=max(10, steps // 10))
    method.train_batched([data] * members, env, warm, seeds, ctxs)  # warm-up (allocations, kernels)
    t0 = time.perf_counter()
    method.train_batched([data] * members, env, cfg, seeds, [RunContext() for _ in seeds])
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", default="icsdice,bc,ls-iq,smodice,smodice-c,optidice-c")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--precisions", default="fp32,bf16",
                    help="fp32 alone on a CPU without bf16 instructions, where bf16 is emulated")
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = synthetic()
    env = EnvSpec(task="bench/ant-sized", kind="continuous", make=None, observation_space=None, action_space=_Box())
    rows = []
    for name in args.methods.split(","):
        try:
            method = get_method(name)
        except Exception as e:  # a method not installed yet
            print(f"{name}: skipped ({e})")
            continue
        base = method.config("continuous", "bench/ant-sized")
        extra = {"curve_episodes": 0}
        if hasattr(base, "periods"):  # time the value/actor steps: no support pass over all data, no cost steps
            extra |= {"periods": 1, "cost_steps": 0, "learn_cost": False}
        variants = [("defaults", {})]
        if name == "icsdice":
            variants.append(("authors' sizes (512)", {"value_hidden": (512, 512), "cost_hidden": (512, 512)}))
        for label, sizes in variants:
            for prec in args.precisions.split(","):
                cfg = dataclasses.replace(base, steps=args.steps, precision=prec, **extra, **sizes)
                one = steps_per_second(method, cfg, data, env, 1, args.steps)
                many = steps_per_second(method, cfg, data, env, args.members, args.steps)
                full_h = base.steps / one / 3600
                rows.append((name, label, prec, one, many, many * args.members / one, full_h))
                print(f"{name:<12} {label:<22} {prec:<5} 1 member {one:7.1f} steps/s | {args.members} batched "
                      f"{many:7.1f} steps/s = {many * args.members:7.1f} member-steps/s | x{many * args.members / one:4.2f} "
                      f"vs {args.members} sequential | full run ({base.steps:,} steps) {full_h:5.1f} h/seed", flush=True)
    m = args.members
    print(f"\n| method | sizes | precision | 1 member steps/s | {m} batched steps/s | batched vs {m} sequential | "
          f"full run, h/seed |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.2f}x | {r[6]:.1f} |")


if __name__ == "__main__":
    main()
