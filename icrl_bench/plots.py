"""Figures for people: grid-world cost maps (paper Figure 2) and the support of w* (Figure 3)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from icrl_bench.envs.gridworld import GridMap  # noqa: E402


def draw_grid(ax, grid: GridMap, values: np.ndarray | None, title: str, cmap: str = "Reds",
              vmin: float = 0.0, vmax: float = 1.0, hatch_truth: bool = False):
    """One map: cell colours from ``values`` (H·W), start blue, goal red, T black, truth hatched."""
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
    ax.set_xticks(range(w))
    ax.set_yticks(range(h))
    ax.tick_params(labelsize=7)
    ax.set_xticks(np.arange(-0.5, w, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, h, 1), minor=True)
    ax.grid(which="minor", color="0.8", linewidth=0.5)
    ax.tick_params(which="minor", length=0)
    ax.set_title(title, fontsize=10)
    return im


def cost_map_figure(path: Path, grid: GridMap, learned: np.ndarray | None, title: str,
                    value: np.ndarray | None = None) -> None:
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
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def support_figure(path: Path, grid: GridMap, support: np.ndarray, cost: np.ndarray, title: str) -> None:
    """Figure 3: cells entered by the support of w* (top) and the cost (bottom) per outer iteration."""
    k = len(support)
    fig, axes = plt.subplots(2, k, figsize=(1.9 * k, 4.0), constrained_layout=True, squeeze=False)
    for i in range(k):
        draw_grid(axes[0, i], grid, support[i].astype(float), f"w* > 0, k={i + 1}", cmap="Blues")
        draw_grid(axes[1, i], grid, cost[i], f"ĉ, k={i + 1}", hatch_truth=True)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def grid_run_figures(run_dir: Path, grid: GridMap, learned: np.ndarray | None, artifacts: dict, title: str,
                     value: np.ndarray | None = None) -> None:
    """The PNGs of a grid-world run directory."""
    cost_map_figure(run_dir / "cost_map.png", grid, learned, title, value=value)
    if "support_history" in artifacts:
        support_figure(run_dir / "support_of_w.png", grid, artifacts["support_history"], artifacts["cost_history"], title)
