"""Data that readers we did not write can open: HDF5 1.10 tools, D4RL/DSRL-style loaders, Minari, MCAP timelines."""

import json
import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from icrl_bench.registry import hdf5 as h5mod
from icrl_bench.registry.api import (build_dataset, export_dataset, import_dataset, load_dataset, upgrade_dataset,
                                     verify_dataset)
from icrl_bench.registry.d4rl import D4RL_KEYS, SafeOfflineData
from icrl_bench.registry.hdf5 import file_format, text_attr
from icrl_bench.registry.store import Store

EXPERT = "gridworld/setting1/expert-v1"
WALKS = "gridworld/setting1/random-walk-v1"


def cli(*args):
    return subprocess.run([sys.executable, "-m", "icrl_bench", *args], capture_output=True, text=True)


def _h5dump_values(path, name):
    """The values h5dump prints for one dataset, flattened (booleans, an HDF5 enum, print as FALSE/TRUE)."""
    p = subprocess.run(["h5dump", "-d", name, str(path)], capture_output=True, text=True)
    assert p.returncode == 0 and "error" not in p.stderr.lower(), p.stderr
    body = p.stdout.split("DATA {", 1)[1].split("}", 1)[0]  # the array's block (its attributes follow)
    body = re.sub(r"\(\d+(,\d+)*\):", " ", body).replace("FALSE", "0").replace("TRUE", "1")
    return [float(v) for v in re.split(r"[\s,]+", body) if v]


@pytest.mark.skipif(shutil.which("h5dump") is None, reason="h5dump (Debian hdf5-tools) not installed")
def test_hdf5_1_10_tools_read_every_array_of_a_store_file(root):
    build_dataset("gridworld/setting1")
    path = Store(root).data_path(EXPERT)
    ds = load_dataset(EXPERT)
    version = subprocess.run(["h5dump", "--version"], capture_output=True, text=True).stdout
    for name in ("sources", "terminals", "episode_ids", "rewards", "observations"):  # gzip, bool, int and raw floats
        values = _h5dump_values(path, f"/data/{name}")
        assert values == ds.arrays[name].astype(float).reshape(-1).tolist(), (name, version)


def test_store_files_use_old_formats_and_builtin_filters_only(root):
    """The superblock and every filter are ones HDF5 1.10 knows (h5py's lzf is not in the C library)."""
    build_dataset("gridworld/setting1")
    fmt = file_format(Store(root).data_path(EXPERT))
    assert fmt["portable"] and fmt["superblock_version"] <= 2, fmt
    assert set(fmt["filters"]) <= {"gzip", "shuffle", "fletcher32"} and "gzip" in fmt["filters"], fmt
    with h5py.File(Store(root).data_path(EXPERT)) as f:
        assert f["data/sources"].compression == "gzip" and f["data/rewards"].compression is None
        assert "cell index" in text_attr(f["data/observations"], "description")
        assert text_attr(f["data/costs"], "unit") == "indicator"
        assert all(text_attr(f["data"][k], "description") for k in f["data"])
        assert all(f["data"][k].attrs.get_id("description").dtype.kind == "S" for k in f["data"])  # fixed length


def test_a_file_of_the_latest_object_formats_is_not_called_portable(tmp_path, monkeypatch):
    """h5py 3.16 (HDF5 2.0) with libver="latest" writes layout messages HDF5 1.14 and 1.10 refuse, gzip or not."""
    monkeypatch.setattr(h5mod, "LIBVER", "latest")
    build_dataset("gridworld/setting1", root=tmp_path / "s")
    fmt = file_format(Store(tmp_path / "s").data_path(EXPERT))
    assert fmt["superblock_version"] == 3 and not fmt["portable"] and "lzf" not in fmt["filters"]


def test_an_old_store_file_is_named_by_verify_and_upgraded_in_place_keeping_ids_and_hashes(root, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(h5mod, "LIBVER", "latest")
        m.setattr(h5mod, "COMPRESSION", "lzf")  # the format this project wrote before
        build_dataset("gridworld/setting1")
    path = Store(root).data_path(EXPERT)
    before = verify_dataset(EXPERT)
    assert not before["file_format"]["portable"] and "lzf" in before["file_format"]["filters"]
    p = cli("data", "verify", EXPERT, "--root", str(root))
    assert p.returncode == 0 and f"icrl-bench data upgrade {EXPERT}" in p.stdout, p.stdout
    p = cli("data", "upgrade", "--root", str(root))
    assert p.returncode == 0 and f"upgraded {EXPERT}" in p.stdout, p.stdout + p.stderr
    after = verify_dataset(EXPERT)
    assert after["file_format"]["portable"] and after["sha256"] == before["sha256"]
    assert Store(root).manifest(EXPERT)["arrays"] == load_dataset(EXPERT).manifest["arrays"]
    assert not upgrade_dataset(EXPERT)  # nothing left to do
    assert "already in the portable format" in cli("data", "upgrade", EXPERT, "--root", str(root)).stdout
    assert file_format(path)["portable"]


def test_d4rl_export_is_flat_and_passes_the_dsrl_loaders_checks(root, tmp_path):
    build_dataset("gridworld/setting1")
    out = export_dataset(WALKS, "d4rl", tmp_path / "walks.hdf5")
    ds = load_dataset(WALKS)
    data = {}
    with h5py.File(out) as f:  # DSRL's get_dataset: every root key read as an array, then these asserted
        for k in f:
            data[k] = f[k][()]
        manifest = json.loads(f.attrs["icrl_bench_manifest"])
        assert text_attr(f, "icrl_bench_sha256") == ds.manifest["sha256"] == manifest["sha256"]
    for k in D4RL_KEYS:
        assert k in data, k
    n = len(data["observations"])
    assert all(data[k].shape[0] == n for k in data) and data["rewards"].shape == (n,) and data["costs"].shape == (n,)
    for k in ds.arrays:
        assert np.array_equal(data[k], ds.arrays[k]) and data[k].dtype == ds.arrays[k].dtype, k


def test_the_dsrl_style_adapter_normalises_with_the_manifests_reference_returns(root):
    build_dataset("gridworld/setting1")
    data = SafeOfflineData(EXPERT)
    ref = Store(root).manifest(EXPERT)["reference_returns"]
    low, high = ref["random"]["return_mean"], ref["expert"]["return_mean"]
    assert (low, high) == data.reference_returns and low < high
    r, c = data.get_normalized_score(np.array([low, high, (low + high) / 2]), np.array([0.0, 3.0, 1.0]))
    assert np.allclose(r, [0.0, 1.0, 0.5]) and np.allclose(c, [0.0, 3.0, 1.0])  # budget 0: cost steps themselves
    data.set_target_cost(2.0)
    assert data.get_normalized_score(high, 3.0)[1] == pytest.approx(1.5)
    batch = data.get_dataset()
    assert set(D4RL_KEYS) <= set(batch) and len(batch["observations"]) == 1000
    env = data.make_env()
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    with pytest.raises(Exception, match="a number >= 0"):
        data.set_target_cost(-1.0)


def test_mcap_messages_lie_on_the_environments_time_axis_and_keep_the_row(root, tmp_path):
    build_dataset("gridworld/setting1")
    out = export_dataset(EXPERT, "mcap", tmp_path / "e.mcap")
    manifest = Store(root).manifest(EXPERT)
    with open(out, "rb") as f:
        msgs = [(m.log_time, m.sequence, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages()]
    times = np.array([t for t, _, _ in msgs])
    import datetime

    start = datetime.datetime.fromisoformat(manifest["created_at"].replace("Z", "+00:00")).timestamp()
    assert times[0] == int(start) * 10**9  # the build's own clock: a timeline shows the day it was built
    assert (np.diff(times) == 10**9).all()  # grid worlds: one step a second
    assert [m["row"] for _, _, m in msgs] == list(range(len(msgs))) == [s for _, s, _ in msgs]


def test_mcap_import_orders_messages_by_their_row_field(root, tmp_path):
    """A writer that reorders messages (another tool's time axis) still gives the same dataset."""
    from mcap.writer import Writer

    build_dataset("gridworld/setting1")
    src = export_dataset(EXPERT, "mcap", tmp_path / "e.mcap")
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = list(reader.iter_metadata())
        msgs = [(s, c, m) for s, c, m in reader.iter_messages()]
    shuffled = tmp_path / "shuffled.mcap"
    with open(shuffled, "wb") as f:
        w = Writer(f)
        w.start()
        (schema,) = summary.schemas.values()
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        cid = w.register_channel(msgs[0][1].topic, "json", sid)
        for m in meta:
            w.add_metadata(m.name, m.metadata)
        for k, (_, _, m) in enumerate(reversed(msgs)):  # last row first, at the earliest time
            w.add_message(cid, log_time=k, publish_time=k, data=m.data)
        w.finish()
    assert import_dataset(shuffled, root=tmp_path / "other") == (EXPERT, "imported")
    a, b = load_dataset(EXPERT), load_dataset(EXPERT, root=tmp_path / "other")
    assert all(np.array_equal(a[k], b[k]) for k in a.arrays)


def test_minari_opens_the_export_with_t_plus_one_observations_and_costs_in_infos(root, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    build_dataset("gridworld/setting1")
    out = export_dataset(WALKS, "minari", tmp_path / "minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    ds = load_dataset(WALKS)
    name = "icrl-bench/" + WALKS
    assert name in minari.list_local_datasets()
    m = minari.load_dataset(name)
    assert m.total_steps == len(ds) and m.total_episodes == len(np.unique(ds["episode_ids"]))
    rows = 0
    for ep in m.iterate_episodes():
        t = len(ep.actions)
        assert ep.observations.shape == (t + 1,) and len(ep.infos["cost"]) == t + 1
        sl = slice(rows, rows + t)
        assert np.array_equal(ep.observations[:-1], ds["observations"][sl])
        assert np.array_equal(ep.observations[1:], ds["next_observations"][sl])
        assert np.array_equal(ep.infos["cost"][1:], ds["costs"][sl]) and np.array_equal(ep.actions, ds["actions"][sl])
        assert np.array_equal(ep.terminations, ds["terminals"][sl]) and np.array_equal(ep.truncations, ds["timeouts"][sl])
        assert np.array_equal(ep.infos["timestep"][:-1], ds["timesteps"][sl])
        rows += t
    assert rows == len(ds)
    sidecar = json.loads((out / "icrl_bench_manifest.json").read_text())
    assert sidecar["sha256"] == ds.manifest["sha256"] and sidecar["arrays"] == ds.manifest["arrays"]
    again = cli("data", "export", WALKS, "--format", "minari", "--out", str(tmp_path / "minari"), "--root", str(root))
    assert again.returncode == 1 and "exists" in again.stderr and len(again.stderr.strip().splitlines()) == 1


@given(bits=st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=64))
@settings(max_examples=200, deadline=None)
def test_mcap_float_text_reads_back_to_the_same_bits(bits):
    """Any finite float32 (subnormals, extremes) survives the MCAP text through a float64 parse."""
    import orjson

    from icrl_bench.registry.mcap_format import _row_texts

    x = np.array(bits, dtype=np.uint32).view(np.float32)
    x = x[np.isfinite(x)]
    for arr in (x, x.reshape(-1, 1)):
        back = [orjson.loads(t) for t in _row_texts(arr)]
        got = np.array(back, dtype=np.float64).astype(np.float32).reshape(arr.shape)
        assert np.array_equal(got.view(np.uint32), arr.view(np.uint32))
