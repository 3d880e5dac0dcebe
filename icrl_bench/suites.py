"""Suites: the whole set of runs one table or figure of the paper needs, run resumably, then reported.

A suite is methods × tasks × expert fractions × seeds with a preset budget. ``run_suite`` skips runs
whose seeds all finished (resumable), runs the rest on a local process pool or on a Ray cluster
(``executor="ray"``; the output folder must then be on a file system every node sees), and builds the
report over the output folder.

The transfer experiment (paper §6.3, Figure 4) runs in two stages: ICSDICE and OptiDICE-c learn a
cost on the Ant under the transfer task's own limit v_x < 1 (``mujoco/ant-speed1``, A.3; Ant(LS)'s
limit is 0.5); then the forward stage of ICSDICE trains on the −45° transfer data under each
learned cost and under a zero cost. The cost contract (what a cost-source run must leave):

* ``seed_<n>/cost.pt``: the cost network in the format of ``icrl_bench.icsdice.neural.save_cost``
  (``{"obs_dim", "hidden", "state"}``), read back by ``icrl_bench.icsdice.neural.load_cost`` as a
  function ĉ(s') of *normalised* observations, torch (N, d) -> (N,) in [0, 1];
* ``seed_<n>/config.json`` ``normalizer``: ``{"mean", "std"}`` of that normalisation (the harness
  writes it).

Each forward-stage seed records where its cost came from in its ``config.json``; a forward run
whose source task is not :data:`TRANSFER_SOURCE_TASK` counts as unfinished and is run again.

The forward stage is :func:`forward_stage`, one small function over
``icrl_bench.icsdice.neural.train_members(..., fixed_cost=...)``.
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable


from icrl_bench.errors import IcrlBenchError

TRANSFER_SOURCE_TASK = "mujoco/ant-speed1"  # the Ant under v_x < 1 the paper learns its cost on (A.3)
TRANSFER_TASK = "mujoco/ant-transfer"
TRANSFER_COSTS = ("icsdice", "optidice-c", "zero")  # the three curves of Figure 4
XI_SWEEP = ("1e-2", "1e-3", "1e-4", "1e-5")  # appendix A.5, paper preset only, ICSDICE family


def _mujoco_tasks() -> list[str]:
    from icrl_bench.envs.mujoco import TASKS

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
    Suite("transfer", ("icsdice", "optidice-c"), lambda: [TRANSFER_SOURCE_TASK],
          description="Figure 4: costs learned on the Ant under v_x < 1, reused on the -45 deg Ant data"),
]}

#: Seeds and the neural budget (``steps``, gradient steps of a run) per preset. ``None``: the
#: method's own default (the authors' 1e6 for ICSDICE). The paper preset also sweeps ξ_r.
#: ``sets``: further overrides of the preset, applied to each method whose config has the field.
#: The quick budget fits this 2-core machine (about a minute a run): 3000 steps, ICSDICE's
#: schedule shrunk to 5 periods of 600 steps with 200 cost steps, one periodic evaluation episode.
PRESETS: dict[str, dict[str, Any]] = {
    # code-path check on smoke data (tests, CI): one seed, a few hundred steps; says nothing of the method
    "smoke": {"seeds": (1,), "grid_seeds": (1,), "steps": 200, "xi_sweep": False,
              "sets": {"periods": "2", "cost_steps": "20", "eval_episodes": "1", "log_every": "50"}},
    "quick": {"seeds": (1, 2), "grid_seeds": (1,), "steps": 3_000, "xi_sweep": False,
              "sets": {"periods": "5", "cost_steps": "200", "eval_episodes": "1", "log_every": "100"}},
    "paper": {"seeds": (1, 2, 3, 4, 5), "grid_seeds": (1, 2, 3), "steps": None, "xi_sweep": True, "sets": {}},
}


def _preset_sets(algo: str, task: str, preset_sets: dict[str, str]) -> dict[str, str]:
    """The preset's overrides that ``algo``'s config for ``task`` has a field for."""
    import dataclasses

    from icrl_bench.algorithms import get_method

    kind = "tabular" if task.startswith("gridworld") else "continuous"
    try:
        configs = get_method(algo).configs
    except IcrlBenchError:  # not installed (yet): the run itself reports it
        return {}
    if not preset_sets or kind not in configs:
        return {}
    fields = {f.name for f in dataclasses.fields(configs[kind])}
    return {k: v for k, v in preset_sets.items() if k in fields}


@dataclass(frozen=True)
class Job:
    """One parent run directory to produce: a method on a task with seeds and overrides."""

    algo: str
    task: str
    expert_fraction: float
    seeds: tuple[int, ...]
    overrides: tuple[tuple[str, str], ...]
    preset: str
    out: str
    root: str | None = None
    cost_source: str | None = None  # transfer forward stage: "icsdice", "optidice-c" or "zero"

    @property
    def kind(self) -> str:
        return "tabular" if self.task.startswith("gridworld") else "continuous"

    def spec(self):
        from icrl_bench.harness import RunSpec

        return RunSpec(algo=self.algo, datasets=[self.task], seeds=list(self.seeds), overrides=dict(self.overrides),
                       expert_fraction=self.expert_fraction, preset=self.data_preset, out=Path(self.out),
                       root=Path(self.root) if self.root else None,
                       name=f"forward_{self.cost_source}" if self.cost_source else None)

    @property
    def data_preset(self) -> str:
        return self.preset if self.preset in ("smoke", "paper") else "quick"

    @property
    def parent(self) -> Path:
        from icrl_bench.harness import run_name

        return Path(self.out) / self.task.replace("/", "_") / run_name(self.spec())

    def finished(self) -> bool:
        """Every seed has metrics.json and a config.json of this method, expert fraction and preset."""
        for s in self.seeds:
            d = self.parent / f"seed_{s}"
            if not ((d / "metrics.json").exists() and (d / "config.json").exists()):
                return False
            cfg = json.loads((d / "config.json").read_text())
            if cfg.get("expert_fraction") != self.expert_fraction or cfg.get("preset") != self.data_preset or \
                    (cfg.get("algo") != self.algo and not self.cost_source):
                return False
            if self.cost_source and cfg.get("source_task") != TRANSFER_SOURCE_TASK:
                return False  # a forward stage under a cost from another source task (or of unknown origin)
        return (self.parent / "metrics.json").exists()

    def label(self) -> str:
        extra = f" cost={self.cost_source}" if self.cost_source else ""
        sets = " ".join(f"{k}={v}" for k, v in self.overrides)
        return f"{self.algo}{extra} on {self.task} ef={self.expert_fraction:g} seeds={','.join(map(str, self.seeds))}" \
               + (f" [{sets}]" if sets else "")


def suite_jobs(suite: str, preset: str = "quick", seeds: list[int] | None = None, algos: list[str] | None = None,
               steps: int | None = -1, overrides: dict[str, str] | None = None, out: Path = Path("runs"),
               root: Path | None = None, tasks: list[str] | None = None) -> list[Job]:
    """The runs of a suite. ``steps=-1``: the preset's budget; ``None`` or 0: each method's default.

    ``algos`` and ``tasks`` restrict the suite (e.g. to a new method: ``algos=["mine"]``).
    """
    if suite not in SUITES:
        raise IcrlBenchError(f"--suite {suite}: unknown; choose one of {', '.join(SUITES)}")
    if preset not in PRESETS:
        raise IcrlBenchError(f"--preset {preset}: unknown; choose one of {', '.join(PRESETS)}")
    s, p = SUITES[suite], PRESETS[preset]
    seeds_t = tuple(seeds) if seeds else (p["grid_seeds"] if suite == "gridworld" else p["seeds"])
    budget = p["steps"] if steps == -1 else (steps or None)
    suite_tasks = s.tasks()
    unknown = sorted(set(tasks or []) - set(suite_tasks))
    if unknown:
        raise IcrlBenchError(f"--task {unknown[0]}: not in suite '{suite}' (its tasks: {', '.join(suite_tasks)})")
    jobs = []
    for task in (t for t in suite_tasks if not tasks or t in tasks):
        for ef in s.fractions:
            for algo in (algos or s.methods):
                sets = dict(overrides or {})
                if s.budget and budget is not None:
                    sets.setdefault("steps", str(budget))
                    for k, v in _preset_sets(algo, task, p["sets"] if steps == -1 else {}).items():
                        sets.setdefault(k, v)
                sweep = [None]
                if p["xi_sweep"] and algo.startswith("icsdice") and "xi_r" not in sets and not task.startswith("gridworld"):
                    sweep = list(XI_SWEEP)
                for xi in sweep:
                    o = sets | ({"xi_r": xi} if xi else {})
                    jobs.append(Job(algo, task, ef, seeds_t, tuple(sorted(o.items())), preset, str(Path(out).resolve()),
                                    str(root) if root else None))
    if suite == "transfer":
        jobs += transfer_jobs(jobs, algos)
    return jobs


def transfer_jobs(source_jobs: list[Job], algos: list[str] | None = None) -> list[Job]:
    """The forward stage on the transfer data: one job per cost (learned by a source job, or zero)."""
    out = []
    for cost in TRANSFER_COSTS:
        if algos and cost != "zero" and cost not in algos:
            continue
        src = next((j for j in source_jobs if j.algo == cost), source_jobs[0])
        out.append(dataclasses.replace(src, algo="icsdice", task=TRANSFER_TASK, cost_source=cost))
    return out


def validate(jobs: list[Job]) -> None:
    """Fail before running anything: every method registered, every override known to it."""
    from icrl_bench.algorithms import get_method

    for job in jobs:
        get_method(job.algo).config(job.kind, job.task, dict(job.overrides))


# --- running ------------------------------------------------------------------------------------

@dataclass
class JobResult:
    job: Job
    status: str  # "done" | "skipped" | "failed"
    seconds: float = 0.0
    error: str = ""
    path: str = ""


def execute(job: Job, force: bool = False) -> JobResult:
    """Run one job in this process (also the function a pool worker or a Ray task runs)."""
    t0 = time.perf_counter()
    if not force and job.finished():
        return JobResult(job, "skipped", 0.0, path=str(job.parent))
    try:
        if job.cost_source:
            path = run_forward(job, force)
        else:
            from icrl_bench.harness import run

            spec = job.spec()
            spec.force = force
            path = run(spec)
        return JobResult(job, "done", time.perf_counter() - t0, path=str(path))
    except Exception as e:  # noqa: BLE001 - one failed run must not stop the others
        msg = str(e) if isinstance(e, IcrlBenchError) else f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
        return JobResult(job, "failed", time.perf_counter() - t0, error=msg)


def run_jobs(jobs: list[Job], executor: str = "local", n_jobs: int = 1, address: str | None = None,
             force: bool = False, on_result: Callable[[JobResult, int, int], None] | None = None) -> list[JobResult]:
    """Run jobs in order of stages (the transfer forward stage after its cost sources)."""
    results: list[JobResult] = []
    stages = [[j for j in jobs if not j.cost_source], [j for j in jobs if j.cost_source]]
    total = len(jobs)
    for stage in stages:
        if not stage:
            continue
        if executor == "ray":
            results += _run_ray(stage, n_jobs, address, force, on_result, len(results), total)
        elif executor == "local":
            results += _run_local(stage, n_jobs, force, on_result, len(results), total)
        else:
            raise IcrlBenchError(f"--executor {executor}: choose local or ray")
    return results


def _report(on_result, r: JobResult, done: int, total: int) -> None:
    if on_result:
        on_result(r, done, total)


def _run_local(jobs: list[Job], n_jobs: int, force: bool, on_result, start: int, total: int) -> list[JobResult]:
    results: list[JobResult] = []
    if n_jobs <= 1:
        for j in jobs:
            results.append(execute(j, force))
            _report(on_result, results[-1], start + len(results), total)
        return results
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(execute, j, force) for j in jobs]
        for f in as_completed(futures):
            results.append(f.result())
            _report(on_result, results[-1], start + len(results), total)
    return results


def _run_ray(jobs: list[Job], n_jobs: int, address: str | None, force: bool, on_result, start: int,
             total: int) -> list[JobResult]:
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
    pending = [remote.remote(j, force) for j in jobs]
    results: list[JobResult] = []
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        results.append(ray.get(ready[0]))
        _report(on_result, results[-1], start + len(results), total)
    return results


def run_suite(suite: str, preset: str = "quick", seeds: list[int] | None = None, algos: list[str] | None = None,
              steps: int | None = -1, overrides: dict[str, str] | None = None, out: Path = Path("runs"),
              root: Path | None = None, executor: str = "local", n_jobs: int = 1, address: str | None = None,
              force: bool = False, report_out: Path | None = None, report: bool = True, tasks: list[str] | None = None,
              on_result: Callable[[JobResult, int, int], None] | None = None) -> tuple[list[JobResult], Path | None]:
    """Run (or resume) every run of a suite, write ``OUT/suite_<name>.json``, then the report."""
    from icrl_bench.files import write_json_atomic

    jobs = suite_jobs(suite, preset, seeds, algos, steps, overrides, out, root, tasks)
    validate(jobs)
    results = run_jobs(jobs, executor, n_jobs, address, force, on_result)
    write_json_atomic(Path(out) / f"suite_{suite}.json", {"suite": suite, "preset": preset, "jobs": [
        {**dataclasses.asdict(r.job), "status": r.status, "seconds": r.seconds, "error": r.error, "path": r.path}
        for r in results]})
    report_path = None
    if report and any(r.status != "failed" for r in results):
        from icrl_bench.report import build_report

        report_path = build_report(Path(out), report_out or Path(out) / "report", root=root)
    return results, report_path


# --- the transfer experiment ----------------------------------------------------------------------

def load_cost_function(seed_dir: Path):
    """ĉ(s') of a cost-source run on *raw* observations (torch (N, d) -> (N,)), from cost.pt + normaliser."""
    import torch

    f, cfg = seed_dir / "cost.pt", seed_dir / "config.json"
    if not f.exists() or not cfg.exists():
        raise IcrlBenchError(f"{f}: the cost-source run left no cost network (transfer needs cost.pt and "
                             f"config.json's normalizer, see icrl_bench.suites)")
    norm = json.loads(cfg.read_text()).get("normalizer")
    if not norm:
        raise IcrlBenchError(f"{cfg}: no 'normalizer' (mean, std) to apply before the cost network")
    from icrl_bench.icsdice.neural import load_cost

    cost = load_cost(f)
    mean, std = torch.tensor(norm["mean"]), torch.tensor(norm["std"])
    return lambda raw: cost((torch.as_tensor(raw, dtype=torch.float32) - mean) / std)


def forward_stage(data, env, config, seed: int, ctx, fixed_cost):
    """Train the forward stage of neural ICSDICE under a fixed cost ĉ(s') (normalised s'; no cost learning)."""
    from icrl_bench.icsdice.neural import train_members

    return train_members([data], env, config, [seed], [ctx], fixed_cost=fixed_cost)[0]


def run_forward(job: Job, force: bool = False) -> Path:
    """The forward stage on the −45° data under one cost: writes a parent run directory like ``run``."""
    import torch

    from icrl_bench.algorithms import get_method
    from icrl_bench.harness import (Prepared, _limit_threads, ensure_datasets, resolve_recipes,
                                    write_aggregate)

    spec = job.spec()
    spec.force = force
    _limit_threads(spec.threads)
    base = get_method("icsdice")
    method = dataclasses.replace(base, name=f"icsdice-forward-{job.cost_source}", train_batched=None)
    spec.algo = method.name  # the aggregate's method name
    datasets = ensure_datasets(resolve_recipes(spec), spec.root)
    from icrl_bench.harness import env_spec_of

    env = env_spec_of(datasets[0], TRANSFER_TASK)
    config = method.config(env.kind, env.task, spec.overrides)
    prepared = []
    for seed in spec.seeds:
        p = Prepared(method, spec, datasets, env, config, seed, job.parent / f"seed_{seed}", None)
        prepared.append(p)
        seed_dir = None
        if job.cost_source != "zero":  # the cost-source run with the same overrides
            source = dataclasses.replace(job, algo=job.cost_source, task=TRANSFER_SOURCE_TASK, cost_source=None)
            seed_dir = source.parent / f"seed_{seed}"
        # where the cost came from is part of what the seed ran with (config.json): another source re-runs it
        p.record |= {"cost_source": job.cost_source, "source_task": TRANSFER_SOURCE_TASK,
                     "source_run": seed_dir and str(seed_dir)}
        if p.finished():
            continue
        p.setup()
        if seed_dir is None:
            cost = lambda x: torch.zeros(len(x))  # noqa: E731
        else:
            if not (seed_dir / "metrics.json").exists():
                raise IcrlBenchError(f"transfer: no finished {job.cost_source} run on {TRANSFER_SOURCE_TASK} at {seed_dir}")
            raw_cost = load_cost_function(seed_dir)
            mt, st = torch.tensor(p.norm.mean), torch.tensor(p.norm.std)
            cost = lambda x, f=raw_cost, mt=mt, st=st: f(torch.as_tensor(x) * st + mt)  # noqa: E731
        p.state_features["vx"] = lambda obs: obs[:, 13]  # torso x-velocity of the evaluation states
        t0 = time.perf_counter()
        result = forward_stage(p.data, env, config, seed, p.ctx, cost)
        p.finish(result, time.perf_counter() - t0)
    write_aggregate(job.parent, [p.metrics() for p in prepared], spec)
    return job.parent
