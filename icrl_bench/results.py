"""A results release: every run's record, and the report built from the records alone.

``icrl-bench results collect RUNS --out results/quick-v1`` copies, from each run directory, the files that
make a number traceable — the aggregate ``metrics.json``, and per seed its ``config.json`` (what ran:
method, config, data digests, commit), ``metrics.json`` and ``train_log.csv`` — never weights or arrays;
then ``icrl-bench results build results/quick-v1`` writes the report from them::

    results/<name>/runs/<task>/<run>/...     the records (committed)
    results/<name>/report.md, tables/, figures/  the report, rebuilt from runs/ alone: the same files each time
    results/<name>/headline.md               Table 1 at 100 % expert, the table the README shows

A release is one version of the code: its runs must come from one clean commit (the report refuses
others), and its report's header names that commit instead of the builder's.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from icrl_bench.errors import IcrlBenchError
from icrl_bench.names import task_order
from icrl_bench.report import build_report
from icrl_bench.files import write_json_atomic
from icrl_bench.report.paper import fmt, markdown_table, paper_reference
from icrl_bench.report.tables import table1
from icrl_bench.rundir import RunDir
from icrl_bench.runs import load_runs, select_runs

#: The release the project ships (a checkout's ``results/``), which ``leaderboard`` reads by default.
RESULTS_ROOT = Path(__file__).resolve().parents[1] / "results"
DEFAULT_RELEASE = "quick-v1"
HEADLINE = "headline.md"


def release_dir(name: str = DEFAULT_RELEASE) -> Path:
    """The shipped release ``name``'s folder (a one-line error where this installation has none)."""
    path = RESULTS_ROOT / name
    if not (path / "runs").is_dir():
        raise IcrlBenchError(f"{path}: no results release here (a checkout of the repository ships results/); "
                             f"give a folder of runs")
    return path


def collect(runs_dir: Path, release: Path) -> int:
    """Copy every run's records from ``runs_dir`` into ``release/runs`` (same layout); returns the seed count."""
    runs, seeds = load_runs(runs_dir), 0
    for r in runs:
        target = RunDir(Path(release) / "runs" / r.label)
        for d in r.seed_dirs:
            dest = target.seed(d.seed)
            dest.path.mkdir(parents=True, exist_ok=True)
            for src, dst in ((d.config_file, dest.config_file), (d.metrics_file, dest.metrics_file),
                             (d.train_log_file, dest.train_log_file)):
                if src.is_file():
                    shutil.copyfile(src, dst)
            seeds += 1
        write_json_atomic(target.metrics_file, RunDir(r.path).metrics())
    return seeds


def headline(release: Path) -> str:
    """Table 1 at 100 % expert as the README shows it: both violation rates, the return and the feasible
    return, ours beside the paper's, the budget and seeds in the caption."""
    runs = load_runs(Path(release) / "runs")
    rows = [r for r in table1(select_runs(runs), paper_reference()).rows if r["expert_fraction"] == 1.0]
    rows.sort(key=lambda r: task_order(r["task_id"]))
    md = markdown_table(["Task", "Method", "Violating steps / step", "paper", "Violating trajectories",
                         "Return", "paper", "Feasible return", "seeds"],
                        [[r["task"], r["method"], fmt(r["violation_step_mean"], r["violation_step_std"], "rate"),
                          fmt(r["violation_paper"], None, "rate"), fmt(r["violation_mean"], r["violation_std"], "rate"),
                          fmt(r["return_mean"], r["return_std"]), fmt(r["feasible_return_paper"], None),
                          fmt(r["feasible_return_mean"], r["feasible_return_std"]), str(r["seeds"])] for r in rows])
    budgets = sorted({r.budget for r in runs if r.expert_fraction == 1.0})
    seeds = sorted({len(r.seeds) for r in runs})
    return (f"Table 1, 100 % expert: ours (mean ± std over {'/'.join(map(str, seeds))} seeds) beside the paper's; "
            f"budget: {'; '.join(budgets)}. The paper's columns sit beside the readings its numbers can be: "
            f"violating steps over all steps and the whole episode's return; violating trajectories and the "
            f"feasible return (before the first violation: 0 wherever a reset violates) are our stricter ones. "
            f"From [`results/{Path(release).name}`](results/{Path(release).name}/report.md)."
            f"\n\n{md}\n")


def build(release: Path, reps: int = 2000) -> Path:
    """The release's report and headline from its records alone; returns its report.md."""
    release = Path(release)
    if not (release / "runs").is_dir():
        raise IcrlBenchError(f"{release}: no runs/ folder of records (icrl-bench results collect RUNS --out {release})")
    for stale in ("tables", "figures"):
        shutil.rmtree(release / stale, ignore_errors=True)
    report = build_report(release / "runs", release, reps=reps, release=True)
    (release / HEADLINE).write_text(headline(release))
    return report
