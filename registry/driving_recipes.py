"""The driving recipes (paper §6.4, Table 2): the SUMO stand-in's presets, and the recipes of a
user's folder of real HighD recordings.

* ``driving/<task>/standin-<preset>-vN``: SUMO traffic (:mod:`icrl_bench.registry.builders.sumo_highway`)
  written in the HighD layout and read back by the HighD reader; the last recording is held out.
* ``highd/<task>/recordings-<hash>-vN``: a folder of real HighD recordings, registered by
  ``icrl-bench build-data --suite driving --highd DIR``; ``<hash>`` names the recordings' content,
  so other recordings are another id. Never part of the catalogue (nothing of HighD is shipped).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from icrl_bench.envs.highway import TASKS as DRIVING_TASKS
from icrl_bench.registry.recipe import Recipe

#: Recordings (each ``minutes`` long) per preset; the last one is the held-out test recording.
#: 25 Hz traffic gives about 50 section crossings per simulated minute (issue #14's measurement).
STANDIN_PRESETS: dict[str, dict] = {
    "smoke": {"recordings": [1, 2], "minutes": 0.5},
    "quick": {"recordings": [1, 2, 3, 4], "minutes": 1.0},
    "paper": {"recordings": list(range(1, 13)), "minutes": 5.0},
}
#: HighD-like traffic (issue #14): 1,600 vehicles/h per direction, 22 % fast cars, 25 % trucks.
TRAFFIC = {"flow_per_hour": 1600.0, "fast_share": 0.22, "truck_share": 0.25}
#: v2 (issue #35): the same traffic with packs of aggressive drivers (a fifth of the arrivals, four drivers
#: each, at the same 1,600 vehicles/h), who speed above 40 m/s, tailgate under 20 m and arrive sooner, so
#: that on both tasks a quarter of the episodes or more are superior (docs/driving.md measures it).
TRAFFIC_V2 = {**TRAFFIC, "aggressive_share": 0.2, "pack_size": 4}
VERSION = 2
_SEEDS = {"velocity": 7000, "distance": 7000}  # one traffic for both tasks: only the cost differs


def driving_recipes() -> list[Recipe]:
    """The stand-in's recipes: one dataset per task and preset."""
    out = []
    for preset, p in STANDIN_PRESETS.items():
        for task, t in DRIVING_TASKS.items():
            # eval_starts "safe": no evaluation ego starts in violation of the task's constraint (v2 on)
            config = {"task": task, "recordings": p["recordings"], "test_recordings": p["recordings"][-1:],
                      "minutes": p["minutes"], "traffic": TRAFFIC_V2, "eval_starts": "safe"}
            out.append(Recipe(f"driving/{task}/standin-{preset}-v{VERSION}", "driving.standin", config, seed=_SEEDS[task],
                              description=f"SUMO stand-in for HighD, {len(p['recordings'])} recordings of "
                                          f"{p['minutes']:g} min (the last held out); cost: {t.cost_text}",
                              suite="driving", preset=preset))
    return out


def highd_recipes(folder: Path, test_share: float = 0.2) -> list[Recipe]:
    """Recipes of a folder of real HighD recordings: the last ``test_share`` of them held out."""
    from icrl_bench.registry.builders.highd import file_hashes, find_recordings

    folder = Path(folder).resolve()
    recordings = find_recordings(folder)
    hashes = file_hashes(folder, recordings)
    tag = hashlib.sha256(json.dumps(hashes, sort_keys=True).encode()).hexdigest()[:10]
    n_test = max(1, round(test_share * len(recordings))) if len(recordings) > 1 else 0
    test = recordings[len(recordings) - n_test:]
    return [Recipe(f"highd/{task}/recordings-{tag}-v2", "driving.highd",
                   {"task": task, "folder": str(folder), "recordings": recordings, "test_recordings": test,
                    "file_hashes": hashes, "eval_starts": "safe"}, seed=0,
                   description=f"HighD recordings {recordings[0]:02d}-{recordings[-1]:02d} of {folder} "
                               f"({len(test)} held out); cost: {t.cost_text}", suite="highd")
            for task, t in DRIVING_TASKS.items()]
