"""Suites: the whole set of runs one table or figure of the paper needs, planned as jobs (running them
is :mod:`icrl_bench.executors`'s ``run_suite``).

A suite is methods × tasks × expert fractions × seeds with a preset's budget; :func:`suite_jobs` plans
its jobs, each a call of :func:`icrl_bench.harness.run_variants`.

The transfer experiment (paper §6.3, Figure 4) runs in two stages: ICSDICE and OptiDICE-c learn a
cost on the source task (the Ant under v_x < 1, ``icrl_bench.runs.TRANSFER_SOURCE_TASK``); then the
method ``icsdice-forward`` trains on the −45° data under each learned cost (``--set cost_run=`` names
the source run; each seed reads that run's seed of the same number) and under a zero cost. The
forward runs record their cost file's digest, so re-training a source re-runs the forward stage.

To add a suite, add a :class:`Suite` to :data:`SUITES`; to add a budget, a :class:`SuitePreset`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from icrl_bench.algorithms import Method, get_method
from icrl_bench.envs.mujoco_tasks import TASKS
from icrl_bench.errors import IcrlBenchError
from icrl_bench.harness import RunOptions, RunSpec
from icrl_bench.prepare import kind_of
from icrl_bench.rundir import RunDir
from icrl_bench.runs import (FORWARD_METHOD, TRANSFER_COSTS, TRANSFER_SOURCE_TASK, TRANSFER_TASK, forward_run_name,
                             run_name, spell)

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
        jobs: dict[tuple[Path, int], Job] = {}
        for part in SUITES[suite].parts:
            tasks = [t for t in SUITES[part].tasks() if not plan.tasks or t in plan.tasks]
            if tasks:
                for j in suite_jobs(dataclasses.replace(plan, suite=part, tasks=tasks), options):
                    jobs.setdefault((j.parent, j.stage), j)  # the folder names the task, method and variant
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
