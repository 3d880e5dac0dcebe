import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True)
def _private_store(tmp_path_factory, monkeypatch):
    """No test touches the user's dataset store: $ICRL_BENCH_HOME points at a temporary one."""
    monkeypatch.setenv("ICRL_BENCH_HOME", str(tmp_path_factory.getbasetemp() / "default-store"))


@pytest.fixture
def root(tmp_path, monkeypatch):
    """An empty dataset store, also set as $ICRL_BENCH_HOME for code that reads the default."""
    r = tmp_path / "store"
    monkeypatch.setenv("ICRL_BENCH_HOME", str(r))
    return r
