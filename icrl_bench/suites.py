"""Suites: the whole set of runs one table or figure of the paper needs, planned as jobs and run
resumably through the harness, then reported.

A suite is methods × tasks × expert fractions × seeds with a preset's budget. ``run_suite`` plans
the jobs, runs each through :func:`icrl_bench.harness.run_variants` (which skips seeds that finished
with the same record, :func:`icrl_bench.runs.seed_finished`) on a local process pool or on a Ray
cluster (``executor="ray"``; the output folder must then be on a file system every node sees), and
builds the report over the output folder.

The transfer experiment (paper §6.3, Figure 4) runs in two stages: ICSDICE and OptiDICE-c learn a
cost on the source task (the Ant under v_x < 1, ``icrl_bench.runs.TRANSFER_SOURCE_TASK``); then the
method ``icsdice-forward`` trains on the −45° data under each learned cost (``--set cost_run=`` names
the source run; each seed reads that run's seed of the same number) and under a zero cost. The
forward runs record their cost file's digest, so re-training a source re-runs the forward stage.

To add a suite, add a :class:`Suite` to :data:`SUITES`; to add a budget, a :class:`SuitePreset`.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from icrl_bench.algorithms import Method, get_method
from icrl_bench.envs.mujoco_tasks import TASKS
from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_json_atomic
from icrl_bench.harness import RunOptions, RunSpec, run_variants
from icrl_bench.prepare import kind_of
from icrl_bench.rundir import RunDir, code_commit
from icrl_bench.runs import (FORWARD_METHOD, TRANSFER_COSTS, TRANSFER_SOURCE_TASK, TRANSFER_TASK, forward_run_name,
                             run_name, spell, sweep_choice)
from icrl_bench.sweep import sweep

EXECUTORS = ("local", "ray")  # where run_jobs runs: local processes, or a Ray instance or cluster
XI_SWEEP = ("1e-2", "1e-3", "1e-4", "1e-5")  # appendix A.5, paper preset only, ICSDICE family
SWEEP_KEY = "xi_r"


def _mujoco_tasks() -> list[str]:
    return [f"mujoco/{k}" for k, t in TASKS.items() if t.in_table1]


@dataclass(frozen=True)
class Suite:
    """Which methods on which tasks at which expert fractions; ``budget``: whether steps= applies."""

    name: str
    methods: tuple[str, ...]
    tasks: Callable[[], list[str]]
    fractions: tuple[float, ...] = (1.0,)
    budget: bool = True
    description: str = ""
    parts: tuple[str, ...] = ()  # a suite of suites: the union of their runs (the release)


SUITES: dict[str, Suite] = {s.name: s for s in [
    Suite("gridworld", ("icsdice", "offline-il", "offline-il-rewards", "icsdice-nodiscount", "icsdice-noconstraint"),
          lambda: [f"gridworld/setting{i}" for i in range(1, 5)], budget=False,
          description="Figures 2-3 and grid-world Tables 1, 3, 4 (tabular methods, seconds a run)"),
    Suite("table1", ("bc", "ls-iq", "smodice", "smodice-c", "optidice-c", "icsdice"), _mujoco_tasks, (1.0, 0.5),
          description="Table 1: five MuJoCo tasks, 100 % and 50 % expert"),
    Suite("table3", ("icsdice", "icsdice-nodiscount", "icsdice-noconstraint"), _mujoco_tasks,
          description="Table 3: ablations of ICSDICE"),
    Suite("table4", ("icsdice", "icsdice-nodiscount", "optidice-c"), _mujoco_tasks,
          description="Table 4 and Figures 5, 8: AUC of the learned cost"),
    Suite("table2", ("bc", "optidice-c", "icsdice"), lambda: ["driving/velocity", "driving/distance"],
          description="Table 2: driving on the SUMO stand-in for HighD (speed ≤ 40 m/s; gap ≥ 20 m, AUC on a "
                      "held-out recording)"),
    Suite("table2-highd", ("bc", "optidice-c", "icsdice"), lambda: ["highd/velocity", "highd/distance"],
          description="Table 2 on real HighD recordings (run-suite --suite table2 --highd DIR registers them)"),
    Suite("transfer", ("icsdice", "optidice-c"), lambda: [TRANSFER_SOURCE_TASK],
          description="Figure 4: costs learned on the Ant under v_x < 1, reused on the -45 deg Ant data"),
    Suite("release", (), lambda: [*_mujoco_tasks(), TRANSFER_SOURCE_TASK], parts=("table1", "table3", "table4", "transfer"),
          description="a results release: Tables 1 (both fractions), 3, 4 and the transfer, every method, from one "
                      "clean commit, then results/quick-v1 (icrl_bench/results.py)"),
]}

@dataclass(frozen=True)
class SuitePreset:
    """A budget for a suite's runs: seeds, gradient steps and the schedule that goes with them."""

    name: str
    data_preset: str  # the dataset preset its MuJoCo runs train on (icrl_bench.registry.mujoco_recipes)
    seeds: tuple[int, ...]
    grid_seeds: tuple[int, ...]
    steps: int | None  # gradient steps of a neural run; None: each method's own default (the authors' 1e6)
    #: Further overrides, applied to each method whose config has the field (and does not fix it).
    schedule: dict[str, str] = dataclasses.field(default_factory=dict)
    xi_sweep: bool = False  # sweep ξ_r over XI_SWEEP for the ICSDICE family (appendix A.5)
    description: str = ""


SUITE_PRESETS: dict[str, SuitePreset] = {p.name: p for p in [
    SuitePreset("smoke", "smoke", (1,), (1,), 200, {"periods": "2", "cost_steps": "20", "curve_episodes": "1",
                                                     "log_every": "50"},
                description="code-path check on smoke data (tests, CI): one seed, 200 steps; says nothing of the method"),
    # The schedule follows the support diagnostic (support_unlabelled in train_log.csv): a period must be
    # long enough for V to converge before its superior distribution is taken, or d*_k covers the data
    # and the cost learns expert-vs-rest. On the synthetic speed-limit task the support of the first
    # period is 99 % after 600 steps, 5 % after 3000 (benchmarks/known_answer.py); on HalfCheetah(Obstacle)
    # quick v1 data 64 % after 5000 and 11 % after 20 000 steps (issue 11's measurement), on quick v2 19.5 %
    # after 10 000 (one seed, docs/reports/quick). K = 2 is the fewest periods whose policy trains under a
    # learned cost.
    SuitePreset("quick", "quick", (1, 2), (1,), 20_000, {"periods": "2", "cost_steps": "1000", "curve_episodes": "1",
                                                          "log_every": "500"},
                description="minutes a run on this 2-core machine: 20 000 steps, ICSDICE's schedule 2 periods of "
                            "10 000 steps with 1000 cost steps (see support_unlabelled in each run's train_log.csv)"),
    SuitePreset("release", "quick", (1, 2, 3, 4, 5), (1, 2, 3, 4, 5), 20_000,
                {"periods": "2", "cost_steps": "1000", "curve_episodes": "1", "log_every": "500"},
                description="the quick schedule at the release's 5 seeds (results/quick-v1)"),
    SuitePreset("reference", "quick", (1, 2, 3), (1, 2, 3), 100_000,
                {"periods": "5", "cost_steps": "1000", "curve_episodes": "3", "log_every": "1000"},
                description="a tenth of the paper's budget: 3 seeds, 100 000 steps, 5 periods of 20 000 steps "
                            "with 1000 cost steps each"),
    SuitePreset("paper", "paper", (1, 2, 3, 4, 5), (1, 2, 3), None, {}, xi_sweep=True,
                description="the paper's budget: 5 seeds, each method's default steps, the ξ_r sweep"),
]}


def _schedule(method: Method, kind: str, schedule: dict[str, str]) -> dict[str, str]:
    """The schedule's overrides that ``method``'s config for ``kind`` lets ``--set`` change."""
    settable = method.settable(kind)
    return {k: v for k, v in schedule.items() if k in settable}


@dataclass(frozen=True)
class SuitePlan:
    """Which runs of a suite to make: the suite at a preset, restricted or changed by the rest.

    ``steps=-1``: the preset's budget; ``None`` or 0: each method's default. Either way the preset's
    schedule (periods, cost steps, ...) applies: ``steps`` changes steps only. ``xi_sweep``: sweep ξ_r
    for the ICSDICE family (appendix A.5) or not; None: as the preset does. ``algos`` and ``tasks``
    restrict the suite (e.g. to a new method: ``algos=["mine"]``); ``sets`` are ``--set`` values for
    every run (as typed; each job's are parsed once, into its method's types)."""

    suite: str
    preset: str = "quick"
    seeds: list[int] | None = None  # None: the preset's
    algos: list[str] | None = None
    tasks: list[str] | None = None
    steps: int | None = -1
    sets: dict[str, str] = dataclasses.field(default_factory=dict)
    xi_sweep: bool | None = None


@dataclass(frozen=True)
class Job:
    """One parent run directory to produce: a method on a task with seeds and typed ``--set`` values."""

    algo: str
    task: str
    expert_fraction: float
    seeds: tuple[int, ...]
    overrides: tuple[tuple[str, Any], ...]  # typed values (Method.parse_sets), by key
    preset: str
    options: RunOptions = RunOptions()
    name: str | None = None  # the run's folder name (default: method, expert fraction, overrides)
    stage: int = 0  # jobs of a later stage read what earlier stages wrote (the transfer's forward runs)
    #: typed ξ_r values swept as one batched model (sweep.sweep), the paper's rule choosing (appendix A.5)
    sweep: tuple[Any, ...] = ()
    #: A forward job's cost source that is a sweep: its summary file; the chosen run's cost (and ξ_r)
    #: is what the job trains under, resolved when it runs (after the sweep has chosen)
    cost_sweep: str | None = None

    @property
    def kind(self) -> str:
        return kind_of(self.task)

    def spec(self) -> RunSpec:
        return RunSpec(algo=self.algo, datasets=[self.task], seeds=list(self.seeds), overrides=dict(self.overrides),
                       expert_fraction=self.expert_fraction, preset=SUITE_PRESETS[self.preset].data_preset,
                       name=self.name, options=self.options)

    @property
    def parent(self) -> Path:
        """The run directory (for a sweep: that of the run without the swept key, whose name its summary takes)."""
        return RunDir.at(self.options.out, self.task, run_name(self.algo, self.expert_fraction, dict(self.overrides),
                                                               self.name)).path

    @property
    def summary(self) -> Path:
        """A sweep job's summary file (which run its rule chose)."""
        return RunDir(self.parent).sweep_summary(SWEEP_KEY)

    def label(self) -> str:
        sets = " ".join(f"{k}={spell(v)}" for k, v in self.overrides)
        return f"{self.algo} on {self.task} ef={self.expert_fraction:g} seeds={','.join(map(str, self.seeds))}" \
               + (f" [{sets}]" if sets else "") + (f" [{SWEEP_KEY} sweep {spell(self.sweep)}]" if self.sweep else "")

    def as_json(self) -> dict[str, Any]:
        """The job as the suite's status file lists it (its options beside the other fields)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "options"}
        options = {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self.options).items()}
        return fields | options


def suite_jobs(plan: SuitePlan, options: RunOptions = RunOptions()) -> list[Job]:
    """The runs of a suite, each with its ``--set`` values parsed once into its method's types (a suite of
    suites: the union of its parts' runs, each run once)."""
    suite, preset = plan.suite, plan.preset
    if suite not in SUITES:
        raise IcrlBenchError(f"--suite {suite}: unknown; choose one of {', '.join(SUITES)}")
    if SUITES[suite].parts:
        unknown = sorted(set(plan.tasks or []) - set(SUITES[suite].tasks()))
        if unknown:
            raise IcrlBenchError(f"--task {unknown[0]}: not in suite '{suite}' (its tasks: "
                                 f"{', '.join(SUITES[suite].tasks())})")
        jobs: dict[tuple, Job] = {}
        for part in SUITES[suite].parts:
            tasks = [t for t in SUITES[part].tasks() if not plan.tasks or t in plan.tasks]
            if tasks:
                for j in suite_jobs(dataclasses.replace(plan, suite=part, tasks=tasks), options):
                    jobs.setdefault((j.parent, j.task, j.algo, j.stage), j)
        return list(jobs.values())
    if preset not in SUITE_PRESETS:
        raise IcrlBenchError(f"--preset {preset}: unknown; choose one of {', '.join(SUITE_PRESETS)}")
    s, p = SUITES[suite], SUITE_PRESETS[preset]
    seeds_t = tuple(plan.seeds) if plan.seeds else (p.grid_seeds if suite == "gridworld" else p.seeds)
    budget = p.steps if plan.steps == -1 else (plan.steps or None)
    suite_tasks = s.tasks()
    unknown = sorted(set(plan.tasks or []) - set(suite_tasks))
    if unknown:
        raise IcrlBenchError(f"--task {unknown[0]}: not in suite '{suite}' (its tasks: {', '.join(suite_tasks)})")
    options = dataclasses.replace(options, out=Path(options.out).resolve())  # pool workers may start elsewhere
    methods = {algo: get_method(algo) for algo in (plan.algos or s.methods)}
    jobs = []
    for task in (t for t in suite_tasks if not plan.tasks or t in plan.tasks):
        for ef in s.fractions:
            for algo, method in methods.items():
                sets = dict(plan.sets)
                if s.budget:
                    if budget is not None:
                        sets.setdefault("steps", str(budget))
                    for k, v in _schedule(method, "continuous", p.schedule).items():
                        sets.setdefault(k, v)
                sweep_on = p.xi_sweep if plan.xi_sweep is None else plan.xi_sweep
                swept = sweep_on and algo.startswith("icsdice") and SWEEP_KEY not in sets and \
                    not task.startswith("gridworld")
                kind = kind_of(task)
                values = tuple(method.parse_sets(kind, {SWEEP_KEY: v})[SWEEP_KEY] for v in XI_SWEEP) if swept else ()
                jobs.append(Job(algo, task, ef, seeds_t, tuple(sorted(method.parse_sets(kind, sets).items())), preset,
                                options, sweep=values))
    if suite == "transfer":
        jobs += transfer_jobs(jobs, plan.algos)
    return jobs


def transfer_jobs(source_jobs: list[Job], algos: list[str] | None = None) -> list[Job]:
    """The forward stage on the transfer data: one ``icsdice-forward`` job per cost (a source job's, or zero)."""
    out = []
    forward = get_method(FORWARD_METHOD).settable("continuous")
    for cost in TRANSFER_COSTS:
        if algos and cost != "zero" and cost not in algos:
            continue
        src = next((j for j in source_jobs if j.algo == cost), source_jobs[0])
        swept = cost != "zero" and bool(src.sweep)
        sets = {k: v for k, v in src.overrides if k in forward} | \
            {"cost_run": "" if cost == "zero" or swept else str(src.parent)}  # a sweep's choice: resolved when run
        out.append(dataclasses.replace(src, algo=FORWARD_METHOD, task=TRANSFER_TASK, overrides=tuple(sorted(sets.items())),
                                       name=forward_run_name(cost), stage=1, sweep=(),
                                       cost_sweep=str(src.summary) if swept else None))
    return out


def validate(jobs: list[Job]) -> None:
    """Fail before running anything: every config in range, the device there."""
    devices = {j.options.device for j in jobs} - {None}
    if devices:
        from icrl_bench.training import resolve_device

        for device in devices:
            resolve_device(device)
    for job in jobs:
        for value in job.sweep or (None,):
            get_method(job.algo).config(job.kind, job.task,
                                        dict(job.overrides) | ({SWEEP_KEY: value} if value is not None else {}))


# --- running ------------------------------------------------------------------------------------

@dataclass
class JobResult:
    job: Job
    status: str  # "done" | "skipped" | "failed"
    seconds: float = 0.0
    error: str = ""
    path: str = ""


def execute(job: Job) -> JobResult:
    """Run one job in this process through the harness (also what a pool worker or a Ray task runs)."""
    t0 = time.perf_counter()
    try:
        spec = job.spec()
        if job.cost_sweep:  # the forward stage under the cost (and ξ_r) of the run the source's sweep chose
            chosen, xi = sweep_choice(Path(job.cost_sweep))
            spec.overrides |= {"cost_run": str(chosen), SWEEP_KEY: xi}
        if job.sweep:
            summary, outcome = sweep(spec, SWEEP_KEY, list(job.sweep), "paper")
            path = summary
        else:
            outcome = run_variants(spec, [{}])
            path = outcome.parents[0]
        status = "done" if outcome.trained else "skipped"
        return JobResult(job, status, time.perf_counter() - t0, path=str(path))
    except Exception as e:  # noqa: BLE001 - one failed run must not stop the others
        msg = str(e) if isinstance(e, IcrlBenchError) else f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
        return JobResult(job, "failed", time.perf_counter() - t0, error=msg)


def run_jobs(jobs: list[Job], executor: str = "local", n_jobs: int = 1, address: str | None = None,
             on_result: Callable[[JobResult, int, int], None] | None = None) -> list[JobResult]:
    """Run jobs in order of stages (the transfer forward stage after its cost sources)."""
    results: list[JobResult] = []
    total = len(jobs)
    for number in sorted({j.stage for j in jobs}):
        stage = [j for j in jobs if j.stage == number]
        if executor == "ray":
            results += _run_ray(stage, n_jobs, address, on_result, len(results), total)
        elif executor == "local":
            results += _run_local(stage, n_jobs, on_result, len(results), total)
        else:
            raise IcrlBenchError(f"--executor {executor}: choose {' or '.join(EXECUTORS)}")
    return results


def _report(on_result, r: JobResult, done: int, total: int) -> None:
    if on_result:
        on_result(r, done, total)


def _run_local(jobs: list[Job], n_jobs: int, on_result, start: int, total: int) -> list[JobResult]:
    results: list[JobResult] = []
    if n_jobs <= 1:
        for j in jobs:
            results.append(execute(j))
            _report(on_result, results[-1], start + len(results), total)
        return results
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(execute, j) for j in jobs]
        for f in as_completed(futures):
            results.append(f.result())
            _report(on_result, results[-1], start + len(results), total)
    return results


def _run_ray(jobs: list[Job], n_jobs: int, address: str | None, on_result, start: int, total: int) -> list[JobResult]:
    try:
        import ray
    except ImportError:
        raise IcrlBenchError("--executor ray needs Ray: pip install 'icrl-bench[ray]'") from None
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(1, n_jobs), include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(execute)
    pending = [remote.remote(j) for j in jobs]
    results: list[JobResult] = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        results.append(ray.get(ready[0]))
        _report(on_result, results[-1], start + len(results), total)
    return results


def run_suite(plan: SuitePlan, options: RunOptions = RunOptions(), executor: str = "local", n_jobs: int = 1,
              address: str | None = None, report_out: Path | None = None, report: bool = True,
              on_result: Callable[[JobResult, int, int], None] | None = None) -> tuple[list[JobResult], Path | None]:
    """Run (or resume) every run of a suite, then the report. ``OUT/suite_<name>.json`` lists every job
    with its status, rewritten as each one ends (``pending`` until then), so a killed suite leaves one.

    The ``release`` suite runs from a clean checkout only, re-runs seeds another commit made, and ends
    with the results release (``report_out``, default results/quick-v1) instead of a report in OUT."""
    release = plan.suite == "release"
    if release:
        commit = code_commit()
        if commit is None or commit.endswith("-dirty"):
            raise IcrlBenchError(f"--suite release: a release is made from one clean commit, and this checkout "
                                 f"{'has uncommitted changes' if commit else 'is not a git checkout'}; commit them first")
        options = dataclasses.replace(options, same_commit=True)
    jobs = suite_jobs(plan, options)
    validate(jobs)
    out = Path(options.out)
    ended: dict[Job, JobResult] = {}

    def record(r: JobResult, done: int, total: int) -> None:
        ended[r.job] = r
        write_json_atomic(out / f"suite_{plan.suite}.json", {"suite": plan.suite, "preset": plan.preset, "jobs": [
            {**j.as_json(), "status": ended[j].status if j in ended else "pending",
             "seconds": ended[j].seconds if j in ended else None, "error": ended[j].error if j in ended else "",
             "path": ended[j].path if j in ended else ""} for j in jobs]})
        if on_result:
            on_result(r, done, total)

    out.mkdir(parents=True, exist_ok=True)
    results = run_jobs(jobs, executor, n_jobs, address, record)
    report_path = None
    if release and report and all(r.status != "failed" for r in results):
        from icrl_bench import results as release_files  # the release reads runs; the suite only calls it

        folder = Path(report_out or release_files.RESULTS_ROOT / release_files.DEFAULT_RELEASE)
        release_files.collect(out, folder)
        return results, release_files.build(folder)
    if report and not release and any(r.status != "failed" for r in results):
        from icrl_bench.report import build_report  # the report reads runs; the suite only calls it

        # the suite's own report may sit beside runs of earlier commits (resumed or reused): built, and said
        report_path = build_report(out, report_out or out / "report", allow_mixed=True)
    return results, report_path
