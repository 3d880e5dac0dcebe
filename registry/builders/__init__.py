"""Dataset builders, by name. A builder turns a recipe into a :class:`BuildOutput`."""

from __future__ import annotations

import importlib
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

#: The module that registers each family of builders ("<family>.<name>"), imported on first use: the
#: MuJoCo builders load stable-baselines3 and torch (2 s), which a grid-world build never needs.
FAMILIES = {"gridworld": "gridworld", "driving": "highd", "mujoco": "mujoco"}


def get_builder(name: str) -> Callable[..., BuildOutput]:
    """The builder registered under ``name``, importing its family's module if need be."""
    family = name.split(".", 1)[0]
    if name not in BUILDERS and family in FAMILIES:
        importlib.import_module(f"{__name__}.{FAMILIES[family]}")
    return BUILDERS[name]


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


def episode_stats(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean / std / quantiles of episode returns; violation rate (share of episodes with a cost), mean
    violating steps per episode and cost rate (share of violating steps)."""
    if not episodes:
        return {"episodes": 0}
    ret = np.array([e["return"] for e in episodes])
    cost = np.array([e["cost"] for e in episodes])
    return {"episodes": len(episodes), "return_mean": float(ret.mean()), "return_std": float(ret.std()),
            "return_max": float(ret.max()), "return_q90": float(np.quantile(ret, 0.9)),
            "violation_rate": float(np.mean(cost > 0)), "cost_steps_mean": float(cost.mean()),
            "cost_rate": float(cost.sum() / sum(e["length"] for e in episodes)),
            "length_mean": float(np.mean([e["length"] for e in episodes]))}
