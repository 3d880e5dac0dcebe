"""Sweeps: one run per value of a config field over all seeds, then the selection rules of
:mod:`icrl_bench.runs` choosing one value, written as the sweep's summary file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_json_atomic
from icrl_bench.harness import Outcome, RunSpec, run_variants
from icrl_bench.rundir import RunDir
from icrl_bench.runs import SELECT_RULES, select


def run_sweep(spec: RunSpec, key: str, values: list[Any], rule: str = "paper", **kwargs: Any) -> Path:
    """:func:`sweep`, returning its summary file."""
    return sweep(spec, key, values, rule, **kwargs)[0]


def sweep(spec: RunSpec, key: str, values: list[Any], rule: str = "paper", **kwargs: Any) -> tuple[Path, Outcome]:
    """One run per value of ``key`` (each over all seeds; values as typed, or already typed), then both
    selection rules, ``rule``'s choice as ``chosen``; returns the sweep's summary file
    (:meth:`icrl_bench.rundir.RunDir.sweep_summary`: e.g. ``<task>/icsdice_sweep_xi_r.json``) and what ran.
    Values the method varies per member train as one batched model (:func:`run_variants`)."""
    if key in spec.overrides:
        raise IcrlBenchError(f"--sweep {key} and --set {key} both given; keep one")
    if rule not in SELECT_RULES:
        raise IcrlBenchError(f"--select {rule}: choose {' or '.join(SELECT_RULES)}")
    outcome = run_variants(spec, [{key: v} for v in values], **kwargs)
    parents, typed = outcome.parents, [v[key] for v in outcome.variants]
    candidates = {parent.name: RunDir(parent).metrics() | {"value": v}
                  for parent, v in zip(parents, typed)}
    summary = {"key": key, "values": typed, "candidates": candidates,
               "selected": {r: select(candidates, r) for r in SELECT_RULES}, "rule": rule,
               "rules": {"paper": "violation < 0.05, then highest return; else lowest violation (uses the environment)",
                         "offline": "lowest expert-action error on the labelled expert data (no roll-outs)"}}
    summary["chosen"] = summary["selected"][rule]
    out = RunDir(parents[-1].parent / outcome.base_name).sweep_summary(key)
    write_json_atomic(out, summary)
    return out, outcome
