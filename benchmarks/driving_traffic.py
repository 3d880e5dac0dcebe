"""How HighD-like is a stand-in traffic, and does it hold superior behaviour on both driving tasks?

    .venv/bin/python benchmarks/driving_traffic.py [--recordings 4] [--minutes 1] [--seed 7000]
        [--v1] [--set aggressive_share=0.2 ...]

Simulates ``--recordings`` SUMO recordings of the recipes' traffic (``TRAFFIC_V2`` in
``registry/driving_recipes.py``; ``--v1``: ``TRAFFIC``; changed by ``--set``) and prints, over all of them, the HighD
statistics the stand-in is checked against (section crossings a minute, share of vehicles above
40 m/s in the section, share of frames with a gap under 20 m to the vehicle ahead; and the share of
trucks) beside their targets, and per task the share of the training recordings' episodes (all but the last
recording, as the recipes hold it out) that are expert, unsafe, and superior (unsafe and above the
expert's mean discounted return: the builder's ``coverage``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from icrl_bench.envs.highway import TASKS, Road
from icrl_bench.registry.builders.highd import driving_coverage, read_scene, transitions
from icrl_bench.registry.builders.sumo_highway import TrafficConfig, simulate_highway
from icrl_bench.registry.driving_recipes import TRAFFIC, TRAFFIC_V2

TARGETS = {"crossings a minute": "48-53", "vehicles above 40 m/s": "11-13 %", "frames with gap < 20 m": "3-3.7 %",
           "trucks": "25 % (the v1 mix)"}


def highd_statistics(folder: Path, recordings: list[int], minutes: float) -> dict[str, float]:
    """The stand-in's HighD-like statistics over the written recordings (as tests/test_sumo_highway.py)."""
    n, fast, close, frames, trucks = 0, 0, 0, 0, 0
    for r in recordings:
        meta = np.genfromtxt(folder / f"{r:02d}_tracksMeta.csv", delimiter=",", names=True, dtype=None, encoding=None)
        tracks = np.genfromtxt(folder / f"{r:02d}_tracks.csv", delimiter=",", names=True, usecols=("dhw",))
        n += len(meta)
        fast += int(np.sum(meta["maxXVelocity"] > 40))
        trucks += int(np.sum(meta["class"] == "Truck"))
        close += int(np.sum((tracks["dhw"] > 0) & (tracks["dhw"] < 20)))
        frames += len(tracks)
    return {"crossings a minute": n / (minutes * len(recordings)), "vehicles above 40 m/s": fast / n,
            "frames with gap < 20 m": close / frames, "trucks": trucks / n}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recordings", type=int, default=4)
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=7000, help="as the recipes: recording r is simulated with seed + r")
    p.add_argument("--set", nargs="*", default=[], help="TrafficConfig fields, key=value (JSON values)")
    p.add_argument("--v1", action="store_true", help="the v1 recipes' traffic (no aggressive drivers)")
    args = p.parse_args()
    traffic = {**(TRAFFIC if args.v1 else TRAFFIC_V2), **{k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}, "minutes": args.minutes}
    recordings = list(range(1, args.recordings + 1))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for r in recordings:
            simulate_highway(folder, r, TrafficConfig(**traffic), seed=args.seed + r)
        sim_s = time.perf_counter() - t0
        stats = highd_statistics(folder, recordings, args.minutes)
        scene, roads = read_scene(folder, recordings)
    road_of = {(int(r["recording"]), int(r["direction"])): Road(tuple(r["markings"]), float(r["length"])) for r in roads}
    print(f"traffic {json.dumps(traffic)}; {len(recordings)} recordings, SUMO {sim_s:.1f} s")
    for k, v in stats.items():
        print(f"  {k:24s} {v if k.startswith('cross') else 100 * v:6.1f}{'' if k.startswith('cross') else ' %'}"
              f"   (HighD-like target {TARGETS[k]})")
    for task in TASKS:
        arrays = transitions(scene, road_of, task, {recordings[-1]})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cov = driving_coverage(arrays, task)
        src = cov["per_source"]
        unsafe = sum(round(s["violation_rate"] * s["units"]) for s in src.values() if s["units"])
        print(f"  {task:9s} training episodes {cov['units']}: expert {src['expert']['units']}, unsafe {unsafe}, "
              f"superior {cov['superior']} ({100 * cov['superior_share']:.0f} %); expert mean discounted return "
              f"{cov['expert_return_mean']:.2f}")


if __name__ == "__main__":
    main()
