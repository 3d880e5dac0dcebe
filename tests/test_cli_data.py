"""End to end through the command line: build, list, show, verify, export, import, subset, rm."""

import json
from pathlib import Path

import pytest
from cli_runner import invoke


def cli(*args, root, check=True):
    p = invoke(*args, "--root", root, env={"COLUMNS": "200"})  # help boxes on one line each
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
    verified = cli("data", "verify", root=root).stdout
    # a grid-world build gives the catalogue's one pinned digest
    assert "ok gridworld/setting3/expert-v1" in verified and "the catalogue's pinned data" in verified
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
    assert "smoke|quick|release|reference|paper" in cli("run-suite", "--help", root=root).stdout
    for args, option in [(("run-suite", "--suite", "table9"), "--suite"), (("run", "--preset", "huge"), "--preset"),
                         (("data", "export", "x", "--format", "zip", "--out", "y"), "--format")]:
        p = cli(*args, root=root, check=False)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and option in lines[0] and "is not one of" in lines[0], p.stderr


def test_json_on_algos_and_run_is_strict_json(tmp_path):
    root = tmp_path / "store"
    p = invoke("algos", "--json")
    methods = {m["name"]: m for m in _strict(p.stdout)["methods"]}
    assert {"icsdice", "bc", "optidice-c"} <= set(methods) and "xi_r" in methods["icsdice"]["settable"]["continuous"]
    out = _strict(cli("run", "--out", str(tmp_path / "runs"), "--json", root=root).stdout)  # ICSDICE, grid setting 1
    assert out["algo"] == "icsdice" and out["seeds"] == [1] and 0 <= out["metrics"]["violation_rate"]["mean"] <= 1
    assert (tmp_path / "runs").exists() and out["run"].startswith(str(tmp_path / "runs"))
    report = _strict(invoke("report", tmp_path / "runs", "--out", tmp_path / "rep", "--reps", "50", "--json").stdout)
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


def test_subset_leaves_out_the_named_and_the_violating_episodes_and_says_where_it_came_from(tmp_path):
    import numpy as np

    from icrl_bench.registry.api import load_dataset

    root = tmp_path / "store"
    cli("build-data", "gridworld/setting3", root=root)
    walks = load_dataset("gridworld/setting3/random-walk-v1", root)
    ep, cost = walks.arrays["episode_ids"], walks.arrays["costs"]
    violating = sorted(set(ep[cost > 0].tolist()))
    assert 0 < len(violating) < len(set(ep.tolist()))  # the case needs both kinds
    cli("data", "subset", "gridworld/setting3/random-walk-v1", "--id", "gridworld/setting3/sub-safe-walks-v1", "--drop-violating",
        "--drop-episode", "49", root=root)
    sub = load_dataset("gridworld/setting3/sub-safe-walks-v1", root)
    kept = sorted(set(ep.tolist()) - set(violating) - {49})
    assert sorted(set(sub.arrays["episode_ids"].tolist())) == kept and not (sub.arrays["costs"] > 0).any()
    rows = np.isin(ep, kept)
    assert np.array_equal(sub.arrays["observations"], walks.arrays["observations"][rows])
    assert sub.manifest["counts"]["episodes"] == len(kept) and sub.manifest["counts"]["steps"] == int(rows.sum())
    assert sub.manifest["extra"]["derived"] == {"from": "gridworld/setting3/random-walk-v1",
                                                "from_sha256": walks.manifest["sha256"],
                                                "dropped_episodes": sorted(set(violating) | {49})}
    assert "ok gridworld/setting3/sub-safe-walks-v1" in cli("data", "verify", root=root).stdout

    expert = load_dataset("gridworld/setting3/expert-v1", root)
    cli("data", "subset", "gridworld/setting3/expert-v1", "--id", "gridworld/setting3/sub-expert-v1", "--drop-episode", "3",
        root=root)
    ref = load_dataset("gridworld/setting3/sub-expert-v1", root).manifest["reference_returns"]["expert"]
    e, r = expert.arrays["episode_ids"], expert.arrays["rewards"]
    assert ref["episodes"] == 99
    assert ref["return_mean"] == pytest.approx(np.mean([r[e == i].sum() for i in np.unique(e) if i != 3]))
    assert "identical data" in cli("data", "subset", "gridworld/setting3/expert-v1", "--id", "gridworld/setting3/sub-expert-v1",
                                   "--drop-episode", "3", root=root).stdout
    for args, needle in [(("--id", "gridworld/setting3/expert-v1", "--drop-episode", "3"), "a catalogue recipe's id"),
                         (("--id", "gridworld/setting3/sub-other-v1", "--drop-episode", "300"), "no episode 300"),
                         (("--id", "gridworld/setting3/sub-expert-v1", "--drop-episode", "4"), "already exists"),
                         (("--id", "gridworld/setting3/sub-other-v1", "--drop-violating"), "drops no episode")]:
        p = cli("data", "subset", "gridworld/setting3/expert-v1", *args, root=root, check=False)
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert p.returncode != 0 and len(lines) == 1 and needle in lines[0], p.stderr
    p = cli("data", "subset", "gridworld/setting3/expert-v1", "--id", "mine/setting3/expert-v1", "--drop-episode", "3",
            root=root, check=False)
    assert p.returncode != 0 and "name it gridworld/setting3/<name>-vN" in p.stderr
    assert load_dataset("gridworld/setting3/sub-expert-v1", root).manifest["counts"]["episodes"] == 99
    from icrl_bench.registry.api import stored_recipes
    from icrl_bench.registry.catalog import find

    assert {r.id for r in find(["gridworld/setting3"], extra=stored_recipes(root))} == \
        {"gridworld/setting3/expert-v1", "gridworld/setting3/random-walk-v1"}  # a prefix never picks a subset
    # a run trains on a subset like on any dataset of its task, and records its digest
    run = _strict(cli("run", "--dataset", "gridworld/setting3/sub-expert-v1", "--dataset", "gridworld/setting3/random-walk-v1",
                      "--out", str(tmp_path / "runs"), "--json", root=root).stdout)
    config = json.loads((Path(run["run"]) / "seed_1" / "config.json").read_text())
    assert {d["id"]: d["sha256"] for d in config["datasets"]}["gridworld/setting3/sub-expert-v1"] == \
        load_dataset("gridworld/setting3/sub-expert-v1", root).manifest["sha256"]
