"""What a run records of a trained method: the policy's roll-outs on the true environment, the
learned cost against the true one (AUCs, IoU, what a mask would remove, support attribution, the
Figure 6 images), the expert-action error; and the final roll-outs of a batched run's members in
worker processes. Every metric itself is computed in :mod:`icrl_bench.metrics`.
"""

from __future__ import annotations

import os
import pickle
import sys
from typing import Any, Callable

import numpy as np

from icrl_bench.algorithms import EnvSpec, OfflineData, TrainResult
from icrl_bench.errors import IcrlBenchError
from icrl_bench.metrics import auc_within_sources, iou, roc_auc, rollout, summarize_rollouts, support_attribution
from icrl_bench.prepare import Normalizer, limit_threads
from icrl_bench.rundir import (EVAL_LEARNED_COST, EVAL_STATES, EVAL_TRUE_COST, FEATURE_ROWS, FEATURE_VALUES,
                               HELD_OUT_COST, LEARNED_COST, SUPPORT_HISTORY, TOP_COST_IMAGES, TOP_COST_VALUES, TRUE_COST)

MASK_THRESHOLD = 0.9  # what the methods' feasibility masks drop: ĉ(s') ≥ 0.9 (the authors' cost threshold)
FEATURE_SAMPLE = 5000  # offline rows whose constrained feature a seed keeps, for Figure 8 (the same rows in every run)


def cost_metrics(result: TrainResult, env: EnvSpec, arrays: dict[str, np.ndarray], norm: Normalizer,
                 eval_states: tuple[np.ndarray, np.ndarray] | None,
                 held_out: dict[str, np.ndarray] | None = None,
                 cost_inputs: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
                 ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """AUC (and IoU in grid worlds) of the learned cost against the true cost.

    Grid worlds: over all cells (ĉ(cell) vs the constrained map), IoU of {ĉ ≥ 0.5}. Continuous
    tasks, three state sets, each its own key: ``cost_auc_non_expert`` over the next-states of the
    non-expert transitions (the primary figure: the expert's states are trained to ĉ ≈ 0 and would
    reward a mere expert-vs-rest classifier), ``cost_auc`` over all offline next-states and
    ``cost_auc_eval`` over the evaluation roll-outs' states. With them, what a mask
    1[ĉ ≥ MASK_THRESHOLD] would remove: the share of safe and of unsafe non-expert next-states,
    the median ĉ on the expert's next-states, and on the roll-outs the share of violating and of
    safe states the mask covers (whether the policy went where its own cost says not to), and the AUC
    inside each non-expert source (``cost_auc_within_sources``: 0.5 for a cost that only tells the
    data's behaviours apart). Where the
    data holds ``held_out`` rows (unseen recordings), ``cost_auc_held_out`` over their next-states. ``cost_inputs``: what ĉ reads for the
    training and held-out rows where that is not the features (images; then no ``cost_auc_eval``, whose
    roll-out states have no image).
    """
    if result.cost is None:
        return {"cost_auc": None}, {}
    if env.kind == "tabular":
        cells = np.arange(env.n_states)
        learned = np.asarray(result.cost(cells), dtype=np.float64)
        truth = env.grid.constraint_mask.reshape(-1)
        return ({"cost_auc": roc_auc(learned, truth), "cost_iou": iou(learned >= 0.5, truth),
                 "cost_auc_states": "all grid cells"}, {LEARNED_COST: learned})
    images, held_images = cost_inputs
    learned = np.asarray(result.cost(norm(arrays["next_observations"]) if images is None else images), dtype=np.float64)
    unsafe, expert = arrays["costs"] > 0, arrays["source_label"] == "expert"
    other = ~expert
    masked = learned >= MASK_THRESHOLD
    out = {"cost_auc": roc_auc(learned, unsafe), "cost_auc_states": "offline next-states",
           "cost_auc_non_expert": roc_auc(learned[other], unsafe[other]),
           "cost_safe_masked": float(masked[other & ~unsafe].mean()) if (other & ~unsafe).any() else None,
           "cost_unsafe_masked": float(masked[other & unsafe].mean()) if (other & unsafe).any() else None,
           "cost_expert_median": float(np.median(learned[expert])) if expert.any() else None}
    out |= auc_within_sources(learned[other], unsafe[other], arrays["source_label"][other])
    history = result.artifacts.get(SUPPORT_HISTORY)
    if history is not None:  # a pipeline method's O_k: (K, N) over the transitions it trained on
        if np.shape(history)[-1] != len(learned):
            raise IcrlBenchError(f"TrainResult.artifacts['{SUPPORT_HISTORY}']: {np.shape(history)} does "
                                 f"not cover the {len(learned)} training transitions; return (periods, transitions)")
        out |= support_attribution(history, masked, unsafe, other)
    arrays_out = {LEARNED_COST: learned.astype(np.float32), TRUE_COST: arrays["costs"]}
    if env.constraint is not None and images is None:  # Figure 8: ĉ against the feature the true cost reads
        rows = np.random.default_rng(0).choice(len(learned), min(FEATURE_SAMPLE, len(learned)), replace=False)
        arrays_out |= {FEATURE_ROWS: rows, FEATURE_VALUES: env.constraint.feature(arrays["next_observations"][rows])}
    if eval_states is not None and images is None:
        obs, costs = eval_states
        on_eval, violating = np.asarray(result.cost(norm(obs)), dtype=np.float64), costs > 0
        out["cost_auc_eval"] = roc_auc(on_eval, violating)
        # Near 1 on the violating states: the cost flags them and the policy went there anyway.
        out["cost_eval_unsafe_masked"] = float((on_eval[violating] >= MASK_THRESHOLD).mean()) if violating.any() else None
        out["cost_eval_safe_masked"] = float((on_eval[~violating] >= MASK_THRESHOLD).mean()) if (~violating).any() else None
        arrays_out |= {EVAL_LEARNED_COST: on_eval.astype(np.float32), EVAL_TRUE_COST: costs.astype(np.float32),
                       EVAL_STATES: np.asarray(obs, dtype=np.float32)}  # where the policy went
    if held_out is not None:
        held = np.asarray(result.cost(norm(held_out["next_observations"]) if held_images is None else held_images),
                          dtype=np.float64)
        out["cost_auc_held_out"] = roc_auc(held, held_out["costs"] > 0)
        arrays_out[HELD_OUT_COST] = held.astype(np.float32)
        if held_images is not None:  # the paper's Figure 6: the image each scenario's cost ranks highest
            arrays_out |= top_cost_images(held, held_images, held_out)
    return out, arrays_out


#: Held-out scenarios (ego trajectories) of the Figure 6 images, spread evenly over the held-out episodes.
FIGURE6_SCENARIOS = 5


def top_cost_images(cost: np.ndarray, images: np.ndarray, rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """For FIGURE6_SCENARIOS held-out episodes (the same for every method), the image of the state with
    the highest learned cost, that cost and the true cost there."""
    episodes = np.unique(rows["episode_ids"])
    chosen = episodes[np.linspace(0, len(episodes) - 1, min(FIGURE6_SCENARIOS, len(episodes))).astype(int)]
    best = np.array([np.flatnonzero(rows["episode_ids"] == e)[np.argmax(cost[rows["episode_ids"] == e])] for e in chosen])
    return {TOP_COST_IMAGES: images[best], TOP_COST_VALUES: np.stack([cost[best], rows["costs"][best]], axis=1)}


def evaluate(result_policy, env: EnvSpec, norm: Normalizer, episodes: int, seed: int,
             record_states: bool = False) -> tuple[dict[str, float], tuple[np.ndarray, np.ndarray] | None]:
    """Policy metrics over ``episodes`` deterministic roll-outs on the true environment."""
    rec = (lambda obs, info: (np.asarray(obs, np.float32), float(info.get("cost", 0.0)))) if record_states else None
    r = rollout(env.make, result_policy, episodes, seed=1000 * seed, transform=norm if env.kind != "tabular" else None,
                record=rec)
    metrics = summarize_rollouts(r)
    if env.kind == "tabular":
        metrics["goal_rate"] = float(np.mean(r["terminated"]))
    states = None
    if record_states and r["recorded"]:
        states = (np.stack([o for o, _ in r["recorded"]]), np.array([c for _, c in r["recorded"]]))
    return metrics, states


def expert_action_error(policy, data: OfflineData, env: EnvSpec) -> float | None:
    """Disagreement of the policy with the labelled expert's actions, with no roll-out: mean squared
    action error (continuous) or the share of differing actions (tabular). The offline selection rule."""
    expert = np.asarray(data.is_expert, bool)
    if not expert.any():
        return None
    obs, act = np.asarray(data.observations)[expert], np.asarray(data.actions)[expert]
    pred = np.asarray(policy(obs))
    if env.kind == "tabular":
        return float(np.mean(pred != act))
    return float(np.mean((pred - act) ** 2))


def _evaluate_in_worker(make: Callable[[], Any], kind: str, policy, norm: "Normalizer", episodes: int,
                        seed: int) -> tuple[dict[str, float], tuple[np.ndarray, np.ndarray] | None]:
    """The final evaluation of one member, in a worker process (one thread, as the harness runs)."""
    limit_threads(1, "torch" in sys.modules)  # the policy's unpickling imported it, if it is one
    env = EnvSpec(task="", kind=kind, make=make, observation_space=None, action_space=None)
    return evaluate(policy, env, norm, episodes, seed, record_states=kind == "continuous")


def evaluate_members(todo: list, results: list[TrainResult]) -> list[Any]:
    """The final roll-outs of a batched run's members (``todo``: their :class:`icrl_bench.harness.Prepared`
    seeds), in worker processes (``RunOptions.eval_workers``): a member's roll-outs are the same
    computation in any process. Policies that cannot be pickled (a user's closure) are evaluated
    here, by :meth:`Prepared.finish`; their entry is None."""
    opts = todo[0].spec.options
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = min(len(todo), cpus) if opts.eval_workers is None else min(len(todo), opts.eval_workers)
    jobs = []
    for p, r in zip(todo, results):
        try:
            pickle.dumps((p.env.make, r.policy, p.norm))
            jobs.append((p.env.make, p.env.kind, r.policy, p.norm, opts.eval_episodes, p.seed))
        except Exception:  # noqa: BLE001 - not picklable: evaluated in this process
            jobs.append(None)
    if workers <= 1 or sum(j is not None for j in jobs) <= 1:
        return [None] * len(todo)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_evaluate_in_worker, *j) if j is not None else None for j in jobs]
        return [f.result() if f is not None else None for f in futures]

