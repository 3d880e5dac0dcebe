"""A results release: records collected without weights, a report rebuilt from them alone (the same files
each time), its headline table, and the leaderboard reading it beside a user's runs."""

import json

import numpy as np
import pytest
from cli_runner import invoke
from run_fixtures import make_run

from icrl_bench import results
from icrl_bench.errors import IcrlBenchError
from icrl_bench.rundir import LEARNED_COST


@pytest.fixture
def runs(tmp_path):
    out, rng = tmp_path / "runs", np.random.default_rng(0)
    truth = rng.random(200) < 0.3
    curve = [(1000, 100.0, 0.5), (2000, 800.0, 0.1)]
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_step_rate": [0.0, 0.01, 0.0], "violation_rate": [0.0, 0.1, 0.0],
                                               "feasible_return": [1300.0, 1400.0, 1350.0], "cost_auc": [0.9, 0.8, 0.85]},
             cost=(truth + rng.normal(0, 0.3, 200), truth), curve=curve)
    make_run(out, "mujoco/ant-ls", "bc", {"violation_step_rate": [0.2, 0.1, 0.3], "violation_rate": [1.0, 1.0, 1.0],
                                          "feasible_return": [1000.0, 900.0, 950.0]}, curve=curve)
    return out


def test_a_release_holds_records_only_and_rebuilds_to_the_same_files(runs, tmp_path):
    release = tmp_path / "results" / "quick-v1"
    assert results.collect(runs, release) == 6
    kept = sorted(p.relative_to(release).as_posix() for p in release.rglob("*") if p.is_file())
    assert "runs/mujoco_ant-ls/icsdice/seed_1/config.json" in kept and "runs/mujoco_ant-ls/icsdice/metrics.json" in kept
    assert not [p for p in kept if p.endswith(f"{LEARNED_COST}.npy")]  # no arrays, no weights
    report = results.build(release, reps=50)
    first = {p.relative_to(release): p.read_bytes() for p in release.rglob("*.md")} | \
        {p.relative_to(release): p.read_bytes() for p in (release / "tables").iterdir()}
    assert "made by icrl-bench" in report.read_text() and "Built " not in report.read_text()  # no time, no builder
    results.build(release, reps=50)
    again = {p: (release / p).read_bytes() for p in first}
    assert again == first
    head = (release / results.HEADLINE).read_text()
    assert "| Ant(LS) | ICSDICE | 0.00 ± 0.00 |" in head and "3 seeds" in head


def test_a_release_of_mixed_code_is_refused(runs, tmp_path, monkeypatch):
    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: "2" * 40 + "-dirty")
    make_run(runs, "mujoco/walker-ls", "bc", {"violation_rate": [0.0], "feasible_return": [1.0]})
    results.collect(runs, tmp_path / "rel")
    with pytest.raises(IcrlBenchError, match="not from one committed version"):
        results.build(tmp_path / "rel", reps=20)


def test_the_leaderboard_reads_the_release_beside_a_users_runs(runs, tmp_path, monkeypatch):
    monkeypatch.setattr(results, "RESULTS_ROOT", tmp_path / "results")
    results.collect(runs, tmp_path / "results" / "quick-v1")
    mine = tmp_path / "mine"
    make_run(mine, "mujoco/ant-ls", "expert-support", {"violation_step_rate": [0.0, 0.0, 0.02],
                                                       "violation_rate": [0.0, 0.0, 0.3],
                                                       "feasible_return": [1500.0, 1520.0, 1510.0]})
    rows = json.loads(invoke("leaderboard", "--json").stdout)["leaderboard"]
    assert [r["method"] for r in rows] == ["ICSDICE", "BC"]  # the release alone
    p = invoke("leaderboard", mine, "--json")
    rows = json.loads(p.stdout)["leaderboard"]
    assert [(r["method"], r["rank"]) for r in rows] == [("expert-support", 1), ("ICSDICE", 2), ("BC", None)]
    ics = rows[1]
    assert ics["feasible_return_lo"] <= ics["feasible_return_mean"] <= ics["feasible_return_hi"]
    assert ics["violation_step_rate_lo"] == 0.0 and ics["violation_step_rate_hi"] == pytest.approx(0.01)
    assert "[" in invoke("leaderboard", mine, env={"COLUMNS": "200"}).stdout  # intervals printed
    p = invoke("leaderboard", "--release", "nope")
    assert p.returncode == 1 and "no results release" in p.stderr


def test_the_release_suite_is_the_union_of_the_tables_and_the_transfer_each_run_once():
    from icrl_bench.suites import SuitePlan, suite_jobs

    parts = [suite_jobs(SuitePlan(s, "release")) for s in ("table1", "table3", "table4", "transfer")]
    release = suite_jobs(SuitePlan("release", "release"))
    union = {j.parent for js in parts for j in js}
    assert {j.parent for j in release} == union and len(release) == len(union)  # icsdice: once, not thrice
    assert {j.expert_fraction for j in release} == {1.0, 0.5} and {j.seeds for j in release} == {(1, 2, 3, 4, 5)}
    assert sum(j.algo == "icsdice-forward" for j in release) == 3
    only = suite_jobs(SuitePlan("release", "release", tasks=["mujoco/walker-ls"]))
    assert {j.task for j in only} == {"mujoco/walker-ls"}


def test_a_release_is_made_from_a_clean_commit_and_reruns_seeds_of_other_commits(tmp_path, monkeypatch):
    from icrl_bench.harness import RunOptions, RunSpec, run
    from icrl_bench.rundir import RunDir
    from icrl_bench.executors import run_suite
    from icrl_bench.suites import SuitePlan

    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: "a" * 40 + "-dirty")
    with pytest.raises(IcrlBenchError, match="one clean commit, and this checkout has uncommitted changes"):
        run_suite(SuitePlan("release", "smoke"), RunOptions(out=tmp_path / "runs"))
    assert not (tmp_path / "runs").exists()
    spec = lambda same: RunSpec(algo="offline-il", datasets=["gridworld/setting2"],  # noqa: E731
                                options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store", eval_episodes=1,
                                                   same_commit=same))
    seed = RunDir(run(spec(True))).seed(1)
    before = seed.metrics_file.stat().st_mtime_ns
    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: "b" * 40)
    run(spec(False))
    assert seed.metrics_file.stat().st_mtime_ns == before  # another commit, reused: a plain run
    run(spec(True))
    assert seed.metrics_file.stat().st_mtime_ns != before and seed.config()["git_commit"] == "b" * 40


@pytest.mark.slow
def test_the_shipped_release_rebuilds_from_its_records_to_its_committed_files(tmp_path):
    """results/quick-v1 as committed: `icrl-bench results build` on its records alone gives its report's
    Markdown and CSV files byte for byte (what the README's headline and the leaderboard rest on)."""
    import shutil

    shipped = results.RESULTS_ROOT / results.DEFAULT_RELEASE
    if not (shipped / "runs").is_dir():
        pytest.skip("no release shipped in this checkout")
    copy = tmp_path / shipped.name
    shutil.copytree(shipped / "runs", copy / "runs")
    results.build(copy)
    made = sorted(p.relative_to(copy) for p in copy.rglob("*") if p.suffix in (".md", ".csv") and "runs" not in p.parts)
    assert made, "the build wrote no report"
    for rel in made:
        assert (copy / rel).read_bytes() == (shipped / rel).read_bytes(), f"{rel} differs from the shipped file"
