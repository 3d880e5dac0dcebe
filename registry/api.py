"""The registry's Python API: build, load, list, verify, export, import, subset and remove datasets."""

from __future__ import annotations

import glob
import hashlib
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from icrl_bench.dataset import MANIFEST_FORMAT_VERSION, Dataset, array_sha256, array_specs, check_transitions, digest_of
from icrl_bench.envs.mujoco_tasks import TASKS
from icrl_bench.errors import DatasetError, RecipeError
from icrl_bench.files import file_sha256, strict_json
from icrl_bench.provenance import git_commit, library_versions, now_utc, package_version
from icrl_bench.registry import builders as _builders
from icrl_bench.registry.builders import BuildContext, episode_stats, get_builder
from icrl_bench.registry import kernels
from icrl_bench.registry.catalog import CATALOGUE, EXPORT_FORMATS, find, pinned_digest
from icrl_bench.registry.d4rl import write_d4rl
from icrl_bench.registry.hdf5 import add_files_hdf5, file_format, read_files_hdf5, read_hdf5, write_hdf5
from icrl_bench.registry.mcap_format import read_mcap, read_mcap_files, write_mcap
from icrl_bench.registry.recipe import Recipe
from icrl_bench.registry.store import DATA_FILE, ID_PATTERN, MANIFEST_FILE, Store, parse_id
from icrl_bench.registry.validate import check_env_spec, check_regular_file, check_semantics

Progress = Callable[[str, float, str], None]  # (dataset id, fraction done, text)


def _recipe(dataset_id: str, extra: list[Recipe] | None = None) -> Recipe:
    parse_id(dataset_id)
    for r in CATALOGUE + list(extra or []):
        if r.id == dataset_id:
            return r
    raise RecipeError(f"no recipe for '{dataset_id}' in the catalogue (see `icrl-bench data list --all`)")


def _not_the_pin(dataset_id: str, sha: str, pin: str) -> str:
    """The refusal's text for data under a pinned id whose digest is another."""
    return (f"its data (sha256 {sha[:12]}) is not the catalogue's {dataset_id} (pinned {pin[:12]}); nothing "
            f"registered. Other library versions or another machine's kernels give other data: install the tested "
            f"versions (requirements/tested.txt), or pull the catalogue's data (icrl-bench data pull {dataset_id})")


def build_recipe(recipe: Recipe, root: str | Path | None = None, force: bool = False,
                 progress: Progress | None = None, on_wait: Callable[[], None] | None = None, jobs: int = 1) -> str:
    """Build one recipe into the store unless the same recipe is already there. Returns its status."""
    store = Store(root)
    if store.path(recipe.id).is_dir() and not store.exists(recipe.id):
        store.manifest(recipe.id)  # raises: a damaged entry, with the fix, before any work
    pin = pinned_digest(recipe.id)
    if store.exists(recipe.id) and pin and store.manifest(recipe.id).get("sha256") != pin:
        raise DatasetError(f"{store.path(recipe.id)}: its data (sha256 {store.manifest(recipe.id).get('sha256', '')[:12]}) "
                           f"is not the catalogue's {recipe.id} (pinned {pin[:12]}); remove it (icrl-bench "
                           f"data rm {recipe.id}) and build or pull it again")
    if not force and store.exists(recipe.id) and store.manifest(recipe.id).get("recipe_fingerprint") == recipe.fingerprint():
        return "exists"  # no lock needed to read: a dataset appears only by an atomic rename (read-only stores work)
    with store.lock(recipe.id, on_wait=on_wait):
        if store.exists(recipe.id):
            old = store.manifest(recipe.id)
            if old.get("recipe_fingerprint") != recipe.fingerprint():
                raise RecipeError(f"dataset '{recipe.id}' exists in {store.root} with a different recipe; versions are "
                                  f"immutable: bump the version (-v{recipe.version + 1}) in registry/catalog.py")
            if not force:
                return "exists"
        scratch = store.scratch(recipe.id)
        try:
            report = (lambda f, t: progress(recipe.id, f, t)) if progress else None
            if recipe.config.get("kernels") == kernels.MODE:  # in a process started in the portable kernel mode
                # a long build that could not reproduce its pin is refused before it trains (a smoke build: its digest decides)
                args = (recipe, str(store.checkpoint_dir(recipe.id)), jobs, bool(pin) and recipe.preset != "smoke")
                out = (_build_portable(*args, report or (lambda f, t: None)) if kernels.portable() else
                       kernels.run_portable(_build_portable, *args, progress=report))  # this one, or a new worker
            else:
                out = _run_builder(recipe, store.checkpoint_dir(recipe.id), jobs, report)
            check_transitions(out.arrays, where=f"builder '{recipe.builder}' for {recipe.id}")
            for name, src in out.files.items():
                shutil.copyfile(src, scratch / name)
            dataset = Dataset(out.arrays, _manifest(recipe, out))
            if pin and dataset.manifest["sha256"] != pin:
                raise DatasetError(f"{recipe.id}: this build's " + _not_the_pin(recipe.id, dataset.manifest["sha256"], pin))
            store.commit(dataset, scratch, replace=force)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        shutil.rmtree(store.checkpoint_dir(recipe.id), ignore_errors=True)
    return "built"


def _run_builder(recipe: Recipe, checkpoint_dir: Path, jobs: int,
                 report: Callable[[float, str], None] | None) -> _builders.BuildOutput:
    ctx = BuildContext(checkpoint_dir=checkpoint_dir, jobs=jobs, progress=report or (lambda f, t: None))
    return get_builder(recipe.builder)(dict(recipe.config), recipe.seed, ctx)


def _build_portable(recipe: Recipe, checkpoint_dir: str, jobs: int, strict_probe: bool,
                    report: Callable[[float, str], None]) -> _builders.BuildOutput:
    """The body of a portable build's worker: the kernel probe, then the builder; the mode goes in the manifest."""
    import torch

    report(0.0, "kernel probe")
    differs = kernels.check_probe(recipe.id, strict=strict_probe)
    out = _run_builder(recipe, Path(checkpoint_dir), jobs, report)
    out.extra["kernels"] = {"mode": kernels.MODE, "env": {k: os.environ.get(k) for k in kernels.PORTABLE_ENV},
                            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
                            "probe": "as recorded" if differs is None else f"differs at '{differs}'"}
    return out


def _manifest(recipe: Recipe, out: _builders.BuildOutput) -> dict[str, Any]:
    """The manifest of a build, in strict JSON values (non-finite bounds of a space as strings)."""
    return strict_json(_manifest_fields(recipe, out))


def _manifest_fields(recipe: Recipe, out: _builders.BuildOutput) -> dict[str, Any]:
    a = out.arrays
    specs = array_specs(a)
    return {
        "format_version": MANIFEST_FORMAT_VERSION,
        "id": recipe.id,
        "version": recipe.version,
        "description": recipe.description,
        "suite": recipe.suite,
        "preset": recipe.preset,
        "builder": recipe.builder,
        "config": recipe.config,
        "seed": recipe.seed,
        "recipe_fingerprint": recipe.fingerprint(),
        "package_version": package_version(),
        "git_commit": git_commit(),
        "libraries": library_versions(),
        "env_spec": out.env_spec,
        "observation_space": _stored_dtype(out.observation_space, a["observations"]),
        "action_space": _stored_dtype(out.action_space, a["actions"]),
        "source_names": out.source_names,
        "counts": counts(a, out.source_names),
        "arrays": specs,
        "sha256": digest_of({k: v["sha256"] for k, v in specs.items()}),
        "reference_returns": out.reference_returns,
        "extra": out.extra,
        "files": {name: file_sha256(path) for name, path in sorted(out.files.items())},
        "created_at": now_utc(),
    }


def counts(a: dict[str, np.ndarray], source_names: list[str]) -> dict[str, Any]:
    """The manifest's ``counts``: steps, episodes, terminals, timeouts, cost steps, and steps and episodes per source."""
    ends = a["terminals"] | a["timeouts"]
    per_source = {name: {"steps": int(np.sum(a["sources"] == i)),
                         "episodes": int(np.sum(ends & (a["sources"] == i)))} for i, name in enumerate(source_names)}
    return {"steps": len(a["rewards"]), "episodes": int(ends.sum()),
            "terminals": int(a["terminals"].sum()), "timeouts": int(a["timeouts"].sum()),
            "cost_steps": int((a["costs"] > 0).sum()), "per_source": per_source}


def step_seconds(manifest: dict[str, Any]) -> float:
    """A dataset's environment step in seconds: the manifest's ``env_spec.dt``; for MuJoCo manifests written
    before it was recorded, the task's model's; 1 s for grid worlds."""
    spec = manifest.get("env_spec") or {}
    if isinstance(spec.get("dt"), (int, float)) and spec["dt"] > 0:
        return float(spec["dt"])
    if spec.get("task") in TASKS:
        from icrl_bench.envs.mujoco import make_env  # MuJoCo only where a MuJoCo dataset needs it

        return float(make_env(spec["task"]).unwrapped.dt)
    return 1.0


def _stored_dtype(space: dict[str, Any], array: np.ndarray) -> dict[str, Any]:
    """A space's description with ``dtype`` the stored array's (and ``env_dtype`` the environment's where
    they differ: MuJoCo's float64 observations are stored as float32)."""
    if "dtype" not in space or np.dtype(space["dtype"]) == array.dtype:
        return space
    return {**space, "dtype": str(array.dtype), "env_dtype": space["dtype"]}


def build_dataset(dataset_id: str, preset: str | None = None, root: str | Path | None = None,
                  force: bool = False, progress: Progress | None = None) -> list[str]:
    """Build a dataset id, or every dataset of a task prefix, for ``preset``. Returns the ids."""
    recipes = find([dataset_id], preset=preset)
    for r in recipes:
        build_recipe(r, root=root, force=force, progress=progress)
    return [r.id for r in recipes]


def list_datasets(root: str | Path | None = None) -> list[dict[str, Any]]:
    """One summary per dataset in the store."""
    store = Store(root)
    out = []
    for i in store.ids():
        m = store.manifest(i)
        out.append({"id": i, "version": m.get("version"), "steps": m.get("counts", {}).get("steps"),
                    "episodes": m.get("counts", {}).get("episodes"), "sha256": m.get("sha256"),
                    "preset": m.get("preset"), "description": m.get("description"),
                    "path": str(store.path(i)), "origin": "imported" if "imported" in m else
                    f"pulled {m['pulled'].get('at', '')[:10]} from {m['pulled'].get('from')}" if "pulled" in m else
                    f"subset of {m['extra']['derived']['from']}" if "derived" in m.get("extra", {}) else "built",
                    "imported": m.get("imported")})
    return out


def stored_recipes(root: str | Path | None = None, suite: str = "highd") -> list[Recipe]:
    """The recipes of the datasets that live only in the store, read back from their manifests: a suite's
    (real HighD, registered from a user's folder), selected by task prefix, and any other id the catalogue
    does not hold (imported, or a ``data subset``), selected by its full id."""
    store, catalogue = Store(root), {r.id for r in CATALOGUE}
    out = []
    for i in store.ids():
        if i in catalogue:
            continue
        m = store.manifest(i)
        out.append(Recipe(i, m.get("builder", ""), m.get("config", {}), m.get("seed", 0), m.get("description", ""),
                          m.get("suite", i.split("/")[0]), m.get("preset"), by_id_only=m.get("suite") != suite))
    return out


def select_recipes(selectors: list[str], preset: str | None = None, root: str | Path | None = None) -> list[Recipe]:
    """The recipes ``--dataset`` selectors name: catalogue ids and task prefixes, the HighD
    registrations of the store (by prefix; one at a time) and any other stored id (by its full id)."""
    catalogue = {r.id for r in CATALOGUE}
    highd = any(s.startswith("highd/") for s in selectors)
    extra = stored_recipes(root) if highd or any(ID_PATTERN.fullmatch(s) and s not in catalogue
                                                 for s in selectors) else None
    recipes = find(selectors, preset=preset, extra=extra)
    if highd and len(recipes) > 1:
        raise RecipeError(f"--dataset {', '.join(selectors)}: several HighD registrations match "
                          f"({', '.join(r.id for r in recipes)}); name one in full")
    return recipes


def build_and_load(recipes: list[Recipe], root: str | Path | None = None,
                   progress: Progress | None = None) -> list[Dataset]:
    """Build whatever is missing, then load every dataset. A dataset only the store holds (an import, a
    subset) is never rebuilt: its recipe is its source's.

    The array hashes are not recomputed here: data enters the store only through a build (which hashes
    the arrays it writes) or an import (which checks them), and every HDF5 chunk carries a Fletcher-32
    checksum, so a changed byte still fails the read. ``icrl-bench data verify`` recomputes them."""
    catalogue, store = {r.id for r in CATALOGUE}, Store(root)
    out = []
    for r in recipes:
        if r.id in catalogue or not store.exists(r.id):  # catalogue ids, and a user map's new recipes
            build_recipe(r, root=root, progress=progress)
        out.append(load_dataset(r.id, root=root))
    return out


def load_dataset(dataset_id: str, root: str | Path | None = None, as_torch: bool = False,
                 verify: bool = False) -> Dataset | dict[str, Any]:
    """Arrays of a stored dataset, ready for training (numpy, or torch tensors with ``as_torch``).

    Every HDF5 chunk carries a checksum, so corruption fails the read even without ``verify``;
    ``verify=True`` also recomputes each array's SHA-256 against the manifest.
    """
    store = Store(root)
    ds = store.read(dataset_id)
    if verify:
        check_array_hashes(ds, store.data_path(dataset_id))
    return ds.to_torch() if as_torch else ds


def check_array_hashes(ds: Dataset, where: object) -> None:
    """Recompute every array's SHA-256 against ``ds``'s manifest (and the manifest's own digest of them);
    raise DatasetError naming ``where`` and the array that differs."""
    specs = ds.manifest.get("arrays", {})
    for name in sorted(set(specs) | set(ds.arrays)):
        if name not in ds.arrays:
            raise DatasetError(f"{where}: missing array '{name}' listed in the manifest")
        if name not in specs:
            raise DatasetError(f"{where}: array '{name}' is not listed in the manifest")
        got = array_sha256(ds.arrays[name])
        if got != specs[name]["sha256"]:
            raise DatasetError(f"{where}: array '{name}' does not match its SHA-256 in the manifest "
                               f"(expected {specs[name]['sha256'][:12]}..., got {got[:12]}...); the data is corrupt")
    if digest_of({k: v["sha256"] for k, v in specs.items()}) != ds.manifest.get("sha256"):
        raise DatasetError(f"{where}: field 'sha256' of the manifest does not match its array hashes")


def check_file_names(manifest: dict[str, Any], where: object) -> None:
    """Every side file a manifest lists is a plain name inside the dataset's folder (no path escapes)."""
    files = manifest.get("files", {})
    if not isinstance(files, dict):
        raise DatasetError(f"{where}: manifest field 'files' must map file names to SHA-256 digests")
    if len(files) > MAX_SIDE_FILES:
        raise DatasetError(f"{where}: manifest field 'files' lists {len(files)} files, more than {MAX_SIDE_FILES}")
    for name in files:
        if not isinstance(name, str) or Path(name).name != name or name in (".", "..") or "\\" in name:
            raise DatasetError(f"{where}: manifest field 'files' lists {str(name)[:80]!r}, which is not a plain file "
                               f"name inside the dataset's folder")
        if name in (DATA_FILE, MANIFEST_FILE) or name.startswith(".") or len(name) > 100 or "\0" in name:
            raise DatasetError(f"{where}: manifest field 'files' lists {name[:80]!r}, a name a side file may not have "
                               f"(the store's own {DATA_FILE} and {MANIFEST_FILE}, hidden names, over 100 characters)")


def verify_dataset(dataset_id: str, root: str | Path | None = None) -> dict[str, Any]:
    """Recompute every hash and check episode structure; raise DatasetError naming what differs."""
    store = Store(root)
    manifest = store.manifest(dataset_id)
    path = store.data_path(dataset_id)
    ds = read_hdf5(path)
    if ds.manifest != manifest:
        raise DatasetError(f"{path}: the embedded manifest differs from {store.path(dataset_id) / 'manifest.json'}")
    check_array_hashes(ds, path)
    check_transitions(ds.arrays, where=str(path))
    check_file_names(manifest, store.path(dataset_id) / "manifest.json")
    absent = set(manifest.get("files_not_exported", []))
    for name, digest in manifest.get("files", {}).items():
        f = store.file(dataset_id, name)
        if name in absent and not f.exists():
            continue  # imported from a file that did not carry it: said in the manifest, not corrupt
        if not f.exists() or file_sha256(f) != digest:
            raise DatasetError(f"{f}: file '{name}' is missing or does not match its SHA-256 in the manifest")
    pin = pinned_digest(dataset_id)
    return {"id": dataset_id, "ok": True, "sha256": manifest["sha256"], "arrays": len(ds.arrays), "steps": len(ds),
            "files_not_exported": sorted(absent), "file_format": file_format(path),
            # whether the data is the catalogue's pinned data (None: an id nobody pinned)
            "pinned": None if pin is None else pin == manifest["sha256"]}


def upgrade_dataset(dataset_id: str, root: str | Path | None = None) -> bool:
    """Rewrite a stored dataset's file in the portable format (:data:`registry.hdf5.LIBVER`, gzip) when it is
    not; its id, arrays and array hashes stay as they are. The manifest gains what newer builds record (the
    stored dtypes, observation labels). Returns whether it rewrote anything."""
    store = Store(root)
    path = store.data_path(dataset_id)
    if not path.is_file():
        store.read(dataset_id)  # raises the missing-file error with its fix
    if file_format(path)["portable"]:
        return False
    ds = store.read(dataset_id)
    check_array_hashes(ds, path)
    manifest = dict(ds.manifest)
    manifest["observation_space"] = _stored_dtype(manifest.get("observation_space", {}), ds.arrays["observations"])
    manifest["action_space"] = _stored_dtype(manifest.get("action_space", {}), ds.arrays["actions"])
    task = (manifest.get("env_spec") or {}).get("task")
    if manifest["observation_space"].get("type") == "Box" and task and "labels" not in manifest["observation_space"]:
        from icrl_bench.envs.mujoco import observation_labels

        manifest["observation_space"] = {**manifest["observation_space"], "labels": observation_labels(task)}
    with store.lock(dataset_id):
        scratch = store.scratch(dataset_id)
        try:
            for name in manifest.get("files", {}):
                if store.file(dataset_id, name).exists():
                    shutil.copyfile(store.file(dataset_id, name), scratch / name)
            store.commit(Dataset(ds.arrays, manifest), scratch, replace=True)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return True


def export_dataset(dataset_id: str, format: str, path: str | Path, root: str | Path | None = None) -> Path:
    """Write a stored dataset to ``path`` as ``hdf5`` (a self-contained copy), ``mcap``, ``d4rl`` (one flat
    HDF5 file) or ``minari`` (a Minari dataset under the folder ``path``)."""
    if format not in EXPORT_FORMATS:
        raise RecipeError(f"unknown export format '{format}'; choose one of {', '.join(EXPORT_FORMATS)}")
    store = Store(root)
    ds = store.read(dataset_id)
    check_array_hashes(ds, store.data_path(dataset_id))
    if format == "minari":
        from icrl_bench.registry.minari_format import write_minari  # minari is an optional extra

        return write_minari(Path(path), ds, step_seconds(ds.manifest))
    files = {name: store.file(dataset_id, name).read_bytes() for name in ds.manifest.get("files", {})
             if store.file(dataset_id, name).exists()}  # the side files travel with the data
    path = Path(path)
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory: give a file path (e.g. --out {path / f'data.{format}'})")
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):  # left by an export that was killed
        if stale.is_file() and not stale.is_symlink():
            stale.unlink(missing_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        if format == "hdf5":
            write_hdf5(tmp, ds)  # the portable format, whatever the store's file was written with
            add_files_hdf5(tmp, files)
        elif format == "d4rl":
            write_d4rl(tmp, ds)
        else:
            write_mcap(tmp, ds, files=files, dt=step_seconds(ds.manifest))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


MAX_SIDE_FILES = 64

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_any(path: str | Path) -> Dataset:
    """Read an HDF5 or MCAP dataset file (format told by its magic bytes) and check it fully."""
    path = Path(path)
    check_regular_file(path, "dataset file")  # a FIFO would block the read forever
    with open(path, "rb") as f:
        head = f.read(8)
    if head == HDF5_MAGIC:
        ds = read_hdf5(path)
    elif head == MCAP_MAGIC:
        ds = read_mcap(path)
    else:
        raise DatasetError(f"{path}: neither an HDF5 nor an MCAP file (unknown magic bytes)")
    if "id" not in ds.manifest:
        raise DatasetError(f"{path}: manifest lacks field 'id'")
    parse_id(ds.manifest["id"])
    check_file_names(ds.manifest, path)
    check_env_spec(ds.manifest, path)
    check_array_hashes(ds, path)
    check_transitions(ds.arrays, where=str(path))
    check_values(ds, path)
    return ds


def check_counts(ds: Dataset, where: object) -> None:
    """The manifest's ``counts`` are those of its arrays (recomputed, not trusted)."""
    got, said = counts(ds.arrays, ds.source_names), ds.manifest.get("counts")
    if not isinstance(said, dict):
        raise DatasetError(f"{where}: manifest field 'counts' must be an object (steps, episodes, ...)")
    for key, value in got.items():
        if key in said and said[key] != value:
            raise DatasetError(f"{where}: manifest field 'counts.{key}' is {str(said[key])[:80]}, the arrays give "
                               f"{str(value)[:80]}; the manifest is not of this data")


def check_values(ds: Dataset, where: object) -> None:
    """Finite rewards, costs and observations, and actions inside the manifest's action space."""
    for name in ("observations", "next_observations", "rewards", "costs"):
        a = ds.arrays.get(name)
        if a is not None and np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            raise DatasetError(f"{where}: array '{name}' holds NaN or infinite values at row "
                               f"{int(np.flatnonzero(~np.isfinite(a).reshape(len(a), -1).all(axis=1))[0])}")
    space, actions = ds.manifest.get("action_space") or {}, ds.arrays.get("actions")
    if actions is None or not isinstance(space, dict):
        return
    if space.get("type") == "Discrete":
        bad = (actions < 0) | (actions >= int(space["n"])) | (actions != np.round(actions))
    elif space.get("type") == "Box":
        low, high = np.asarray(space["low"], float), np.asarray(space["high"], float)
        flat = actions.reshape(len(actions), -1)
        bad = ((flat < low.reshape(-1) - 1e-6) | (flat > high.reshape(-1) + 1e-6)).any(axis=1)
    else:
        return
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DatasetError(f"{where}: array 'actions' row {row} ({actions[row].tolist()}) is outside the action space "
                           f"{space.get('type')} of the manifest")


def side_files(path: Path, manifest: dict[str, Any]) -> tuple[dict[str, bytes], list[str]]:
    """The side files a dataset file carries, checked against the manifest's digests, and the names
    the manifest lists that the file does not carry."""
    path = Path(path)
    with open(path, "rb") as f:
        carried = read_files_hdf5(path) if f.read(8) == HDF5_MAGIC else read_mcap_files(path)
    listed = manifest.get("files", {})
    for name, data in carried.items():
        if name not in listed:
            raise DatasetError(f"{path}: carries a file '{name}' its manifest does not list")
        got = hashlib.sha256(data).hexdigest()
        if got != listed[name]:
            raise DatasetError(f"{path}: file '{name}' does not match its SHA-256 in the manifest; the file is corrupt")
    return carried, sorted(set(listed) - set(carried))


def import_dataset(path: str | Path, root: str | Path | None = None) -> tuple[str, str]:
    """Add a dataset file (HDF5 or MCAP) to the store under its manifest id, with the side files it
    carries (those it does not are listed as ``files_not_exported``). Returns the id and ``"imported"``, or
    ``"identical"`` when the store already holds the same data under that id (nothing is written)."""
    ds = read_for_store(path)
    provenance = {"file": Path(path).name, "file_sha256": file_sha256(Path(path)), "at": now_utc()}
    return ds.manifest["id"], register_file(ds, path, root, "imported", provenance)


def read_for_store(path: str | Path) -> Dataset:
    """Read a dataset file fully checked (:func:`read_any`) and refuse it when its id is a catalogue id
    and the file is of another recipe or of data other than the id's pin, or when its values mean something
    else than its manifest says (:func:`check_semantics`, :func:`check_counts`)."""
    ds = read_any(path)
    dataset_id = ds.manifest["id"]
    for r in CATALOGUE:
        if r.id == dataset_id and ds.manifest.get("recipe_fingerprint") != r.fingerprint():
            raise RecipeError(f"{path}: id '{dataset_id}' belongs to a catalogue recipe but the file was built "
                              f"from another recipe; give it a new name or version")
    pin = pinned_digest(dataset_id)
    if pin and ds.manifest["sha256"] != pin:
        raise DatasetError(f"{path}: its data (sha256 {ds.manifest['sha256'][:12]}) is not the catalogue's "
                           f"{dataset_id} (pinned {pin[:12]}); import it under an id of your own")
    check_semantics(ds.arrays, ds.manifest, path)  # after the pin: a forged catalogue id is told as such
    check_counts(ds, path)
    return ds


def register_file(ds: Dataset, path: str | Path, root: str | Path | None, key: str,
                  provenance: dict[str, Any]) -> str:
    """Commit ``ds``, read from ``path`` by :func:`read_for_store`, with the side files the file carries and
    ``provenance`` under manifest field ``key`` (``imported``, ``pulled``). Returns :func:`_add_new`'s status."""
    files, absent = side_files(Path(path), ds.manifest)
    manifest = {**ds.manifest, key: provenance, **({"files_not_exported": absent} if absent else {})}
    return _add_new(Store(root), Dataset(ds.arrays, manifest), files, where=path)


def _add_new(store: Store, ds: Dataset, files: dict[str, bytes], where: object) -> str:
    """Commit ``ds`` (and its side files) under a new id: ``"imported"``, or ``"identical"`` when the store
    already holds the same data there; other data under that id is an error (versions are immutable)."""
    dataset_id = ds.manifest["id"]
    with store.lock(dataset_id):
        if store.exists(dataset_id):
            if store.manifest(dataset_id).get("sha256") == ds.manifest["sha256"]:
                return "identical"
            raise RecipeError(f"{where}: '{dataset_id}' already exists in {store.root} with different data; "
                              f"versions are immutable (remove it first with `icrl-bench data rm {dataset_id}`)")
        scratch = store.scratch(dataset_id)
        try:
            for name, data in files.items():
                (scratch / name).write_bytes(data)
            store.commit(ds, scratch)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return "imported"


def _episodes(ids: list[int]) -> str:
    return f"episodes {ids}" if len(ids) <= 8 else f"{len(ids)} episodes (listed in extra.derived)"


def subset_dataset(source_id: str, new_id: str, drop: list[int] | None = None, drop_violating: bool = False,
                   root: str | Path | None = None) -> tuple[Dataset, str]:
    """Store ``source_id`` without some of its episodes under ``new_id``: the episodes ``drop`` (their
    ``episode_ids``) and, with ``drop_violating``, every episode with a cost. A data ablation, e.g. an expert
    set without its one violating episode. The manifest names the source and the dropped episodes
    (``extra.derived``); its counts, hashes and (for an expert set) the expert's reference returns are
    those of the episodes kept. Returns the dataset and ``"imported"`` or ``"identical"``."""
    parse_id(new_id)
    if any(r.id == new_id for r in CATALOGUE):
        raise RecipeError(f"--id {new_id}: a catalogue recipe's id; give the subset an id of its own")
    task = source_id.rsplit("/", 1)[0]
    if new_id.rsplit("/", 1)[0] != task:
        raise RecipeError(f"--id {new_id}: a subset is data of its source's task; name it {task}/<name>-vN")
    src = load_dataset(source_id, root)
    a, m = src.arrays, src.manifest
    ids = np.unique(a["episode_ids"])
    dropped = set(drop or []) | (set(np.unique(a["episode_ids"][a["costs"] > 0]).tolist()) if drop_violating else set())
    if missing := sorted(dropped - set(ids.tolist())):
        raise DatasetError(f"{source_id}: no episode {missing[0]} (its episode_ids run {ids.min()}..{ids.max()})")
    if not dropped:
        raise DatasetError(f"{source_id}: the subset drops no episode (no --drop-episode given"
                           f"{', and no episode has a cost' if drop_violating else ''}); it would equal its source")
    if len(dropped) == len(ids):
        raise DatasetError(f"{source_id}: dropping {len(dropped)} episodes leaves none")
    arrays = {k: v[~np.isin(a["episode_ids"], sorted(dropped))] for k, v in a.items()}
    specs = array_specs(arrays)
    refs = dict(m.get("reference_returns") or {})
    if m["source_names"] == ["expert"]:  # elsewhere the expert's references are of another set
        ep = arrays["episode_ids"]  # contiguous blocks: one slice per episode, so linear in the rows
        bounds = np.r_[np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]]), len(ep)]
        refs["expert"] = episode_stats(
            [{"return": float(arrays["rewards"][i:j].sum()), "cost": int((arrays["costs"][i:j] > 0).sum()),
              "length": int(j - i)} for i, j in zip(bounds[:-1].tolist(), bounds[1:].tolist())])
    extra = {k: v for k, v in (m.get("extra") or {}).items() if k != "coverage"}  # coverage: of the whole source
    extra["derived"] = {"from": source_id, "from_sha256": m["sha256"], "dropped_episodes": sorted(dropped)}
    manifest = {k: v for k, v in m.items() if k not in ("recipe_fingerprint", "imported")}
    manifest.update({"id": new_id, "version": parse_id(new_id)[1], "counts": counts(arrays, m["source_names"]),
                     "description": f"{m.get('description', source_id)}, without {_episodes(sorted(dropped))}",
                     "arrays": specs, "sha256": digest_of({k: v["sha256"] for k, v in specs.items()}),
                     "reference_returns": refs, "extra": extra, "files": {}, "created_at": now_utc()})
    ds = Dataset(arrays, strict_json(manifest))
    return ds, _add_new(Store(root), ds, {}, where=f"--id {new_id}")


def remove_dataset(dataset_id: str, root: str | Path | None = None) -> None:
    """Delete a dataset from the store."""
    Store(root).remove(dataset_id)
