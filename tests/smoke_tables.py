"""The smoke suites' tables, as plain rows: what the experiment layer must reproduce exactly.

``python tests/smoke_tables.py OUT.json`` runs the suites below on smoke data in a temporary folder
and writes their tables (run paths left out), computed in the portable kernel mode (registry/kernels.py);
``tests/data/smoke_tables.json`` was written this way, and ``test_smoke_tables.py`` checks that the
current code still gives the same tables.
"""

from __future__ import annotations

import csv
import json
import sys
import tempfile
from pathlib import Path

from icrl_bench.registry import kernels
from icrl_bench.report import build_report
from icrl_bench.harness import RunOptions
from icrl_bench.executors import run_suite
from icrl_bench.suites import SuitePlan

#: (suite, tasks) pairs: every grid setting; the Table 1 and Table 3 methods on one cheap MuJoCo task.
SUITES = (("gridworld", None), ("table1", ["mujoco/hopper-blocked"]), ("table3", ["mujoco/hopper-blocked"]))
TABLES = ("table1", "table3", "table4")
PATH_COLUMNS = ("run",)


def smoke_tables(out: Path, root: Path) -> dict[str, list[dict[str, str]]]:
    """Run the smoke suites into ``out`` (data in store ``root``); the rows of each table."""
    for suite, tasks in SUITES:
        results, _ = run_suite(SuitePlan(suite, "smoke", tasks=tasks), RunOptions(out=out, root=root), report=False)
        failed = [r for r in results if r.status == "failed"]
        if failed:
            raise RuntimeError(f"{failed[0].job.label()}: {failed[0].error}")
    # one report of every run, tables alone; from whatever checkout the tests run (its state is not the point)
    report = build_report(out, out / "report", figures=False, allow_mixed=True)
    tables = {}
    for name in TABLES:
        with open(report.parent / "tables" / f"{name}.csv", newline="") as fh:
            tables[name] = [{k: v for k, v in row.items() if k not in PATH_COLUMNS} for row in csv.DictReader(fh)]
    return tables


def _worker(out: str, root: str, report) -> dict[str, list[dict[str, str]]]:
    return smoke_tables(Path(out), Path(root))


def portable_smoke_tables(out: Path, root: Path) -> dict[str, list[dict[str, str]]]:
    """:func:`smoke_tables` in a worker process started in the portable kernel mode."""
    return kernels.run_portable(_worker, str(out), str(root))


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        rows = portable_smoke_tables(Path(tmp) / "runs", Path(tmp) / "store")
    Path(sys.argv[1]).write_text(json.dumps(rows, indent=1, sort_keys=True) + "\n")
    print(f"wrote {sys.argv[1]}: " + ", ".join(f"{k} {len(v)} rows" for k, v in rows.items()))
