"""Steps/s of the MuJoCo data builders at the paper preset's sizes, and the projected full build time.

    .venv/bin/python benchmarks/bench_mujoco_builders.py [--sac-steps 1500] [--ppo-steps 16384] [task ...]

Times one process (1 torch thread, as the builders run). SAC is timed after ``learning_starts`` (one
gradient step per env step, 256-unit nets); PPO-Lagrangian with the paper preset's PPO settings.
The projection adds, per task, two SAC runs, one PPO-Lagrangian expert and its roll-outs; the transfer
set adds two PPO runs on Ant. Measured here: two processes give only 1.0-1.5x one process
(2 shared, contended cores).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from icrl_bench.registry.builders import mujoco as mj
from icrl_bench.registry.builders.ppo_lagrangian import LagrangianConfig, load_policy, stage_files, train_ppo


def sac_speed(task: str, steps: int) -> float:
    from stable_baselines3 import SAC

    from icrl_bench.envs.mujoco import make_env

    cfg = mj.PRESETS["paper"].sac
    model = SAC("MlpPolicy", make_env(task), learning_starts=cfg.learning_starts, batch_size=cfg.batch_size,
                policy_kwargs={"net_arch": list(cfg.net_arch)}, seed=0, device="cpu")
    model.learn(cfg.learning_starts + 200)  # past the random warm-up
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def ppo_speed(task: str, steps: int, folder: Path) -> tuple[float, float]:
    """(PPO-Lagrangian training steps/s, deterministic roll-out steps/s)."""
    ppo = replace(mj.PRESETS["paper"].ppo, total_steps=steps)
    log = train_ppo(task, 1000, ppo, LagrangianConfig(), 0, folder / task, lambda f, t: None)
    files = stage_files(folder / task)
    policy = load_policy(files["policy"], files["obs_norm"])
    t0 = time.perf_counter()
    eps, _ = mj.rollout(task, 1000, policy, 2, 0)
    n = sum(len(e["rewards"]) for e in eps)
    return log["steps_per_second"], n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tasks", nargs="*", default=[t for t in mj.DATA_TASKS if mj.TASKS[t].in_table1])
    ap.add_argument("--sac-steps", type=int, default=1500)
    ap.add_argument("--ppo-steps", type=int, default=16_384)
    args = ap.parse_args()
    torch.set_num_threads(1)
    p = mj.PRESETS["paper"]
    total = 0.0
    print(f"{'task':22} {'SAC steps/s':>11} {'PPO-Lag steps/s':>15} {'rollout steps/s':>15} {'projected':>10}")
    sac_all, ppo_all = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            sac = sac_speed(task, args.sac_steps)
            ppo, roll = ppo_speed(task, args.ppo_steps, Path(tmp))
            cfg = mj.task_config(task, "paper")
            seconds = (2 * cfg["sac"]["total_steps"] / sac + cfg["ppo"]["total_steps"] / ppo
                       + (p.expert_trajectories + p.random_episodes) * p.max_episode_steps / roll)
            total += seconds
            sac_all.append(sac)
            ppo_all.append(ppo)
            print(f"{task:22} {sac:11.0f} {ppo:15.0f} {roll:15.0f} {seconds / 3600:9.1f}h", flush=True)
        ant_ppo = ppo_all[args.tasks.index("ant-ls")] if "ant-ls" in args.tasks else statistics.median(ppo_all)
        transfer = 2 * mj.task_config("ant-transfer", "paper")["ppo"]["total_steps"] / ant_ppo
    print(f"median SAC {statistics.median(sac_all):.0f} steps/s, median PPO-Lagrangian {statistics.median(ppo_all):.0f} steps/s")
    print(f"projected paper build of these tasks, one process: {total / 3600:.1f} h "
          f"(+ transfer set {transfer / 3600:.1f} h); with --jobs 2: {total / 3600 / 1.5:.1f}-{total / 3600:.1f} h")


if __name__ == "__main__":
    main()
