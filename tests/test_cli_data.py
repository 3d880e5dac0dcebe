"""End to end through the command line: build, list, show, verify, export, import, rm."""

import json
import os
import subprocess
import sys


def cli(*args, root, check=True):
    p = subprocess.run([sys.executable, "-m", "icrl_bench", *args, "--root", str(root)], capture_output=True, text=True,
                       env={**os.environ, "COLUMNS": "200"})  # help boxes on one line each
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
                         (("build-data", "--suite", "atari"), "is not one of")]:
        p = cli(*args, root=root, check=False)
        assert p.returncode != 0
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr


def _strict(text):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_fixed_choices_are_listed_in_help_and_others_refused_in_one_line(tmp_path):
    root = tmp_path / "store"
    assert "hdf5|mcap|d4rl|minari" in cli("data", "export", "--help", root=root).stdout
    assert "smoke|quick|reference|paper" in cli("run-suite", "--help", root=root).stdout
    for args, option in [(("run-suite", "--suite", "table9"), "--suite"), (("run", "--preset", "huge"), "--preset"),
                         (("data", "export", "x", "--format", "zip", "--out", "y"), "--format")]:
        p = cli(*args, root=root, check=False)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and option in lines[0] and "is not one of" in lines[0], p.stderr


def test_json_on_algos_and_run_is_strict_json(tmp_path):
    root = tmp_path / "store"
    p = subprocess.run([sys.executable, "-m", "icrl_bench", "algos", "--json"], capture_output=True, text=True)
    methods = {m["name"]: m for m in _strict(p.stdout)["methods"]}
    assert {"icsdice", "bc", "optidice-c"} <= set(methods) and "xi_r" in methods["icsdice"]["settable"]["continuous"]
    out = _strict(cli("run", "--out", str(tmp_path / "runs"), "--json", root=root).stdout)  # ICSDICE, grid setting 1
    assert out["algo"] == "icsdice" and out["seeds"] == [1] and 0 <= out["metrics"]["violation_rate"]["mean"] <= 1
    assert (tmp_path / "runs").exists() and out["run"].startswith(str(tmp_path / "runs"))
    report = _strict(cli("report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"), "--reps", "50", "--json",
                         root=root).stdout)
    assert report["report"].endswith("report.md") and any(f.endswith(".csv") for f in report["files"])


def test_a_log_sees_progress_lines_and_whole_ids(tmp_path):
    """Output that is not a terminal: plain progress lines as the build goes, and tables that never cut an id."""
    root = tmp_path / "store"
    p = cli("build-data", "gridworld/setting2", root=root)
    assert "gridworld/setting2/expert-v1: 100.0% built" in p.stderr, p.stderr
    listing = cli("data", "list", root=root).stdout
    for i in ("gridworld/setting2/expert-v1", "gridworld/setting2/random-walk-v1"):
        assert any(i in line for line in listing.splitlines()), listing


def test_import_says_when_the_data_is_already_there_and_hints_fit_the_id(tmp_path):
    root = tmp_path / "store"
    cli("build-data", "gridworld/setting2", root=root)
    out = tmp_path / "e.h5"
    cli("data", "export", "gridworld/setting2/expert-v1", "--format", "hdf5", "--out", str(out), root=root)
    assert "already in the store with identical data" in cli("data", "import", str(out), root=root).stdout
    mine = cli("data", "show", "mine/task/data-v1", root=root, check=False).stderr
    assert "build-data" not in mine and "data import" in mine
    from icrl_bench.registry.catalog import find

    rid = find(["mujoco/ant-ls"], preset="quick")[0].id
    assert f"(build it: icrl-bench build-data {rid})" in cli("data", "show", rid, root=root, check=False).stderr


def test_plain_progress_prints_a_line_a_while_not_every_update(capsys, monkeypatch):
    """A training loop updates its note every few steps: a log gets tenths (at most one every 2 s), a line
    every 30 s, and the final note; not one line per update."""
    from icrl_bench.cli import common

    clock = [0.0]
    monkeypatch.setattr(common.time, "monotonic", lambda: clock[0])
    prog = common.PlainProgress()
    task = prog.add_task("icsdice seed 1", total=1.0, note="")
    for i in range(1, 1001):  # 1000 updates, 0.1 s apart: 100 s in all
        clock[0] = i * 0.1
        prog.update(task, completed=i / 1000, note=f"step {i}")
    prog.update(task, completed=1.0, note="done")
    lines = capsys.readouterr().err.strip().splitlines()
    assert 8 <= len(lines) <= 16, lines
    assert lines[-1].startswith("icsdice seed 1: 100.0% done")


def test_the_commands_export_formats_are_the_registrys():
    from icrl_bench.cli.common import EXPORT_FORMATS as CLI
    from icrl_bench.registry.api import EXPORT_FORMATS

    assert CLI == EXPORT_FORMATS
