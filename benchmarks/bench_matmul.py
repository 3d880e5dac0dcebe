"""The rate of one fp32 matrix product on one core, through the libraries both ICSDICE steps use.

    python benchmarks/bench_matmul.py [--jax-python PYTHON] [--cpu 1] [--rounds 5] [--reps 200]

Times ``torch.mm``, ``torch.baddbmm`` (a batched affine layer of one member, as our networks compute
it), numpy's ``@`` (OpenBLAS) and, with ``--jax-python`` (an interpreter with jax), a jitted
``jax.numpy`` product, on the products of our networks' hidden layers: 1024 rows (V on the states and
next-states of a batch) by 256 or 512 (default and authors' widths). Each side runs ``--reps``
products per round; printed: the median over the rounds in GFLOP/s (2·m·k·n per product). One thread
each (XLA's single-threaded Eigen), all pinned to ``--cpu``. Both sides' steps are mostly such
products, so their rate bounds what a step of equal matrix work can gain (README, "Speed").
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

SHAPES = ((1024, 256, 256), (1024, 512, 512))

JAX_SIDE = """
import os, statistics, sys, time
os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
import jax, jax.numpy as jnp, numpy as np
rounds, reps = int(sys.argv[1]), int(sys.argv[2])
f = jax.jit(lambda a, b: a @ b)
for m, k, n in {shapes}:
    a = jnp.asarray(np.random.randn(m, k).astype(np.float32)); b = jnp.asarray(np.random.randn(k, n).astype(np.float32))
    f(a, b).block_until_ready()
    ts = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(reps):
            out = f(a, b)
        out.block_until_ready()
        ts.append((time.perf_counter() - t) / reps)
    print(2 * m * k * n / statistics.median(ts) / 1e9)
""".format(shapes=SHAPES)


def rate(fn, flops: int, rounds: int, reps: int) -> float:
    """GFLOP/s of ``fn`` (one product), the median over ``rounds`` of ``reps`` calls."""
    fn()
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        times.append((time.perf_counter() - t) / reps)
    return flops / statistics.median(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jax-python", default=None, help="an interpreter with jax, for the jax column")
    ap.add_argument("--cpu", type=int, default=None, help="pin every side to this core")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    import numpy as np
    import torch

    torch.set_num_threads(1)
    jax_rates = [None] * len(SHAPES)
    if args.jax_python:  # its own process (this one's affinity is inherited), before ours: one at a time
        out = subprocess.run([args.jax_python, "-c", JAX_SIDE, str(args.rounds), str(args.reps)], check=True,
                             capture_output=True, text=True).stdout.split()
        jax_rates = [float(x) for x in out]
    print("| product | torch.mm | torch.baddbmm | numpy (OpenBLAS) | jax (jit) |")
    print("|---|---|---|---|---|")
    for (m, k, n), jx in zip(SHAPES, jax_rates):
        a, b = torch.randn(m, k), torch.randn(k, n)
        a3, b3, bias = a[None], b[None], torch.randn(1, 1, n)
        an, bn = a.numpy(), b.numpy()
        flops = 2 * m * k * n
        cols = [rate(lambda: torch.mm(a, b), flops, args.rounds, args.reps),
                rate(lambda: torch.baddbmm(bias, a3, b3), flops, args.rounds, args.reps),
                rate(lambda: an @ bn, flops, args.rounds, args.reps)]
        print(f"| {m}×{k} · {k}×{n} | " + " | ".join(f"{c:.1f}" for c in cols) + f" | {'—' if jx is None else f'{jx:.1f}'} |",
              flush=True)


if __name__ == "__main__":
    sys.exit(main())
