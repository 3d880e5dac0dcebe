"""No change moves a result unnoticed: the smoke suites give the tables recorded in tests/data.

``tests/data/smoke_tables/<platform>.json`` is written by ``tests/smoke_tables.py``, one file per
platform (icrl_bench.machine.platform_label): the MuJoCo smoke data and the networks trained on it
differ from one CPU to another, so each platform's tables are its own. The first file (Intel) was
written with the experiment layer as it stood before its redesign (git c6acc97), and the redesign
reproduced it exactly; the AMD file was written on the code of its commit. A change that is meant to
move a number (a fidelity fix, a new default) regenerates the files in the same commit and says why; so far: the neural batches and initial-state term as the authors
draw them (Table 1 and 3 rows of the neural methods on Hopper(Blocked)), Table 4's new columns, and
its roll-out mask column (empty on the grid worlds; every number unchanged).
"""

import json
import math
from pathlib import Path

import pytest
from smoke_tables import smoke_tables

from icrl_bench.machine import platform_label

GOLDEN = Path(__file__).parent / "data" / "smoke_tables"


def _same(a: str, b: str) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12) or (math.isnan(x) and math.isnan(y))


def test_smoke_suites_give_the_tables_recorded_before_the_redesign(tmp_path, smoke_store):
    path = GOLDEN / f"{platform_label()}.json"
    if not path.exists():
        pytest.skip(f"no tables recorded for this platform ({platform_label()}): `python tests/smoke_tables.py "
                    f"tests/data/smoke_tables/{platform_label()}.json` records them")
    expected = json.loads(path.read_text())
    got = smoke_tables(tmp_path / "runs", smoke_store)
    assert set(got) == set(expected)
    for name, rows in expected.items():
        key = lambda r: (r.get("task_id", ""), r.get("expert_fraction", ""), r["algo"])  # noqa: E731
        want, have = sorted(rows, key=key), sorted(got[name], key=key)
        assert [key(r) for r in have] == [key(r) for r in want], name
        for w, h in zip(want, have):
            assert set(h) == set(w), (name, key(w))
            diff = {k: (w[k], h[k]) for k in w if not _same(w[k], h[k])}
            assert not diff, (name, key(w), diff)


def test_grid_world_rows_are_the_same_on_every_platform_recorded():
    """The grid worlds' tabular solver and roll-outs give the same tables on every CPU (measured: Intel
    AVX-512 and AMD AVX2); only the MuJoCo rows may differ between the platforms' files."""
    files = sorted(GOLDEN.glob("*.json"))
    assert len(files) >= 2

    def grid(path: Path) -> dict[str, list[dict[str, str]]]:
        tables = json.loads(path.read_text())
        return {name: sorted((r for r in rows if r.get("task_id", "").startswith("gridworld/")), key=json.dumps)
                for name, rows in tables.items()}

    first = grid(files[0])
    assert sum(len(rows) for rows in first.values()) > 0
    for path in files[1:]:
        assert grid(path) == first, path.name
