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

Scores come as one array per task (tasks may have different numbers of runs).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.stats import trim_mean

Scores = Sequence[np.ndarray]  # one 1-D array of per-run scores per task


def iqm(scores: Scores) -> float:
    """Interquartile mean of all runs pooled over tasks."""
    return float(trim_mean(np.concatenate([np.asarray(s, float) for s in scores]), 0.25))


def mean(scores: Scores) -> float:
    """Mean of all runs pooled over tasks."""
    return float(np.mean(np.concatenate([np.asarray(s, float) for s in scores])))


def probability_of_improvement(x: Scores, y: Scores) -> float:
    """P(X > Y): per task the share of run pairs where X beats Y (ties ½), averaged over tasks."""
    per_task = []
    for xs, ys in zip(x, y):
        xs, ys = np.asarray(xs, float)[:, None], np.asarray(ys, float)[None, :]
        per_task.append(float(np.mean((xs > ys) + 0.5 * (xs == ys))))
    return float(np.mean(per_task))


def stratified_bootstrap_ci(statistic: Callable[..., float], *groups: Scores, reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic(*groups)`` with runs resampled within each task.

    ``groups`` are score sets of the same tasks (one for IQM, two for the probability of
    improvement); each is resampled independently, task by task.
    """
    rng = np.random.default_rng(seed)
    arrays = [[np.asarray(s, float) for s in g] for g in groups]
    values = np.empty(reps)
    for r in range(reps):
        sample = [[s[rng.integers(0, len(s), len(s))] for s in g] for g in arrays]
        values[r] = statistic(*sample)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(values, [alpha, 1 - alpha])
    return float(lo), float(hi)
