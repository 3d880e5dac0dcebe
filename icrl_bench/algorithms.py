"""The interface every method implements, and the registry of methods (by entry point).

A method receives :class:`OfflineData` (the offline transitions with the expert part labelled and
the true cost removed), an :class:`EnvSpec`, its typed config and a seed, and returns a
:class:`TrainResult`: a policy, a learned cost ``ĉ(s)`` (``None`` if the method learns none) and
its training log. Methods are found through the ``icrl_bench.algorithms`` entry-point group, ours
included, so a user's package adds one without touching this code::

    # pyproject.toml of the user's package
    [project.entry-points."icrl_bench.algorithms"]
    mymethod = "mypackage.module:METHOD"      # a Method instance
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
import typing
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Literal, Protocol

import numpy as np

# non_negative, positive and unit_interval are here for a method's config (its fields' range rules)
from icrl_bench.config_fields import check_config, non_negative, parse_overrides, positive, unit_interval  # noqa: F401
from icrl_bench.errors import IcrlBenchError
from icrl_bench.rundir import SeedDir

ENTRY_POINT_GROUP = "icrl_bench.algorithms"
#: Where a neural method trains (the ``device`` field of its config, ``--device``); ``auto``: CUDA
#: when torch sees one.
Device = Literal["auto", "cpu", "cuda"]
DEVICES: tuple[str, ...] = typing.get_args(Device)


@dataclass
class EnvSpec:
    """The environment a dataset came from: enough to roll out a policy and to know its spaces."""

    task: str  # e.g. gridworld/setting1 or mujoco/ant-ls
    kind: str  # "tabular" (discrete states and actions) or "continuous"
    make: Callable[[], Any]  # () -> gymnasium.Env
    observation_space: Any
    action_space: Any
    gamma: float = 0.99
    grid: Any = None  # GridMap for grid worlds
    n_states: int | None = None  # tabular only
    n_actions: int | None = None  # tabular only
    constraint: Any = None  # continuous tasks: the task's Constraint (icrl_bench.envs.mujoco), for evaluation only
    #: dataset arrays -> what a learned cost reads for their next states, where that is not the
    #: features (images of the driving gap task); None: ĉ reads the next observations
    cost_view: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None


@dataclass
class OfflineData:
    """Offline transitions as a method sees them: no true cost unless ``costs`` was asked for.

    ``is_expert`` marks the labelled expert transitions (D^E ⊂ D^O); with ``--expert-fraction``
    below 1 some expert trajectories lose their label and stay in the data unlabelled.
    Observations are already normalised by the harness where the environment is continuous.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    timesteps: np.ndarray
    episode_ids: np.ndarray
    is_expert: np.ndarray
    costs: np.ndarray | None = None
    #: What a learned cost ĉ(s') reads where it is not the next-state features: images of the next
    #: states (N, C, H, W) uint8 (the driving gap constraint); None: ĉ reads ``next_observations``.
    cost_observations: np.ndarray | None = None
    #: The harness's normaliser (raw = normalised · std + mean); None where observations are raw.
    obs_mean: np.ndarray | None = None
    obs_std: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.rewards)


class Policy(Protocol):
    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions for a batch of (normalised) observations."""


class CostFunction(Protocol):
    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Learned cost ĉ(s) in [0, 1] for a batch of (normalised) observations, or of images where
        the data gave ``cost_observations``."""


class TablePolicy:
    """Deterministic tabular policy: the best action of a (S, A) table of scores per state."""

    def __init__(self, scores: np.ndarray):
        self.scores = scores
        self.table = scores.argmax(axis=1)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return self.table[np.asarray(observations, dtype=np.int64)]


class TableCost:
    """ĉ(s) looked up in a table over states."""

    def __init__(self, table: np.ndarray):
        self.table = table

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        return self.table[np.asarray(observations, dtype=np.int64)]


@dataclass
class TrainResult:
    policy: Policy
    cost: CostFunction | None
    log: list[dict[str, Any]] = field(default_factory=list)
    #: Extra arrays worth saving in the run directory (e.g. the support of w* per iteration).
    artifacts: dict[str, np.ndarray] = field(default_factory=dict)
    #: How the cost was read off, for methods that learn no explicit cost (shown in reports).
    cost_note: str = ""


class RunContext:
    """What the harness lends a method while it trains: logging, progress, evaluation, input files."""

    def __init__(self, run_dir: Path | None = None, progress: Callable[[float, str], None] | None = None,
                 evaluate: Callable[[Policy, int | None], dict[str, float]] | None = None,
                 inputs: dict[str, Path] | None = None):
        self.run_dir = run_dir
        self.inputs = dict(inputs or {})  # name -> file (Method.inputs), checked and recorded by the harness
        self.rows: list[dict[str, Any]] = []
        self.warnings: list[str] = []
        self.resumed_seconds = 0.0  # training time spent before a resume (set by a method's checkpoint)
        self._progress = progress or (lambda f, t: None)
        self._evaluate = evaluate

    def log(self, **row: Any) -> None:
        """Append one row to the training log (written as CSV)."""
        self.rows.append(row)

    def warn(self, message: str) -> None:
        """Something the reader of the results must know (saved in the seed's metrics.json, shown by
        the command line and the report)."""
        self.warnings.append(message)

    def progress(self, fraction: float, text: str = "") -> None:
        self._progress(fraction, text)

    def evaluate(self, policy: Policy, episodes: int | None = None) -> dict[str, float]:
        """Roll out ``policy`` on the true environment (for learning curves); {} if unavailable."""
        return self._evaluate(policy, episodes) if self._evaluate else {}

    @property
    def checkpoint_dir(self) -> Path | None:
        """Where a method keeps its resumable state (None outside a run directory)."""
        return None if self.run_dir is None else SeedDir(self.run_dir).checkpoints

    @property
    def cost_file(self) -> Path | None:
        """Where a method saves its learned cost network for other runs (None outside a run directory)."""
        return None if self.run_dir is None else SeedDir(self.run_dir).cost_net


@dataclass(frozen=True)
class Method:
    """A registered method: its name, one line of description, a config class per backend, train()."""

    name: str
    description: str
    #: Env kind ("tabular" / "continuous") -> config dataclass, or its "module:Class" name, imported
    #: only when that backend is used (so a grid-world run need not import torch).
    configs: dict[str, type | str]
    train: Callable[[OfflineData, EnvSpec, Any, int, RunContext], TrainResult]
    task_defaults: dict[str, dict[str, Any]] = field(default_factory=dict)  # task prefix -> overrides
    fixed: dict[str, Any] = field(default_factory=dict)  # what makes a variant (e.g. discounted=False)
    #: Optional: train several members (seeds) as one batched model:
    #: (datas, env, configs, seeds, contexts) -> one TrainResult per member; ``configs`` holds each
    #: member's own config, all equal but in the fields of ``member_sweep``.
    train_batched: Callable[..., list[TrainResult]] | None = None
    #: Config fields that may differ between the members of one batched call, e.g. {"xi_r"} for a sweep.
    member_sweep: frozenset[str] = frozenset()
    #: Optional: the files a run reads besides its datasets, (config, seed) -> {name: path}, e.g. a
    #: cost learned by another run. The harness checks they exist, records their digests (a changed
    #: input re-runs the seed) and passes them as ``RunContext.inputs``.
    inputs: Callable[[Any, int], dict[str, Path]] | None = None
    #: Config fields this method inherits but never reads: ``--set`` of one is refused.
    unused: frozenset[str] = frozenset()
    #: Env kinds whose backend never imports torch: their runs neither import nor seed it (ICSDICE's
    #: tabular one, so the grid-world main job starts 1.8 s sooner). Default: torch is seeded.
    torch_free: frozenset[str] = frozenset()

    def parse_sets(self, kind: str, sets: dict[str, Any]) -> dict[str, Any]:
        """``--set`` values as the typed values of the ``kind`` backend's config fields: strings converted
        to the field's type, typed values kept; one-line error for a field the config lacks, one that is
        fixed (it defines the variant) or one the method never reads."""
        clash = sorted(set(sets) & set(self.fixed))
        if clash:
            raise IcrlBenchError(f"--set {clash[0]}: fixed to {self.fixed[clash[0]]!r} in '{self.name}' (it defines the variant)")
        idle = sorted(set(sets) & self.unused)
        if idle:
            raise IcrlBenchError(f"--set {idle[0]}: '{self.name}' does not use this option")
        if kind not in self.configs:
            raise IcrlBenchError(f"method '{self.name}' has no backend for {kind} environments "
                                 f"(it supports: {', '.join(self.configs)})")
        return parse_overrides(self.config_class(kind), sets, self.name)

    def config(self, kind: str, task: str, sets: dict[str, Any] | None = None) -> Any:
        """The typed config for an env kind: defaults, then the task's defaults, then ``sets``
        (:meth:`parse_sets`), checked (:func:`check_config`)."""
        values: dict[str, Any] = {}
        for prefix, d in self.task_defaults.items():
            if task == prefix or task.startswith(prefix + "/"):
                values.update(d)
        values.update(self.parse_sets(kind, sets or {}))
        cls = self.config_class(kind)
        values.update({k: v for k, v in self.fixed.items() if k in {f.name for f in dataclasses.fields(cls)}})
        return check_config(cls(**values), self.name)

    def settable(self, kind: str) -> set[str]:
        """The config fields of a backend that ``--set`` may change (not the fixed or unused ones)."""
        if kind not in self.configs:
            return set()
        return {f.name for f in dataclasses.fields(self.config_class(kind))} - set(self.fixed) - self.unused

    def config_class(self, kind: str) -> type:
        """The config dataclass of a backend (imported here when ``configs`` names it)."""
        cls = self.configs[kind]
        if isinstance(cls, str):
            module, _, name = cls.partition(":")
            cls = getattr(importlib.import_module(module), name)
        return cls


def one_member(train_members: Callable[..., list[TrainResult]]) -> Callable[..., TrainResult]:
    """The per-seed ``train`` of a batched method (``train_members(datas, env, config, seeds, contexts)``):
    one member through the same code path."""

    def train(data: OfflineData, env: EnvSpec, cfg: Any, seed: int, ctx: RunContext) -> TrainResult:
        return train_members([data], env, cfg, [seed], [ctx])[0]

    return train


def one_config(train_members: Callable[..., list[TrainResult]]) -> Callable[..., list[TrainResult]]:
    """The ``train_batched`` of a method whose members share one config (no ``member_sweep``):
    ``train_members`` given that config."""

    def train_batched(datas: list[OfflineData], env: EnvSpec, configs: list[Any], seeds: list[int],
                      ctxs: list[RunContext]) -> list[TrainResult]:
        if any(c != configs[0] for c in configs):
            raise IcrlBenchError("the members of one batched call differ in their configs; this method has "
                                 "one config for all of them")
        return train_members(datas, env, configs[0], seeds, ctxs)

    return train_batched


#: The policy's log-std floor on the driving tasks (our choice; the config field ``log_std_min`` of
#: BC and of the ICSDICE pipeline (ICSDICE, OptiDICE-c), set per task through ``Method.task_defaults``). The
#: recorded actions are finite differences of velocities written to 0.01 m/s at 25 Hz: a lattice of
#: 0.25 m/s² = 0.031 A_MAX, 86 % (longitudinal) and 99.6 % (lateral) of them exactly 0; the rest of the
#: lateral ones are the spikes that start and stop a lane change (up to ±1). The lateral point mass
#: only stays on the road if the policy damps lateral velocity, and the only rows that show damping
#: are those stopping spikes. With the authors' floor of −20 the NLL fits them by widening σ where
#: they occur (log σ −4.4 elsewhere; the 0.2 % of rows with |a_lat| > 0.1 carry 0.2 % of the mean's
#: gradient |u − μ|/σ²), so the mean ignores them: after 5000 BC steps its lateral response to
#: v_lat = +0.5 m/s is +0.013 (none, or pushing further), and the ego drifts off the road or into a
#: neighbour (velocity, 20 held-out egos: 4 goals, 11 off-road, 5 collisions). With σ ≥ e^−3 ≈ 0.05
#: (about the lattice step) they carry 13 % of it, the response is −0.13 (damping) and 15 of 20 reach
#: the goal (at 20 000 steps, 50 egos: 41 goals against 28). Measured with benchmarks/driving_rollouts.py;
#: −3 beat −2 and −3.5 at 5000 steps.
DRIVING_LOG_STD_MIN = -3.0
POLICY_TASK_DEFAULTS: dict[str, dict[str, float]] = {
    "driving": {"log_std_min": DRIVING_LOG_STD_MIN}, "highd": {"log_std_min": DRIVING_LOG_STD_MIN}}


def continuous_method(name: str, description: str, config: type, train_members: Callable[..., list[TrainResult]],
                      **kwargs: Any) -> Method:
    """A batched continuous-control method: ``train_members(datas, env, config, seeds, contexts)`` for M
    seeds under one config, its one-seed ``train`` derived."""
    return Method(name, description, {"continuous": config}, one_member(train_members),
                  train_batched=one_config(train_members), **kwargs)


@lru_cache(maxsize=1)
def _load_entry_points() -> tuple[dict[str, Method], dict[str, str]]:
    methods: dict[str, Method] = {}
    broken: dict[str, str] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as e:  # noqa: BLE001 - a broken plug-in must not take the others down
            broken[ep.name] = f"entry point '{ep.name}' ({ep.value}) failed to load: {type(e).__name__}: {e}"
            continue
        if not isinstance(obj, Method):
            broken[ep.name] = f"entry point '{ep.name}' ({ep.value}) is not an icrl_bench.algorithms.Method"
            continue
        methods[obj.name] = obj
    for why in broken.values():  # reported once per process; the other methods stay available
        print(f"warning: {why}; skipped", file=sys.stderr)
    return dict(sorted(methods.items())), broken


def available_methods() -> dict[str, Method]:
    """Every method registered under the ``icrl_bench.algorithms`` entry-point group that loads."""
    return dict(_load_entry_points()[0])


def broken_methods() -> dict[str, str]:
    """Entry points of the group that failed to load: name -> the reason (shown by ``icrl-bench algos``)."""
    return dict(_load_entry_points()[1])


def get_method(name: str) -> Method:
    """The method registered as ``name``: its own entry point alone when it has one (a run imports one
    method's code, not every plug-in's), else a search of all of them."""
    if _load_entry_points.cache_info().currsize == 0:
        eps = [ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
        if len(eps) == 1:
            try:
                obj = eps[0].load()
            except Exception:  # noqa: BLE001 - reported, with the others', by the full load below
                obj = None
            if isinstance(obj, Method) and obj.name == name:
                return obj
    methods, broken = _load_entry_points()
    if name in broken:
        raise IcrlBenchError(broken[name])
    if name not in methods:
        raise IcrlBenchError(f"unknown method '{name}'; registered: {', '.join(methods) or 'none'} "
                             f"(see `icrl-bench algos`)")
    return methods[name]
