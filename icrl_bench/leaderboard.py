"""The leaderboard: per task, the safe methods ranked by feasible return, then the unsafe ones."""

from __future__ import annotations

import math
from typing import Any

from icrl_bench.names import display_method, display_task, method_order, task_order
from icrl_bench.runs import RunRecord, select_runs


def leaderboard(runs: list[RunRecord], expert_fraction: float | None = None) -> list[dict[str, Any]]:
    """Per task and expert fraction: safe methods ranked by feasible return, then the unsafe ones.

    Ties go to fewer violations, then the higher cost AUC (over the non-expert states where there). Unsafe methods (violation rate ≥ 5 %)
    get no rank and follow, fewest violations first.
    """
    out = []
    groups: dict[tuple[str, float], list[RunRecord]] = {}
    for (task, ef, _), r in select_runs(runs).items():
        if expert_fraction is None or ef == expert_fraction:
            groups.setdefault((task, ef), []).append(r)
    for task, ef in sorted(groups, key=lambda k: (task_order(k[0]), -k[1])):
        rs = groups[(task, ef)]
        safe = sorted([r for r in rs if r.safe], key=lambda r: (  # ties: fewer violations, then the better cost
            -(r.mean("feasible_return") if r.mean("feasible_return") is not None else -math.inf),
            r.mean("violation_rate"), -(r.mean(r.primary_auc_key) or 0.0), method_order(r.algo)))
        unsafe = sorted([r for r in rs if not r.safe],
                        key=lambda r: math.inf if r.mean("violation_rate") is None else r.mean("violation_rate"))
        for i, r in enumerate(safe + unsafe):
            out.append({"task": task, "task_name": display_task(task), "expert_fraction": ef,
                        "rank": i + 1 if r.safe else None, "method": display_method(r.algo), "algo": r.algo,
                        "feasible_return_mean": r.mean("feasible_return"), "feasible_return_std": r.std("feasible_return"),
                        "violation_rate_mean": r.mean("violation_rate"), "violation_rate_std": r.std("violation_rate"),
                        "cost_auc_mean": r.mean(r.primary_auc_key), "cost_auc_key": r.primary_auc_key, "safe": r.safe, "seeds": len(r.seeds), "run": str(r.path)})
    return out
