"""Build several datasets in parallel processes, with one progress bar per dataset."""

from __future__ import annotations

import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from icrl_bench.errors import IcrlBenchError
from icrl_bench.registry.recipe import Recipe

#: Without a terminal (a log file), one plain progress line per dataset at most this often (seconds).
LOG_EVERY = 30.0


def _build(recipe: Recipe, root: str | None, force: bool, queue) -> str:
    from icrl_bench.registry.api import build_recipe

    return build_recipe(recipe, root=root, force=force, progress=lambda i, f, t: queue.put((i, f, t)))


def build_parallel(recipes: list[Recipe], root: Path | None, force: bool, jobs: int) -> dict[str, str]:
    """Build ``recipes`` in ``jobs`` worker processes; returns {id: 'built'|'exists'}.

    A failed build does not stop the others; the failures are raised together at the end.
    """
    manager = mp.Manager()
    queue = manager.Queue()
    status: dict[str, str] = {}
    failed: dict[str, str] = {}
    console = Console(stderr=True)
    logged: dict[str, float] = {}
    started = time.perf_counter()
    prog = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                    TextColumn("{task.fields[note]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console)

    def log(rid: str, text: str, force_line: bool = False) -> None:
        now = time.perf_counter()
        if not console.is_terminal and (force_line or now - logged.get(rid, -LOG_EVERY) >= LOG_EVERY):
            logged[rid] = now
            console.print(f"[{(now - started) / 60:6.1f} min] {rid}: {text}", highlight=False, soft_wrap=True)

    with prog, ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        tasks = {r.id: prog.add_task(r.id, total=1.0, note="queued") for r in recipes}
        futures = {pool.submit(_build, r, str(root) if root else None, force, queue): r.id for r in recipes}
        pending = set(futures)
        while pending:
            while not queue.empty():
                i, f, t = queue.get()
                prog.update(tasks[i], completed=min(f, 1.0), note=t)
                log(i, f"{100 * f:5.1f}% {t}")
            for f in [f for f in pending if f.done()]:
                pending.discard(f)
                rid = futures[f]
                try:
                    status[rid] = f.result()
                except IcrlBenchError as e:
                    failed[rid] = str(e)
                prog.update(tasks[rid], completed=1.0, note=status.get(rid, "FAILED"))
                log(rid, status.get(rid, f"FAILED: {failed.get(rid)}"), force_line=True)
            if pending:
                time.sleep(0.2)
    if failed:
        lines = "; ".join(f"{k}: {v}" for k, v in failed.items())
        raise IcrlBenchError(f"{len(failed)} of {len(recipes)} builds failed ({len(status)} done): {lines}")
    return status
