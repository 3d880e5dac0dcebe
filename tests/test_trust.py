"""A store that cannot be fooled, and bad input that never becomes a traceback (issue: hostile probes)."""

import errno
import json
import re
import shutil
from dataclasses import replace

import h5py
import numpy as np
import pytest
from cli_runner import invoke

from icrl_bench import build_dataset, export_dataset, import_dataset, load_dataset, verify_dataset
from icrl_bench.dataset import Dataset, array_specs, digest_of
from icrl_bench.errors import DatasetError
from icrl_bench.harness import RunOptions, RunSpec, run
from icrl_bench.machine import bf16_instructions
from icrl_bench.registry.api import build_recipe
from icrl_bench.registry.builders import builder, get_builder
from icrl_bench.registry.catalog import find
from icrl_bench.registry.hdf5 import write_hdf5
from icrl_bench.registry.store import Store

EXPERT, WALKS = "gridworld/setting1/expert-v1", "gridworld/setting1/random-walk-v1"


def cli(*args, env=None):
    return invoke(*args, env=env)


def one_error_line(p, needle, progress_allowed=False):
    """A non-zero exit, no trace, and one error line holding ``needle`` (besides progress bars, if allowed)."""
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and (not progress_allowed or "error" in ln.lower())]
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
        run(RunSpec(algo="icsdice", options=RunOptions(out=tmp_path / "runs", root=root)))
    assert not (tmp_path / "runs").exists()


def test_a_run_on_a_read_only_store_reads_what_is_there(root, tmp_path, monkeypatch):
    build_dataset("gridworld/setting1")

    def read_only(self, dataset_id, on_wait=None):
        raise OSError(errno.EROFS, "Read-only file system", str(self.root / ".locks"))

    monkeypatch.setattr(Store, "lock", read_only)
    parent = run(RunSpec(algo="offline-il", options=RunOptions(out=tmp_path / "runs", root=root)))  # no lock is taken to read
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
    (("--name", "../../../x"), "a run name is one folder name"),
    (("--eval-episodes", "0"), "'--eval-episodes': Input should be greater than or equal to 1")])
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
    needles = {"binary.toml": "not a text file", "floats.toml": "a list of [row, col] pairs of integers",  # markup kept
               "huge.toml": "from 1 to 100000"}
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
    assert import_dataset(export_dataset(EXPERT, "hdf5", tmp_path / "ok.h5"), root=other)[0] == EXPERT  # the real one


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


@builder("test.with-file")
def _builder_with_a_side_file(config, seed, ctx):
    """The grid expert data, plus a file saved next to it (as the MuJoCo builders save their policies)."""
    out = get_builder("gridworld.expert")(config["base"], seed, ctx)
    ctx.checkpoint_dir.mkdir(parents=True, exist_ok=True)
    (ctx.checkpoint_dir / "policy.bin").write_bytes(bytes(range(256)) * 3)
    out.files = {"policy.bin": ctx.checkpoint_dir / "policy.bin"}
    return out


def test_exports_carry_the_side_files_so_verify_passes_after_any_round_trip(root, tmp_path):
    base = find([EXPERT])[0]
    recipe = replace(base, id="test/files/x-v1", builder="test.with-file", config={"base": base.config})
    build_recipe(recipe, root=root)
    for fmt in ("hdf5", "mcap"):
        other = tmp_path / f"other-{fmt}"
        exported = export_dataset(recipe.id, fmt, tmp_path / f"x.{fmt}", root=root)
        assert import_dataset(exported, root=other) == (recipe.id, "imported")
        result = verify_dataset(recipe.id, root=other)
        assert result["ok"] and result["files_not_exported"] == []
        assert (Store(other).path(recipe.id) / "policy.bin").read_bytes() == bytes(range(256)) * 3
    # a file exported without its side files (an older export) imports, and says what it lacks
    bare = tmp_path / "bare.h5"
    shutil.copyfile(Store(root).data_path(recipe.id), bare)
    third = tmp_path / "third"
    import_dataset(bare, root=third)
    assert verify_dataset(recipe.id, root=third)["files_not_exported"] == ["policy.bin"]
    # a carried file that does not match its digest is refused
    with h5py.File(exported := export_dataset(recipe.id, "hdf5", tmp_path / "bad.h5", root=root), "r+") as f:
        data = f["files"]["policy.bin"][()]
        data[0] ^= 1
        del f["files"]["policy.bin"]
        f["files"].create_dataset("policy.bin", data=data)
    with pytest.raises(DatasetError, match="'policy.bin' does not match its SHA-256"):
        import_dataset(exported, root=tmp_path / "fourth")


def test_verify_json_reports_every_dataset_and_goes_on_past_a_bad_one(root):
    build_dataset("gridworld/setting1")
    with h5py.File(Store(root).data_path(EXPERT), "r+") as f:  # change one reward, keep the file valid HDF5
        r = f["data"]["rewards"][()]
        r[0] += 1
        f["data"]["rewards"][...] = r
    p = cli("data", "verify", "--json", "--root", str(root))
    out = json.loads(p.stdout)["verified"]
    assert p.returncode == 1 and [(r["id"], r["ok"]) for r in out] == [(EXPERT, False), (WALKS, True)]
    assert "'rewards' does not match its SHA-256" in out[0]["error"]


def test_a_deleted_manifest_is_the_same_one_line_everywhere_and_rm_repairs_it(root):
    build_dataset("gridworld/setting1")
    (Store(root).path(EXPERT) / "manifest.json").unlink()
    for args in (("data", "show", EXPERT), ("build-data", "gridworld/setting1"), ("run",)):
        one_error_line(cli(*args, "--root", str(root)), "a damaged store entry (no manifest.json)", progress_allowed=True)
    assert cli("data", "rm", EXPERT, "--root", str(root)).returncode == 0
    assert cli("build-data", "gridworld/setting1", "--root", str(root)).returncode == 0


def test_a_full_dataset_id_names_its_preset_itself():
    (r,) = find(["mujoco/ant-ls/sac-smoke-v2"], preset="quick")  # the run command's default preset is quick
    assert r.id == "mujoco/ant-ls/sac-smoke-v2"
    assert {x.preset for x in find(["mujoco/ant-ls"], preset="smoke")} == {"smoke"}


# --- fuzzing: every mutated input is a clean import or a one-line error, and the store stays as it was

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from icrl_bench.errors import IcrlBenchError  # noqa: E402
from icrl_bench.envs.gridworld import GridMap  # noqa: E402

_FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One real dataset exported as HDF5 and as MCAP (built once for the fuzz tests)."""
    d = tmp_path_factory.mktemp("fuzz")
    build_dataset(EXPERT, root=d / "store")
    return {fmt: export_dataset(EXPERT, fmt, d / f"e.{fmt}", root=d / "store") for fmt in ("hdf5", "mcap")}


def _store_listing(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if ".locks" not in p.parts) if root.exists() else []


def _import_or_one_line(path, root):
    """The id imported, or None after a one-line error that left the store as it was."""
    before = _store_listing(root)
    try:
        return import_dataset(path, root=root)[0]
    except IcrlBenchError as e:
        assert "\n" not in str(e) and str(e), repr(e)
        assert _store_listing(root) == before  # a refused import leaves the store as it was
        return None


@_FUZZ
@given(fmt=st.sampled_from(["hdf5", "mcap"]), data=st.data())
def test_fuzzed_dataset_files_import_cleanly_or_fail_in_one_line(exported, tmp_path_factory, fmt, data):
    raw = bytearray(exported[fmt].read_bytes())
    kind = data.draw(st.sampled_from(["flip", "truncate", "zero-run"]))
    at = data.draw(st.integers(0, len(raw) - 1))
    if kind == "flip":
        raw[at] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        raw = raw[:at]
    else:
        n = data.draw(st.integers(1, 512))
        raw[at:at + n] = bytes(len(raw[at:at + n]))
    d = tmp_path_factory.mktemp("case")
    path = d / f"x.{fmt}"
    path.write_bytes(bytes(raw))
    got = _import_or_one_line(path, d / "store")
    if got is not None:  # whatever got in (a flipped id is another, self-consistent dataset) verifies
        assert verify_dataset(got, root=d / "store")["ok"]


_JSONISH = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
                        lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
                        max_leaves=6)


@_FUZZ
@given(field=st.sampled_from(["id", "arrays", "sha256", "files", "format_version", "action_space", "counts"]),
       value=_JSONISH)
def test_fuzzed_manifests_import_cleanly_or_fail_in_one_line(exported, tmp_path_factory, field, value):
    d = tmp_path_factory.mktemp("case")
    path = d / "x.h5"
    path.write_bytes(exported["hdf5"].read_bytes())
    with h5py.File(path, "r+") as f:
        m = json.loads(f.attrs["manifest"])
        m[field] = value
        f.attrs["manifest"] = json.dumps(m)
    _import_or_one_line(path, d / "store")


@_FUZZ
@given(layout=st.lists(st.text(alphabet="SGT#.x ", max_size=17), max_size=17) | _JSONISH,
       extra=st.dictionaries(st.sampled_from(["random_walk_starts", "n_random_walks", "n_expert_trajectories",
                                              "max_steps", "name", "bogus"]), _JSONISH, max_size=3))
def test_fuzzed_maps_build_or_fail_in_one_line(layout, extra):
    try:
        GridMap.from_dict({"layout": layout, **extra}, source="fuzz.toml")
    except IcrlBenchError as e:
        assert "\n" not in str(e) and "fuzz.toml" in str(e)


def _strict(text):
    def refuse(token):
        raise ValueError(f"non-strict JSON token {token}")
    return json.loads(text, parse_constant=refuse)


@pytest.mark.slow  # builds MuJoCo smoke data
def test_manifests_and_json_outputs_are_strict_json(root):
    """MuJoCo observation spaces are unbounded: their infinite bounds must not become `Infinity`."""
    build_dataset("mujoco/hopper-blocked/expert-smoke-v2", root=root)
    d = Store(root).path("mujoco/hopper-blocked/expert-smoke-v2")
    manifest = _strict((d / "manifest.json").read_text())
    assert manifest["observation_space"]["high"][0] == "inf"
    with h5py.File(d / "data.h5") as f:
        assert _strict(f.attrs["manifest"]) == manifest
    for args in (("data", "show", "mujoco/hopper-blocked/expert-smoke-v2", "--json"), ("data", "list", "--json"),
                 ("data", "verify", "--json")):
        p = cli(*args, "--root", str(root))
        assert p.returncode == 0 and _strict(p.stdout), p.stderr
    assert verify_dataset("mujoco/hopper-blocked/expert-smoke-v2", root=root)["ok"]


def test_catalogue_ids_are_pinned_and_a_forged_dataset_is_refused(root, tmp_path):
    from icrl_bench.registry.catalog import PINNED, lock_entries

    small = [i for i in lock_entries() if i.startswith("gridworld/") or "-smoke-" in i]
    assert all(isinstance(PINNED.get(i), str) and len(PINNED[i]) == 64 for i in small)  # one digest per id
    build_dataset("gridworld/setting1")  # the catalogue's own builds match their pins
    ds = load_dataset(EXPERT, verify=True)
    assert PINNED[EXPERT] == ds.manifest["sha256"]
    # an MCAP with the real id and recipe fingerprint, one reward changed and every hash recomputed
    fake = forged(ds, rewards=np.where(np.arange(len(ds)) == 0, 5.0, ds["rewards"]).astype(np.float32))
    from icrl_bench.registry.mcap_format import write_mcap

    write_mcap(tmp_path / "fake.mcap", fake)
    with pytest.raises(DatasetError, match="is not the catalogue's gridworld/setting1/expert-v1"):
        import_dataset(tmp_path / "fake.mcap", root=tmp_path / "other")
    # the same forgery written into a store is not counted as built
    Store(root).remove(EXPERT)
    scratch = Store(root).scratch(EXPERT)
    Store(root).commit(fake, scratch)
    one_error_line(cli("build-data", "gridworld/setting1", "--root", str(root)), "is not the catalogue's",
                   progress_allowed=True)
    # an honest import records where it came from, and data list shows it
    exported = export_dataset(WALKS, "mcap", tmp_path / "w.mcap", root=root)
    import_dataset(exported, root=tmp_path / "other")
    rows = json.loads(cli("data", "list", "--json", "--root", str(tmp_path / "other")).stdout)["datasets"]
    assert rows[0]["origin"] == "imported" and rows[0]["imported"]["file"] == "w.mcap"
    assert len(rows[0]["imported"]["file_sha256"]) == 64


def test_a_build_that_does_not_reproduce_its_pin_is_refused_and_points_to_pull(root, tmp_path, monkeypatch):
    from icrl_bench.registry import catalog

    build_dataset("gridworld/setting1", root=root)
    exported = export_dataset(WALKS, "hdf5", tmp_path / "w.h5", root=root)
    monkeypatch.setitem(catalog.PINNED, EXPERT, "0" * 64)  # as if this machine computed other floats
    with pytest.raises(DatasetError, match=r"not the catalogue's gridworld/setting1/expert-v1 \(pinned 000000000000\); "
                                           r"nothing registered.*icrl-bench data pull gridworld/setting1/expert-v1"):
        build_dataset(EXPERT, root=tmp_path / "other")
    assert not Store(tmp_path / "other").exists(EXPERT)
    assert verify_dataset(EXPERT, root=root)["pinned"] is False  # a store built before: verified, said not pinned
    assert verify_dataset(WALKS, root=root)["pinned"] is True
    monkeypatch.setitem(catalog.PINNED, WALKS, "1" * 64)
    with pytest.raises(DatasetError, match=r"pinned 111111111111\); import it under an id of your own"):
        import_dataset(exported, root=tmp_path / "fourth")


@pytest.mark.parametrize("cpuinfo, bf16", [
    ("vendor_id\t: GenuineIntel\nflags\t\t: fpu sse avx avx2 fma avx512f avx512bw amx_bf16 amx_tile\n", True),
    ("vendor_id\t: GenuineIntel\nflags\t\t: fpu sse avx avx2 fma avx512f avx512bw\n", False),
    ("vendor_id\t: AuthenticAMD\nflags\t\t: fpu sse avx avx2 fma f16c\n", False),
    ("processor\t: 0\nFeatures\t: fp asimd evtstrm bf16\n", True),
    ("", False),
])
def test_bf16_instructions_are_read_from_the_cpu_flags(cpuinfo, bf16):
    assert bf16_instructions(cpuinfo) is bf16


def _build_setting(root):
    build_dataset("gridworld/setting1", root=root)


@pytest.mark.parametrize("delay", [0.0, 0.3, 0.8, 1.5])
def test_a_build_killed_at_any_point_leaves_a_store_that_rebuilds_the_pinned_data(tmp_path, delay):
    import multiprocessing as mp
    import os
    import signal
    import time

    from icrl_bench.registry.catalog import PINNED

    root = tmp_path / "store"
    child = mp.get_context("fork").Process(target=_build_setting, args=(root,))
    child.start()
    time.sleep(delay)
    os.kill(child.pid, signal.SIGKILL)
    child.join()
    store = Store(root)
    for i in store.ids():  # whatever got in before the kill is complete and verified
        assert verify_dataset(i, root=root)["ok"]
    build_dataset("gridworld/setting1", root=root)  # the next build clears what the kill left and finishes
    for i in (EXPERT, WALKS):
        assert store.manifest(i)["sha256"] == PINNED[i]
    assert not list((root / ".tmp").glob("*"))


def test_a_full_disk_fails_in_one_line_and_leaves_the_store_as_it_was(root, monkeypatch):
    import icrl_bench.registry.store as store_module
    from icrl_bench.cli.main import describe_os_error

    def full(path, dataset):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(store_module, "write_hdf5", full)
    with pytest.raises(OSError) as e:
        build_dataset(EXPERT, root=root)
    assert not Store(root).exists(EXPERT) and not list((root / ".tmp").glob("*"))
    assert describe_os_error(e.value).endswith("no space left on the device: free some, or use a store on another "
                                               "disk (--root)")


def test_mcap_rows_of_the_wrong_type_or_length_are_one_line(root, tmp_path):
    from mcap.writer import Writer

    from icrl_bench.registry.mcap_format import METADATA_NAME, SCHEMA_NAME, TOPIC

    build_dataset(EXPERT)
    ds = load_dataset(EXPERT)
    for what, bad in (("a string reward", {"rewards": "high"}), ("a ragged observation", {"observations": [1, 2]})):
        path = tmp_path / "bad.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema(SCHEMA_NAME, "jsonschema", b"{}")
            cid = w.register_channel(TOPIC, "json", sid)
            w.add_metadata(METADATA_NAME, {"json": json.dumps({**ds.manifest, "id": "test/probe/x-v1"})})
            for i in range(len(ds)):
                row = {k: ds.arrays[k][i].item() for k in ds.arrays}
                w.add_message(cid, log_time=i, publish_time=i, data=json.dumps(row | (bad if i == 7 else {})).encode())
            w.finish()
        with pytest.raises(DatasetError, match="of the messages does not make a"):
            import_dataset(path, root=tmp_path / "other")
        assert not (tmp_path / "other" / "datasets").exists(), what


def test_the_command_prints_its_version_and_offers_completion():
    from icrl_bench import __version__

    p = cli("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"icrl-bench {__version__}"
    assert "--install-completion" in cli("--help").stdout


def test_pinning_adds_new_ids_and_refuses_a_build_that_differs_from_its_pin():
    from icrl_bench.registry.pin import merge_pins

    pinned = {"mujoco/t/expert-smoke-v2": "a", "gridworld/s/expert-v1": "c"}
    new = {"mujoco/t/expert-smoke-v2": "a", "gridworld/s/expert-v1": "c", "mujoco/t/sac-quick-v2": "z"}
    assert merge_pins(pinned, new) == {"gridworld/s/expert-v1": "c", "mujoco/t/expert-smoke-v2": "a",
                                       "mujoco/t/sac-quick-v2": "z"}
    with pytest.raises(ValueError, match="does not reproduce the catalogue's data"):
        merge_pins(pinned, {"mujoco/t/expert-smoke-v2": "w"})


def test_a_long_build_on_a_machine_whose_kernels_differ_is_refused_before_it_trains(tmp_path, monkeypatch):
    """The kernel probe gates a portable build: a quick or paper build of a pinned id stops before any
    training when one probed operation differs from the recorded machine's; a smoke build goes on and its
    manifest says where the probe differed."""
    from icrl_bench.registry import api, kernels
    from icrl_bench.registry.catalog import find
    from icrl_bench.registry.mujoco_recipes import dataset_id

    recorded, here = kernels.recorded_probe(), kernels.probe()  # this process's kernels, not the portable mode's
    assert set(recorded) == set(here) and len(here) >= 8
    monkeypatch.setattr(kernels, "recorded_probe", lambda: {**here, "torch fused Adam steps": "0" * 16})
    trained = []
    monkeypatch.setattr(api, "_run_builder", lambda *a: trained.append(a) or pytest.fail("it trained"))
    (quick,) = find([dataset_id("hopper-blocked", "expert", "quick")])
    with pytest.raises(DatasetError, match=r"computes 'torch fused Adam steps' differently .* nothing was trained\. "
                                           r"Pull the catalogue's data instead: icrl-bench data pull "
                                           + re.escape(quick.id)):
        api._build_portable(quick, str(tmp_path), 1, True, lambda f, t: None)
    assert not trained
    assert kernels.check_probe("mujoco/hopper-blocked/expert-smoke-v2", strict=False) == "torch fused Adam steps"
    assert kernels.probe_difference(here, here) is None
