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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Test files marked ``long`` first (a stable sort): xdist hands out whole files in collection
    order, the first few to the first worker, so the longest file (the known-answer test, about a
    third of the suite's time in one process) starts at once and the workers finish together. Mark one
    file at most: two long files at the front would go to the same worker."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)
