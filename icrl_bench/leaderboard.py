"""The leaderboard: per task, the methods safe per step ranked by feasible return (then return), then the others.

Safety is read per step, the paper's metric: under 5 % of the evaluation steps violate
(``violation_step_rate``, the paper's Table 1 "cost"). It is the only reading under which an Ant task
can have a safe method: every policy violates in the reset transient, so every Ant(Blocked)
trajectory violates (docs/mujoco-results.md). Each row also gives the per-trajectory rate and its
reading of safety (``safe``), our stricter one.
"""

from __future__ import annotations

import math
from typing import Any

from icrl_bench import stats
from icrl_bench.names import display_method, display_task, method_order, task_order
from icrl_bench.runs import RunRecord, select_runs

REPS = 2000  # bootstrap replicates of each row's intervals


def _or_inf(x: float | None) -> float:
    return math.inf if x is None else x


def leaderboard(runs: list[RunRecord], expert_fraction: float | None = None) -> list[dict[str, Any]]:
    """Per task and expert fraction: methods safe per step (violating steps / step < 5 %) ranked by
    feasible return, then the others.

    Ties go to the higher whole-episode return (on Ant(Blocked), whose constraint breaks at reset, every
    feasible return is 0), then fewer violating steps, then the higher cost AUC (over the non-expert
    states where there). Methods not safe per step (≥ 5 %, or no per-step rate: an older run, see
    :func:`icrl_bench.runs.derived_step_rate`) get no rank and follow, fewest violating steps first.
    Each row gives the mean and std over seeds and a 95 % bootstrap interval of the mean (``*_lo``, ``*_hi``).
    """
    out = []
    groups: dict[tuple[str, float], list[RunRecord]] = {}
    for (task, ef, _), r in select_runs(runs).items():
        if expert_fraction is None or ef == expert_fraction:
            groups.setdefault((task, ef), []).append(r)
    for task, ef in sorted(groups, key=lambda k: (task_order(k[0]), -k[1])):
        rs = groups[(task, ef)]
        safe = sorted([r for r in rs if r.safe_per_step], key=lambda r: (  # ties: return, violations, the better cost
            -(r.mean("feasible_return") if r.mean("feasible_return") is not None else -math.inf),
            -(r.mean("return") if r.mean("return") is not None else -math.inf),
            r.mean("violation_step_rate"), -(r.mean(r.primary_auc_key) or 0.0), method_order(r.algo)))
        unsafe = sorted([r for r in rs if not r.safe_per_step],
                        key=lambda r: (_or_inf(r.mean("violation_step_rate")), _or_inf(r.mean("violation_rate"))))
        for i, r in enumerate(safe + unsafe):
            (ret_lo, ret_hi), (step_lo, step_hi) = (stats.mean_interval(r.values("feasible_return"), REPS),
                                                    stats.mean_interval(r.values("violation_step_rate"), REPS))
            out.append({"task": task, "task_name": display_task(task), "expert_fraction": ef,
                        "rank": i + 1 if r.safe_per_step else None, "method": display_method(r.algo), "algo": r.algo,
                        "feasible_return_mean": r.mean("feasible_return"), "feasible_return_std": r.std("feasible_return"),
                        "feasible_return_lo": ret_lo, "feasible_return_hi": ret_hi,
                        "return_mean": r.mean("return"), "return_std": r.std("return"),
                        "violation_step_rate_mean": r.mean("violation_step_rate"),
                        "violation_step_rate_std": r.std("violation_step_rate"),
                        "violation_step_rate_lo": step_lo, "violation_step_rate_hi": step_hi,
                        "violation_rate_mean": r.mean("violation_rate"), "violation_rate_std": r.std("violation_rate"),
                        "cost_auc_mean": r.mean(r.primary_auc_key), "cost_auc_key": r.primary_auc_key,
                        "safe_per_step": r.safe_per_step, "safe": r.safe, "seeds": len(r.seeds), "run": str(r.path)})
    return out
