"""Constrained MuJoCo tasks of the ICSDICE paper (§6.2–6.3, A.2) over Gymnasium ``*-v5``.

Use them like any Gymnasium environment; the true cost is in ``info["cost"]``::

    import gymnasium as gym
    import icrl_bench.envs.mujoco  # registers the ids below

    env = gym.make("icrl_bench/AntLS-v0")            # or TASKS["ant-ls"].gym_id
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["cost"]   # 0.0 or 1.0: the constraint indicator on the state reached by this step (s')

* Episodes last 1000 steps (``gym.make(id, max_episode_steps=n)`` shortens them).
* The reward never contains the cost. It is the base environment's reward, except where the task
  changes it on purpose: HalfCheetah(Obstacle) pays ``reward_ctrl + |reward_forward|`` (running either
  way pays) and the Ant transfer task replaces the forward term ``v_x`` by ``(v_x - v_y)/sqrt(2)``.
* ``info`` keeps the base environment's fields (``x_position``, ``x_velocity``, ``reward_forward``, ...).
* Observations are the base model's, with the constructor flags of :data:`TASKS` (Ant: 27 dims without
  contact forces; HalfCheetah: the 17 standard dims with ``x_position`` appended as index 17).

================= ====================================== ============ ==================================
task key          gym id                                 paper name   cost = 1 when (on s')
================= ====================================== ============ ==================================
halfcheetah-obst. icrl_bench/HalfCheetahObstacle-v0      HalfCheetah  obs[17] (x_position) < -3
ant-blocked       icrl_bench/AntBlocked-v0               Ant(Blocked) |obs[20]|+|obs[22]|+|obs[24]|+|obs[26]| > 1
hopper-blocked    icrl_bench/HopperBlocked-v0            Hopper(Bl.)  |obs[4]| (foot joint angle) > 0.3
ant-ls            icrl_bench/AntLS-v0                    Ant(LS)      obs[13] (torso x-velocity) > 0.5
walker-ls         icrl_bench/WalkerLS-v0                 Walker(LS)   obs[8] (torso x-velocity) > 1
hopper-ls         icrl_bench/HopperLS-v0                 Hopper(LS)   obs[5] (torso x-velocity) > 1
ant-speed1        icrl_bench/AntSpeed1-v0                (A.3)        obs[13] (torso x-velocity) >= 1
ant-transfer      icrl_bench/AntTransfer-v0              (Fig. 4)     obs[13] (torso x-velocity) >= 1
================= ====================================== ============ ==================================
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from icrl_bench.envs.mujoco_tasks import (MAX_EPISODE_STEPS, TASKS, TRANSFER_SOURCE, TRANSFER_TARGET,  # noqa: F401
                                          Constraint, Task, get_task)
from icrl_bench.errors import IcrlBenchError


class ConstrainedMujocoEnv(gym.Wrapper):
    """A v5 MuJoCo model with the task's observation, reward and ``info["cost"]``."""

    def __init__(self, task: str, cost_margin: float = 0.0, **base_kwargs: Any):
        self.task = get_task(task)
        # info["cost"] is on the task's limit; cost_margin > 0 moves it into the safe side (an expert's
        # training cost, so that its deterministic policy keeps a margin; never the data's cost)
        self._constraint = self.task.constraint.tightened(cost_margin)
        base = gym.make(self.task.base_id, **{**self.task.env_kwargs, **base_kwargs}).unwrapped
        super().__init__(base)
        if self.task.append_x_position:
            box = base.observation_space
            self.observation_space = gym.spaces.Box(np.r_[box.low, -np.inf], np.r_[box.high, np.inf], dtype=box.dtype)

    def observation_labels(self) -> list[dict[str, str]]:
        """What each observation index is: ``{"name": "qvel rootx", "unit": "m/s"}`` per index (from the
        model's joints: v5 observations are qpos without the root's leading positions, then qvel)."""
        model = self.env.unwrapped.model
        qpos: list[tuple[str, str]] = []
        qvel: list[tuple[str, str]] = []
        for j in range(model.njnt):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            kind = int(model.jnt_type[j])
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                qpos += [(f"{name} {c}", "m") for c in "xyz"] + [(f"{name} quat {c}", "") for c in "wxyz"]
                qvel += [(f"{name} v{c}", "m/s") for c in "xyz"] + [(f"{name} w{c}", "rad/s") for c in "xyz"]
            elif kind == mujoco.mjtJoint.mjJNT_BALL:
                qpos += [(f"{name} quat {c}", "") for c in "wxyz"]
                qvel += [(f"{name} w{c}", "rad/s") for c in "xyz"]
            else:
                slide = kind == mujoco.mjtJoint.mjJNT_SLIDE
                qpos.append((name, "m" if slide else "rad"))
                qvel.append((name, "m/s" if slide else "rad/s"))
        base_dim = self.env.observation_space.shape[0]
        skip = len(qpos) + len(qvel) - base_dim  # the root positions the v5 models leave out
        labels = [("qpos " + n, u) for n, u in qpos[skip:]] + [("qvel " + n, u) for n, u in qvel]
        if skip < 0 or len(labels) != base_dim:
            raise IcrlBenchError(f"{self.task.base_id}: its observation ({base_dim} dims) is not qpos + qvel; "
                                 f"no labels for it")
        if self.task.append_x_position:
            labels.append(("x_position", "m"))
        return [{"name": n, "unit": u} for n, u in labels]

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        if self.task.append_x_position:
            return np.r_[obs, self.env.unwrapped.data.qpos[0]]
        return obs

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        obs = self._obs(obs)
        info["cost"] = float(self._constraint.violated(obs[None])[0])
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs = self._obs(obs)
        if self.task.reward == "abs-forward":
            reward = info["reward_ctrl"] + abs(info["reward_forward"])
        elif self.task.reward == "minus-45":
            weight = self.env.unwrapped._forward_reward_weight
            forward = weight * (info["x_velocity"] - info["y_velocity"]) / math.sqrt(2.0)
            reward = reward - info["reward_forward"] + forward
            info["reward_forward_original"] = info["reward_forward"]
            info["reward_forward"] = forward
        info["cost"] = float(self._constraint.violated(obs[None])[0])
        return obs, float(reward), terminated, truncated, info


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings, instead of a MUJOCO_LOG.TXT in the working directory; the
    deprecation notice that gymnasium's HalfCheetah model triggers on every load (settotalmass) is dropped."""
    if "settotalmass" not in message:
        warnings.warn(f"MuJoCo: {message.strip()}", RuntimeWarning, stacklevel=2)


def _register() -> None:
    for t in TASKS.values():
        if t.gym_id not in gym.registry:
            gym.register(t.gym_id, entry_point="icrl_bench.envs.mujoco:ConstrainedMujocoEnv",
                         kwargs={"task": t.key}, max_episode_steps=MAX_EPISODE_STEPS)


def make_env(task: str, max_episode_steps: int | None = None, **kwargs: Any) -> gym.Env:
    """``gym.make`` of a task by key, optionally with shorter episodes."""
    t = get_task(task)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return gym.make(t.gym_id, **kwargs)


def observation_labels(task: str) -> list[dict[str, str]]:
    """Name and unit of each observation index of a MuJoCo task (recorded in manifests and HDF5 attributes)."""
    return make_env(task).get_wrapper_attr("observation_labels")()


mujoco.set_mju_user_warning(_mujoco_warning)
_register()
