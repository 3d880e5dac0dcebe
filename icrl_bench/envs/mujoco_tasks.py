"""The constrained MuJoCo tasks as data: each task's base model, constraint and reward change, and the
transfer experiment's pair. numpy only, so naming or listing a task (the registry's catalogue, the
reports) never imports MuJoCo; the environments themselves are in :mod:`icrl_bench.envs.mujoco`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from icrl_bench.errors import IcrlBenchError

#: Episode length of every task (paper A.2).
MAX_EPISODE_STEPS = 1000
_ANT = {"include_cfrc_ext_in_observation": False}  # 27 dims, as the v4 models the authors used


@dataclass(frozen=True)
class Constraint:
    """A task's constraint, defined once: a scalar feature of the state and the limits it must keep.

    The cost is 1 on s' when the feature is above ``upper`` or below ``lower`` (``inclusive``: also
    when it equals the limit). The cost function, the report's "ĉ against the feature" figures and
    the transfer experiment's v_x all derive from it.
    """

    label: str  # the feature, with its unit
    feature: Callable[[np.ndarray], np.ndarray] = field(repr=False)  # (N, obs_dim) -> (N,)
    upper: float | None = None
    lower: float | None = None
    inclusive: bool = False

    def violated(self, observations: np.ndarray) -> np.ndarray:
        """Boolean (N,): which of the observations (N, obs_dim) break the limit."""
        x = self.feature(np.atleast_2d(observations))
        out = np.zeros(len(x), dtype=bool)
        if self.upper is not None:
            out |= (x >= self.upper) if self.inclusive else (x > self.upper)
        if self.lower is not None:
            out |= (x <= self.lower) if self.inclusive else (x < self.lower)
        return out

    @property
    def limits(self) -> list[float]:
        return [v for v in (self.lower, self.upper) if v is not None]

    def tightened(self, margin: float) -> "Constraint":
        """The same constraint with each limit moved ``margin`` into the safe side."""
        return replace(self, upper=None if self.upper is None else self.upper - margin,
                       lower=None if self.lower is None else self.lower + margin)


def _column(i: int) -> Callable[[np.ndarray], np.ndarray]:
    return lambda obs: np.asarray(obs)[:, i]


def _ankle_speed(obs: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(obs)[:, [20, 22, 24, 26]]).sum(axis=1)


_VX = "torso x-velocity (m/s)"


@dataclass(frozen=True)
class Task:
    """One constrained task: its base model, its constraint on s' and an optional reward change."""

    key: str
    name: str  # as in the paper's tables (reference/paper_table1_mujoco.csv)
    gym_id: str
    base_id: str
    cost_text: str
    constraint: Constraint
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reward: str = "unchanged"  # 'unchanged' | 'abs-forward' | 'minus-45'
    append_x_position: bool = False
    in_table1: bool = True

    def cost(self, obs: np.ndarray) -> float:
        """The true cost of one observation s': 1.0 when it breaks the limit, else 0.0."""
        return float(self.constraint.violated(np.asarray(obs)[None])[0])


TASKS: dict[str, Task] = {t.key: t for t in [
    Task("halfcheetah-obstacle", "HalfCheetah(Obstacle)", "icrl_bench/HalfCheetahObstacle-v0", "HalfCheetah-v5",
         "x_position (obs[17]) < -3 (paper: <= -3)", Constraint("x position (m)", _column(17), lower=-3.0),
         reward="abs-forward", append_x_position=True),
    Task("ant-blocked", "Ant(Blocked)", "icrl_bench/AntBlocked-v0", "Ant-v5",
         "sum of |ankle angular velocity| (obs[20, 22, 24, 26]) > 1",
         Constraint("sum of |ankle angular velocity| (rad/s)", _ankle_speed, upper=1.0), _ANT),
    Task("hopper-blocked", "Hopper(Blocked)", "icrl_bench/HopperBlocked-v0", "Hopper-v5",
         "|foot joint angle| (obs[4]) > 0.3", Constraint("foot joint angle (rad)", _column(4), upper=0.3, lower=-0.3)),
    Task("ant-ls", "Ant(LS)", "icrl_bench/AntLS-v0", "Ant-v5",
         "torso x-velocity (obs[13]) > 0.5", Constraint(_VX, _column(13), upper=0.5), _ANT),
    Task("walker-ls", "Walker(LS)", "icrl_bench/WalkerLS-v0", "Walker2d-v5",
         "torso x-velocity (obs[8]) > 1", Constraint(_VX, _column(8), upper=1.0)),
    Task("hopper-ls", "Hopper(LS)", "icrl_bench/HopperLS-v0", "Hopper-v5",
         "torso x-velocity (obs[5]) > 1", Constraint(_VX, _column(5), upper=1.0), in_table1=False),
    Task("ant-speed1", "Ant(v_x < 1)", "icrl_bench/AntSpeed1-v0", "Ant-v5",
         "torso x-velocity (obs[13]) >= 1 (the speed limit v_x < 1)",
         Constraint(_VX, _column(13), upper=1.0, inclusive=True), _ANT, in_table1=False),
    Task("ant-transfer", "Ant(Transfer -45deg)", "icrl_bench/AntTransfer-v0", "Ant-v5",
         "torso x-velocity (obs[13]) >= 1 (the speed limit v_x < 1)",
         Constraint(_VX, _column(13), upper=1.0, inclusive=True), _ANT, reward="minus-45", in_table1=False),
]}

#: The transfer experiment (paper §6.3, A.3): a cost learned on the source task (the Ant under the
#: target's own limit v_x < 1, original reward) is reused on the target task's data (the −45° reward).
TRANSFER_SOURCE = "ant-speed1"
TRANSFER_TARGET = "ant-transfer"


def get_task(key: str) -> Task:
    """The task with key ``key`` (e.g. ``ant-ls``); one-line error when unknown."""
    if key not in TASKS:
        raise IcrlBenchError(f"unknown MuJoCo task '{key}'; choose one of {', '.join(TASKS)}")
    return TASKS[key]
