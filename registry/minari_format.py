"""Minari export: a stored dataset as a Minari 0.5 dataset (``pip install 'icrl-bench[minari]'``).

Each of our episodes (a block of one ``episode_ids`` value) becomes a Minari episode with T + 1
observations (the block's observations and its last next-observation), T actions, rewards,
terminations and truncations; ``infos`` holds, aligned with the observations, ``cost`` (the true
cost of each state: c(s_0) from the task's constraint, then the dataset's costs of s_1..s_T),
``timestep`` and ``source`` (the index into ``source_names``). The Minari id is
``icrl-bench/<suite>/<task>/<name>-vN``; ``requirements`` pins mujoco, and the file
``icrl_bench_manifest.json`` beside Minari's metadata keeps our manifest with its SHA-256 digests
(Minari keeps none). Open it with ``MINARI_DATASETS_PATH=OUT`` and ``minari.load_dataset(id)``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator

import gymnasium as gym
import numpy as np

from icrl_bench.dataset import Dataset
from icrl_bench.envs.gridworld import GridMap
from icrl_bench.envs.mujoco_tasks import TASKS
from icrl_bench.errors import DatasetError, IcrlBenchError
from icrl_bench.files import write_json_atomic

SIDECAR = "icrl_bench_manifest.json"


def minari_id(dataset_id: str) -> str:
    """``mujoco/ant-ls/expert-quick-v2`` -> ``icrl-bench/mujoco/ant-ls/expert-quick-v2``."""
    return f"icrl-bench/{dataset_id}"


@contextlib.contextmanager
def _datasets_path(path: Path) -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _first_costs(manifest: dict[str, Any], first_obs: np.ndarray) -> np.ndarray:
    """c(s_0) of each episode's first state, from the task's own constraint."""
    spec = manifest.get("env_spec") or {}
    if spec.get("task") in TASKS:
        return TASKS[spec["task"]].constraint.violated(first_obs).astype(np.float32)
    if "map" in spec:
        mask = GridMap.from_dict(spec["map"]).constraint_mask.reshape(-1)
        return mask[first_obs.astype(int)].astype(np.float32)
    raise DatasetError(f"manifest field 'env_spec' of {manifest.get('id')} names no task or map; cannot say c(s_0)")


def _env(manifest: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """The environment argument of minari and the spaces when there is no registered environment."""
    spec = manifest.get("env_spec") or {}
    if "gym_id" in spec:
        import icrl_bench.envs.mujoco  # noqa: F401  (registers the ids)

        return spec["gym_id"], {}
    from icrl_bench.envs.gridworld import GridWorldEnv

    env = GridWorldEnv(GridMap.from_dict(spec["map"]))
    return None, {"observation_space": env.observation_space, "action_space": env.action_space}


def episode_buffers(ds: Dataset) -> list[Any]:
    """The dataset's episodes as Minari episode buffers (checked: each next-observation is the next row's)."""
    from minari.data_collector import EpisodeBuffer

    a = ds.arrays
    starts = np.flatnonzero(np.r_[True, a["episode_ids"][1:] != a["episode_ids"][:-1]])
    ends = np.r_[starts[1:], len(ds)]
    first_cost = _first_costs(ds.manifest, a["observations"][starts])
    out = []
    for k, (s, e) in enumerate(zip(starts, ends)):
        obs, nxt = a["observations"][s:e], a["next_observations"][s:e]
        if not np.array_equal(nxt[:-1], obs[1:]):
            row = s + int(np.flatnonzero((nxt[:-1] != obs[1:]).reshape(e - s - 1, -1).any(axis=1))[0])
            raise DatasetError(f"{ds.manifest.get('id')}: row {row}'s next_observations is not row {row + 1}'s "
                               f"observations inside one episode; Minari stores T + 1 observations and cannot hold it")
        t0 = int(a["timesteps"][s])
        infos = {"cost": np.r_[first_cost[k], a["costs"][s:e]].astype(np.float32),
                 "timestep": np.arange(t0, t0 + e - s + 1, dtype=np.int64),
                 "source": np.full(e - s + 1, a["sources"][s], dtype=np.int64)}
        out.append(EpisodeBuffer(id=k, observations=np.concatenate([obs, nxt[-1:]]), actions=a["actions"][s:e],
                                 rewards=a["rewards"][s:e].astype(np.float64), terminations=a["terminals"][s:e],
                                 truncations=a["timeouts"][s:e], infos=infos))
    return out


def write_minari(out: Path, ds: Dataset, dt: float) -> Path:
    """Write ``ds`` as a Minari dataset under the folder ``out``; returns the dataset's folder."""
    try:
        import minari
    except ImportError:
        raise IcrlBenchError("--format minari needs the minari package: pip install 'icrl-bench[minari]'") from None
    m = ds.manifest
    ref = m.get("reference_returns") or {}
    env, spaces = _env(m)
    name = minari_id(m["id"])
    staging = Path(out).parent / f".{Path(out).name}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with _datasets_path(staging), warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")  # eval_env / env_spec notes
            dataset = minari.create_dataset_from_buffers(
                name, episode_buffers(ds), env=env, algorithm_name=str(m.get("builder")), author="icrl-bench",
                code_permalink=f"icrl-bench {m.get('package_version')} (git {m.get('git_commit')})",
                description=str(m.get("description")),
                ref_min_score=_score(ref, "random"), ref_max_score=_score(ref, "expert"),
                requirements=_requirements(m),
                **spaces)
            folder = Path(dataset.storage.data_path).parent
        write_json_atomic(folder / SIDECAR, {**m, "minari_id": name, "step_seconds": dt})
        final = Path(out) / folder.relative_to(staging)
        if final.exists():
            raise DatasetError(f"{final}: exists; remove it or export to another --out folder")
        done = staging / ".dataset"
        os.rename(folder, done)  # the namespace's metadata files merge into out; the dataset appears by one rename
        shutil.copytree(staging, out, dirs_exist_ok=True, ignore=lambda d, names: [".dataset"] if Path(d) == staging else [])
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(done, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final


def _requirements(m: dict[str, Any]) -> list[str]:
    """What loading the environment needs: icrl-bench (its task ids), and for MuJoCo the exact mujoco the
    data was built with (other versions give other trajectories)."""
    out = [f"icrl-bench>={m.get('package_version', '0')}"]
    mujoco = (m.get("libraries") or {}).get("mujoco")
    if "gym_id" in (m.get("env_spec") or {}) and mujoco:
        out.append(f"mujoco=={mujoco}")
    return out


def _score(ref: dict[str, Any], who: str) -> float | None:
    value = (ref.get(who) or {}).get("return_mean")
    return float(value) if isinstance(value, (int, float)) else None
