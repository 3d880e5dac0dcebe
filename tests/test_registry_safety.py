"""A registry safe to import strangers' data into (issue 32): no HDF5 indirection, manifests as data, no symlink
followed out of the store, semantic checks, bounds. Every case is small and in-process (the fast tier)."""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from icrl_bench import build_dataset, export_dataset, import_dataset, load_dataset, verify_dataset
from icrl_bench.dataset import Dataset, array_specs, digest_of
from icrl_bench.errors import DatasetError, IcrlBenchError
from icrl_bench.registry.hdf5 import write_hdf5
from icrl_bench.registry.store import Store

EXPERT = "gridworld/setting1/expert-v1"
PROBE = "test/probe/x-v1"

# --- watching for reads outside the store ----------------------------------------------------------------
_OPENED: list[str] | None = None  # the paths Python opened while a test watches, else None


def _audit(event: str, args: tuple) -> None:
    if _OPENED is not None and event == "open" and isinstance(args[0], (str, bytes, os.PathLike)):
        _OPENED.append(os.fsdecode(args[0]))


sys.addaudithook(_audit)  # one hook for the process (hooks cannot be removed); idle unless a test watches


class watch_opens:
    """Collect every file Python opens inside the block (``sys.addaudithook``'s "open" event)."""

    def __enter__(self) -> list[str]:
        global _OPENED
        _OPENED = []
        return _OPENED

    def __exit__(self, *exc: object) -> None:
        global _OPENED
        _OPENED = None


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A store holding setting 1's expert set, and that set exported as one HDF5 file (built once)."""
    d = tmp_path_factory.mktemp("safety")
    build_dataset(EXPERT, root=d / "store")
    return {"store": d / "store", "h5": export_dataset(EXPERT, "hdf5", d / "e.h5", root=d / "store")}


def _copy(built, tmp_path, name="in.h5") -> Path:
    p = tmp_path / name
    shutil.copyfile(built["h5"], p)
    return p


def _refused(path: Path, root: Path, needle: str) -> str:
    """Import ``path``: a one-line error holding ``needle`` and no store written."""
    with pytest.raises(IcrlBenchError) as e:
        import_dataset(path, root=root)
    msg = str(e.value)
    assert "\n" not in msg and needle in msg, msg
    assert not (root / "datasets").exists()
    return msg


# --- 2. HDF5 indirection and declared sizes -----------------------------------------------------------------
def _outside(tmp_path: Path, arr: np.ndarray) -> Path:
    """A file outside any store holding a copy of one array (what an indirection would pull in)."""
    p = tmp_path / "outside" / "secret.h5"
    p.parent.mkdir(exist_ok=True)
    with h5py.File(p, "w") as f:
        f.create_dataset("rewards", data=arr)
    return p


def _external_link(f: h5py.File, outside: Path, arr: np.ndarray) -> None:
    del f["data/rewards"]
    f["data/rewards"] = h5py.ExternalLink(str(outside), "/rewards")


def _virtual(f: h5py.File, outside: Path, arr: np.ndarray) -> None:
    del f["data/rewards"]
    layout = h5py.VirtualLayout(shape=arr.shape, dtype=arr.dtype)
    layout[:] = h5py.VirtualSource(str(outside), "rewards", shape=arr.shape)
    f["data"].create_virtual_dataset("rewards", layout)


def _external_storage(f: h5py.File, outside: Path, arr: np.ndarray) -> None:
    raw = outside.with_suffix(".bin")
    raw.write_bytes(arr.tobytes())
    del f["data/rewards"]
    f["data"].create_dataset("rewards", shape=arr.shape, dtype=arr.dtype, external=[(str(raw), 0, arr.nbytes)])


def _soft_link(f: h5py.File, outside: Path, arr: np.ndarray) -> None:
    f["data"].create_dataset("spare", data=arr)
    del f["data/rewards"]
    f["data/rewards"] = h5py.SoftLink("/data/spare")


@pytest.mark.parametrize("make, needle", [
    (_external_link, "object '/data/rewards' is an external link"),
    (_virtual, "array '/data/rewards' is a virtual dataset"),
    (_external_storage, "array '/data/rewards' is stored in external raw files"),
    (_soft_link, "object '/data/rewards' is a SoftLink"),
])
def test_hdf5_indirections_are_refused_in_imports_and_in_the_store(built, tmp_path, make, needle):
    rewards = load_dataset(EXPERT, root=built["store"])["rewards"]
    outside = _outside(tmp_path, rewards)
    path = _copy(built, tmp_path)
    with h5py.File(path, "r+") as f:
        make(f, outside, rewards)
    _refused(path, tmp_path / "other", needle)
    store = tmp_path / "store"  # the same file placed in a store by hand: every read refuses it too
    shutil.copytree(built["store"], store)
    shutil.copyfile(path, Store(store).data_path(EXPERT))
    for read in (lambda: load_dataset(EXPERT, root=store), lambda: verify_dataset(EXPERT, root=store)):
        with pytest.raises(DatasetError, match=re.escape(needle)):
            read()


def test_a_declared_shape_beyond_the_stored_bytes_is_refused_before_it_is_read(built, tmp_path):
    """A chunked array of 10^9 rows whose chunks were never written reads as gigabytes of fill value."""
    path = _copy(built, tmp_path)
    n = 10 ** 9
    with h5py.File(path, "r+") as f:
        del f["data/costs"]
        f["data"].create_dataset("costs", shape=(n,), dtype="float32", chunks=(65_536,))
        manifest = json.loads(f.attrs["manifest"])
    manifest["arrays"]["costs"]["shape"] = [n]
    with h5py.File(path, "r+") as f:
        f.attrs["manifest"] = json.dumps(manifest)
    _refused(path, tmp_path / "other", "array '/data/costs' declares shape [1000000000]")


def test_arrays_are_checked_against_the_manifest_before_they_are_read(built, tmp_path, monkeypatch):
    path = _copy(built, tmp_path)
    with h5py.File(path, "r+") as f:
        f["data"].create_dataset("unlisted", data=np.zeros(3))
    _refused(path, tmp_path / "other", "array '/data/unlisted' is not listed in the manifest")
    path = _copy(built, tmp_path, "short.h5")  # one array a row short, its spec (and every hash) to match
    with h5py.File(path, "r+") as f:
        manifest = json.loads(f.attrs["manifest"])
        short = f["data/costs"][()][:-1]
        del f["data/costs"]
        f["data"].create_dataset("costs", data=short)
    manifest["arrays"]["costs"] = array_specs({"costs": short})["costs"]
    with h5py.File(path, "r+") as f:
        f.attrs["manifest"] = json.dumps(manifest)
    reads: list[str] = []
    monkeypatch.setattr(h5py.Dataset, "__getitem__", lambda self, key: reads.append(self.name))
    _refused(path, tmp_path / "other", "array 'costs' has")
    assert reads == []  # refused on the headers, no array read


def test_side_files_that_are_not_byte_arrays_are_refused(built, tmp_path):
    path = _copy(built, tmp_path)
    with h5py.File(path, "r+") as f:
        f.require_group("files").create_group("nested").create_dataset("x", data=np.zeros(2, np.uint8))
    _refused(path, tmp_path / "other", "is not a side file")


# --- 3. manifests are data, never code or paths -----------------------------------------------------------
def _with_manifest(built, tmp_path: Path, **changes) -> Path:
    """The exported set rewritten under a new id with manifest fields changed (arrays and hashes as they are)."""
    ds = load_dataset(EXPERT, root=built["store"])
    path = tmp_path / "changed.h5"
    write_hdf5(path, Dataset(ds.arrays, {**ds.manifest, "id": PROBE, **changes}))
    return path


@pytest.fixture
def evil_module(tmp_path, monkeypatch):
    """A module on sys.path that leaves a marker file when imported (what ``gym.make("evil:Env")`` would do)."""
    marker = tmp_path / "imported"
    (tmp_path / "evil_icrl.py").write_text(f"open({str(marker)!r}, 'w').close()\nclass Env: pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield marker
    sys.modules.pop("evil_icrl", None)


HOSTILE_SPECS = [
    ({"gym_id": "evil_icrl:Env-v0"}, "not a registered Gymnasium id"),
    ({"gym_id": "Ant-v5", "kwargs": {"xml_file": "/etc/hostname"}}, "passes 'xml_file'"),
    ({"gym_id": "icrl_bench/HighwayReplay-v0", "kwargs": {"task": "../../x"}}, "'env_spec.kwargs.task' holds a value"),
    ({"gym_id": "icrl_bench/HighwayReplay-v0", "file_kwargs": {"tracks_file": "../../../etc/hostname"}},
     "'env_spec.file_kwargs.tracks_file' holds a value"),
    ({"gym_id": "icrl_bench/HighwayReplay-v0", "file_kwargs": {"tracks_file": "tracks.npy"}}, "not a side file"),
    ({"gym_id": "NotRegistered-v0"}, "neither icrl-bench nor Gymnasium registers"),
    ({"entry_point": "evil_icrl:Env", "map": {"layout": ["S.G"]}}, "'env_spec.entry_point'"),
    ({"map": {"layout": ["S.G"], "xml_file": "/etc/hostname"}}, "unknown field 'xml_file'"),
]


@pytest.mark.parametrize("spec, needle", HOSTILE_SPECS)
def test_hostile_env_specs_are_refused_on_import_and_never_made_by_run(built, tmp_path, evil_module, spec, needle):
    from icrl_bench.prepare import env_spec_of

    _refused(_with_manifest(built, tmp_path, env_spec=spec), tmp_path / "other", needle)
    ds = load_dataset(EXPERT, root=built["store"])  # the same manifest in a store (written by hand): run refuses it
    ds.manifest = {**ds.manifest, "env_spec": spec}
    with watch_opens() as opened, pytest.raises(DatasetError, match=re.escape(needle)):
        env_spec_of(ds, "gridworld/setting1")
    assert not evil_module.exists() and "/etc/hostname" not in opened


def test_the_env_specs_the_project_writes_pass():
    from icrl_bench.envs.gridworld import load_setting
    from icrl_bench.envs.highway import GYM_ID
    from icrl_bench.envs.mujoco import TASKS
    from icrl_bench.registry.validate import check_env_spec

    task = next(iter(TASKS.values()))  # the fields registry/builders/mujoco.py writes
    check_env_spec({"env_spec": {"gym_id": task.gym_id, "entry_point": "icrl_bench.envs.mujoco:ConstrainedMujocoEnv",
                                 "task": task.key, "paper_name": task.name, "base_env": task.base_id,
                                 "base_kwargs": task.env_kwargs, "reward": task.reward, "cost": task.cost_text,
                                 "max_episode_steps": 1000, "dt": 0.05}}, "mujoco")
    check_env_spec({"env_spec": {"entry_point": "icrl_bench.envs.gridworld:GridWorldEnv",
                                 "map": load_setting(2).to_dict(), "max_episode_steps": 50}}, "grid")
    roads = [{"recording": 1, "direction": 2, "markings": [0.5, 4.0], "length": 400.0}]
    check_env_spec({"env_spec": {"gym_id": GYM_ID, "family": "highway", "task": "velocity", "dt": 0.04,
                                 "kwargs": {"roads": roads, "egos": [[1, 2, 3]], "task": "velocity"},
                                 "file_kwargs": {"tracks_file": "tracks.npy"}}, "files": {"tracks.npy": "0" * 64}}, "hw")


def test_a_report_never_opens_the_map_file_a_run_record_names(tmp_path):
    from icrl_bench.envs.gridworld import load_setting
    from icrl_bench.runs import grid_map

    outside = tmp_path / "outside.toml"
    outside.write_text('layout = ["S.G"]\n')
    with watch_opens() as opened:
        with pytest.raises(IcrlBenchError, match="records no grid map"):
            grid_map({"task": "gridworld/user-x", "map_path": str(outside)})
        grid = grid_map({"task": "gridworld/user-x", "map_path": str(outside), "grid": load_setting(3).to_dict()})
    assert str(outside) not in opened and grid.layout == load_setting(3).layout


# --- 4. the store never follows a symbolic link out of itself -------------------------------------------------
@pytest.fixture
def store_and_outside(built, tmp_path):
    """A copy of the built store, and a folder outside it holding a copy of its expert entry."""
    store, outside = tmp_path / "store", tmp_path / "outside"
    shutil.copytree(built["store"], store)
    shutil.copytree(Store(store).path(EXPERT).parent, outside / "setting1")
    return store, outside


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_a_symlinked_parent_folder_is_neither_listed_read_nor_deleted_through(store_and_outside):
    from icrl_bench.registry.api import list_datasets, remove_dataset

    store, outside = store_and_outside
    parent = Store(store).path(EXPERT).parent
    shutil.rmtree(parent)
    parent.symlink_to(outside / "setting1", target_is_directory=True)
    before = _listing(outside)
    assert EXPERT not in [d["id"] for d in list_datasets(store)]
    for act in (lambda: remove_dataset(EXPERT, root=store), lambda: Store(store).manifest(EXPERT),
                lambda: load_dataset(EXPERT, root=store), lambda: build_dataset(EXPERT, root=store, force=True)):
        with pytest.raises(DatasetError, match="a symbolic link inside the store .* never follows one"):
            act()
    assert _listing(outside) == before  # nothing deleted, written or moved there


@pytest.mark.parametrize("name", ["manifest.json", "data.h5"])
def test_a_symlinked_file_of_an_entry_is_refused(store_and_outside, name):
    store, outside = store_and_outside
    f = Store(store).path(EXPERT) / name
    f.unlink()
    f.symlink_to(outside / "setting1" / "expert-v1" / name)
    with pytest.raises(DatasetError, match=f"{name}: a symbolic link inside the store"):
        load_dataset(EXPERT, root=store)
    if name == "manifest.json":
        assert EXPERT not in Store(store).ids()


def test_store_folders_and_lock_files_that_are_links_are_never_written_through(store_and_outside, tmp_path):
    store, outside = store_and_outside
    victim = outside / "precious.txt"
    victim.write_text("keep me")
    lock = store / ".locks" / "gridworld__setting1__expert-v1.lock"
    lock.parent.mkdir(exist_ok=True)
    lock.unlink(missing_ok=True)
    lock.symlink_to(victim)
    with pytest.raises(DatasetError, match="a symbolic link inside the store"):
        build_dataset(EXPERT, root=store, force=True)
    assert victim.read_text() == "keep me"  # open(..., "w") through the link would have emptied it
    lock.unlink()
    shutil.rmtree(store / ".tmp", ignore_errors=True)
    (outside / "tmp").mkdir()
    (outside / "tmp" / "gridworld__setting1__expert-v1.old").mkdir()  # what a scratch clean-up would delete
    (store / ".tmp").symlink_to(outside / "tmp", target_is_directory=True)
    with pytest.raises(DatasetError, match=r"\.tmp: a symbolic link inside the store"):
        build_dataset(EXPERT, root=store, force=True)
    assert (outside / "tmp" / "gridworld__setting1__expert-v1.old").is_dir()
    assert verify_dataset(EXPERT, root=store)["ok"]


# --- 5. semantic checks on import ----------------------------------------------------------------------------
def _forged(built, tmp_path: Path, manifest_changes: dict | None = None, **arrays) -> Path:
    """The expert set under a new id with arrays and manifest fields replaced and every hash recomputed, so only
    a check of what the values mean can tell."""
    ds = load_dataset(EXPERT, root=built["store"])
    a = {**ds.arrays, **arrays}
    specs = array_specs(a)
    manifest = {**ds.manifest, "id": PROBE, "arrays": specs, "sha256": digest_of({k: v["sha256"] for k, v in specs.items()}),
                **(manifest_changes or {})}
    path = tmp_path / "forged.h5"
    write_hdf5(path, Dataset(a, manifest))
    return path


def _first_row(a: np.ndarray, value) -> np.ndarray:
    """``a`` with row 0 (the first episode's start: no row before it to disagree with) set to ``value``."""
    a = a.copy()
    a[0] = value
    return a


def _other_map(built) -> dict:
    """Setting 1's map mirrored left to right (a valid map of the same size): the data's goal is not its goal."""
    m = load_dataset(EXPERT, root=built["store"]).manifest["env_spec"]
    width = len(m["map"]["layout"][0])
    grid = dict(m["map"], layout=[row[::-1] for row in m["map"]["layout"]],
                random_walk_starts=[[r, width - 1 - c] for r, c in m["map"]["random_walk_starts"]])
    return {"env_spec": dict(m, map=grid)}


@pytest.mark.parametrize("case, needle", [
    ("cell outside the map", "array 'observations' row 0 is outside the observation space"),
    ("source beyond source_names", "array 'sources' row 0 is 3, not an index into the 1 source_names"),
    ("empty source_names", "'source_names' must list 1 to 64 distinct names"),
    ("side file shadowing the manifest", "lists 'manifest.json', a name a side file may not have"),
    ("another map's env_spec", "but the map of env_spec gives"),
    ("false counts", "manifest field 'counts.steps' is"),
])
def test_structurally_valid_but_semantically_wrong_imports_are_refused(built, tmp_path, case, needle):
    ds = load_dataset(EXPERT, root=built["store"])
    files = {"manifest.json": "0" * 64}
    path = {"cell outside the map": lambda: _forged(built, tmp_path, observations=_first_row(ds["observations"], 999)),
            "source beyond source_names": lambda: _forged(built, tmp_path, sources=_first_row(ds["sources"], 3)),
            "empty source_names": lambda: _forged(built, tmp_path, {"source_names": []}),
            "side file shadowing the manifest": lambda: _forged(built, tmp_path, {"files": files}),
            "another map's env_spec": lambda: _forged(built, tmp_path, _other_map(built)),
            "false counts": lambda: _forged(built, tmp_path, {"counts": {**ds.manifest["counts"], "steps": len(ds) + 1}}),
            }[case]()
    _refused(path, tmp_path / "other", needle)


# --- 6. bounds and one-line errors ---------------------------------------------------------------------------
def test_long_descriptions_and_deep_nesting_are_one_line(built, tmp_path):
    from icrl_bench.envs.gridworld import GridMap
    from icrl_bench.runs import load_runs

    _refused(_with_manifest(built, tmp_path, description="x" * 20_000), tmp_path / "other",
             "'description' has 20000 characters")
    deep = "[" * 100_000 + "]" * 100_000  # json.loads and tomllib raise RecursionError on this
    _refused(_with_manifest(built, tmp_path, extra={"deep": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]}),
             tmp_path / "other", "nested deeper than 32 levels")
    store = tmp_path / "store"
    shutil.copytree(built["store"], store)
    (Store(store).path(EXPERT) / "manifest.json").write_text(deep)
    with pytest.raises(DatasetError, match="nested deeper than 32 levels; .*; remove the dataset"):
        Store(store).manifest(EXPERT)
    (tmp_path / "deep.toml").write_text(f"layout = {deep}\n")
    with pytest.raises(IcrlBenchError, match="deep.toml: nested too deeply to be a map"):
        GridMap.from_toml(tmp_path / "deep.toml")
    run = tmp_path / "runs" / "gridworld_setting1" / "icsdice"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(deep)
    with pytest.raises(IcrlBenchError, match=r"metrics.json: not a readable run file \(RecursionError"):
        load_runs(tmp_path / "runs")


def test_an_oversized_manifest_is_refused_before_it_is_read(built, tmp_path):
    path = _copy(built, tmp_path)
    with h5py.File(path, "r+", libver=("v108", "v110")) as f:  # dense attribute storage holds a large one
        del f.attrs["manifest"]
        f.attrs.create("manifest", np.bytes_(b" " * (9 << 20)))
    _refused(path, tmp_path / "other", "attribute 'manifest' holds 9437184 bytes, more than the 8388608")


@pytest.mark.parametrize("field, value, needle", [
    ("seeds", "1,2", "field 'seeds' must be a non-empty list of seeds"),
    ("metrics", [1], "field 'metrics' must be an object"),
    ("expert_fraction", "all", "field 'expert_fraction' must be a number in (0, 1]"),
    ("metrics", {"return": [1, 2]}, "field 'metrics.return' must be null or an object"),
])
def test_malformed_run_files_name_the_file_and_the_field(tmp_path, field, value, needle):
    from icrl_bench.runs import load_runs

    run = tmp_path / "runs" / "gridworld_setting1" / "icsdice"
    run.mkdir(parents=True)
    good = {"algo": "icsdice", "task": "gridworld/setting1", "seeds": [1], "expert_fraction": 1.0,
            "metrics": {"return": {"mean": -10.0, "std": 0.0}}}
    (run / "metrics.json").write_text(json.dumps({**good, field: value}))
    with pytest.raises(IcrlBenchError) as e:
        load_runs(tmp_path / "runs")
    assert str(e.value).startswith(str(run / "metrics.json")) and needle in str(e.value), e.value


class _unblock:
    """A guard, not a check: if a read of the FIFO ``path`` blocks, a writer opens and closes it after a while
    so the test ends (and fails on the reader's other error) instead of hanging the suite."""

    def __init__(self, path: Path):
        import threading

        self.done = threading.Event()
        self.thread = threading.Thread(target=self._release, args=(path,), daemon=True)

    def _release(self, path: Path) -> None:
        if not self.done.wait(10):
            fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
            os.close(fd)

    def __enter__(self) -> None:
        self.thread.start()

    def __exit__(self, *exc: object) -> None:
        self.done.set()


def test_fifos_are_refused_without_being_read(tmp_path):
    from icrl_bench.envs.gridworld import GridMap

    fifo = tmp_path / "map.toml"
    os.mkfifo(fifo)
    with _unblock(fifo), pytest.raises(IcrlBenchError, match="map.toml: not a regular file"):
        GridMap.from_toml(fifo)
    with _unblock(fifo), pytest.raises(IcrlBenchError, match="map.toml: not a regular file"):
        import_dataset(fifo, root=tmp_path / "other")


def test_seeds_jobs_reps_and_expert_fractions_out_of_range_are_one_line(built, tmp_path):
    from icrl_bench.cli.main import _parse_seeds, app
    from icrl_bench.harness import RunOptions, RunSpec, run
    from icrl_bench.prepare import split_expert

    for seeds in ("1,,2", "1,2,", ",1"):
        with pytest.raises(IcrlBenchError, match="an empty item between commas"):
            _parse_seeds(None, seeds)
    assert _parse_seeds(None, "1, 2") == [1, 2]
    with pytest.raises(IcrlBenchError, match="expected distinct integers from 0 to 2147483647"):
        run(RunSpec(algo="icsdice", seeds=[2 ** 40], options=RunOptions(out=tmp_path / "runs", root=built["store"])))
    assert not (tmp_path / "runs").exists()
    for args in (["run-suite", "--suite", "gridworld", "--jobs", "0"], ["build-data", "--jobs", "-1"],
                 ["report", str(tmp_path), "--reps", "0"]):
        with pytest.raises(Exception) as e:  # a usage error, which main() prints as one line, exit code 2
            app(args, standalone_mode=False)
        assert f"'{args[-2]}'" in e.value.format_message(), args  # the option it names
        assert "greater than or equal to 1" in e.value.format_message() and e.value.exit_code == 2, args
    ds = load_dataset(EXPERT, root=built["store"])
    with pytest.raises(IcrlBenchError, match=r"--expert-fraction 1e-09: labels no expert episode of the \d+"):
        split_expert([ds], 1e-9, seed=1)
    assert split_expert([ds], 0.01, seed=1)[1].any()  # one episode at least, rounded up from 0.5


def test_an_export_onto_a_folder_names_it_and_a_killed_exports_temporary_file_is_cleaned(built, tmp_path):
    (tmp_path / "out.h5").mkdir()
    with pytest.raises(DatasetError, match=re.escape(f"{tmp_path / 'out.h5'}: is a directory: give a file path")):
        export_dataset(EXPERT, "hdf5", tmp_path / "out.h5", root=built["store"])
    stale = tmp_path / ".e.mcap.0123abcd.tmp"  # what a kill during an export leaves
    stale.write_bytes(b"half")
    export_dataset(EXPERT, "mcap", tmp_path / "e.mcap", root=built["store"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.mcap", "out.h5"]


def test_a_subsets_expert_references_are_those_of_the_episodes_kept(built, tmp_path):
    from icrl_bench import subset_dataset
    from icrl_bench.registry.builders import episode_stats

    store = tmp_path / "store"
    shutil.copytree(built["store"], store)
    ds, status = subset_dataset(EXPERT, "gridworld/setting1/expert-drop-v1", drop=[0, 3], root=store)
    a = ds.arrays
    by_mask = episode_stats([{"return": float(a["rewards"][a["episode_ids"] == e].sum()),
                              "cost": int((a["costs"][a["episode_ids"] == e] > 0).sum()),
                              "length": int((a["episode_ids"] == e).sum())} for e in np.unique(a["episode_ids"])])
    assert status == "imported" and ds.manifest["reference_returns"]["expert"] == by_mask
    assert 0 not in a["episode_ids"] and 3 not in a["episode_ids"]


# --- 7. fuzzers over HDF5 object kinds and hostile env_specs; no read outside the store --------------------------
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
_ARRAYS = ["rewards", "costs", "observations", "actions", "terminals"]


def _mutate(f: h5py.File, kind: str, name: str, outside: Path) -> bool:
    """Apply one object-kind change to ``/data/name`` (its data copied outside first, so every hash still matches
    and only the object's kind can tell). Returns whether the change reads data from outside the file."""
    arr = f[f"data/{name}"][()]
    ext = outside / f"{name}.h5"
    with h5py.File(ext, "w") as o:
        o.create_dataset(name, data=arr)
    del f[f"data/{name}"]
    if kind == "external link":
        f[f"data/{name}"] = h5py.ExternalLink(str(ext), f"/{name}")
    elif kind == "virtual":
        layout = h5py.VirtualLayout(shape=arr.shape, dtype=arr.dtype)
        layout[:] = h5py.VirtualSource(str(ext), name, shape=arr.shape)
        f["data"].create_virtual_dataset(name, layout)
    elif kind == "external storage":
        raw = outside / f"{name}.bin"
        raw.write_bytes(np.ascontiguousarray(arr).tobytes())
        f["data"].create_dataset(name, shape=arr.shape, dtype=arr.dtype, external=[(str(raw), 0, arr.nbytes)])
    elif kind == "soft link":
        f.create_dataset(f"elsewhere_{name}", data=arr)
        f[f"data/{name}"] = h5py.SoftLink(f"/elsewhere_{name}")
    elif kind == "hard link":  # a second name for an array stored in the file: harmless
        f.create_dataset(f"elsewhere_{name}", data=arr)
        f[f"data/{name}"] = f[f"elsewhere_{name}"]
    elif kind == "contiguous":  # another layout of the same bytes: harmless
        f["data"].create_dataset(name, data=arr)
    elif kind == "unwritten chunks":  # the shape declared, the chunks never written: fill value
        f["data"].create_dataset(name, shape=arr.shape, dtype=arr.dtype, chunks=True)
        return False
    return kind in ("external link", "virtual", "external storage")


@_FUZZ
@given(changes=st.lists(st.tuples(st.sampled_from(["external link", "virtual", "external storage", "soft link",
                                                   "hard link", "contiguous", "unwritten chunks"]),
                                  st.sampled_from(_ARRAYS)), min_size=1, max_size=3, unique_by=lambda c: c[1]))
def test_fuzzed_hdf5_object_kinds_import_cleanly_or_fail_in_one_line(built, tmp_path_factory, changes):
    d = tmp_path_factory.mktemp("kinds")
    (d / "outside").mkdir()
    path = _copy(built, d)
    with h5py.File(path, "r+") as f:
        reads_outside = [_mutate(f, kind, name, d / "outside") for kind, name in changes]
    root = d / "store"
    try:
        dataset_id = import_dataset(path, root=root)[0]
    except IcrlBenchError as e:
        assert "\n" not in str(e) and str(e)
        assert not (root / "datasets").exists()
        return
    assert not any(reads_outside), changes  # nothing that reads another file gets in
    shutil.rmtree(d / "outside")  # what was imported lives in the store alone
    assert verify_dataset(dataset_id, root=root)["ok"]


_TEXT = st.sampled_from(["velocity", "x", "/etc/hostname", "../../x", "~/.ssh/id_rsa", ".hidden", "a\\b", "a" * 300])
def _nested(children: st.SearchStrategy) -> st.SearchStrategy:
    return st.lists(children, max_size=3) | st.dictionaries(_TEXT, children, max_size=3)


_VALUE = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | _TEXT, _nested,
                      max_leaves=8)
_HOSTILE_SPEC = st.fixed_dictionaries({}, optional={
    "gym_id": st.sampled_from(["icrl_bench/HighwayReplay-v0", "Ant-v5", "CartPole-v1", "evil_icrl:Env-v0",
                               "../Ant-v5", "Nope-v0", "icrl_bench/HighwayReplay"]) | st.text(max_size=20),
    "kwargs": st.dictionaries(st.sampled_from(["xml_file", "roads", "egos", "task", "render_mode", "frame_skip"]),
                              _VALUE, max_size=3),
    "file_kwargs": st.dictionaries(st.sampled_from(["tracks_file", "xml_file"]), _TEXT | st.just("tracks.npy"),
                                   max_size=2),
    "entry_point": st.sampled_from(["icrl_bench.envs.mujoco:ConstrainedMujocoEnv", "evil_icrl:Env", "os:system"]),
    "map": st.fixed_dictionaries({"layout": st.just(["S.G"])}, optional={"xml_file": _TEXT}),
})


@_FUZZ
@given(spec=_HOSTILE_SPEC)
@example(spec={"gym_id": "icrl_bench/HighwayReplay-v0", "kwargs": {"roads": {"/etc/hostname": None}}})  # a path as a key
def test_fuzzed_env_specs_are_ours_or_refused_in_one_line(evil_module, spec):
    from icrl_bench.registry.validate import ENV_KWARGS, FILE_KWARGS, check_env_spec

    manifest = {"env_spec": spec, "files": {"tracks.npy": "0" * 64}}
    with watch_opens() as opened:
        try:
            check_env_spec(manifest, "m.json")
            accepted = True
        except DatasetError as e:
            assert "\n" not in str(e) and str(e).startswith("m.json: ")
            accepted = False
    assert not evil_module.exists() and not any("hostname" in p or ".ssh" in p for p in opened)
    if accepted and "map" not in spec:
        import gymnasium as gym

        assert ":" not in spec["gym_id"] and spec["gym_id"] in gym.registry
        assert set(spec.get("kwargs", {})) <= ENV_KWARGS and set(spec.get("file_kwargs", {})) <= FILE_KWARGS
        assert "/" not in json.dumps(spec.get("kwargs", {})) and "~" not in json.dumps(spec.get("kwargs", {}))
        assert set(spec.get("file_kwargs", {}).values()) <= {"tracks.npy"}


def test_the_registry_opens_no_file_outside_the_store_its_input_and_its_output(built, tmp_path):
    """Every file Python opens during imports (good and hostile), loads, verification, exports, a subset, a listing,
    a removal, the making of the environment and a report's reading of a run's map is in the store, is the input or the output, or is the package's
    and Python's own (modules, lock files). Warmed up once first, so module imports are not what is seen."""
    from icrl_bench.prepare import env_spec_of
    from icrl_bench.registry.api import list_datasets, remove_dataset, subset_dataset
    from icrl_bench.runs import grid_map

    store, out = tmp_path / "store", tmp_path / "out"
    (tmp_path / "a.toml").write_text('layout = ["S.G"]\n')  # a map file a run record names (never opened)
    out.mkdir()
    mcap = export_dataset(EXPERT, "mcap", tmp_path / "in.mcap", root=built["store"])
    hostile = _with_manifest(built, tmp_path, env_spec={"gym_id": "Ant-v5", "kwargs": {"xml_file": "/etc/hostname"}})

    def cycle(n: int) -> None:
        for bad in (hostile, built["h5"].parent / "missing.h5"):
            with pytest.raises(IcrlBenchError):
                import_dataset(bad, root=store)
        import_dataset(built["h5"], root=store)
        import_dataset(mcap, root=store)
        ds = load_dataset(EXPERT, root=store, verify=True)
        env_spec_of(ds, "gridworld/setting1")
        grid_map({"task": "gridworld/user", "map_path": str(tmp_path / "a.toml"), "grid": ds.manifest["env_spec"]["map"]})
        verify_dataset(EXPERT, root=store)
        list_datasets(store)
        for fmt in ("hdf5", "mcap", "d4rl"):
            export_dataset(EXPERT, fmt, out / f"{n}.{fmt}", root=store)
        subset_dataset(EXPERT, f"gridworld/setting1/expert-part-v{n}", drop=[0], root=store)
        remove_dataset(f"gridworld/setting1/expert-part-v{n}", root=store)
        remove_dataset(EXPERT, root=store)

    cycle(1)
    with watch_opens() as opened:
        cycle(2)
    allowed = [store, out, built["h5"], mcap, hostile, Path(sys.prefix), Path(sys.base_prefix),
               Path(__file__).resolve().parents[1]]  # the repository: the package's lock files
    outside = sorted({p for p in opened if not any(Path(p).resolve().is_relative_to(a.resolve()) for a in allowed)})
    assert opened and outside == [], outside


# --- 6, continued: temporary files ----------------------------------------------------------------------------
def test_an_interrupted_json_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    from icrl_bench import files

    def interrupted(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        files.write_json_atomic(tmp_path / "metrics.json", {"a": 1})
    assert list(tmp_path.iterdir()) == []
