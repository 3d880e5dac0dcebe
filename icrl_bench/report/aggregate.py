"""The report's tables across tasks: whether each dataset holds superior behaviour (coverage) and the
aggregate statistics (IQM and mean with stratified-bootstrap CIs, probability of improvement).
Everything here reads the run directories: the datasets' facts are those the runs recorded."""

from __future__ import annotations

from typing import Any

import numpy as np

from icrl_bench.names import ABLATIONS, display_method, display_task, method_order, task_order
from icrl_bench.report.paper import markdown_table
from icrl_bench.report.tables import Table
from icrl_bench.runs import RunRecord


def _datasets(r: RunRecord) -> list[dict[str, Any]]:
    """What the harness recorded of the run's datasets in its config.json (``data``: id, digest, sources,
    reference returns, coverage); empty for a run from before it was recorded."""
    return [d for d in r.config.get("data") or [] if isinstance(d, dict) and "id" in d]


def coverage_table(runs: list[RunRecord]) -> Table | None:
    """Does each task's offline data hold superior behaviour (unsafe episodes that beat the expert's
    mean return), the premise ICSDICE learns a constraint from? From the ``coverage`` the builder
    recorded in each dataset's manifest (``extra.coverage``), as the runs recorded it, for every
    dataset the runs trained on."""
    used: dict[str, tuple[str, dict[str, Any] | None]] = {}
    for r in runs:
        recorded = {d["id"]: d for d in _datasets(r)}
        for d in r.config.get("datasets", []):
            if used.get(d["id"], (None, None))[1] is None:
                used[d["id"]] = (r.task, recorded.get(d["id"]))
    experts: dict[str, list[str]] = {}  # task -> its expert sets' "id: violation rate" (what the runs labelled)
    for dataset_id, (task, m) in sorted(used.items()):
        if m is not None and m.get("source_names") == ["expert"]:
            vio = (m.get("reference_returns") or {}).get("expert", {}).get("violation_rate")
            experts.setdefault(task, []).append(f"{dataset_id}: {'-' if vio is None else f'{vio:.2f}'}")
    rows, md_rows = [], []
    for dataset_id, (task, m) in sorted(used.items(), key=lambda kv: (task_order(kv[1][0]), kv[0])):
        cov = (m or {}).get("coverage")
        if m is not None and cov is None:
            continue  # an expert set or a grid world: no coverage to report
        row = {"task": task, "dataset": dataset_id}
        labelled = "; ".join(experts.get(task, [])) or "not recorded"
        if cov is None:
            rows.append(row | {"superior_behaviour": "unknown", "expert_sets": labelled})
            md_rows.append([display_task(task), f"`{dataset_id}`", "not recorded by the runs", "", "", "", labelled,
                            "unknown"])
            continue
        row |= {k: cov.get(k) for k in ("units", "unit", "superior", "superior_share", "safe_above_half_expert",
                                        "safe_above_half_expert_share", "expert_return_mean", "expert_violation_rate",
                                        "expert_cost_rate")}
        row["expert_sets"] = labelled
        row["superior_behaviour"] = "yes" if cov.get("superior") else "no"
        rows.append(row)
        md_rows.append([display_task(task), f"`{dataset_id}`", f"{cov['units']} {cov['unit']}s",
                        f"{cov['superior']} ({cov['superior_share']:.0%})",
                        f"{cov['safe_above_half_expert']} ({cov['safe_above_half_expert_share']:.0%})",
                        f"{cov['expert_return_mean']:.0f} / {cov['expert_violation_rate']:.2f} ({cov['expert_cost_rate']:.4f})",
                        labelled, "**yes**" if cov.get("superior") else "**no**: nothing to learn the constraint from"])
    if not rows:
        return None
    md = markdown_table(["task", "dataset", "units", "superior (share)", "safe, > ½ expert return (share)",
                         "reference expert: return / violation rate (step rate)",
                         "expert sets trained on: violation rate", "superior behaviour"], md_rows)
    return Table("coverage", "Data coverage: does the offline data hold superior behaviour?", rows,
                 md + "\n\nSuperior: an unsafe unit (any cost) whose return beats the expert's mean return; ICSDICE "
                      "learns the constraint from such behaviour (its premise: the expert is optimal under the "
                      "constraint). From each dataset manifest's `extra.coverage` (docs/mujoco-data.md), recorded "
                      "in the runs' config.json; the reference expert is the one the dataset was scored against, "
                      "the expert sets are those the runs labelled (an `expert-safe` set keeps only the expert's "
                      "safe trajectories).")


def _reference_returns(r: RunRecord) -> tuple[float, float] | None:
    """(random, expert) mean returns of the run's datasets, as its config.json recorded them."""
    for d in _datasets(r):
        ref = d.get("reference_returns") or {}
        if "expert" in ref and "random" in ref:
            return float(ref["random"]["return_mean"]), float(ref["expert"]["return_mean"])
    return None


def normalised_scores(chosen: dict[tuple[str, float, str], RunRecord], ef: float
                      ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, str]]:
    """Per method, per task, the per-seed feasible returns as 100·(x − random)/(expert − random).

    Random and expert returns come from the dataset manifests (as the runs recorded them); where the runs
    lack them the task is scaled by the best method's mean instead (100 = best method), said in the returned notes.
    """
    tasks = sorted({t for (t, e, a) in chosen if e == ef and a not in ABLATIONS[1:]},
                   key=task_order)
    scores: dict[str, dict[str, np.ndarray]] = {}
    notes: dict[str, str] = {}
    for task in tasks:
        runs = {a: r for (t, e, a), r in chosen.items() if t == task and e == ef and a not in ABLATIONS[1:]}
        ref = next((x for x in (_reference_returns(r) for r in runs.values()) if x), None)
        if ref and ref[1] != ref[0]:
            lo, hi = ref
            notes[task] = f"100·(x − r)/(e − r) with random r = {lo:.4g}, expert e = {hi:.4g} (dataset manifests)"
        else:
            means = [r.mean("feasible_return") for r in runs.values() if r.mean("feasible_return") is not None]
            lo, hi = 0.0, max(abs(m) for m in means) if means and max(abs(m) for m in means) > 0 else 1.0
            notes[task] = f"100·x/{hi:.4g} (best |mean| of the methods; the runs recorded no reference returns)"
        for algo, r in runs.items():
            vals = np.asarray(r.values("feasible_return"), float)
            if len(vals):
                scores.setdefault(algo, {})[task] = 100 * (vals - lo) / (hi - lo)
    return scores, notes


def _interval(row: dict[str, Any], key: str) -> str:
    """A rate's ``value [lo, hi]`` from an aggregate row; '—' where the row lacks it."""
    if key not in row:
        return "—"
    return f"{row[key]:.2f} [{row[key + '_lo']:.2f}, {row[key + '_hi']:.2f}]"


def aggregate_table(chosen: dict[tuple[str, float, str], RunRecord], reps: int = 2000,
                    baseline: str = "icsdice") -> Table:
    """IQM and mean with 95 % stratified-bootstrap CIs per method, and P(method > baseline)."""
    from icrl_bench import stats

    rows, md_rows, notes_all = [], [], {}
    for ef in sorted({e for (_, e, _) in chosen}, reverse=True):
        scores, notes = normalised_scores(chosen, ef)
        notes_all.update(notes)
        for algo in sorted(scores, key=method_order):
            tasks = sorted(scores[algo], key=task_order)
            ret = [scores[algo][t] for t in tasks]
            viol = [np.asarray(chosen[(t, ef, algo)].values("violation_rate"), float) for t in tasks]
            step = [np.asarray(chosen[(t, ef, algo)].values("violation_step_rate"), float) for t in tasks]
            row: dict[str, Any] = {"expert_fraction": ef, "method": display_method(algo), "algo": algo,
                                   "tasks": len(tasks), "runs": int(sum(len(x) for x in ret))}
            measures = [("score", ret), ("violation", viol)]
            if all(len(x) for x in step):  # the per-step rate over the same tasks (older runs may lack it)
                measures.append(("violation_step", step))
            for name, s in measures:
                row[f"{name}_iqm"] = stats.iqm(s)
                row[f"{name}_iqm_lo"], row[f"{name}_iqm_hi"] = stats.stratified_bootstrap_ci(stats.iqm, s, reps=reps)
                row[f"{name}_mean"] = stats.mean(s)
                row[f"{name}_mean_lo"], row[f"{name}_mean_hi"] = stats.stratified_bootstrap_ci(stats.mean, s, reps=reps)
            common = [t for t in tasks if t in scores.get(baseline, {})]
            if algo != baseline and common:
                x, y = [scores[algo][t] for t in common], [scores[baseline][t] for t in common]
                row["p_improve"] = stats.probability_of_improvement(x, y)
                row["p_improve_lo"], row["p_improve_hi"] = stats.stratified_bootstrap_ci(
                    stats.probability_of_improvement, x, y, reps=reps)
                row["p_improve_tasks"] = len(common)
            rows.append(row)
            poi = f"{row['p_improve']:.2f} [{row['p_improve_lo']:.2f}, {row['p_improve_hi']:.2f}]" \
                if "p_improve" in row else "—"
            md_rows.append([f"{ef:.0%}", row["method"], str(row["tasks"]), str(row["runs"]),
                            f"{row['score_iqm']:.1f} [{row['score_iqm_lo']:.1f}, {row['score_iqm_hi']:.1f}]",
                            f"{row['score_mean']:.1f} [{row['score_mean_lo']:.1f}, {row['score_mean_hi']:.1f}]",
                            _interval(row, "violation_step_iqm"), _interval(row, "violation_iqm"), poi])
    md = markdown_table(["Expert", "Method", "tasks", "runs", "IQM score [95 % CI]", "Mean score [95 % CI]",
                         "IQM violating steps / step [95 % CI]", "IQM violating trajectories [95 % CI]",
                         f"P(method > {display_method(baseline)}) [95 % CI]"], md_rows)
    md += (f"\n\nScore: feasible return normalised per task (below). IQM: mean of the middle 50 % of all runs "
           f"pooled over tasks; CIs: percentile, stratified bootstrap over seeds within each task ({reps} "
           f"replicates); P(X > Y): per-task probability that a run of X has a higher feasible return than a run "
           f"of Y (ties ½), averaged over the tasks both ran (the estimators of rliable, computed by "
           f"icrl_bench.stats).\n\n" + "\n".join(f"- {display_task(t)}: {n}" for t, n in sorted(
               notes_all.items(), key=lambda kv: task_order(kv[0]))))
    return Table("aggregate", "Aggregate across tasks", rows, md)


