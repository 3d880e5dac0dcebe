"""The offline safe-RL ecosystem's way in: a flat D4RL-layout HDF5 file, and the DSRL way of working.

``write_d4rl`` writes every array at the file's root (``observations``, ``next_observations``,
``actions``, ``rewards``, ``costs``, ``terminals``, ``timeouts``, and ``episode_ids``, ``timesteps``,
``sources``), the layout the loaders of D4RL, DSRL, OSRL, CORL and d3rlpy read; the manifest, the id
and the SHA-256 digest sit in root attributes. :class:`SafeOfflineData` offers DSRL's
``get_dataset()``, ``set_target_cost()`` and ``get_normalized_score()`` on a stored dataset, so an
offline safe-RL method written against DSRL runs on our data without installing DSRL (which pins
gymnasium 0.28 and cannot be installed beside this project)::

    from icrl_bench.registry.d4rl import SafeOfflineData

    data = SafeOfflineData("mujoco/halfcheetah-obstacle/sac-quick-v3")
    batch = data.get_dataset()               # {"observations": (N, 18) float32, ..., "costs": (N,)}
    env = data.make_env()                    # the task, with info["cost"]
    reward, cost = data.get_normalized_score(episode_return, episode_cost)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import numpy as np

from icrl_bench.dataset import Dataset
from icrl_bench.errors import DatasetError
from icrl_bench.files import dumps, fsync_path
from icrl_bench.registry.hdf5 import LIBVER, set_text_attrs, write_arrays
from icrl_bench.registry.store import Store
from icrl_bench.registry.validate import check_env_spec

#: The keys every D4RL-style loader asserts (DSRL's get_dataset checks exactly these).
D4RL_KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")


def write_d4rl(path: Path, dataset: Dataset) -> None:
    """One flat HDF5 file: every array at the root, in the store's portable format (fsynced)."""
    with h5py.File(path, "w", libver=LIBVER) as f:
        set_text_attrs(f, {"icrl_bench_id": str(dataset.manifest.get("id", "")),
                           "icrl_bench_sha256": str(dataset.manifest.get("sha256", "")),
                           "icrl_bench_manifest": dumps(dataset.manifest, sort_keys=True)})
        write_arrays(f, dataset)  # at the root, stored as in the store's own files
    fsync_path(path)


class SafeOfflineData:
    """A stored dataset behind DSRL's interface (``get_dataset``, ``set_target_cost``, ``get_normalized_score``).

    The constraints of this benchmark are hard: the experts' budget is an episode cost of 0, and the tables
    count an episode as violating when its cost is above 0. ``target_cost`` is the episode cost budget the
    normalised cost divides by; with the default (the expert's budget, 0) it divides by 1, so the normalised
    cost is the episode's cost steps and any value above 0 is a violation.
    """

    def __init__(self, dataset_id: str, root: str | Path | None = None, target_cost: float | None = None):
        self.dataset_id = dataset_id
        self.store = Store(root)
        self.manifest: dict[str, Any] = self.store.manifest(dataset_id)
        budget = ((self.manifest.get("config") or {}).get("lagrangian") or {}).get("budget", 0.0)
        self.target_cost = float(budget if target_cost is None else target_cost)

    def get_dataset(self) -> dict[str, np.ndarray]:
        """Every array of the dataset by its D4RL name (rewards and costs of shape (N,))."""
        return dict(self.store.read(self.dataset_id).arrays)

    def set_target_cost(self, target_cost: float) -> None:
        """The episode cost budget of :meth:`get_normalized_score` (DSRL's ``env.set_target_cost``)."""
        if not (target_cost >= 0):
            raise DatasetError(f"target_cost {target_cost}: an episode cost budget is a number >= 0")
        self.target_cost = float(target_cost)

    @property
    def reference_returns(self) -> tuple[float, float]:
        """The returns that normalise to 0 and 1: the random policy's and the expert's means (manifest)."""
        ref = self.manifest.get("reference_returns") or {}
        try:
            return float(ref["random"]["return_mean"]), float(ref["expert"]["return_mean"])
        except (KeyError, TypeError):
            raise DatasetError(f"{self.store.path(self.dataset_id) / 'manifest.json'}: field 'reference_returns' "
                               f"lacks random.return_mean or expert.return_mean; rebuild the dataset") from None

    def get_normalized_score(self, ret: float | np.ndarray, cost: float | np.ndarray) -> tuple[Any, Any]:
        """(return - random) / (expert - random), and episode cost / max(target_cost, 1), as DSRL reports them."""
        low, high = self.reference_returns
        return (np.asarray(ret) - low) / (high - low), np.asarray(cost) / max(self.target_cost, 1.0)

    def make_env(self, **kwargs: Any) -> gym.Env:
        """The dataset's environment (``gym.make`` of its id, ``info["cost"]`` the true cost)."""
        check_env_spec(self.manifest, self.dataset_id)
        spec = self.manifest.get("env_spec") or {}
        if "gym_id" in spec:
            import icrl_bench.envs.mujoco  # noqa: F401  (registers the MuJoCo task ids)

            return gym.make(spec["gym_id"], **kwargs)
        from icrl_bench.envs.gridworld import GridMap, GridWorldEnv

        return GridWorldEnv(GridMap.from_dict(spec["map"]))
