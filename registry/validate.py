"""What a stranger's file must be before the registry trusts it (issue 32): a plain regular file, bounded in
size and nesting, with no HDF5 indirection; a manifest whose ``env_spec`` is data, never code or a path; values
that mean what the manifest says. Each check raises a one-line :class:`DatasetError` naming the file, the field
and the fix.

:func:`hdf5_objects` walks a file's links and object headers only, so a file that would pull another file in
(external links, virtual datasets, external raw storage) or inflate to gigabytes (declared shapes far beyond
what the file stores) is refused before a byte of array data is read.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from icrl_bench.errors import DatasetError

#: Objects (groups, arrays) a dataset file may hold; ours hold a few dozen.
MAX_OBJECTS = 1_000
#: Bytes of the embedded manifest (a MuJoCo manifest is about 20 kB; a driving one with its egos under 1 MB).
MAX_MANIFEST_BYTES = 8 << 20
#: Characters of a manifest's description (ours are one sentence).
MAX_DESCRIPTION_CHARS = 10_000
#: Nesting of JSON objects and lists in a manifest or run file (ours: 6).
MAX_DEPTH = 32
#: Deflate cannot shrink data more than 1032:1; an array that declares more bytes than this times what the
#: file stores for it would be made up by HDF5's fill value (unwritten chunks), not read from the file.
MAX_RATIO = 1100
#: Bytes of any one array: far above the paper's data (1M rows × 27 floats is 108 MB).
MAX_ARRAY_BYTES = 16 << 30


def check_regular_file(path: Path, what: str = "file") -> None:
    """Refuse a path that is not a regular file (a FIFO would block the read forever, a device never end)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise DatasetError(f"{path}: {what} not found") from None
    if stat.S_ISDIR(mode):
        raise DatasetError(f"{path}: a directory, not a {what} (give a file)")
    if not stat.S_ISREG(mode):
        raise DatasetError(f"{path}: not a regular file (a FIFO, socket or device); give a {what} on disk")


def depth(value: Any, limit: int = MAX_DEPTH) -> int:
    """Nesting depth of lists and dicts in ``value``, counted without recursion (stops past ``limit``)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d)
            if d > limit:
                return d
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def loads_bounded(text: str | bytes, where: object, what: str = "JSON", max_bytes: int = MAX_MANIFEST_BYTES) -> Any:
    """``json.loads`` of a file's text with its size and nesting bounded (one line, never a RecursionError)."""
    if len(text) > max_bytes:
        raise DatasetError(f"{where}: {what} of {len(text)} bytes, more than the {max_bytes} this reads; "
                           f"not a file icrl-bench wrote")
    try:
        value = json.loads(text)
    except RecursionError:
        raise DatasetError(f"{where}: {what} nested deeper than {MAX_DEPTH} levels; not a file icrl-bench wrote") from None
    except (ValueError, UnicodeDecodeError):
        raise DatasetError(f"{where}: {what} is not valid JSON") from None
    if depth(value) > MAX_DEPTH:
        raise DatasetError(f"{where}: {what} nested deeper than {MAX_DEPTH} levels; not a file icrl-bench wrote")
    return value


def check_manifest_bounds(manifest: dict[str, Any], where: object) -> None:
    """A description of bounded length (it is stored with every copy of the data)."""
    d = manifest.get("description")
    if d is not None and not isinstance(d, str):
        raise DatasetError(f"{where}: manifest field 'description' must be a string")
    if isinstance(d, str) and len(d) > MAX_DESCRIPTION_CHARS:
        raise DatasetError(f"{where}: manifest field 'description' has {len(d)} characters, more than "
                           f"{MAX_DESCRIPTION_CHARS}; shorten it")


def _indirection(ds: h5py.Dataset) -> str | None:
    """How ``ds`` would read another file's data, if it would: a virtual dataset or external raw storage."""
    if ds.is_virtual:
        return "a virtual dataset (its data lives in other files)"
    if ds.id.get_create_plist().get_external_count() > 0:
        return "stored in external raw files"
    return None


def hdf5_objects(f: h5py.File, path: Path) -> dict[str, h5py.Dataset]:
    """Every array of an open file by its path, after refusing any link but a hard one and any array whose
    data is outside the file (external links, soft links, virtual datasets, external storage) or that
    declares far more bytes than the file stores for it. Reads no array data."""
    out: dict[str, h5py.Dataset] = {}
    seen: set[int] = set()
    stack: list[tuple[str, h5py.Group]] = [("", f)]
    while stack:
        prefix, group = stack.pop()
        addr = h5py.h5o.get_info(group.id).addr
        if addr in seen:  # a hard link back to a group already walked
            raise DatasetError(f"{path}: group '{prefix or '/'}' is linked twice (a cycle); not a file icrl-bench wrote")
        seen.add(addr)
        for name in group:
            full = f"{prefix}/{name}"
            link = group.get(name, getlink=True)
            if isinstance(link, h5py.ExternalLink):
                raise DatasetError(f"{path}: object '{full}' is an external link to {link.filename}; icrl-bench reads "
                                   f"no data from other files (export the data into one file)")
            if not isinstance(link, h5py.HardLink):
                raise DatasetError(f"{path}: object '{full}' is a {type(link).__name__}; icrl-bench files hold only "
                                   f"plain arrays and groups")
            if len(seen) + len(out) > MAX_OBJECTS:
                raise DatasetError(f"{path}: more than {MAX_OBJECTS} objects; not a file icrl-bench wrote")
            obj = group[name]
            if isinstance(obj, h5py.Group):
                stack.append((full, obj))
            elif isinstance(obj, h5py.Dataset):
                if (why := _indirection(obj)) is not None:
                    raise DatasetError(f"{path}: array '{full}' is {why}; icrl-bench reads no data from other "
                                       f"files (export the data into one file)")
                _check_size(obj, full, path)
                out[full] = obj
            else:
                raise DatasetError(f"{path}: object '{full}' is a {type(obj).__name__}, not an array or group")
    return out


def _check_size(ds: h5py.Dataset, name: str, path: Path) -> None:
    """Refuse an array that declares more bytes than the file can hold for it (before it is read)."""
    if ds.dtype.kind not in "biufcS" or h5py.check_vlen_dtype(ds.dtype) is not None:
        raise DatasetError(f"{path}: array '{name}' has dtype {ds.dtype}, not a number, flag or fixed-width text type")
    nbytes = int(np.prod(ds.shape, dtype=np.int64)) * ds.dtype.itemsize if ds.shape is not None else 0
    stored = ds.id.get_storage_size()
    if nbytes > MAX_ARRAY_BYTES or nbytes > MAX_RATIO * stored + 4096:
        raise DatasetError(f"{path}: array '{name}' declares shape {list(ds.shape)} ({nbytes} bytes) but the file "
                           f"stores {stored} bytes of it; the file is forged or truncated")


def check_declared_arrays(arrays: dict[str, h5py.Dataset], group: str, specs: dict[str, Any], path: Path) -> None:
    """The arrays of ``group`` are those the manifest lists, with its shapes and dtypes and one row count
    (checked on the headers, before any array is read)."""
    have = {k[len(group) + 2:] for k in arrays if k.startswith(f"/{group}/")}
    if extra := sorted(have - set(specs)):
        raise DatasetError(f"{path}: array '/{group}/{extra[0]}' is not listed in the manifest")
    rows = {}
    for name, spec in specs.items():
        ds = arrays.get(f"/{group}/{name}")
        if ds is None:
            raise DatasetError(f"{path}: missing array '{name}' listed in the manifest")
        if list(ds.shape or ()) != spec["shape"] or np.dtype(ds.dtype).str != spec["dtype"]:
            raise DatasetError(f"{path}: array '{name}' has shape {list(ds.shape or ())} {ds.dtype}, "
                               f"manifest says {spec['shape']} {spec['dtype']}")
        rows[name] = spec["shape"][0] if spec["shape"] else None
    counts = set(rows.values())
    if len(counts) > 1:
        name = min(rows, key=lambda k: (rows[k] == rows.get("rewards"), k))
        raise DatasetError(f"{path}: array '{name}' has {rows[name]} rows, the manifest's 'rewards' "
                           f"{rows.get('rewards')}; every array has one row per transition")


# --- manifests are data: the environment spec ------------------------------------------------------------
#: The ``entry_point`` texts the project writes (informational: nothing imports them).
ENTRY_POINTS = {"icrl_bench.envs.gridworld:GridWorldEnv", "icrl_bench.envs.mujoco:ConstrainedMujocoEnv"}
#: ``kwargs`` and ``file_kwargs`` keys an environment spec may pass to ``gym.make`` (the driving replay's).
ENV_KWARGS = {"roads", "egos", "task"}
FILE_KWARGS = {"tracks_file"}
_GYM_ID = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)?-v\d+$")


def _plain_value(v: Any) -> bool:
    """A JSON value of the kinds our kwargs hold: numbers, flags, None, lists and objects of them, and text
    that cannot name a file (no path separator, no leading '.' or '~')."""
    if v is None or isinstance(v, (bool, int, float)):
        return True
    if isinstance(v, str):
        return len(v) <= 200 and not re.search(r"[/\\\0]", v) and not v.startswith((".", "~"))
    if isinstance(v, list):
        return all(_plain_value(x) for x in v)
    if isinstance(v, dict):  # keys are text too: the same rule (a key such as "/etc/hostname" names a file)
        return all(isinstance(k, str) and _plain_value(k) and _plain_value(x) for k, x in v.items())
    return False


def check_env_spec(manifest: dict[str, Any], where: object) -> None:
    """Refuse an ``env_spec`` of another form than the project writes: a grid map given as content, or a
    Gymnasium id registered by us or by Gymnasium (never ``module:Env``, which ``gym.make`` would import),
    with kwargs of the driving replay only, holding plain values (no file path), and side files by the names
    the manifest lists. Run before anything makes the environment."""
    spec = manifest.get("env_spec")
    if spec is None:
        return
    if not isinstance(spec, dict):
        raise DatasetError(f"{where}: manifest field 'env_spec' must be an object")
    if depth(spec) > MAX_DEPTH:
        raise DatasetError(f"{where}: manifest field 'env_spec' is nested deeper than {MAX_DEPTH} levels")
    if "entry_point" in spec and spec["entry_point"] not in ENTRY_POINTS:
        raise DatasetError(f"{where}: manifest field 'env_spec.entry_point' is {str(spec['entry_point'])[:80]!r}, not "
                           f"one of icrl-bench's environments ({', '.join(sorted(ENTRY_POINTS))})")
    if "map" in spec:
        from icrl_bench.envs.gridworld import GridMap

        if "gym_id" in spec or "kwargs" in spec or "file_kwargs" in spec:
            raise DatasetError(f"{where}: manifest field 'env_spec' holds a grid map and a Gymnasium id; a grid "
                               f"world's spec is its map alone")
        if not isinstance(spec["map"], dict):
            raise DatasetError(f"{where}: manifest field 'env_spec.map' must be a map object (layout, options)")
        try:
            GridMap.from_dict(spec["map"], source=f"{where}: env_spec.map")
        except DatasetError:
            raise
        except Exception as e:  # noqa: BLE001 - the map's own one-line error, or a value of a wrong type
            raise DatasetError(str(e).splitlines()[0] if str(e) else f"{where}: env_spec.map is not a valid map") from None
        return
    gym_id = spec.get("gym_id")
    if not isinstance(gym_id, str) or ":" in gym_id or not _GYM_ID.fullmatch(gym_id):
        raise DatasetError(f"{where}: manifest field 'env_spec.gym_id' is {str(gym_id)[:80]!r}, not a registered "
                           f"Gymnasium id (name-vN, no 'module:' prefix)")
    import gymnasium as gym

    import icrl_bench.envs.highway  # noqa: F401 - registers our ids
    import icrl_bench.envs.mujoco  # noqa: F401

    if gym_id not in gym.registry:
        raise DatasetError(f"{where}: manifest field 'env_spec.gym_id' is {gym_id!r}, which neither icrl-bench nor "
                           f"Gymnasium registers")
    for key, allowed in (("kwargs", ENV_KWARGS), ("file_kwargs", FILE_KWARGS)):
        kwargs = spec.get(key, {})
        if not isinstance(kwargs, dict):
            raise DatasetError(f"{where}: manifest field 'env_spec.{key}' must be an object")
        for k, v in kwargs.items():
            if k not in allowed:
                raise DatasetError(f"{where}: manifest field 'env_spec.{key}' passes {str(k)[:60]!r} to the "
                                   f"environment; only {', '.join(sorted(allowed))} may be given")
            if not _plain_value(v):
                raise DatasetError(f"{where}: manifest field 'env_spec.{key}.{k}' holds a value that is not plain "
                                   f"data (a path, or text over 200 characters)")
            if key == "file_kwargs" and (not isinstance(v, str) or v not in (manifest.get("files") or {})):
                raise DatasetError(f"{where}: manifest field 'env_spec.file_kwargs.{k}' names {str(v)[:60]!r}, not a "
                                   f"side file the manifest lists")


# --- semantic checks: values within their spaces, a map consistent with its data -------------------------
MAX_SOURCES = 64


def _space_bound(space: dict[str, Any], key: str, where: object, field: str) -> np.ndarray:
    try:
        return np.asarray(space[key], dtype=float)  # "inf" / "-inf" (strict JSON) parse as floats
    except (KeyError, TypeError, ValueError):
        raise DatasetError(f"{where}: manifest field '{field}.{key}' must be a number or a list of numbers") from None


def _outside_space(values: np.ndarray, space: Any, where: object, field: str) -> np.ndarray | None:
    """A mask of the rows of ``values`` outside ``space`` (the manifest's description), or None for a space
    kind without bounds to check."""
    if not isinstance(space, dict):
        return None
    flat = values.reshape(len(values), -1)
    if space.get("type") == "Discrete":
        n = space.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise DatasetError(f"{where}: manifest field '{field}.n' must be a positive integer")
        return ((flat < 0) | (flat >= n) | (flat != np.round(flat))).any(axis=1)
    if space.get("type") == "Box" or {"low", "high"} <= set(space):
        low, high = (_space_bound(space, k, where, field) for k in ("low", "high"))
        try:
            low, high = (np.broadcast_to(b.reshape(-1) if b.ndim else b, flat.shape[1:]) for b in (low, high))
        except ValueError:
            raise DatasetError(f"{where}: manifest field '{field}' has bounds of shape {list(low.shape)}, the data "
                               f"{list(values.shape[1:])}") from None
        return ((flat < low - 1e-6) | (flat > high + 1e-6)).any(axis=1)
    return None


def check_semantics(arrays: dict[str, np.ndarray], manifest: dict[str, Any], where: object) -> None:
    """What a file's values mean, beyond their structure: source indices within a non-empty ``source_names``,
    observations within the observation space, and for a grid world, states that are cells of its map and
    transitions, rewards and costs that are the map's (data of one map under another's spec is refused)."""
    names = manifest.get("source_names")
    if not (isinstance(names, list) and 0 < len(names) <= MAX_SOURCES and len(set(map(str, names))) == len(names)
            and all(isinstance(n, str) and 0 < len(n) <= 100 for n in names)):
        raise DatasetError(f"{where}: manifest field 'source_names' must list 1 to {MAX_SOURCES} distinct names "
                           f"(expert, sac, ...)")
    bad = (arrays["sources"] < 0) | (arrays["sources"] >= len(names))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DatasetError(f"{where}: array 'sources' row {row} is {int(arrays['sources'][row])}, not an index into "
                           f"the {len(names)} source_names")
    for name in ("observations", "next_observations"):
        out = _outside_space(arrays[name], manifest.get("observation_space"), where, "observation_space")
        if out is not None and out.any():
            row = int(np.flatnonzero(out)[0])
            raise DatasetError(f"{where}: array '{name}' row {row} is outside the observation space of the manifest")
    grid = (manifest.get("env_spec") or {}).get("map")
    if isinstance(grid, dict):
        _check_grid(arrays, manifest, grid, where)


def _check_grid(arrays: dict[str, np.ndarray], manifest: dict[str, Any], grid_dict: dict[str, Any],
                where: object) -> None:
    from icrl_bench.envs.gridworld import MOVES, GridMap

    grid = GridMap.from_dict(grid_dict, source=f"{where}: env_spec.map")
    space = manifest.get("observation_space") or {}
    if space.get("n") != grid.n_states or (manifest.get("action_space") or {}).get("n") != len(MOVES):
        raise DatasetError(f"{where}: manifest fields 'observation_space.n' and 'action_space.n' must be the map's "
                           f"{grid.n_states} cells and {len(MOVES)} moves")
    obs, act, nxt = (arrays[k] for k in ("observations", "actions", "next_observations"))
    if obs.ndim != 1 or act.ndim != 1 or obs.dtype.kind not in "iu" or act.dtype.kind not in "iu":
        raise DatasetError(f"{where}: a grid world's observations and actions are integer cell and move indices")
    if ((obs < 0) | (obs >= grid.n_states) | (act < 0) | (act >= len(MOVES))).any():
        raise DatasetError(f"{where}: observations or actions outside the map's {grid.n_states} cells and {len(MOVES)} moves")
    t = grid.tables()
    for name, want, got in (("next_observations", t.next_state[obs, act], nxt), ("costs", t.cost[obs, act],
                            arrays["costs"]), ("rewards", t.reward[obs, act], arrays["rewards"])):
        wrong = want != got
        if wrong.any():
            row = int(np.flatnonzero(wrong)[0])
            raise DatasetError(f"{where}: array '{name}' row {row} is {got[row]}, but the map of env_spec gives "
                               f"{want[row]}; the data is not of this map")
