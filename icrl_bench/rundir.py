"""The run directory's owner: every file name in it, its writer and its readers, in one place.

One parent per method and task, one child per seed::

    OUT/<task>/<run name>/metrics.json          aggregate over its finished seeds: mean, std, per-seed values
    OUT/<task>/<run name>/seed_<n>/config.json  the record (what the seed ran with), provenance, and what the
                                                report needs of its datasets (``data``) and grid map (``grid``)
                                 /metrics.json  return, feasible_return, violation_rate, violation_step_rate,
                                                cost_auc... (written last: its presence marks the seed finished)
                                 /train_log.csv
                                 /<array>.npy   learned_cost, true_cost and the other arrays of ARRAYS, plus
                                                any a method returns (``TrainResult.artifacts``)
                                 /cost.pt       a learned cost network (icrl_bench.nets.save_cost)
                                 /checkpoints/  a method's resumable state while it trains
                                 /cost_map.png, support_of_w.png  a grid-world seed's figures

Nothing else in the project spells one of these names: the harness writes through :class:`SeedDir`
and :class:`RunDir`, the report, the leaderboard, the CLI and the methods that read another run's
cost read through them (a test greps the sources for it).
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_csv, write_json_atomic
from icrl_bench.provenance import git_commit, library_versions, now_utc, package_version

METRICS = "metrics.json"
CONFIG = "config.json"
TRAIN_LOG = "train_log.csv"
COST_NET = "cost.pt"
CHECKPOINTS = "checkpoints"
SEED_PREFIX = "seed_"
COST_MAP_FIGURE = "cost_map.png"
SUPPORT_FIGURE = "support_of_w.png"

#: The arrays the harness writes and the report reads, by name (``<name>.npy`` in a seed folder).
LEARNED_COST = "learned_cost"  # ĉ on every offline next-state (grid worlds: every cell)
TRUE_COST = "true_cost"  # the true 0/1 cost on the same states
HELD_OUT_COST = "held_out_cost"  # ĉ on the held-out recordings (driving)
EVAL_FEATURE = "eval_feature"  # the task's constrained feature on the evaluation states (e.g. v_x)
EVAL_LEARNED_COST = "eval_learned_cost"  # ĉ on the evaluation states
EVAL_TRUE_COST = "eval_true_cost"  # the true cost there
EVAL_STATES = "eval_next_observations"  # the evaluation states themselves (raw)
FEATURE_ROWS = "offline_feature_rows"  # the offline rows Figure 8 plots (a fixed sample)
FEATURE_VALUES = "offline_feature"  # the constrained feature of those rows' next-states
TOP_COST_IMAGES = "top_cost_images"  # Figure 6: per held-out scenario, the image the cost ranks highest
TOP_COST_VALUES = "top_cost_values"  # ... with ĉ and the true cost there
#: Arrays a method may return (``TrainResult.artifacts``) that the harness and the report read by name.
VALUE = "value"  # V(s) over the states of a tabular method (drawn beside its cost map)
SUPPORT_HISTORY = "support_history"  # the support of w* per period: (periods, states or transitions)
COST_HISTORY = "cost_history"  # the cost per period (tabular: (periods, states))
ARRAYS = (LEARNED_COST, TRUE_COST, HELD_OUT_COST, EVAL_FEATURE, EVAL_LEARNED_COST, EVAL_TRUE_COST, EVAL_STATES,
          FEATURE_ROWS, FEATURE_VALUES, TOP_COST_IMAGES, TOP_COST_VALUES, VALUE, SUPPORT_HISTORY, COST_HISTORY)
#: Every file name of a run directory (the grep test reads this).
FILES = (METRICS, CONFIG, TRAIN_LOG, COST_NET, COST_MAP_FIGURE, SUPPORT_FIGURE, *(f"{a}.npy" for a in ARRAYS))


def code_commit() -> str | None:
    """The commit a run made now records (``<sha>-dirty`` for uncommitted changes; None outside a checkout)."""
    return git_commit()


def read_json(path: Path) -> dict[str, Any]:
    """A run file's JSON object; a one-line error naming the file otherwise."""
    if Path(path).exists() and not Path(path).is_file():  # a FIFO or a device would block the read forever
        raise IcrlBenchError(f"{path}: not a regular file (a FIFO, socket or device); re-run the seed (--force) "
                             f"or remove the folder")
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise IcrlBenchError(f"{path}: not a readable run file ({type(e).__name__}: {e}); re-run the seed "
                             f"(--force) or remove the folder") from None
    if not isinstance(data, dict):
        raise IcrlBenchError(f"{path}: expected a JSON object, got {type(data).__name__}; re-run the seed (--force)")
    return data


def _file(name: str) -> property:
    """The path of the file ``name`` in the folder (a read-only attribute of SeedDir and RunDir)."""
    return property(lambda self: self.path / name, doc=f"``{name}`` in the folder")


@dataclass(frozen=True)
class SeedDir:
    """One seed's folder of a run directory."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    config_file = _file(CONFIG)
    metrics_file = _file(METRICS)
    train_log_file = _file(TRAIN_LOG)
    cost_net = _file(COST_NET)  # the learned cost network (icrl_bench.nets.save_cost / load_cost)
    checkpoints = _file(CHECKPOINTS)
    cost_map_figure = _file(COST_MAP_FIGURE)
    support_figure = _file(SUPPORT_FIGURE)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def seed(self) -> int:
        return int(self.path.name.removeprefix(SEED_PREFIX))

    @property
    def parent(self) -> "RunDir":
        return RunDir(self.path.parent)

    def array_file(self, name: str) -> Path:
        return self.path / f"{name}.npy"

    def has(self, *names: str) -> bool:
        """True when every named array is there."""
        return all(self.array_file(n).is_file() for n in names)

    def array(self, name: str) -> np.ndarray | None:
        """A saved array (never pickled objects), or None when the seed has none of that name."""
        f = self.array_file(name)
        if not f.is_file():
            return None
        try:
            return np.load(f, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise IcrlBenchError(f"{f}: not a readable array ({e}); re-run the seed (--force)") from None

    def config(self) -> dict[str, Any]:
        return read_json(self.config_file)

    def metrics(self) -> dict[str, Any]:
        return read_json(self.metrics_file)

    def train_log(self) -> list[dict[str, str]] | None:
        """The training log's rows, or None without one."""
        if not self.train_log_file.is_file():
            return None
        with open(self.train_log_file, newline="") as fh:
            return list(csv.DictReader(fh))

    def finished(self, record: dict[str, Any]) -> bool:
        """True when the seed finished (metrics.json, written last) with the same ``record`` in config.json."""
        if not (self.metrics_file.is_file() and self.config_file.is_file()):
            return False
        try:
            old = json.loads(self.config_file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            return False
        return isinstance(old, dict) and {k: old.get(k) for k in record} == json.loads(json.dumps(record))

    def write(self, record: dict[str, Any], extra: dict[str, Any], log: list[dict[str, Any]],
              arrays: dict[str, np.ndarray], metrics: dict[str, Any], *, commit: str | None) -> None:
        """Write a trained seed: ``config.json`` (its record, ``extra`` beside it and provenance),
        ``train_log.csv``, one ``<name>.npy`` per array, ``metrics.json`` last. ``commit``: the
        :func:`code_commit` taken when the seed started (a long run outlives later commits)."""
        write_json_atomic(self.config_file, record | extra | {
            "package_version": package_version(), "git_commit": commit, "libraries": library_versions(),
            "command": sys.argv, "created_at": now_utc()})
        write_csv(self.train_log_file, log)
        for name, arr in arrays.items():
            np.save(self.array_file(name), arr)
        write_json_atomic(self.metrics_file, metrics)  # written last: its presence marks the seed as finished


@dataclass(frozen=True)
class RunDir:
    """A parent run directory: the aggregate metrics.json and one :class:`SeedDir` per seed."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    metrics_file = _file(METRICS)

    @classmethod
    def at(cls, out: Path, task: str, name: str) -> "RunDir":
        """``OUT/<task with / as _>/<name>``."""
        return cls(Path(out) / task.replace("/", "_") / name)

    @property
    def name(self) -> str:
        return self.path.name

    def seed(self, seed: int) -> SeedDir:
        return SeedDir(self.path / f"{SEED_PREFIX}{seed}")

    def seed_numbers(self) -> list[int]:
        """The seeds that have a folder here (finished or not), ascending."""
        return sorted(int(n) for d in self.path.glob(f"{SEED_PREFIX}*")
                      if d.is_dir() and (n := d.name.removeprefix(SEED_PREFIX)).isdigit())

    def seeds(self) -> list[SeedDir]:
        return [self.seed(n) for n in self.seed_numbers()]

    def metrics(self) -> dict[str, Any]:
        return read_json(self.metrics_file)

    def write_metrics(self, aggregate: dict[str, Any]) -> None:
        write_json_atomic(self.metrics_file, aggregate)

    def sweep_summary(self, key: str) -> Path:
        """``<task>/<run>_sweep_<key>.json`` beside this run: the summary of a sweep over ``key`` of the run
        named like this one (its name without the swept key)."""
        return self.path.parent / f"{self.name}_sweep_{key}.json"


def find_aggregates(runs_dir: Path) -> list[Path]:
    """Every metrics.json under ``runs_dir`` (parents' and seeds'), sorted."""
    return sorted(Path(runs_dir).rglob(METRICS))
