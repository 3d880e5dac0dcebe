"""What a grid-world user pays for: building, loading and verifying grid-world data (and naming tasks, as
the reports do) imports neither MuJoCo nor torch."""

import subprocess
import sys

HEAVY = ("mujoco", "torch", "stable_baselines3", "icrl_bench.envs.mujoco")

SCRIPT = f"""
import sys
from icrl_bench import build_dataset, load_dataset, verify_dataset
from icrl_bench.names import display_task

build_dataset("gridworld/setting1")
load_dataset("gridworld/setting1/expert-v1", verify=True)
verify_dataset("gridworld/setting1/random-walk-v1")
assert display_task("mujoco/ant-ls") == "Ant(LS)"
print(",".join(m for m in {HEAVY!r} if m in sys.modules))
"""


def test_grid_world_data_imports_neither_mujoco_nor_torch(root):
    p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == "", f"imported: {p.stdout.strip()}"
