"""The hyper-parameters of the data builders' agents, apart from the agents themselves, so that the
catalogue (and the command line's choices) can name them without importing stable-baselines3."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class PpoConfig:
    """PPO hyper-parameters (SB3 defaults unless noted; 4 envs x minibatch 256 is the fastest
    setting we measured here: 1,000 (Ant) to 2,500 (HalfCheetah) steps/s on 2 CPU cores)."""

    total_steps: int
    n_envs: int = 4
    n_steps: int = 512  # per env and rollout: 2048 transitions per update
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    normalize_reward: bool = True
    log_std_init: float = 0.0  # initial log std of the Gaussian policy (SB3 default 0)
    terminate_when_unhealthy: bool = True  # False: train without the fall termination (our choice, Ant(Blocked))


@dataclass(frozen=True)
class LagrangianConfig:
    """Dual ascent on the episode cost (paper: cost budget 0; step size and cap: our choice)."""

    budget: float = 0.0
    lambda_init: float = 1.0
    lambda_lr: float = 0.005  # per unit of mean episode cost (number of violating steps)
    lambda_max: float = 50.0
    warmup_steps: int = 0  # lambda stays at lambda_init (no dual ascent) for the first steps (our choice)
    cost_margin: float = 0.0  # the dual ascent's cost puts the limit this far into the safe side (our choice)


@dataclass(frozen=True)
class SacConfig:
    """One SAC run (SB3 defaults unless noted)."""

    total_steps: int  # paper: 200k, stopped there
    window_start: int  # keep the transitions of steps (window_start, total_steps]; paper: 100k
    learning_starts: int = 100  # SB3 default
    net_arch: list[int] = field(default_factory=lambda: [256, 256])  # paper Table 5 / SB3 default
    batch_size: int = 256
    learning_rate: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    cost_penalty: float = 5.0  # shaped run: r - penalty * c (our choice: above the per-step reward scale)
