"""PPO-Lagrangian on top of stable-baselines3's PPO (no maintained library installs next to our pins:
safety-gymnasium, and omnisafe through it, pins gymnasium 0.28.1 / mujoco 2.3; fsrl is not on PyPI;
sb3-contrib has none).

The constrained problem ``max E[R]  s.t.  E[C] <= budget`` (C: the episode cost, budget 0 in the paper)
is solved by its Lagrangian ``E[R] - lambda (E[C] - budget)``:

* :class:`LagrangianVecEnv` gives PPO the reward ``r - lambda * c`` with the current ``lambda``, where
  ``c = info["cost"]``, and records each finished episode's return and cost;
* :class:`DualAscent` updates ``lambda <- clip(lambda + lr * (mean episode cost - budget), 0, max)``
  after every rollout, before PPO's policy update (optionally only after a warm-up, so that a task whose
  random policy violates all the time first learns to stay alive).

Observations are normalised (``VecNormalize``); the statistics are saved next to the policy as
``*_obs_norm.npz`` and :func:`load_policy` applies them again, so a saved policy can be rolled out.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper, VecNormalize

from icrl_bench.envs.mujoco import make_env
from icrl_bench.registry.builders.configs import LagrangianConfig, PpoConfig
from icrl_bench.registry.kernels import with_adam_kwargs

Policy = Callable[[np.ndarray], np.ndarray]


class LagrangianVecEnv(VecEnvWrapper):
    """Shapes the reward to ``r - lambda * info["cost"]`` and keeps per-episode return and cost."""

    def __init__(self, venv, lam: float = 0.0):
        super().__init__(venv)
        self.lam = lam
        self._ret = np.zeros(self.num_envs)
        self._cost = np.zeros(self.num_envs)
        self.finished: list[tuple[float, float]] = []  # (true return, cost) since the last pop

    def reset(self) -> np.ndarray:
        self._ret[:], self._cost[:] = 0.0, 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = np.array([info["cost"] for info in infos], dtype=np.float64)
        self._ret += rewards
        self._cost += costs
        for k in np.flatnonzero(dones):
            self.finished.append((float(self._ret[k]), float(self._cost[k])))
            self._ret[k], self._cost[k] = 0.0, 0.0
        return obs, rewards - self.lam * costs, dones, infos

    def pop_finished(self) -> list[tuple[float, float]]:
        out, self.finished = self.finished, []
        return out

    def running_costs(self) -> np.ndarray:
        return self._cost.copy()


class DualAscent(BaseCallback):
    """Updates lambda after each rollout and reports progress (steps, return, cost, lambda, ETA)."""

    def __init__(self, env: LagrangianVecEnv, cfg: LagrangianConfig | None, total: int, label: str,
                 report: Callable[[float, str], None]):
        super().__init__()
        self.env, self.cfg, self.total, self.label, self.report = env, cfg, total, label, report
        self.history: list[dict[str, float]] = []
        self._recent: list[tuple[float, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        done = self.env.pop_finished()
        self._recent = (self._recent + done)[-20:]
        costs = [c for _, c in done] or list(self.env.running_costs())  # no episode ended: use partial ones
        mean_cost = float(np.mean(costs))
        if self.cfg is not None and self.num_timesteps >= self.cfg.warmup_steps:
            lam = self.env.lam + self.cfg.lambda_lr * (mean_cost - self.cfg.budget)
            self.env.lam = float(np.clip(lam, 0.0, self.cfg.lambda_max))
        ret = float(np.mean([r for r, _ in self._recent])) if self._recent else float("nan")
        cost = float(np.mean([c for _, c in self._recent])) if self._recent else mean_cost
        self.history.append({"steps": int(self.num_timesteps), "return": ret, "cost": cost, "lambda": self.env.lam})
        lam_text = f" λ {self.env.lam:.2f}" if self.cfg is not None else ""
        progress = f"{format_step_count(self.num_timesteps)}/{format_step_count(self.total)}"
        self.report(min(self.num_timesteps / self.total, 1.0),
                    f"{self.label} {progress} ret {ret:.0f} cost {cost:.2f}{lam_text}")


def format_step_count(n: int) -> str:
    """A step count for progress text: ``12.3k`` below 100k steps, ``250k`` from there."""
    return f"{n / 1000:.1f}k" if n < 100_000 else f"{n // 1000}k"


def quiet(model: BaseAlgorithm) -> BaseAlgorithm:
    """``model`` with a logger that writes nowhere: SB3's default one makes an empty /tmp/SB3-<time>
    folder at every ``learn`` call, even at verbose 0."""
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def train_ppo(task: str, max_episode_steps: int, cfg: PpoConfig, lagrangian: LagrangianConfig | None, seed: int,
              out: Path, report: Callable[[float, str], None], label: str = "ppo-lag") -> dict[str, Any]:
    """Train PPO (PPO-Lagrangian when ``lagrangian`` is given) and save ``out``.zip / _obs_norm.npz / .json.

    A finished stage is loaded instead of retrained, so a killed build resumes after it.
    """
    files = stage_files(out)
    if all(p.exists() for p in files.values()):
        return json.loads(files["log"].read_text())
    kwargs = {} if cfg.terminate_when_unhealthy else {"terminate_when_unhealthy": False}
    if lagrangian is not None and lagrangian.cost_margin:
        kwargs["cost_margin"] = lagrangian.cost_margin  # trains on the tightened limit; rolled out on the true one
    venv = DummyVecEnv([lambda: make_env(task, max_episode_steps=max_episode_steps, **kwargs) for _ in range(cfg.n_envs)])
    lag_env = LagrangianVecEnv(venv, lam=lagrangian.lambda_init if lagrangian else 0.0)
    env = VecNormalize(lag_env, norm_obs=True, norm_reward=cfg.normalize_reward, gamma=cfg.gamma)
    model = PPO("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                learning_rate=cfg.learning_rate, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                clip_range=cfg.clip_range, ent_coef=cfg.ent_coef, policy_kwargs=with_adam_kwargs(
                    {"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init}, sb3_default={"eps": 1e-5}),
                seed=seed, device="cpu", verbose=0)
    callback = DualAscent(lag_env, lagrangian, cfg.total_steps, label, report)
    t0 = time.perf_counter()
    quiet(model).learn(cfg.total_steps, callback=callback)
    seconds = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(files["policy"])
    np.savez(files["obs_norm"], mean=env.obs_rms.mean, var=env.obs_rms.var, clip_obs=env.clip_obs, epsilon=env.epsilon)
    log = {"algorithm": "PPO-Lagrangian" if lagrangian else "PPO", "ppo": asdict(cfg),
           "lagrangian": asdict(lagrangian) if lagrangian else None, "seed": seed,
           "final_lambda": lag_env.lam if lagrangian else None, "train_seconds": seconds,
           "steps_per_second": cfg.total_steps / seconds, "history": callback.history}
    tmp = files["log"].with_suffix(".tmp")
    tmp.write_text(json.dumps(log))
    tmp.replace(files["log"])  # written last: its presence marks the stage as finished
    return log


def stage_files(out: Path) -> dict[str, Path]:
    """The files a PPO stage writes, from its path stem."""
    return {"policy": out.with_suffix(".zip"), "obs_norm": out.with_name(out.name + "_obs_norm.npz"),
            "log": out.with_suffix(".json")}


class SavedPolicy:
    """A saved PPO(-Lagrangian) policy as ``obs -> action``, with its observation normalisation.

    A stochastic one samples its actions from torch's generator; :meth:`reseed` (called by the roll-out at
    each reset) makes every episode depend on its own seed only, not on what the process ran before."""

    def __init__(self, policy_zip: str | Path, obs_norm_npz: str | Path, deterministic: bool = True) -> None:
        self.model = PPO.load(str(policy_zip), device="cpu")
        z = np.load(obs_norm_npz)
        self.mean, self.std, self.clip = z["mean"], np.sqrt(z["var"] + float(z["epsilon"])), float(z["clip_obs"])
        self.deterministic = deterministic

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(np.clip((obs - self.mean) / self.std, -self.clip, self.clip),
                                       deterministic=self.deterministic)
        return action

    def reseed(self, seed: int) -> None:
        """Seed the action sampling (nothing to seed for a deterministic policy)."""
        if not self.deterministic:
            torch.manual_seed(seed)


def load_policy(policy_zip: str | Path, obs_norm_npz: str | Path, deterministic: bool = True) -> SavedPolicy:
    """A saved PPO(-Lagrangian) policy as ``obs -> action`` (mean action, or sampled with ``deterministic=False``)."""
    return SavedPolicy(policy_zip, obs_norm_npz, deterministic)
