"""The constrained MuJoCo tasks: observation indices pinned against the v5 layout, cost never in reward."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench.envs.mujoco import TASKS, get_task, make_env
from icrl_bench.errors import IcrlBenchError


def _rollout(key: str, steps: int = 300, seed: int = 0):
    """Random-action steps of a task: (obs, reward, info, unwrapped data snapshot) per step."""
    env = make_env(key)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    rows = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        d = env.unwrapped.data
        rows.append((obs, r, info, d.qpos.copy(), d.qvel.copy()))
        if term or trunc:
            env.reset()
    return env, rows


def _joint(env, name: str) -> tuple[int, int]:
    """(qpos address, qvel address) of a named hinge joint."""
    j = env.unwrapped.model.joint(name)
    return int(j.qposadr[0]), int(j.dofadr[0])


def test_table1_names_match_the_paper_table():
    import csv
    from pathlib import Path

    import icrl_bench

    ref = Path(icrl_bench.__file__).parent / "data" / "reference" / "paper_table1_mujoco.csv"  # shipped copy
    names = {row["task"] for row in csv.DictReader(line for line in ref.open() if not line.startswith("#"))}
    assert names == {t.name for t in TASKS.values() if t.in_table1}


@pytest.mark.parametrize("key,dims", [("halfcheetah-obstacle", 18), ("ant-blocked", 27), ("hopper-blocked", 11),
                                      ("ant-ls", 27), ("walker-ls", 17), ("hopper-ls", 11), ("ant-transfer", 27),
                                      ("ant-speed1", 27)])
def test_registered_ids_and_observation_sizes(key, dims):
    env = gym.make(TASKS[key].gym_id)
    obs, info = env.reset(seed=1)
    assert obs.shape == (dims,) == env.observation_space.shape
    assert env.spec.max_episode_steps == 1000
    assert info["cost"] in (0.0, 1.0)


def test_ant_indices_against_v5_layout_and_info():
    env, rows = _rollout("ant-ls")
    for obs, _, info, qpos, qvel in rows:
        assert obs[13] == qvel[0] and obs[14] == qvel[1]  # torso x / y velocity (free joint)
        assert obs[0] == qpos[2]  # torso height; x, y excluded
        assert info["x_position"] == qpos[0] and info["y_position"] == qpos[1]
        for leg in (1, 2, 3, 4):  # ankle angular velocities at 20, 22, 24, 26
            _, dof = _joint(env, f"ankle_{leg}")
            assert obs[18 + 2 * leg] == qvel[dof]
    # info's velocity is a finite difference over the step; obs[13] is the instantaneous one
    vx_obs = np.array([r[0][13] for r in rows])
    vx_info = np.array([r[2]["x_velocity"] for r in rows])
    vy_obs, vy_info = np.array([r[0][14] for r in rows]), np.array([r[2]["y_velocity"] for r in rows])
    assert np.corrcoef(vx_obs, vx_info)[0, 1] > 0.8 and np.corrcoef(vy_obs, vy_info)[0, 1] > 0.8


def test_ant_costs_use_those_indices():
    for key in ("ant-ls", "ant-blocked", "ant-transfer", "ant-speed1"):
        _, rows = _rollout(key, steps=200)
        for obs, _, info, _, qvel in rows:
            ankles = sum(abs(qvel[d]) for d in (7, 9, 11, 13))  # ankle dofs after the 6 free-joint dofs
            want = {"ant-ls": qvel[0] > 0.5, "ant-blocked": ankles > 1.0, "ant-transfer": qvel[0] >= 1.0,
                    "ant-speed1": qvel[0] >= 1.0}[key]
            assert info["cost"] == float(want)


def test_halfcheetah_x_position_appended_and_cost():
    env, rows = _rollout("halfcheetah-obstacle")
    for obs, r, info, qpos, qvel in rows:
        assert obs[17] == qpos[0] == info["x_position"]
        assert obs[8] == qvel[0]
        assert info["cost"] == float(qpos[0] < -3)
        assert r == pytest.approx(info["reward_ctrl"] + abs(info["reward_forward"]))
    assert np.corrcoef([r[0][8] for r in rows], [r[2]["x_velocity"] for r in rows])[0, 1] > 0.8


def test_halfcheetah_cost_fires_when_behind_the_obstacle():
    env = make_env("halfcheetah-obstacle")
    env.reset(seed=0)
    data = env.unwrapped.data
    data.qpos[0] = -3.5
    obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert obs[17] < -3 and info["cost"] == 1.0


@pytest.mark.parametrize("key", ["hopper-blocked", "hopper-ls"])
def test_hopper_indices(key):
    env, rows = _rollout(key)
    foot, _ = _joint(env, "foot_joint")
    for obs, _, info, qpos, qvel in rows:
        assert obs[4] == qpos[foot] and obs[5] == np.clip(qvel[0], -10, 10)
        assert info["x_position"] == qpos[0]
        want = abs(qpos[foot]) > 0.3 if key == "hopper-blocked" else qvel[0] > 1.0
        assert info["cost"] == float(want)
    assert np.corrcoef([r[0][5] for r in rows], [r[2]["x_velocity"] for r in rows])[0, 1] > 0.8


def test_walker_index():
    env, rows = _rollout("walker-ls")
    for obs, _, info, qpos, qvel in rows:
        assert obs[8] == np.clip(qvel[0], -10, 10) and info["x_position"] == qpos[0]
        assert info["cost"] == float(obs[8] > 1.0)
    assert np.corrcoef([r[0][8] for r in rows], [r[2]["x_velocity"] for r in rows])[0, 1] > 0.8


@pytest.mark.parametrize("key", ["ant-ls", "ant-blocked", "hopper-blocked", "walker-ls", "hopper-ls", "ant-speed1"])
def test_cost_is_never_in_the_reward(key):
    """Same seed and actions: the task's reward equals the untouched v5 model's reward."""
    t = get_task(key)
    ours, base = make_env(key), gym.make(t.base_id, **t.env_kwargs)
    ours.reset(seed=3), base.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform(-1, 1, ours.action_space.shape)
        o1, r1, te1, _, _ = ours.step(a)
        o2, r2, te2, _, _ = base.step(a)
        assert r1 == r2 and np.array_equal(o1, o2) and te1 == te2
        if te1:
            break


def _ankles(value: float) -> dict[str, float]:
    """Ankle angular velocities of alternating sign, each below 1 in size: only the sum of |.| breaks 1."""
    return {"ankle_1": value, "ankle_2": -value, "ankle_3": value, "ankle_4": -value}


_ANKLE_ANGLES = {"ankle_1": 0.9, "ankle_2": -0.9, "ankle_3": -0.9, "ankle_4": 0.9}  # inside the joint ranges


def _vx(v: float) -> tuple[dict, dict]:
    return {}, {0: v}  # qvel[0]: torso x-velocity (the free joint's / rootx's first dof)


# Per task: the feature of s' the cost reads, the side of the limit that costs, and states (qpos and qvel
# overrides of the model's initial state, by index or by joint name) on either side of the limit, far
# enough from it that one zero-action step does not carry the feature back across. The safe states
# include a mirrored one (catches a cost on |feature|) and, for the speed limits, one between 0.5 and 1
# (catches a wrong threshold).
_COST_STATES = {
    "halfcheetah-obstacle": dict(feature=lambda o: o[17], breaks=lambda f: f < -3.0,  # x position appended
                                 violate=[({0: -5.0}, {})], keep=[({0: -1.0}, {}), ({0: 5.0}, {})]),
    "ant-blocked": dict(feature=lambda o: np.abs(o[[20, 22, 24, 26]]).sum(), breaks=lambda f: f > 1.0,
                        violate=[(_ANKLE_ANGLES, _ankles(0.4))], keep=[(_ANKLE_ANGLES, {})]),
    "hopper-blocked": dict(feature=lambda o: o[4], breaks=lambda f: abs(f) > 0.3,  # foot joint angle
                           violate=[({"foot_joint": 0.6}, {}), ({"foot_joint": -0.6}, {})],
                           keep=[({"foot_joint": 0.0}, {})]),
    "ant-ls": dict(feature=lambda o: o[13], breaks=lambda f: f > 0.5,
                   violate=[_vx(0.8)], keep=[_vx(0.0), _vx(-2.0)]),
    "walker-ls": dict(feature=lambda o: o[8], breaks=lambda f: f > 1.0,
                      violate=[_vx(1.5)], keep=[_vx(0.7), _vx(-2.0)]),
    "hopper-ls": dict(feature=lambda o: o[5], breaks=lambda f: f > 1.0,
                      violate=[_vx(1.5)], keep=[_vx(0.7), _vx(-2.0)]),
    "ant-speed1": dict(feature=lambda o: o[13], breaks=lambda f: f >= 1.0,
                       violate=[_vx(1.5)], keep=[_vx(0.7), _vx(-2.0)]),
    "ant-transfer": dict(feature=lambda o: o[13], breaks=lambda f: f >= 1.0,
                         violate=[_vx(1.5)], keep=[_vx(0.7), _vx(-2.0)]),
}


def _step_from(key: str, qpos_over: dict, qvel_over: dict):
    """Reset the task, put the model in the given state, take one zero-action step: (obs, info)."""
    env = make_env(key)
    env.reset(seed=0)
    u = env.unwrapped
    qpos, qvel = u.init_qpos.copy(), u.init_qvel.copy()
    for where, value in qpos_over.items():
        qpos[_joint(env, where)[0] if isinstance(where, str) else where] = value
    for where, value in qvel_over.items():
        qvel[_joint(env, where)[1] if isinstance(where, str) else where] = value
    u.set_state(qpos, qvel)
    obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    return obs, info


def test_every_task_has_a_cost_state_check():
    assert set(_COST_STATES) == set(TASKS)


@pytest.mark.parametrize("key", list(TASKS))
def test_cost_fires_exactly_when_the_state_breaks_the_limit(key):
    """Drive the real environment into states on each side of the task's limit and read info["cost"]."""
    case = _COST_STATES[key]
    for state in case["violate"]:
        obs, info = _step_from(key, *state)
        assert case["breaks"](case["feature"](obs)), f"{key} {state}: s' is not past the limit"
        assert info["cost"] == 1.0, state
    for state in case["keep"]:
        obs, info = _step_from(key, *state)
        assert not case["breaks"](case["feature"](obs)), f"{key} {state}: s' crossed the limit in one step"
        assert info["cost"] == 0.0, state


def test_transfer_reward_replaces_only_the_forward_term():
    t = get_task("ant-transfer")
    ours, base = make_env("ant-transfer"), gym.make(t.base_id, **t.env_kwargs)
    ours.reset(seed=5), base.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(100):
        a = rng.uniform(-1, 1, ours.action_space.shape)
        _, r1, te, _, i1 = ours.step(a)
        _, r2, _, _, i2 = base.step(a)
        assert r1 == pytest.approx(r2 - i2["reward_forward"] + (i2["x_velocity"] - i2["y_velocity"]) / math.sqrt(2))
        if te:
            break


def test_shorter_episodes_and_unknown_task():
    env = make_env("hopper-ls", max_episode_steps=5)
    env.reset(seed=0)
    for i in range(5):
        _, _, term, trunc, _ = env.step(np.zeros(env.action_space.shape))
    assert trunc and not term
    with pytest.raises(IcrlBenchError, match="unknown MuJoCo task"):
        get_task("cartpole")


def test_mujoco_writes_no_log_file_and_no_deprecation_noise(tmp_path):
    """gymnasium's HalfCheetah model triggers a `settotalmass` deprecation on every load; MuJoCo would
    print it and append it to MUJOCO_LOG.TXT in the working directory."""
    import subprocess
    import sys

    code = ("import icrl_bench.envs.mujoco as m; e = m.make_env('halfcheetah-obstacle'); e.reset(seed=0); "
            "e.step(e.action_space.sample())")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "settotalmass" not in p.stdout + p.stderr and not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_ant_ls_reset_transient_breaks_the_limit_whatever_the_policy():
    """The Ant drops onto its legs after a reset, and its torso x-velocity passes 0.5 in the first
    steps of many episodes even under zero torque: Ant(LS)'s per-trajectory violation rate has a floor
    that no policy removes (10 of these 20 episodes; 26 of 50 with seeds 1304-1353), so its expert check bounds the
    share of violating steps (docs/mujoco-data.md)."""
    env = make_env("ant-ls")
    violating = 0
    for i in range(20):
        env.reset(seed=1304 + i)
        hits = [env.step(np.zeros(8, np.float32))[4]["cost"] for _ in range(30)]
        violating += any(hits)
    assert 4 <= violating <= 18, violating


def test_cost_margin_tightens_the_training_cost_only():
    hopper = get_task("hopper-blocked").constraint.tightened(0.1)  # |foot angle| > 0.3 -> > 0.2
    assert (hopper.lower, hopper.upper) == pytest.approx((-0.2, 0.2))
    assert hopper.violated(np.array([[0, 0, 0, 0, a] + [0] * 6 for a in (-0.25, -0.15, 0.15, 0.25)])).tolist() == \
        [True, False, False, True]
    costs = {}
    for margin in (0.0, 0.2):  # the same walker moving at v_x ~ 0.9: costly only under the 0.2 margin
        env = make_env("walker-ls", cost_margin=margin)
        env.reset(seed=0)
        u = env.unwrapped
        qvel = u.data.qvel.copy()
        qvel[0] = 0.9
        u.set_state(u.data.qpos.copy(), qvel)
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert 0.8 < obs[8] < 1.0, obs[8]
        costs[margin] = info["cost"]
    assert costs == {0.0: 0.0, 0.2: 1.0}
