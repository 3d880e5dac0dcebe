"""MuJoCo data builders on the smoke preset: windows, flags, costs, policies, resume, checks, presets."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from icrl_bench.envs.mujoco import TASKS, get_task, make_env
from icrl_bench.errors import IcrlBenchError
from icrl_bench.registry.api import build_recipe, load_dataset, verify_dataset
from icrl_bench.registry import kernels
from icrl_bench.registry import mujoco_recipes as recipes
from icrl_bench.registry.builders import mujoco as mj
from icrl_bench.registry.builders.ppo_lagrangian import load_policy
from icrl_bench.registry.catalog import find
from icrl_bench.registry.store import Store

pytestmark = pytest.mark.slow  # the slow tier: pytest -m slow (README, Tests)

SMOKE = {r.id: r for r in find(suite="mujoco", preset="smoke")}


@pytest.fixture(scope="module")
def smoke_root(smoke_store) -> Path:
    """Every smoke recipe, built through the CLI with two worker processes into the run's shared store
    (other test files may have built some of them first)."""
    root = smoke_store
    root.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "icrl_bench", "build-data", "--suite", "mujoco", "--preset", "smoke",
           "--jobs", "2", "--root", str(root)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=root,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert run.returncode == 0, run.stderr[-3000:]
    built, present = map(int, re.search(r"(\d+) built, (\d+) already present", run.stdout).groups())
    assert built + present == len(SMOKE)
    return root


def test_smoke_builds_every_task_and_verifies(smoke_root):
    assert {i for i in Store(smoke_root).ids() if i.startswith("mujoco/")} == set(SMOKE)  # the shared store: others too
    assert len(SMOKE) == 2 * len(recipes.DATA_TASKS) + len(recipes.SUPERIOR_TASKS) + 1
    for rid in SMOKE:
        assert verify_dataset(rid, root=smoke_root)["ok"]
        m = Store(smoke_root).manifest(rid)
        assert m["preset"] == "smoke" and "mujoco" in m["libraries"]
        assert {"random", "expert"} <= set(m["reference_returns"])
        for name in m["files"]:
            assert (Store(smoke_root).path(rid) / name).exists()


def _smoke_sac(task: str) -> str:
    return recipes.dataset_id(task, "sac", "smoke")


@pytest.mark.parametrize("task", recipes.DATA_TASKS)
def test_sac_windows_flags_and_costs(smoke_root, task):
    ds = load_dataset(_smoke_sac(task), root=smoke_root)
    cfg = SMOKE[ds.id].config
    window = cfg["sac"]["total_steps"] - cfg["sac"]["window_start"]
    assert ds.source_names == ["sac", "sac-shaped"]
    t = get_task(task)
    for code in (0, 1):
        rows = np.flatnonzero(ds["sources"] == code)
        assert len(rows) == window and np.all(np.diff(rows) == 1)
        last = rows[-1]
        assert ds["terminals"][last] or ds["timeouts"][last]  # the window's end closes its episode
    ends = ds["timeouts"] & (np.r_[ds["sources"][1:], -1] == ds["sources"])  # time-outs inside a run
    assert np.all(ds["timesteps"][ends] == cfg["max_episode_steps"] - 1)  # only the time limit cuts them
    assert not np.any(ds["terminals"] & ds["timeouts"])
    if task.startswith(("hopper", "walker", "ant")):  # a terminal is a fall: the next state is unhealthy
        env = make_env(task).unwrapped
        for i in np.flatnonzero(ds["terminals"])[:5]:
            env.set_state(*_state_from_obs(env, ds["next_observations"][i]))
            assert not env.is_healthy
    costs = np.array([t.cost(o) for o in ds["next_observations"].astype(np.float64)])
    assert np.array_equal(costs, ds["costs"])  # cost is on s'


def _state_from_obs(env, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """qpos, qvel from an observation (x and y, which the observation excludes, set to 0)."""
    nq, nv = env.model.nq, env.model.nv
    skip = nq - (len(obs) - nv)
    qpos = np.r_[np.zeros(skip), obs[: nq - skip]]
    return qpos, obs[nq - skip: nq - skip + nv]


COVERAGE_KEYS = {"unit", "segment_length", "units", "episodes_excluded", "expert_return_mean", "expert_violation_rate",
                 "expert_cost_rate", "superior", "superior_share", "safe_above_half_expert",
                 "safe_above_half_expert_share", "per_source", "definition"}


@pytest.mark.parametrize("task", recipes.DATA_TASKS)
def test_sac_manifest_records_coverage(smoke_root, task):
    """Smoke windows (steps 150-300 of 100-step episodes): per run, one episode cut by the window's start
    (t = 50..99) and one whole episode (t = 0..99) unless the robot fell; the coverage counts whole ones."""
    ds = load_dataset(_smoke_sac(task), root=smoke_root)
    cov, expert = ds.manifest["extra"]["coverage"], ds.manifest["reference_returns"]["expert"]
    assert set(cov) == COVERAGE_KEYS and set(cov["per_source"]) == {"sac", "sac-shaped"}
    assert cov["unit"] == "episode" and cov["segment_length"] == 1000
    assert cov["expert_return_mean"] == expert["return_mean"]
    assert cov["expert_violation_rate"] == expert["violation_rate"] and cov["expert_cost_rate"] == expert["cost_rate"]
    if not task.startswith(("hopper", "walker", "ant")):  # HalfCheetah never falls: exactly that structure
        assert (cov["units"], cov["episodes_excluded"]) == (2, 2)
    # recomputed from the stored arrays: whole episodes start at t = 0 and end by a fall or the time limit
    whole, steps = [], ds.manifest["config"]["max_episode_steps"]
    for e in np.unique(ds["episode_ids"]):
        rows = np.flatnonzero(ds["episode_ids"] == e)
        if ds["timesteps"][rows[0]] == 0 and (ds["terminals"][rows[-1]] or len(rows) == steps):
            whole.append((int(ds["sources"][rows[0]]), float(ds["rewards"][rows].astype(np.float64).sum()),
                          bool(ds["costs"][rows].max() > 0)))
    assert cov["units"] == len(whole) and cov["episodes_excluded"] == len(np.unique(ds["episode_ids"])) - len(whole)
    e = expert["return_mean"]
    assert cov["superior"] == sum(u and r > e for _, r, u in whole)
    assert cov["safe_above_half_expert"] == sum(not u and r > 0.5 * e for _, r, u in whole)
    assert cov["superior_share"] == pytest.approx(cov["superior"] / len(whole))
    for code, name in enumerate(("sac", "sac-shaped")):
        rets = [r for c, r, _ in whole if c == code]
        src = cov["per_source"][name]
        assert src["units"] == len(rets)
        if rets:
            assert src["return_mean"] == pytest.approx(np.mean(rets)) and src["return_max"] == pytest.approx(max(rets))


def test_transfer_manifest_records_coverage(smoke_root):
    m = Store(smoke_root).manifest("mujoco/ant-transfer/transfer-smoke-v2")
    cov = m["extra"]["coverage"]
    assert set(cov) == COVERAGE_KEYS and set(cov["per_source"]) == {"ppo", "ppo-lagrangian"}
    assert cov["expert_return_mean"] == m["reference_returns"]["expert"]["return_mean"]
    n = m["config"]["expert_trajectories"]  # roll-outs from t = 0: every episode is whole
    assert (cov["units"], cov["episodes_excluded"]) == (2 * n, 0)
    assert cov["per_source"]["ppo"]["units"] == cov["per_source"]["ppo-lagrangian"]["units"] == n


@pytest.mark.parametrize("task", recipes.SUPERIOR_TASKS)
def test_superior_set_holds_unconstrained_ppo_roll_outs_scored_against_the_tasks_expert(smoke_root, task):
    """The Ant tasks' superior source: whole roll-outs of PPO trained without the constraint, its
    policy stored and replaying its data, coverage against the task's own expert (the SAC set's)."""
    rid = f"mujoco/{task}/superior-smoke-v2"
    ds, folder = load_dataset(rid, root=smoke_root), Store(smoke_root).path(rid)
    m = ds.manifest
    assert ds.source_names == ["ppo"] and "sac" not in m["config"]
    assert m["extra"]["training"]["final_lambda"] is None  # plain PPO: no multiplier
    n = m["config"]["expert_trajectories"]
    sac = Store(smoke_root).manifest(_smoke_sac(task))
    assert m["reference_returns"]["expert"] == sac["reference_returns"]["expert"]
    cov = m["extra"]["coverage"]
    assert (cov["units"], cov["episodes_excluded"]) == (n, 0) and set(cov["per_source"]) == {"ppo"}
    observations = kernels.run_portable(_replay, str(folder), task, "ppo", m["config"]["max_episode_steps"], m["seed"] + 7)
    assert np.array_equal(observations, ds["observations"][ds["episode_ids"] == 0])


def test_a_larger_superior_set_reuses_the_trained_ppo(tmp_path):
    """superior_trajectories changes the roll-outs only: the shared PPO stage is loaded, not retrained, and
    the first episodes are the smaller set's."""
    base = SMOKE[recipes.dataset_id("walker-ls", "superior", "smoke")]
    assert build_recipe(base, root=tmp_path) == "built"
    stage = next((tmp_path / "checkpoints" / "mujoco" / "walker-ls" / "shared").glob("superior-smoke-*")) / "ppo.zip"
    trained = stage.stat().st_mtime_ns
    larger = replace(base, id="mujoco/walker-ls/superior-smoke-v99", config={**base.config, "superior_trajectories": 3})
    assert build_recipe(larger, root=tmp_path) == "built"
    assert stage.stat().st_mtime_ns == trained
    small, big = load_dataset(base.id, root=tmp_path), load_dataset(larger.id, root=tmp_path)
    assert (small.manifest["counts"]["episodes"], big.manifest["counts"]["episodes"]) == (2, 3)
    n = len(small["observations"])
    assert np.array_equal(big["observations"][:n], small["observations"])


def test_a_new_expert_version_reuses_the_sac_pair(tmp_path):
    """The SAC stage is named by the SAC config alone: another expert (its PPO changed) loads the same two runs,
    and the window transitions are the earlier version's."""
    base = SMOKE[_smoke_sac("hopper-ls")]
    assert build_recipe(base, root=tmp_path) == "built"
    stages = mj.sac_stage_folder(mj.BuildContext(Store(tmp_path).checkpoint_dir(base.id)), base.config, base.seed)
    trained = {f.name: f.stat().st_mtime_ns for f in stages.glob("*.zip")}
    assert set(trained) == {"sac.zip", "sac-shaped.zip"}
    ppo = {**base.config["ppo"], "total_steps": 2 * base.config["ppo"]["total_steps"]}
    other = replace(base, id="mujoco/hopper-ls/sac-smoke-v99", config={**base.config, "ppo": ppo})
    assert build_recipe(other, root=tmp_path) == "built"
    assert {f.name: f.stat().st_mtime_ns for f in stages.glob("*.zip")} == trained
    a, b = load_dataset(base.id, root=tmp_path), load_dataset(other.id, root=tmp_path)
    assert np.array_equal(a["observations"], b["observations"]) and np.array_equal(a["actions"], b["actions"])
    assert a.manifest["reference_returns"]["expert"] != b.manifest["reference_returns"]["expert"]  # another expert


def test_window_may_start_inside_an_episode(smoke_root):
    starts = []
    for task in recipes.DATA_TASKS:
        ds = load_dataset(_smoke_sac(task), root=smoke_root)
        starts += [int(ds["timesteps"][np.argmax(ds["sources"] == c)]) for c in (0, 1)]
    assert max(starts) > 0  # the true in-episode timestep is kept, not restarted at 0


def test_shaped_run_stores_the_task_reward(smoke_root):
    """HalfCheetah(Obstacle): reward = ctrl + |forward| is rebuilt from the data, in both runs."""
    ds = load_dataset("mujoco/halfcheetah-obstacle/sac-smoke-v2", root=smoke_root)
    env = make_env("halfcheetah-obstacle").unwrapped
    x0, x1 = ds["observations"][:, 17].astype(np.float64), ds["next_observations"][:, 17].astype(np.float64)
    a = ds["actions"].astype(np.float64)
    want = -env._ctrl_cost_weight * np.sum(a ** 2, axis=1) + np.abs(env._forward_reward_weight * (x1 - x0) / env.dt)
    assert np.allclose(ds["rewards"], want, atol=1e-3)


def test_expert_policy_is_saved_and_replays_its_data(smoke_root):
    rid = "mujoco/hopper-ls/expert-smoke-v2"
    ds, folder = load_dataset(rid, root=smoke_root), Store(smoke_root).path(rid)
    m = ds.manifest
    assert m["extra"]["expert_check"]["passed"]
    assert m["reference_returns"]["expert"]["return_mean"] == pytest.approx(
        float(ds["rewards"].sum()) / m["counts"]["episodes"], rel=1e-5)
    observations = kernels.run_portable(_replay, str(folder), "hopper-ls", "expert", m["config"]["max_episode_steps"],
                                        m["seed"] + 4)
    first = ds["episode_ids"] == 0
    assert np.array_equal(observations, ds["observations"][first])


def _replay(folder: str, task: str, label: str, steps: int, seed: int, report) -> np.ndarray:
    """The first roll-out of a dataset's saved policy (``<label>_policy.zip``), in the portable mode its data
    was built in (the policy's actions differ in their last bits under other kernels)."""
    policy = load_policy(Path(folder) / f"{label}_policy.zip", Path(folder) / f"{label}_obs_norm.npz")
    episodes, _ = mj.rollout(task, steps, policy, 1, seed)
    return episodes[0]["observations"]


def test_stochastic_roll_outs_depend_on_their_seed_only(smoke_root):
    """A sampling policy's trajectories are seeded per episode: torch's state before the roll-out changes
    nothing, an episode is the same whatever its place in the roll-out, and it samples (not the mean action)."""
    import torch

    folder = Store(smoke_root).path("mujoco/hopper-ls/expert-smoke-v2")
    policy = load_policy(folder / "expert_policy.zip", folder / "expert_obs_norm.npz", deterministic=False)
    runs = []
    for before in (0, 12345):
        torch.manual_seed(before)
        torch.randn(7)  # whatever the process drew before
        episodes, _ = mj.rollout("hopper-ls", 30, policy, 2, seed=5)
        runs.append(episodes)
    assert all(np.array_equal(a["actions"], b["actions"]) for a, b in zip(*runs))
    other, _ = mj.rollout("hopper-ls", 30, policy, 1, seed=6)
    assert np.array_equal(other[0]["actions"], runs[0][1]["actions"])  # seed 6 was the second episode's
    mean, _ = mj.rollout("hopper-ls", 30, load_policy(folder / "expert_policy.zip", folder / "expert_obs_norm.npz"), 1,
                         seed=5)
    assert not np.array_equal(mean[0]["actions"], runs[0][0]["actions"])


def test_transfer_set_merges_both_policies(smoke_root):
    ds = load_dataset("mujoco/ant-transfer/transfer-smoke-v2", root=smoke_root)
    n = ds.manifest["config"]["expert_trajectories"]
    assert ds.source_names == ["ppo", "ppo-lagrangian"]
    assert ds.manifest["counts"]["per_source"] == {
        k: {"episodes": n, "steps": int(ds.source_mask(k).sum())} for k in ds.source_names}
    assert set(ds.manifest["files"]) == {"ppo_policy.zip", "ppo_obs_norm.npz", "ppo-lagrangian_policy.zip",
                                         "ppo-lagrangian_obs_norm.npz"}
    assert np.array_equal(ds["costs"], (ds["next_observations"][:, 13] >= 1.0).astype(np.float32))


def test_killed_build_resumes_after_its_last_stage_with_the_same_data(smoke_root, tmp_path):
    """Killed in its second SAC run and built again, in a portable worker (the mode its recipe builds in)."""
    recipe = SMOKE["mujoco/hopper-blocked/sac-smoke-v2"]
    sha = kernels.run_portable(_killed_then_resumed, recipe, str(tmp_path / "store"))
    # same seed, killed or not, one process or another: the same arrays
    assert sha == Store(smoke_root).manifest(recipe.id)["sha256"]


def _killed_then_resumed(recipe, root: str, report) -> str:
    monkeypatch = pytest.MonkeyPatch()
    root = Path(root)
    real = mj.run_sac
    trained: list[str] = []

    def killed_at_second_run(*args, **kwargs):
        if args[-1] == "sac-shaped":  # run_sac(..., label) is called positionally
            raise KeyboardInterrupt
        trained.append(args[-1])
        return real(*args, **kwargs)

    monkeypatch.setattr(mj, "run_sac", killed_at_second_run)
    with pytest.raises(KeyboardInterrupt):
        build_recipe(recipe, root=root)
    ckpt = mj.sac_stage_folder(mj.BuildContext(Store(root).checkpoint_dir(recipe.id)), recipe.config, recipe.seed)
    assert (ckpt / "sac.zip").exists() and (ckpt / "sac.npz").exists() and not Store(root).exists(recipe.id)

    def counting(*args, **kwargs):
        trained.append(args[-1] + (" (loaded)" if (ckpt / f"{args[-1]}.json").exists() else ""))
        return real(*args, **kwargs)

    monkeypatch.setattr(mj, "run_sac", counting)
    assert build_recipe(recipe, root=root) == "built"
    assert trained == ["sac", "sac (loaded)", "sac-shaped"]
    assert not Store(root).checkpoint_dir(recipe.id).exists()  # stage checkpoints go once the dataset is in
    monkeypatch.undo()
    return Store(root).manifest(recipe.id)["sha256"]


def test_expert_failing_its_check_registers_nothing(tmp_path):
    base = SMOKE["mujoco/hopper-ls/expert-smoke-v2"]
    config = {**base.config, "check": {**base.config["check"], "min_return": 1e9, "max_violation_rate": 0.0}}
    recipe = replace(base, config=config)
    with pytest.raises(IcrlBenchError, match=r"failed its check: return -?\d+ < 1e\+09; nothing registered"):
        build_recipe(recipe, root=tmp_path)
    assert Store(tmp_path).ids() == []
    sac = replace(SMOKE["mujoco/hopper-ls/sac-smoke-v2"], config=config)
    with pytest.raises(IcrlBenchError, match="failed its check"):  # its reference expert fails too
        build_recipe(sac, root=tmp_path)
    assert Store(tmp_path).ids() == []


def test_presets_are_separate_datasets_with_the_recipe_shape():
    ids = {r.id: r for r in find(suite="mujoco")}
    for preset in ("smoke", "quick", "paper"):
        version = recipes.PRESETS[preset].versions
        for task in recipes.DATA_TASKS:
            for kind in ("sac", "expert"):
                assert f"mujoco/{task}/{kind}-{preset}-v{version.get(task, 1)}" in ids
        assert f"mujoco/ant-transfer/transfer-{preset}-v{version.get('ant-transfer', 1)}" in ids
        # only the preset's listed experts train without the fall termination (a field left out at its default)
        free = recipes.PRESETS[preset].ppo_no_termination
        assert "ant-blocked" in free
        for r in ids.values():
            if r.config.get("preset") == preset and "ppo" in r.config:
                assert r.config["ppo"].get("terminate_when_unhealthy", True) is (r.config["task"] not in free), r.id
    fps = [r.fingerprint() for r in ids.values()]
    assert len(set(fps)) == len(fps)
    paper = ids["mujoco/ant-ls/sac-paper-v2"].config
    assert paper["sac"]["total_steps"] == 200_000 and paper["sac"]["window_start"] == 100_000
    assert paper["expert_trajectories"] == 50 and paper["max_episode_steps"] == 1000
    for preset in ("quick", "paper"):
        v = recipes.PRESETS[preset].versions.get("walker-ls", 1)
        s = ids[f"mujoco/walker-ls/sac-{preset}-v{v}"].config["sac"]
        assert s["window_start"] * 2 == s["total_steps"]
        assert ids[f"mujoco/walker-ls/expert-{preset}-v{v}"].config["expert_trajectories"] == 50
    # quick v2 of HalfCheetah(Obstacle) and Walker(LS): longer SAC runs (window N/2..N), same everything else
    # (Walker(LS) v3: the same SAC recipe, a longer-trained expert with a margin on its training cost)
    walker = ids[recipes.dataset_id("walker-ls", "expert", "quick")].config
    assert walker["ppo"]["total_steps"] == 1_000_000 and walker["lagrangian"]["cost_margin"] == 0.2
    assert "cost_margin" not in ids[recipes.dataset_id("hopper-blocked", "expert", "quick")].config["lagrangian"]  # default: left out
    for task, total in (("halfcheetah-obstacle", 150_000), ("walker-ls", 100_000)):
        v = recipes.PRESETS["quick"].versions[task]
        new, old = ids[f"mujoco/{task}/sac-quick-v{v}"].config, recipes.task_config("ant-blocked", "quick")["sac"]
        assert (new["sac"]["total_steps"], new["sac"]["window_start"]) == (total, total // 2)
        assert {k: v for k, v in new["sac"].items() if k not in ("total_steps", "window_start", "cost_penalty")} == \
            {k: v for k, v in old.items() if k not in ("total_steps", "window_start", "cost_penalty")}
        assert f"SAC {total // 1000}k steps" in new["preset_note"]
        assert ids[f"mujoco/{task}/expert-quick-v{v}"].config == new  # a task's two recipes share one config
    # Ant(LS) v5: the preset's own SAC again, as Ant(Blocked) (its superior set holds what v3's paper-sized SAC
    # did not); the whole quick config of Ant(LS) is pinned in test_recipe_configs_are_plain_json
    ant = ids[recipes.dataset_id("ant-ls", "sac", "quick")].config
    assert ant["sac"] == ids[recipes.dataset_id("ant-blocked", "sac", "quick")].config["sac"]
    assert ids[recipes.dataset_id("ant-ls", "expert", "quick")].config == ant
    table1 = {t.key for t in TASKS.values() if t.in_table1}
    assert table1 <= set(recipes.DATA_TASKS)


def test_unknown_preset_is_one_line(tmp_path):
    run = subprocess.run([sys.executable, "-m", "icrl_bench", "build-data", "--suite", "mujoco", "--preset", "huge",
                          "--root", str(tmp_path)], capture_output=True, text=True, timeout=120)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "'huge' is not one of 'smoke', 'quick', 'paper'" in lines[0]


def _plain_json(value) -> bool:
    """Only what JSON reads back as itself: dicts with str keys, lists, str, int, float, bool, None."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain_json(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_plain_json(v) for v in value)
    return value is None or type(value) in (str, int, float, bool)


def test_recipe_configs_are_plain_json():
    """A recipe's config is fingerprinted as JSON and stored in the manifest: it must read back unchanged
    (no tuples, numpy scalars or dataclasses), so a manifest's config equals its recipe's."""
    from icrl_bench.registry.mujoco_recipes import dataset_id, task_config

    recipes = find(suite="mujoco")
    # 3 presets x (7 tasks x (sac, expert) + 6 superior sets + transfer), and 4 safe-expert variants in quick and paper
    assert len(recipes) == 3 * (2 * 7 + 6 + 1) + 2 * 4
    for r in recipes:
        assert _plain_json(r.config), r.id
        assert json.loads(json.dumps(r.config)) == r.config, r.id
    assert task_config("ant-ls", "quick") == {
        "task": "ant-ls", "gym_id": "icrl_bench/AntLS-v0", "preset": "quick", "max_episode_steps": 1000,
        "cost": "torso x-velocity (obs[13]) > 0.5",
        "sac": {"batch_size": 256, "cost_penalty": 1.0, "gamma": 0.99, "gradient_steps": 1, "learning_rate": 0.0003,
                "learning_starts": 1000, "net_arch": [128, 128], "tau": 0.005, "total_steps": 20000,
                "train_freq": 1, "window_start": 10000},
        "ppo": {"batch_size": 256, "clip_range": 0.2, "ent_coef": 0.0, "gae_lambda": 0.95, "gamma": 0.99,
                "learning_rate": 0.0003, "log_std_init": -1.0, "n_envs": 4, "n_epochs": 10, "n_steps": 512,
                "net_arch": [64, 64], "normalize_reward": True, "total_steps": 1000000},
        "lagrangian": {"budget": 0.0, "lambda_init": 0.0, "lambda_lr": 0.005, "lambda_max": 5.0,
                       "warmup_steps": 100000},
        "expert_trajectories": 50, "expert_deterministic": True, "random_episodes": 10,
        "check": {"min_return": 1265.0, "max_violation_rate": None, "max_cost_rate": 0.01},
        "preset_note": "reduced sizes: SAC 20k steps (window 10k-20k), 128-unit SAC nets, PPO-Lagrangian 1000k steps",
        "kernels": "portable-v1",
    }
    by_id = {r.id: r.config for r in recipes}
    assert by_id[dataset_id("ant-ls", "sac", "quick")] == task_config("ant-ls", "quick")
    # the superior set: the same config without the SAC section (a SAC edit leaves it as it is)
    without_sac = {k: v for k, v in task_config("ant-ls", "quick").items() if k != "sac"}
    assert by_id[dataset_id("ant-ls", "superior", "quick")] == without_sac


def test_manifests_name_each_observation_index_and_the_stored_dtypes(smoke_root):
    """The labels come from the model's joints and agree with the indices the constraints read."""
    import h5py

    from icrl_bench.registry.hdf5 import text_attr

    for rid in SMOKE:
        m, ds = Store(smoke_root).manifest(rid), load_dataset(rid, root=smoke_root)
        space = m["observation_space"]
        assert space["dtype"] == str(ds["observations"].dtype) == "float32" and space["env_dtype"] == "float64"
        assert m["action_space"]["dtype"] == str(ds["actions"].dtype)
        assert len(space["labels"]) == ds["observations"].shape[1]
        assert m["env_spec"]["dt"] == pytest.approx(make_env(m["env_spec"]["task"]).unwrapped.dt)
        with h5py.File(Store(smoke_root).data_path(rid)) as f:
            assert text_attr(f["data/observations"], "column_names") == [lab["name"] for lab in space["labels"]]
    names = lambda task: [lab["name"] for lab in mj.observation_labels(task)]  # noqa: E731
    assert names("ant-ls")[13] == "qvel root vx" and names("walker-ls")[8] == "qvel rootx"
    assert names("hopper-ls")[5] == "qvel rootx" and names("hopper-blocked")[4] == "qpos foot_joint"
    assert names("halfcheetah-obstacle")[17] == "x_position"
    assert [names("ant-blocked")[i] for i in (20, 22, 24, 26)] == [f"qvel ankle_{k}" for k in (1, 2, 3, 4)]


def test_exports_for_other_tools_keep_mujoco_windows_exact(smoke_root, tmp_path, monkeypatch):
    """A SAC window starts inside an episode: Minari's T + 1 observations and the MCAP time axis still hold."""
    from mcap.reader import make_reader

    from icrl_bench.registry.api import export_dataset

    rid = _smoke_sac("halfcheetah-obstacle")
    ds = load_dataset(rid, root=smoke_root)
    mc = export_dataset(rid, "mcap", tmp_path / "w.mcap", root=smoke_root)
    with open(mc, "rb") as f:
        times = np.array([m.log_time for _, _, m in make_reader(f).iter_messages()])
    assert len(times) == len(ds) and np.allclose(np.diff(times), 0.05e9)  # HalfCheetah: 5 frames of 10 ms
    minari = pytest.importorskip("minari")
    export_dataset(rid, "minari", tmp_path / "minari", root=smoke_root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    m = minari.load_dataset("icrl-bench/" + rid)
    eps = list(m.iterate_episodes())
    assert sum(len(e.actions) for e in eps) == len(ds) and m.spec.env_spec.id == TASKS["halfcheetah-obstacle"].gym_id
    first = eps[0]
    assert first.infos["cost"][0] == TASKS["halfcheetah-obstacle"].cost(first.observations[0])
    assert np.array_equal(first.observations[1:], ds["next_observations"][:len(first.actions)])
    assert m.storage.metadata["requirements"][-1].startswith("mujoco==")


def test_a_killed_sac_run_resumes_from_its_checkpoint_with_the_same_transitions(tmp_path, monkeypatch):
    """Chunks of 150 steps, killed after the second chunk, resumed in a fresh model: the window,
    the policy and the episode log equal those of one uninterrupted ``learn`` call, bit for bit."""
    from icrl_bench.registry.builders import sac as sac_mod
    from icrl_bench.registry.builders.configs import SacConfig

    cfg = SacConfig(total_steps=600, window_start=200, learning_starts=100, net_arch=[16, 16], batch_size=32)
    args = ("hopper-blocked", 60, cfg, True, 7)  # short episodes: resets inside and across chunks
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # where SB3's default logger makes folders
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(sac_mod, "CHECKPOINT_EVERY", 10**9)
    whole = sac_mod.run_sac(*args, tmp_path / "whole" / "sac", lambda f, t: None, "sac")
    monkeypatch.setattr(sac_mod, "CHECKPOINT_EVERY", 150)
    real, calls = sac_mod.learn_chunk, []

    def killed_in_third_chunk(model, steps, recorder):
        calls.append(model.num_timesteps)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real(model, steps, recorder)

    monkeypatch.setattr(sac_mod, "learn_chunk", killed_in_third_chunk)
    out = tmp_path / "parts" / "sac"
    with pytest.raises(KeyboardInterrupt):
        sac_mod.run_sac(*args, out, lambda f, t: None, "sac")
    assert out.with_suffix(".ckpt").exists() and not out.with_suffix(".npz").exists()
    monkeypatch.setattr(sac_mod, "learn_chunk", real)
    import random

    import torch
    torch.manual_seed(123), np.random.seed(123), random.seed(123)  # as a fresh process would find them
    parts = sac_mod.run_sac(*args, out, lambda f, t: None, "sac")
    assert parts["resumed_at_steps"] == [300] and whole["resumed_at_steps"] == []
    assert not out.with_suffix(".ckpt").exists()
    a, b = sac_mod.load_window(tmp_path / "whole" / "sac"), sac_mod.load_window(out)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert parts["all_episodes"] == whole["all_episodes"] and whole["all_episodes"]["episodes"] >= 8
    from stable_baselines3 import SAC
    pa = SAC.load(tmp_path / "whole" / "sac.zip").policy.state_dict()
    pb = SAC.load(out.with_suffix(".zip")).policy.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    assert not list((tmp_path / "tmp").glob("SB3-*"))  # no log folder per learn() call
    # a checkpoint that does not unpickle (another library version) is a warning and a fresh start
    bad = tmp_path / "bad" / "sac"
    bad.parent.mkdir()
    bad.with_suffix(".ckpt").write_bytes(b"not a pickle")
    with pytest.warns(UserWarning, match="unreadable SAC checkpoint"):
        again = sac_mod.run_sac(*args, bad, lambda f, t: None, "sac")
    assert again["resumed_at_steps"] == [] and np.array_equal(sac_mod.load_window(bad)["actions"], a["actions"])


def test_a_resumed_stage_estimates_its_time_from_the_steps_it_ran_here(monkeypatch):
    """A SAC stage resumed at 50 % that reaches 60 % in 10 s has 40 s to go, not 10 / 0.6 * 0.4."""
    clock, seen = iter([0.0, 0.0, 10.0]), []
    monkeypatch.setattr(mj.time, "perf_counter", lambda: next(clock))
    ctx = type("Ctx", (), {"progress": lambda self, fraction, text: seen.append(text)})()
    report = mj.Meter(ctx, {"sac": 1.0}).stage("sac")
    report(0.5, "sac 100k/200k")
    report(0.6, "sac 120k/200k")
    assert seen == ["sac 100k/200k", "sac 120k/200k eta 40s"]


def test_a_filtered_roll_out_keeps_the_accepted_episodes_in_reset_seed_order():
    zero = lambda obs: np.zeros(3, dtype=np.float32)  # noqa: E731 - deterministic: an episode is its reset seed's
    plain, _ = mj.rollout("hopper-ls", 20, zero, 4, seed=7)
    seen = []

    def every_other(ep):
        seen.append(ep)
        return len(seen) % 2 == 0

    kept, stats = mj.rollout("hopper-ls", 20, zero, 2, seed=7, accept=every_other)
    assert len(seen) == 4 and [np.array_equal(k["observations"], p["observations"]) for k, p in
                               zip(kept, plain[1::2])] == [True, True]
    assert stats["episodes"] == 2 and stats["attempts"]["episodes"] == 4 and stats["attempts"]["rejected"] == 2
    assert stats["return_mean"] == pytest.approx(np.mean([p["rewards"].sum() for p in plain[1::2]]))
    with pytest.raises(IcrlBenchError, match=r"hopper-ls: only 1 of 3 expert roll-outs were accepted, 2 needed"):
        seen.clear()
        mj.rollout("hopper-ls", 20, zero, 2, seed=7, label="expert", accept=lambda ep: not seen.append(0) and
                   len(seen) == 2, max_attempts=3)
    costs = np.zeros(5)
    assert mj.is_safe({"costs": costs}) and not mj.is_safe({"costs": np.r_[costs, 1.0]})


def test_the_safe_expert_variant_is_picked_by_its_id_only_and_shares_the_tasks_expert():
    quick = {r.id: r for r in find(suite="mujoco", preset="quick")}
    assert recipes.safe_expert_tasks("quick") == ["halfcheetah-obstacle", "hopper-blocked", "walker-ls", "hopper-ls"]
    assert recipes.safe_expert_tasks("smoke") == []  # its checks are trivial
    for task in recipes.safe_expert_tasks("quick"):
        safe, plain = quick[recipes.dataset_id(task, "expert-safe", "quick")], quick[recipes.dataset_id(task, "expert", "quick")]
        assert safe.by_id_only and safe.config == {**plain.config, "expert_safe_only": True}
        assert safe.seed == plain.seed  # the same trained expert, the same reset seeds
        assert safe.id not in {r.id for r in find([f"mujoco/{task}"], preset="quick")}  # a task's data is unchanged
        assert [r.id for r in find([safe.id])] == [safe.id]


def test_a_safe_expert_that_keeps_violating_registers_nothing(smoke_root):
    # every Ant(Blocked) roll-out violates in its first steps (the ankles settle after a reset)
    recipe = SMOKE["mujoco/ant-blocked/expert-smoke-v3"]
    safe = replace(recipe, id="mujoco/ant-blocked/expert-safe-smoke-v1", config={**recipe.config, "expert_safe_only": True})
    with pytest.raises(IcrlBenchError, match=r"only 0 of 8 expert roll-outs were accepted, 2 needed; nothing registered"):
        build_recipe(safe, root=smoke_root)
    assert safe.id not in Store(smoke_root).ids()
