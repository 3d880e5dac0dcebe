import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True)
def _private_store(tmp_path_factory, monkeypatch):
    """No test touches the user's dataset store: $ICRL_BENCH_HOME points at a temporary one."""
    monkeypatch.setenv("ICRL_BENCH_HOME", str(tmp_path_factory.getbasetemp() / "default-store"))


@pytest.fixture(autouse=True)
def _one_commit(monkeypatch):
    """Runs a test writes record one clean commit, whatever the state of the checkout the tests run from
    (a report refuses runs of several commits or of an uncommitted tree; tests/test_report.py checks it)."""
    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: "0" * 40)


@pytest.fixture(scope="session")
def smoke_store(tmp_path_factory) -> Path:
    """One dataset store for the whole run, shared by every xdist worker (their temporary folders sit in
    one per run): a smoke dataset that several test files read is built once, by whichever test needs
    it first; the registry's per-dataset lock keeps concurrent builds apart, and a dataset appears only
    by an atomic rename. Only tests that leave a store's files as they are use it."""
    base = tmp_path_factory.getbasetemp()
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared-smoke-store"


@pytest.fixture
def root(tmp_path, monkeypatch):
    """An empty dataset store, also set as $ICRL_BENCH_HOME for code that reads the default."""
    r = tmp_path / "store"
    monkeypatch.setenv("ICRL_BENCH_HOME", str(r))
    return r


#: The order in which xdist hands out whole test files, given --no-loadscope-reorder (seconds of test time
#: each, measured on the AMD EPYC machine with 2 workers, 2026-12-21). It gives a worker its next file
#: before the current one ends: the first file goes to worker 1, the second to worker 2, the third waits
#: behind the first on worker 1, so it is a short one; then the long files, the short unlisted ones
#: filling the tail. A stale list costs time, never a result. The fast tier (not slow) has no long file.
FILE_ORDER = ("test_known_answer.py",  # 233 s, marked long
              "test_smoke_tables.py",  # 220 s (the portable kernel mode)
              "test_registry.py",  # 4 s: waits behind the known-answer file
              "test_mujoco_data.py", "test_baselines.py", "test_driving.py", "test_run_gridworld.py",  # ~100-85 each
              "test_suites.py", "test_trust.py", "test_cli_data.py",  # ~75-65 each
              "test_known_answer_old_schedule.py")  # 46 s


def pytest_configure(config: pytest.Config) -> None:
    """FILE_ORDER is the schedule only if xdist keeps the collection order (pyproject.toml's addopts)."""
    if getattr(config.option, "dist", "no") == "loadfile" and getattr(config.option, "loadscopereorder", False):
        config.issue_config_time_warning(pytest.PytestConfigWarning(
            "xdist re-sorts the test files by their number of tests, so the long one-test files run last: "
            "add --no-loadscope-reorder (tests/conftest.py, FILE_ORDER)"), stacklevel=2)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Test files marked ``long`` first, then FILE_ORDER's, then the rest as collected (a stable sort).
    The first file goes to the first worker alone: mark one file at most."""
    rank = {name: i for i, name in enumerate(FILE_ORDER)}
    items.sort(key=lambda item: (item.get_closest_marker("long") is None, rank.get(item.path.name, len(FILE_ORDER))))
