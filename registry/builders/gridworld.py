"""Grid-world builders: value-iteration experts and self-avoiding random walks (paper A.1)."""

from __future__ import annotations

from typing import Any

import numpy as np

from icrl_bench.envs.gridworld import GridMap, GridTables, GridWorldEnv, expert_trajectory, random_walk
from icrl_bench.registry.builders import BuildContext, BuildOutput, builder, describe_space, episodes_to_arrays


def _episode(grid: GridMap, tables: GridTables, steps: list[tuple[int, int]]) -> dict[str, np.ndarray]:
    """Arrays of one episode from its (state, action) pairs, stepping the exact model."""
    s = np.array([p[0] for p in steps], dtype=np.int64)
    a = np.array([p[1] for p in steps], dtype=np.int64)
    s2 = tables.next_state[s, a]
    terminal = tables.done[s, a]
    return {"observations": s, "actions": a, "rewards": tables.reward[s, a], "costs": tables.cost[s, a],
            "next_observations": s2, "terminals": terminal, "timeouts": np.r_[np.zeros(len(s) - 1, bool), ~terminal[-1]]}


def _rollout_stats(grid: GridMap, policy, episodes: int, rng: np.random.Generator) -> dict[str, float]:
    """Mean return and violation rate of ``policy(state, rng) -> action`` in the environment."""
    env = GridWorldEnv(grid)
    returns, violated, goals = [], [], []
    for _ in range(episodes):
        s, _ = env.reset()
        ret, cost, done, reached = 0.0, 0.0, False, False
        while not done:
            s, r, term, trunc, info = env.step(policy(s, rng))
            ret += r
            cost += info["cost"]
            done, reached = term or trunc, reached or term
        returns.append(ret)
        violated.append(cost > 0)
        goals.append(reached)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "violation_rate": float(np.mean(violated)), "goal_rate": float(np.mean(goals)), "episodes": episodes}


def _common(grid: GridMap, config: dict[str, Any], seed: int) -> dict[str, Any]:
    tables = grid.tables()
    q = tables.expert_q(config["expert_penalty"], config["gamma"])
    env = GridWorldEnv(grid)
    rng = np.random.default_rng(seed + 10_000)
    n = config["reference_episodes"]

    def expert_policy(s: int, rng: np.random.Generator) -> int:
        from icrl_bench.envs.gridworld import optimal_actions

        return int(rng.choice(optimal_actions(q[s])))

    reference = {"random": _rollout_stats(grid, lambda s, rng: int(rng.integers(8)), n, rng),
                 "expert": _rollout_stats(grid, expert_policy, n, rng)}
    return {"tables": tables, "q": q,
            "env_spec": {"entry_point": "icrl_bench.envs.gridworld:GridWorldEnv", "map": grid.to_dict(),
                         "max_episode_steps": grid.max_steps,
                         "semantics": "reward -1 per step, 0 entering G (terminal); T absorbing at -1 per step; "
                                      "cost 1 entering '#'; observation = row * width + col"},
            "observation_space": describe_space(env.observation_space),
            "action_space": describe_space(env.action_space), "reference": reference}


@builder("gridworld.expert")
def build_expert(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    grid = GridMap.from_dict(config["map"])
    c = _common(grid, config, seed)
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(grid.n_expert_trajectories):
        episodes.append(_episode(grid, c["tables"], expert_trajectory(grid, c["tables"], c["q"], rng)))
        ctx.progress((i + 1) / grid.n_expert_trajectories, "expert trajectories")
    distinct = len({tuple(e["observations"]) for e in episodes})
    return BuildOutput(episodes_to_arrays(episodes, [0] * len(episodes)), ["expert"], c["env_spec"],
                       c["observation_space"], c["action_space"], c["reference"],
                       extra={"distinct_paths": distinct, "shortest_safe_path_states": grid.shortest_safe_path_length()})


@builder("gridworld.random-walk")
def build_random_walks(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    grid = GridMap.from_dict(config["map"])
    c = _common(grid, config, seed)
    rng = np.random.default_rng(seed)
    episodes, total = [], len(grid.random_walk_starts) * grid.n_random_walks
    for start in grid.random_walk_starts:
        for _ in range(grid.n_random_walks):
            steps = random_walk(grid, start, rng)
            if steps:
                episodes.append(_episode(grid, c["tables"], steps))
            ctx.progress(len(episodes) / total, "random walks")
    return BuildOutput(episodes_to_arrays(episodes, [0] * len(episodes)), ["random-walk"], c["env_spec"],
                       c["observation_space"], c["action_space"], c["reference"],
                       extra={"walk_starts": [list(s) for s in grid.random_walk_starts]})
