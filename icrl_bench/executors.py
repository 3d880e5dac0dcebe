"""Running a suite: its jobs through the harness, one after another, in a local process pool or on a Ray
cluster (``executor="ray"``; the output folder must then be on a file system every node sees), then its
report (or, for the release suite, the results release). Each job skips the seeds that finished with the
same record, so an interrupted suite resumes. What a suite runs is planned in :mod:`icrl_bench.suites`.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_json_atomic
from icrl_bench.harness import RunOptions, run_variants
from icrl_bench.rundir import code_commit
from icrl_bench.runs import sweep_choice
from icrl_bench.suites import SWEEP_KEY, Job, SuitePlan, suite_jobs, validate
from icrl_bench.sweep import sweep

EXECUTORS = ("local", "ray")  # where run_jobs runs: local processes, or a Ray instance or cluster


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
