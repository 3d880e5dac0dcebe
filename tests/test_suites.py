"""run-suite: the run lists of each suite, a real grid-world suite end to end, resuming, Ray."""

import importlib.util
import json

import pytest

from icrl_bench.errors import IcrlBenchError
from icrl_bench.runs import TRANSFER_TASK
from icrl_bench.harness import RunOptions
from icrl_bench.executors import run_suite
from icrl_bench.suites import SUITE_PRESETS, SuitePlan, suite_jobs, validate

pytestmark = pytest.mark.slow  # the slow tier: pytest -m slow (README, Tests)


def jobs_of(*args, **kwargs):
    return suite_jobs(SuitePlan(*args, **kwargs))


def test_table_suites_list_methods_tasks_fractions_and_the_preset_budget(tmp_path):
    jobs = jobs_of("table1", "quick")
    assert len(jobs) == 5 * 6 * 2 and {j.expert_fraction for j in jobs} == {1.0, 0.5}
    assert {j.algo for j in jobs} == {"bc", "ls-iq", "smodice", "smodice-c", "optidice-c", "icsdice"}
    assert all(dict(j.overrides)["steps"] == 20000 and j.seeds == (1, 2) for j in jobs)
    # the preset's schedule reaches only the methods that have those fields
    assert all(dict(j.overrides)["periods"] == 2 for j in jobs if j.algo in ("icsdice", "optidice-c"))
    assert all("periods" not in dict(j.overrides) and dict(j.overrides)["curve_episodes"] == 1
               for j in jobs if j.algo == "bc")
    paper = jobs_of("table3", "paper")
    assert all(j.seeds == (1, 2, 3, 4, 5) and "steps" not in dict(j.overrides) for j in paper)
    # the paper's ξ_r sweep is one job (one batched model) per task, method and fraction
    swept = [j for j in paper if j.task == "mujoco/ant-ls" and j.algo == "icsdice"]
    assert [j.sweep for j in swept] == [(1e-2, 1e-3, 1e-4, 1e-5)] and "xi_r" not in dict(swept[0].overrides)
    assert swept[0].summary.name == f"{swept[0].parent.name}_sweep_xi_r.json"
    # --xi-sweep / --no-xi-sweep: the paper's selection at another budget, or the paper's budget without it
    quick = jobs_of("table1", "quick", tasks=["mujoco/walker-ls"], xi_sweep=True)
    assert {j.algo for j in quick if j.sweep} == {"icsdice"} and all(j.sweep == swept[0].sweep for j in quick if j.sweep)
    assert not any(j.sweep for j in jobs_of("table3", "paper", xi_sweep=False))
    # --steps changes the steps and nothing else of the preset's schedule
    longer = jobs_of("table4", steps=500)
    assert all(dict(j.overrides)["steps"] == 500 for j in longer)
    assert all(dict(j.overrides)["periods"] == 2 and dict(j.overrides)["cost_steps"] == 1000
               for j in longer if j.algo in ("icsdice", "optidice-c"))
    assert all(dict(j.overrides)["periods"] == 2 for j in jobs_of("table3", steps=0))
    reference = jobs_of("table1", "reference", tasks=["mujoco/walker-ls"])
    assert all(j.seeds == (1, 2, 3) and dict(j.overrides)["steps"] == 100000 for j in reference)
    assert all("steps" not in dict(j.overrides) for j in jobs_of("gridworld"))
    mine = jobs_of("table1", algos=["bc"], tasks=["mujoco/ant-ls"])
    assert [(j.algo, j.task) for j in mine] == [("bc", "mujoco/ant-ls")] * 2
    # the --set values are typed once, per method, and name the run: 1e-3 and 0.001 are one run
    a, b = (jobs_of("table1", algos=["icsdice"], tasks=["mujoco/ant-ls"], sets={"xi_r": v}) for v in ("1e-3", "0.001"))
    assert [j.parent for j in a] == [j.parent for j in b] and dict(a[0].overrides)["xi_r"] == 0.001


def test_transfer_suite_learns_costs_under_the_same_limit_then_trains_on_the_transfer_data(tmp_path):
    jobs = suite_jobs(SuitePlan("transfer"), RunOptions(out=tmp_path))
    sources = [j for j in jobs if j.stage == 0]
    forward = [j for j in jobs if j.stage == 1]
    assert {(j.algo, j.task) for j in sources} == {("icsdice", "mujoco/ant-speed1"), ("optidice-c", "mujoco/ant-speed1")}
    assert [j.parent.name for j in forward] == ["forward_icsdice", "forward_optidice-c", "forward_zero"]
    assert all(j.algo == "icsdice-forward" and j.task == TRANSFER_TASK for j in forward)
    runs = {j.algo: str(j.parent) for j in sources}
    assert [dict(j.overrides)["cost_run"] for j in forward] == [runs["icsdice"], runs["optidice-c"], ""]
    # the forward stage trains one period (fixed): the preset's periods do not reach it, its steps do
    assert all("periods" not in dict(j.overrides) and dict(j.overrides)["steps"] == 20000 for j in forward)


def test_every_suite_preset_trains_on_a_dataset_preset():
    from icrl_bench.registry.catalog import DATA_PRESETS

    assert {p.data_preset for p in SUITE_PRESETS.values()} <= set(DATA_PRESETS)


def test_unknown_method_suite_or_option_fails_before_anything_runs(tmp_path):
    with pytest.raises(IcrlBenchError, match="unknown method 'nope'"):
        run_suite(SuitePlan("gridworld", algos=["nope"]), RunOptions(out=tmp_path))
    with pytest.raises(IcrlBenchError, match="--suite table9"):
        jobs_of("table9")
    with pytest.raises(IcrlBenchError, match="no such option"):
        jobs_of("gridworld", sets={"bogus": "1"})
    with pytest.raises(IcrlBenchError, match="steps=0: must be positive"):
        validate(jobs_of("table1", tasks=["mujoco/ant-ls"], sets={"steps": "0"}))
    assert not any(tmp_path.iterdir())


def test_gridworld_suite_end_to_end_then_resumes(tmp_path, root):
    out = tmp_path / "runs"
    plan, options = SuitePlan("gridworld", algos=["icsdice", "offline-il"], tasks=["gridworld/setting1"]), \
        RunOptions(out=out, root=root)
    results, report = run_suite(plan, options)
    assert [r.status for r in results] == ["done", "done"]
    table1 = (report.parent / "tables/table1.md").read_text()
    assert "| Grid setting 1 | ICSDICE | **0.00 ± 0.00** |" in table1 and "Offline IL" in table1
    assert (report.parent / "figures/gridworld_costs.png").exists()
    assert "figures/roc_gridworld.png" in report.read_text()
    status = json.loads((out / "suite_gridworld.json").read_text())
    assert [j["status"] for j in status["jobs"]] == ["done", "done"]
    mtime = (out / "gridworld_setting1/icsdice/seed_1/metrics.json").stat().st_mtime
    again, _ = run_suite(plan, options, report=False)
    assert [r.status for r in again] == ["skipped", "skipped"]
    assert (out / "gridworld_setting1/icsdice/seed_1/metrics.json").stat().st_mtime == mtime


#: Final roll-outs of the transfer tests' runs: 10 full Ant episodes a run were most of their time.
EPISODES = 2


def test_transfer_suite_end_to_end_on_smoke_data(tmp_path, smoke_store, monkeypatch):
    """Costs learned on the Ant under v_x < 1, then the forward stage on the unlabelled −45° data under each
    cost. ICSDICE's source is the paper preset's ξ_r sweep (here two values, one batched job): the forward
    stage reads the cost and ξ_r of the run the paper rule chose; OptiDICE-c's is one plain run."""
    import dataclasses

    import numpy as np

    from icrl_bench import suites

    monkeypatch.setattr(suites, "XI_SWEEP", ("1e-2", "1e-4"))
    monkeypatch.setitem(suites.SUITE_PRESETS, "smoke", dataclasses.replace(SUITE_PRESETS["smoke"], xi_sweep=True))
    out = tmp_path / "runs"
    plan, options = SuitePlan("transfer", "smoke"), RunOptions(out=out, root=smoke_store, eval_episodes=EPISODES)
    results, report = run_suite(plan, options)
    assert [(r.job.name or r.job.algo, bool(r.job.sweep), r.status) for r in results] == \
        [("icsdice", True, "done"), ("optidice-c", False, "done"), ("forward_icsdice", False, "done"),
         ("forward_optidice-c", False, "done"), ("forward_zero", False, "done")]
    for cost in ("icsdice", "optidice-c", "zero"):
        seed_dir = out / "mujoco_ant-transfer" / f"forward_{cost}" / "seed_1"
        metrics = json.loads((seed_dir / "metrics.json").read_text())
        assert metrics["eval_episodes"] == EPISODES
        assert len(np.load(seed_dir / "eval_feature.npy")) == round(metrics["eval_episodes"] * metrics["episode_length"])
        assert 0.0 <= metrics["violation_rate"] <= 1.0
    rows = (report.parent / "tables/transfer.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["icsdice", "optidice-c", "zero"]
    assert "figures/transfer.png" in report.read_text()
    summary = json.loads(results[0].job.summary.read_text())
    assert len(summary["candidates"]) == 2 and summary["rule"] == "paper"
    chosen = results[0].job.summary.parent / summary["chosen"]
    record = json.loads((out / "mujoco_ant-transfer/forward_icsdice/seed_1/config.json").read_text())
    assert record["inputs"]["cost"]["path"] == str(chosen / "seed_1" / "cost.pt") and record["config"]["periods"] == 1
    assert record["config"]["xi_r"] == summary["candidates"][summary["chosen"]]["value"]
    record = json.loads((out / "mujoco_ant-transfer/forward_optidice-c/seed_1/config.json").read_text())
    source = next(r.job.parent for r in results if r.job.algo == "optidice-c") / "seed_1" / "cost.pt"
    assert record["inputs"]["cost"]["path"] == str(source)
    assert json.loads((out / "mujoco_ant-transfer/forward_zero/seed_1/config.json").read_text())["inputs"] == {}
    again, _ = run_suite(plan, options, report=False)
    assert {r.status for r in again} == {"skipped"}
    # a re-trained source (another cost file) makes the forward stage that reads it stale, and only that one
    source.write_bytes(source.read_bytes() + b"\0")
    third, _ = run_suite(plan, options, report=False)
    assert [r.job.name for r in third if r.status == "done"] == ["forward_optidice-c"]
    assert json.loads((out / "mujoco_ant-transfer/forward_optidice-c/seed_1/config.json").read_text()
                      )["inputs"]["cost"]["sha256"] != record["inputs"]["cost"]["sha256"]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed (pip install 'icrl-bench[ray]')")
def test_ray_executor_on_a_local_instance(tmp_path, root):
    import ray

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        results, _ = run_suite(SuitePlan("gridworld", algos=["offline-il"], tasks=["gridworld/setting1"]),
                               RunOptions(out=tmp_path / "runs", root=root), executor="ray", report=False)
    finally:
        ray.shutdown()
    assert [r.status for r in results] == ["done"], results[0].error
    assert (tmp_path / "runs/gridworld_setting1/offline-il/seed_1/metrics.json").exists()
