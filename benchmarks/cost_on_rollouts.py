"""Does a learned cost flag the states where its own policy violates, and what did the data teach it there?

    .venv/bin/python benchmarks/cost_on_rollouts.py RUN_DIR [--root STORE]

RUN_DIR is a MuJoCo run whose seeds saved ``eval_learned_cost.npy`` / ``eval_true_cost.npy`` /
``eval_feature.npy`` (the harness does since the roll-out mask shares) and ``learned_cost.npy``. For
each seed it prints, on the evaluation roll-outs, the violating states' count, the share the cost
masks (ĉ ≥ 0.9), their median ĉ and the range of the task's constrained feature over them; then, over
the offline next-states whose feature lies in that range and breaks the limit, how many there are
(non-expert and the expert's own), and the share of each that the cost masks. A low first share with
a high offline one says the cost learned the data's unsafe behaviour, not the limit.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from icrl_bench.envs.mujoco import get_task
from icrl_bench.harness import MASK_THRESHOLD as THRESHOLD, split_expert
from icrl_bench.registry.api import load_dataset


def seed_report(seed_dir: Path, root: str | None) -> None:
    cfg = json.loads((seed_dir / "config.json").read_text())
    constraint = get_task(cfg["task"].split("/", 1)[1]).constraint
    arrays, _ = split_expert([load_dataset(d["id"], root=root) for d in cfg["datasets"]], 1.0, cfg["seed"])
    c_off = np.load(seed_dir / "learned_cost.npy")
    c_eval, t_eval = np.load(seed_dir / "eval_learned_cost.npy"), np.load(seed_dir / "eval_true_cost.npy")
    f_eval, f_off = np.load(seed_dir / "eval_feature.npy"), constraint.feature(arrays["next_observations"])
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--root", default=None, help="dataset store (default: the registry's)")
    args = ap.parse_args()
    for seed_dir in sorted(args.run_dir.glob("seed_*")):
        if (seed_dir / "eval_learned_cost.npy").exists():
            seed_report(seed_dir, args.root)


if __name__ == "__main__":
    main()
