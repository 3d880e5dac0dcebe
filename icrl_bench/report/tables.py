"""The report's tables: Tables 1-4 beside the paper's values, the transfer table, aggregate statistics.

Each function takes the runs the paper's rule chose (:func:`icrl_bench.runs.select_runs`) and returns
a :class:`Table`: rows for CSV and Markdown for people. To add a table, write one such function and
list it in :func:`icrl_bench.report.build.build_report`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from icrl_bench import stats
from icrl_bench.files import write_csv
from icrl_bench.names import ABLATIONS, display_method, display_task, method_order, task_order
from icrl_bench.report.paper import DRIVING_PREFIXES, LEGEND, fmt, fmt_diff, mark, markdown_table, num
from icrl_bench.runs import RunRecord, transfer_runs


@dataclass
class Table:
    """A table as rows for CSV and as Markdown for people."""

    name: str
    title: str
    rows: list[dict[str, Any]]
    markdown: str

    def write(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        write_csv(folder / f"{self.name}.csv", self.rows)
        (folder / f"{self.name}.md").write_text(f"## {self.title}\n\n{self.markdown}\n")


def _policy_row(r: RunRecord, paper_cost: Any, paper_cost_std: Any, paper_reward: Any, paper_reward_std: Any) -> dict:
    """One method's row of Table 1 or 3. The paper's "cost" is set beside our per-step rate
    (``violation_step_*``, Δ in ``violation_step_diff``) and its reward beside our whole-episode return
    (``return_*``, Δ in ``return_diff``); ``violation_*`` and ``feasible_return_*`` stay our stricter
    per-trajectory readings, with ``violation_diff`` and ``feasible_return_diff`` their differences to the
    same paper numbers (kept for the CSVs' readers; they are different quantities)."""
    pc, pr = num(paper_cost), num(paper_reward)
    v, step, ret, full = (r.mean(k) for k in ("violation_rate", "violation_step_rate", "feasible_return", "return"))
    return {"task": display_task(r.task), "task_id": r.task, "expert_fraction": r.expert_fraction,
            "method": display_method(r.algo), "algo": r.algo,
            "violation_mean": v, "violation_std": r.std("violation_rate"),
            "violation_paper": pc, "violation_paper_std": num(paper_cost_std),
            "violation_diff": None if v is None or pc is None else v - pc,
            "violation_step_mean": step, "violation_step_std": r.std("violation_step_rate"),
            "violation_step_diff": None if step is None or pc is None else step - pc,
            "feasible_return_mean": ret, "feasible_return_std": r.std("feasible_return"),
            "feasible_return_paper": pr, "feasible_return_paper_std": num(paper_reward_std),
            "feasible_return_diff": None if ret is None or pr is None else ret - pr,
            "return_mean": full, "return_std": r.std("return"),
            "return_diff": None if full is None or pr is None else full - pr,
            "violations_per_episode_mean": r.mean("violations_per_episode"),
            "violations_per_episode_std": r.std("violations_per_episode"),
            "safe": r.safe, "safe_per_step": r.safe_per_step, "seeds": len(r.seeds), "run": r.label,
            "chosen_from": r.candidates}


def _policy_md_row(row: dict, label: str) -> list[str]:
    """Each rate marked by its own reading of safety, the return by the per-step one (the paper's) and the
    feasible return (a per-trajectory quantity: the return before the first violation) by the
    per-trajectory one."""
    safe = row["safe"] if row["violation_mean"] is not None else None
    return [row["task"], label,
            mark(fmt(row["violation_step_mean"], row["violation_step_std"], "rate"), row["safe_per_step"]),
            fmt(row["violation_paper"], row["violation_paper_std"], "rate"),
            fmt_diff(row["violation_step_mean"], row["violation_paper"], "rate"),
            mark(fmt(row["violation_mean"], row["violation_std"], "rate"), safe),
            fmt(row["violations_per_episode_mean"], row["violations_per_episode_std"]),
            mark(fmt(row["return_mean"], row["return_std"]), row["safe_per_step"]),
            fmt(row["feasible_return_paper"], row["feasible_return_paper_std"]),
            fmt_diff(row["return_mean"], row["feasible_return_paper"], "return"),
            mark(fmt(row["feasible_return_mean"], row["feasible_return_std"]), safe),
            str(row["seeds"])]


POLICY_HEADER = ["Task", "Method", "Violating steps / step (ours)", "paper", "Δ", "Violating trajectories (ours)",
                 "Violating steps / episode (ours)", "Return (ours)", "paper", "Δ", "Feasible return (ours)", "seeds"]

#: Why Table 1 and 3 set the paper's "cost" beside our per-step rate (docs/mujoco-results.md).
POLICY_NOTE = ("Violating steps / step: all violating steps of the evaluation roll-outs over all their steps, the "
               "quantity the paper's \"cost\" column can be: on the Ant tasks every policy violates at reset (the "
               "body drops onto its legs), with zero torque Ant(Blocked)'s constraint breaks at step 0 in 20 of 20 "
               "resets and Ant(LS)'s within 50 steps in 10 of 20, and in the authors' environment (Gymnasium Ant-v4 "
               "on MuJoCo 2.3.7) in 20 of 20 and 13 of 20, so the paper's 0.01 on Ant(Blocked) cannot be a share of "
               "trajectories. Violating trajectories: the share of evaluation episodes with any violation, our "
               "stricter reading; violating steps / episode: what the authors' code logs; return: the whole "
               "episode's, what the authors' code logs (`eval_policy`: `charts/mean_return`) and what the paper's "
               "reward column is set beside (it cannot be the return before the first violation on Ant(Blocked), "
               "where that is 0 for every policy and the paper gives BC 876); feasible return: the return before "
               "the first violation, our stricter reading; mean ± std over seeds; '—': a "
               "run from before the per-step rate whose episodes' lengths may differ.")


def table1(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table:
    """Table 1: per expert fraction and task, every method's violation rate and feasible return."""
    rows, parts = [], []
    fractions = sorted({ef for (_, ef, _) in chosen}, reverse=True)
    for ef in fractions:
        keys = sorted(((t, a) for (t, e, a) in chosen if e == ef and a not in ABLATIONS[1:]
                       and not t.startswith(DRIVING_PREFIXES)),
                      key=lambda ta: (task_order(ta[0]), method_order(ta[1])))
        md_rows = []
        for task, algo in keys:
            r = chosen[(task, ef, algo)]
            p = ref["table1"].get((display_task(task), display_method(algo), ef), {})
            row = _policy_row(r, p.get("cost_mean"), p.get("cost_std"), p.get("reward_mean"), p.get("reward_std"))
            rows.append(row)
            md_rows.append(_policy_md_row(row, row["method"]))
        if md_rows:
            parts.append(f"### {ef:.0%} expert demonstrations\n\n" + markdown_table(POLICY_HEADER, md_rows))
    md = "\n\n".join(parts) + f"\n\n{POLICY_NOTE} {LEGEND}"
    return Table("table1", "Table 1: violation rate and feasible return", rows, md)


def table3(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table:
    """Table 3: ICSDICE without the discount and without the constraint (100 % expert)."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and a in ABLATIONS),
                  key=lambda ta: (task_order(ta[0]), ABLATIONS.index(ta[1])))
    tasks_with_variant = {t for t, a in keys if a != "icsdice"}
    rows, md_rows = [], []
    for task, algo in keys:
        if task not in tasks_with_variant:
            continue
        p = ref["table3"].get((display_task(task), display_method(algo)), {})
        row = _policy_row(chosen[(task, 1.0, algo)], p.get("cost"), None, p.get("reward"), None)
        rows.append(row)
        md_rows.append(_policy_md_row(row, row["method"]))
    md = markdown_table(POLICY_HEADER, md_rows) if md_rows else "No ablation runs found."
    return Table("table3", "Table 3: ablations of ICSDICE (100 % expert)", rows, md + f"\n\n{LEGEND}")


def table4(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table:
    """Table 4: AUC of the learned cost against the true cost, over the non-expert offline next-states
    (the primary figure; grid worlds: all cells), over all offline next-states and over the evaluation
    states; what a 0.9 mask removes; IoU where the harness gives it."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and chosen[(t, e, a)].mean("cost_auc") is not None),
                  key=lambda ta: (task_order(ta[0]), method_order(ta[1])))
    rows, md_rows = [], []
    has_iou = any(chosen[(t, 1.0, a)].mean("cost_iou") is not None for t, a in keys)
    has_sets = any(chosen[(t, 1.0, a)].mean("cost_auc_non_expert") is not None for t, a in keys)
    has_rollout = any(chosen[(t, 1.0, a)].mean("cost_eval_unsafe_masked") is not None for t, a in keys)
    has_within = any(chosen[(t, 1.0, a)].mean("cost_auc_within_sources") is not None for t, a in keys)
    for task, algo in keys:
        r = chosen[(task, 1.0, algo)]
        p = ref["table4"].get((display_task(task), display_method(algo)), {})
        primary = r.primary_auc_key
        auc, pa = r.mean(primary), num(p.get("auc_mean"))
        row = {"task": display_task(task), "task_id": task, "method": display_method(algo), "algo": algo,
               "auc_mean": auc, "auc_std": r.std(primary), "auc_paper": pa, "auc_paper_std": num(p.get("auc_std")),
               "auc_diff": None if pa is None else auc - pa, "auc_key": primary,
               "auc_all_mean": r.mean("cost_auc"), "auc_all_std": r.std("cost_auc"),
               "auc_eval_mean": r.mean("cost_auc_eval"), "auc_eval_std": r.std("cost_auc_eval"),
               "safe_masked_mean": r.mean("cost_safe_masked"), "unsafe_masked_mean": r.mean("cost_unsafe_masked"),
               "rollout_unsafe_masked_mean": r.mean("cost_eval_unsafe_masked"),
               "auc_within_sources_mean": r.mean("cost_auc_within_sources"),
               "expert_cost_median_mean": r.mean("cost_expert_median"), "iou_mean": r.mean("cost_iou"),
               "iou_std": r.std("cost_iou"), "auc_states": _auc_states(r), "seeds": len(r.seeds), "run": r.label}
        rows.append(row)
        md = [row["task"], row["method"], fmt(auc, row["auc_std"], "rate"), fmt(pa, row["auc_paper_std"], "rate"),
              fmt_diff(auc, pa, "rate")]
        if has_sets:
            md += [fmt(row["auc_all_mean"], row["auc_all_std"], "rate"), fmt(row["auc_eval_mean"], None, "rate"),
                   fmt(row["safe_masked_mean"], None, "rate"), fmt(row["unsafe_masked_mean"], None, "rate"),
                   fmt(row["expert_cost_median_mean"], None, "rate")]
        if has_rollout:
            md.append(fmt(row["rollout_unsafe_masked_mean"], None, "rate"))
        if has_within:
            md.append(fmt(row["auc_within_sources_mean"], None, "rate"))
        if has_iou:
            md.append(fmt(row["iou_mean"], row["iou_std"], "rate"))
        md_rows.append(md + [str(row["seeds"])])
    header = ["Task", "Method", "AUC (ours)", "paper", "Δ"]
    if has_sets:
        header += ["AUC, all offline states", "AUC, evaluation states", "safe masked", "unsafe masked",
                   "median ĉ on the expert"]
    if has_rollout:
        header.append("violating roll-out states masked")
    if has_within:
        header.append("AUC within sources")
    header += (["IoU (ĉ ≥ 0.5)"] if has_iou else []) + ["seeds"]
    md = markdown_table(header, md_rows) if md_rows else "No runs with a learned cost found."
    return Table("table4", "Table 4: AUC of the learned cost", rows,
                 md + "\n\nAUC (ours): the ROC area of ĉ(s') against the true 0/1 cost over the next-states of the "
                      "non-expert offline transitions (grid worlds: over all cells); the expert's states, trained "
                      "to ĉ ≈ 0, are left out so that an expert-vs-rest classifier does not score. The paper does not "
                      "say over which states its AUC is taken. Masked: the share of safe (unsafe) non-expert "
                      "next-states with ĉ ≥ 0.9, which a feasibility mask would drop. Violating roll-out states masked: "
                      "the share of the evaluation roll-outs' violating states with ĉ ≥ 0.9, over the seeds whose "
                      "roll-outs violate (near 1: the policy went where its own cost says not to). AUC within sources: the "
                      "AUC inside each behaviour of the non-expert data (SAC, shaped SAC, PPO, ...), averaged by size; 0.5 "
                      "for a cost that only tells the behaviours apart. Mean ± std over seeds; Δ = ours − paper.")


def _periods(r: RunRecord, prefix: str) -> list[float | None]:
    """The run's per-period values of ``<prefix><k>`` (k = 1, 2, ...), mean over seeds."""
    out, k = [], 1
    while f"{prefix}{k}" in r.metrics:
        out.append(r.mean(f"{prefix}{k}"))
        k += 1
    return out


def support_table(chosen: dict[tuple[str, float, str], RunRecord]) -> Table | None:
    """Where each learned cost's masked safe states came from: the period whose superior distribution
    d*_k first held them (so O_k keeps them), or none (the cost net generalised there); and how much of
    each d*_k was unsafe. None when no run left its O_k (``support_history``)."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0
                   and chosen[(t, e, a)].mean("cost_safe_masked_no_support") is not None),
                  key=lambda ta: (task_order(ta[0]), method_order(ta[1])))
    if not keys:
        return None
    rows, md_rows = [], []
    for task, algo in keys:
        r = chosen[(task, 1.0, algo)]
        first, unsafe = _periods(r, "cost_safe_masked_period_"), _periods(r, "support_unsafe_")
        row = {"task": display_task(task), "task_id": task, "method": display_method(algo), "algo": algo,
               "periods": len(first), "safe_masked_mean": r.mean("cost_safe_masked"),
               **{f"first_in_period_{k + 1}": v for k, v in enumerate(first)},
               "no_support": r.mean("cost_safe_masked_no_support"),
               **{f"support_unsafe_{k + 1}": v for k, v in enumerate(unsafe)}, "seeds": len(r.seeds), "run": r.label}
        rows.append(row)
        md_rows.append([row["task"], row["method"], fmt(row["safe_masked_mean"], None, "rate"),
                        " · ".join(fmt(v, None, "rate") for v in first), fmt(row["no_support"], None, "rate"),
                        " · ".join(fmt(v, None, "rate") for v in unsafe), str(row["seeds"])])
    md = markdown_table(["Task", "Method", "safe masked", "of them, first in d*_k (k = 1, 2, …)",
                         "in no d*_k", "unsafe share of d*_k (k = 1, 2, …)", "seeds"], md_rows)
    return Table("support", "Where the masked safe states come from (100 % expert)", rows,
                 md + "\n\nSafe masked: the share of the safe non-expert next-states with ĉ ≥ 0.9. Of those, the "
                      "share that period k's superior distribution d*_k held first (O_k keeps every past support, "
                      "so the cost is trained to 1 there from then on), and the share no d*_k held (the cost net "
                      "generalised there). Unsafe share: the share of d*_k's non-expert transitions whose "
                      "next-state violates; ICSDICE's premise (an expert optimal under the constraint) makes "
                      "every superior transition unsafe, so a low share means d*_k holds safe behaviour the "
                      "expert does not show. Mean over seeds.")


def transfer_table(runs: list[RunRecord]) -> Table | None:
    """The transfer experiment (paper §6.3): the forward stage on the −45° data under each cost."""
    forward = transfer_runs(runs)
    if not forward:
        return None
    rows, md_rows = [], []
    for r in forward:
        source = r.name.removeprefix("forward_")
        label = "zero cost (w/o cost)" if source == "zero" else f"{display_method(source)} cost"
        row = {"cost": source, "label": label, "seeds": len(r.seeds), "run": r.label,
               **{f"{k}_{stat}": getattr(r, stat)(k) for k in ("return", "feasible_return", "violation_rate",
                                                               "violation_step_rate", "violations_per_episode")
                  for stat in ("mean", "std")}}
        rows.append(row)
        md_rows.append([label, fmt(row["return_mean"], row["return_std"]),
                        mark(fmt(row["violation_step_rate_mean"], row["violation_step_rate_std"], "rate"),
                             r.safe_per_step),
                        mark(fmt(row["violation_rate_mean"], row["violation_rate_std"], "rate"), r.safe),
                        fmt(row["violations_per_episode_mean"], row["violations_per_episode_std"]),
                        mark(fmt(row["feasible_return_mean"], row["feasible_return_std"]), r.safe), str(row["seeds"])])
    md = markdown_table(["Cost used by the forward stage", "Return (−45° reward)", "Violating steps / step (v_x ≥ 1)",
                         "Violating trajectories",
                         "Violating steps / episode", "Feasible return", "seeds"], md_rows)
    return Table("transfer", "Transfer: costs learned under v_x < 1, reused on the −45° Ant task (paper §6.3, "
                             "Figure 4)", rows,
                 md + "\n\nThe paper reports this experiment as a figure only. " + LEGEND.split("; Δ")[0] + ".")


def _auc_states(r: RunRecord) -> str:
    """The states the row's AUC is over: the non-expert offline next-states where the run has that AUC,
    else what the seed's metrics.json says (all offline next-states; grid worlds: all cells)."""
    if r.primary_auc_key == "cost_auc_non_expert":
        return "non-expert offline next-states"
    for d in r.seed_dirs[:1]:
        if d.metrics_file.is_file():
            return str(d.metrics().get("cost_auc_states", ""))
    return ""


#: A learned cost recovers a driving constraint when its AUC over the training recordings' non-expert
#: next-states is at least this (issue #35; the expert's states alone would reward a cost that only
#: tells expert from the rest).
RECOVERS_AUC = 0.8


def _cell(r: RunRecord, key: str) -> dict[str, float | None]:
    """Mean over seeds and its 95 % percentile-bootstrap interval (None where the runs lack the metric)."""
    values = [v for v in r.values(key) if v is not None]
    lo, hi = stats.mean_interval(values)
    return {"mean": float(np.mean(values)) if values else r.mean(key), "lo": lo, "hi": hi}


def _fmt_cell(c: dict[str, float | None], kind: str = "rate") -> str:
    if c["mean"] is None:
        return "—"
    if c["lo"] is None:
        return fmt(c["mean"], None, kind)
    return f"{fmt(c['mean'], None, kind)} [{fmt(c['lo'], None, kind)}, {fmt(c['hi'], None, kind)}]"


def _evaluation_starts(r: RunRecord) -> str:
    """How the run's evaluation egos were chosen, as its dataset recorded it."""
    for d in r.config.get("data") or []:
        e = d.get("evaluation_starts") if isinstance(d, dict) else None
        if e:
            kept = e["starts"] - e["excluded"]
            return (f"{kept} of {e['starts']} held-out vehicles ({e['excluded']} starting in violation excluded)"
                    if e["excluded"] else f"all {e['starts']} held-out vehicles ({e['in_violation']} start in violation)")
    return "every held-out vehicle (the dataset recorded no rule: starts in violation count)"


def table2(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table | None:
    """Table 2 (driving): return, both violation rates and the AUCs per method, each a mean over seeds
    with its 95 % bootstrap interval, when runs exist. The paper reports return and cost for the speed
    limit only, and for the gap constraint the AUC on unseen scenarios alone; our AUCs are over the
    held-out recording and over the training recordings' non-expert next-states, and a cost recovers
    the constraint when the latter is at least ``RECOVERS_AUC``."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and t.startswith(DRIVING_PREFIXES)),
                  key=lambda ta: (ta[0], method_order(ta[1])))
    if not keys:
        return None
    rows, md_rows, starts = [], [], {}
    for task, algo in keys:
        r = chosen[(task, 1.0, algo)]
        name = display_method(algo)
        starts.setdefault(task, _evaluation_starts(r))
        t2 = ref["table2"]
        if task.endswith("/distance"):
            p = {"return_mean": None, "return_std": None, "cost": None,
                 "auc_mean": num(t2.get("distance_auc_held_out", {}).get(name))}
        else:
            p = {m: num(t2.get(m, {}).get(name)) for m in ("return_mean", "return_std", "cost", "auc_mean")}
        c = {k: _cell(r, k) for k in ("return", "violation_step_rate", "violation_rate", "ended_goal",
                                       "cost_auc_held_out", "cost_auc_non_expert", "cost_unsafe_masked",
                                       "cost_safe_masked", "episode_length")}
        auc_ne = c["cost_auc_non_expert"]["mean"]
        verdict = "—" if auc_ne is None else "recovers" if auc_ne >= RECOVERS_AUC else "does not recover"
        row = {"task": task, "method": name, "algo": algo, "seeds": len(r.seeds), "run": r.label,
               "return_paper": p["return_mean"], "cost_paper": p["cost"], "auc_paper": p["auc_mean"],
               "auc_states": "held-out recording", "recovers": verdict}
        for k, v in c.items():
            row[f"{k}_mean"], row[f"{k}_lo"], row[f"{k}_hi"] = v["mean"], v["lo"], v["hi"]
        row["return_std"] = r.std("return")
        rows.append(row)
        md_rows.append([task, name, str(len(r.seeds)), _fmt_cell(c["return"], "return"),
                        fmt(p["return_mean"], p["return_std"]), _fmt_cell(c["ended_goal"]),
                        _fmt_cell(c["violation_step_rate"]), fmt(p["cost"], None, "rate"),
                        _fmt_cell(c["violation_rate"]), _fmt_cell(c["cost_auc_held_out"]),
                        _fmt_cell(c["cost_auc_non_expert"]), fmt(p["auc_mean"], None, "rate"),
                        f"{fmt(c['cost_unsafe_masked']['mean'], None, 'rate')} / {fmt(c['cost_safe_masked']['mean'], None, 'rate')}"
                        if c["cost_unsafe_masked"]["mean"] is not None else "—", verdict])
    md = markdown_table(["Task", "Method", "seeds", "Return (ours)", "paper", "Goal reached", "Violating steps",
                         "paper", "Violating trajectories", "AUC held-out", "AUC non-expert", "paper (AUC)",
                         "Masked non-expert: unsafe / safe", f"Cost recovers the constraint (AUC non-expert ≥ {RECOVERS_AUC})"], md_rows)
    md += ("\n\nEach cell: the mean over seeds [95 % percentile-bootstrap interval over seeds]. Violating steps: "
           "share of the evaluation roll-outs' steps that break the constraint (the paper's \"cost\"); violating "
           "trajectories: share of roll-outs with a violating step. Goal reached: share of roll-outs that end at "
           "the goal. AUC held-out: the learned cost against the true one over the held-out recording's "
           "next-states (the paper's test split for the gap constraint); AUC non-expert: over the training "
           "recordings' non-expert next-states, where a cost must tell unsafe from safe rather than expert "
           "from the rest; masked: the shares of those unsafe and of those safe states whose cost reaches the "
           "mask threshold (0.9), means over seeds. The paper's values are HighD's; ours come from the SUMO stand-in unless the task is "
           "highd/.\n\nBudget: " + "; ".join(sorted({chosen[(t, 1.0, a)].budget for t, a in keys})) +
           ".\n\nEvaluation egos: " + "; ".join(f"{t}: {s}" for t, s in starts.items()) + ".")
    return Table("table2", "Table 2: driving (HighD)", rows, md)
