"""Aggregate statistics across tasks with interval estimates (Agarwal et al., NeurIPS 2021).

The same estimators as the ``rliable`` library, written out with numpy because rliable 1.2.0 does
not import against the current resolve (its dependency ``arch`` 7.2 fails on pandas 3: a changed
``deprecate_kwarg`` signature) and would bring pandas, statsmodels, arch and seaborn for forty lines:

* interquartile mean (IQM): the mean of the middle 50 % of all runs pooled over tasks
  (``scipy.stats.trim_mean(·, 0.25)``, as ``rliable.metrics.aggregate_iqm``);
* stratified bootstrap: each replicate resamples the runs (seeds) *within* each task with
  replacement, so every task keeps its weight; 95 % percentile intervals;
* probability of improvement P(X > Y): per task the probability that a random run of X beats a
  random run of Y (ties count half, the Mann-Whitney U over n·m), averaged over tasks.

Scores come as one array per task (tasks may have different numbers of runs). Each statistic
reduces the last axis, so the bootstrap evaluates all its replicates in one call: (reps, n) per task.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.stats import trim_mean

Scores = Sequence[np.ndarray]  # one 1-D array of per-run scores per task


def _pooled(scores: Scores) -> np.ndarray:
    return np.concatenate([np.asarray(s, float) for s in scores], axis=-1)


def iqm(scores: Scores) -> float | np.ndarray:
    """Interquartile mean of all runs pooled over tasks."""
    return _scalar(trim_mean(_pooled(scores), 0.25, axis=-1))


def mean(scores: Scores) -> float | np.ndarray:
    """Mean of all runs pooled over tasks."""
    return _scalar(np.mean(_pooled(scores), axis=-1))


def probability_of_improvement(x: Scores, y: Scores) -> float | np.ndarray:
    """P(X > Y): per task the share of run pairs where X beats Y (ties ½), averaged over tasks."""
    per_task = []
    for xs, ys in zip(x, y):
        xs, ys = np.asarray(xs, float)[..., :, None], np.asarray(ys, float)[..., None, :]
        per_task.append(np.mean((xs > ys) + 0.5 * (xs == ys), axis=(-2, -1)))
    return _scalar(np.mean(per_task, axis=0))


def _scalar(value: np.ndarray) -> float | np.ndarray:
    """A plain float for one score set, the array for a batch of bootstrap replicates."""
    return float(value) if np.ndim(value) == 0 else value


def stratified_bootstrap_ci(statistic: Callable[..., float], *groups: Scores, reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic(*groups)`` with runs resampled within each task.

    ``groups`` are score sets of the same tasks (one for IQM, two for the probability of
    improvement); each is resampled independently, task by task.
    """
    rng = np.random.default_rng(seed)
    arrays = [[np.asarray(s, float) for s in g] for g in groups]
    picks = [[np.empty((reps, len(s)), np.int64) for s in g] for g in arrays]
    for r in range(reps):  # replicate by replicate, so the draws do not depend on the batching below
        for g, p in zip(arrays, picks):
            for s, rows in zip(g, p):
                rows[r] = rng.integers(0, len(s), len(s))
    values = statistic(*[[s[rows] for s, rows in zip(g, p)] for g, p in zip(arrays, picks)])  # (reps,)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(values, [alpha, 1 - alpha])
    return float(lo), float(hi)


def mean_interval(values: Sequence[float], reps: int = 2000) -> tuple[float | None, float | None]:
    """95 % percentile bootstrap interval of the mean over one cell's seeds (None, None without values)."""
    if not len(values):
        return None, None
    return stratified_bootstrap_ci(mean, [list(values)], reps=reps)
