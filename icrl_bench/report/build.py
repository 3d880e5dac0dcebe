"""The report: run directories in, the paper's tables and figures out, beside the paper's numbers.

:func:`build_report` reads every run directory under a folder (any mix of methods, tasks, seeds and
expert fractions; layout in :mod:`icrl_bench.runs`) and writes into ``OUT``::

    report.md                      links everything below; data versions and package version
    tables/table1.{md,csv}         violation rate and feasible return per task, expert fraction, method
    tables/table2.{md,csv}         driving (HighD) runs, when there are any
    tables/table3.{md,csv}         ablations of ICSDICE
    tables/table4.{md,csv}         AUC (and IoU in grid worlds) of the learned cost
    tables/transfer.{md,csv}       the transfer experiment, when its forward runs are there
    tables/aggregate.{md,csv}      IQM / mean with stratified-bootstrap CIs, P(method > ICSDICE)
    tables/claims.{md,csv}         a verdict on each of the paper's claims, with the cells it rests on
    tables/coverage.{md,csv}       whether each MuJoCo dataset holds superior behaviour (its manifest's coverage,
                                   as the runs recorded it)
    figures/*.png                  ROC (Fig. 5), learning curves (Fig. 7), cost vs its feature
                                   (Fig. 8), grid maps (Figs. 2-3), transfer (Fig. 4), intervals

Several runs of one method on one task and expert fraction (e.g. a ξ_r sweep) are reduced to one
by the paper's rule (appendix A.5, :func:`icrl_bench.runs.select`, the rule ``--sweep`` uses): among
the safe runs (violation rate < 5 %) the highest mean return, else the lowest violation rate. This uses
the environment, so it is not offline.
"""

from __future__ import annotations

from pathlib import Path

from icrl_bench.errors import IcrlBenchError
from icrl_bench.names import ABLATIONS, display_method, display_task, method_order, task_order
from icrl_bench.report import aggregate as A
from icrl_bench.report import claims as C
from icrl_bench.report import figures as F
from icrl_bench.report import tables as T
from icrl_bench.report.grid_figures import grid_map_figures
from icrl_bench.report.paper import markdown_table, num, paper_reference
from icrl_bench.provenance import git_commit, now_utc, package_version
from icrl_bench.runs import RunRecord, load_runs, provenance_problem, select_runs


def _versions(runs: list[RunRecord]) -> tuple[list[dict], list[str]]:
    datasets: dict[str, str] = {}
    packages = set()
    for r in runs:
        for d in r.config.get("datasets", []):
            datasets[d["id"]] = d.get("sha256", "")
        if r.config:
            packages.add(f"icrl-bench {r.config.get('package_version', '?')} (git {str(r.config.get('git_commit'))[:12]})")
    return [{"id": k, "sha256": v} for k, v in sorted(datasets.items())], sorted(packages)


def masked_out_notes(runs: list[RunRecord]) -> list[str]:
    """Runs whose feasibility mask removed every transition at the end (``masked_fraction`` 1 in the
    training log): their policy never trained, whatever its numbers say."""
    notes = []
    for r in sorted(runs, key=lambda r: (task_order(r.task), method_order(r.algo), r.name)):
        dead = []
        for d in r.seed_dirs:
            masked = [m for m in (num(row.get("masked_fraction")) for row in d.train_log() or []) if m is not None]
            if masked and masked[-1] >= 0.999:
                dead.append(str(d.seed))
        if dead:
            notes.append(f"{display_task(r.task)}/{display_method(r.algo)} (`{r.name}`, ef {r.expert_fraction:g}): "
                         f"the learned cost masks every transition at the end of training (seeds {', '.join(dead)}), "
                         f"so the policy's weights were all zero and it is its initialisation, not a trained policy.")
    return notes


def warning_notes(runs: list[RunRecord]) -> list[str]:
    """What the runs warned about while training (``warnings`` in a seed's metrics.json)."""
    notes = []
    for r in sorted(runs, key=lambda r: (task_order(r.task), method_order(r.algo), r.name)):
        for d in r.seed_dirs:
            warnings = d.metrics().get("warnings", []) if d.metrics_file.is_file() else []
            if warnings:
                more = f" (+{len(warnings) - 1} more)" if len(warnings) > 1 else ""
                notes.append(f"{display_task(r.task)}/{display_method(r.algo)} (`{r.name}`, {d.name}): "
                             f"{warnings[0]}{more}.")
    return notes


def build_report(runs_dir: Path, out: Path, reps: int = 2000, figures: bool = True, allow_mixed: bool = False,
                 release: bool = False) -> Path:
    """Tables, figures (unless ``figures`` is False: the tables alone, in a fraction of the time) and
    report.md for every run under ``runs_dir``; returns the report.md path. Everything shown comes from
    the run directories (never from the dataset store), so the same runs give the same report anywhere.

    The runs must come from one committed version of the code; ``allow_mixed`` builds from mixed
    commits or uncommitted trees too, and the report's header says so. ``release``: the header names
    the runs' code instead of the builder and the time, so the same runs give the same files."""
    if not isinstance(reps, int) or reps < 1:
        raise IcrlBenchError(f"--reps {reps}: the bootstrap needs at least 1 replicate (default 2000)")
    runs = load_runs(runs_dir)
    mixed = provenance_problem(runs)
    if mixed and not allow_mixed:
        raise IcrlBenchError(f"{runs_dir}: the runs are not from one committed version of the code: {mixed}; "
                             f"re-run them from one clean commit, or pass --allow-mixed (the report then says so)")
    out = Path(out)
    tables_dir, fig_dir = out / "tables", out / "figures"
    tables_dir.mkdir(parents=True, exist_ok=True)
    if figures:
        fig_dir.mkdir(parents=True, exist_ok=True)
    ref = paper_reference()
    chosen = select_runs(runs)
    # a table with no rows is left out (a driving-only report has no Table 1), unless nothing ran at all
    tables = [t for t in (T.table1(chosen, ref), T.table3(chosen, ref), T.table4(chosen, ref)) if t.rows or not runs]
    t2 = T.table2(chosen, ref)
    if t2 is not None:
        tables.insert(1, t2)
    tt = T.transfer_table(runs)
    if tt is not None:
        tables.append(tt)
    st = T.support_table(chosen)
    if st is not None:
        tables.append(st)
    agg = A.aggregate_table(chosen, reps=reps)
    tables.append(agg)
    tables.append(C.claims_table(chosen, runs))
    cov = A.coverage_table(runs)
    if cov is not None:
        tables.insert(0, cov)
    for t in tables:
        t.write(tables_dir)

    shown, notes = _figures(fig_dir, runs, chosen, agg) if figures else ([], [])
    notes += masked_out_notes(runs) + warning_notes(runs)
    datasets, packages = _versions(runs)
    built = (f"A results release: {len(runs)} run directories, all made by icrl-bench {runs[0].code}."
             if release else f"Built {now_utc()} by icrl-bench {package_version()} (git {git_commit() or 'unknown'}) "
                             f"from {len(runs)} run directories under `{Path(runs_dir)}`.")
    lines = ["# icrl-bench report", "", built, "",
             "Runs made with: " + ("; ".join(packages) or "unknown") + ".", "",
             *([f"**Mixed provenance** (built with --allow-mixed): {mixed}. These numbers are not one version's.", ""]
               if mixed else []),
             "Paper values: Tables 1-4 of Quan, Xu & Liu (ICML 2024), shipped as "
             "`icrl_bench/data/reference/*.csv`. Where one method has several runs on a task (e.g. a ξ_r sweep) "
             "the table shows the one the paper's rule picks (safe runs first, then the highest return); "
             "that choice uses the environment.", ""]
    for t in tables:
        lines += [f"## {t.title}", "", f"[Markdown](tables/{t.name}.md) · [CSV](tables/{t.name}.csv)", "",
                  t.markdown, ""]
    lines += ["## Figures", ""] if shown else []
    for caption, p in shown:
        lines += [f"### {caption}", "", f"![{caption}](figures/{p.name})", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["## Data versions", "", markdown_table(["dataset", "sha256"], [[d["id"], f"`{d['sha256']}`"]
                                                                          for d in datasets]), "",
              "## Runs", "", "Every table above reads these runs; the budget is each run's own record.", "",
              markdown_table(["task", "method", "expert", "seeds", "budget", "run directory"], [
                  [r.task, display_method(r.algo), f"{r.expert_fraction:g}", ",".join(map(str, r.seeds)), r.budget,
                   f"`{r.label}`"]
                  for r in sorted(runs, key=lambda r: (task_order(r.task), method_order(r.algo), r.label))]), ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def _figures(fig_dir: Path, runs: list[RunRecord], chosen: dict[tuple[str, float, str], RunRecord], agg: T.Table
             ) -> tuple[list[tuple[str, Path]], list[str]]:
    """Every figure the runs allow, into ``fig_dir``: (caption, file) of each, and the notes."""
    selected = [r for r in chosen.values() if r.expert_fraction == 1.0]
    shown: list[tuple[str, Path]] = []
    notes: list[str] = []
    for family in sorted({F.family(r.task) for r in selected}):
        fam = [r for r in selected if F.family(r.task) == family]
        p = fig_dir / f"roc_{family}.png"
        if F.roc_figure(p, fam):
            shown.append((f"ROC curves of the learned cost, {family} (paper Figure 5)", p))
        p = fig_dir / f"learning_curves_{family}.png"
        if F.learning_curve_figure(p, [r for r in fam if r.algo not in ABLATIONS[1:]]):
            shown.append((f"Learning curves, {family} (paper Figure 7)", p))
        elif family != "gridworld":
            notes.append(f"No learning curves for {family}: no train_log.csv with columns "
                         f"{'/'.join(F.X_COLUMNS)} and {'/'.join(F.RETURN_COLUMNS)}.")
        p = fig_dir / f"support_{family}.png"
        if family != "gridworld" and F.support_per_period_figure(p, fam):
            shown.append((f"Support of the superior distribution per period, {family}", p))
    written, fig8_notes = F.cost_dimension_figures(fig_dir, selected)
    shown += [(f"Learned cost against the constrained feature, {p.stem.split('_', 3)[-1]} (paper Figure 8)", p)
              for p in written]
    notes += fig8_notes
    for p in grid_map_figures(fig_dir, selected):
        caption = "Grid worlds: learned costs (paper Figure 2)" if p.stem == "gridworld_costs" else \
            f"Support of w* and the cost per iteration, {p.stem.rsplit('_', 1)[-1]} (paper Figure 3)"
        shown.append((caption, p))
    p = fig_dir / "transfer.png"
    if F.transfer_figure(p, runs):
        shown.append(("Transfer of the learned cost to the −45° Ant task (paper Figure 4)", p))
    p = fig_dir / "top_cost_images.png"
    if F.top_cost_figure(p, selected):
        shown.append(("The held-out image each cost ranks highest, driving gap constraint (paper Figure 6)", p))
    p = fig_dir / "aggregate_intervals.png"
    if F.aggregate_figure(p, agg):
        shown.append(("Aggregate interval estimates", p))
    return shown, notes
