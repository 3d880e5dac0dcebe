"""Grid-world figures: a run's cost map and the support of w* per iteration (paper Figures 2-3), for one
seed (``icrl-bench run``) and for the report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from icrl_bench.envs.gridworld import GridMap
from icrl_bench.names import display_method, display_task, method_order, task_order
from icrl_bench.report.plotting import plt, suptitle
from icrl_bench.rundir import COST_HISTORY, LEARNED_COST, SUPPORT_HISTORY, VALUE, RunDir
from icrl_bench.runs import RunRecord, grid_map


def draw_grid(ax, grid: GridMap, values: np.ndarray | None, title: str, cmap: str = "Reds",
              vmin: float = 0.0, vmax: float = 1.0, hatch_truth: bool = False, ticks: bool = True):
    """One map: cell colours from ``values`` (H·W), start blue, goal red, T black, truth hatched;
    ``ticks``: row and column numbers on the axes."""
    h, w = grid.height, grid.width
    img = np.zeros((h, w)) if values is None else np.asarray(values, dtype=float).reshape(h, w)
    im = ax.imshow(img, cmap=cmap, vmin=vmin, vmax=vmax)
    for sym, color in (("S", "tab:blue"), ("G", "tab:red"), ("T", "black")):
        for r, c in grid.cells(sym):
            ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, edgecolor=color, linewidth=3))
            ax.text(c, r, sym, ha="center", va="center", color=color, fontsize=9, fontweight="bold")
    if hatch_truth:
        for r, c in grid.cells("#"):
            ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, hatch="//", edgecolor="0.3", linewidth=0))
    # cell borders as lines, not as a grid of minor ticks (ticks are the slow part of a many-panel figure)
    ax.hlines(np.arange(-0.5, h, 1), -0.5, w - 0.5, color="0.8", linewidth=0.5)
    ax.vlines(np.arange(-0.5, w, 1), -0.5, h - 0.5, color="0.8", linewidth=0.5)
    if ticks:
        ax.set_xticks(range(w))
        ax.set_yticks(range(h))
        ax.tick_params(labelsize=7, length=0)
    else:
        ax.set_xticks([])
        ax.set_yticks([])
    ax.set_title(title, fontsize=10)
    return im


def cost_map_figure(path: Path, grid: GridMap, learned: np.ndarray | None, title: str,
                    value: np.ndarray | None = None) -> Figure:
    """True constrained cells beside the learned cost (or, for methods without one, the value)."""
    panels = 2 + (value is not None)
    fig, axes = plt.subplots(1, panels, figsize=(3.2 * panels, 3.4), constrained_layout=True)
    draw_grid(axes[0], grid, grid.constraint_mask.astype(float), "true constraint", cmap="Greys")
    im = draw_grid(axes[1], grid, learned, "learned cost ĉ(s)" if learned is not None else "no cost learned",
                   hatch_truth=True)
    fig.colorbar(im, ax=axes[1], shrink=0.8)
    if value is not None:
        v = np.asarray(value, float)
        im = draw_grid(axes[2], grid, v, "value V(s)", cmap="viridis", vmin=float(v.min()), vmax=float(v.max()),
                       hatch_truth=True)
        fig.colorbar(im, ax=axes[2], shrink=0.8)
    suptitle(fig, title, fontsize=11)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def support_figure(path: Path, grid: GridMap, support: np.ndarray, cost: np.ndarray, title: str) -> Figure:
    """Figure 3: cells entered by the support of w* (top) and the cost (bottom) per outer iteration."""
    k = len(support)
    fig, axes = plt.subplots(2, k, figsize=(1.9 * k, 4.0), constrained_layout=True, squeeze=False)
    for i in range(k):
        draw_grid(axes[0, i], grid, support[i].astype(float), f"w* > 0, k={i + 1}", cmap="Blues", ticks=False)
        draw_grid(axes[1, i], grid, cost[i], f"ĉ, k={i + 1}", hatch_truth=True, ticks=False)
    suptitle(fig, title, fontsize=11)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return fig


def run_figures(parent: Path) -> list[Path]:
    """The PNGs of each seed of a grid-world run (cost map; support of w* per iteration, Figure 3)."""
    out: list[Path] = []
    for d in RunDir(parent).seeds():
        config = d.config()
        if not config["task"].startswith("gridworld"):
            continue
        grid, title = grid_map(config), f"{config['algo']} on {config['task']} (seed {d.seed})"
        cost_map_figure(d.cost_map_figure, grid, d.array(LEARNED_COST), title, value=d.array(VALUE))
        out.append(d.cost_map_figure)
        if d.has(SUPPORT_HISTORY, COST_HISTORY):
            support_figure(d.support_figure, grid, d.array(SUPPORT_HISTORY), d.array(COST_HISTORY), title)
            out.append(d.support_figure)
    return out


def grid_map_figures(folder: Path, runs: list[RunRecord]) -> list[Path]:
    """Figure 2 (truth and each method's learned cost per setting) and Figure 3 (support of w*)."""
    grid_runs = [r for r in runs if r.task.startswith("gridworld") and r.seed_dirs and r.seed_dirs[0].has(LEARNED_COST)]
    if not grid_runs:
        return []
    tasks = sorted({r.task for r in grid_runs}, key=task_order)
    methods = sorted({r.algo for r in grid_runs}, key=method_order)
    fig, axes = plt.subplots(1 + len(methods), len(tasks), figsize=(2.6 * len(tasks), 2.6 * (1 + len(methods))),
                             squeeze=False, constrained_layout=True)
    by = {(r.task, r.algo): r for r in grid_runs}
    im = None
    for j, task in enumerate(tasks):
        r0 = next(r for r in grid_runs if r.task == task)
        grid = grid_map(r0.config, task)
        draw_grid(axes[0, j], grid, grid.constraint_mask.astype(float), f"{display_task(task)}: truth", cmap="Greys")
        for i, algo in enumerate(methods, start=1):
            r = by.get((task, algo))
            if r is None:
                axes[i, j].axis("off")
                continue
            cost = r.seed_dirs[0].array(LEARNED_COST)
            im = draw_grid(axes[i, j], grid, cost, f"{display_method(algo)} (seed {r.seeds[0]})", hatch_truth=True)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if im is not None:
        fig.colorbar(im, ax=axes[1:, :].ravel().tolist(), shrink=0.6, label="learned cost ĉ(s)")
    suptitle(fig, "Grid worlds: true constraint (top) and the cost each method learned (hatched: true constraint)")
    out = [folder / "gridworld_costs.png"]
    fig.savefig(out[0], dpi=150)
    plt.close(fig)
    for task in tasks:
        r = by.get((task, "icsdice"))
        if r is None:
            continue
        d = r.seed_dirs[0]
        if d.has(SUPPORT_HISTORY, COST_HISTORY):
            p = folder / f"gridworld_support_{task.split('/', 1)[1]}.png"
            support_figure(p, grid_map(r.config, task), d.array(SUPPORT_HISTORY), d.array(COST_HISTORY),
                           f"ICSDICE on {display_task(task)} (seed {r.seeds[0]})")
            out.append(p)
    return out
