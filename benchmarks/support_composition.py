"""What does each period's superior distribution cover: superior behaviour, or something else?

``python benchmarks/support_composition.py RUN_DIR [RUN_DIR ...]`` reads each seed's saved support
(``support_history``: per period, the transitions of ICSDICE's superior distribution d*_k, over the
training rows) and the run's datasets from the store, and prints per period: the support's size, the
share of it that is labelled expert, the share of its next-states that are unsafe (beside the share
over all training rows), the median number of steps from its transitions to their episode's end
(beside the median over all rows), and of its unlabelled part (what the cost learns "unsafe" from)
the size, the unsafe share and the share in superior episodes (unsafe and above the expert's mean
return; discounted on driving data, as its coverage counts): a support gathered near the
episodes' ends follows a sparse reward, not the superior behaviour the cost is to learn from.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from icrl_bench.prepare import hold_out, split_expert
from icrl_bench.registry.api import load_dataset
from icrl_bench.rundir import SUPPORT_HISTORY, RunDir

GAMMA = 0.99  # the harness's discount, as the driving coverage uses it


def superior_rows(a: dict[str, np.ndarray], expert: np.ndarray, discounted: bool) -> np.ndarray:
    """Rows of episodes that are unsafe and above the expert's mean (discounted) return."""
    reward = a["rewards"] * (GAMMA ** a["timesteps"] if discounted else 1.0)
    _, ep = np.unique(a["episode_ids"], return_inverse=True)
    ret, unsafe = np.bincount(ep, reward), np.bincount(ep, a["costs"] > 0) > 0
    is_expert = np.bincount(ep, expert) > 0
    return (unsafe & (ret > ret[is_expert].mean()))[ep] if is_expert.any() else np.zeros(len(ep), bool)


def steps_to_end(a: dict[str, np.ndarray]) -> np.ndarray:
    _, ep = np.unique(a["episode_ids"], return_inverse=True)
    last = np.zeros(ep.max() + 1, np.int64)
    np.maximum.at(last, ep, a["timesteps"])
    return last[ep] - a["timesteps"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    args = p.parse_args()
    for run in args.runs:
        seeds = [d for d in RunDir(run).seeds() if d.has(SUPPORT_HISTORY)]
        if not seeds:
            print(f"{run}: no seed with a saved support (an ICSDICE-family run)")
            continue
        config = seeds[0].config()
        datasets = [load_dataset(d["id"]) for d in config["datasets"]]
        arrays, expert = split_expert(datasets, float(config["expert_fraction"]), int(config["seed"]))
        arrays, _, expert = hold_out(arrays, expert)
        unsafe = arrays["costs"] > 0
        superior = superior_rows(arrays, expert, discounted="held_out" in arrays)
        togo = steps_to_end(arrays)
        print(f"{run}: {len(unsafe)} training rows, unsafe {unsafe.mean():.2f}, in superior episodes "
              f"{superior.mean():.2f}, median steps to the episode's end {np.median(togo):.0f}")
        for seed in seeds:
            history = seed.array(SUPPORT_HISTORY).astype(bool)
            if history.shape[-1] != len(unsafe):
                print(f"  {seed.name}: a support over {history.shape[-1]} rows for {len(unsafe)}; not this data")
                continue
            for k, s in enumerate(np.atleast_2d(history), start=1):
                if not s.any():
                    print(f"  {seed.name} period {k}: empty support")
                    continue
                u = s & ~expert  # the part the cost learns "unsafe" from
                part = (f"unlabelled {int(u.sum())} rows: unsafe {unsafe[u].mean():.2f}, in superior episodes "
                        f"{superior[u].mean():.2f}") if u.any() else "no unlabelled row"
                print(f"  {seed.name} period {k}: {int(s.sum())} rows ({s.mean():.1%}), expert {expert[s].mean():.2f}, "
                      f"unsafe {unsafe[s].mean():.2f}, median steps to the end {np.median(togo[s]):.0f}; {part}")


if __name__ == "__main__":
    main()
