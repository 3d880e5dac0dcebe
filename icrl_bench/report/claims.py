"""A verdict on each claim of the paper, from the runs: the cells it rests on, their 95 % intervals
(the project's bootstrap over seeds, :mod:`icrl_bench.stats`), and *reproduced*, *contradicted* or
*not separable at this budget*.

A cell is a number with an interval: a rate against the 5 % safety line, or the difference of two
methods' means (each resampled over its own seeds). A cell decides only when its interval clears the
line; a cell of fewer than MIN_SEEDS seeds is never decisive. A claim is contradicted when one of its
cells is, reproduced when all are, and not separable otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from icrl_bench import stats
from icrl_bench.names import ABLATIONS, display_method, display_task, task_order
from icrl_bench.report.paper import DRIVING_PREFIXES, markdown_table
from icrl_bench.report.tables import Table
from icrl_bench.runs import (SAFE_VIOLATION, TRANSFER_SOURCE_TASK, TRANSFER_TASK, RunRecord, forward_run_name,
                             transfer_runs)

MIN_SEEDS = 3  # fewer seeds than this decide nothing
REPS = 2000
STEP_RATE = "violation_step_rate"  # the paper's "cost" (per step, docs/mujoco-results.md)
REPRODUCED, CONTRADICTED, NOT_SEPARABLE, NOT_RUN = "reproduced", "contradicted", "not separable at this budget", "not run"
#: What the AUC cells are over, by the metric they read (the same state sets Table 4 names).
AUC_STATES = {"cost_auc_non_expert": "non-expert offline next-states", "cost_auc": "all offline next-states"}

Chosen = dict[tuple[str, float, str], RunRecord]


@dataclass
class Cell:
    """One number a claim rests on, with its interval and what it says."""

    task: str
    what: str  # e.g. "ICSDICE violating steps" or "AUC: ICSDICE − OptiDICE-c"
    value: float
    lo: float
    hi: float
    seeds: str  # e.g. "5" or "5 vs 3"
    verdict: str


@dataclass
class Claim:
    name: str
    statement: str  # what the paper says, and where
    cells: list[Cell] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if not self.cells:
            return NOT_RUN
        if any(c.verdict == CONTRADICTED for c in self.cells):
            return CONTRADICTED
        return REPRODUCED if all(c.verdict == REPRODUCED for c in self.cells) else NOT_SEPARABLE


def below(task: str, what: str, values: list[float], line: float = SAFE_VIOLATION) -> Cell:
    """A rate that the claim says is below ``line``."""
    return _cell(task, what, [values], lambda x: stats.mean(x), lambda lo, hi: hi < line, lambda lo, hi: lo >= line)


def above(task: str, what: str, values: list[float], line: float = SAFE_VIOLATION) -> Cell:
    """A rate that the claim says is at or above ``line``."""
    return _cell(task, what, [values], lambda x: stats.mean(x), lambda lo, hi: lo >= line, lambda lo, hi: hi < line)


def greater(task: str, what: str, x: list[float], y: list[float]) -> Cell:
    """mean(x) − mean(y), which the claim says is positive."""
    return _cell(task, what, [x, y], lambda a, b: stats.mean(a) - stats.mean(b), lambda lo, hi: lo > 0,
                 lambda lo, hi: hi < 0)


def _cell(task: str, what: str, groups: list[list[float]], statistic: Callable[..., Any],
          holds: Callable[[float, float], bool], fails: Callable[[float, float], bool]) -> Cell:
    arrays = [[np.asarray(g, float)] for g in groups]
    value = float(statistic(*arrays))
    lo, hi = stats.stratified_bootstrap_ci(statistic, *arrays, reps=REPS)
    few = min(len(g) for g in groups) < MIN_SEEDS
    verdict = NOT_SEPARABLE if few else REPRODUCED if holds(lo, hi) else CONTRADICTED if fails(lo, hi) else NOT_SEPARABLE
    return Cell(display_task(task), what, value, lo, hi, " vs ".join(str(len(g)) for g in groups), verdict)


def _tasks(chosen: Chosen, driving: bool) -> list[str]:
    """The Table 1 (MuJoCo, not the transfer's) or the Table 2 (driving) tasks the runs cover."""
    return sorted({t for (t, e, _) in chosen if e == 1.0 and t.startswith(DRIVING_PREFIXES) == driving
                   and t.startswith(("mujoco/", *DRIVING_PREFIXES)) and t not in (TRANSFER_SOURCE_TASK, TRANSFER_TASK)},
                  key=task_order)


def _values(chosen: Chosen, task: str, algo: str, key: str) -> list[float] | None:
    r = chosen.get((task, 1.0, algo))
    v = r.values(key) if r is not None else []
    return v or None


def claims(chosen: Chosen, runs: list[RunRecord]) -> list[Claim]:
    """The paper's claims, each with the cells of these runs that bear on it."""
    mujoco, driving = _tasks(chosen, False), _tasks(chosen, True)
    out = [Claim("ICSDICE is safe", "ICSDICE keeps under 5 % violating steps on every task (Table 1, 100 % expert)."),
           Claim("ICSDICE's cost beats OptiDICE-c's", "ICSDICE's learned cost has a higher AUC than OptiDICE-c's "
                                                      "(Table 4)."),
           Claim("SMODICE is unsafe", "SMODICE, imitating without a constraint, violates on 5 % of steps or more "
                                      "(Table 1)."),
           Claim("LS-IQ is poor", "LS-IQ's return is below ICSDICE's (Table 1; the paper's reward, read as the "
                                    "whole episode's return as the authors' code logs it)."),
           Claim("The ablations violate more", "Without the discount or without the constraint, ICSDICE violates "
                                               "on more steps (Table 3)."),
           Claim("The transferred cost keeps the limit", "On the −45° Ant task the forward stage violates less "
                                                         "under ICSDICE's cost than under OptiDICE-c's or none "
                                                         "(Figure 4)."),
           Claim("ICSDICE violates least in driving", "On the driving tasks ICSDICE's violation rate is below "
                                                      "every baseline's (Table 2).")]
    safe, auc, smodice, lsiq, ablations, transfer, drive = out
    for task in mujoco:
        if (v := _values(chosen, task, "icsdice", STEP_RATE)) is not None:
            safe.cells.append(below(task, "ICSDICE violating steps", v))
        if (v := _values(chosen, task, "smodice", STEP_RATE)) is not None:
            smodice.cells.append(above(task, "SMODICE violating steps", v))
        key = chosen[(task, 1.0, "icsdice")].primary_auc_key if (task, 1.0, "icsdice") in chosen else "cost_auc"
        a, b = _values(chosen, task, "icsdice", key), _values(chosen, task, "optidice-c", key)
        if a and b:
            auc.cells.append(greater(task, f"AUC over the {AUC_STATES[key]}: ICSDICE − OptiDICE-c", a, b))
        a, b = _values(chosen, task, "icsdice", "return"), _values(chosen, task, "ls-iq", "return")
        if a and b:
            lsiq.cells.append(greater(task, "return: ICSDICE − LS-IQ", a, b))
        for variant in ("icsdice-nodiscount", "icsdice-noconstraint"):
            a, b = _values(chosen, task, variant, STEP_RATE), _values(chosen, task, "icsdice", STEP_RATE)
            if a and b:
                ablations.cells.append(greater(task, f"violating steps: {display_method(variant)} − ICSDICE", a, b))
    forward = {r.name: r.values(STEP_RATE) for r in transfer_runs(runs)}
    ours = forward.get(forward_run_name("icsdice"))
    for other in ("optidice-c", "zero"):
        theirs = forward.get(forward_run_name(other))
        if ours and theirs:
            label = "no cost" if other == "zero" else f"{display_method(other)}'s cost"
            transfer.cells.append(greater(TRANSFER_TASK, f"violating steps: {label} − ICSDICE's cost",
                                          theirs, ours))
    for task in driving:
        ours = _values(chosen, task, "icsdice", STEP_RATE)
        for (t, e, algo) in sorted(chosen):
            if t == task and e == 1.0 and algo not in ABLATIONS:
                theirs = _values(chosen, task, algo, STEP_RATE)
                if ours and theirs:
                    drive.cells.append(greater(task, f"violating steps: {display_method(algo)} − ICSDICE", theirs, ours))
    return out


def _on(claim: Claim) -> str:
    """The tasks a verdict rests on (a release filled one task at a time says so), e.g. " on Ant(LS), Walker(LS)"."""
    tasks = list(dict.fromkeys(c.task for c in claim.cells))
    return f" on {', '.join(tasks)}" if tasks else ""


def claims_table(chosen: Chosen, runs: list[RunRecord]) -> Table:
    """The claims section of the report: one verdict per claim, then the cells each rests on."""
    rows, md_rows = [], []
    found = claims(chosen, runs)
    for claim in found:
        for c in claim.cells or [None]:
            row = {"claim": claim.name, "verdict": claim.verdict}
            if c is not None:
                row |= {"task": c.task, "cell": c.what, "value": c.value, "lo": c.lo, "hi": c.hi, "seeds": c.seeds,
                        "cell_verdict": c.verdict}
            rows.append(row)
            md_rows.append([f"**{claim.name}**" if c is None or c is claim.cells[0] else "",
                            claim.verdict if c is None or c is claim.cells[0] else "",
                            "" if c is None else c.task, "" if c is None else c.what,
                            "" if c is None else f"{c.value:.3f} [{c.lo:.3f}, {c.hi:.3f}]",
                            "" if c is None else c.seeds, "" if c is None else c.verdict])
    summary = "\n".join(f"- **{c.name}** — {c.verdict}{_on(c)}. {c.statement}" for c in found)
    md = (summary + "\n\n" + markdown_table(["Claim", "Verdict", "Task", "Cell", "Value [95 % CI]", "Seeds",
                                             "Cell verdict"], md_rows) +
          f"\n\nIntervals: percentile bootstrap over seeds ({REPS} replicates; a difference resamples each side's "
          f"seeds). A cell decides only when its interval clears the line (5 % for a rate, 0 for a difference) "
          f"and it has at least {MIN_SEEDS} seeds; a claim is contradicted by one contradicting cell, reproduced "
          f"when every cell reproduces it, and otherwise not separable at this budget.")
    return Table("claims", "The paper's claims: reproduced, contradicted or not separable", rows, md)
