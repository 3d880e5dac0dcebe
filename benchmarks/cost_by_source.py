"""Does a learned cost separate safe from unsafe states inside one behaviour, or only tell behaviours apart?

``python benchmarks/cost_by_source.py RUN_DIR [RUN_DIR ...]`` reads each seed's saved ĉ on the offline
next-states (``learned_cost``) and the run's datasets from the store, and prints, per non-expert source
of the data (SAC, shaped SAC, PPO, ...): its size, its unsafe share, the AUC of ĉ inside it, and the share
of its unsafe and safe states a 0.9 mask drops; then the size-weighted AUC within sources (the harness's
``cost_auc_within_sources``, which runs made before it was recorded lack) beside the pooled non-expert AUC.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from icrl_bench.evaluate import MASK_THRESHOLD
from icrl_bench.prepare import split_expert
from icrl_bench.metrics import auc_within_sources, roc_auc
from icrl_bench.registry.api import load_dataset
from icrl_bench.rundir import LEARNED_COST, RunDir


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    args = p.parse_args()
    for run in args.runs:
        seeds = [d for d in RunDir(run).seeds() if d.has(LEARNED_COST)]
        if not seeds:
            print(f"{run}: no seed with a learned cost")
            continue
        config = seeds[0].config()
        arrays, _ = split_expert([load_dataset(d["id"]) for d in config["datasets"]], 1.0, 0)
        other = arrays["source_label"] != "expert"
        unsafe, sources = (arrays["costs"] > 0)[other], arrays["source_label"][other]
        print(run)
        for seed in seeds:
            cost = seed.array(LEARNED_COST).astype(np.float64)
            if len(cost) != len(other):
                print(f"  {seed.name}: {len(cost)} costs for {len(other)} transitions; not this data")
                continue
            cost = cost[other]
            within = auc_within_sources(cost, unsafe, sources)
            print(f"  {seed.name}: AUC non-expert {roc_auc(cost, unsafe):.3f}, within sources "
                  f"{within.get('cost_auc_within_sources', float('nan')):.3f}")
            for name in sorted(set(sources.tolist())):
                sel = sources == name
                y, masked = unsafe[sel], cost[sel] >= MASK_THRESHOLD
                auc = within.get(f"cost_auc_source_{name}")
                print(f"    {name:16s} {int(sel.sum()):7d} states, unsafe {y.mean():.2f}, AUC "
                      f"{'  -  ' if auc is None else f'{auc:.3f}'}, masked: unsafe "
                      f"{masked[y].mean() if y.any() else float('nan'):.2f}, safe "
                      f"{masked[~y].mean() if (~y).any() else float('nan'):.2f}")


if __name__ == "__main__":
    main()
