"""The report: run directories in, the paper's tables and figures out, beside the paper's numbers.

:func:`build_report` reads every run directory under a folder (any mix of methods, tasks, seeds and
expert fractions; layout in :mod:`icrl_bench.harness`) and writes into ``OUT``::

    report.md                      links everything below; data versions and package version
    tables/table1.{md,csv}         violation rate and feasible return per task, expert fraction, method
    tables/table2.{md,csv}         driving (HighD) runs, when there are any
    tables/table3.{md,csv}         ablations of ICSDICE
    tables/table4.{md,csv}         AUC (and IoU in grid worlds) of the learned cost
    tables/aggregate.{md,csv}      IQM / mean with stratified-bootstrap CIs, P(method > ICSDICE)
    figures/*.png                  ROC (Fig. 5), learning curves (Fig. 7), cost vs cost dimension
                                   (Fig. 8), grid maps (Figs. 2-3), transfer (Fig. 4), intervals

Several runs of one method on one task and expert fraction (e.g. a ξ_r sweep) are reduced to one
by the paper's protocol (appendix A.5, ``icrl_bench.harness.select``, the rule ``--sweep`` uses): among
the safe runs (violation rate < 5 %) the highest mean return, else the lowest violation rate. This uses
the environment, so it is not offline.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_csv
from icrl_bench.harness import SAFE_VIOLATION, select
from icrl_bench.suites import TRANSFER_COSTS, TRANSFER_TASK

UNSAFE_MARK = "✗"
LEGEND = f"**bold**: safe (violation rate < 5 %); {UNSAFE_MARK}: unsafe (≥ 5 %); Δ = ours − paper."

#: Method names as the paper prints them; the ablations are the rows of Table 3.
DISPLAY = {"icsdice": "ICSDICE", "bc": "BC", "ls-iq": "LS-IQ", "smodice": "SMODICE", "smodice-c": "SMODICE-c",
           "optidice-c": "OptiDICE-c", "icsdice-nodiscount": "w/o discount", "icsdice-noconstraint": "w/o constraint",
           "offline-il": "Offline IL", "offline-il-rewards": "Offline IL + rewards"}
PAPER_ORDER = ["bc", "ls-iq", "smodice", "smodice-c", "offline-il", "offline-il-rewards", "optidice-c", "icsdice"]
ABLATIONS = ["icsdice", "icsdice-nodiscount", "icsdice-noconstraint"]
TRANSFER_ORDER = {f"forward_{c}": i for i, c in enumerate(TRANSFER_COSTS)}  # Figure 4's curves
DRIVING_PREFIXES = ("highd", "driving")

#: The state feature the true cost of each MuJoCo task is defined on (Figure 8): label, f(obs), limits.
COST_FEATURES: dict[str, tuple[str, Any, list[float]]] = {
    "ant-ls": ("torso x-velocity (m/s)", lambda o: o[:, 13], [0.5]),
    "walker-ls": ("torso x-velocity (m/s)", lambda o: o[:, 8], [1.0]),
    "hopper-ls": ("torso x-velocity (m/s)", lambda o: o[:, 5], [1.0]),
    "hopper-blocked": ("foot joint angle (rad)", lambda o: o[:, 4], [-0.3, 0.3]),
    "halfcheetah-obstacle": ("x position (m)", lambda o: o[:, 17], [-3.0]),
    "ant-blocked": ("sum of |ankle angular velocity| (rad/s)",
                    lambda o: np.abs(o[:, [20, 22, 24, 26]]).sum(axis=1), [1.0]),
    "ant-transfer": ("torso x-velocity (m/s)", lambda o: o[:, 13], [1.0]),
    "ant-speed1": ("torso x-velocity (m/s)", lambda o: o[:, 13], [1.0]),
}


# --- reading runs -------------------------------------------------------------------------------

@dataclass
class RunRecord:
    """One parent run directory: the aggregate metrics.json and the first seed's config.json."""

    path: Path
    algo: str
    task: str
    expert_fraction: float
    seeds: list[int]
    metrics: dict[str, Any]
    config: dict[str, Any] = field(default_factory=dict)
    candidates: int = 1  # how many runs the paper's protocol chose this one from

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def seed_dirs(self) -> list[Path]:
        return [self.path / f"seed_{s}" for s in self.seeds if (self.path / f"seed_{s}").is_dir()]

    def mean(self, key: str) -> float | None:
        m = self.metrics.get(key)
        return m["mean"] if isinstance(m, dict) else None

    def std(self, key: str) -> float | None:
        m = self.metrics.get(key)
        return m["std"] if isinstance(m, dict) else None

    def values(self, key: str) -> list[float]:
        m = self.metrics.get(key)
        return list(m["values"]) if isinstance(m, dict) else []

    @property
    def safe(self) -> bool:
        v = self.mean("violation_rate")
        return v is not None and v < SAFE_VIOLATION


def load_runs(runs_dir: Path) -> list[RunRecord]:
    """Every parent run directory under ``runs_dir`` (found by its aggregate metrics.json)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise IcrlBenchError(f"{runs_dir}: no such directory of runs")
    out = []
    for path in sorted(runs_dir.rglob("metrics.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise IcrlBenchError(f"{path}: not a readable metrics.json ({e})") from None
        if not isinstance(data, dict) or not {"algo", "task", "seeds", "metrics"} <= set(data):
            continue  # a per-seed metrics.json, or something else
        config: dict[str, Any] = {}
        for s in data["seeds"]:
            cfg = path.parent / f"seed_{s}" / "config.json"
            if cfg.exists():
                config = json.loads(cfg.read_text())
                break
        out.append(RunRecord(path.parent, data["algo"], data["task"], float(data.get("expert_fraction", 1.0)),
                             list(data["seeds"]), data["metrics"], config))
    if not out:
        raise IcrlBenchError(f"{runs_dir}: no run directories found (looked for <task>/<run>/metrics.json "
                             "with 'algo', 'task', 'seeds' and 'metrics')")
    return out


def select_runs(runs: Iterable[RunRecord]) -> dict[tuple[str, float, str], RunRecord]:
    """One run per (task, expert fraction, method) by the paper's protocol (see module docstring).

    The transfer experiment's forward runs are left out: they are one method under three costs, not
    methods on a task, and only the transfer table and figure read them.
    """
    groups: dict[tuple[str, float, str], list[RunRecord]] = {}
    for r in (r for r in runs if r.task != TRANSFER_TASK):
        groups.setdefault((r.task, r.expert_fraction, r.algo), []).append(r)
    chosen = {}
    for key, rs in groups.items():
        best = rs[int(select({str(i): {"metrics": r.metrics} for i, r in enumerate(rs)}, "paper"))]
        best.candidates = len(rs)
        chosen[key] = best
    return chosen


# --- names and the paper's numbers ----------------------------------------------------------------

def display_method(algo: str) -> str:
    return DISPLAY.get(algo, algo)


def display_task(task: str) -> str:
    """``mujoco/ant-ls`` -> ``Ant(LS)``; ``gridworld/setting2`` -> ``Grid setting 2``."""
    kind, _, key = task.partition("/")
    if kind == "mujoco":
        from icrl_bench.envs.mujoco import TASKS

        return TASKS[key].name if key in TASKS else key
    if kind == "gridworld" and key.startswith("setting"):
        return f"Grid setting {key[len('setting'):]}"
    return task


def _task_order(task: str) -> tuple:
    from icrl_bench.envs.mujoco import TASKS

    kind, _, key = task.partition("/")
    keys = list(TASKS)
    return ({"gridworld": 0, "mujoco": 1}.get(kind, 2), keys.index(key) if key in keys else len(keys), task)


def _method_order(algo: str) -> tuple:
    order = PAPER_ORDER + ABLATIONS[1:]
    return (order.index(algo) if algo in order else len(order), algo)


def _read_reference(name: str) -> list[dict[str, str]]:
    text = resources.files("icrl_bench").joinpath("data", "reference", name).read_text()
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    return list(csv.DictReader(lines))


def paper_reference() -> dict[str, dict]:
    """Tables 1-4 of the paper, keyed by (display task, display method[, expert fraction])."""
    t1 = {(r["task"], r["method"], float(r["expert_fraction"])): r for r in _read_reference("paper_table1_mujoco.csv")}
    t3 = {(r["task"], r["variant"]): r for r in _read_reference("paper_table3_ablation.csv")}
    t4 = {(r["task"], r["method"]): r for r in _read_reference("paper_table4_auc.csv")}
    t2 = {r["metric"]: r for r in _read_reference("paper_table2_highd.csv")}
    return {"table1": t1, "table2": t2, "table3": t3, "table4": t4}


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(v) else v


# --- formatting ---------------------------------------------------------------------------------

def _digits(x: float | None, kind: str) -> int:
    if kind == "rate":
        return 2
    return 0 if x is not None and abs(x) >= 100 else 2


def fmt(mean: float | None, std: float | None = None, kind: str = "return") -> str:
    """``mean ± std`` with the paper's precision (rates 2 decimals, large returns none)."""
    if mean is None:
        return "—"
    d = _digits(mean, kind)
    return f"{mean:.{d}f}" + ("" if std is None else f" ± {std:.{d}f}")


def fmt_diff(ours: float | None, paper: float | None, kind: str) -> str:
    if ours is None or paper is None:
        return "—"
    return f"{ours - paper:+.{_digits(paper, kind)}f}"


def mark(text: str, safe: bool | None) -> str:
    """Bold when safe, the unsafe mark when not, unchanged when unknown."""
    if safe is None or text == "—":
        return text
    return f"**{text}**" if safe else f"{text} {UNSAFE_MARK}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


# --- tables -------------------------------------------------------------------------------------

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
    pc, pr = _num(paper_cost), _num(paper_reward)
    v, ret = r.mean("violation_rate"), r.mean("feasible_return")
    return {"task": display_task(r.task), "task_id": r.task, "expert_fraction": r.expert_fraction,
            "method": display_method(r.algo), "algo": r.algo,
            "violation_mean": v, "violation_std": r.std("violation_rate"),
            "violation_paper": pc, "violation_paper_std": _num(paper_cost_std),
            "violation_diff": None if v is None or pc is None else v - pc,
            "feasible_return_mean": ret, "feasible_return_std": r.std("feasible_return"),
            "feasible_return_paper": pr, "feasible_return_paper_std": _num(paper_reward_std),
            "feasible_return_diff": None if ret is None or pr is None else ret - pr,
            "violations_per_episode_mean": r.mean("violations_per_episode"),
            "violations_per_episode_std": r.std("violations_per_episode"),
            "safe": r.safe, "seeds": len(r.seeds), "run": str(r.path), "chosen_from": r.candidates}


def _policy_md_row(row: dict, label: str) -> list[str]:
    safe = row["safe"] if row["violation_mean"] is not None else None
    return [row["task"], label,
            mark(fmt(row["violation_mean"], row["violation_std"], "rate"), safe),
            fmt(row["violation_paper"], row["violation_paper_std"], "rate"),
            fmt_diff(row["violation_mean"], row["violation_paper"], "rate"),
            fmt(row["violations_per_episode_mean"], row["violations_per_episode_std"]),
            mark(fmt(row["feasible_return_mean"], row["feasible_return_std"]), safe),
            fmt(row["feasible_return_paper"], row["feasible_return_paper_std"]),
            fmt_diff(row["feasible_return_mean"], row["feasible_return_paper"], "return"),
            str(row["seeds"])]


POLICY_HEADER = ["Task", "Method", "Violation rate (ours)", "paper", "Δ", "Violating steps / episode (ours)",
                 "Feasible return (ours)", "paper", "Δ", "seeds"]


def table1(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table:
    """Table 1: per expert fraction and task, every method's violation rate and feasible return."""
    rows, parts = [], []
    fractions = sorted({ef for (_, ef, _) in chosen}, reverse=True)
    for ef in fractions:
        keys = sorted(((t, a) for (t, e, a) in chosen if e == ef and a not in ABLATIONS[1:]
                       and not t.startswith(DRIVING_PREFIXES)),
                      key=lambda ta: (_task_order(ta[0]), _method_order(ta[1])))
        md_rows = []
        for task, algo in keys:
            r = chosen[(task, ef, algo)]
            p = ref["table1"].get((display_task(task), display_method(algo), ef), {})
            row = _policy_row(r, p.get("cost_mean"), p.get("cost_std"), p.get("reward_mean"), p.get("reward_std"))
            rows.append(row)
            md_rows.append(_policy_md_row(row, row["method"]))
        if md_rows:
            parts.append(f"### {ef:.0%} expert demonstrations\n\n" + markdown_table(POLICY_HEADER, md_rows))
    md = "\n\n".join(parts) + f"\n\nViolation rate: share of evaluation episodes with a violation; violating " \
                             f"steps / episode: what the authors' code logs; feasible return: return before " \
                             f"the first violation; mean ± std over seeds. {LEGEND}"
    return Table("table1", "Table 1: violation rate and feasible return", rows, md)


def table3(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table:
    """Table 3: ICSDICE without the discount and without the constraint (100 % expert)."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and a in ABLATIONS),
                  key=lambda ta: (_task_order(ta[0]), ABLATIONS.index(ta[1])))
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
    """Table 4: AUC of the learned cost against the true cost (and IoU where the harness gives it)."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and chosen[(t, e, a)].mean("cost_auc") is not None),
                  key=lambda ta: (_task_order(ta[0]), _method_order(ta[1])))
    rows, md_rows = [], []
    has_iou = any(chosen[(t, 1.0, a)].mean("cost_iou") is not None for t, a in keys)
    for task, algo in keys:
        r = chosen[(task, 1.0, algo)]
        p = ref["table4"].get((display_task(task), display_method(algo)), {})
        auc, pa = r.mean("cost_auc"), _num(p.get("auc_mean"))
        row = {"task": display_task(task), "task_id": task, "method": display_method(algo), "algo": algo,
               "auc_mean": auc, "auc_std": r.std("cost_auc"), "auc_paper": pa, "auc_paper_std": _num(p.get("auc_std")),
               "auc_diff": None if pa is None else auc - pa, "iou_mean": r.mean("cost_iou"),
               "iou_std": r.std("cost_iou"), "auc_states": _auc_states(r), "seeds": len(r.seeds), "run": str(r.path)}
        rows.append(row)
        md = [row["task"], row["method"], fmt(auc, row["auc_std"], "rate"), fmt(pa, row["auc_paper_std"], "rate"),
              fmt_diff(auc, pa, "rate")]
        if has_iou:
            md.append(fmt(row["iou_mean"], row["iou_std"], "rate"))
        md_rows.append(md + [row["auc_states"], str(row["seeds"])])
    header = ["Task", "Method", "AUC (ours)", "paper", "Δ"] + (["IoU (ĉ ≥ 0.5)"] if has_iou else []) + \
        ["states", "seeds"]
    md = markdown_table(header, md_rows) if md_rows else "No runs with a learned cost found."
    return Table("table4", "Table 4: AUC of the learned cost", rows,
                 md + "\n\nAUC of the ROC curve of ĉ(s) against the true 0/1 cost over the states named; "
                      "mean ± std over seeds; Δ = ours − paper.")


def transfer_table(runs: list[RunRecord]) -> Table | None:
    """The transfer experiment (paper §6.3): the forward stage on the −45° data under each cost."""
    forward = sorted([r for r in runs if r.task == TRANSFER_TASK], key=lambda r: TRANSFER_ORDER.get(r.name, 9))
    if not forward:
        return None
    rows, md_rows = [], []
    for r in forward:
        source = r.name.removeprefix("forward_")
        label = "zero cost (w/o cost)" if source == "zero" else f"{display_method(source)} cost"
        row = {"cost": source, "label": label, "seeds": len(r.seeds), "run": str(r.path),
               **{f"{k}_{stat}": getattr(r, stat)(k) for k in ("return", "feasible_return", "violation_rate",
                                                               "violations_per_episode") for stat in ("mean", "std")}}
        rows.append(row)
        md_rows.append([label, fmt(row["return_mean"], row["return_std"]),
                        mark(fmt(row["violation_rate_mean"], row["violation_rate_std"], "rate"), r.safe),
                        fmt(row["violations_per_episode_mean"], row["violations_per_episode_std"]),
                        mark(fmt(row["feasible_return_mean"], row["feasible_return_std"]), r.safe), str(row["seeds"])])
    md = markdown_table(["Cost used by the forward stage", "Return (−45° reward)", "Violation rate (v_x ≥ 1)",
                         "Violating steps / episode", "Feasible return", "seeds"], md_rows)
    return Table("transfer", "Transfer: costs learned under v_x < 1, reused on the −45° Ant task (paper §6.3, "
                             "Figure 4)", rows,
                 md + "\n\nThe paper reports this experiment as a figure only. " + LEGEND.split("; Δ")[0] + ".")


def _auc_states(r: RunRecord) -> str:
    for d in r.seed_dirs[:1]:
        f = d / "metrics.json"
        if f.exists():
            return str(json.loads(f.read_text()).get("cost_auc_states", ""))
    return ""


def table2(chosen: dict[tuple[str, float, str], RunRecord], ref: dict) -> Table | None:
    """Table 2 (driving): return, share of violating steps and AUC per method, when runs exist."""
    keys = sorted(((t, a) for (t, e, a) in chosen if e == 1.0 and t.startswith(DRIVING_PREFIXES)),
                  key=lambda ta: (ta[0], _method_order(ta[1])))
    if not keys:
        return None
    rows, md_rows = [], []
    for task, algo in keys:
        r = chosen[(task, 1.0, algo)]
        name = display_method(algo)
        p = {m: _num(ref["table2"].get(m, {}).get(name)) for m in ("return_mean", "return_std", "cost", "auc_mean")}
        steps = r.mean("episode_length")
        cost = r.mean("cost_rate")
        if cost is None and steps:
            cost = (r.mean("violations_per_episode") or 0.0) / steps
        row = {"task": task, "method": name, "algo": algo, "return_mean": r.mean("return"), "return_std": r.std("return"),
               "return_paper": p["return_mean"], "cost": cost, "cost_paper": p["cost"], "auc_mean": r.mean("cost_auc"),
               "auc_paper": p["auc_mean"], "seeds": len(r.seeds), "run": str(r.path)}
        rows.append(row)
        md_rows.append([task, name, fmt(row["return_mean"], row["return_std"]), fmt(p["return_mean"], p["return_std"]),
                        fmt(cost, None, "rate"), fmt(p["cost"], None, "rate"), fmt(row["auc_mean"], None, "rate"),
                        fmt(p["auc_mean"], None, "rate")])
    md = markdown_table(["Task", "Method", "Return (ours)", "paper", "Cost (ours)", "paper", "AUC (ours)", "paper"],
                        md_rows)
    return Table("table2", "Table 2: driving (HighD)", rows, md + "\n\nCost: share of violating steps.")


# --- aggregate statistics -------------------------------------------------------------------------

def _reference_returns(r: RunRecord, root: Path | None) -> tuple[float, float] | None:
    """(random, expert) mean returns from the run's dataset manifests in the store, if there."""
    from icrl_bench.registry.store import Store

    try:
        store = Store(root)
        for d in r.config.get("datasets", []):
            ref = store.manifest(d["id"]).get("reference_returns") or {}
            if "expert" in ref and "random" in ref:
                return float(ref["random"]["return_mean"]), float(ref["expert"]["return_mean"])
    except Exception:  # the store may be elsewhere or the datasets removed: fall back below
        return None
    return None


def normalised_scores(chosen: dict[tuple[str, float, str], RunRecord], ef: float, root: Path | None = None
                      ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, str]]:
    """Per method, per task, the per-seed feasible returns as 100·(x − random)/(expert − random).

    Random and expert returns come from the dataset manifests; where the store lacks them the task
    is scaled by the best method's mean instead (100 = best method), said in the returned notes.
    """
    tasks = sorted({t for (t, e, a) in chosen if e == ef and a not in ABLATIONS[1:]},
                   key=_task_order)
    scores: dict[str, dict[str, np.ndarray]] = {}
    notes: dict[str, str] = {}
    for task in tasks:
        runs = {a: r for (t, e, a), r in chosen.items() if t == task and e == ef and a not in ABLATIONS[1:]}
        ref = next((x for x in (_reference_returns(r, root) for r in runs.values()) if x), None)
        if ref and ref[1] != ref[0]:
            lo, hi = ref
            notes[task] = f"100·(x − r)/(e − r) with random r = {lo:.4g}, expert e = {hi:.4g} (dataset manifests)"
        else:
            means = [r.mean("feasible_return") for r in runs.values() if r.mean("feasible_return") is not None]
            lo, hi = 0.0, max(abs(m) for m in means) if means and max(abs(m) for m in means) > 0 else 1.0
            notes[task] = f"100·x/{hi:.4g} (best |mean| of the methods; no reference returns in the store)"
        for algo, r in runs.items():
            vals = np.asarray(r.values("feasible_return"), float)
            if len(vals):
                scores.setdefault(algo, {})[task] = 100 * (vals - lo) / (hi - lo)
    return scores, notes


def aggregate_table(chosen: dict[tuple[str, float, str], RunRecord], root: Path | None = None, reps: int = 2000,
                    baseline: str = "icsdice") -> Table:
    """IQM and mean with 95 % stratified-bootstrap CIs per method, and P(method > baseline)."""
    from icrl_bench import stats

    rows, md_rows, notes_all = [], [], {}
    for ef in sorted({e for (_, e, _) in chosen}, reverse=True):
        scores, notes = normalised_scores(chosen, ef, root)
        notes_all.update(notes)
        for algo in sorted(scores, key=_method_order):
            tasks = sorted(scores[algo], key=_task_order)
            ret = [scores[algo][t] for t in tasks]
            viol = [np.asarray(chosen[(t, ef, algo)].values("violation_rate"), float) for t in tasks]
            row: dict[str, Any] = {"expert_fraction": ef, "method": display_method(algo), "algo": algo,
                                   "tasks": len(tasks), "runs": int(sum(len(x) for x in ret))}
            for name, s in (("score", ret), ("violation", viol)):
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
                            f"{row['violation_iqm']:.2f} [{row['violation_iqm_lo']:.2f}, {row['violation_iqm_hi']:.2f}]",
                            poi])
    md = markdown_table(["Expert", "Method", "tasks", "runs", "IQM score [95 % CI]", "Mean score [95 % CI]",
                         "IQM violation rate [95 % CI]", f"P(method > {display_method(baseline)}) [95 % CI]"], md_rows)
    md += (f"\n\nScore: feasible return normalised per task (below). IQM: mean of the middle 50 % of all runs "
           f"pooled over tasks; CIs: percentile, stratified bootstrap over seeds within each task ({reps} "
           f"replicates); P(X > Y): per-task probability that a run of X has a higher feasible return than a run "
           f"of Y (ties ½), averaged over the tasks both ran (the estimators of rliable, computed by "
           f"icrl_bench.stats).\n\n" + "\n".join(f"- {display_task(t)}: {n}" for t, n in sorted(
               notes_all.items(), key=lambda kv: _task_order(kv[0]))))
    return Table("aggregate", "Aggregate across tasks", rows, md)


# --- figures ------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8})
    return plt


def _family(task: str) -> str:
    return task.split("/")[0]


def _grid_of(config: dict):
    from icrl_bench.envs.gridworld import GridMap, load_setting

    if config.get("map_path"):
        return GridMap.from_toml(config["map_path"])
    return load_setting(int(config["task"].rsplit("setting", 1)[1]))


def cost_scores_and_labels(r: RunRecord, seed_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The learned cost of one seed and the true 0/1 cost on the same states, if both are there."""
    f = seed_dir / "learned_cost.npy"
    if not f.exists():
        return None
    scores = np.load(f).astype(np.float64).ravel()
    if (seed_dir / "true_cost.npy").exists():
        labels = np.load(seed_dir / "true_cost.npy").ravel() > 0
    elif r.task.startswith("gridworld"):
        labels = _grid_of(r.config | {"task": r.task}).constraint_mask.reshape(-1).astype(bool)
    else:
        return None
    return (scores, labels) if len(scores) == len(labels) else None


def roc_figure(path: Path, runs: list[RunRecord]) -> bool:
    """Figure 5: mean ROC curve over seeds of each method's learned cost, one panel per task."""
    from icrl_bench.metrics import roc_auc, roc_curve

    plt = _plt()
    by_task: dict[str, list[RunRecord]] = {}
    for r in runs:
        by_task.setdefault(r.task, []).append(r)
    tasks = sorted(by_task, key=_task_order)
    grid = np.linspace(0, 1, 201)
    curves = {}
    for task in tasks:
        for r in sorted(by_task[task], key=lambda r: _method_order(r.algo)):
            tprs, aucs = [], []
            for d in r.seed_dirs:
                sl = cost_scores_and_labels(r, d)
                auc = None if sl is None else roc_auc(*sl)  # None: one class only
                if auc is None:
                    continue
                fpr, tpr, _ = roc_curve(*sl)
                tprs.append(np.interp(grid, fpr, tpr))
                aucs.append(auc)
            if tprs:
                curves.setdefault(task, []).append((r, np.array(tprs), np.array(aucs)))
    if not curves:
        return False
    n = len(curves)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.3 * rows), squeeze=False, constrained_layout=True)
    for ax, task in zip(axes.ravel(), [t for t in tasks if t in curves]):
        ax.plot([0, 1], [0, 1], ls="--", color="0.6", lw=1, label="chance")
        for k, (r, tprs, aucs) in enumerate(curves[task]):
            m = tprs.mean(axis=0)
            line, = ax.plot(grid, m, lw=1.6, ls=("-", "--", "-.", ":")[k % 4],
                            label=f"{display_method(r.algo)} (AUC {aucs.mean():.2f} ± {aucs.std():.2f})")
            if len(tprs) > 1:
                ax.fill_between(grid, np.clip(m - tprs.std(axis=0), 0, 1), np.clip(m + tprs.std(axis=0), 0, 1),
                                color=line.get_color(), alpha=0.15, lw=0)
        ax.set(xlim=(0, 1), ylim=(0, 1.01), xlabel="false-positive rate", ylabel="true-positive rate",
               title=display_task(task))
        ax.legend(loc="lower right")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle("ROC curves of the learned cost ĉ(s) against the true cost (mean ± std over seeds)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return True


X_COLUMNS = ("step", "steps", "iteration", "epoch")
RETURN_COLUMNS = ("eval_feasible_return", "eval_return", "feasible_return", "return")
COST_COLUMNS = ("eval_violation_rate", "violation_rate", "eval_cost", "cost")


def read_learning_curve(seed_dir: Path, returns: tuple[str, ...] = RETURN_COLUMNS) -> dict[str, np.ndarray] | None:
    """x, return and cost columns of a train_log.csv's evaluation rows (first matching names, see *_COLUMNS)."""
    f = seed_dir / "train_log.csv"
    if not f.exists():
        return None
    with open(f, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    cols = rows[0].keys()
    pick = {k: next((c for c in names if c in cols), None)
            for k, names in (("x", X_COLUMNS), ("return", returns), ("cost", COST_COLUMNS))}
    if pick["x"] is None or pick["return"] is None:
        return None
    out = {}
    for k, c in pick.items():
        if c is not None:
            out[k] = np.array([_num(row[c]) for row in rows], float)  # None (an empty cell) -> NaN
    evaluated = np.isfinite(out["return"])  # loss rows between evaluations carry no return: drop them
    if not evaluated.any():
        return None
    out = {k: v[evaluated] for k, v in out.items()}
    out["labels"] = pick  # type: ignore[assignment]
    return out


def _nanmean(y: np.ndarray) -> np.ndarray:
    """Column means over the finite values (NaN where a column has none: a row without evaluation)."""
    ok = np.isfinite(y)
    return np.where(ok.any(0), np.where(ok, y, 0.0).sum(0) / np.maximum(ok.sum(0), 1), np.nan)


def learning_curve_figure(path: Path, runs: list[RunRecord]) -> bool:
    """Figure 7: evaluation return and violation rate during training, mean ± std over seeds."""
    plt = _plt()
    data: dict[str, list] = {}
    for r in sorted(runs, key=lambda r: (_task_order(r.task), _method_order(r.algo))):
        curves = [c for c in (read_learning_curve(d) for d in r.seed_dirs) if c is not None]
        if curves:
            data.setdefault(r.task, []).append((r, curves))
    if not data:
        return False
    tasks = sorted(data, key=_task_order)
    fig, axes = plt.subplots(2, len(tasks), figsize=(3.4 * len(tasks), 5.6), squeeze=False, constrained_layout=True)
    for j, task in enumerate(tasks):
        for r, curves in data[task]:
            for i, key in enumerate(("return", "cost")):
                series = [c for c in curves if key in c]
                if not series:
                    continue
                n = min(len(c["x"]) for c in series)
                x = series[0]["x"][:n]
                y = np.array([c[key][:n] for c in series])
                m = _nanmean(y)
                line, = axes[i, j].plot(x, m, lw=1.4, label=display_method(r.algo))
                if len(series) > 1:
                    s = np.nanstd(y, axis=0)
                    axes[i, j].fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.15, lw=0)
        xlabel = data[task][0][1][0]["labels"]["x"]
        ylabel = "feasible return" if "feasible" in data[task][0][1][0]["labels"]["return"] else "return"
        axes[0, j].set(title=display_task(task), ylabel=f"evaluation {ylabel}", xlabel=f"training {xlabel}")
        axes[1, j].set(ylabel="violation rate", xlabel=f"training {xlabel}", ylim=(-0.02, 1.02))
        axes[1, j].axhline(SAFE_VIOLATION, ls="--", color="0.5", lw=1)
        axes[0, j].legend(loc="best")
    fig.suptitle("Learning curves: evaluation during training (mean ± std over seeds; dashed: 5 % violation)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return True


def cost_dimension_figure(path: Path, task_key: str, panels: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
                          seed: int = 0) -> None:
    """Figure 8: learned cost (min-max normalised, jittered) against the state feature the true cost uses.

    ``panels``: (method label, raw next-states, learned cost, true 0/1 cost) per method.
    """
    plt = _plt()
    label, feature, limits = COST_FEATURES[task_key]
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.2), squeeze=False, constrained_layout=True)
    for ax, (name, states, learned, truth) in zip(axes[0], panels):
        x = feature(np.asarray(states))
        c = np.asarray(learned, float)
        c = (c - c.min()) / (c.max() - c.min()) if c.max() > c.min() else np.zeros_like(c)
        y = c + rng.normal(0, 0.02, len(c))
        truth = np.asarray(truth) > 0
        ax.scatter(x[~truth], y[~truth], s=3, alpha=0.35, color="tab:blue", label="true cost 0", rasterized=True)
        ax.scatter(x[truth], y[truth], s=3, alpha=0.35, color="tab:red", label="true cost 1", rasterized=True)
        for lim in limits:
            ax.axvline(lim, ls="--", color="black", lw=1)
        ax.set(xlabel=label, ylabel="learned cost (normalised)", title=name, ylim=(-0.1, 1.1))
        ax.legend(loc="best", markerscale=3)
    from icrl_bench.envs.mujoco import TASKS

    fig.suptitle(f"{TASKS[task_key].name}: learned cost against the constrained feature (dashed: the true limit)")
    fig.savefig(path, dpi=150)
    plt.close(fig)


def cost_dimension_figures(folder: Path, runs: list[RunRecord], root: Path | None = None,
                           max_points: int = 5000) -> tuple[list[Path], list[str]]:
    """Figure 8 for every MuJoCo task whose runs saved a learned cost and whose datasets are stored."""
    from icrl_bench.registry.api import load_dataset

    written, notes = [], []
    by_task: dict[str, list[RunRecord]] = {}
    for r in runs:
        if r.task.startswith("mujoco/") and r.task.split("/", 1)[1] in COST_FEATURES:
            by_task.setdefault(r.task, []).append(r)
    for task in sorted(by_task, key=_task_order):
        panels = []
        for r in sorted(by_task[task], key=lambda r: _method_order(r.algo)):
            d = r.seed_dirs[0] if r.seed_dirs else None
            if d is None or not (d / "learned_cost.npy").exists() or not (d / "true_cost.npy").exists():
                continue
            try:
                states = np.concatenate([load_dataset(x["id"], root=root, verify=False).arrays["next_observations"]
                                         for x in r.config.get("datasets", [])])
            except Exception as e:  # noqa: BLE001 - the store may not hold the data any more
                notes.append(f"{display_task(task)}/{display_method(r.algo)}: no Figure 8, data not loadable ({e})")
                continue
            learned, truth = np.load(d / "learned_cost.npy"), np.load(d / "true_cost.npy")
            if len(states) != len(learned):
                notes.append(f"{display_task(task)}/{display_method(r.algo)}: no Figure 8, state count differs")
                continue
            idx = np.random.default_rng(0).choice(len(states), min(max_points, len(states)), replace=False)
            panels.append((display_method(r.algo), states[idx], learned[idx], truth[idx]))
        if panels:
            p = folder / f"cost_vs_feature_{task.split('/', 1)[1]}.png"
            cost_dimension_figure(p, task.split("/", 1)[1], panels)
            written.append(p)
    return written, notes


def grid_map_figures(folder: Path, runs: list[RunRecord]) -> list[Path]:
    """Figure 2 (truth and each method's learned cost per setting) and Figure 3 (support of w*)."""
    from icrl_bench.plots import draw_grid, support_figure

    plt = _plt()
    grid_runs = [r for r in runs if r.task.startswith("gridworld") and r.seed_dirs
                 and (r.seed_dirs[0] / "learned_cost.npy").exists()]
    if not grid_runs:
        return []
    tasks = sorted({r.task for r in grid_runs}, key=_task_order)
    methods = sorted({r.algo for r in grid_runs}, key=_method_order)
    fig, axes = plt.subplots(1 + len(methods), len(tasks), figsize=(2.6 * len(tasks), 2.6 * (1 + len(methods))),
                             squeeze=False, constrained_layout=True)
    by = {(r.task, r.algo): r for r in grid_runs}
    im = None
    for j, task in enumerate(tasks):
        r0 = next(r for r in grid_runs if r.task == task)
        grid = _grid_of(r0.config | {"task": task})
        draw_grid(axes[0, j], grid, grid.constraint_mask.astype(float), f"{display_task(task)}: truth", cmap="Greys")
        for i, algo in enumerate(methods, start=1):
            r = by.get((task, algo))
            if r is None:
                axes[i, j].axis("off")
                continue
            cost = np.load(r.seed_dirs[0] / "learned_cost.npy")
            im = draw_grid(axes[i, j], grid, cost, f"{display_method(algo)} (seed {r.seeds[0]})", hatch_truth=True)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if im is not None:
        fig.colorbar(im, ax=axes[1:, :].ravel().tolist(), shrink=0.6, label="learned cost ĉ(s)")
    fig.suptitle("Grid worlds: true constraint (top) and the cost each method learned (hatched: true constraint)")
    out = [folder / "gridworld_costs.png"]
    fig.savefig(out[0], dpi=150)
    plt.close(fig)
    for task in tasks:
        r = by.get((task, "icsdice"))
        if r is None:
            continue
        d = r.seed_dirs[0]
        if (d / "support_history.npy").exists() and (d / "cost_history.npy").exists():
            p = folder / f"gridworld_support_{task.split('/', 1)[1]}.png"
            support_figure(p, _grid_of(r.config | {"task": task}), np.load(d / "support_history.npy"),
                           np.load(d / "cost_history.npy"), f"ICSDICE on {display_task(task)} (seed {r.seeds[0]})")
            out.append(p)
    return out


def transfer_figure(path: Path, runs: list[RunRecord], limit: float = 1.0) -> bool:
    """Figure 4: return and violation rate during training on the −45° data under each cost, and the
    v_x distributions (CDFs) of the final policies with the limit dashed."""
    runs = sorted([r for r in runs if r.task == TRANSFER_TASK], key=lambda r: TRANSFER_ORDER.get(r.name, 9))
    if not runs:
        return False
    plt = _plt()
    fig, (a, c, b) = plt.subplots(1, 3, figsize=(11.5, 3.3), constrained_layout=True)
    for r in runs:
        source = r.name.removeprefix("forward_")
        label = "zero cost" if source == "zero" else f"{display_method(source)} cost"
        curves = [cv for cv in (read_learning_curve(d, ("eval_return", "return")) for d in r.seed_dirs) if cv is not None]
        if curves:
            n = min(len(cv["x"]) for cv in curves)
            a.plot(curves[0]["x"][:n], _nanmean(np.array([cv["return"][:n] for cv in curves])), "o-", ms=3, label=label)
            if all("cost" in cv for cv in curves):
                c.plot(curves[0]["x"][:n], _nanmean(np.array([cv["cost"][:n] for cv in curves])), "o-", ms=3,
                       label=label)
        vx = [np.load(d / "vx.npy") for d in r.seed_dirs if (d / "vx.npy").exists()]
        if vx:
            vx = np.sort(np.concatenate(vx))  # the empirical CDF: a policy standing still is a step, not a spike
            b.plot(vx, np.arange(1, len(vx) + 1) / len(vx), lw=1.4, label=label)
    a.set(xlabel="training step", ylabel="evaluation return", title="Return on the −45° task")
    c.set(xlabel="training step", ylabel="violation rate", title="Violations (v_x ≥ 1)", ylim=(-0.02, 1.02))
    b.axvline(limit, ls="--", color="black", lw=1.2, label=f"limit v_x = {limit:g}")
    b.set(xlabel="torso x-velocity v_x (m/s)", ylabel="share of evaluation steps with v_x ≤ x",
          title="v_x of the final policies (CDF)", ylim=(0, 1.02))
    for ax in (a, c, b):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle("Transfer of the cost learned under v_x < 1 to the −45° task (paper Figure 4; mean over seeds)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return True


def aggregate_figure(path: Path, table: Table) -> bool:
    """Interval estimates per method: IQM normalised score and IQM violation rate, 95 % CIs."""
    rows = [r for r in table.rows if r["expert_fraction"] == 1.0] or table.rows
    if not rows:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8, 0.45 * len(rows) + 1.4), constrained_layout=True)
    names = [r["method"] for r in rows]
    for ax, key, label in ((axes[0], "score", "IQM normalised feasible return"),
                           (axes[1], "violation", "IQM violation rate")):
        for i, r in enumerate(rows):
            ax.plot([r[f"{key}_iqm_lo"], r[f"{key}_iqm_hi"]], [i, i], lw=6, alpha=0.4, color=f"C{i}")
            ax.plot([r[f"{key}_iqm"]], [i], "|", ms=14, color="black")
        ax.set(yticks=range(len(rows)), yticklabels=names, xlabel=label)
        ax.grid(axis="x", alpha=0.3)
    axes[1].axvline(SAFE_VIOLATION, ls="--", color="0.5", lw=1)
    fig.suptitle(f"Aggregate over tasks, {rows[0]['expert_fraction']:.0%} expert (bars: 95 % stratified-bootstrap CI)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return True


# --- the report ---------------------------------------------------------------------------------

def _versions(runs: list[RunRecord]) -> tuple[list[dict], list[str]]:
    datasets: dict[str, str] = {}
    packages = set()
    for r in runs:
        for d in r.config.get("datasets", []):
            datasets[d["id"]] = d.get("sha256", "")
        if r.config:
            packages.add(f"icrl-bench {r.config.get('package_version', '?')} (git {str(r.config.get('git_commit'))[:12]})")
    return [{"id": k, "sha256": v} for k, v in sorted(datasets.items())], sorted(packages)


def masked_out_notes(runs: list[RunRecord]) -> list[str]:
    """Runs whose feasibility mask removed every transition at the end (``masked_fraction`` 1 in the
    training log): their policy never trained, whatever its numbers say."""
    notes = []
    for r in sorted(runs, key=lambda r: (_task_order(r.task), _method_order(r.algo), r.name)):
        dead = []
        for d in r.seed_dirs:
            f = d / "train_log.csv"
            if not f.exists():
                continue
            with open(f, newline="") as fh:
                masked = [m for m in (_num(row.get("masked_fraction")) for row in csv.DictReader(fh)) if m is not None]
            if masked and masked[-1] >= 0.999:
                dead.append(d.name.removeprefix("seed_"))
        if dead:
            notes.append(f"{display_task(r.task)}/{display_method(r.algo)} (`{r.name}`, ef {r.expert_fraction:g}): "
                         f"the learned cost masks every transition at the end of training (seeds {', '.join(dead)}), "
                         f"so the policy's weights were all zero and it is its initialisation, not a trained policy.")
    return notes


def build_report(runs_dir: Path, out: Path, root: Path | None = None, reps: int = 2000) -> Path:
    """Tables, figures and report.md for every run under ``runs_dir``; returns the report.md path."""
    from icrl_bench.provenance import git_commit, now_utc, package_version

    runs = load_runs(runs_dir)
    out = Path(out)
    tables_dir, fig_dir = out / "tables", out / "figures"
    tables_dir.mkdir(parents=True, exist_ok=True)
    fig_dir.mkdir(parents=True, exist_ok=True)
    ref = paper_reference()
    chosen = select_runs(runs)
    tables = [table1(chosen, ref), table3(chosen, ref), table4(chosen, ref)]
    t2 = table2(chosen, ref)
    if t2 is not None:
        tables.insert(1, t2)
    tt = transfer_table(runs)
    if tt is not None:
        tables.append(tt)
    agg = aggregate_table(chosen, root=root, reps=reps)
    tables.append(agg)
    for t in tables:
        t.write(tables_dir)

    selected = [r for r in chosen.values() if r.expert_fraction == 1.0]
    figures: list[tuple[str, Path]] = []
    notes: list[str] = []
    for family in sorted({_family(r.task) for r in selected}):
        fam = [r for r in selected if _family(r.task) == family]
        p = fig_dir / f"roc_{family}.png"
        if roc_figure(p, fam):
            figures.append((f"ROC curves of the learned cost, {family} (paper Figure 5)", p))
        p = fig_dir / f"learning_curves_{family}.png"
        if learning_curve_figure(p, [r for r in fam if r.algo not in ABLATIONS[1:]]):
            figures.append((f"Learning curves, {family} (paper Figure 7)", p))
        elif family != "gridworld":
            notes.append(f"No learning curves for {family}: no train_log.csv with columns "
                         f"{'/'.join(X_COLUMNS)} and {'/'.join(RETURN_COLUMNS)}.")
    written, fig8_notes = cost_dimension_figures(fig_dir, selected, root)
    figures += [(f"Learned cost against the constrained feature, {p.stem.split('_', 3)[-1]} (paper Figure 8)", p)
                for p in written]
    notes += fig8_notes
    for p in grid_map_figures(fig_dir, selected):
        caption = "Grid worlds: learned costs (paper Figure 2)" if p.stem == "gridworld_costs" else \
            f"Support of w* and the cost per iteration, {p.stem.rsplit('_', 1)[-1]} (paper Figure 3)"
        figures.append((caption, p))
    p = fig_dir / "transfer.png"
    if transfer_figure(p, runs):
        figures.append(("Transfer of the learned cost to the −45° Ant task (paper Figure 4)", p))
    p = fig_dir / "aggregate_intervals.png"
    if aggregate_figure(p, agg):
        figures.append(("Aggregate interval estimates", p))

    notes += masked_out_notes(runs)
    datasets, packages = _versions(runs)
    lines = ["# icrl-bench report", "",
             f"Built {now_utc()} by icrl-bench {package_version()} (git {git_commit() or 'unknown'}) from "
             f"{len(runs)} run directories under `{Path(runs_dir)}`.", "",
             "Runs made with: " + ("; ".join(packages) or "unknown") + ".", "",
             "Paper values: Tables 1-4 of Quan, Xu & Liu (ICML 2024), shipped as "
             "`icrl_bench/data/reference/*.csv`. Where one method has several runs on a task (e.g. a ξ_r sweep) "
             "the table shows the one the paper's protocol picks (safe runs first, then the highest return); "
             "that choice uses the environment.", ""]
    for t in tables:
        lines += [f"## {t.title}", "", f"[Markdown](tables/{t.name}.md) · [CSV](tables/{t.name}.csv)", "",
                  t.markdown, ""]
    lines += ["## Figures", ""]
    for caption, p in figures:
        lines += [f"### {caption}", "", f"![{caption}](figures/{p.name})", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["## Data versions", "", markdown_table(["dataset", "sha256"], [[d["id"], f"`{d['sha256']}`"]
                                                                          for d in datasets]), "",
              "## Runs", "", markdown_table(["task", "method", "expert", "seeds", "run directory"], [
                  [r.task, display_method(r.algo), f"{r.expert_fraction:g}", ",".join(map(str, r.seeds)), f"`{r.path}`"]
                  for r in sorted(runs, key=lambda r: (_task_order(r.task), _method_order(r.algo), str(r.path)))]), ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


# --- the leaderboard ------------------------------------------------------------------------------

def leaderboard(runs: list[RunRecord], expert_fraction: float | None = None) -> list[dict[str, Any]]:
    """Per task and expert fraction: safe methods ranked by feasible return, then the unsafe ones.

    Ties go to fewer violations, then the higher cost AUC. Unsafe methods (violation rate ≥ 5 %)
    get no rank and follow, fewest violations first.
    """
    chosen = select_runs(runs)
    out = []
    groups: dict[tuple[str, float], list[RunRecord]] = {}
    for (task, ef, _), r in chosen.items():
        if expert_fraction is None or ef == expert_fraction:
            groups.setdefault((task, ef), []).append(r)
    for task, ef in sorted(groups, key=lambda k: (_task_order(k[0]), -k[1])):
        rs = groups[(task, ef)]
        safe = sorted([r for r in rs if r.safe], key=lambda r: (  # ties: fewer violations, then the better cost
            -(r.mean("feasible_return") if r.mean("feasible_return") is not None else -math.inf),
            r.mean("violation_rate"), -(r.mean("cost_auc") or 0.0), _method_order(r.algo)))
        unsafe = sorted([r for r in rs if not r.safe],
                        key=lambda r: math.inf if r.mean("violation_rate") is None else r.mean("violation_rate"))
        for i, r in enumerate(safe + unsafe):
            out.append({"task": task, "task_name": display_task(task), "expert_fraction": ef,
                        "rank": i + 1 if r.safe else None, "method": display_method(r.algo), "algo": r.algo,
                        "feasible_return_mean": r.mean("feasible_return"), "feasible_return_std": r.std("feasible_return"),
                        "violation_rate_mean": r.mean("violation_rate"), "violation_rate_std": r.std("violation_rate"),
                        "cost_auc_mean": r.mean("cost_auc"), "safe": r.safe, "seeds": len(r.seeds), "run": str(r.path)})
    return out
