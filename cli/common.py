"""What every command shares: the consoles, common options, fixed choices, progress and tables."""

from __future__ import annotations

import time
from enum import Enum
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from icrl_bench.algorithms import DEVICES
from icrl_bench.harness import EVAL_EPISODES
from icrl_bench.registry.catalog import DATA_PRESETS, DATA_SUITES, EXPORT_FORMATS
from icrl_bench.runs import SELECT_RULES
from icrl_bench.executors import EXECUTORS
from icrl_bench.suites import SUITE_PRESETS, SUITES


def choices(name: str, values: tuple[str, ...] | list[str]) -> type[Enum]:
    """A fixed set of values as the Enum typer needs to list them in --help and refuse others."""
    return Enum(name, {v: v for v in values}, type=str)  # type: ignore[return-value]


Format = choices("Format", EXPORT_FORMATS)
SuiteName = choices("SuiteName", list(SUITES))
SuitePresetName = choices("SuitePresetName", list(SUITE_PRESETS))
DataSuite = choices("DataSuite", DATA_SUITES + ("all",))
DataPreset = choices("DataPreset", DATA_PRESETS)
Executor = choices("Executor", EXECUTORS)
SelectRule = choices("SelectRule", SELECT_RULES)
DeviceName = choices("DeviceName", DEVICES)


def value(choice: Any) -> Any:
    return choice.value if isinstance(choice, Enum) else choice

console = Console()
err = Console(stderr=True)

RootOpt = typer.Option(None, "--root", help="Dataset store (default: $ICRL_BENCH_HOME or ~/.cache/icrl-bench).")
JsonOpt = typer.Option(False, "--json", help="Machine-readable output (stable, see README).")
EvalWorkersOpt = typer.Option(None, "--eval-workers", min=1, help="Processes for the final roll-outs of a run's "
                              "seeds (default: one per seed, up to the CPUs; 1: in the training process).")
EvalEpisodesOpt = typer.Option(EVAL_EPISODES, "--eval-episodes", min=1, help="Roll-outs of the final evaluation of "
                               "each seed (default the paper's 10; fewer for a quick check; part of a run's record).")
DeviceOpt = typer.Option(None, "--device", help="Where neural methods train: auto (CUDA when there is one), cpu or "
                         "cuda; evaluation runs on the CPU. Default: each config's (auto).")


class PlainProgress:
    """Progress as plain lines on stderr, for output that is not a terminal (a log file, CI): a line when a
    task passes another tenth (at most one every ``gap`` seconds), when it ends with a new note ("built"), and at most every ``every`` seconds
    otherwise (a training loop's note changes every few steps; a log needs a line a while, not each)."""

    def __init__(self, every: float = 30.0, gap: float = 2.0):
        self.every, self.gap = every, gap  # a line at least every ``every`` s, tenths at most every ``gap`` s
        self.tasks: dict[int, dict[str, Any]] = {}
        self.t0 = time.monotonic()

    def __enter__(self) -> "PlainProgress":
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def add_task(self, description: str, total: float = 1.0, note: str = "", visible: bool = True,
                 **_: Any) -> int:
        self.tasks[len(self.tasks)] = {"description": description, "total": total, "completed": 0.0, "note": note,
                                       "visible": visible, "tenth": -1, "shown_at": 0.0}
        return len(self.tasks) - 1

    def update(self, task_id: int, completed: float | None = None, note: str | None = None, **_: Any) -> None:
        t = self.tasks[task_id]
        t["completed"] = t["completed"] if completed is None else completed
        changed = note is not None and note != t["note"]
        t["note"] = t["note"] if note is None else note
        tenth = int(10 * min(t["completed"] / (t["total"] or 1.0), 1.0))
        now = time.monotonic()
        finished = changed and t["completed"] >= (t["total"] or 1.0)
        passed = tenth > t["tenth"] and (now - t["shown_at"] >= self.gap or t["tenth"] < 0)
        if t["visible"] and (finished or passed or now - t["shown_at"] >= self.every):
            t["tenth"], t["shown_at"] = tenth, now
            elapsed = int(now - self.t0)
            err.print(f"{t['description']}: {100 * t['completed'] / (t['total'] or 1.0):5.1f}% {t['note']} "
                      f"({elapsed // 60}:{elapsed % 60:02d})", highlight=False, soft_wrap=True, markup=False)


def progress() -> Progress | PlainProgress:
    """Bars on a terminal; plain lines otherwise (so a log shows a long build as it goes)."""
    if not err.is_terminal:
        return PlainProgress()
    return Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                    TextColumn("{task.fields[note]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=err, transient=False)


def print_table(title: str, columns: tuple[str, ...], cells: list[tuple[str, ...]],
                 droppable: tuple[str, ...] = ()) -> None:
    """A table whose cells are never wrapped or cut: on a terminal too narrow for it the ``droppable``
    columns go, in that order, then the borders; what still does not fit (and any output that is not a
    terminal) is printed as wide as it needs."""
    from rich.console import Console

    keep, boxed = list(columns), True
    while True:
        t = Table(title=title) if boxed else Table(title=title, box=None, pad_edge=False)
        for col in keep:
            t.add_column(col, no_wrap=True)
        for c in cells:
            t.add_row(*(v for col, v in zip(columns, c) if col in keep))
        width = console.measure(t, options=console.options.update(max_width=10_000)).maximum
        rest = [d for d in droppable if d in keep]
        if width <= console.width or not console.is_terminal or not (rest or boxed):
            break
        if rest:
            keep.remove(rest[0])
        else:
            boxed = False  # last resort before the terminal's own wrapping: no borders
    out = console if width <= console.width else Console(width=width, force_terminal=console.is_terminal)
    out.print(t, highlight=False)


