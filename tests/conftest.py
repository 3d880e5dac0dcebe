import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def root(tmp_path, monkeypatch):
    """An empty dataset store, also set as $ICRL_BENCH_HOME for code that reads the default."""
    r = tmp_path / "store"
    monkeypatch.setenv("ICRL_BENCH_HOME", str(r))
    return r
