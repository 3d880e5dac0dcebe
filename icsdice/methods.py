"""ICSDICE and its ablations as registered methods (entry points in pyproject.toml)."""

from __future__ import annotations

import dataclasses

from icrl_bench.algorithms import POLICY_TASK_DEFAULTS, EnvSpec, Method, OfflineData, RunContext, TrainResult
from icrl_bench.errors import IcrlBenchError
from icrl_bench.icsdice.tabular import TabularConfig
from icrl_bench.icsdice.tabular import train as train_tabular

# The neural backend (and torch, 1.8 s to import) loads only when a continuous run needs it: the
# grid-world main job never does. The forward stage, continuous only, is defined in neural.py.

# Per-setting grid-world values of the authors' grid-world notebook: cost_l2 1e-3 in setting 2.
GRID_DEFAULTS = {"gridworld/setting2": {"cost_l2": 1e-3}}
TASK_DEFAULTS = GRID_DEFAULTS | POLICY_TASK_DEFAULTS  # the driving tasks' policy std floor (algorithms.py)


def _train(data: OfflineData, env: EnvSpec, cfg, seed: int, ctx: RunContext) -> TrainResult:
    if env.kind == "tabular":
        return train_tabular(data, env, cfg, seed, ctx)
    from icrl_bench.icsdice.neural import train as train_neural

    return train_neural(data, env, cfg, seed, ctx)


def _train_batched(datas, env: EnvSpec, configs, seeds, ctxs) -> list[TrainResult]:
    """Seeds (and ξ_r values of a sweep) as members of one batched model: each member's ξ_r from its own
    config, every other field shared (the harness batches only configs that differ in ``member_sweep``)."""
    from icrl_bench.icsdice.neural import train_members

    if any(dataclasses.replace(c, xi_r=configs[0].xi_r) != configs[0] for c in configs):
        raise IcrlBenchError("ICSDICE's batched members may differ in xi_r only")
    return train_members(datas, env, configs[0], seeds, ctxs, xi=[c.xi_r for c in configs])


TORCH_FREE = frozenset({"tabular"})  # the numpy backend
CONFIGS: dict[str, type | str] = {"tabular": TabularConfig, "continuous": "icrl_bench.icsdice.neural:NeuralConfig"}


ICSDICE = Method("icsdice", "ICSDICE (Quan et al. 2024): superior-distribution DICE with cost learning",
                 CONFIGS, _train, task_defaults=TASK_DEFAULTS,
                 train_batched=_train_batched, member_sweep=frozenset({"xi_r"}), torch_free=TORCH_FREE)
ICSDICE_NODISCOUNT = Method("icsdice-nodiscount", "ICSDICE w/o discount: empirical instead of discounted d^O (Tables 3-4)",
                            CONFIGS, _train, task_defaults=TASK_DEFAULTS, fixed={"discounted": False},
                            train_batched=_train_batched, member_sweep=frozenset({"xi_r"}), torch_free=TORCH_FREE)
ICSDICE_NOCONSTRAINT = Method("icsdice-noconstraint", "ICSDICE w/o constraint: no cost learning, plain chi2-DICE (Table 3)",
                              CONFIGS, _train, task_defaults=TASK_DEFAULTS, fixed={"learn_cost": False},
                              train_batched=_train_batched, member_sweep=frozenset({"xi_r"}), torch_free=TORCH_FREE)
