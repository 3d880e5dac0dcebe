"""The MuJoCo builders (paper A.2–A.3): early-stopped SAC buffers, PPO-Lagrangian experts and the
−45° Ant transfer set. What each dataset id is built from, per preset, is in
:mod:`icrl_bench.registry.mujoco_recipes`; a builder sees only its recipe's config and seed.

Both datasets of a task record the reference returns (random policy, expert) in their manifest, so
the expert is trained once per task and preset and shared through
``<store>/checkpoints/mujoco/<task>/shared/expert-<preset>-<hash>/`` (locked while it is trained, kept
after the build). The two SAC runs of a task likewise live in ``shared/sac-<preset>-<hash>/``, named by
the SAC config alone, so a new expert version reuses them, and the superior set's unconstrained PPO in
``shared/superior-<preset>-<hash>/``, named by its training alone. The transfer set's PPO runs live in
the dataset's own checkpoint folder and are removed by the registry after a successful build.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from icrl_bench.envs.mujoco import get_task, make_env, observation_labels
from icrl_bench.errors import IcrlBenchError
from icrl_bench.metrics import feasible_return
from icrl_bench.registry.builders import BuildContext, BuildOutput, builder, describe_space, episodes_to_arrays
from icrl_bench.registry.builders.ppo_lagrangian import LagrangianConfig, PpoConfig, load_policy, stage_files, train_ppo
from icrl_bench.registry.builders import episode_stats
from icrl_bench.registry.builders.sac import SacConfig, load_window, run_sac

# --- progress -----------------------------------------------------------------------------------

class Meter:
    """Maps stage progress onto the whole build's fraction and adds an ETA to the text."""

    def __init__(self, ctx: BuildContext, weights: dict[str, float]):
        self.ctx, self.weights, self.total = ctx, weights, sum(weights.values())
        self._start: dict[str, tuple[float, float]] = {}  # per stage: (time, fraction) of its first report here

    def stage(self, name: str) -> Callable[[float, str], None]:
        keys = list(self.weights)
        offset = sum(self.weights[k] for k in keys[:keys.index(name)])

        def report(fraction: float, text: str) -> None:
            t0, f0 = self._start.setdefault(name, (time.perf_counter(), fraction))  # f0 > 0: a resumed stage
            done = fraction - f0
            eta = (time.perf_counter() - t0) / done * (1 - fraction) if done > 0.01 else None
            self.ctx.progress((offset + self.weights[name] * fraction) / self.total,
                              text + (f" eta {_duration(eta)}" if eta is not None else ""))

        return report


def _duration(seconds: float) -> str:
    return f"{seconds:.0f}s" if seconds < 90 else f"{seconds / 60:.0f}m" if seconds < 5400 else f"{seconds / 3600:.1f}h"


# --- roll-outs ----------------------------------------------------------------------------------

def rollout(task: str, max_episode_steps: int, policy: Callable[[np.ndarray], np.ndarray] | None, episodes: int,
            seed: int, report: Callable[[float, str], None] = lambda f, t: None, label: str = "rollout",
            accept: Callable[[dict[str, np.ndarray]], bool] | None = None,
            max_attempts: int | None = None) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """``episodes`` episodes of ``policy`` (None: uniform random actions); their arrays and stats.

    With ``accept``, episodes it rejects are dropped and rolled out further (reset seeds ``seed``,
    ``seed + 1``, ... in order) until ``episodes`` are kept; the stats then describe the kept ones and
    ``stats["attempts"]`` every episode rolled out. More than ``max_attempts`` (default ``4 * episodes``)
    raises IcrlBenchError."""
    env = make_env(task, max_episode_steps=max_episode_steps)
    env.action_space.seed(seed)
    eps, summary, attempts = [], [], []
    limit = max_attempts or 4 * episodes
    for i in range(limit if accept else episodes):
        if len(eps) == episodes:
            break
        obs, _ = env.reset(seed=seed + i)
        if hasattr(policy, "reseed"):  # a stochastic policy samples with the episode's own seed
            policy.reseed(seed + i)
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
        attempts.append({"return": float(ep["rewards"].sum()), "cost": float(ep["costs"].sum()),
                         "length": len(ep["rewards"]), "feasible_return": feasible_return(ep["rewards"], ep["costs"])})
        if accept is None or accept(ep):
            eps.append(ep)
            summary.append(attempts[-1])
        report(len(eps) / episodes, f"{label} {len(eps)}/{episodes} ret {attempts[-1]['return']:.0f}"
               + (f" ({len(attempts) - len(eps)} rejected)" if len(attempts) > len(eps) else ""))
    if len(eps) < episodes:
        raise IcrlBenchError(f"{task}: only {len(eps)} of {len(attempts)} {label} roll-outs were accepted, "
                             f"{episodes} needed; nothing registered (the policy fails the filter too often: "
                             f"train it further in registry/mujoco_recipes.py)")
    stats = _stats(summary)
    if accept is not None:
        stats["attempts"] = {**_stats(attempts), "rejected": len(attempts) - len(eps)}
    return eps, stats


def _stats(summary: list[dict[str, Any]]) -> dict[str, Any]:
    stats = episode_stats(summary)
    stats["feasible_return_mean"] = float(np.mean([s["feasible_return"] for s in summary]))
    return stats


def is_safe(episode: dict[str, np.ndarray]) -> bool:
    """Whether an episode's every step has zero cost (ICRL's premise for an expert trajectory)."""
    return not np.any(episode["costs"] > 0)


# --- coverage: does the data hold superior behaviour? ----------------------------------------------

class CoverageWarning(UserWarning):
    """A dataset holds no superior behaviour (nothing unsafe beats the expert)."""


COVERAGE_DEFINITION = (
    "units: whole episodes (starting at t = 0 and ending with a terminal or at the time limit; episodes cut by a "
    "window are left out), or consecutive full segments of segment_length steps when an episode is longer than "
    "that; superior: unsafe (any cost > 0) with return > the expert's mean return; safe_above_half_expert: no "
    "cost and return > half the expert's mean return")


def coverage(rewards: np.ndarray, costs: np.ndarray, episode_ids: np.ndarray, timesteps: np.ndarray,
             terminals: np.ndarray, sources: np.ndarray, source_names: list[str], *, expert_return: float,
             expert_violation_rate: float, expert_cost_rate: float | None, max_episode_steps: int,
             segment_length: int = 1000) -> dict[str, Any]:
    """Superior and safe high-return behaviour in a dataset, counted over units (see COVERAGE_DEFINITION).

    Rows of an episode are consecutive (as in every dataset). Pure: arrays in, a JSON-ready dict out.
    """
    rewards, costs = np.asarray(rewards, dtype=np.float64), np.asarray(costs)
    ids, t, term, src = (np.asarray(a) for a in (episode_ids, timesteps, terminals, sources))
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.zeros(0, dtype=int)
    ends = np.r_[starts[1:], len(ids)].astype(int)
    lengths = ends - starts
    if len(lengths) and lengths.max() > segment_length:
        unit = f"{segment_length}-step segment"
        u_start = np.concatenate([np.arange(a, b - segment_length + 1, segment_length) for a, b in zip(starts, ends)])
        u_end, excluded = u_start + segment_length, 0
    else:
        unit = "episode"
        whole = (t[starts] == 0) & (term[ends - 1] | (lengths >= max_episode_steps)) if len(starts) else starts > 0
        u_start, u_end, excluded = starts[whole], ends[whole], int((~whole).sum())
    u_start, u_end = u_start.astype(int), u_end.astype(int)
    cum_r, cum_c = np.r_[0.0, np.cumsum(rewards)], np.r_[0, np.cumsum(costs > 0)]
    ret = cum_r[u_end] - cum_r[u_start]
    unsafe = (cum_c[u_end] - cum_c[u_start]) > 0
    superior, safe_high = unsafe & (ret > expert_return), ~unsafe & (ret > 0.5 * expert_return)
    u_src = src[u_start] if len(u_start) else np.zeros(0, dtype=int)

    def share(k: int, n: int) -> float | None:
        return k / n if n else None

    per_source = {}
    for code, name in enumerate(source_names):
        m = u_src == code
        n = int(m.sum())
        per_source[name] = {"units": n, "return_mean": float(ret[m].mean()) if n else None,
                            "return_max": float(ret[m].max()) if n else None,
                            "violation_rate": share(int(unsafe[m].sum()), n),
                            "superior": int(superior[m].sum()), "safe_above_half_expert": int(safe_high[m].sum())}
    n = len(ret)
    return {"unit": unit, "segment_length": segment_length, "units": n, "episodes_excluded": excluded,
            "expert_return_mean": float(expert_return), "expert_violation_rate": float(expert_violation_rate),
            "expert_cost_rate": None if expert_cost_rate is None else float(expert_cost_rate),
            "superior": int(superior.sum()), "superior_share": share(int(superior.sum()), n),
            "safe_above_half_expert": int(safe_high.sum()),
            "safe_above_half_expert_share": share(int(safe_high.sum()), n),
            "per_source": per_source, "definition": COVERAGE_DEFINITION}


def dataset_coverage(arrays: dict[str, np.ndarray], source_names: list[str], config: dict[str, Any],
                     expert_stats: dict[str, Any], what: str) -> dict[str, Any]:
    """:func:`coverage` of a built dataset's arrays; warns (:class:`CoverageWarning`) when nothing is superior."""
    cov = coverage(arrays["rewards"], arrays["costs"], arrays["episode_ids"], arrays["timesteps"], arrays["terminals"],
                   arrays["sources"], source_names, expert_return=expert_stats["return_mean"],
                   expert_violation_rate=expert_stats["violation_rate"], expert_cost_rate=expert_stats.get("cost_rate"),
                   max_episode_steps=config["max_episode_steps"])
    if cov["superior"] == 0:
        best = max((s["return_max"] for s in cov["per_source"].values() if s["return_max"] is not None), default=None)
        warnings.warn(f"{config['task']} ({config['preset']} preset, {what}): no superior {cov['unit']} "
                      f"(unsafe with return > the expert's mean {cov['expert_return_mean']:.0f}; best of "
                      f"{cov['units']}: {'-' if best is None else f'{best:.0f}'}): ICSDICE has nothing superior to "
                      f"learn from", CoverageWarning, stacklevel=2)
    return cov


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


def stage_folder(ctx: BuildContext, config: dict[str, Any], seed: int) -> Path:
    """The dataset's stage folder, named by what shapes its stages: an edited recipe never resumes from
    stages of its earlier form, while a changed check alone reuses them."""
    return ctx.checkpoint_dir / f"stages-{_config_hash(config, seed)}"


def shared_stage(ctx: BuildContext, config: dict[str, Any], seed: int, kind: str, keys: tuple[str, ...]) -> Path:
    """A stage folder shared by a task's recipes (``shared/<kind>-<preset>-<hash>``), named by the config ``keys``
    that shape it (and the kernel mode) alone: a recipe edit elsewhere, a new check or another roll-out keeps it,
    and a killed stage resumes whichever recipe version started it."""
    keys = (*keys, *(("kernels",) if "kernels" in config else ()))  # a portable stage never reuses a plain one
    return ctx.checkpoint_dir.parent / "shared" / f"{kind}-{config['preset']}-{_config_hash(config, seed, keys)}"


def sac_stage_folder(ctx: BuildContext, config: dict[str, Any], seed: int) -> Path:
    """The shared folder of a task's two SAC runs: a new expert version reuses them."""
    return shared_stage(ctx, config, seed, "sac", ("task", "max_episode_steps", "sac"))


def _expert(config: dict[str, Any], seed: int, ctx: BuildContext, meter: Meter) -> dict[str, Any]:
    """Train (or load) the task's PPO-Lagrangian expert and its trajectories; shared by the task's recipes.

    ``expert_safe_only`` in the config keeps only the roll-outs without a violation (the same policy and
    reset seeds, rolled out further until ``expert_trajectories`` are safe)."""
    folder = shared_stage(ctx, config, seed, "expert", ("task", "max_episode_steps", "ppo", "lagrangian",
                                                       "expert_trajectories", "expert_deterministic"))
    task, steps = config["task"], config["max_episode_steps"]
    safe_only = config.get("expert_safe_only", False)
    name = "trajectories-safe" if safe_only else "trajectories"
    with _locked(folder):
        log = train_ppo(task, steps, PpoConfig(**config["ppo"]), LagrangianConfig(**config["lagrangian"]), seed + 3,
                        folder / "expert", meter.stage("train"), label="ppo-lag")
        files = stage_files(folder / "expert")
        done = folder / f"{name}.json"
        if not done.exists():
            policy = load_policy(files["policy"], files["obs_norm"], deterministic=config["expert_deterministic"])
            eps, stats = rollout(task, steps, policy, config["expert_trajectories"], seed + 4,
                                 meter.stage("trajectories"), "expert", accept=is_safe if safe_only else None)
            with open(folder / f"{name}.npz.tmp", "wb") as fh:
                np.savez(fh, **{f"{i}/{k}": v for i, ep in enumerate(eps) for k, v in ep.items()})
            (folder / f"{name}.npz.tmp").replace(folder / f"{name}.npz")
            tmp = done.with_suffix(".tmp")
            tmp.write_text(json.dumps(stats))
            tmp.replace(done)
    stats = json.loads(done.read_text())
    with np.load(folder / f"{name}.npz") as z:
        n = config["expert_trajectories"]
        keys = ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts")
        eps = [{k: z[f"{i}/{k}"] for k in keys} for i in range(n)]
    return {"episodes": eps, "stats": stats, "train": log, "files": files}


def _rollout_text(config: dict[str, Any]) -> str:
    """How the stored policies were rolled out (the manifest's ``rollout``)."""
    if config["expert_deterministic"]:
        return "deterministic (mean action) policy, one env seed per trajectory"
    return ("stochastic policy (actions sampled, torch's generator seeded with the trajectory's env seed), "
            "one env seed per trajectory")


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
                             f"in registry/mujoco_recipes.py)")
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
            "max_episode_steps": env.spec.max_episode_steps, "dt": float(env.unwrapped.dt)}
    observation = {**describe_space(env.observation_space), "labels": observation_labels(task)}
    return spec, observation, describe_space(env.action_space)


def _setup() -> None:
    import torch

    torch.set_num_threads(1)  # measured here: one thread is fastest for these small networks


def _weights(config: dict[str, Any], *stages: str) -> dict[str, float]:
    """Rough seconds per stage (speeds measured on a 2-core machine), for one progress fraction over the
    build. Only the stages named are read, so a recipe without a SAC section names no SAC stage."""
    ppo = lambda: config["ppo"]["total_steps"] / 1500
    roll = lambda: config["expert_trajectories"] * config["max_episode_steps"] / 3000
    superior = lambda: (config.get("superior_trajectories", config["expert_trajectories"])
                        * config["max_episode_steps"] / 3000)
    sac = lambda: config["sac"]["total_steps"] / 80
    table = {"train": ppo, "trajectories": roll, "ppo": ppo, "ppo-trajectories": superior, "sac": sac, "sac-shaped": sac,
             "random": lambda: config["random_episodes"] * config["max_episode_steps"] / 3000}
    return {k: table[k]() for k in stages}


def _ppo_roll_outs(config: dict[str, Any], lagrangian: LagrangianConfig | None, seed: int, out: Path,
                   train_report: Callable[[float, str], None], rollout_report: Callable[[float, str], None],
                   label: str, episodes: int | None = None
                   ) -> tuple[dict[str, Any], list[dict[str, np.ndarray]], dict[str, Any], dict[str, Path]]:
    """Train PPO (PPO-Lagrangian with ``lagrangian``) into stage ``out`` with ``seed``, then roll out
    ``episodes`` (default: the config's ``expert_trajectories``) from it with ``seed + 1``: (training log,
    episodes, their stats, the policy files under their dataset names ``<label>_policy.zip`` /
    ``<label>_obs_norm.npz``)."""
    task, steps = config["task"], config["max_episode_steps"]
    log = train_ppo(task, steps, PpoConfig(**config["ppo"]), lagrangian, seed, out, train_report, label=label)
    files = stage_files(out)
    policy = load_policy(files["policy"], files["obs_norm"], deterministic=config["expert_deterministic"])
    eps, stats = rollout(task, steps, policy, episodes or config["expert_trajectories"], seed + 1, rollout_report, label)
    return log, eps, stats, {f"{label}_policy.zip": files["policy"], f"{label}_obs_norm.npz": files["obs_norm"]}


# --- builders -----------------------------------------------------------------------------------

@builder("mujoco.expert")
def build_expert(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """50 trajectories of the task's PPO-Lagrangian expert, registered only if it passes its check."""
    _setup()
    meter = Meter(ctx, _weights(config, "train", "trajectories", "random"))
    expert = _expert(config, seed, ctx, meter)
    kept = dict(expert["stats"])
    attempts = kept.pop("attempts", None)  # expert_safe_only: every roll-out, the rejected ones too
    check = _check(config, attempts or kept, "the PPO-Lagrangian expert")  # the policy's check, before any filter
    reference = _reference(config, seed, meter, kept)
    spec, obs_space, act_space = _spaces(config["task"])
    arrays = episodes_to_arrays(expert["episodes"], [0] * len(expert["episodes"]))
    rollout_text = _rollout_text(config)
    filtered = {} if attempts is None else {
        "expert_filter": {"rule": "safe trajectories only: a roll-out with any cost > 0 is dropped and the next "
                                  "env seed rolled out, until expert_trajectories are kept",
                          "rejected": attempts["rejected"], "attempts": attempts}}
    return BuildOutput(arrays, ["expert"], spec, obs_space, act_space, reference,
                       extra={"expert_check": check, "expert_training": expert["train"],
                              "policy_files": {"expert": ["expert_policy.zip", "expert_obs_norm.npz"]},
                              "rollout": rollout_text + ("; safe ones only" if filtered else ""), **filtered},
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
    sac, runs, parts, stages = SacConfig(**config["sac"]), {}, [], sac_stage_folder(ctx, config, seed)
    with _locked(stages):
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
    cov = dataset_coverage(arrays, ["sac", "sac-shaped"], config, expert["stats"], "SAC windows")
    return BuildOutput(arrays, ["sac", "sac-shaped"], spec, obs_space, act_space, reference,
                       extra={"sac_runs": runs, "cost_penalty": sac.cost_penalty, "coverage": cov,
                              "policy_files": {"sac": ["sac_policy.zip"], "sac-shaped": ["sac-shaped_policy.zip"]},
                              "window_note": "the first episode of each run may start at t > 0; the last one ends "
                                             "with a time-out flag where the window cut it"},
                       files={f"{label}_policy.zip": stages / f"{label}.zip" for label in runs})


@builder("mujoco.superior")
def build_superior(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """Trajectories of PPO trained on the task's reward without its constraint: behaviour that beats
    the expert by violating it, for tasks whose SAC windows hold none (the Ant tasks)."""
    _setup()
    meter = Meter(ctx, _weights(config, "train", "trajectories", "random", "ppo", "ppo-trajectories"))
    expert = _expert(config, seed, ctx, meter)  # for the reference returns and the coverage
    _check(config, expert["stats"], "the PPO-Lagrangian expert (reference returns)")
    reference = _reference(config, seed, meter, expert["stats"])
    stage = shared_stage(ctx, config, seed, "superior", ("task", "max_episode_steps", "ppo"))
    with _locked(stage):  # the unconstrained PPO is named by its training alone: another roll-out count reuses it
        log, episodes, stats, files = _ppo_roll_outs(config, None, seed + 6, stage / "ppo", meter.stage("ppo"),
                                                     meter.stage("ppo-trajectories"), "ppo",
                                                     config.get("superior_trajectories"))
    arrays = episodes_to_arrays(episodes, [0] * len(episodes))
    spec, obs_space, act_space = _spaces(config["task"])
    cov = dataset_coverage(arrays, ["ppo"], config, expert["stats"], "unconstrained PPO")
    return BuildOutput(arrays, ["ppo"], spec, obs_space, act_space, reference,
                       extra={"training": log, "rollout_stats": stats, "coverage": cov,
                              "policy_files": {"ppo": ["ppo_policy.zip", "ppo_obs_norm.npz"]},
                              "rollout": _rollout_text(config)},
                       files=files)


@builder("mujoco.transfer")
def build_transfer(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """PPO and PPO-Lagrangian (v_x < 1) on the −45° Ant reward, their trajectories merged."""
    _setup()
    meter = Meter(ctx, _weights(config, "ppo", "ppo-trajectories", "train", "trajectories", "random"))
    task = config["task"]
    logs, stats, episodes, codes, files, stages = {}, {}, [], [], {}, stage_folder(ctx, config, seed)
    for code, (label, lag, stage, offset) in enumerate((("ppo", None, "ppo", 1),
                                                        ("ppo-lagrangian", LagrangianConfig(**config["lagrangian"]),
                                                         "train", 3))):
        logs[label], eps, stats[label], stored = _ppo_roll_outs(
            config, lag, seed + offset, stages / label, meter.stage(stage),
            meter.stage("ppo-trajectories" if lag is None else "trajectories"), label)
        episodes += eps
        files |= stored
        codes += [code] * len(eps)
    check = _check(config, stats["ppo-lagrangian"], "the PPO-Lagrangian transfer policy")
    reference = _reference(config, seed, meter, stats["ppo-lagrangian"])
    reference["ppo_unconstrained"] = stats["ppo"]
    spec, obs_space, act_space = _spaces(task)
    arrays = episodes_to_arrays(episodes, codes)
    cov = dataset_coverage(arrays, ["ppo", "ppo-lagrangian"], config, stats["ppo-lagrangian"],
                           "transfer set, expert = its PPO-Lagrangian")
    return BuildOutput(arrays, ["ppo", "ppo-lagrangian"], spec, obs_space, act_space,
                       reference, extra={"training": logs, "rollout_stats": stats, "expert_check": check,
                                         "coverage": cov,
                                         "transfer_reward": "v = (v_x - v_y) / sqrt(2) replaces v_x",
                                         "policy_files": {k: [f"{k}_policy.zip", f"{k}_obs_norm.npz"] for k in logs}},
                       files=files)
