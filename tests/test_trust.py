"""A store that cannot be fooled, and bad input that never becomes a traceback (issue: hostile probes)."""

import errno
import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from icrl_bench import build_dataset, export_dataset, import_dataset, load_dataset
from icrl_bench.dataset import Dataset, array_specs, digest_of
from icrl_bench.errors import DatasetError
from icrl_bench.harness import RunSpec, run
from icrl_bench.registry.hdf5 import write_hdf5
from icrl_bench.registry.store import Store

EXPERT, WALKS = "gridworld/setting1/expert-v1", "gridworld/setting1/random-walk-v1"


def cli(*args, env=None):
    p = subprocess.run([sys.executable, "-m", "icrl_bench", *args], capture_output=True, text=True, env=env)
    return p


def one_error_line(p, needle):
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode != 0 and "Traceback" not in p.stderr, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], p.stderr


def forged(ds: Dataset, **changes) -> Dataset:
    """``ds`` with arrays replaced and every hash recomputed, so only a content check can tell."""
    arrays = {**ds.arrays, **changes}
    specs = array_specs(arrays)
    manifest = {**ds.manifest, "arrays": specs, "sha256": digest_of({k: v["sha256"] for k, v in specs.items()})}
    return Dataset(arrays, manifest)


def test_a_swapped_data_file_is_refused_by_every_load(root, tmp_path):
    build_dataset("gridworld/setting1")
    store = Store(root)
    shutil.copyfile(store.data_path(WALKS), store.data_path(EXPERT))  # a real file of the wrong dataset
    for verify in (False, True):
        with pytest.raises(DatasetError, match="holds id .*random-walk.* describes .*expert.*the data file was replaced"):
            load_dataset(EXPERT, root=root, verify=verify)
    with pytest.raises(DatasetError, match="the data file was replaced"):
        run(RunSpec(algo="icsdice", out=tmp_path / "runs", root=root))
    assert not (tmp_path / "runs").exists()


def test_a_run_on_a_read_only_store_reads_what_is_there(root, tmp_path, monkeypatch):
    build_dataset("gridworld/setting1")

    def read_only(self, dataset_id, on_wait=None):
        raise OSError(errno.EROFS, "Read-only file system", str(self.root / ".locks"))

    monkeypatch.setattr(Store, "lock", read_only)
    parent = run(RunSpec(algo="offline-il", out=tmp_path / "runs", root=root))  # no lock is taken to read
    assert (parent / "seed_1" / "metrics.json").exists()
    with pytest.raises(OSError):  # a write still needs the lock: the command line turns it into one line
        build_dataset("gridworld/setting1", root=root, force=True)


@pytest.mark.parametrize("sets, needle", [
    ("steps=-5", "steps=-5: must be positive"), ("xi_r=nan", "xi_r=nan: 'icsdice' needs a finite number"),
    ("gamma=2", "gamma=2.0: must be between 0 and 1"), ("outer_iterations=0", "outer_iterations=0: must be positive"),
    ("outer_iterations=-1", "must be positive"), ("cost_l2=-1", "must not be negative")])
def test_nonsense_values_fail_before_anything_runs(tmp_path, sets, needle):
    p = cli("run", "--set", sets, "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"))
    one_error_line(p, needle)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "store" / "datasets").exists()


@pytest.mark.parametrize("args, needle", [
    (("--seed", "-1"), "seeds are integers ≥ 0"), (("--seeds", ","), "expected distinct integers"),
    (("--dataset", "gridworld/setting1", "--dataset", "gridworld/setting2"), "one run trains on one task's data"),
    (("--dataset", "gridworld/setting1", "--dataset", "mujoco/ant-ls", "--preset", "smoke"), "one task's data"),
    (("--name", "../../../x"), "a run name is one folder name")])
def test_bad_run_arguments_are_one_line(tmp_path, args, needle):
    p = cli("run", *args, "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"))
    one_error_line(p, needle)
    assert not list(tmp_path.rglob("seed_*"))


def test_operating_system_conditions_are_one_line(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    one_error_line(cli("data", "list", "--root", str(a_file)), "a file, not a store directory")
    store = tmp_path / "store"
    assert cli("build-data", "gridworld/setting1", "--root", str(store)).returncode == 0
    (tmp_path / "out").mkdir()
    one_error_line(cli("data", "export", EXPERT, "--format", "mcap", "--out", str(tmp_path / "out"), "--root",
                       str(store)), "is a directory: give a file path")
    one_error_line(cli("data", "show", "gridworld/setting1/" + "x" * 5000 + "-v1", "--root", str(store)),
                   "at most 200 characters")
    one_error_line(cli("data", "show", EXPERT + "\n", "--root", str(store)), "is not of the form")
    (store / "datasets" / EXPERT / "manifest.json").write_text("[]")
    one_error_line(cli("data", "show", EXPERT, "--root", str(store)), "not a manifest (a JSON object)")


def test_bad_map_files_are_one_line(tmp_path):
    cases = {"binary.toml": b"\x89\xff\x00\x01", "floats.toml": b'layout = ["S..", "...", "..G"]\nrandom_walk_starts = [[0.7, 1.9]]\n',
             "huge.toml": b'layout = ["S..", "...", "..G"]\nn_expert_trajectories = 100000000\n'}
    needles = {"binary.toml": "not a text file", "floats.toml": "pairs of integers", "huge.toml": "from 1 to 100000"}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        one_error_line(cli("run", "--map", str(tmp_path / name), "--root", str(tmp_path / "store")), needles[name])
    one_error_line(cli("run", "--map", str(tmp_path), "--root", str(tmp_path / "store")), "a directory, not a map")


def test_imports_that_would_escape_or_hold_impossible_values_are_refused(root, tmp_path):
    build_dataset(EXPERT)
    ds = load_dataset(EXPERT, verify=True)
    other = tmp_path / "other"
    cases = {
        "action 99 in an 8-action grid": (forged(ds, actions=np.where(np.arange(len(ds)) == 3, 99, ds["actions"])),
                                          "row 3 (99) is outside the action space"),
        "NaN reward": (forged(ds, rewards=np.where(np.arange(len(ds)) == 5, np.nan, ds["rewards"]).astype(np.float32)),
                       "'rewards' holds NaN or infinite values at row 5"),
    }
    escape = Dataset(ds.arrays, {**ds.manifest, "files": {"../../../../../etc/hostname": "0" * 64}})
    cases["a side file outside the store"] = (escape, "not a plain file name")
    for what, (bad, needle) in cases.items():
        path = tmp_path / "bad.h5"
        write_hdf5(path, Dataset(bad.arrays, {**bad.manifest, "id": "test/probe/x-v1"}))
        with pytest.raises(DatasetError, match=re.escape(needle)):
            import_dataset(path, root=other)
        assert not (other / "datasets").exists(), what
    assert import_dataset(export_dataset(EXPERT, "hdf5", tmp_path / "ok.h5"), root=other) == EXPERT  # the real one


def test_a_tampered_hdf5_metadata_block_is_one_line(root, tmp_path):
    build_dataset(EXPERT)
    path = Store(root).data_path(EXPERT)
    with h5py.File(path, "r") as f:
        offset = f["data"]["rewards"].id.get_offset()
    raw = bytearray(path.read_bytes())
    lo = max(0, (offset or 4096) - 2048)
    for i in range(lo, lo + 64):  # scribble over object headers before the first array's data
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))
    p = cli("data", "verify", EXPERT, "--root", str(root))
    assert p.returncode != 0 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
