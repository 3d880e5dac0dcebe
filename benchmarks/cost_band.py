"""Which safe states does a learned cost mask, and how far are they from the expert's?

    .venv/bin/python benchmarks/cost_band.py RUN_DIR [--root STORE]

RUN_DIR is a run of a cost-learning method (its ``seed_*/cost.pt``); the datasets are the ones its
``seed_*/config.json`` names. For each seed it prints the share of the safe non-expert next-states
with ĉ ≥ the mask threshold (0.9) and of the expert's, the features whose mean over the masked safe
states lies farthest from the expert's mean (in expert standard deviations; the unmasked safe
states' value beside it), the single features that best separate masked from unmasked safe states
(AUC, either direction), and the median distance to the nearest expert state (features normalised
by the expert's spread; expert states subsampled 1 in 5, queries 3000 per set).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from sklearn.metrics import roc_auc_score

from icrl_bench.nets import load_cost
from icrl_bench.registry.api import load_dataset
from icrl_bench.envs.mujoco import observation_labels
from icrl_bench.rundir import COST_NET, SEED_PREFIX, RunDir, SeedDir

THRESHOLD = 0.9  # the feasibility mask's threshold (PipelineConfig.cost_threshold)


def nearest_expert(x: np.ndarray, expert: np.ndarray, mean: np.ndarray, std: np.ndarray) -> float:
    """Median over (up to 3000 of) ``x`` of the distance to the nearest expert state, in expert std units."""
    e = torch.as_tensor((expert - mean) / std)[::5]
    q = torch.as_tensor((x - mean) / std)[:3000]
    return float(torch.cdist(q, e).min(1).values.median()) if len(q) else float("nan")


def seed_report(seed_dir: SeedDir, root: str | None) -> None:
    cfg = seed_dir.config()
    ids = [d["id"] for d in cfg["datasets"]]
    expert = next(load_dataset(i, root=root) for i in ids if "/expert-" in i)
    offline = next(load_dataset(i, root=root) for i in ids if "/expert-" not in i)
    labels = [x["name"] for x in observation_labels(cfg["task"].split("/", 1)[1])]
    s2, cost, e2 = offline["next_observations"], offline["costs"], expert["next_observations"]
    c_hat, c_exp = (load_cost(seed_dir.cost_net)(x).numpy() for x in (s2, e2))
    safe = cost == 0
    masked, unmasked = safe & (c_hat >= THRESHOLD), safe & (c_hat < THRESHOLD)
    print(f"{seed_dir.name}: safe non-expert states masked {masked.sum() / max(safe.sum(), 1):.2f}, "
          f"expert states masked {(c_exp >= THRESHOLD).mean():.3f}")
    mean, std = e2.mean(0), e2.std(0) + 1e-6
    d_m, d_u = (s2[masked].mean(0) - mean) / std, (s2[unmasked].mean(0) - mean) / std
    far = np.argsort(-np.abs(d_m))[:5]
    print("  masked safe states' mean vs the expert's (expert std): "
          + ", ".join(f"{labels[i]} {d_m[i]:+.1f} (unmasked {d_u[i]:+.1f})" for i in far))
    if masked.any() and unmasked.any():
        y = np.r_[np.ones(masked.sum()), np.zeros(unmasked.sum())]
        auc = np.array([roc_auc_score(y, np.r_[s2[masked][:, i], s2[unmasked][:, i]]) for i in range(s2.shape[1])])
        auc = np.maximum(auc, 1 - auc)
        print("  best single-feature AUC, masked vs unmasked safe: "
              + ", ".join(f"{labels[i]} {auc[i]:.2f}" for i in np.argsort(-auc)[:5]))
    print(f"  median distance to the nearest expert state: masked safe {nearest_expert(s2[masked], e2, mean, std):.1f}, "
          f"unmasked safe {nearest_expert(s2[unmasked], e2, mean, std):.1f}, "
          f"unsafe {nearest_expert(s2[~safe], e2, mean, std):.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help=f"a run directory with {SEED_PREFIX}*/{COST_NET}")
    ap.add_argument("--root", default=None, help="dataset store (default: the usual one)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    seeds = [d for d in RunDir(args.run).seeds() if d.cost_net.is_file()]
    if not seeds:
        raise SystemExit(f"{args.run}: no seed_*/cost.pt (a run of a cost-learning method leaves one per seed)")
    for seed_dir in seeds:
        seed_report(seed_dir, args.root)


if __name__ == "__main__":
    main()
