"""What a grid-world user and a run pay for: building, loading and verifying grid-world data (and naming
tasks, as the reports do) imports neither MuJoCo nor torch; a run does not re-hash the store's arrays."""

import subprocess
import sys

import h5py
import pytest

from icrl_bench import build_dataset
from icrl_bench.errors import DatasetError
from icrl_bench.registry import api
from icrl_bench.registry.store import Store

EXPERT = "gridworld/setting1/expert-v1"
HEAVY = ("mujoco", "torch", "stable_baselines3", "icrl_bench.envs.mujoco")

SCRIPT = f"""
import sys
from icrl_bench import build_dataset, load_dataset, verify_dataset
from icrl_bench.names import display_task

build_dataset("gridworld/setting1/expert-v1")
load_dataset("gridworld/setting1/expert-v1", verify=True)
verify_dataset("gridworld/setting1/expert-v1")
assert display_task("mujoco/ant-ls") == "Ant(LS)"
print(",".join(m for m in {HEAVY!r} if m in sys.modules))
"""


def test_grid_world_data_imports_neither_mujoco_nor_torch(root):
    p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "", f"imported: {p.stdout.strip()}"


def test_a_run_trusts_the_hashes_the_store_took_and_a_changed_byte_still_fails_it(root, monkeypatch):
    build_dataset(EXPERT)
    recipes = api.select_recipes([EXPERT])
    monkeypatch.setattr(api, "array_sha256", lambda a: pytest.fail("a run re-hashed an array"))
    assert [len(d) for d in api.build_and_load(recipes)] == [len(api.load_dataset(r.id)) for r in recipes]
    path = Store(root).data_path(EXPERT)
    with h5py.File(path, "r") as f:
        offset = f["data"]["rewards"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError):  # the chunk's Fletcher-32 checksum
        api.build_and_load(recipes)
