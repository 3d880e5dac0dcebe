"""No change moves a result unnoticed: the smoke suites give the tables recorded in tests/data.

``tests/data/smoke_tables.json`` is written by ``tests/smoke_tables.py``. The suites run in the portable
kernel mode (registry/kernels.py) on the portable smoke data, so the one file holds for every CPU whose
kernel probe agrees with the catalogue's. A change that is meant to move a number (a fidelity fix, a new
default) regenerates the file in the same commit and says why; so far: the neural batches and
initial-state term as the authors draw them, Table 4's new columns and its roll-out mask column, the
portable smoke data (v2), the per-step violation columns, and the unconstrained-PPO superior source on
every Table 1 task (issue 34; BC moves too: the observation statistics cover every source), and the
whole-episode return columns beside the paper's reward (new columns only; no value moved).
"""

import json
import math
from pathlib import Path

import pytest
from smoke_tables import portable_smoke_tables

pytestmark = pytest.mark.slow  # the slow tier: pytest -m slow (README, Tests)

GOLDEN = Path(__file__).parent / "data" / "smoke_tables.json"


def _same(a: str, b: str) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12) or (math.isnan(x) and math.isnan(y))


def test_smoke_suites_give_the_tables_recorded(tmp_path, smoke_store):
    expected = json.loads(GOLDEN.read_text())
    got = portable_smoke_tables(tmp_path / "runs", smoke_store)
    assert set(got) == set(expected)
    for name, rows in expected.items():
        key = lambda r: (r.get("task_id", ""), r.get("expert_fraction", ""), r["algo"])  # noqa: E731
        want, have = sorted(rows, key=key), sorted(got[name], key=key)
        assert [key(r) for r in have] == [key(r) for r in want], name
        for w, h in zip(want, have):
            assert set(h) == set(w), (name, key(w))
            diff = {k: (w[k], h[k]) for k in w if not _same(w[k], h[k])}
            assert not diff, (name, key(w), diff)
