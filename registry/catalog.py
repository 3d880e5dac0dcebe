"""The catalogue of dataset recipes: what each id is built from, by which builder, with which seed.

A recipe's fingerprint (builder, config, seed) is frozen per version in ``recipes.lock.json``;
changing a recipe without bumping ``-vN`` fails the tests and is refused by the store.
To add or bump a recipe, edit this file (grid worlds), ``mujoco_recipes.py`` or ``driving_recipes.py``, then run ``python -m icrl_bench.registry.catalog``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from icrl_bench.envs.gridworld import SETTINGS, GridMap, load_setting
from icrl_bench.errors import RecipeError
from icrl_bench.registry.driving_recipes import driving_recipes
from icrl_bench.registry.mujoco_recipes import PRESETS, mujoco_recipes
from icrl_bench.registry.recipe import Recipe

DATA_PRESETS = tuple(PRESETS)  # the sizes of the MuJoCo data (registry.mujoco_recipes.PRESETS)
DATA_SUITES = ("gridworld", "mujoco", "driving")
EXPORT_FORMATS = ("hdf5", "mcap", "d4rl", "minari")  # what `data export` writes (registry.api.export_dataset)
LOCK_FILE = Path(__file__).resolve().parent / "recipes.lock.json"


def gridworld_recipes(grid: GridMap, env_name: str | None = None, seed: int | None = None) -> list[Recipe]:
    """The expert and random-walk recipes of one grid map (a paper setting or a user map)."""
    env = env_name or user_env_name(grid)
    base = {"map": grid.to_dict(), "gamma": 0.99, "expert_penalty": 100.0, "reference_episodes": 100}
    k = int(grid.fingerprint(), 16) % 1000 if seed is None else seed
    return [
        Recipe(f"gridworld/{env}/expert-v1", "gridworld.expert", base, seed=100 + k,
               description=f"{grid.n_expert_trajectories} value-iteration expert trajectories on {grid.name} "
                           f"(reward r - 100c, ties between optimal actions sampled uniformly)",
               suite="gridworld"),
        Recipe(f"gridworld/{env}/random-walk-v1", "gridworld.random-walk", base, seed=200 + k,
               description=f"{grid.n_random_walks} self-avoiding random walks from each of "
                           f"{len(grid.random_walk_starts)} start cells on {grid.name}, ignoring the constraint",
               suite="gridworld"),
    ]


def user_env_name(grid: GridMap) -> str:
    """Store name of a user map: its name and a content hash, so an edited map is a new dataset."""
    slug = re.sub(r"[^a-z0-9]+", "-", grid.name.lower()).strip("-") or "map"
    return f"user-{slug}-{grid.fingerprint()}"


def _catalogue() -> list[Recipe]:
    recipes: list[Recipe] = []
    for k in SETTINGS:
        recipes += gridworld_recipes(load_setting(k), env_name=f"setting{k}", seed=k)
    return recipes + mujoco_recipes() + driving_recipes()


CATALOGUE: list[Recipe] = _catalogue()


def find(selectors: list[str] | None = None, suite: str | None = None, preset: str | None = None,
         extra: list[Recipe] | None = None) -> list[Recipe]:
    """Recipes matching full ids or task prefixes (``gridworld/setting2``), a suite and a preset."""
    pool = CATALOGUE + list(extra or [])
    if suite not in (None, "all") and suite not in DATA_SUITES:
        raise RecipeError(f"unknown suite '{suite}'; choose one of {', '.join(DATA_SUITES + ('all',))}")
    if preset is not None and preset not in DATA_PRESETS:
        raise RecipeError(f"unknown preset '{preset}'; choose one of {', '.join(DATA_PRESETS)}")
    in_suite = [r for r in pool if suite in (None, "all") or r.suite == suite]
    out = [r for r in in_suite if r.preset is None or preset is None or r.preset == preset]
    if selectors:
        chosen = []
        for sel in selectors:
            sel = sel.rstrip("/")
            exact = [r for r in in_suite if r.id == sel]  # a full id names its preset itself
            hits = exact or [r for r in out if r.id.startswith(sel + "/") and not r.by_id_only]
            if not hits:
                known = sorted({r.task for r in pool})
                raise RecipeError(f"no recipe matches '{sel}' (tasks: {', '.join(known)}; or a full id from `icrl-bench data list --all`)")
            chosen += [h for h in hits if h not in chosen]
        out = chosen
    return out


def lock_entries(recipes: list[Recipe] | None = None) -> dict[str, str]:
    return {r.id: r.fingerprint() for r in (recipes or CATALOGUE)}


#: The digest (manifest ``sha256``, over the arrays) of each catalogue id's data, beside the recipe lock:
#: the recipe pins what goes in, this what comes out. A build or an import under a pinned id with other
#: content is refused, so nothing can pass off other data as a catalogue dataset. One digest per id, for
#: every machine: grid-world and driving builds give the same bytes on every CPU measured, and MuJoCo
#: recipes from their portable versions on (``config["kernels"]``, registry/kernels.py) are built in the
#: portable kernel mode. Ids of earlier versions stay pinned (to the first machine's bytes) as they stay in
#: the recipe lock. Pins come from builds on the tested library versions (``python -m
#: icrl_bench.registry.pin STORE``); ids not pinned yet (paper preset builds nobody has run here) are
#: checked by their recipe alone.
DIGESTS_FILE = Path(__file__).resolve().parent / "digests.lock.json"
PINNED: dict[str, str] = json.loads(DIGESTS_FILE.read_text())["digests"] if DIGESTS_FILE.exists() else {}


def pinned_digest(dataset_id: str) -> str | None:
    """The digest a catalogue id's data must have (None: not pinned yet)."""
    return PINNED.get(dataset_id)


if __name__ == "__main__":  # regenerate the lock after adding or bumping a recipe (pins: registry/pin.py)
    old = json.loads(LOCK_FILE.read_text()) if LOCK_FILE.exists() else {}
    new = lock_entries()
    changed = [i for i in new if i in old and old[i] != new[i]]
    if changed:
        raise SystemExit(f"recipe {changed[0]} changed without a version bump; bump its -vN instead")
    LOCK_FILE.write_text(json.dumps({**old, **new}, indent=2, sort_keys=True) + "\n")
    print(f"wrote {LOCK_FILE} ({len(new)} recipes)")
