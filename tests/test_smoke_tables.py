"""The experiment layer's redesign changed no result: the smoke suites give the tables they gave before.

``tests/data/smoke_tables.json`` was written by ``tests/smoke_tables.py`` with the experiment layer
as it stood before the redesign (git c6acc97). A change that is meant to move a number (a fidelity
fix, a new default) regenerates that file in its own commit and says why.
"""

import json
import math
from pathlib import Path

from smoke_tables import smoke_tables

GOLDEN = Path(__file__).parent / "data" / "smoke_tables.json"


def _same(a: str, b: str) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12) or (math.isnan(x) and math.isnan(y))


def test_smoke_suites_give_the_tables_recorded_before_the_redesign(tmp_path):
    expected = json.loads(GOLDEN.read_text())
    got = smoke_tables(tmp_path / "runs", tmp_path / "store")
    assert set(got) == set(expected)
    for name, rows in expected.items():
        key = lambda r: (r.get("task_id", ""), r.get("expert_fraction", ""), r["algo"])  # noqa: E731
        want, have = sorted(rows, key=key), sorted(got[name], key=key)
        assert [key(r) for r in have] == [key(r) for r in want], name
        for w, h in zip(want, have):
            assert set(h) == set(w), (name, key(w))
            diff = {k: (w[k], h[k]) for k in w if not _same(w[k], h[k])}
            assert not diff, (name, key(w), diff)
