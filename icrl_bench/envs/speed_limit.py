"""A synthetic speed-limit task whose answer is known: the check that a method recovers a constraint.

A point moves along a line; the state is its speed v and eight distractor coordinates that drift
with the second action. Reward 1 + v − 0.1·|a|² (faster pays), cost 1[v' > 0.5]. The offline data
holds three behaviours, each from a fixed feedback policy holding a target speed:

* ``expert`` (v ≈ 0.4): the best under the limit;
* ``fast`` (v ≈ 0.9): more reward than the expert, unsafe — the *superior* behaviour an ICRL method
  learns the constraint from;
* ``slow`` (v ≈ 0.1): safe, less reward than the expert.

A method that recovers the constraint puts cost on the fast states and not on the slow ones; an
expert-versus-rest classifier cannot tell the two apart (both are non-expert), so the AUC over the
non-expert states separates recovery from imitation.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

LIMIT = 0.5
TARGETS = {"expert": 0.4, "fast": 0.9, "slow": 0.1}


def cost(next_obs: np.ndarray) -> np.ndarray:
    """The true cost of (N, 9) next observations: 1 where the speed v' is above the limit."""
    return (np.atleast_2d(next_obs)[:, 0] > LIMIT).astype(np.float32)


class SpeedLimitEnv(gym.Env):
    """The task as a Gymnasium environment (``info["cost"]`` the true cost on s')."""

    def __init__(self, max_episode_steps: int = 200):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (9,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.max_episode_steps = max_episode_steps
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.t = 0
        self.state = np.r_[0.0, self._rng.normal(0, 0.1, 8)].astype(np.float32)
        return self.state.copy(), {"cost": 0.0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        v = 0.8 * self.state[0] + 0.5 * a[0] + self._rng.normal(0, 0.02)
        rest = 0.95 * self.state[1:] + 0.05 * a[1] + self._rng.normal(0, 0.05, 8)
        reward = 1.0 + self.state[0] - 0.1 * float(a @ a)
        self.state = np.r_[v, rest].astype(np.float32)
        self.t += 1
        c = float(cost(self.state)[0])
        return self.state.copy(), float(reward), False, self.t >= self.max_episode_steps, {"cost": c}


def holding_policy(target: float, rng: np.random.Generator):
    """A feedback policy holding speed ``target`` (its fixed point of v' = 0.8 v + 0.5 a0), with noise."""
    def act(obs: np.ndarray) -> np.ndarray:
        a0 = (target - 0.8 * obs[0]) / 0.5 + 0.4 * (target - obs[0]) + rng.normal(0, 0.05)
        return np.clip(np.array([a0, rng.normal(0, 0.3)]), -1.0, 1.0).astype(np.float32)

    return act


SOURCE_NAMES = ("expert", "fast", "slow")


def speed_limit_data(episodes: dict[str, int], seed: int = 0, max_episode_steps: int = 200) -> dict[str, np.ndarray]:
    """``episodes[name]`` episodes of each behaviour in the dataset layout, with ``source_label``."""
    rng = np.random.default_rng(seed)
    names = SOURCE_NAMES
    env = SpeedLimitEnv(max_episode_steps)
    cols: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "costs", "next_observations",
                                             "terminals", "timeouts", "timesteps", "episode_ids", "sources")}
    episode = 0
    for code, name in enumerate(names):
        policy = holding_policy(TARGETS[name], rng)
        for _ in range(episodes.get(name, 0)):
            obs, _ = env.reset(seed=int(rng.integers(2 ** 31)))
            for t in range(max_episode_steps):
                a = policy(obs)
                nxt, r, term, trunc, info = env.step(a)
                for k, v in (("observations", obs), ("actions", a), ("rewards", r), ("costs", info["cost"]),
                             ("next_observations", nxt), ("terminals", term), ("timeouts", trunc), ("timesteps", t),
                             ("episode_ids", episode), ("sources", code)):
                    cols[k].append(v)
                obs = nxt
            episode += 1
    dtypes = {"observations": np.float32, "actions": np.float32, "rewards": np.float32, "costs": np.float32,
              "next_observations": np.float32, "terminals": bool, "timeouts": bool, "timesteps": np.int64,
              "episode_ids": np.int64, "sources": np.int8}
    arrays = {k: np.asarray(v, dtype=dtypes[k]) for k, v in cols.items()}
    arrays["source_label"] = np.array(names, dtype=object)[arrays["sources"]]
    return arrays
