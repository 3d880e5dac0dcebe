"""Does a learned cost flag the states where its own policy violates, and what did the data teach it there?

    .venv/bin/python benchmarks/cost_on_rollouts.py RUN_DIR [--root STORE]

RUN_DIR is a MuJoCo run whose seeds saved ``eval_learned_cost.npy`` / ``eval_true_cost.npy`` /
``eval_feature.npy`` (the harness does since the roll-out mask shares) and ``learned_cost.npy``. For
each seed it prints, on the evaluation roll-outs, the violating states' count, the share the cost
masks (ĉ ≥ 0.9), their median ĉ and the range of the task's constrained feature over them; then, over
the offline next-states whose feature lies in that range and breaks the limit, how many there are
(non-expert and the expert's own), and the share of each that the cost masks. A low first share with
a high offline one says the cost learned the data's unsafe behaviour, not the limit.

Where the seed saved the roll-out states (``eval_next_observations.npy``), it then compares the
violating roll-out states with those offline unsafe states of the same range: the features that
separate them best (AUC, either direction) with each set's median in expert standard deviations from
the expert's mean, and the median distance to the nearest expert state (as ``cost_band.py``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cost_band import nearest_expert  # noqa: E402 - the sibling script (run from benchmarks/ or by path)

from icrl_bench.envs.mujoco import get_task
from icrl_bench.evaluate import MASK_THRESHOLD as THRESHOLD
from icrl_bench.prepare import split_expert
from icrl_bench.metrics import roc_auc
from icrl_bench.registry.api import load_dataset
from icrl_bench.envs.mujoco import observation_labels
from icrl_bench.rundir import EVAL_FEATURE, EVAL_LEARNED_COST, EVAL_STATES, EVAL_TRUE_COST, LEARNED_COST, RunDir, SeedDir


def seed_report(seed_dir: SeedDir, root: str | None) -> None:
    cfg = seed_dir.config()
    constraint = get_task(cfg["task"].split("/", 1)[1]).constraint
    arrays, _ = split_expert([load_dataset(d["id"], root=root) for d in cfg["datasets"]], 1.0, cfg["seed"])
    c_off = seed_dir.array(LEARNED_COST)
    c_eval, t_eval = seed_dir.array(EVAL_LEARNED_COST), seed_dir.array(EVAL_TRUE_COST)
    f_eval, f_off = seed_dir.array(EVAL_FEATURE), constraint.feature(arrays["next_observations"])
    bad = t_eval > 0
    if not bad.any():
        print(f"{seed_dir.name}: no violating roll-out state")
        return
    lo, hi = f_eval[bad].min(), f_eval[bad].max()
    print(f"{seed_dir.name}: {bad.sum()} violating roll-out states, masked {np.mean(c_eval[bad] >= THRESHOLD):.3f}, "
          f"median ĉ {np.median(c_eval[bad]):.3f}; {constraint.label} {lo:.2f} to {hi:.2f} "
          f"(median {np.median(f_eval[bad]):.2f}); safe roll-out states masked {np.mean(c_eval[~bad] >= THRESHOLD):.3f}")
    unsafe, expert = arrays["costs"] > 0, arrays["source_label"] == "expert"
    band = unsafe & (f_off >= lo) & (f_off <= hi)
    for name, rows in (("non-expert", band & ~expert), ("expert", band & expert)):
        share = f"masked {np.mean(c_off[rows] >= THRESHOLD):.2f}" if rows.any() else "none"
        print(f"  offline unsafe {name} next-states in that range: {rows.sum()} "
              f"(of {(unsafe & (expert if name == 'expert' else ~expert)).sum()} unsafe), {share}")
    if seed_dir.has(EVAL_STATES) and (band & ~expert).any():
        compare(seed_dir.array(EVAL_STATES)[bad], arrays, band & ~expert,
                c_off >= THRESHOLD, expert, cfg["task"].split("/", 1)[1])


def compare(violating: np.ndarray, arrays: dict[str, np.ndarray], band: np.ndarray, masked: np.ndarray,
            expert: np.ndarray, task: str) -> None:
    """How the policy's violating states differ from the offline unsafe ones in the same range."""
    s2, labels = arrays["next_observations"], [x["name"] for x in observation_labels(task)]
    e2 = s2[expert]
    mean, std = e2.mean(0), e2.std(0) + 1e-6
    offline = s2[band]
    y = np.r_[np.ones(len(violating)), np.zeros(len(offline))]
    auc = np.array([roc_auc(np.r_[violating[:, i], offline[:, i]], y) for i in range(s2.shape[1])])
    auc = np.maximum(auc, 1 - auc)
    z_v, z_o = ((np.median(x, 0) - mean) / std for x in (violating, offline))
    print("  features separating them (AUC; median in expert std, roll-out / offline): "
          + ", ".join(f"{labels[i]} {auc[i]:.2f} ({z_v[i]:+.1f} / {z_o[i]:+.1f})" for i in np.argsort(-auc)[:4]))
    print(f"  median distance to the nearest expert state: violating roll-out {nearest_expert(violating, e2, mean, std):.1f}, "
          f"offline masked {nearest_expert(s2[band & masked], e2, mean, std):.1f}, "
          f"offline unmasked {nearest_expert(s2[band & ~masked], e2, mean, std):.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--root", default=None, help="dataset store (default: the registry's)")
    args = ap.parse_args()
    for seed_dir in RunDir(args.run_dir).seeds():
        if seed_dir.has(EVAL_LEARNED_COST):
            seed_report(seed_dir, args.root)


if __name__ == "__main__":
    main()
