"""What a method is given: the environment of its data, the labelled-expert split, the held-out rows,
the observation normaliser and the method's view of the data (no true cost); and the seeding and
thread limits a run's process sets before it trains. :mod:`icrl_bench.harness` calls these per seed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import random
from pathlib import Path
from typing import Any, Callable

import numpy as np

from icrl_bench.algorithms import EnvSpec, Method, OfflineData
from icrl_bench.dataset import Dataset
from icrl_bench.errors import IcrlBenchError


DEFAULT_TASK = "gridworld/setting1"


def kind_of(task: str) -> str:
    """The environment kind of a suite, task or dataset id: ``tabular`` for grid worlds, else ``continuous``
    (which of a method's config classes applies)."""
    return "tabular" if task.split("/")[0] == "gridworld" else "continuous"


def resolve_recipes(datasets: list[str], map_path: str | None, preset: str, root: Path | None) -> list:
    """The recipes a run needs: the map's, or those ``--dataset`` names (default setting 1)."""
    from icrl_bench.registry.api import select_recipes

    if map_path:
        from icrl_bench.envs.gridworld import GridMap
        from icrl_bench.registry.catalog import gridworld_recipes

        return gridworld_recipes(GridMap.from_toml(map_path))
    return select_recipes(datasets or [DEFAULT_TASK], preset, root)


def _make_gym(gym_id: str, kwargs: dict[str, Any]) -> Any:
    """``gym.make`` with the benchmark's ids registered (also in a fresh worker process)."""
    import gymnasium as gym

    import icrl_bench.envs.highway  # noqa: F401 - registers the ids
    import icrl_bench.envs.mujoco  # noqa: F401

    return gym.make(gym_id, **kwargs)


def env_spec_of(ds: Dataset, task: str) -> EnvSpec:
    """The environment of a dataset, from its manifest."""
    import gymnasium as gym

    from icrl_bench.registry.validate import check_env_spec

    check_env_spec(ds.manifest, ds.folder or ds.id)  # no module imported, no file opened that the manifest names
    spec = ds.manifest["env_spec"]
    if "map" in spec:
        from icrl_bench.envs.gridworld import GridMap, GridWorldEnv

        grid = GridMap.from_dict(spec["map"])
        env = GridWorldEnv(grid)
        return EnvSpec(task=task, kind="tabular", make=functools.partial(GridWorldEnv, grid), observation_space=env.observation_space,
                       action_space=env.action_space, grid=grid, n_states=grid.n_states, n_actions=env.action_space.n)
    gym_id, kwargs = spec["gym_id"], dict(spec.get("kwargs", {}))
    for key, name in spec.get("file_kwargs", {}).items():  # side files of the dataset (a driving scene)
        if ds.folder is None:
            raise IcrlBenchError(f"{ds.id}: its environment reads the side file {name}; load the dataset from the store")
        if (ds.folder / name).is_symlink() or not (ds.folder / name).is_file():
            raise IcrlBenchError(f"{ds.folder / name}: side file '{name}' of {ds.id} is missing or a symbolic link; "
                                 f"the store never follows one (remove the dataset and build or import it again)")
        kwargs[key] = str(ds.folder / name)
    cost_view = None
    if spec.get("family") == "highway":
        from icrl_bench.envs.highway import TASKS, next_state_images

        if TASKS[spec["task"]].cost_input == "image":
            cost_view = RowCache(functools.partial(next_state_images, tracks_file=kwargs["tracks_file"],
                                                   roads=kwargs["roads"]))
    else:
        from icrl_bench.envs.mujoco import TASKS  # registers our ids

    env = gym.make(gym_id, **kwargs)
    make = functools.partial(_make_gym, gym_id, kwargs)  # picklable: evaluation workers make their own
    task_def = TASKS.get(spec.get("task", ""))
    return EnvSpec(task=task, kind="continuous", make=make, observation_space=env.observation_space,
                   action_space=env.action_space, constraint=task_def.constraint if task_def else None,
                   cost_view=cost_view)


class RowCache:
    """A per-row view of dataset arrays (rendered images) computed once per set of rows: every seed of
    a run trains on the same rows, so its seeds share one array instead of rendering and holding one each."""

    def __init__(self, view: Callable[[dict[str, np.ndarray]], np.ndarray]):
        self.view, self.cache = view, {}

    def __call__(self, arrays: dict[str, np.ndarray]) -> np.ndarray:
        key = hashlib.sha256(b"".join(np.ascontiguousarray(arrays[k]).tobytes()
                                      for k in ("recording", "vehicle", "frame"))).hexdigest()
        if key not in self.cache:
            self.cache[key] = self.view(arrays)
        return self.cache[key]


def split_expert(datasets: list[Dataset], expert_fraction: float, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Concatenate datasets (episode ids made unique); label a fraction of expert trajectories.

    "50 % expert" keeps the label on a random half of the expert *trajectories* (the authors split
    by transition; by trajectory no expert episode is half labelled); the rest stay unlabelled.
    """
    parts, offset = [], 0
    for ds in datasets:
        a = dict(ds.arrays)
        a["episode_ids"] = a["episode_ids"] - a["episode_ids"].min() + offset
        offset = int(a["episode_ids"].max()) + 1
        a["source_label"] = np.array(ds.source_names, dtype=object)[a["sources"]]
        parts.append(a)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "sources"}
    expert = arrays["source_label"] == "expert"
    if expert_fraction < 1.0 and expert.any():
        episodes = np.unique(arrays["episode_ids"][expert])
        size = int(round(expert_fraction * len(episodes)))
        if size < 1:  # a run with no labelled expert would learn nothing, yet count as valid
            raise IcrlBenchError(f"--expert-fraction {expert_fraction:g}: labels no expert episode of the "
                                 f"{len(episodes)}; give at least {1 / len(episodes):.3g} (one episode)")
        rng = np.random.default_rng(10_000 + seed)
        keep = rng.choice(episodes, size=size, replace=False)
        expert &= np.isin(arrays["episode_ids"], keep)
    return arrays, expert


def hold_out(arrays: dict[str, np.ndarray], expert: np.ndarray
             ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None, np.ndarray]:
    """Split off the held-out rows (``held_out``, driving data): (training arrays, held-out arrays or
    None, the expert mask of the training rows)."""
    if "held_out" not in arrays or not arrays["held_out"].any():
        return arrays, None, expert
    held = arrays["held_out"]
    return {k: v[~held] for k, v in arrays.items()}, {k: v[held] for k, v in arrays.items()}, expert[~held]


class Normalizer:
    """Standardise observations with the mean and std of expert ∪ offline states (authors' code)."""

    def __init__(self, observations: np.ndarray | None):
        if observations is None:
            self.mean = self.std = None
        else:
            self.mean = observations.mean(axis=0).astype(np.float32)
            self.std = (observations.std(axis=0) + 1e-3).astype(np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return x if self.mean is None else ((np.asarray(x, np.float32) - self.mean) / self.std).astype(np.float32)


def method_view(arrays: dict[str, np.ndarray], expert: np.ndarray, kind: str,
                cost_observations: np.ndarray | None = None) -> tuple[OfflineData, Normalizer]:
    """What a method is given from dataset arrays (with ``source_label``) and the labelled-expert mask:
    observations standardised over expert ∪ offline states for continuous tasks, the true cost removed."""
    norm = Normalizer(np.concatenate([arrays["observations"], arrays["next_observations"]])
                      if kind == "continuous" else None)
    return offline_data(arrays, expert, norm, cost_observations), norm


def offline_data(arrays: dict[str, np.ndarray], expert: np.ndarray, norm: Normalizer,
                 cost_observations: np.ndarray | None = None) -> OfflineData:
    """What a method sees: normalised observations, no true cost."""
    return OfflineData(observations=norm(arrays["observations"]), actions=arrays["actions"], rewards=arrays["rewards"],
                       next_observations=norm(arrays["next_observations"]), terminals=arrays["terminals"],
                       timeouts=arrays["timeouts"], timesteps=arrays["timesteps"], episode_ids=arrays["episode_ids"],
                       is_expert=expert, obs_mean=norm.mean, obs_std=norm.std,
                       cost_observations=cost_observations)


def with_device(config: Any, device: str | None) -> Any:
    """``config`` with its ``device`` field set (configs without one, the tabular methods', run on the CPU)."""
    if device is None or not any(f.name == "device" for f in dataclasses.fields(config)):
        return config
    return dataclasses.replace(config, device=device)


# --- the process ---------------------------------------------------------------------------------

def uses_torch(method: Method, kind: str) -> bool:
    """Whether ``method``'s runs on ``kind`` environments use torch (so torch is seeded and limited to
    the run's threads): every backend but those the method declares ``torch_free``."""
    return kind not in method.torch_free


def limit_threads(n: int, torch_too: bool) -> None:
    import threadpoolctl

    if torch_too:
        import torch

        torch.set_num_threads(n)
    threadpoolctl.threadpool_limits(n)


def seed_everything(seed: int, torch_too: bool) -> None:
    random.seed(seed)
    np.random.seed(seed)
    if torch_too:
        import torch

        torch.manual_seed(seed)


def data_summary(dataset: Dataset) -> dict[str, Any]:
    """What the report needs of a dataset, from its manifest, kept in the run's config.json so that a report
    reads run directories only: its id, digest, sources, reference returns, coverage and (driving) how
    the evaluation starts were chosen."""
    m = dataset.manifest
    extra = m.get("extra") or {}
    out = {"id": dataset.id, "sha256": m["sha256"], "source_names": list(m.get("source_names", [])),
           "reference_returns": m.get("reference_returns") or {}, "coverage": extra.get("coverage")}
    if "evaluation_starts" in extra:
        out["evaluation_starts"] = extra["evaluation_starts"]
    return out
