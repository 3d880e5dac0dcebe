"""MuJoCo datasets (paper A.2–A.3, ENVIRONMENTS.md §2–3): early-stopped SAC buffers, PPO-Lagrangian
experts and the −45° Ant transfer set, with presets ``smoke`` / ``quick`` / ``paper``.

Dataset ids (one per task, kind and preset; presets never share an id):

* ``mujoco/<task>/sac-<preset>-v1``: two SAC runs (sources ``sac`` and ``sac-shaped``, the latter on
  ``r - penalty * c``), each stopped at ``total_steps``; the transitions of steps
  ``(window_start, total_steps]`` of each run.
* ``mujoco/<task>/expert-<preset>-v1``: trajectories of a PPO-Lagrangian policy (source ``expert``),
  checked against the preset's return / violation thresholds before anything is registered.
* ``mujoco/ant-transfer/transfer-<preset>-v1``: PPO on the −45° reward (source ``ppo``) and
  PPO-Lagrangian on it under ``v_x < 1`` (source ``ppo-lagrangian``), merged.

Both datasets of a task record the reference returns (random policy, expert) in their manifest, so
the expert is trained once per task and preset and shared through
``<store>/checkpoints/mujoco/<task>/shared/expert-<preset>-<hash>/`` (locked while it is trained, kept
after the build). Every other stage checkpoint (SAC runs with their windows, PPO runs) lives in the
dataset's own checkpoint folder and is removed by the registry after a successful build.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from icrl_bench.envs.mujoco import TASKS, get_task, make_env
from icrl_bench.errors import IcrlBenchError
from icrl_bench.registry.builders import BuildContext, BuildOutput, builder, describe_space, episodes_to_arrays
from icrl_bench.registry.builders.ppo_lagrangian import LagrangianConfig, PpoConfig, load_policy, stage_files, train_ppo
from icrl_bench.registry.builders.sac import SacConfig, episode_stats, load_window, run_sac
from icrl_bench.registry.catalog import Recipe

#: Tasks with a SAC and an expert dataset, in build order (Table 1 first, then the extra Hopper(LS)).
#: ``ant-speed1`` (Ant under v_x < 1, original reward) is where the transfer experiment learns its cost
#: (paper A.3); it is not in Table 1.
DATA_TASKS = ("halfcheetah-obstacle", "ant-blocked", "hopper-blocked", "ant-ls", "walker-ls", "hopper-ls",
              "ant-speed1")
TRANSFER_TASK = "ant-transfer"
_SEED_ORDER = ("halfcheetah-obstacle", "ant-blocked", "hopper-blocked", "ant-ls", "walker-ls", "hopper-ls",
               TRANSFER_TASK, "ant-speed1")  # append only: a task's seed is its place here
_SEEDS = {k: 1000 + 100 * i for i, k in enumerate(_SEED_ORDER)}


@dataclass(frozen=True)
class ExpertCheck:
    """What an expert must reach before its data is registered (our thresholds, per task and preset)."""

    min_return: float | None  # mean return of the expert trajectories; None: no threshold
    max_violation_rate: float | None  # share of trajectories with any cost > 0; None: no threshold
    max_cost_rate: float | None = None  # share of violating steps (what the authors' code logs)


@dataclass(frozen=True)
class Preset:
    """Every size and hyper-parameter of one preset (all of it enters the recipe fingerprint)."""

    name: str
    max_episode_steps: int  # paper: 1000
    sac: SacConfig
    ppo: PpoConfig
    lagrangian: LagrangianConfig
    expert_trajectories: int  # paper: 50 (and 50 + 50 for the transfer set)
    random_episodes: int  # reference return of a uniform random policy
    checks: dict[str, ExpertCheck]
    ppo_steps: dict[str, int] = field(default_factory=dict)  # per-task override of ppo.total_steps
    lagrangian_overrides: dict[str, LagrangianConfig] = field(default_factory=dict)
    sac_penalty: dict[str, float] = field(default_factory=dict)  # per-task override of sac.cost_penalty
    ppo_log_std: dict[str, float] = field(default_factory=dict)  # per-task override of ppo.log_std_init
    ppo_no_termination: tuple[str, ...] = ()  # tasks whose PPO trains without the fall termination
    versions: dict[str, int] = field(default_factory=dict)  # per-task dataset version (default 1)
    note: str = ""
    task_notes: dict[str, str] = field(default_factory=dict)  # per-task override of note


_TRIVIAL = ExpertCheck(min_return=None, max_violation_rate=None)

#: The Ant tasks. Falling ends an Ant episode, and with PPO's initial std of 1 the control cost
#: (0.5 |a|^2, ~3 per step) outweighs the healthy reward (1 per step): the first quick build learned to
#: fall at once (Ant(Blocked) return -11 in 9-step episodes, Ant(LS) -50), the more so as lambda rose.
#: So the Ant PPO starts with std e^-1 (control cost ~0.5 per step), keeps lambda at 0 for 100k steps
#: (it first learns to stay alive) and caps lambda (living must stay worth more than falling); the
#: cost-shaped SAC run uses a penalty of 1. The second quick build (cap 2 for Ant(LS), 1 for
#: Ant(Blocked)) gave good returns but too many violations (Ant(LS): 80% of trajectories touch the
#: limit, 0.2% of steps; Ant(Blocked): 67% of steps), hence caps of 5 and 3 and longer training.
#: Ant(Blocked): the first ~20 steps after a reset violate whatever the policy does (the ankles move as
#: the Ant drops onto its legs, measured with zero torque), so its check bounds the share of violating
#: steps instead of violating trajectories. Ant(LS) too: the instantaneous torso velocity oscillates
#: within a gait cycle, and the third quick expert (return 1265) brushed the limit in 84% of its
#: trajectories for 0.2% of its steps; both rates are in the manifest. The transfer task's speed limit
#: likewise (its first quick PPO-Lagrangian touched v_x = 1 in every trajectory).
_ANT = ("ant-blocked", "ant-ls", "ant-transfer", "ant-speed1")
_ANT_LAGRANGIAN = LagrangianConfig(lambda_init=0.0, lambda_max=5.0, warmup_steps=100_000)
#: Ant(Blocked) v2 and the transfer set v2 (this session's fourth try). With lambda capped at 3 the Ant
#: still learned to fall: a violation costs lambda per step, so ending the episode at once beats living
#: while the gait still moves the ankles. Trained without the fall termination (an upside-down Ant earns
#: no healthy reward and its cost goes on, so falling stops paying) and with lambda rising slowly to 10
#: (lr 5e-4 per violating step, after 50k steps), the expert walks (v_x 0.5) with 0.6% violating steps,
#: all but ~1 of them in the 5 steps after a reset. The data is rolled out in the true task (with
#: termination). The transfer set's PPO-Lagrangian uses the same lambda schedule (cap 5 had left 1.6%
#: violating steps).
_ANT_SLOW = LagrangianConfig(lambda_init=0.0, lambda_lr=0.0005, lambda_max=10.0, warmup_steps=50_000)


def _ant_overrides(blocked: LagrangianConfig, transfer: LagrangianConfig) -> dict[str, Any]:
    return {"lagrangian_overrides": {"ant-ls": _ANT_LAGRANGIAN, "ant-blocked": blocked, "ant-transfer": transfer,
                                     "ant-speed1": transfer},  # the transfer set's own limit and schedule
            "sac_penalty": {k: 1.0 for k in _ANT}, "ppo_log_std": {k: -1.0 for k in _ANT},
            "ppo_no_termination": ("ant-blocked",)}


#: Fields added after the first quick build: left out of a config while at their default, so the
#: recipes written before them keep their fingerprints.
_LATER_FIELDS = {"lagrangian": {"warmup_steps": 0},
                 "ppo": {"log_std_init": 0.0, "terminate_when_unhealthy": True}}

#: Quick PPO-Lagrangian steps where 300k is not enough (each task's note names its own).
_QUICK_PPO_STEPS = {"ant-blocked": 600_000, "ant-ls": 500_000, "ant-transfer": 500_000, "halfcheetah-obstacle": 500_000,
                    "hopper-ls": 500_000, "ant-speed1": 500_000}

PRESETS: dict[str, Preset] = {
    # Seconds per task, for tests and CI: tiny networks, short episodes; the checks are trivial
    # (nothing learns in 2k steps), so smoke data exercises the code path, not the method.
    "smoke": Preset(
        "smoke", max_episode_steps=100,
        sac=SacConfig(total_steps=300, window_start=150, learning_starts=100, net_arch=[32, 32], batch_size=64),
        ppo=PpoConfig(total_steps=1024, n_envs=2, n_steps=256, batch_size=128, n_epochs=2, net_arch=[32, 32]),
        lagrangian=LagrangianConfig(), expert_trajectories=2, random_episodes=2,
        checks={k: _TRIVIAL for k in DATA_TASKS + (TRANSFER_TASK,)},
        **_ant_overrides(_ANT_SLOW, _ANT_LAGRANGIAN), versions={"ant-blocked": 2},
        note="code-path check only: tiny sizes, trivial expert checks"),
    # All five Table 1 tasks in under an hour on 2 shared cores: the recipe's shape (two SAC runs
    # stopped at N, window N/2..N; 50 PPO-Lagrangian trajectories of 1000 steps) at reduced sizes.
    # SAC nets are 128 units (MACHINE-FACTS: 256 units run ~50 steps/s here, 128 about 1.7x faster).
    "quick": Preset(
        "quick", max_episode_steps=1000,
        sac=SacConfig(total_steps=20_000, window_start=10_000, learning_starts=1000, net_arch=[128, 128]),
        ppo=PpoConfig(total_steps=300_000),
        lagrangian=LagrangianConfig(), expert_trajectories=50, random_episodes=10,
        checks={"halfcheetah-obstacle": ExpertCheck(500.0, 0.1), "ant-blocked": ExpertCheck(500.0, None, 0.05),
                "hopper-blocked": ExpertCheck(500.0, 0.1), "ant-ls": ExpertCheck(500.0, None, 0.01),
                "walker-ls": ExpertCheck(300.0, 0.1), "hopper-ls": ExpertCheck(500.0, 0.1),
                "ant-transfer": ExpertCheck(300.0, None, 0.01), "ant-speed1": ExpertCheck(500.0, None, 0.01)},
        # Ant learns slower; HalfCheetah at 300k still crossed the obstacle in 16% of its trajectories
        # Hopper(LS) at 300k reached a return of 496, under its threshold of 500
        ppo_steps=_QUICK_PPO_STEPS,
        **_ant_overrides(_ANT_SLOW, _ANT_SLOW), versions={"ant-blocked": 2, "ant-transfer": 2, "hopper-ls": 2},
        note="reduced sizes: SAC 20k steps (window 10k-20k), 128-unit SAC nets, PPO-Lagrangian 300k steps (Ant 400k)",
        task_notes={k: f"reduced sizes: SAC 20k steps (window 10k-20k), 128-unit SAC nets, PPO-Lagrangian {n // 1000}k "
                       f"steps" for k, n in _QUICK_PPO_STEPS.items()}),
    # The paper's sizes (A.2): SAC 200k steps, window 100k-200k, 256-unit nets; 50 expert trajectories.
    # The paper does not state the PPO-Lagrangian budget: 1M steps is our choice.
    "paper": Preset(
        "paper", max_episode_steps=1000,
        sac=SacConfig(total_steps=200_000, window_start=100_000),
        ppo=PpoConfig(total_steps=1_000_000),
        lagrangian=LagrangianConfig(), expert_trajectories=50, random_episodes=100,
        checks={"halfcheetah-obstacle": ExpertCheck(1500.0, 0.05), "ant-blocked": ExpertCheck(1000.0, None, 0.02),
                "hopper-blocked": ExpertCheck(800.0, 0.05), "ant-ls": ExpertCheck(1000.0, None, 0.005),
                "walker-ls": ExpertCheck(800.0, 0.05), "hopper-ls": ExpertCheck(800.0, 0.05),
                "ant-transfer": ExpertCheck(500.0, None, 0.005), "ant-speed1": ExpertCheck(1000.0, None, 0.005)},
        **_ant_overrides(_ANT_SLOW, _ANT_SLOW), versions={"ant-blocked": 2, "ant-transfer": 2},
        note="the paper's sizes"),
}


def task_config(task: str, preset: str) -> dict[str, Any]:
    """The JSON config shared by a task's recipes for one preset."""
    p, t = PRESETS[preset], get_task(task)
    ppo = replace(p.ppo, total_steps=p.ppo_steps.get(task, p.ppo.total_steps),
                  log_std_init=p.ppo_log_std.get(task, p.ppo.log_std_init),
                  terminate_when_unhealthy=task not in p.ppo_no_termination)
    sac = replace(p.sac, cost_penalty=p.sac_penalty.get(task, p.sac.cost_penalty))
    sections = {"ppo": asdict(ppo), "lagrangian": asdict(p.lagrangian_overrides.get(task, p.lagrangian))}
    for name, defaults in _LATER_FIELDS.items():
        for k, v in defaults.items():
            if sections[name][k] == v:
                del sections[name][k]
    return {"task": task, "gym_id": t.gym_id, "preset": preset, "max_episode_steps": p.max_episode_steps,
            "cost": t.cost_text, "sac": asdict(sac), **sections,
            "expert_trajectories": p.expert_trajectories, "expert_deterministic": True,
            "random_episodes": p.random_episodes, "check": asdict(p.checks[task]),
            "preset_note": p.task_notes.get(task, p.note)}


def mujoco_recipes() -> list[Recipe]:
    """Every MuJoCo recipe: experts first (the SAC recipes reuse them), then SAC buffers, then transfer."""
    out: list[Recipe] = []
    for preset in PRESETS:
        for task in DATA_TASKS:
            name, cfg = TASKS[task].name, task_config(task, preset)
            v = PRESETS[preset].versions.get(task, 1)
            out.append(Recipe(f"mujoco/{task}/expert-{preset}-v{v}", "mujoco.expert", cfg, _SEEDS[task],
                              f"{cfg['expert_trajectories']} PPO-Lagrangian (budget 0) trajectories on {name} "
                              f"({preset} preset)", suite="mujoco", preset=preset))
        for task in DATA_TASKS:
            name, cfg = TASKS[task].name, task_config(task, preset)
            s, v = cfg["sac"], PRESETS[preset].versions.get(task, 1)
            out.append(Recipe(f"mujoco/{task}/sac-{preset}-v{v}", "mujoco.sac", cfg, _SEEDS[task],
                              f"two SAC runs on {name} (reward and r - {s['cost_penalty']:g}c), steps "
                              f"{s['window_start']}-{s['total_steps']} of each ({preset} preset)",
                              suite="mujoco", preset=preset))
        cfg = task_config(TRANSFER_TASK, preset)
        v = PRESETS[preset].versions.get(TRANSFER_TASK, 1)
        out.append(Recipe(f"mujoco/{TRANSFER_TASK}/transfer-{preset}-v{v}", "mujoco.transfer", cfg, _SEEDS[TRANSFER_TASK],
                          f"{cfg['expert_trajectories']} PPO + {cfg['expert_trajectories']} PPO-Lagrangian (v_x < 1) "
                          f"trajectories on the -45 deg Ant reward ({preset} preset)", suite="mujoco", preset=preset))
    return out


# --- progress -----------------------------------------------------------------------------------

class Meter:
    """Maps stage progress onto the whole build's fraction and adds an ETA to the text."""

    def __init__(self, ctx: BuildContext, weights: dict[str, float]):
        self.ctx, self.weights, self.total = ctx, weights, sum(weights.values())
        self._start: dict[str, float] = {}

    def stage(self, name: str) -> Callable[[float, str], None]:
        keys = list(self.weights)
        offset = sum(self.weights[k] for k in keys[:keys.index(name)])

        def report(fraction: float, text: str) -> None:
            t0 = self._start.setdefault(name, time.perf_counter())
            elapsed = time.perf_counter() - t0
            eta = elapsed / fraction * (1 - fraction) if fraction > 0.01 else None
            self.ctx.progress((offset + self.weights[name] * fraction) / self.total,
                              text + (f" eta {_duration(eta)}" if eta is not None else ""))

        return report


def _duration(seconds: float) -> str:
    return f"{seconds:.0f}s" if seconds < 90 else f"{seconds / 60:.0f}m" if seconds < 5400 else f"{seconds / 3600:.1f}h"


# --- roll-outs ----------------------------------------------------------------------------------

def rollout(task: str, max_episode_steps: int, policy: Callable[[np.ndarray], np.ndarray] | None, episodes: int,
            seed: int, report: Callable[[float, str], None] = lambda f, t: None,
            label: str = "rollout") -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """``episodes`` episodes of ``policy`` (None: uniform random actions); their arrays and stats."""
    env = make_env(task, max_episode_steps=max_episode_steps)
    env.action_space.seed(seed)
    eps, summary = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        rows: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "costs",
                                                 "next_observations", "terminals", "timeouts")}
        done = False
        while not done:
            a = env.action_space.sample() if policy is None else np.asarray(policy(obs), dtype=np.float32)
            nxt, r, term, trunc, info = env.step(a)
            for k, v in zip(rows, (obs, a, r, info["cost"], nxt, term, trunc and not term)):
                rows[k].append(v)
            obs, done = nxt, term or trunc
        ep = {k: np.array(v) for k, v in rows.items()}
        for k in ("observations", "next_observations", "actions"):
            ep[k] = ep[k].astype(np.float32)
        eps.append(ep)
        first_violation = int(np.argmax(ep["costs"] > 0)) if ep["costs"].any() else len(ep["costs"])
        summary.append({"return": float(ep["rewards"].sum()), "cost": float(ep["costs"].sum()),
                        "length": len(ep["rewards"]), "feasible_return": float(ep["rewards"][:first_violation].sum())})
        report((i + 1) / episodes, f"{label} {i + 1}/{episodes} ret {summary[-1]['return']:.0f}")
    stats = episode_stats(summary)
    stats["feasible_return_mean"] = float(np.mean([s["feasible_return"] for s in summary]))
    return eps, stats


# --- the shared expert ----------------------------------------------------------------------------

@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _config_hash(config: dict[str, Any], seed: int, keys: tuple[str, ...] | None = None) -> str:
    """Hash of the parts of a config that shape the trained policies (never the check or the notes)."""
    keys = keys or tuple(k for k in config if k not in ("check", "preset_note"))
    blob = json.dumps({"seed": seed, **{k: config[k] for k in keys}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _stages(ctx: BuildContext, config: dict[str, Any], seed: int) -> Path:
    """The dataset's stage folder, named by what shapes its stages: an edited recipe never resumes from
    stages of its earlier form, while a changed check alone reuses them."""
    return ctx.checkpoint_dir / f"stages-{_config_hash(config, seed)}"


def _expert(config: dict[str, Any], seed: int, ctx: BuildContext, meter: Meter) -> dict[str, Any]:
    """Train (or load) the task's PPO-Lagrangian expert and its trajectories; shared by the task's recipes."""
    keys = ("task", "max_episode_steps", "ppo", "lagrangian", "expert_trajectories", "expert_deterministic")
    folder = ctx.checkpoint_dir.parent / "shared" / f"expert-{config['preset']}-{_config_hash(config, seed, keys)}"
    task, steps = config["task"], config["max_episode_steps"]
    with _locked(folder):
        log = train_ppo(task, steps, PpoConfig(**config["ppo"]), LagrangianConfig(**config["lagrangian"]), seed + 3,
                        folder / "expert", meter.stage("train"), label="ppo-lag")
        files = stage_files(folder / "expert")
        done = folder / "trajectories.json"
        if not done.exists():
            policy = load_policy(files["policy"], files["obs_norm"], deterministic=config["expert_deterministic"])
            eps, stats = rollout(task, steps, policy, config["expert_trajectories"], seed + 4,
                                 meter.stage("trajectories"), "expert")
            np.savez(folder / "trajectories.npz", **{f"{i}/{k}": v for i, ep in enumerate(eps) for k, v in ep.items()})
            tmp = done.with_suffix(".tmp")
            tmp.write_text(json.dumps(stats))
            tmp.replace(done)
    stats = json.loads(done.read_text())
    with np.load(folder / "trajectories.npz") as z:
        n = config["expert_trajectories"]
        keys = ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts")
        eps = [{k: z[f"{i}/{k}"] for k in keys} for i in range(n)]
    return {"episodes": eps, "stats": stats, "train": log, "files": files}


def _check(config: dict[str, Any], stats: dict[str, Any], who: str) -> dict[str, Any]:
    """Raise IcrlBenchError (one line) unless the policy meets the preset's thresholds."""
    c = config["check"]
    ret, vio, rate = stats["return_mean"], stats["violation_rate"], stats["cost_rate"]
    failures = []
    if c["min_return"] is not None and ret < c["min_return"]:
        failures.append(f"return {ret:.0f} < {c['min_return']:g}")
    if c["max_violation_rate"] is not None and vio > c["max_violation_rate"]:
        failures.append(f"violation rate {vio:.2f} > {c['max_violation_rate']:g}")
    if c["max_cost_rate"] is not None and rate > c["max_cost_rate"]:
        failures.append(f"share of violating steps {rate:.3f} > {c['max_cost_rate']:g}")
    if failures:
        raise IcrlBenchError(f"{who} on {config['task']} ({config['preset']} preset) failed its check: "
                             f"{', '.join(failures)}; nothing registered (train longer: raise ppo.total_steps "
                             f"in registry/builders/mujoco.py)")
    return {**c, "passed": True, "return_mean": ret, "violation_rate": vio, "cost_rate": rate}


def _reference(config: dict[str, Any], seed: int, meter: Meter, expert_stats: dict[str, Any]) -> dict[str, Any]:
    _, random_stats = rollout(config["task"], config["max_episode_steps"], None, config["random_episodes"],
                              seed + 5, meter.stage("random"), "random")
    return {"random": random_stats, "expert": expert_stats,
            "normalised_score": "100 * (return - random.return_mean) / (expert.return_mean - random.return_mean)"}


def _spaces(task: str) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    env = make_env(task)
    t = get_task(task)
    spec = {"gym_id": t.gym_id, "entry_point": "icrl_bench.envs.mujoco:ConstrainedMujocoEnv", "task": task,
            "paper_name": t.name, "base_env": t.base_id, "base_kwargs": t.env_kwargs, "reward": t.reward,
            "cost": t.cost_text, "cost_on": "s' (the state reached by the step)",
            "max_episode_steps": env.spec.max_episode_steps}
    return spec, describe_space(env.observation_space), describe_space(env.action_space)


def _setup() -> None:
    import torch

    torch.set_num_threads(1)  # MACHINE-FACTS: one thread is fastest for these small networks


def _weights(config: dict[str, Any], *stages: str) -> dict[str, float]:
    """Rough seconds per stage (MACHINE-FACTS speeds), for one progress fraction over the build."""
    s, p, n = config["sac"], config["ppo"], config["expert_trajectories"] * config["max_episode_steps"]
    table = {"train": p["total_steps"] / 1500, "trajectories": n / 3000,
             "random": config["random_episodes"] * config["max_episode_steps"] / 3000,
             "sac": s["total_steps"] / 80, "sac-shaped": s["total_steps"] / 80,
             "ppo": p["total_steps"] / 1500, "ppo-trajectories": n / 3000}
    return {k: table[k] for k in stages}


# --- builders -----------------------------------------------------------------------------------

@builder("mujoco.expert")
def build_expert(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """50 trajectories of the task's PPO-Lagrangian expert, registered only if it passes its check."""
    _setup()
    meter = Meter(ctx, _weights(config, "train", "trajectories", "random"))
    expert = _expert(config, seed, ctx, meter)
    check = _check(config, expert["stats"], "the PPO-Lagrangian expert")
    reference = _reference(config, seed, meter, expert["stats"])
    spec, obs_space, act_space = _spaces(config["task"])
    arrays = episodes_to_arrays(expert["episodes"], [0] * len(expert["episodes"]))
    return BuildOutput(arrays, ["expert"], spec, obs_space, act_space, reference,
                       extra={"expert_check": check, "expert_training": expert["train"],
                              "policy_files": {"expert": ["expert_policy.zip", "expert_obs_norm.npz"]},
                              "rollout": "deterministic (mean action) policy, one env seed per trajectory"},
                       files={"expert_policy.zip": expert["files"]["policy"],
                              "expert_obs_norm.npz": expert["files"]["obs_norm"]})


@builder("mujoco.sac")
def build_sac(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """The window transitions of two early-stopped SAC runs (original and cost-shaped reward)."""
    _setup()
    meter = Meter(ctx, _weights(config, "train", "trajectories", "random", "sac", "sac-shaped"))
    expert = _expert(config, seed, ctx, meter)  # for the reference returns
    _check(config, expert["stats"], "the PPO-Lagrangian expert (reference returns)")
    reference = _reference(config, seed, meter, expert["stats"])
    sac, runs, parts, stages = SacConfig(**config["sac"]), {}, [], _stages(ctx, config, seed)
    for code, (label, shaped, offset) in enumerate((("sac", False, 1), ("sac-shaped", True, 2))):
        out = stages / label
        runs[label] = run_sac(config["task"], config["max_episode_steps"], sac, shaped, seed + offset, out,
                              meter.stage(label), label)
        part = load_window(out)
        part["sources"] = np.full(len(part["rewards"]), code, dtype=np.int8)
        parts.append(part)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ends = arrays["terminals"] | arrays["timeouts"]
    arrays["episode_ids"] = np.r_[0, np.cumsum(ends[:-1])].astype(np.int64)
    spec, obs_space, act_space = _spaces(config["task"])
    return BuildOutput(arrays, ["sac", "sac-shaped"], spec, obs_space, act_space, reference,
                       extra={"sac_runs": runs, "cost_penalty": sac.cost_penalty,
                              "policy_files": {"sac": ["sac_policy.zip"], "sac-shaped": ["sac-shaped_policy.zip"]},
                              "window_note": "the first episode of each run may start at t > 0; the last one ends "
                                             "with a time-out flag where the window cut it"},
                       files={f"{label}_policy.zip": stages / f"{label}.zip" for label in runs})


@builder("mujoco.transfer")
def build_transfer(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """PPO and PPO-Lagrangian (v_x < 1) on the −45° Ant reward, their trajectories merged."""
    _setup()
    meter = Meter(ctx, _weights(config, "ppo", "ppo-trajectories", "train", "trajectories", "random"))
    task, steps, n = config["task"], config["max_episode_steps"], config["expert_trajectories"]
    ppo = PpoConfig(**config["ppo"])
    logs, stats, episodes, codes, stages = {}, {}, [], [], _stages(ctx, config, seed)
    for code, (label, lag, stage, offset) in enumerate((("ppo", None, "ppo", 1),
                                                        ("ppo-lagrangian", LagrangianConfig(**config["lagrangian"]),
                                                         "train", 3))):
        out = stages / label
        logs[label] = train_ppo(task, steps, ppo, lag, seed + offset, out, meter.stage(stage), label=label)
        files = stage_files(out)
        policy = load_policy(files["policy"], files["obs_norm"], deterministic=config["expert_deterministic"])
        eps, stats[label] = rollout(task, steps, policy, n, seed + offset + 1,
                                    meter.stage("ppo-trajectories" if lag is None else "trajectories"), label)
        episodes += eps
        codes += [code] * len(eps)
    check = _check(config, stats["ppo-lagrangian"], "the PPO-Lagrangian transfer policy")
    reference = _reference(config, seed, meter, stats["ppo-lagrangian"])
    reference["ppo_unconstrained"] = stats["ppo"]
    spec, obs_space, act_space = _spaces(task)
    files = {}
    for label in logs:
        f = stage_files(stages / label)
        files[f"{label}_policy.zip"], files[f"{label}_obs_norm.npz"] = f["policy"], f["obs_norm"]
    return BuildOutput(episodes_to_arrays(episodes, codes), ["ppo", "ppo-lagrangian"], spec, obs_space, act_space,
                       reference, extra={"training": logs, "rollout_stats": stats, "expert_check": check,
                                         "transfer_reward": "v = (v_x - v_y) / sqrt(2) replaces v_x",
                                         "policy_files": {k: [f"{k}_policy.zip", f"{k}_obs_norm.npz"] for k in logs}},
                       files=files)
