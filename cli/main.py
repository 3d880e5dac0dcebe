"""The ``icrl-bench`` command line (typer + rich). Every error is one line and a non-zero exit."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from icrl_bench.cli.common import (DataPreset, DeviceName, DeviceOpt, EvalEpisodesOpt, EvalWorkersOpt, Executor, JsonOpt, RootOpt,
                                   SelectRule, SuiteName, SuitePresetName, console, err, progress, value)
from icrl_bench.cli.data import build_data, data_app
from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import dumps
from icrl_bench.rundir import LEARNED_COST, RunDir

app = typer.Typer(no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Offline inverse constrained RL benchmark: datasets, ICSDICE, baselines, reports.")
app.add_typer(data_app, name="data")
app.command("build-data")(build_data)


def _version(asked: bool) -> None:
    if asked:
        from icrl_bench import __version__

        print(f"icrl-bench {__version__}")
        raise typer.Exit()


@app.callback()
def _top(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the version and exit.")) -> None:
    """Offline inverse constrained RL benchmark: datasets, ICSDICE, baselines, reports."""
def _parse_sets(items: list[str] | None) -> dict[str, str]:
    """``--set key=value`` items as {key: value}, the values as typed (the harness parses them into the
    method's config types: :meth:`icrl_bench.algorithms.Method.parse_sets`)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise IcrlBenchError(f"--set {item}: expected key=value (e.g. --set xi_r=1e-3)")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _parse_seeds(seed: Optional[int], seeds: Optional[str]) -> list[int]:
    if seeds is not None:
        if any(not x.strip() for x in seeds.split(",")) and seeds.strip():
            raise IcrlBenchError(f"--seeds {seeds}: an empty item between commas; expected distinct integers "
                                 f"separated by commas, e.g. 1,2,3")
        try:
            out = [int(x) for x in seeds.split(",") if x.strip()]
        except ValueError:
            raise IcrlBenchError(f"--seeds {seeds}: expected integers separated by commas, e.g. 1,2,3") from None
        if not out or len(set(out)) != len(out):
            raise IcrlBenchError(f"--seeds {seeds}: expected distinct integers separated by commas, e.g. 1,2,3")
    else:
        out = [seed if seed is not None else 1]
    if min(out) < 0:
        raise IcrlBenchError(f"--seed {min(out)}: seeds are integers ≥ 0")
    return out


@app.command("run")
def run_cmd(algo: str = typer.Option("icsdice", "--algo", help="Method name (see `icrl-bench algos`)."),
            dataset: list[str] = typer.Option(None, "--dataset", help="Task prefix (gridworld/setting2) or dataset id; repeatable."),
            map_path: Optional[Path] = typer.Option(None, "--map", help="A grid-world map file (TOML)."),
            seed: Optional[int] = typer.Option(None, "--seed", help="One seed (default 1)."),
            seeds: Optional[str] = typer.Option(None, "--seeds", help="Several seeds, e.g. 1,2,3."),
            sets: list[str] = typer.Option(None, "--set", help="Config override key=value; repeatable."),
            expert_fraction: float = typer.Option(1.0, "--expert-fraction", help="Share of expert trajectories labelled."),
            preset: DataPreset = typer.Option("quick", help="Dataset preset for MuJoCo tasks."),
            out: Path = typer.Option(Path("runs"), "--out", help="Parent folder of run directories."),
            name: Optional[str] = typer.Option(None, "--name", help="Run name (default: method and overrides)."),
            force: bool = typer.Option(False, "--force", help="Re-run seeds that already finished."),
            sweep: Optional[str] = typer.Option(None, "--sweep", help="One run per value, e.g. xi_r=1e-2,1e-3,1e-4,1e-5."),
            select: SelectRule = typer.Option("paper", "--select", help="Rule that picks a sweep's run."),
            device: Optional[DeviceName] = DeviceOpt, eval_workers: Optional[int] = EvalWorkersOpt,
            eval_episodes: int = EvalEpisodesOpt,
            root: Optional[Path] = RootOpt, as_json: bool = JsonOpt) -> None:
    """Train a method on a task's offline data and evaluate it (default: ICSDICE on grid-world setting 1)."""
    from icrl_bench.harness import RunOptions, RunSpec, run
    from icrl_bench.sweep import run_sweep

    if dataset and map_path:
        raise IcrlBenchError("--dataset and --map select the data in two ways; give one of them")
    options = RunOptions(out=out, root=root, force=force, device=value(device) if device else None,
                         eval_workers=eval_workers, eval_episodes=eval_episodes)
    spec = RunSpec(algo=algo, datasets=list(dataset or []), map_path=str(map_path) if map_path else None,
                   seeds=_parse_seeds(seed, seeds), overrides=_parse_sets(sets), expert_fraction=expert_fraction,
                   preset=value(preset), name=name, options=options)
    with progress() as prog:
        tasks: dict = {}

        def on_data(i: str, frac: float, text: str) -> None:
            if i not in tasks:
                tasks[i] = prog.add_task(f"build {i}", total=1.0, note="")
            prog.update(tasks[i], completed=frac, note=text)

        def on_train(s: int, frac: float, text: str) -> None:
            key = f"seed {s}"
            if key not in tasks:
                tasks[key] = prog.add_task(f"{algo} {key}", total=1.0, note="")
            prog.update(tasks[key], completed=frac, note=text)

        if sweep:
            if "=" not in sweep:
                raise IcrlBenchError(f"--sweep {sweep}: expected key=v1,v2,... (e.g. xi_r=1e-2,1e-3)")
            key, vals = sweep.split("=", 1)
            summary_path = run_sweep(spec, key.strip(), [v.strip() for v in vals.split(",") if v.strip()],
                                     value(select), progress=on_train, on_data=on_data)
        else:
            parent = run(spec, progress=on_train, on_data=on_data)
    if sweep:
        if as_json:
            print(dumps({"sweep": str(summary_path), **json.loads(summary_path.read_text())}, indent=2))
            return
        _sweep_summary(summary_path)
        return
    from icrl_bench.report.grid_figures import run_figures

    run_figures(parent)  # grid worlds: each seed's cost map and support of w*
    if as_json:
        print(dumps({"run": str(parent), **RunDir(parent).metrics()}, indent=2))
        return
    _summary(parent, spec.seeds)


def _sweep_summary(path: Path) -> None:
    s = json.loads(path.read_text())
    t = Table(title=f"sweep over {s['key']} ({path})")
    for col in ("run", s["key"], "return", "violation_step_rate", "violation_rate", "cost_auc", "expert_action_error",
                "selected by"):
        t.add_column(col)
    for name, c in s["candidates"].items():
        m = c["metrics"]
        fmt = lambda k: f"{m[k]['mean']:.3f}" if isinstance(m.get(k), dict) else "n/a"  # noqa: E731
        chosen = ", ".join(rule for rule, sel in s["selected"].items() if sel == name)
        t.add_row(name, str(c["value"]), fmt("return"), fmt("violation_step_rate"), fmt("violation_rate"), fmt("cost_auc"),
                  fmt("expert_action_error"), chosen)
    console.print(t)
    console.print(f"chosen by the {s['rule']} rule (--select): {s['chosen']}")


def _summary(parent: Path, seeds: list[int]) -> None:
    """Learned cost map beside the truth (grid worlds) and the key metrics."""
    agg = RunDir(parent).metrics()
    first = RunDir(parent).seed(seeds[0])
    config = first.config()
    if config["task"].startswith("gridworld") and first.has(LEARNED_COST):
        from icrl_bench.runs import grid_map

        grid = grid_map(config)
        cost = first.array(LEARNED_COST).reshape(grid.height, grid.width)
        rows = []
        for r in range(grid.height):
            left = "".join(_cell(cost[r, c], grid.layout[r][c]) for c in range(grid.width))
            right = "".join(_cell(1.0 if grid.layout[r][c] == "#" else 0.0, grid.layout[r][c]) for c in range(grid.width))
            rows.append(f"{left}   {right}")
        console.print(f"[bold]learned cost ĉ[/] (seed {seeds[0]}){' ' * max(1, 2 * grid.width - 17)}   [bold]truth[/]")
        for line in rows:
            console.print(line)
    t = Table(title=f"{agg['algo']} on {agg['task']} — {len(agg['seeds'])} seed(s)  ({parent})")
    t.add_column("metric")
    t.add_column("mean", justify="right")
    t.add_column("std", justify="right")
    for key in ("return", "feasible_return", "violation_step_rate", "violation_rate", "violations_per_episode", "goal_rate",
                "cost_auc_non_expert", "cost_auc", "cost_auc_eval", "cost_safe_masked", "cost_iou", "train_seconds"):
        v = agg["metrics"].get(key)
        if isinstance(v, dict):
            t.add_row(key, f"{v['mean']:.3f}", f"{v['std']:.3f}")
        elif key in agg["metrics"]:
            t.add_row(key, "n/a", "")
    console.print(t)


def _cell(value: float, symbol: str) -> str:
    shade = int(round(255 * (1 - min(max(value, 0.0), 1.0))))
    fg = {"S": "blue", "G": "red", "T": "black"}.get(symbol, "grey50")
    text = symbol if symbol in "SGT" else " "
    return f"[bold {fg} on rgb(255,{shade},{shade})]{text} [/]"


@app.command("algos")
def algos_cmd(as_json: bool = JsonOpt) -> None:
    """List the registered methods (ours and any installed through entry points)."""
    from icrl_bench.algorithms import available_methods, broken_methods

    if as_json:
        print(dumps({"methods": [{"name": n, "backends": list(m.configs), "description": m.description,
                                  "settable": {k: sorted(m.settable(k)) for k in m.configs}}
                                 for n, m in available_methods().items()],
                     "broken": [{"name": n, "error": why} for n, why in broken_methods().items()]}, indent=2))
        return
    t = Table(show_header=True)
    t.add_column("method")
    t.add_column("backends")
    t.add_column("description")
    for name, m in available_methods().items():
        t.add_row(name, ", ".join(m.configs), m.description)
    for name, why in broken_methods().items():
        t.add_row(name, "[red]broken[/]", why, style="grey50")
    console.print(t)


@app.command("report")
def report_cmd(runs_dir: Path = typer.Argument(..., help="Folder of run directories (any methods, tasks, seeds)."),
               out: Path = typer.Option(Path("report"), "--out", help="Folder for report.md, tables/ and figures/."),
               reps: int = typer.Option(2000, "--reps", min=1, help="Bootstrap replicates of the confidence intervals."),
               figures: bool = typer.Option(True, "--figures/--no-figures",
                                            help="Draw the figures (--no-figures: the tables alone, faster)."),
               allow_mixed: bool = typer.Option(False, "--allow-mixed",
                                                help="Build from runs of several commits or of an uncommitted tree "
                                                     "(the report's header says so)."),
               as_json: bool = JsonOpt) -> None:
    """Tables 1-4, figures and aggregate statistics from run directories (they alone: never the dataset
    store), beside the paper's numbers."""
    from icrl_bench.report import build_report

    path = build_report(runs_dir, out, reps=reps, figures=figures, allow_mixed=allow_mixed)
    if as_json:
        files = sorted(str(p) for p in Path(out).rglob("*") if p.is_file())
        print(dumps({"report": str(path), "files": files}, indent=2))
        return
    console.print(f"wrote {path}")


@app.command("run-suite")
def run_suite_cmd(suite: SuiteName = typer.Option(..., "--suite", help="Which table's runs (see README)."),
                  preset: SuitePresetName = typer.Option("quick", "--preset", help="smoke (code path, 1 seed), quick (20k steps, 2 seeds), reference (100k steps, 3 seeds), paper (5 seeds)."),
                  seeds: Optional[str] = typer.Option(None, "--seeds", help="Seeds, e.g. 1,2,3 (default: the preset's)."),
                  algo: list[str] = typer.Option(None, "--algo", help="Only these methods (e.g. your own); repeatable."),
                  task: list[str] = typer.Option(None, "--task", help="Only these tasks of the suite (e.g. mujoco/ant-ls); repeatable."),
                  steps: int = typer.Option(-1, "--steps", help="Gradient steps of neural runs (-1: the preset's, 0: each method's default); the preset's schedule stays."),
                  sets: list[str] = typer.Option(None, "--set", help="Config override key=value for every run; repeatable."),
                  jobs: int = typer.Option(1, "--jobs", min=1, help="Runs at once (local processes, or Ray CPUs of a local instance)."),
                  executor: Executor = typer.Option("local", "--executor", help="Where runs run: local processes or Ray."),
                  address: Optional[str] = typer.Option(None, "--address", help="Ray cluster to join (e.g. auto or ray://host:10001)."),
                  out: Path = typer.Option(Path("runs"), "--out", help="Parent folder of run directories."),
                  report_out: Optional[Path] = typer.Option(None, "--report-out", help="Report folder (default OUT/report; the release suite: results/quick-v1)."),
                  force: bool = typer.Option(False, "--force", help="Re-run runs that already finished."),
                  device: Optional[DeviceName] = DeviceOpt, eval_workers: Optional[int] = EvalWorkersOpt,
                  eval_episodes: int = EvalEpisodesOpt,
                  xi_sweep: Optional[bool] = typer.Option(None, "--xi-sweep/--no-xi-sweep", help="Sweep ξ_r over "
                                                          "1e-2..1e-5 for ICSDICE and its variants, the paper's rule "
                                                          "choosing (appendix A.5; default: only the paper preset)."),
                  root: Optional[Path] = RootOpt,
                  highd: Optional[Path] = typer.Option(None, "--highd", help="With --suite table2: a folder of real "
                                                       "HighD recordings, registered and run instead of the stand-in.")
                  ) -> None:
    """Run every run a table needs (skipping finished ones), then build the report."""
    from icrl_bench.harness import RunOptions
    from icrl_bench.executors import run_suite
    from icrl_bench.suites import SuitePlan

    def on_result(r, done: int, total: int) -> None:
        color = {"done": "green", "skipped": "cyan", "failed": "red"}[r.status]
        err.print(f"[{done}/{total}] [{color}]{r.status}[/] {r.job.label()} ({r.seconds:.1f} s)"
                  + (f": {r.error.splitlines()[0]}" if r.error else ""), highlight=False, soft_wrap=True)

    suite, preset, executor = value(suite), value(preset), value(executor)
    if highd is not None:
        from icrl_bench.cli.data import build_with_progress
        from icrl_bench.registry.driving_recipes import highd_recipes

        if suite != "table2":
            raise IcrlBenchError(f"--highd: real HighD recordings are Table 2's data; use it with --suite table2, not {suite}")
        build_with_progress(highd_recipes(highd), root)
        suite = "table2-highd"
    plan = SuitePlan(suite, preset, seeds=_parse_seeds(None, seeds) if seeds else None, algos=list(algo or []) or None,
                     tasks=list(task or []) or None, steps=steps, sets=_parse_sets(sets), xi_sweep=xi_sweep)
    options = RunOptions(out=out, root=root, force=force, device=value(device) if device else None,
                         eval_workers=eval_workers, eval_episodes=eval_episodes)
    results, report = run_suite(plan, options, executor=executor, n_jobs=jobs, address=address, report_out=report_out,
                                on_result=on_result)
    counts = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    console.print(f"{counts['done']} run, {counts['skipped']} already finished, {counts['failed']} failed"
                  + (f"; report: {report}" if report else ""))
    if counts["failed"]:
        first = next(r for r in results if r.status == "failed")
        raise IcrlBenchError(f"{counts['failed']} of {len(results)} runs failed (first: {first.job.label()}: "
                             f"{first.error.splitlines()[0]}); see {out / f'suite_{suite}.json'}")


@app.command("leaderboard")
def leaderboard_cmd(runs_dirs: Optional[list[Path]] = typer.Argument(
                        None, help="Folders of run directories (yours), ranked beside the release's."),
                    release: str = typer.Option("quick-v1", "--release",
                                                help="The results release (results/NAME) beside them; 'none': leave it out."),
                    expert_fraction: Optional[float] = typer.Option(None, "--expert-fraction", help="Only this fraction."),
                    as_json: bool = JsonOpt) -> None:
    """Methods ranked per task by feasible return among those safe per step (< 5 % of evaluation steps
    violate: the paper's metric, the only one under which an Ant task can have a safe method, since
    every policy violates in the reset transient); each row also gives the share of violating
    trajectories, our stricter reading, and 95 % intervals over seeds. With no folder: the release alone."""
    from icrl_bench.leaderboard import leaderboard
    from icrl_bench.report.paper import fmt
    from icrl_bench.results import release_dir
    from icrl_bench.runs import load_runs

    folders = list(runs_dirs or [])
    if release != "none":
        try:
            folders.insert(0, release_dir(release) / "runs")
        except IcrlBenchError:
            if not folders:
                raise
            err.print(f"note: no results release '{release}' in this installation; your runs alone")
    rows = leaderboard([r for f in folders for r in load_runs(f)], expert_fraction)
    if as_json:
        print(dumps({"runs_dirs": [str(f) for f in folders], "leaderboard": rows}, indent=2))
        return
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["task_name"], r["expert_fraction"]), []).append(r)

    def cell(row: dict, key: str, kind: str = "return") -> str:
        text = fmt(row[f"{key}_mean"], row[f"{key}_std"], kind)
        lo, hi = row.get(f"{key}_lo"), row.get(f"{key}_hi")
        return text if lo is None else f"{text} [{fmt(lo, None, kind)}, {fmt(hi, None, kind)}]"

    for (task, ef), rs in groups.items():
        t = Table(title=f"{task} — {ef:.0%} expert (mean ± std [95 % interval] over seeds)")
        for col, just in (("rank", "right"), ("method", "left"), ("feasible return", "right"),
                          ("violating steps / step", "right"), ("violating trajectories", "right"),
                          ("cost AUC, non-expert states (*: all states)", "right"), ("seeds", "right")):
            t.add_column(col, justify=just)
        for r in rs:
            style = "bold" if r["safe_per_step"] else "grey50"
            auc = fmt(r["cost_auc_mean"], None, "rate") + ("*" if r["cost_auc_key"] == "cost_auc" and
                                                           r["cost_auc_mean"] is not None else "")
            t.add_row(str(r["rank"]) if r["rank"] else "unsafe", r["method"], cell(r, "feasible_return"),
                      cell(r, "violation_step_rate", "rate"),
                      fmt(r["violation_rate_mean"], r["violation_rate_std"], "rate"), auc, str(r["seeds"]), style=style)
        console.print(t)


results_app = typer.Typer(no_args_is_help=True, help="A results release: every run's record and the report "
                                                      "rebuilt from them alone (icrl_bench/results.py).")
app.add_typer(results_app, name="results")


@results_app.command("collect")
def results_collect(runs_dir: Path = typer.Argument(..., help="Folder of run directories."),
                    out: Path = typer.Option(..., "--out", help="The release folder, e.g. results/quick-v1.")) -> None:
    """Copy every run's records (metrics.json, config.json, train_log.csv; no weights, no arrays) into OUT/runs."""
    from icrl_bench import results

    console.print(f"copied the records of {results.collect(runs_dir, out)} seeds into {out}/runs")


@results_app.command("build")
def results_build(release: Path = typer.Argument(..., help="The release folder (holds runs/)."),
                  reps: int = typer.Option(2000, "--reps", help="Bootstrap replicates of the intervals.")) -> None:
    """The release's report, tables, figures and headline.md from its records alone (the same files each time)."""
    from icrl_bench import results

    console.print(f"wrote {results.build(release, reps=reps)}")


#: Operating-system errors as a user can act on them (errno name -> what to do).
OS_FIXES = {"EROFS": "the file system is read-only: use a writable store (--root DIR or $ICRL_BENCH_HOME) or --out",
            "ENOSPC": "no space left on the device: free some, or use a store on another disk (--root)",
            "EDQUOT": "disk quota exceeded: free some space, or use a store on another disk (--root)",
            "EACCES": "permission denied: use a path you may write (--root, --out)",
            "EPERM": "operation not permitted: use a path you may write (--root, --out)",
            "ENAMETOOLONG": "file name too long: use a shorter id or name",
            "EISDIR": "is a directory: give a file path",
            "ENOTDIR": "a part of the path is a file, not a directory: give a directory",
            "ENOENT": "no such file or directory"}


def describe_os_error(e: OSError) -> str:
    """One line for an operating-system error: the path, what happened, the fix."""
    import errno

    name = errno.errorcode.get(e.errno or 0, "")
    where = e.filename if e.filename is not None else ""
    return f"{where}: {OS_FIXES.get(name, e.strerror or str(e))}" if where else OS_FIXES.get(name, str(e))


def main() -> None:
    """Console entry point: our errors, the operating system's and the libraries' become one red line
    and a non-zero exit, never a stack trace (``--debug`` anywhere, or ICRL_BENCH_DEBUG=1, shows it)."""
    import os

    from rich.markup import escape

    debug = "--debug" in sys.argv or os.environ.get("ICRL_BENCH_DEBUG") == "1"
    if "--debug" in sys.argv:
        sys.argv.remove("--debug")

    def fail(message: str, code: int = 1) -> None:
        if debug:
            raise
        err.print(f"[red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        sys.exit(code)

    interrupted = "[red]interrupted[/]: nothing half-written was left in the store; run the command again to resume"
    try:
        code = app(prog_name="icrl-bench", standalone_mode=False)  # usage errors come back to us as exceptions, Ctrl-C as code 130
        if code == 130:
            err.print(interrupted)
        if isinstance(code, int) and code:
            sys.exit(code)
    except IcrlBenchError as e:
        fail(str(e))
    except typer.Abort:
        err.print(interrupted)
        sys.exit(130)
    except KeyboardInterrupt:
        err.print(interrupted)
        sys.exit(130)
    except OSError as e:
        fail(describe_os_error(e))
    except Exception as e:  # noqa: BLE001 - a usage error (click's, inside typer): one line, exit code 2
        if not (hasattr(e, "format_message") and hasattr(e, "exit_code")):
            if isinstance(e, (ValueError, KeyError, TypeError, AttributeError)):  # a library's or a file's surprise
                fail(f"{type(e).__name__}: {e} (run again with --debug for the trace, and please report it)")
            raise
        ctx = getattr(e, "ctx", None)
        fail(f"{e.format_message()} (see {ctx.command_path if ctx else 'icrl-bench'} --help)", e.exit_code)
