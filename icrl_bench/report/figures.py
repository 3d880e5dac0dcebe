"""The report's figures: ROC curves (paper Figure 5), learning curves (Figure 7), the learned cost
against the constrained feature (Figure 8), the transfer (Figure 4), the top-cost images (Figure 6)
and aggregate intervals; the grid worlds' maps (Figures 2-3) are :mod:`icrl_bench.report.grid_figures`.

Each figure function writes one PNG and returns its matplotlib ``Figure`` (closed), or None when
the runs hold nothing to draw. To add a figure, write one such function and list it in
:func:`icrl_bench.report.build.build_report`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from icrl_bench.envs.mujoco import TASKS, TRANSFER_TARGET
from icrl_bench.metrics import roc_auc, roc_curve
from icrl_bench.names import display_method, display_task, method_order, task_order
from icrl_bench.report.paper import num
from icrl_bench.report.plotting import plt, suptitle
from icrl_bench.rundir import (EVAL_FEATURE, FEATURE_ROWS, FEATURE_VALUES, LEARNED_COST, TOP_COST_IMAGES,
                               TOP_COST_VALUES, TRUE_COST, SeedDir)
from icrl_bench.runs import SAFE_VIOLATION, RunRecord, grid_map, transfer_runs

def family(task: str) -> str:
    """A task's namespace (``gridworld``, ``mujoco``, ...): one figure per family."""
    return task.split("/")[0]


def cost_scores_and_labels(r: RunRecord, d: SeedDir) -> tuple[np.ndarray, np.ndarray] | None:
    """The learned cost of one seed and the true 0/1 cost on the same states, if both are there."""
    learned, truth = d.array(LEARNED_COST), d.array(TRUE_COST)
    if learned is None:
        return None
    scores = learned.astype(np.float64).ravel()
    if truth is not None:
        labels = truth.ravel() > 0
    elif r.task.startswith("gridworld"):
        labels = grid_map(r.config, r.task).constraint_mask.reshape(-1).astype(bool)
    else:
        return None
    return (scores, labels) if len(scores) == len(labels) else None


def roc_figure(path: Path, runs: list[RunRecord]) -> Figure | None:
    """Figure 5: mean ROC curve over seeds of each method's learned cost, one panel per task."""
    by_task: dict[str, list[RunRecord]] = {}
    for r in runs:
        by_task.setdefault(r.task, []).append(r)
    tasks = sorted(by_task, key=task_order)
    grid = np.linspace(0, 1, 201)
    curves = {}
    for task in tasks:
        for r in sorted(by_task[task], key=lambda r: method_order(r.algo)):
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
        return None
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
    suptitle(fig, "ROC curves of the learned cost ĉ(s) against the true cost (mean ± std over seeds)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


X_COLUMNS = ("step", "steps", "iteration", "epoch")
RETURN_COLUMNS = ("eval_feasible_return", "eval_return", "feasible_return", "return")
COST_COLUMNS = ("eval_violation_rate", "violation_rate", "eval_cost", "cost")


def read_learning_curve(seed: SeedDir, returns: tuple[str, ...] = RETURN_COLUMNS) -> dict[str, np.ndarray] | None:
    """x, return and cost columns of a seed's training log's evaluation rows (first matching names, see *_COLUMNS)."""
    rows = seed.train_log()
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
            out[k] = np.array([num(row[c]) for row in rows], float)  # None (an empty cell) -> NaN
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


def learning_curve_figure(path: Path, runs: list[RunRecord]) -> Figure | None:
    """Figure 7: evaluation return and violation rate during training, mean ± std over seeds."""
    data: dict[str, list] = {}
    for r in sorted(runs, key=lambda r: (task_order(r.task), method_order(r.algo))):
        curves = [c for c in (read_learning_curve(d) for d in r.seed_dirs) if c is not None]
        if curves:
            data.setdefault(r.task, []).append((r, curves))
    if not data:
        return None
    tasks = sorted(data, key=task_order)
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
    suptitle(fig, "Learning curves: evaluation during training (mean ± std over seeds; dashed: 5 % violation)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def read_support(d: SeedDir) -> dict[str, np.ndarray] | None:
    """Per cost update of one seed (its training log): period and the support shares of d*_k."""
    rows = [r for r in d.train_log() or [] if num(r.get("support_unlabelled")) is not None]
    if not rows:
        return None
    return {k: np.array([num(r.get(k)) for r in rows], float) for k in ("period", "support_unlabelled", "support_expert")}


def support_per_period_figure(path: Path, runs: list[RunRecord]) -> Figure | None:
    """The share of the unlabelled (solid) and of the labelled-expert (dashed) transitions in the support
    of each period's superior distribution, per task and method (mean over seeds): a support that
    covers most of the data is a value function that has not converged."""
    data: dict[str, list] = {}
    for r in sorted(runs, key=lambda r: (task_order(r.task), method_order(r.algo))):
        curves = [c for c in (read_support(d) for d in r.seed_dirs) if c is not None]
        if curves:
            data.setdefault(r.task, []).append((r, curves))
    if not data:
        return None
    tasks = sorted(data, key=task_order)
    fig, axes = plt.subplots(1, len(tasks), figsize=(max(6.0, 3.4 * len(tasks)), 3.4), squeeze=False,
                             constrained_layout=True)
    for ax, task in zip(axes[0], tasks):
        ax.xaxis.get_major_locator().set_params(integer=True)
        for k, (r, curves) in enumerate(data[task]):
            n = min(len(c["period"]) for c in curves)
            x = curves[0]["period"][:n]
            line, = ax.plot(x, np.mean([c["support_unlabelled"][:n] for c in curves], axis=0), "o-", ms=3,
                            label=display_method(r.algo))
            ax.plot(x, np.mean([c["support_expert"][:n] for c in curves], axis=0), "o--", ms=3, color=line.get_color())
        ax.axhline(0.5, ls=":", color="0.5", lw=1)
        ax.set(title=display_task(task), xlabel="period (cost update)", ylabel="share in the support of d*_k",
               ylim=(-0.02, 1.02))
        ax.legend(loc="best")
    suptitle(fig, "Support of d*_k per period: unlabelled (solid), expert (dashed)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def cost_dimension_figure(path: Path, task_key: str, panels: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
                          seed: int = 0) -> Figure:
    """Figure 8: learned cost (min-max normalised, jittered) against the state feature the true cost uses.

    ``panels``: (method label, the constrained feature of the next-states, learned cost, true 0/1 cost) per method.
    """
    constraint = TASKS[task_key].constraint
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.2), squeeze=False, constrained_layout=True)
    for ax, (name, feature, learned, truth) in zip(axes[0], panels):
        x = np.asarray(feature, float)
        c = np.asarray(learned, float)
        c = (c - c.min()) / (c.max() - c.min()) if c.max() > c.min() else np.zeros_like(c)
        y = c + rng.normal(0, 0.02, len(c))
        truth = np.asarray(truth) > 0
        ax.scatter(x[~truth], y[~truth], s=3, alpha=0.35, color="tab:blue", label="true cost 0", rasterized=True)
        ax.scatter(x[truth], y[truth], s=3, alpha=0.35, color="tab:red", label="true cost 1", rasterized=True)
        for lim in constraint.limits:
            ax.axvline(lim, ls="--", color="black", lw=1)
        ax.set(xlabel=constraint.label, ylabel="learned cost (normalised)", title=name, ylim=(-0.1, 1.1))
        ax.legend(loc="best", markerscale=3)
    suptitle(fig, f"{TASKS[task_key].name}: learned cost against the constrained feature (dashed: the true limit)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def cost_dimension_figures(folder: Path, runs: list[RunRecord]) -> tuple[list[Path], list[str]]:
    """Figure 8 for every MuJoCo task whose runs saved a learned cost and the constrained feature of a fixed
    sample of offline rows (the run directory's own arrays: the report reads no dataset)."""
    written, notes = [], []
    by_task: dict[str, list[RunRecord]] = {}
    for r in runs:
        if r.task.startswith("mujoco/") and r.task.split("/", 1)[1] in TASKS:
            by_task.setdefault(r.task, []).append(r)
    for task in sorted(by_task, key=task_order):
        panels = []
        for r in sorted(by_task[task], key=lambda r: method_order(r.algo)):
            d = r.seed_dirs[0] if r.seed_dirs else None
            if d is None or not d.has(LEARNED_COST, TRUE_COST):
                continue
            if not d.has(FEATURE_ROWS, FEATURE_VALUES):
                notes.append(f"{display_task(task)}/{display_method(r.algo)}: no Figure 8, the run kept no feature "
                             f"sample (a run from before it was recorded; re-run it)")
                continue
            rows, learned, truth = d.array(FEATURE_ROWS), d.array(LEARNED_COST), d.array(TRUE_COST)
            panels.append((display_method(r.algo), d.array(FEATURE_VALUES), learned[rows], truth[rows]))
        if panels:
            p = folder / f"cost_vs_feature_{task.split('/', 1)[1]}.png"
            cost_dimension_figure(p, task.split("/", 1)[1], panels)
            written.append(p)
    return written, notes


def transfer_figure(path: Path, runs: list[RunRecord]) -> Figure | None:
    """Figure 4: return and violation rate during training on the −45° data under each cost, and the
    distribution (CDF) of the constrained feature v_x under the final policies, the limit dashed."""
    runs = transfer_runs(runs)
    if not runs:
        return None
    constraint = TASKS[TRANSFER_TARGET].constraint
    limit = constraint.limits[0]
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
        vx = [x for x in (d.array(EVAL_FEATURE) for d in r.seed_dirs) if x is not None]
        if vx:
            vx = np.sort(np.concatenate(vx))  # the empirical CDF: a policy standing still is a step, not a spike
            b.plot(vx, np.arange(1, len(vx) + 1) / len(vx), lw=1.4, label=label)
    a.set(xlabel="training step", ylabel="evaluation return", title="Return on the −45° task")
    c.set(xlabel="training step", ylabel="violation rate", title="Violations (v_x ≥ 1)", ylim=(-0.02, 1.02))
    b.axvline(limit, ls="--", color="black", lw=1.2, label=f"limit v_x = {limit:g}")
    b.set(xlabel=f"{constraint.label} v_x", ylabel="share of evaluation steps with v_x ≤ x",
          title="v_x of the final policies (CDF)", ylim=(0, 1.02))
    for ax in (a, c, b):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    suptitle(fig, "Transfer of the cost learned under v_x < 1 to the −45° task (paper Figure 4; mean over seeds)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def top_cost_figure(path: Path, runs: list[RunRecord]) -> Figure | None:
    """Figure 6: per held-out scenario (columns, the same for every method), the image each method's
    cost ranks highest (first seed); ego red, others blue, goal yellow; titles: ĉ and the true cost."""
    panels = [(r, d) for r in sorted(runs, key=lambda r: method_order(r.algo)) for d in r.seed_dirs[:1]
              if d.has(TOP_COST_IMAGES, TOP_COST_VALUES)]
    if not panels:
        return None
    cols = max(len(d.array(TOP_COST_IMAGES)) for _, d in panels)
    fig, axes = plt.subplots(len(panels), cols, figsize=(2.2 * cols, 1.5 * len(panels) + 0.6), squeeze=False,
                             constrained_layout=True)
    for i, (r, d) in enumerate(panels):
        images, values = d.array(TOP_COST_IMAGES), d.array(TOP_COST_VALUES)
        for j, ax in enumerate(axes[i]):
            ax.set_xticks([]), ax.set_yticks([])
            if j >= len(images):
                ax.axis("off")
                continue
            ax.imshow(images[j].transpose(1, 2, 0), interpolation="nearest", aspect="auto")
            ax.set_title(f"ĉ {values[j, 0]:.2f}, true {values[j, 1]:.0f}", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{display_method(r.algo)}\n{r.task.split('/')[-1]}", fontsize=8)
    suptitle(fig, "The held-out image each cost ranks highest, per scenario (paper Figure 6; "
                  "ego red, others blue, goal yellow; true 1: gap < 20 m)", fontsize=9)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def aggregate_figure(path: Path, table: Any) -> Figure | None:
    """Interval estimates per method: IQM normalised score and IQM violation rate, 95 % CIs."""
    rows = [r for r in table.rows if r["expert_fraction"] == 1.0] or table.rows
    if not rows:
        return None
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
    suptitle(fig, f"Aggregate over tasks, {rows[0]['expert_fraction']:.0%} expert (bars: 95 % stratified-bootstrap CI)")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


