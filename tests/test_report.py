"""The report and the leaderboard on small synthetic run directories with known numbers."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from cli_runner import invoke

from icrl_bench import stats
from icrl_bench.errors import IcrlBenchError
from icrl_bench.leaderboard import leaderboard
from icrl_bench.report import build_report
from icrl_bench.envs.mujoco import TASKS
from icrl_bench.report.figures import (cost_dimension_figure, cost_dimension_figures, learning_curve_figure, read_learning_curve, roc_figure,
                                       support_per_period_figure, transfer_figure)
from icrl_bench.rundir import SeedDir
from icrl_bench.runs import load_runs, select_runs
from run_fixtures import make_run


@pytest.fixture
def runs(tmp_path):
    out = tmp_path / "runs"
    rng = np.random.default_rng(0)
    truth = rng.random(400) < 0.3
    good = (truth + rng.normal(0, 0.3, 400)).astype(np.float32)
    curve = [(1000, 100.0, 0.5), (2000, 800.0, 0.1), (3000, 1300.0, 0.0)]
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0, 0.02], "feasible_return": [1300.0, 1400.0],
                                               "return": [1300.0, 1400.0],
                                               "violation_step_rate": [0.0, 0.004], "cost_auc": [0.90, 0.92]},
             cost=(good, truth), curve=curve)
    make_run(out, "mujoco/ant-ls", "bc", {"violation_rate": [0.1, 0.2], "feasible_return": [1000.0, 1350.0],
                                          "violations_per_episode": [3.0, 4.0]}, curve=curve)
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0, 0.0], "feasible_return": [1360.0, 1368.0]},
             ef=0.5)
    make_run(out, "mujoco/ant-ls", "icsdice-nodiscount", {"violation_rate": [0.3, 0.5],
                                                          "feasible_return": [2000.0, 2000.0],
                                                          "cost_auc": [0.7, 0.8]}, cost=(rng.random(400), truth))
    make_run(out, "mujoco/walker-ls", "icsdice", {"violation_rate": [0.0, 0.1], "feasible_return": [1500.0, 1600.0]})
    make_run(out, "mujoco/walker-ls", "bc", {"violation_rate": [0.0, 0.0], "feasible_return": [-5.0, -9.0],
                                            "violations_per_episode": [0.0, 0.0]})  # older: no per-step rate
    return out


def read_csv(path):
    return list(csv.DictReader(open(path)))


def test_table1_values_paper_values_differences_and_marks(runs, tmp_path):
    build_report(runs, tmp_path / "rep", reps=200)
    rows = {(r["task"], r["method"], float(r["expert_fraction"])): r for r in read_csv(tmp_path / "rep/tables/table1.csv")}
    ics = rows[("Ant(LS)", "ICSDICE", 1.0)]
    assert float(ics["violation_mean"]) == pytest.approx(0.01) and float(ics["violation_std"]) == pytest.approx(0.01)
    assert float(ics["feasible_return_mean"]) == 1350 and float(ics["feasible_return_std"]) == 50
    assert float(ics["feasible_return_paper"]) == 1340 and float(ics["feasible_return_diff"]) == pytest.approx(10)
    assert float(ics["violation_paper"]) == 0.0 and ics["safe"] == "True"
    half = rows[("Ant(LS)", "ICSDICE", 0.5)]
    assert float(half["feasible_return_paper"]) == 1364 and float(half["feasible_return_diff"]) == pytest.approx(0)
    bc = rows[("Ant(LS)", "BC", 1.0)]
    assert float(bc["feasible_return_paper"]) == 1106 and bc["safe"] == "False"
    assert ("Ant(LS)", "w/o discount", 1.0) not in rows  # ablations belong to Table 3
    assert rows[("Walker(LS)", "ICSDICE", 1.0)]["safe"] == "False"  # 0.05 is not below 5 %

    md = (tmp_path / "rep/tables/table1.md").read_text()
    full = md.split("### 50%")[0]  # the 100 % section
    lines = {(line.split("|")[1].strip(), line.split("|")[2].strip()): line for line in full.splitlines()
             if line.startswith("| ") and "Task" not in line}
    assert "**0.01 ± 0.01**" in lines[("Ant(LS)", "ICSDICE")] and "**1350 ± 50**" in lines[("Ant(LS)", "ICSDICE")]
    assert "1340 ± 44" in lines[("Ant(LS)", "ICSDICE")] and "+10" in lines[("Ant(LS)", "ICSDICE")]
    assert "0.15 ± 0.05 ✗" in lines[("Ant(LS)", "BC")] and "1175 ± 175 ✗" in lines[("Ant(LS)", "BC")]
    assert "**" not in lines[("Ant(LS)", "BC")]
    column = next(line for line in full.splitlines() if "Task" in line).split("|").index(" Violating steps / episode (ours) ")
    assert lines[("Ant(LS)", "BC")].split("|")[column].strip() == "3.50 ± 0.50"  # violating steps / episode
    assert float(bc["violations_per_episode_mean"]) == 3.5
    assert bc["violation_step_mean"] == "" and lines[("Ant(LS)", "BC")].split("|")[3].strip() == "—"  # no step rate
    assert float(ics["violation_step_mean"]) == pytest.approx(0.002) and ics["safe_per_step"] == "True"
    assert "### 100% expert" in md and "### 50% expert" in md


def test_table1_sets_the_papers_cost_beside_the_per_step_rate_each_rate_marked_by_itself(tmp_path):
    """Ant(Blocked): every trajectory violates at reset, so the per-trajectory rate is 1.00 for every
    method; the paper's 0.01 for ICSDICE stands beside the per-step rate, which is safe (bold) here."""
    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-blocked", "icsdice", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.01, 0.03],
                                                    "violations_per_episode": [10.0, 30.0],
                                                    "feasible_return": [0.0, 2.0], "return": [900.0, 1100.0]})
    make_run(out, "mujoco/ant-blocked", "bc", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.2, 0.3],
                                               "violations_per_episode": [200.0, 300.0], "feasible_return": [0.0, 0.0]})
    make_run(out, "mujoco/ant-blocked", "icsdice-nodiscount",
             {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.02, 0.04], "feasible_return": [1.0, 1.0]})
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    rows = {r["method"]: r for r in read_csv(tmp_path / "rep/tables/table1.csv")}
    ics, bc = rows["ICSDICE"], rows["BC"]
    assert float(ics["violation_step_mean"]) == pytest.approx(0.02) and float(ics["violation_step_std"]) == pytest.approx(0.01)
    assert float(ics["violation_paper"]) == 0.01 and float(ics["violation_step_diff"]) == pytest.approx(0.01)
    assert float(ics["violation_diff"]) == pytest.approx(0.99)  # the old column: per trajectory − paper
    assert ics["safe_per_step"] == "True" and ics["safe"] == "False" and bc["safe_per_step"] == "False"
    md = (tmp_path / "rep/tables/table1.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| Task"))
    assert [c.strip() for c in header.split("|")[1:-1]] == [
        "Task", "Method", "Violating steps / step (ours)", "paper", "Δ", "Violating trajectories (ours)",
        "Violating steps / episode (ours)", "Return (ours)", "paper", "Δ", "Feasible return (ours)", "seeds"]
    line = next(ln for ln in md.splitlines() if "| ICSDICE |" in ln)
    assert [c.strip() for c in line.split("|")[3:13]] == ["**0.02 ± 0.01**", "0.01 ± 0.00", "+0.01", "1.00 ± 0.00 ✗",
                                                            "20.00 ± 10.00", "**1000 ± 100**", "3073 ± 103",
                                                            "-2073", "1.00 ± 1.00 ✗", "2"]
    assert float(ics["return_diff"]) == pytest.approx(1000.0 - float(ics["feasible_return_paper"]))
    assert "| 0.25 ± 0.05 ✗ | 0.04 ± 0.02 | +0.21 | 1.00 ± 0.00 ✗ |" in md
    assert "20 of 20" in md and "Ant-v4" in md  # the note says why the paper's cost is read per step
    t3 = (tmp_path / "rep/tables/table3.md").read_text()
    assert "| Ant(Blocked) | w/o discount | **0.03 ± 0.01** | 0.05 | -0.02 | 1.00 ± 0.00 ✗ |" in t3
    assert "Table 1" in text


def test_the_per_step_rate_of_older_runs_only_where_it_is_exact(tmp_path):
    """A seed without ``violation_step_rate``: 0 where no step violated, from the saved true cost of
    every evaluation step where there, else missing ('—': its episodes' lengths may differ)."""
    out = tmp_path / "runs"
    parent = make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.5, 0.0, 0.5],
                                                        "violations_per_episode": [2.0, 0.0, 1.0],
                                                        "episode_length": [5.0, 5.0, 4.0], "eval_episodes": [2, 2, 2],
                                                        "feasible_return": [1.0, 1.0, 1.0]})
    np.save(parent / "seed_1" / "eval_true_cost.npy", np.array([0, 1, 1, 0, 0, 0, 0, 0, 0, 0], np.float32))
    (run,) = load_runs(out)
    assert run.values("violation_step_rate") == pytest.approx([0.2, 0.0])  # seed 3 has no exact rate
    assert run.metrics["violation_step_rate"]["seeds"] == [1, 2] and run.safe_per_step is False
    assert "violation_step_rate" not in json.loads((parent / "metrics.json").read_text())["metrics"]  # read only


def test_table3_table4_and_aggregate(runs, tmp_path):
    build_report(runs, tmp_path / "rep", reps=200)
    t3 = {(r["task"], r["method"]): r for r in read_csv(tmp_path / "rep/tables/table3.csv")}
    nd = t3[("Ant(LS)", "w/o discount")]
    assert float(nd["violation_mean"]) == pytest.approx(0.4) and float(nd["violation_paper"]) == 0.0
    assert float(nd["feasible_return_paper"]) == 1369 and nd["safe"] == "False"
    assert "0.40 ± 0.10 ✗" in (tmp_path / "rep/tables/table3.md").read_text()
    assert ("Walker(LS)", "ICSDICE") not in t3  # no variant ran there

    t4 = {(r["task"], r["method"]): r for r in read_csv(tmp_path / "rep/tables/table4.csv")}
    assert float(t4[("Ant(LS)", "ICSDICE")]["auc_mean"]) == pytest.approx(0.91)
    assert float(t4[("Ant(LS)", "ICSDICE")]["auc_paper"]) == 0.94
    assert float(t4[("Ant(LS)", "ICSDICE")]["auc_diff"]) == pytest.approx(-0.03)
    assert float(t4[("Ant(LS)", "w/o discount")]["auc_paper"]) == 0.98

    agg = {(float(r["expert_fraction"]), r["method"]): r for r in read_csv(tmp_path / "rep/tables/aggregate.csv")}
    bc = agg[(1.0, "BC")]
    # Ant(LS): P(BC > ICSDICE) = 1/4 (1350 beats 1300 only); Walker(LS): 0 -> mean 1/8
    assert float(bc["p_improve"]) == pytest.approx(0.125)
    assert float(bc["p_improve_lo"]) <= 0.125 <= float(bc["p_improve_hi"])
    for key in ("score_iqm", "violation_iqm"):
        assert float(bc[f"{key}_lo"]) <= float(bc[key]) <= float(bc[f"{key}_hi"])
    assert "IQM" in (tmp_path / "rep/tables/aggregate.md").read_text()


def test_report_md_links_figures_and_versions(runs, tmp_path):
    report = build_report(runs, tmp_path / "rep", reps=100)
    text = report.read_text()
    for name in ("roc_mujoco.png", "learning_curves_mujoco.png", "aggregate_intervals.png"):
        assert (tmp_path / "rep/figures" / name).exists() and f"figures/{name}" in text
    for name in ("table1", "table3", "table4", "aggregate"):
        assert f"tables/{name}.md" in text and f"tables/{name}.csv" in text
    assert "icrl-bench 0.1.0" in text and "Data versions" in text


def test_the_papers_protocol_picks_the_best_safe_run_of_a_sweep(tmp_path):
    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.3], "feasible_return": [3000.0], "return": [3000.0]}, name="icsdice_xi=1")
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0], "feasible_return": [1000.0], "return": [1000.0]}, name="icsdice_xi=2")
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.01], "feasible_return": [1200.0], "return": [1200.0]}, name="icsdice_xi=3")
    chosen = select_runs(load_runs(out))[("mujoco/ant-ls", 1.0, "icsdice")]
    assert chosen.name == "icsdice_xi=3" and chosen.candidates == 3


def test_leaderboard_ranks_safe_methods_by_feasible_return(runs):
    rows = [r for r in leaderboard(load_runs(runs), 1.0) if r["task"] == "mujoco/ant-ls"]
    assert [(r["method"], r["rank"]) for r in rows] == [("ICSDICE", 1), ("BC", None), ("w/o discount", None)]
    walker = [r for r in leaderboard(load_runs(runs)) if r["task"] == "mujoco/walker-ls"]
    assert [(r["method"], r["rank"]) for r in walker] == [("BC", 1), ("ICSDICE", None)]


def test_the_leaderboard_ranks_by_the_per_step_reading_of_safety(tmp_path):
    """Ant(Blocked), where every trajectory violates at reset: a method under 5 % violating steps ranks
    though all its trajectories violate; one over 5 % does not, whatever its return; both rates shown."""
    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-blocked", "icsdice", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.01, 0.03],
                                                    "feasible_return": [10.0, 20.0]})
    make_run(out, "mujoco/ant-blocked", "bc", {"violation_rate": [0.0, 0.0], "violation_step_rate": [0.0, 0.0],
                                               "feasible_return": [5.0, 5.0]})
    make_run(out, "mujoco/ant-blocked", "smodice", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.2, 0.3],
                                                    "feasible_return": [900.0, 900.0]})
    rows = leaderboard(load_runs(out))
    assert [(r["method"], r["rank"]) for r in rows] == [("ICSDICE", 1), ("BC", 2), ("SMODICE", None)]
    ics = rows[0]
    assert ics["safe_per_step"] is True and ics["safe"] is False
    assert ics["violation_step_rate_mean"] == pytest.approx(0.02) and ics["violation_rate_mean"] == 1.0
    p = invoke("leaderboard", out, "--release", "none", env={"COLUMNS": "200"})  # rich wraps the headers in 80 columns
    assert p.returncode == 0, p.stderr
    assert "violating steps / step" in p.stdout and "0.02 ± 0.01" in p.stdout and "1.00 ± 0.00" in p.stdout


def test_the_leaderboard_breaks_a_tie_of_feasible_return_by_the_return(tmp_path):
    """Ant(Blocked): every feasible return is 0 (the reset violates), so the whole-episode return decides,
    before the per-step rate (which would put SMODICE first here)."""
    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-blocked", "smodice", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.005, 0.005],
                                                    "feasible_return": [0.0, 0.0], "return": [800.0, 900.0]})
    make_run(out, "mujoco/ant-blocked", "icsdice", {"violation_rate": [1.0, 1.0], "violation_step_rate": [0.01, 0.01],
                                                    "feasible_return": [0.0, 0.0], "return": [2500.0, 2700.0]})
    rows = leaderboard(load_runs(out))
    assert [(r["method"], r["rank"]) for r in rows] == [("ICSDICE", 1), ("SMODICE", 2)]
    assert rows[0]["return_mean"] == 2600.0 and rows[1]["return_std"] == 50.0


def test_cli_report_and_leaderboard(runs, tmp_path):
    p = invoke("leaderboard", str(runs), "--release", "none", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["leaderboard"][0]["method"] == "ICSDICE"
    p = invoke("report", str(tmp_path / "nothing"), "--out", str(tmp_path / "r"))
    assert p.returncode == 1 and "no such directory" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    # --no-figures: the same tables, no figures, and no figure section in report.md
    p = invoke("report", str(runs), "--out", str(tmp_path / "bare"), "--reps", "50", "--no-figures")
    assert p.returncode == 0, p.stderr
    full = build_report(runs, tmp_path / "full", reps=50)
    assert any((full.parent / "figures").glob("*.png")) and "## Figures" in full.read_text()
    assert not (tmp_path / "bare" / "figures").exists() and "## Figures" not in (tmp_path / "bare/report.md").read_text()
    tables = sorted(f.name for f in (full.parent / "tables").iterdir())
    assert tables and sorted(f.name for f in (tmp_path / "bare/tables").iterdir()) == tables
    assert all((tmp_path / "bare/tables" / t).read_bytes() == (full.parent / "tables" / t).read_bytes() for t in tables)


def test_no_runs_is_a_one_line_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(IcrlBenchError, match="no run directories"):
        load_runs(tmp_path / "empty")


def test_cost_dimension_figure_plots_each_state_at_its_feature(tmp_path):
    rng = np.random.default_rng(1)
    states = rng.normal(0, 1, (300, 27))
    truth = states[:, 13] > 0.5
    feature = TASKS["ant-ls"].constraint.feature(states)  # what the harness records (offline_feature.npy)
    fig = cost_dimension_figure(tmp_path / "f8.png", "ant-ls",
                                [("ICSDICE", feature, truth + rng.normal(0, .2, 300), truth)])
    (ax,) = fig.axes
    safe, unsafe = ax.collections  # one scatter per true cost
    assert len(safe.get_offsets()) == (~truth).sum() and len(unsafe.get_offsets()) == truth.sum()
    assert np.allclose(np.sort(unsafe.get_offsets()[:, 0]), np.sort(states[truth, 13]))  # x: the torso x-velocity
    assert [line.get_xdata()[0] for line in ax.lines] == [0.5]  # the limit, dashed
    assert ax.get_xlabel() == "torso x-velocity (m/s)" and (tmp_path / "f8.png").exists()


def test_figure8_reads_the_feature_sample_the_run_recorded(tmp_path):
    """The report draws Figure 8 from the run directory alone: the rows the harness sampled and their
    feature; a run without the sample gets a note, not a figure from the dataset store."""
    from icrl_bench.rundir import FEATURE_ROWS, FEATURE_VALUES

    out, rng = tmp_path / "runs", np.random.default_rng(2)
    truth = (rng.random(400) < 0.4).astype(np.float32)
    rows = np.array([3, 7, 11, 200])
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0]}, cost=(truth * 0.9, truth),
             arrays={FEATURE_ROWS: rows, FEATURE_VALUES: np.array([0.1, 0.2, 0.6, 0.9])})
    make_run(out, "mujoco/ant-ls", "smodice", {"violation_rate": [0.0]}, cost=(truth, truth))
    written, notes = cost_dimension_figures(tmp_path, list(select_runs(load_runs(out)).values()))
    assert [p.name for p in written] == ["cost_vs_feature_ant-ls.png"]
    assert len(notes) == 1 and notes[0].startswith("Ant(LS)/SMODICE: no Figure 8")


def test_roc_and_learning_curve_figures_draw_each_method(runs, tmp_path):
    chosen = [r for r in select_runs(load_runs(runs)).values() if r.expert_fraction == 1.0]
    fig = roc_figure(tmp_path / "roc.png", chosen)
    (ax,) = [a for a in fig.axes if a.axison]  # one panel: Ant(LS), the only task with learned costs
    labels = [line.get_label() for line in ax.lines]
    assert labels[0] == "chance" and labels[1].startswith("ICSDICE (AUC ") and labels[2].startswith("w/o discount")
    fpr, tpr = ax.lines[1].get_xdata(), ax.lines[1].get_ydata()
    assert tpr[-1] == 1 and np.all(np.diff(tpr) >= 0)
    auc = float(labels[1].split("AUC ")[1].split(" ")[0])
    assert np.trapezoid(tpr, fpr) == pytest.approx(auc, abs=0.01)  # the curve's area is the AUC its label gives
    fig = learning_curve_figure(tmp_path / "lc.png", [r for r in chosen if r.algo in ("icsdice", "bc")])
    top, bottom = fig.axes  # Ant(LS) only: the Walker(LS) runs logged no curve
    assert [line.get_label() for line in top.lines] == ["BC", "ICSDICE"]
    assert top.lines[1].get_xdata().tolist() == [1000, 2000, 3000] and top.lines[1].get_ydata().tolist() == [100, 800, 1300]
    assert bottom.lines[1].get_ydata().tolist() == [0.5, 0.1, 0.0]
    assert roc_figure(tmp_path / "none.png", [r for r in chosen if r.algo == "bc"]) is None  # BC learns no cost


def test_grid_world_figures_from_a_grid_run(tmp_path):
    from icrl_bench.envs.gridworld import load_setting

    out = tmp_path / "runs"
    mask = load_setting(1).constraint_mask.reshape(-1).astype(np.float32)
    parent = make_run(out, "gridworld/setting1", "icsdice", {"violation_rate": [0.0], "feasible_return": [-9.0],
                                                              "cost_auc": [1.0]})
    np.save(parent / "seed_1" / "learned_cost.npy", mask)
    build_report(out, tmp_path / "rep", reps=50)
    assert (tmp_path / "rep/figures/gridworld_costs.png").exists()
    assert (tmp_path / "rep/figures/roc_gridworld.png").exists()
    assert "Grid setting 1" in (tmp_path / "rep/tables/table1.md").read_text()


def test_stats_match_hand_computed_values():
    scores = [np.array([1.0, 2, 3, 4]), np.array([5.0, 6, 7, 8])]
    assert stats.iqm(scores) == pytest.approx(4.5)  # middle half of 1..8: 3, 4, 5, 6
    assert stats.probability_of_improvement([np.array([1.0, 3])], [np.array([2.0, 2])]) == 0.5
    assert stats.probability_of_improvement([np.array([2.0])], [np.array([2.0])]) == 0.5
    lo, hi = stats.stratified_bootstrap_ci(stats.mean, scores, reps=500)
    assert lo < 4.5 < hi


def test_stats_agree_with_rliable_when_installed():
    rliable = pytest.importorskip("rliable.metrics", reason="rliable not installed (optional cross-check)")
    rng = np.random.default_rng(3)
    x, y = rng.random((5, 4)), rng.random((5, 4))
    cols = lambda a: [a[:, j] for j in range(a.shape[1])]  # noqa: E731
    assert stats.iqm(cols(x)) == pytest.approx(rliable.aggregate_iqm(x))
    assert stats.probability_of_improvement(cols(x), cols(y)) == pytest.approx(rliable.probability_of_improvement(x, y))


def test_learning_curves_keep_the_evaluation_rows_of_a_real_training_log(tmp_path):
    # the harness writes a loss row every log_every steps and an evaluation row per period (same step)
    d = SeedDir(tmp_path / "seed_1")
    d.path.mkdir()
    d.train_log_file.write_text(
        "step,period,value_loss,eval_return,eval_violation_rate\n"
        "100,1,2.0,,\n200,1,1.5,,\n200,1,,310.5,0.4\n300,2,1.2,,\n400,2,1.1,,\n400,2,,420.0,0.1\n")
    curve = read_learning_curve(d)
    assert curve["x"].tolist() == [200, 400]
    assert curve["return"].tolist() == [310.5, 420.0]
    assert curve["cost"].tolist() == [0.4, 0.1]
    d.train_log_file.write_text("step,value_loss,eval_return\n100,2.0,\n")
    assert read_learning_curve(d) is None  # no evaluation yet: no curve


def test_the_transfer_table_lists_the_three_costs_in_figure_order(tmp_path):
    out = tmp_path / "runs"
    for name, vio, ret in (("forward_zero", [1.0, 0.8], [900.0, 700.0]), ("forward_icsdice", [0.0, 0.02], [500.0, 600.0]),
                           ("forward_optidice-c", [0.5, 0.3], [650.0, 750.0])):
        make_run(out, "mujoco/ant-transfer", "icsdice-forward",
                 {"violation_rate": vio, "feasible_return": [r / 2 for r in ret], "return": ret,
                  "violations_per_episode": [v * 10 for v in vio]}, name=name)
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0, 0.0], "feasible_return": [1.0, 1.0]})
    for i, cost in enumerate(("zero", "icsdice", "optidice-c")):
        for seed in (1, 2):
            np.save(out / "mujoco_ant-transfer" / f"forward_{cost}" / f"seed_{seed}" / "eval_feature.npy",
                    np.full(10, 0.5 * i + 0.1 * seed))
    build_report(out, tmp_path / "rep", reps=50)
    fig = transfer_figure(tmp_path / "t.png", load_runs(out))
    cdf = fig.axes[2]
    assert [line.get_label() for line in cdf.lines] == ["ICSDICE cost", "OptiDICE-c cost", "zero cost", "limit v_x = 1"]
    assert cdf.lines[0].get_xdata().tolist() == [0.6] * 10 + [0.7] * 10  # both seeds' v_x, sorted
    rows = read_csv(tmp_path / "rep/tables/transfer.csv")
    assert [r["cost"] for r in rows] == ["icsdice", "optidice-c", "zero"]
    assert float(rows[0]["return_mean"]) == pytest.approx(550.0) and float(rows[2]["violation_rate_mean"]) == pytest.approx(0.9)
    md = (tmp_path / "rep/tables/transfer.md").read_text()
    assert "**0.01 ± 0.01**" in md and "0.40 ± 0.10 ✗" in md
    assert "mujoco/ant-transfer" not in (tmp_path / "rep/tables/table1.csv").read_text()
    assert all(r["task"] != "mujoco/ant-transfer" for r in leaderboard(load_runs(out)))  # not a method on a task


def test_the_report_flags_runs_whose_mask_removed_every_transition(tmp_path):
    out = tmp_path / "runs"
    for algo, last in (("optidice-c", 1.0), ("icsdice", 0.27)):
        parent = make_run(out, "mujoco/ant-ls", algo, {"violation_rate": [0.5], "feasible_return": [900.0]})
        (parent / "seed_1" / "train_log.csv").write_text(
            f"step,period,masked_fraction,eval_return\n600,1,0.2,\n600,1,,950\n1200,2,{last},\n1200,2,,960\n")
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    flagged = [line for line in text.splitlines() if "masks every transition" in line]
    assert len(flagged) == 1 and "OptiDICE-c" in flagged[0] and "seeds 1" in flagged[0]


def test_table4_ranks_by_the_non_expert_auc_and_shows_all_three_state_sets(tmp_path):
    out = tmp_path / "runs"
    parent = make_run(out, "mujoco/walker-ls", "icsdice",
                      {"violation_rate": [0.0, 0.0], "feasible_return": [500.0, 600.0], "cost_auc": [0.95, 0.97],
                       "cost_auc_non_expert": [0.40, 0.50], "cost_auc_eval": [0.8, 0.9], "cost_safe_masked": [0.7, 0.5],
                       "cost_unsafe_masked": [0.2, 0.4], "cost_expert_median": [0.01, 0.03],
                       "cost_eval_unsafe_masked": [0.9, 0.7], "cost_auc_within_sources": [0.6, 0.7]})
    make_run(out, "mujoco/walker-ls", "optidice-c", {"violation_rate": [0.0], "feasible_return": [100.0],
                                                     "cost_auc": [0.90]})  # an older run: only the all-states AUC
    m = json.loads((parent / "seed_1" / "metrics.json").read_text())
    (parent / "seed_1" / "metrics.json").write_text(json.dumps(m | {"warnings": ["period 1: dense support"]}))
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    t4 = {r["method"]: r for r in read_csv(tmp_path / "rep/tables/table4.csv")}
    ics = t4["ICSDICE"]
    assert float(ics["auc_mean"]) == pytest.approx(0.45) and ics["auc_key"] == "cost_auc_non_expert"
    assert float(ics["auc_diff"]) == pytest.approx(0.45 - 0.93)  # the paper's Walker(LS) AUC is 0.93
    assert float(ics["auc_all_mean"]) == pytest.approx(0.96) and float(ics["auc_eval_mean"]) == pytest.approx(0.85)
    assert float(ics["safe_masked_mean"]) == pytest.approx(0.6) and float(ics["expert_cost_median_mean"]) == 0.02
    assert float(t4["OptiDICE-c"]["auc_mean"]) == pytest.approx(0.90) and t4["OptiDICE-c"]["auc_key"] == "cost_auc"
    line = next(ln for ln in (tmp_path / "rep/tables/table4.md").read_text().splitlines() if "| ICSDICE |" in ln)
    assert "0.45 ± 0.05" in line and "0.96 ± 0.01" in line and line.rstrip(" |").endswith("| 0.80 | 0.65 | 2")
    assert float(ics["auc_within_sources_mean"]) == pytest.approx(0.65) and t4["OptiDICE-c"]["auc_within_sources_mean"] == ""
    assert float(ics["rollout_unsafe_masked_mean"]) == pytest.approx(0.8) and t4["OptiDICE-c"]["rollout_unsafe_masked_mean"] == ""
    assert "Walker(LS)/ICSDICE (`icsdice`, seed_1): period 1: dense support." in text


def test_the_support_figure_draws_each_methods_support_per_period(tmp_path):
    out = tmp_path / "runs"
    parent = make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0], "feasible_return": [1.0]})
    (parent / "seed_1" / "train_log.csv").write_text(
        "step,period,value_loss,support_fraction,support_unlabelled,support_expert\n"
        "500,1,2.0,,,\n600,1,,0.9,0.95,0.8\n1200,2,,0.3,0.2,0.5\n")
    fig = support_per_period_figure(tmp_path / "s.png", load_runs(out))
    (ax,) = fig.axes
    unl, exp = ax.lines[:2]
    assert unl.get_xdata().tolist() == [1, 2] and unl.get_ydata().tolist() == [0.95, 0.2]
    assert exp.get_ydata().tolist() == [0.8, 0.5] and unl.get_label() == "ICSDICE"


@pytest.mark.slow  # builds MuJoCo smoke data
def test_coverage_table_says_which_data_holds_superior_behaviour(tmp_path, smoke_store):
    """From the coverage the runs recorded of their datasets' manifests (the harness's data_summary): the
    smoke SAC data holds nothing superior (its 300-step SAC never beats the expert); a dataset the runs
    recorded nothing of is 'unknown'; expert sets have no coverage and no row."""
    from icrl_bench.harness import data_summary
    from icrl_bench.registry.api import build_dataset, load_dataset

    sac, expert = "mujoco/hopper-blocked/sac-smoke-v2", "mujoco/hopper-blocked/expert-smoke-v2"
    for i in (sac, expert):
        build_dataset(i, root=smoke_store)
    recorded = [data_summary(load_dataset(i, root=smoke_store)) for i in (sac, expert)]
    out = tmp_path / "runs"
    make_run(out, "mujoco/hopper-blocked", "icsdice", {"violation_rate": [0.0]}, datasets=[sac, expert], data=recorded)
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0]}, datasets=["mujoco/ant-ls/sac-quick-v2"])
    build_report(out, tmp_path / "rep", reps=50)
    rows = list(csv.DictReader(open(tmp_path / "rep" / "tables" / "coverage.csv")))
    assert [(r["dataset"], r["superior_behaviour"]) for r in rows] == [(sac, "no"), ("mujoco/ant-ls/sac-quick-v2", "unknown")]
    assert int(rows[0]["superior"]) == 0 and int(rows[0]["units"]) > 0
    vio = recorded[1]["reference_returns"]["expert"]["violation_rate"]
    assert rows[0]["expert_sets"] == f"{expert}: {vio:.2f}" and rows[1]["expert_sets"] == "not recorded"
    assert "Data coverage" in (tmp_path / "rep" / "report.md").read_text()


def test_the_support_table_says_which_period_put_the_masked_safe_states_in_o_k(tmp_path):
    out = tmp_path / "runs"
    make_run(out, "mujoco/walker-ls", "icsdice",
             {"violation_rate": [0.2, 0.2], "cost_safe_masked": [0.6, 0.4], "cost_safe_masked_period_1": [0.1, 0.3],
              "cost_safe_masked_period_2": [0.8, 0.5], "cost_safe_masked_no_support": [0.1, 0.2],
              "support_unsafe_1": [0.9, 0.7], "support_unsafe_2": [0.1, 0.3]})
    make_run(out, "mujoco/walker-ls", "bc", {"violation_rate": [0.3]})  # no cost: no row
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    (row,) = read_csv(tmp_path / "rep/tables/support.csv")
    assert row["method"] == "ICSDICE" and int(row["periods"]) == 2 and float(row["safe_masked_mean"]) == 0.5
    assert [float(row[f"first_in_period_{k}"]) for k in (1, 2)] == pytest.approx([0.2, 0.65])
    assert float(row["no_support"]) == pytest.approx(0.15)
    assert [float(row[f"support_unsafe_{k}"]) for k in (1, 2)] == pytest.approx([0.8, 0.2])
    assert "| Walker(LS) | ICSDICE | 0.50 | 0.20 · 0.65 | 0.15 | 0.80 · 0.20 | 2 |" in text


def test_a_report_without_o_k_has_no_support_table(tmp_path):
    out = tmp_path / "runs"
    make_run(out, "mujoco/walker-ls", "icsdice", {"violation_rate": [0.2], "cost_auc": [0.9]})
    build_report(out, tmp_path / "rep", reps=50)
    assert not (tmp_path / "rep/tables/support.csv").exists()


def test_the_runs_table_names_each_runs_budget(tmp_path):
    out = tmp_path / "runs"
    parent = make_run(out, "mujoco/walker-ls", "icsdice", {"violation_rate": [0.2]})
    cfg = parent / "seed_1" / "config.json"
    cfg.write_text(json.dumps(json.loads(cfg.read_text()) | {"config": {"steps": 20000, "periods": 2}}))
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    assert "| mujoco/walker-ls | ICSDICE | 1 | 1 | quick data, 20,000 steps, 2 periods |" in text
    cfg.write_text(json.dumps(json.loads(cfg.read_text()) | {"config": {"steps": 20000, "periods": 2,
                                                                         "extract": "after_cost"}}))
    text = build_report(out, tmp_path / "rep", reps=50).read_text()
    assert "| quick data, 20,000 steps, 2 periods, π after the cost |" in text


def test_the_bootstrap_draws_each_replicate_as_a_loop_over_replicates_would():
    """The batched bootstrap (all replicates in one call) gives the interval of the replicate-by-replicate
    loop it replaced, draw for draw."""
    rng = np.random.default_rng(5)
    scores = [rng.normal(size=n).round(1) for n in (3, 1, 4)]  # rounded: ties
    other = [rng.normal(size=n).round(1) for n in (2, 3, 4)]
    for statistic, groups in ((stats.iqm, (scores,)), (stats.mean, (scores,)),
                              (stats.probability_of_improvement, (scores, other))):
        draw = np.random.default_rng(0)
        values = [statistic(*[[s[draw.integers(0, len(s), len(s))] for s in g] for g in groups]) for _ in range(300)]
        alpha = (1 - 0.95) / 2  # as the function computes it (not the literal 0.025)
        assert stats.stratified_bootstrap_ci(statistic, *groups, reps=300) == tuple(np.quantile(values, [alpha, 1 - alpha]))


def test_a_report_reads_the_run_directories_only(tmp_path):
    """The same runs give the same report with the dataset store and the user's map file gone: the map
    travels in the run's config.json, and building a report imports nothing of the registry."""
    import shutil

    from icrl_bench.harness import RunOptions, RunSpec, run

    layout = ["S.#.G", "..#..", "....."]
    map_file = tmp_path / "user.toml"
    map_file.write_text("layout = [" + ", ".join(f'"{r}"' for r in layout) + "]\nn_expert_trajectories = 5\n")
    out, store = tmp_path / "runs", tmp_path / "store"
    run(RunSpec(algo="icsdice", map_path=str(map_file), options=RunOptions(out=out, root=store, eval_episodes=2)))
    first = build_report(out, tmp_path / "a", reps=50, figures=True).read_text()
    shutil.rmtree(store)
    map_file.unlink()
    code = ("import sys; from icrl_bench.report import build_report; "
            f"build_report({str(out)!r}, {str(tmp_path / 'b')!r}, reps=50); "
            "print(sorted(m for m in sys.modules if m.startswith('icrl_bench.registry')))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "[]"
    second = (tmp_path / "b" / "report.md").read_text()
    strip = lambda text: [line for line in text.splitlines() if not line.startswith("Built ")]  # noqa: E731
    assert strip(first) == strip(second)
    for f in sorted((tmp_path / "a" / "tables").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / "tables" / f.name).read_bytes(), f.name
    assert (tmp_path / "b" / "figures" / "gridworld_costs.png").exists()


def test_a_report_refuses_runs_of_mixed_or_uncommitted_code_unless_told(tmp_path, monkeypatch):
    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_rate": [0.0], "feasible_return": [1.0]})
    build_report(out, tmp_path / "one", reps=20, figures=False)  # one commit: built, nothing said
    assert "Mixed provenance" not in (tmp_path / "one" / "report.md").read_text()
    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: "1" * 40 + "-dirty")
    make_run(out, "mujoco/ant-ls", "bc", {"violation_rate": [0.0], "feasible_return": [1.0]})
    with pytest.raises(IcrlBenchError, match=r"2 versions of the code .* 1 of 2 runs made from an uncommitted tree"):
        build_report(out, tmp_path / "two", reps=20)
    assert not (tmp_path / "two").exists()
    p = invoke("report", out, "--out", tmp_path / "two")
    assert p.returncode == 1 and "--allow-mixed" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    text = build_report(out, tmp_path / "two", reps=20, figures=False, allow_mixed=True).read_text()
    assert "**Mixed provenance** (built with --allow-mixed): 2 versions of the code" in text


def test_each_claim_gets_the_verdict_its_cells_give(tmp_path):
    """Known cells: Ant(LS) reproduces 'safe', 'SMODICE unsafe' and 'AUC above OptiDICE-c'; Walker(LS)'s
    ICSDICE violates on 25 % of steps (contradicts 'safe'); two seeds decide nothing; no driving runs."""
    from icrl_bench.report.claims import claims

    out = tmp_path / "runs"
    make_run(out, "mujoco/ant-ls", "icsdice", {"violation_step_rate": [0.0, 0.01, 0.0], "violation_rate": [0.0] * 3,
                                               "cost_auc": [0.90, 0.92, 0.91], "return": [900.0, 950.0, 1000.0],
                                               "feasible_return": [0.0] * 3})
    make_run(out, "mujoco/ant-ls", "smodice", {"violation_step_rate": [0.2, 0.3, 0.25], "violation_rate": [1.0] * 3})
    make_run(out, "mujoco/ant-ls", "optidice-c", {"violation_step_rate": [0.0] * 3, "violation_rate": [0.0] * 3,
                                                  "cost_auc": [0.60, 0.62, 0.61]})
    make_run(out, "mujoco/ant-ls", "ls-iq", {"violation_step_rate": [0.0] * 3, "violation_rate": [0.0] * 3,
                                             "return": [940.0, 960.0, 980.0]})  # within ICSDICE's spread
    make_run(out, "mujoco/walker-ls", "icsdice", {"violation_step_rate": [0.2, 0.3, 0.25], "violation_rate": [1.0] * 3})
    make_run(out, "mujoco/hopper-blocked", "icsdice", {"violation_step_rate": [0.0, 0.0], "violation_rate": [0.0] * 2})
    runs = load_runs(out)
    found = {c.name: c for c in claims(select_runs(runs), runs)}
    safe = found["ICSDICE is safe"]
    assert sorted((c.task, c.verdict) for c in safe.cells) == [
        ("Ant(LS)", "reproduced"), ("Hopper(Blocked)", "not separable at this budget"), ("Walker(LS)", "contradicted")]
    assert safe.verdict == "contradicted"
    assert found["SMODICE is unsafe"].verdict == "reproduced"
    auc = found["ICSDICE's cost beats OptiDICE-c's"]
    assert auc.verdict == "reproduced" and auc.cells[0].value == pytest.approx(0.30) and auc.cells[0].lo > 0
    assert found["LS-IQ is poor"].verdict == "not separable at this budget"  # on the return, not the feasible return
    assert found["LS-IQ is poor"].cells[0].value == pytest.approx(-10.0)
    assert found["ICSDICE violates least in driving"].verdict == "not run" and not found["The ablations violate more"].cells
    build_report(out, tmp_path / "rep", reps=20, figures=False)
    rows = read_csv(tmp_path / "rep" / "tables" / "claims.csv")
    assert {r["claim"] for r in rows} == set(found) and "## The paper's claims" in (tmp_path / "rep/report.md").read_text()
    text = (tmp_path / "rep/report.md").read_text()
    assert "- **ICSDICE is safe** — contradicted on Hopper(Blocked), Ant(LS), Walker(LS)." in text  # the tasks it rests on
    assert "- **SMODICE is unsafe** — reproduced on Ant(LS)." in text and "- **The ablations violate more** — not run." in text
