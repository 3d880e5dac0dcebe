"""The run harness: the only code that trains. Every method, ours or a user's, a suite's or the
command line's, runs through :func:`run` (or :func:`run_variants`; sweeps: :mod:`icrl_bench.sweep`).
Per seed, top to bottom: prepare what the method is given (:mod:`icrl_bench.prepare`), train it,
evaluate the policy and the cost (:mod:`icrl_bench.evaluate`), write the run directory (its layout
and the rule that a seed is finished are in :mod:`icrl_bench.runs`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from icrl_bench.algorithms import EnvSpec, Method, RunContext, TrainResult, get_method
from icrl_bench.dataset import Dataset
from icrl_bench.errors import IcrlBenchError
from icrl_bench.evaluate import cost_metrics, evaluate, evaluate_members, expert_action_error
from icrl_bench.files import file_sha256
from icrl_bench.prepare import (data_summary, env_spec_of, hold_out, kind_of, limit_threads, method_view,
                                resolve_recipes, seed_everything, split_expert, uses_torch, with_device)
from icrl_bench.rundir import EVAL_FEATURE, RunDir, SeedDir, code_commit
from icrl_bench.runs import run_name, write_aggregate

EVAL_EPISODES = 10  # paper §6.2: 10 evaluation episodes per seed (the final evaluation of a run)
MAX_SEED = 2**31 - 1  # np.random.seed takes seeds below 2**32, and evaluation seeds add the episode index
RUNTIME_FIELDS = frozenset({"device", "compile"})  # how a run computes, not what: not in its record


@dataclass(frozen=True)
class RunOptions:
    """Where runs read and write and how they compute, shared by ``run``, ``run-suite`` and the executors
    (a suite's jobs carry one)."""

    out: Path = Path("runs")  # parent folder of the run directories
    root: Path | None = None  # the dataset store (None: $ICRL_BENCH_HOME or ~/.cache/icrl-bench)
    force: bool = False  # re-run seeds that already finished
    device: str | None = None  # auto | cpu | cuda for the neural methods (None: their config's, auto)
    #: Processes for the final roll-outs of a batched run's members (None: one per member, up to the
    #: CPUs this process may use; 1: one after another in this process). Same results either way.
    eval_workers: int | None = None
    eval_episodes: int = EVAL_EPISODES  # roll-outs of each seed's final evaluation (part of its record)
    threads: int = 1  # torch and BLAS threads: measured here, 1 is fastest for these small networks
    same_commit: bool = False  # the commit in each seed's record: a seed of another commit runs again (a release)


@dataclass
class RunSpec:
    """What to run: a method on a task's datasets with seeds and ``--set`` values, and the options."""

    algo: str
    datasets: list[str] = field(default_factory=list)  # task prefixes or full dataset ids
    map_path: str | None = None
    seeds: list[int] = field(default_factory=lambda: [1])
    #: ``--set`` values: as typed on a command line, or already typed (:meth:`Method.parse_sets`, which
    #: :func:`run_variants` calls once).
    overrides: dict[str, Any] = field(default_factory=dict)
    expert_fraction: float = 1.0
    preset: str = "quick"
    name: str | None = None
    options: RunOptions = RunOptions()


@dataclass
class Outcome:
    """What :func:`run_variants` did: a parent run directory per variant, its typed values, the seeds it
    trained (the others had finished) and the run's name without the variants (a sweep's summary's)."""

    parents: list[Path]
    variants: list[dict[str, Any]]
    base_name: str
    trained: list[tuple[Path, int]] = field(default_factory=list)


def run(spec: RunSpec, progress: Callable[[int, float, str], None] | None = None,
        on_data: Callable[[str, float, str], None] | None = None) -> Path:
    """Train and evaluate ``spec.algo`` for each seed; returns the parent run directory."""
    return run_variants(spec, [{}], progress, on_data).parents[0]


def run_variants(spec: RunSpec, variants: list[dict[str, Any]],
                 progress: Callable[[int, float, str], None] | None = None,
                 on_data: Callable[[str, float, str], None] | None = None) -> Outcome:
    """Run ``spec`` once per variant (extra ``--set`` values, e.g. one ξ_r each), every seed of each.

    The ``--set`` values are parsed here, once, into the typed config; each run is named from its typed
    values (:func:`icrl_bench.runs.run_name`). Seeds train as one batched model when the method has a
    batched backend; when the variants differ only in fields the method can vary per member
    (``Method.member_sweep``, e.g. ξ_r), all variants × seeds train together. Seeds that finished
    with the same record are skipped.
    """
    method, opts = get_method(spec.algo), spec.options
    if not 0.0 < spec.expert_fraction <= 1.0:
        raise IcrlBenchError(f"--expert-fraction {spec.expert_fraction}: must be in (0, 1]")
    if not spec.seeds or len(set(spec.seeds)) != len(spec.seeds) or \
            not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_SEED for s in spec.seeds):
        raise IcrlBenchError(f"--seeds {','.join(map(str, spec.seeds))}: expected distinct integers from 0 to {MAX_SEED}")
    if opts.device is not None:  # a machine without CUDA fails here, before any data is built
        from icrl_bench.training import resolve_device

        resolve_device(opts.device)
    recipes = resolve_recipes(spec.datasets, spec.map_path, spec.preset, opts.root)
    tasks = sorted({r.task for r in recipes})
    if len(tasks) > 1:
        raise IcrlBenchError(f"--dataset: one run trains on one task's data, got {', '.join(tasks)}; run each "
                             f"task on its own")
    task, kind = tasks[0], kind_of(recipes[0].suite)
    limit_threads(opts.threads, uses_torch(method, kind))
    sets = method.parse_sets(kind, spec.overrides)  # a bad --set or --name fails before any data is built
    typed = [method.parse_sets(kind, v) for v in variants]
    base_name = run_name(spec.algo, spec.expert_fraction, sets, spec.name)
    names = [base_name if not v else run_name(spec.algo, spec.expert_fraction, sets | v) for v in typed]
    configs = [with_device(method.config(kind, task, sets | v), opts.device) for v in typed]
    from icrl_bench.registry.api import build_and_load

    datasets = build_and_load(recipes, opts.root, on_data)
    env = env_spec_of(datasets[0], task)
    groups = []
    for name, config in zip(names, configs):
        parent = RunDir.at(opts.out, task, name)
        groups.append((parent, [Prepared(method, spec, datasets, env, config, seed, parent.seed(seed),
                                         (lambda f, t, s=seed: progress(s, f, t)) if progress else None)
                                for seed in spec.seeds]))
    todo = [[p for p in ps if not p.finished()] for _, ps in groups]
    varying = set().union(*variants)
    batched = method.train_batched is not None and env.kind == "continuous"
    if batched and varying <= method.member_sweep:
        _train([p for ps in todo for p in ps], method, env)
    else:
        for ps in todo:
            _train(ps, method, env, batched)
    for parent, ps in groups:
        write_aggregate(parent, [p.metrics() for p in with_finished_siblings(ps)], method.name, spec.expert_fraction)
    return Outcome([parent.path for parent, _ in groups], typed, base_name,
                   [(p.run_dir.parent, p.seed) for ps in todo for p in ps])


def _train(todo: list["Prepared"], method: Method, env: EnvSpec, batched: bool = True) -> None:
    """Train the prepared runs: in one batched call when possible, each member with its own config."""
    if not todo:
        return
    for p in todo:
        p.setup()
        if getattr(p.config, "precision", "fp32") == "bf16":
            from icrl_bench.training import emulated_bf16

            if note := emulated_bf16(p.config.precision, p.config.device):
                p.ctx.warn(note)
    if batched and method.train_batched is not None and env.kind == "continuous" and len(todo) > 1:
        t0 = time.perf_counter()
        results = method.train_batched([p.data for p in todo], env, [p.config for p in todo], [p.seed for p in todo],
                                       [p.ctx for p in todo])
        seconds = (time.perf_counter() - t0) / len(todo)  # wall time of the batch, per member
        evaluations = evaluate_members(todo, results)
        for p, result, evaluation in zip(todo, results, evaluations):
            p.finish(result, seconds, evaluation)
        return
    for p in todo:
        t0 = time.perf_counter()
        result = method.train(p.data, env, p.config, p.seed, p.ctx)
        p.finish(result, time.perf_counter() - t0)


class Prepared:
    """One seed of a run: its data, context and run directory; writes the results when done."""

    def __init__(self, method: Method, spec: RunSpec, datasets: list[Dataset], env: EnvSpec, config: Any, seed: int,
                 folder: SeedDir, progress: Callable[[float, str], None] | None):
        self.method, self.spec, self.datasets, self.env, self.config = method, spec, datasets, env, config
        self.seed, self.folder, self.run_dir, self.progress = seed, folder, folder.path, progress
        self.commit = code_commit()  # the code this seed starts with, which its record names when it finishes
        self.inputs = method.inputs(config, seed) if method.inputs else {}
        for name, path in self.inputs.items():
            if not Path(path).is_file():
                raise IcrlBenchError(f"{path}: input '{name}' of {method.name} (seed {seed}) does not exist; "
                                     f"run what writes it first")
        config_fields = {k: v for k, v in dataclasses.asdict(config).items() if k not in RUNTIME_FIELDS}
        self.record = {"algo": method.name, "task": env.task, "seed": seed, "config": config_fields,
                       "config_class": f"{type(config).__module__}.{type(config).__qualname__}",
                       "datasets": [{"id": d.id, "sha256": d.manifest["sha256"]} for d in datasets],
                       "inputs": {n: {"path": str(p), "sha256": file_sha256(p)} for n, p in sorted(self.inputs.items())},
                       "expert_fraction": spec.expert_fraction, "eval_episodes": spec.options.eval_episodes,
                       "map_path": spec.map_path, "preset": spec.preset,
                       **({"git_commit": self.commit} if spec.options.same_commit else {})}

    def finished(self) -> bool:
        """True when this seed already ran with the same record (then it is skipped: resumable)."""
        return not self.spec.options.force and self.folder.finished(self.record)

    def metrics(self) -> dict[str, Any]:
        return self.folder.metrics()

    def setup(self) -> None:
        seed_everything(self.seed, uses_torch(self.method, self.env.kind))
        self.arrays, expert = split_expert(self.datasets, self.spec.expert_fraction, self.seed)
        self.run_dir.mkdir(parents=True, exist_ok=True)  # after the checks of the data: a refusal leaves no folder
        self.arrays, self.held_out, expert = hold_out(self.arrays, expert)
        view = self.env.cost_view
        self.cost_inputs = (view(self.arrays), view(self.held_out) if self.held_out is not None else None) \
            if view is not None else (None, None)
        self.data, self.norm = method_view(self.arrays, expert, self.env.kind, self.cost_inputs[0])
        self.ctx = RunContext(self.run_dir, self.progress, inputs=self.inputs,
                              evaluate=lambda pol, n=None: evaluate(pol, self.env, self.norm, n or self.spec.options.eval_episodes,
                                                                    self.seed)[0])

    def finish(self, result: TrainResult, train_seconds: float, evaluation: Any = None) -> dict[str, Any]:
        """Evaluate the trained policy (unless ``evaluation``, :func:`evaluate`'s output, is given) and the
        cost, and write the run directory (metrics.json last)."""
        env = self.env
        metrics, eval_states = evaluation or evaluate(result.policy, env, self.norm, self.spec.options.eval_episodes,
                                                      self.seed, record_states=env.kind == "continuous")
        cmetrics, cost_arrays = cost_metrics(result, env, self.arrays, self.norm, eval_states, self.held_out,
                                             self.cost_inputs)
        if hasattr(self.config, "device"):
            from icrl_bench.training import resolve_device

            metrics["device"] = str(resolve_device(self.config.device))
        if hasattr(self.config, "compile"):
            metrics["compiled"] = bool(self.config.compile)
        metrics |= cmetrics | {"expert_action_error": expert_action_error(result.policy, self.data, env),
                               "train_seconds": train_seconds + self.ctx.resumed_seconds,  # a resume counts both parts
                               "seed": self.seed, "algo": self.method.name,
                               "task": env.task}
        if result.cost_note:
            metrics["cost_note"] = result.cost_note
        if self.ctx.warnings:
            metrics["warnings"] = self.ctx.warnings
        norm, arrays = self.norm, cost_arrays | result.artifacts
        if eval_states is not None and env.constraint is not None:  # e.g. the transfer figure's v_x
            arrays |= {EVAL_FEATURE: env.constraint.feature(eval_states[0])}
        extra = {"normalizer": None if norm.mean is None else {"mean": norm.mean.tolist(), "std": norm.std.tolist()},
                 "grid": env.grid.to_dict() if env.grid is not None else None,  # the map travels as content
                 "data": [data_summary(d) for d in self.datasets]}
        self.folder.write(self.record, extra, result.log, arrays, metrics, commit=self.commit)  # metrics.json last
        return metrics


def with_finished_siblings(ps: list["Prepared"]) -> list["Prepared"]:
    """``ps`` and every other seed of their run directory that finished with the same record but for the
    seed (e.g. seeds 3,4 added to a run of 1,2), by seed: the aggregate covers all of the run's seeds."""
    p0, parent, others = ps[0], ps[0].folder.parent, []
    for n in set(parent.seed_numbers()) - {p.seed for p in ps}:
        try:
            sib = Prepared(p0.method, p0.spec, p0.datasets, p0.env, p0.config, n, parent.seed(n), None)
        except IcrlBenchError:  # its inputs are gone (e.g. another run's cost for that seed): not ours
            continue
        if sib.folder.finished(sib.record):  # not finished(): a --force re-run keeps the other seeds
            others.append(sib)
    return sorted([*ps, *others], key=lambda p: p.seed)

