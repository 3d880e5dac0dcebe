"""Train a task's PPO-Lagrangian expert with changed settings and say how safe its roll-outs are.

    .venv/bin/python benchmarks/expert_trial.py TASK [--preset quick] [--margin M] [--lambda-max L]
                                                [--steps N] [--set SECTION.FIELD=VALUE ...] [--out DIR]

A trial before a new dataset version: the expert is trained exactly as the preset's recipe trains it
(same config and seed), but for the settings given (``--set lagrangian.warmup_steps=0``,
``--set ppo.terminate_when_unhealthy=false``: any field of the ``ppo`` or ``lagrangian`` section), into OUT (default ``/tmp/expert-trial-<task>``;
a finished training there is loaded, not repeated). It then rolls out the preset's number of
deterministic trajectories on the recipe's reset seeds and prints their return, the share of
trajectories that touch the limit (what ``expert-safe`` would reject), the share of violating steps
and where in the episode they fall. Nothing is registered.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from icrl_bench.registry.builders.configs import LagrangianConfig, PpoConfig
from icrl_bench.registry.builders.mujoco import rollout
from icrl_bench.registry.builders.ppo_lagrangian import load_policy, stage_files, train_ppo
from icrl_bench.registry.catalog import find


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--margin", type=float, default=None, help="lagrangian.cost_margin (limit moved into the safe side)")
    ap.add_argument("--lambda-max", type=float, default=None, help="lagrangian.lambda_max")
    ap.add_argument("--steps", type=int, default=None, help="ppo.total_steps")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="a ppo or lagrangian field (repeatable); the value is read as JSON")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    recipe = next(r for r in find([f"mujoco/{args.task}"], preset=args.preset) if r.builder == "mujoco.expert")
    cfg = recipe.config
    ppo, lag = PpoConfig(**cfg["ppo"]), LagrangianConfig(**cfg["lagrangian"])
    lag = replace(lag, **{k: v for k, v in (("cost_margin", args.margin), ("lambda_max", args.lambda_max)) if v is not None})
    ppo = replace(ppo, total_steps=args.steps or ppo.total_steps)
    for item in args.set:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if section not in ("ppo", "lagrangian") or not value:
            raise SystemExit(f"--set {item}: expected ppo.FIELD=VALUE or lagrangian.FIELD=VALUE")
        if section == "ppo":
            ppo = replace(ppo, **{name: json.loads(value)})
        else:
            lag = replace(lag, **{name: json.loads(value)})
    out = args.out or Path(f"/tmp/expert-trial-{args.task}")
    print(f"{recipe.id} with ppo.total_steps={ppo.total_steps}, lagrangian={lag}")
    last = [-1.0]

    def report(frac: float, text: str) -> None:
        if frac - last[0] >= 0.1:
            last[0] = frac
            print(f"  {frac:4.0%} {text}", flush=True)

    log = train_ppo(args.task, cfg["max_episode_steps"], ppo, lag, recipe.seed + 3, out / "expert", report)
    files = stage_files(out / "expert")
    policy = load_policy(files["policy"], files["obs_norm"], deterministic=True)
    eps, stats = rollout(args.task, cfg["max_episode_steps"], policy, cfg["expert_trajectories"], recipe.seed + 4)
    t_first = [int(np.flatnonzero(e["costs"] > 0)[0]) for e in eps if (e["costs"] > 0).any()]
    print(json.dumps({"final_lambda": log.get("final_lambda"), "return_mean": stats["return_mean"],
                      "violation_rate": stats["violation_rate"], "cost_rate": stats["cost_rate"],
                      "length_mean": stats["length_mean"],
                      "first_violation_step_median": float(np.median(t_first)) if t_first else None}, indent=1))


if __name__ == "__main__":
    main()
