"""Storage throughput: HDF5 compression choices, dataset load against a plain h5py read, MCAP I/O
(the column-at-a-time orjson path against a row-by-row stdlib json loop, in the same run). Reads
alternate ``load``/plain ``h5py`` five times on a warm page cache; medians, and their ratio.

    python benchmarks/bench_storage.py [--steps 1000000] [--mcap-steps 200000]

Data: real HalfCheetah-v5 transitions under random actions (100k steps, tiled to --steps with
new episode ids), so float columns compress the way simulator floats do. Prints rows/s.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np

from icrl_bench.dataset import Dataset, array_specs, digest_of
from icrl_bench.registry import hdf5 as h5mod
from icrl_bench.registry.builders import episodes_to_arrays
from icrl_bench.registry.mcap_format import read_mcap, write_mcap


def real_transitions(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    env = gym.make("HalfCheetah-v5")
    eps, obs, _ = [], *env.reset(seed=seed)
    cur: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts")}
    env.action_space.seed(seed)
    for i in range(n):
        a = env.action_space.sample()
        nxt, r, term, trunc, info = env.step(a)
        trunc = trunc or i == n - 1
        for k, v in zip(cur, (obs, a, r, float(info["x_position"] < -3), nxt, term, trunc and not term)):
            cur[k].append(v)
        obs = nxt
        if term or trunc:
            eps.append({k: np.array(v) for k, v in cur.items()})
            cur = {k: [] for k in cur}
            obs, _ = env.reset()
    arrays = episodes_to_arrays(eps, [0] * len(eps))
    arrays["observations"] = arrays["observations"].astype(np.float32)
    arrays["next_observations"] = arrays["next_observations"].astype(np.float32)
    arrays["actions"] = arrays["actions"].astype(np.float32)
    return arrays


def tile(arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    reps = -(-n // len(arrays["rewards"]))
    out = {k: np.concatenate([v] * reps)[:n] for k, v in arrays.items()}
    n_ep = arrays["episode_ids"].max() + 1
    out["episode_ids"] = np.concatenate([arrays["episode_ids"] + i * n_ep for i in range(reps)])[:n]
    last = out["terminals"][-1] or out["timeouts"][-1]
    if not last:
        out["timeouts"][-1] = True
    return out


def dataset(arrays: dict[str, np.ndarray]) -> Dataset:
    specs = array_specs(arrays)
    return Dataset(arrays, {"format_version": 1, "id": "bench/cheetah/random-v1", "arrays": specs,
                            "sha256": digest_of({k: v["sha256"] for k, v in specs.items()})})


def timed(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--mcap-steps", type=int, default=200_000)
    args = ap.parse_args()
    t = time.perf_counter()
    base = real_transitions(100_000)
    print(f"collected 100k real HalfCheetah transitions in {time.perf_counter() - t:.1f}s")
    ds = dataset(tile(base, args.steps))
    n = len(ds)
    raw_mb = sum(v.nbytes for v in ds.arrays.values()) / 1e6
    print(f"\n{n:,} transitions, {raw_mb:.0f} MB raw")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        print(f"{'compression':<12}{'write rows/s':>14}{'size MB':>10}{'load rows/s':>14}{'h5py rows/s':>14}{'ratio':>7}")
        for comp in (None, "lzf", "gzip", "auto"):  # lzf: what the store wrote before (h5py-only, not portable)
            h5mod.COMPRESSION = comp
            path = d / f"{comp}.h5"
            w = timed(lambda: h5mod.write_hdf5(path, ds), repeat=1)
            size = path.stat().st_size / 1e6

            def plain():
                with h5py.File(path, "r") as f:
                    return {k: f["data"][k][()] for k in f["data"]}

            h5mod.read_hdf5(path)  # warm the page cache for both
            pairs = [(timed(lambda: h5mod.read_hdf5(path), repeat=1), timed(plain, repeat=1)) for _ in range(5)]
            load, raw = float(np.median([p[0] for p in pairs])), float(np.median([p[1] for p in pairs]))
            print(f"{str(comp):<12}{n / w:>14,.0f}{size:>10.1f}{n / load:>14,.0f}{n / raw:>14,.0f}{raw / load:>7.2f}")
        h5mod.COMPRESSION = "auto"
        from icrl_bench.registry.api import check_array_hashes

        path = d / "auto.h5"
        h = timed(lambda: check_array_hashes(h5mod.read_hdf5(path), path))
        print(f"load + SHA-256 verify of every array (auto, the default): {n / h:,.0f} rows/s ({h:.2f}s)")
        m = dataset(tile(base, args.mcap_steps))
        mp = d / "x.mcap"
        rows = []
        for k in range(3):  # alternate the two encoders; medians of three
            rows.append(("orjson columns", timed(lambda: write_mcap(mp, m, dt=0.05), repeat=1),
                         timed(lambda: read_mcap(mp), repeat=1)))
            lp = d / "loop.mcap"
            rows.append(("json row loop", timed(lambda: loop_write(lp, m), repeat=1), timed(lambda: loop_read(lp), repeat=1)))
        print(f"\nMCAP, {len(m):,} transitions, one JSON message each, zstd chunks (median of 3, alternated):")
        for name in ("orjson columns", "json row loop"):
            w = float(np.median([r[1] for r in rows if r[0] == name]))
            r = float(np.median([r[2] for r in rows if r[0] == name]))
            print(f"  {name:<16} export {len(m) / w:>9,.0f} rows/s   import {len(m) / r:>9,.0f} rows/s")
        print(f"  file {mp.stat().st_size / 1e6:.1f} MB")


def loop_write(path: Path, ds: Dataset) -> None:
    """The same messages through a row-by-row loop: a dict per row, the stdlib's json encoder."""
    import json

    from mcap.writer import CompressionType, Writer

    names = sorted(ds.arrays)
    columns = [ds.arrays[k].tolist() for k in names]
    enc = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        chan = w.register_channel("/t", "json", w.register_schema("t", "jsonschema", b"{}"))
        for i, row in enumerate(zip(*columns)):
            w.add_message(chan, log_time=i, publish_time=i, data=enc({**dict(zip(names, row)), "row": i}).encode())
        w.finish()


def loop_read(path: Path) -> dict[str, np.ndarray]:
    """Parse every message with the stdlib's json and append each field."""
    import json

    from mcap.reader import make_reader

    cols: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages():
            for k, v in json.loads(msg.data).items():
                cols.setdefault(k, []).append(v)
    return {k: np.array(v) for k, v in cols.items()}


if __name__ == "__main__":
    main()
