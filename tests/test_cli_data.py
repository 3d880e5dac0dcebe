"""End to end through the command line: build, list, show, verify, export, import, rm."""

import json
import subprocess
import sys


def cli(*args, root, check=True):
    p = subprocess.run([sys.executable, "-m", "icrl_bench", *args, "--root", str(root)], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"icrl-bench {' '.join(args)} failed ({p.returncode}): {p.stderr}")
    return p


def test_data_commands_end_to_end(tmp_path):
    root = tmp_path / "store"
    cli("build-data", "gridworld/setting3", root=root)
    listing = json.loads(cli("data", "list", "--json", root=root).stdout)
    assert [d["id"] for d in listing["datasets"]] == ["gridworld/setting3/expert-v1", "gridworld/setting3/random-walk-v1"]
    assert set(listing["datasets"][0]) >= {"id", "version", "steps", "episodes", "sha256", "preset", "description", "path", "built"}
    manifest = json.loads(cli("data", "show", "gridworld/setting3/expert-v1", "--json", root=root).stdout)
    assert manifest["sha256"] == listing["datasets"][0]["sha256"]
    assert "ok" in cli("data", "verify", root=root).stdout
    out = tmp_path / "e.mcap"
    cli("data", "export", "gridworld/setting3/expert-v1", "--format", "mcap", "--out", str(out), root=root)
    cli("data", "rm", "gridworld/setting3/expert-v1", root=root)
    assert len(json.loads(cli("data", "list", "--json", root=root).stdout)["datasets"]) == 1
    cli("data", "import", str(out), root=root)
    again = json.loads(cli("data", "show", "gridworld/setting3/expert-v1", "--json", root=root).stdout)
    assert again["sha256"] == manifest["sha256"]
    # a second build finds everything present
    assert "0 built" in cli("build-data", "gridworld/setting3", root=root).stdout


def test_errors_are_one_line_with_a_non_zero_exit(tmp_path):
    root = tmp_path / "store"
    for args, needle in [(("data", "show", "gridworld/setting9/expert-v1"), "not in the store"),
                         (("data", "show", "Bad Id"), "not of the form"),
                         (("build-data", "gridworld/nowhere"), "no recipe matches"),
                         (("data", "import", str(tmp_path / "missing.mcap")), "file not found"),
                         (("build-data", "--suite", "atari"), "unknown suite")]:
        p = cli(*args, root=root, check=False)
        assert p.returncode != 0
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr
