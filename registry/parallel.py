"""Build several datasets in parallel processes, with one progress bar per dataset."""

from __future__ import annotations

import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from icrl_bench.registry.catalog import Recipe


def _build(recipe: Recipe, root: str | None, force: bool, queue) -> str:
    from icrl_bench.registry.api import build_recipe

    return build_recipe(recipe, root=root, force=force, progress=lambda i, f, t: queue.put((i, f, t)))


def build_parallel(recipes: list[Recipe], root: Path | None, force: bool, jobs: int) -> dict[str, str]:
    """Build ``recipes`` in ``jobs`` worker processes; returns {id: 'built'|'exists'}."""
    manager = mp.Manager()
    queue = manager.Queue()
    status: dict[str, str] = {}
    prog = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                    TextColumn("{task.fields[note]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=Console(stderr=True))
    with prog, ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        tasks = {r.id: prog.add_task(r.id, total=1.0, note="queued") for r in recipes}
        futures = {pool.submit(_build, r, str(root) if root else None, force, queue): r.id for r in recipes}
        pending = set(futures)
        while pending:
            while not queue.empty():
                i, f, t = queue.get()
                prog.update(tasks[i], completed=min(f, 1.0), note=t)
            done = [f for f in pending if f.done()]
            for f in done:
                pending.discard(f)
                status[futures[f]] = f.result()  # re-raises a worker's error here
                prog.update(tasks[futures[f]], completed=1.0, note=status[futures[f]])
            if pending:
                time.sleep(0.2)
    return status
