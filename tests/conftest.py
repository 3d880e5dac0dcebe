import os

import pytest

from icrl_bench.machine import platform_label
from icrl_bench.registry.catalog import PLATFORMS

os.environ.setdefault("MPLBACKEND", "Agg")

#: Whether the catalogue holds pins made on this machine's platform. Where it does not, MuJoCo builds
#: give bytes nobody pinned: the suite keeps them (marked unpinned, as a user would with the same
#: variable; subprocesses inherit it), and the comparison with recorded smoke tables skips.
PINNED_PLATFORM = platform_label() in PLATFORMS
if not PINNED_PLATFORM:
    os.environ["ICRL_BENCH_ACCEPT_UNPINNED"] = "1"


@pytest.fixture
def enforce_pins(monkeypatch):
    """Builds off the pins are refused, as on a pinned platform, whatever this machine is."""
    monkeypatch.delenv("ICRL_BENCH_ACCEPT_UNPINNED", raising=False)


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
