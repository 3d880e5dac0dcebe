"""The dataset model: a set of transitions plus its manifest, with exact episode boundaries.

Arrays (all of length N, one row per transition):

================== ========= ==========================================================
name               dtype     meaning
================== ========= ==========================================================
observations       any       s_t (float32 for MuJoCo, int64 cell index for grid worlds)
actions            any       a_t
rewards            float32   r(s_t, a_t)
costs              float32   true cost c(s_{t+1}); for evaluation only, hidden from methods
next_observations  any       s_{t+1}
terminals          bool      s_{t+1} is absorbing (goal reached, robot fell)
timeouts           bool      the episode was cut after this step (time limit, dead end,
                             end of a replay-buffer window); never also a terminal
episode_ids        int64     contiguous blocks, increasing
timesteps          int64     in-episode index t (for gamma^t weights); consecutive per episode
sources            int8      index into ``manifest["source_names"]`` (expert, sac, ...)
================== ========= ==========================================================

Optional arrays (driving data):

================== ========= ==========================================================
held_out           bool      a held-out test row: no method trains on it; the harness
                             scores the learned cost on these rows (``cost_auc_held_out``)
recording          int32     the recording a row's vehicle was recorded in
vehicle            int32     the recorded vehicle (the ego), unique per recording
frame              int32     the recording's frame of s_{t+1} (to render it again)
================== ========= ==========================================================
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from icrl_bench.errors import DatasetError

#: Version of the manifest layout; readers refuse any other.
MANIFEST_FORMAT_VERSION = 1

#: Required arrays and their fixed dtypes (``None``: any dtype, set by the environment).
FIELDS: dict[str, str | None] = {
    "observations": None,
    "actions": None,
    "rewards": "float32",
    "costs": "float32",
    "next_observations": None,
    "terminals": "bool",
    "timeouts": "bool",
    "episode_ids": "int64",
    "timesteps": "int64",
    "sources": "int8",
}

#: What each array means, and its unit where it has one; written as attributes of the arrays in HDF5.
FIELD_DOCS: dict[str, tuple[str, str]] = {
    "observations": ("s_t; MuJoCo: see column_names, grid worlds: cell index row * width + col", ""),
    "actions": ("a_t; MuJoCo: joint torques in [-1, 1], grid worlds: move index", ""),
    "rewards": ("r(s_t, a_t), without the cost", ""),
    "costs": ("true cost c(s_{t+1}): 1 where s_{t+1} breaks the constraint; for evaluation only", "indicator"),
    "next_observations": ("s_{t+1}", ""),
    "terminals": ("s_{t+1} is absorbing (goal reached, robot fell)", ""),
    "timeouts": ("the episode was cut after this step (time limit, end of a window); never also a terminal", ""),
    "episode_ids": ("episode index; contiguous blocks, increasing", ""),
    "timesteps": ("in-episode index t", "steps"),
    "sources": ("index into the manifest's source_names (expert, sac, ...)", ""),
    "held_out": ("a held-out test row: never trained on; the learned cost is scored on these rows", ""),
    "recording": ("the recording the row's vehicle was recorded in", ""),
    "vehicle": ("the recorded vehicle (the ego), unique per recording", ""),
    "frame": ("the recording's frame of s_{t+1}", "frames (25 Hz)"),
}


def array_sha256(array: np.ndarray) -> str:
    """SHA-256 of an array's content: dtype, shape and little-endian C-order bytes.

    It does not depend on how the array is stored (compression, chunking, HDF5 or MCAP).
    """
    a = np.ascontiguousarray(array)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(a.data)
    return h.hexdigest()


def digest_of(array_hashes: dict[str, str]) -> str:
    """One SHA-256 for a whole dataset, from its per-array hashes."""
    lines = "".join(f"{k}:{array_hashes[k]}\n" for k in sorted(array_hashes))
    return hashlib.sha256(lines.encode()).hexdigest()


def array_specs(arrays: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """dtype, shape and hash of every array, as stored in the manifest."""
    return {
        k: {"dtype": np.dtype(v.dtype).str, "shape": list(v.shape), "sha256": array_sha256(v)}
        for k, v in sorted(arrays.items())
    }


def check_manifest(manifest: Any, where: object) -> None:
    """The fields every reader relies on have the right types (one-line DatasetError naming the field)."""
    def bad(field: str, want: str) -> DatasetError:
        return DatasetError(f"{where}: manifest field '{field}' must be {want}")

    if not isinstance(manifest, dict):
        raise DatasetError(f"{where}: the manifest is not a JSON object")
    if not isinstance(manifest.get("id"), str):
        raise bad("id", "a dataset id string")
    if not isinstance(manifest.get("sha256"), str):
        raise bad("sha256", "a SHA-256 hex string")
    arrays = manifest.get("arrays")
    if not isinstance(arrays, dict) or not arrays:
        raise bad("arrays", "an object of array specs")
    for name, spec in arrays.items():
        if not (isinstance(spec, dict) and isinstance(spec.get("dtype"), str) and isinstance(spec.get("sha256"), str)
                and isinstance(spec.get("shape"), list) and all(isinstance(n, int) and not isinstance(n, bool)
                                                                 and n >= 0 for n in spec["shape"])):
            raise bad(f"arrays.{name}", "{'dtype': str, 'shape': [int, ...], 'sha256': str}")
        try:
            np.dtype(spec["dtype"])
        except TypeError:
            raise bad(f"arrays.{name}.dtype", "a numpy dtype string such as '<f4'") from None
    for key, kind, want in (("files", dict, "an object of file name -> SHA-256"), ("counts", dict, "an object"),
                            ("action_space", dict, "an object"), ("observation_space", dict, "an object"),
                            ("source_names", list, "a list of names"), ("env_spec", dict, "an object")):
        if key in manifest and not isinstance(manifest[key], kind):
            raise bad(key, want)
    if not all(isinstance(v, str) for v in manifest.get("files", {}).values()):
        raise bad("files", "an object of file name -> SHA-256")


def check_transitions(arrays: dict[str, np.ndarray], where: str = "dataset") -> None:
    """Raise DatasetError unless the arrays form valid, exactly delimited episodes."""
    missing = [k for k in FIELDS if k not in arrays]
    if missing:
        raise DatasetError(f"{where}: missing array '{missing[0]}' (required: {', '.join(FIELDS)})")
    n = len(arrays["rewards"])
    for name, dtype in FIELDS.items():
        a = arrays[name]
        if len(a) != n:
            raise DatasetError(f"{where}: array '{name}' has {len(a)} rows, expected {n} (rows of 'rewards')")
        if dtype is not None and a.dtype != np.dtype(dtype):
            raise DatasetError(f"{where}: array '{name}' has dtype {a.dtype}, expected {dtype}")
        if dtype is not None and a.ndim != 1:
            raise DatasetError(f"{where}: array '{name}' has shape {a.shape}, expected ({n},)")
    if arrays["observations"].shape != arrays["next_observations"].shape:
        raise DatasetError(f"{where}: 'next_observations' shape {arrays['next_observations'].shape} "
                           f"differs from 'observations' {arrays['observations'].shape}")
    if n == 0:
        raise DatasetError(f"{where}: no transitions")
    ep, t = arrays["episode_ids"], arrays["timesteps"]
    term, tout = arrays["terminals"], arrays["timeouts"]
    if np.any(term & tout):
        i = int(np.argmax(term & tout))
        raise DatasetError(f"{where}: row {i} is both a terminal and a time-out (a time-out is not a terminal)")
    new_ep = np.r_[True, ep[1:] != ep[:-1]]
    if np.any(np.diff(ep) < 0):
        raise DatasetError(f"{where}: 'episode_ids' must be contiguous and increasing")
    last = np.r_[new_ep[1:], True]
    ends = term | tout
    if np.any(ends != last):
        i = int(np.argmax(ends != last))
        what = "ends its episode without a terminal or time-out flag" if last[i] else "has an end flag inside an episode"
        raise DatasetError(f"{where}: row {i} {what}")
    steps_ok = np.r_[True, (t[1:] == t[:-1] + 1) | new_ep[1:]]
    if not np.all(steps_ok) or np.any(t < 0):
        i = int(np.argmin(steps_ok)) if not np.all(steps_ok) else int(np.argmax(t < 0))
        raise DatasetError(f"{where}: 'timesteps' not consecutive within an episode at row {i}")
    obs, nxt = arrays["observations"], arrays["next_observations"]
    same = (nxt[:-1] == obs[1:]).reshape(n - 1, -1).all(axis=1) | new_ep[1:] if n > 1 else np.ones(0, bool)
    if not np.all(same):
        i = int(np.argmin(same)) + 1
        raise DatasetError(f"{where}: row {i} does not start where row {i - 1} ended (a transition crosses episodes)")


@dataclass
class Dataset:
    """Arrays of transitions and the manifest that describes them."""

    arrays: dict[str, np.ndarray]
    manifest: dict[str, Any] = field(default_factory=dict)
    #: The store folder it was read from (its side files, e.g. a driving scene, are there); None in memory.
    folder: Path | None = None

    @property
    def id(self) -> str:
        return self.manifest.get("id", "?")

    def __len__(self) -> int:
        return len(self.arrays["rewards"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def source_names(self) -> list[str]:
        return list(self.manifest.get("source_names", []))

    def source_mask(self, name: str) -> np.ndarray:
        """Boolean mask of the transitions whose source label is ``name``."""
        names = self.source_names
        if name not in names:
            return np.zeros(len(self), dtype=bool)
        return self.arrays["sources"] == names.index(name)

    def to_torch(self, device: str = "cpu") -> dict[str, Any]:
        """The arrays as torch tensors (bool stays bool, numbers keep their dtype)."""
        import torch

        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in self.arrays.items()}
