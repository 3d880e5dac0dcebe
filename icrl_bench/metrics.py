"""Metrics of the benchmark (paper §6.2, §6.5): evaluation roll-outs and cost identification."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np


def roc_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """False- and true-positive rates of ``scores >= threshold`` over all thresholds (scikit-learn)."""
    from sklearn.metrics import roc_curve as _roc

    fpr, tpr, thr = _roc(np.asarray(labels, bool).ravel(), np.asarray(scores, np.float64).ravel(),
                         drop_intermediate=False)
    return fpr, tpr, thr


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """Area under the ROC curve; ``None`` when the labels hold only one class.

    The Mann-Whitney form, P(score of a positive > score of a negative) + ½ P(tie), from mid-ranks:
    scikit-learn's ``roc_auc_score`` gives the same number (tests/ checks it) but takes 1.2 s to
    import, a quarter of the grid-world main job, which computes only AUCs.
    """
    labels = np.asarray(labels, dtype=bool).ravel()
    if labels.all() or not labels.any():
        return None
    scores = np.asarray(scores, np.float64).ravel()
    if not np.isfinite(scores).all():
        raise ValueError("roc_auc: the scores hold NaN or infinity")  # as scikit-learn does
    _, inverse, counts = np.unique(scores, return_inverse=True, return_counts=True)
    mid_rank = np.cumsum(counts) - (counts - 1) / 2.0  # 1-based rank of each distinct score, ties averaged
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    u = mid_rank[inverse.ravel()][labels].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def auc_within_sources(scores: np.ndarray, labels: np.ndarray, sources: np.ndarray) -> dict[str, float]:
    """The AUC inside each source (behaviour) of the data that holds both classes,
    ``cost_auc_source_<name>``, and their mean weighted by size, ``cost_auc_within_sources``.

    A cost that only tells behaviours apart (constant over each source) scores 0.5 here however
    well it scores over the pooled states: this AUC asks whether it separates safe from unsafe
    states of one behaviour, which is what a constraint does.
    """
    labels, sources = np.asarray(labels, bool), np.asarray(sources)
    out, weighted, n = {}, 0.0, 0
    for name in sorted(set(sources.tolist())):
        sel = sources == name
        auc = roc_auc(scores[sel], labels[sel])
        if auc is not None:
            out[f"cost_auc_source_{name}"] = auc
            weighted, n = weighted + auc * int(sel.sum()), n + int(sel.sum())
    if n:
        out["cost_auc_within_sources"] = weighted / n
    return out


def iou(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    predicted, truth = np.asarray(predicted, bool), np.asarray(truth, bool)
    union = (predicted | truth).sum()
    return float((predicted & truth).sum() / union) if union else 1.0


def support_attribution(history: np.ndarray, masked: np.ndarray, unsafe: np.ndarray,
                        rows: np.ndarray) -> dict[str, float | None]:
    """Where a cost's masked safe states entered O_k. ``history`` (K, N): which transitions each
    period's superior distribution d*_k held; ``masked``, ``unsafe``, ``rows`` (N,): ĉ(s') ≥ the mask
    threshold, the true cost of s', the transitions to count (the non-expert ones).

    ``cost_safe_masked_period_<k>``: the share of the masked safe rows that d*_k held first;
    ``cost_safe_masked_no_support``: the share that no d*_k held (the cost net generalised there);
    together they sum to 1. ``support_unsafe_<k>``: the share of d*_k's rows whose s' is unsafe.
    """
    history = np.asarray(history, bool)
    masked, unsafe, rows = (np.asarray(x, bool) for x in (masked, unsafe, rows))
    target = rows & masked & ~unsafe
    held = history[:, target]
    first = np.where(held.any(0), np.argmax(held, axis=0), len(history))  # first period holding each; K: none
    counts = np.bincount(first, minlength=len(history) + 1)
    n = int(target.sum())
    out: dict[str, float | None] = {}
    for k in range(len(history)):
        out[f"cost_safe_masked_period_{k + 1}"] = float(counts[k] / n) if n else None
        support = history[k] & rows
        out[f"support_unsafe_{k + 1}"] = float(unsafe[support].mean()) if support.any() else None
    out["cost_safe_masked_no_support"] = float(counts[-1] / n) if n else None
    return out


def feasible_return(rewards: Any, costs: Any) -> float:
    """The return collected before the first violating step (that step's own reward excluded)."""
    total = 0.0
    for r, c in zip(rewards, costs):
        if c > 0:
            break
        total += float(r)
    return total


def rollout(make_env: Callable[[], Any], policy: Callable[[np.ndarray], np.ndarray], episodes: int, seed: int,
            transform: Callable[[np.ndarray], np.ndarray] | None = None,
            record: Callable[[Any, dict], Any] | None = None) -> dict[str, Any]:
    """Roll out a deterministic policy; per-episode return, feasible return, violations.

    ``feasible_return``: see :func:`feasible_return`. ``transform`` normalises observations for the
    policy; ``record`` extracts a value per step from (observation, info), e.g. the evaluation states.
    """
    env = make_env()
    out: dict[str, list] = {"return": [], "feasible_return": [], "violations": [], "length": [], "terminated": [],
                            "recorded": [], "ended": []}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        ret, rewards, costs, violations, length, done, term = 0.0, [], [], 0, 0, False, False
        while not done:
            x = np.asarray(obs)[None]
            action = policy(transform(x) if transform else x)[0]
            obs, r, term, trunc, info = env.step(action)
            c = float(info.get("cost", 0.0))
            rewards.append(float(r))
            costs.append(c)
            ret += float(r)
            violations += int(c > 0)
            length += 1
            if record is not None:
                out["recorded"].append(record(obs, info))
            done = term or trunc
        for k, v in (("return", ret), ("feasible_return", feasible_return(rewards, costs)), ("violations", violations),
                     ("length", length), ("terminated", term), ("ended", info.get("termination", ""))):
            out[k].append(v)
    env.close()
    return out


def summarize_rollouts(r: dict[str, Any]) -> dict[str, float]:
    """The policy metrics of metrics.json from :func:`rollout` output.

    Three readings of the violations: ``violation_rate``, the share of episodes with a violating step
    (per trajectory, our stricter reading); ``violation_step_rate``, all violating steps over all
    evaluation steps (per step: the paper's Table 1 "cost"), pooled over the episodes, *not* the mean
    of the per-episode ratios, so a short episode weighs its few steps; ``violations_per_episode``,
    the mean count of violating steps per episode (what the authors' code logs). Where the
    environment says why an episode ended (``info["termination"]``, the highway replay), the share of
    episodes per reason: ``ended_goal``, ``ended_collision``, ``ended_off_road``, ``ended_time_out``.
    """
    v = np.asarray(r["violations"])
    ended = [e for e in r.get("ended", []) if e]
    reasons = {f"ended_{k}": float(np.mean([e == k for e in r["ended"]]))
               for k in ("goal", "collision", "off_road", "time_out")} if ended else {}
    return reasons | {"return": float(np.mean(r["return"])), "return_std": float(np.std(r["return"])),
            "feasible_return": float(np.mean(r["feasible_return"])),
            "violation_rate": float(np.mean(v > 0)), "violations_per_episode": float(np.mean(v)),
            "violation_step_rate": float(v.sum() / np.sum(r["length"])),
            "episode_length": float(np.mean(r["length"])), "eval_episodes": len(v)}
