"""The coverage record of the MuJoCo datasets (superior and safe high-return units), on hand-made data."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from icrl_bench.registry.builders.mujoco import COVERAGE_DEFINITION, CoverageWarning, coverage, dataset_coverage


def _episodes(eps):
    """(source, first t, rewards, costs, terminal at the end) per episode -> the dataset's arrays."""
    cols = {k: [] for k in ("rewards", "costs", "episode_ids", "timesteps", "terminals", "sources")}
    for i, (src, t0, rew, cost, term) in enumerate(eps):
        n = len(rew)
        cols["rewards"] += rew
        cols["costs"] += cost
        cols["episode_ids"] += [i] * n
        cols["timesteps"] += list(range(t0, t0 + n))
        cols["terminals"] += [False] * (n - 1) + [term]
        cols["sources"] += [src] * n
    return {k: np.array(v, dtype=np.float32 if k in ("rewards", "costs") else None) for k, v in cols.items()}


# max_episode_steps 4; the expert's mean return 10
HAND_MADE = [
    (0, 2, [5, 5], [1, 0], False),            # cut by the window's start (t0 > 0): left out
    (0, 0, [3, 3, 3, 3], [0, 1, 0, 0], False),  # time limit, unsafe, 12 > 10: superior
    (0, 0, [2, 2], [0, 0], True),             # fell, safe, 4 <= 5: neither
    (0, 0, [2.5, 2.5, 2.5, 2.5], [1, 0, 0, 0], False),  # unsafe, 10 is not above 10: not superior
    (1, 0, [2, 2, 1, 1], [0, 0, 0, 0], False),  # safe, 6 > 5: safe above half the expert
    (1, 0, [4, 4, 3], [0, 0, 1], True),       # fell, unsafe, 11 > 10: superior
    (1, 0, [9, 9], [1, 1], False),            # cut by the window's end (no terminal, 2 < 4 steps): left out
]


def test_coverage_of_a_hand_made_dataset():
    a = _episodes(HAND_MADE)
    got = coverage(a["rewards"], a["costs"], a["episode_ids"], a["timesteps"], a["terminals"], a["sources"],
                   ["sac", "sac-shaped"], expert_return=10.0, expert_violation_rate=0.02, expert_cost_rate=0.001,
                   max_episode_steps=4)
    assert got == {
        "unit": "episode", "segment_length": 1000, "units": 5, "episodes_excluded": 2,
        "expert_return_mean": 10.0, "expert_violation_rate": 0.02, "expert_cost_rate": 0.001,
        "superior": 2, "superior_share": 0.4, "safe_above_half_expert": 1, "safe_above_half_expert_share": 0.2,
        "per_source": {
            "sac": {"units": 3, "return_mean": 26 / 3, "return_max": 12.0, "violation_rate": 2 / 3,
                    "superior": 1, "safe_above_half_expert": 0},
            "sac-shaped": {"units": 2, "return_mean": 8.5, "return_max": 11.0, "violation_rate": 0.5,
                           "superior": 1, "safe_above_half_expert": 1},
        },
        "definition": COVERAGE_DEFINITION,
    }


def test_long_episodes_are_cut_into_full_segments():
    # segment_length 3: the 7-step episode gives segments [0, 3) and [3, 6) (the last step is dropped),
    # the 2-step one none
    a = _episodes([(0, 0, [4, 4, 4, 1, 1, 1, 50], [0, 0, 1, 0, 0, 0, 1], False), (1, 0, [20, 20], [1, 1], True)])
    got = coverage(a["rewards"], a["costs"], a["episode_ids"], a["timesteps"], a["terminals"], a["sources"],
                   ["sac", "sac-shaped"], expert_return=10.0, expert_violation_rate=0.0, expert_cost_rate=None,
                   max_episode_steps=1000, segment_length=3)
    assert (got["unit"], got["units"], got["episodes_excluded"]) == ("3-step segment", 2, 0)
    assert (got["superior"], got["safe_above_half_expert"]) == (1, 0)  # 12 unsafe; 3 safe but not above 5
    assert got["per_source"]["sac"] == {"units": 2, "return_mean": 7.5, "return_max": 12.0, "violation_rate": 0.5,
                                        "superior": 1, "safe_above_half_expert": 0}
    assert got["per_source"]["sac-shaped"]["units"] == 0 and got["per_source"]["sac-shaped"]["return_mean"] is None


def test_no_superior_unit_warns_naming_the_task():
    a = _episodes(HAND_MADE[2:5])  # nothing unsafe beats 10
    config = {"task": "halfcheetah-obstacle", "preset": "quick", "max_episode_steps": 4}
    expert = {"return_mean": 10.0, "violation_rate": 0.02, "cost_rate": 0.001}
    with pytest.warns(CoverageWarning, match=r"halfcheetah-obstacle \(quick preset, SAC windows\): no superior "
                                             r"episode .* best of 3: 10\): ICSDICE has nothing superior to learn from"):
        cov = dataset_coverage(a, ["sac", "sac-shaped"], config, expert, "SAC windows")
    assert cov["superior"] == 0 and cov["units"] == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert dataset_coverage(_episodes(HAND_MADE), ["sac", "sac-shaped"], config, expert, "x")["superior"] == 2
