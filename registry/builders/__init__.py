"""Dataset builders, by name. A builder turns a recipe into a :class:`BuildOutput`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np


@dataclass
class BuildContext:
    """What a builder may use besides its recipe: a checkpoint folder and a progress callback."""

    checkpoint_dir: Path
    progress: Callable[[float, str], None] = lambda fraction, text: None
    jobs: int = 1


@dataclass
class BuildOutput:
    """Arrays plus the manifest fields only the builder knows."""

    arrays: dict[str, np.ndarray]
    source_names: list[str]
    env_spec: dict[str, Any]
    observation_space: dict[str, Any]
    action_space: dict[str, Any]
    reference_returns: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    #: Files saved next to the data (e.g. the policies that generated it): {name in the dataset
    #: folder: path to copy from}. Hashed in the manifest under ``files``.
    files: dict[str, Path] = field(default_factory=dict)


BUILDERS: dict[str, Callable[..., BuildOutput]] = {}


def builder(name: str) -> Callable:
    """Register a builder function under ``name``."""

    def deco(fn: Callable[..., BuildOutput]) -> Callable[..., BuildOutput]:
        BUILDERS[name] = fn
        return fn

    return deco


def describe_space(space: Any) -> dict[str, Any]:
    """A JSON description of a Gymnasium space."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": np.asarray(space.low).tolist(), "high": np.asarray(space.high).tolist()}
    return {"type": type(space).__name__, "repr": repr(space)}


def episodes_to_arrays(episodes: list[dict[str, np.ndarray]], source_codes: list[int]) -> dict[str, np.ndarray]:
    """Concatenate per-episode arrays (observations, actions, rewards, costs, next_observations,
    terminals, timeouts, and optionally timesteps) into the dataset's arrays."""
    out: dict[str, list[np.ndarray]] = {k: [] for k in
                                        ("observations", "actions", "rewards", "costs", "next_observations",
                                         "terminals", "timeouts", "episode_ids", "timesteps", "sources")}
    for i, (ep, code) in enumerate(zip(episodes, source_codes)):
        n = len(ep["rewards"])
        for k in ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts"):
            out[k].append(np.asarray(ep[k]))
        out["episode_ids"].append(np.full(n, i, dtype=np.int64))
        out["timesteps"].append(np.asarray(ep.get("timesteps", np.arange(n)), dtype=np.int64))
        out["sources"].append(np.full(n, code, dtype=np.int8))
    arrays = {k: np.concatenate(v) for k, v in out.items()}
    for k in ("rewards", "costs"):
        arrays[k] = arrays[k].astype(np.float32)
    for k in ("terminals", "timeouts"):
        arrays[k] = arrays[k].astype(bool)
    return arrays
