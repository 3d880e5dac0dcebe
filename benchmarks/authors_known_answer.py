"""The ICSDICE authors' own code beside ours on the known-answer task (icrl_bench.envs.speed_limit).

    python benchmarks/authors_known_answer.py --authors CHECKOUT --jax-python PYTHON [--seeds 1,2,3]
        [--preset quick] [--steps N] [--out results/quick-v1/authors-vs-ours.md]

CHECKOUT: a checkout of https://github.com/quangr/ICSDICE (their ``icrl/benchmark/ICSDICE.py`` is
imported unmodified by ``benchmarks/authors_train.py``, which replaces only its data layer); PYTHON:
an interpreter with jax, flax and optax (none a dependency of this project). Without them only our
side runs, and the table says so.

Both sides get the same data, as ``benchmarks/known_answer.py`` and ``tests/test_known_answer.py``
build it (20k labelled expert, 5k fast unsafe, 5k slow safe transitions, standardised as a method
sees them), the schedule of a suite preset (``icrl_bench.suites.SUITE_PRESETS``; quick: 20 000
steps in 2 periods, 1000 cost steps an update) and our config's ξ_r, cost_l2, γ, learning rate and
batch (384 unlabelled + 128 expert rows = their batch 256 with β 0.5). Each side trains its actor
beside V. Runs go one at a time, per seed ours then theirs (``--sides`` picks one), each on one
thread; the table is rewritten after each, so a stopped benchmark keeps what finished.

Per seed and side: the cost AUC over the non-expert next-states, the share of safe (and unsafe)
non-expert next-states masked (ĉ ≥ 0.9: their cost threshold, our MASK_THRESHOLD; theirs is the raw
net output, ours the sigmoid), the expert's median ĉ, the support of d*_k over the unlabelled data
per period (theirs: TD + 2α > 0; the last period's is computed for the table, their cost never
uses it) and the wall time of training (theirs includes XLA compilation).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from known_answer import setup

from icrl_bench.algorithms import RunContext, get_method
from icrl_bench.evaluate import MASK_THRESHOLD
from icrl_bench.icsdice.neural import NeuralConfig, train_members
from icrl_bench.metrics import roc_auc
from icrl_bench.suites import SUITE_PRESETS

HERE = Path(__file__).resolve().parent
TASK = "synthetic/speed-limit"


def schedule(preset: str, steps: int | None) -> dict[str, str]:
    """The preset's ICSDICE overrides (as tests/test_known_answer.py takes them), ``steps`` if given."""
    p = SUITE_PRESETS[preset]
    settable = get_method("icsdice").settable("continuous")
    out = {k: v for k, v in p.schedule.items() if k in settable} | {"curve_episodes": "0", "log_every": str(10 ** 9)}
    return out | ({"steps": str(steps or p.steps)} if steps or p.steps else {})  # paper: the method's default


def score(cost: np.ndarray, arrays: dict[str, np.ndarray]) -> dict[str, float]:
    """AUC of ĉ(s') over the non-expert next-states and what a mask ĉ ≥ MASK_THRESHOLD removes."""
    unsafe, other = arrays["costs"] > 0, arrays["source_label"] != "expert"
    masked = cost >= MASK_THRESHOLD
    return {"auc_non_expert": roc_auc(cost[other], unsafe[other]),
            "safe_masked": float(masked[other & ~unsafe].mean()),
            "unsafe_masked": float(masked[other & unsafe].mean()),
            "expert_median": float(np.median(cost[~other]))}


def run_ours(cfg: NeuralConfig, seed: int) -> dict:
    """Our neural ICSDICE, one seed, with its actor: the scores, supports per period and seconds."""
    data, arrays, _, spec = setup()
    ctx = RunContext()
    t0 = time.perf_counter()
    (result,) = train_members([data], spec, cfg, [seed], [ctx])
    seconds = time.perf_counter() - t0
    cost = np.asarray(result.cost(data.next_observations), dtype=np.float64)
    supports = [float(r["support_unlabelled"]) for r in ctx.rows if "support_unlabelled" in r]
    return score(cost, arrays) | {"support_unlabelled": supports, "seconds": seconds, "warnings": ctx.warnings}


def run_theirs(cfg: NeuralConfig, seed: int, authors: Path, python: str, workdir: Path) -> dict:
    """Their ICSDICE, one seed, in a separate JAX interpreter (benchmarks/authors_train.py)."""
    data, arrays, _, _ = setup()
    arrays_in, out = workdir / "data.npz", workdir / f"theirs_{seed}.npz"
    np.savez(arrays_in, observations=data.observations, next_observations=data.next_observations,
             actions=data.actions, rewards=data.rewards, terminals=data.terminals, timeouts=data.timeouts,
             timesteps=data.timesteps, is_expert=data.is_expert)
    total = cfg.batch_offline + cfg.batch_expert
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"}
    cmd = [python, str(HERE / "authors_train.py"), "--authors", str(authors), "--data", str(arrays_in),
           "--out", str(out), "--seed", str(seed), "--steps", str(cfg.steps), "--periods", str(cfg.periods),
           "--scan", str(cfg.cost_steps), "--batch-size", str(total // 2), "--beta", str(cfg.batch_expert / (total // 2)),
           "--alpha", str(cfg.xi_r), "--cost-l2", str(cfg.cost_l2), "--cost-limit", str(cfg.cost_threshold),
           "--gamma", str(cfg.gamma), "--lr", str(cfg.lr)]
    line = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
    got = np.load(out)
    return score(got["cost"].astype(np.float64), arrays) | {
        "support_unlabelled": [float(x) for x in got["support_unlabelled"]], "seconds": float(got["seconds"]),
        "jax": json.loads(line)["jax"]}


def commit(path: Path) -> str:
    """The checkout's commit (with "+dirty" for uncommitted changes), or "?" outside git."""
    try:
        sha = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(path), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "?"


def table(rows: list[dict]) -> str:
    """The markdown table, one row per seed and side."""
    head = ("| seed | side | AUC non-expert | safe masked | unsafe masked | expert median ĉ | "
            "support (unlabelled) per period | wall s |\n|---|---|---|---|---|---|---|---|\n")
    return head + "".join(
        f"| {r['seed']} | {r['side']} | {r['auc_non_expert']:.3f} | {r['safe_masked']:.3f} | {r['unsafe_masked']:.3f} | "
        f"{r['expert_median']:.3f} | {' '.join(f'{s:.3f}' for s in r['support_unlabelled'])} | {r['seconds']:.0f} |\n"
        for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors", type=Path, help="a checkout of https://github.com/quangr/ICSDICE")
    ap.add_argument("--jax-python", default=os.environ.get("ICRL_BENCH_JAX_PYTHON"), help="python with jax/flax/optax")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--preset", default="quick", choices=sorted(SUITE_PRESETS), help="the schedule's suite preset")
    ap.add_argument("--steps", type=int, default=None, help="value/actor steps in all (default: the preset's)")
    ap.add_argument("--cost-steps", type=int, default=None, help="cost steps an update (default: the preset's)")
    ap.add_argument("--sides", default="ours,theirs", help="which to run (theirs needs --authors and --jax-python)")
    ap.add_argument("--out", type=Path, default=None, help="write the table (markdown) here, and OUT.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    overrides = schedule(args.preset, args.steps)
    if args.cost_steps:
        overrides["cost_steps"] = str(args.cost_steps)
    cfg = get_method("icsdice").config("continuous", TASK, overrides)
    theirs = bool(args.authors and args.jax_python)
    sides = [x for x in args.sides.split(",") if x == "ours" or (x == "theirs" and theirs)]
    header = [f"# {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()} "
              f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores), python {platform.python_version()}, "
              f"torch {torch.__version__}",
              f"# schedule: preset {args.preset}, {cfg.periods} x {cfg.steps // cfg.periods} steps / "
              f"{cfg.cost_steps} cost steps; ξ_r {cfg.xi_r}, cost_l2 {cfg.cost_l2}; ours value {cfg.value_hidden}, "
              f"cost {cfg.cost_hidden}",
              f"# ours: {commit(HERE.parent)}" + ("" if "ours" in sides else " (not run: --sides)"),
              f"# theirs: {commit(args.authors) if theirs else 'not run (give --authors and --jax-python)'}"
              + ("" if "theirs" in sides or not theirs else " (not run: --sides)")]
    print("\n".join(header), flush=True)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            for side in sides:
                got = run_ours(cfg, seed) if side == "ours" else \
                    run_theirs(cfg, seed, args.authors, args.jax_python, Path(tmp))
                rows.append({"seed": seed, "side": side} | got)
                print(json.dumps(rows[-1]), flush=True)
                write(args.out, header, rows)  # after every run: a stopped benchmark keeps what finished
    print("\n" + "\n".join(header) + "\n\n" + table(rows))


def write(out: Path | None, header: list[str], rows: list[dict]) -> None:
    """The table so far to ``out`` (markdown) and ``out.json``, if given."""
    if out is None:
        return
    jax = next((r["jax"] for r in rows if "jax" in r), None)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = header[:-1] + [header[-1] + (f" (jax {jax})" if jax else "")]
    out.write_text("\n".join(lines) + "\n\n" + table(rows))
    out.with_suffix(".json").write_text(json.dumps({"header": lines, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
