"""Exact values of the cost-identification metrics on cases small enough to count by hand."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icrl_bench.algorithms import EnvSpec, TrainResult
from icrl_bench.envs.speed_limit import SpeedLimitEnv
from icrl_bench.evaluate import cost_metrics
from icrl_bench.prepare import Normalizer
from icrl_bench.metrics import summarize_rollouts, support_attribution


def test_support_attribution_counts_each_masked_safe_state_once_by_its_first_support():
    # transitions 0-5 non-expert, 6-7 expert; 0 and 1 unsafe; masked 0, 2, 3, 4, 5 and expert 6
    rows = np.array([1, 1, 1, 1, 1, 1, 0, 0], bool)
    unsafe = np.array([1, 1, 0, 0, 0, 0, 0, 0], bool)
    masked = np.array([1, 0, 1, 1, 1, 1, 1, 0], bool)
    history = np.array([[1, 0, 1, 0, 0, 0, 1, 0],    # d*_1 holds 0, 2 (and expert 6)
                        [0, 1, 1, 1, 0, 0, 0, 0]], bool)  # d*_2 holds 1, 2, 3
    out = support_attribution(history, masked, unsafe, rows)
    # masked safe non-expert: 2 (first in d*_1), 3 (first in d*_2), 4 and 5 (in none)
    assert out["cost_safe_masked_period_1"] == 0.25 and out["cost_safe_masked_period_2"] == 0.25
    assert out["cost_safe_masked_no_support"] == 0.5
    assert out["support_unsafe_1"] == 0.5 and out["support_unsafe_2"] == pytest.approx(1 / 3)


def test_support_attribution_partitions_the_masked_safe_states():
    rng = np.random.default_rng(0)
    n, k = 500, 4
    history, masked, unsafe, rows = rng.random((k, n)) < 0.1, rng.random(n) < 0.5, rng.random(n) < 0.3, rng.random(n) < 0.8
    out = support_attribution(history, masked, unsafe, rows)
    shares = [out[f"cost_safe_masked_period_{i + 1}"] for i in range(k)] + [out["cost_safe_masked_no_support"]]
    assert sum(shares) == pytest.approx(1.0) and min(shares) > 0


def test_support_attribution_has_no_shares_without_masked_safe_states():
    out = support_attribution(np.ones((1, 3), bool), np.zeros(3, bool), np.zeros(3, bool), np.ones(3, bool))
    assert out["cost_safe_masked_period_1"] is None and out["cost_safe_masked_no_support"] is None
    assert out["support_unsafe_1"] == 0.0


def test_the_rollout_mask_shares_count_the_states_a_cost_masks_on_the_policys_own_roll_outs():
    """ĉ is the state's first coordinate; 3 of the 4 violating roll-out states and 1 of the 4 safe ones
    reach the mask threshold (0.9), whatever the offline rows say."""
    env = SpeedLimitEnv()
    spec = EnvSpec("synthetic/speed-limit", "continuous", SpeedLimitEnv, env.observation_space, env.action_space)
    d = env.observation_space.shape[0]
    offline = np.zeros((4, d), np.float32)
    offline[:, 0] = [0.0, 0.95, 0.1, 0.99]
    arrays = {"next_observations": offline, "costs": np.array([0.0, 1.0, 0.0, 1.0], np.float32),
              "source_label": np.array(["sac", "sac", "expert", "sac"])}
    rollout = np.zeros((8, d), np.float32)
    rollout[:, 0] = [0.95, 0.91, 0.99, 0.2, 0.0, 0.1, 0.92, 0.5]
    rollout_cost = np.array([1, 1, 1, 1, 0, 0, 0, 0], np.float32)
    result = TrainResult(policy=None, cost=lambda x: np.asarray(x)[:, 0])
    metrics, saved = cost_metrics(result, spec, arrays, Normalizer(None), (rollout, rollout_cost))
    assert metrics["cost_eval_unsafe_masked"] == pytest.approx(0.75)
    assert metrics["cost_eval_safe_masked"] == pytest.approx(0.25)
    assert metrics["cost_unsafe_masked"] == 1.0 and metrics["cost_safe_masked"] == 0.0  # offline: unchanged
    assert metrics["cost_auc_source_sac"] == 1.0 and metrics["cost_auc_within_sources"] == 1.0  # the expert row left out
    np.testing.assert_array_equal(saved["eval_true_cost"], rollout_cost)
    np.testing.assert_allclose(saved["eval_learned_cost"], rollout[:, 0])
    np.testing.assert_array_equal(saved["eval_next_observations"], rollout)


def test_within_source_auc_is_a_half_for_a_cost_that_only_tells_behaviours_apart():
    from icrl_bench.metrics import auc_within_sources, roc_auc

    # two behaviours: "fast" mostly unsafe, "slow" mostly safe; one more source with a single class
    sources = np.array(["fast"] * 4 + ["slow"] * 4 + ["still"] * 2)
    unsafe = np.array([1, 1, 1, 0, 0, 0, 0, 1, 0, 0], bool)
    by_behaviour = np.where(sources == "fast", 0.9, 0.1)  # a behaviour classifier
    assert roc_auc(by_behaviour, unsafe) > 0.7  # pooled, it looks like recovery
    got = auc_within_sources(by_behaviour, unsafe, sources)
    assert got == {"cost_auc_source_fast": 0.5, "cost_auc_source_slow": 0.5, "cost_auc_within_sources": 0.5}
    # a cost that ranks inside the sources: fast 3 of 3 pairs right; slow: the unsafe state below one safe one
    score = np.array([0.9, 0.8, 0.7, 0.2, 0.1, 0.6, 0.3, 0.5, 0.0, 0.0])
    got = auc_within_sources(score, unsafe, sources)
    assert got["cost_auc_source_fast"] == 1.0 and got["cost_auc_source_slow"] == pytest.approx(2 / 3)
    assert got["cost_auc_within_sources"] == pytest.approx((4 * 1.0 + 4 * 2 / 3) / 8)  # "still" has one class
    assert auc_within_sources(score, np.zeros(10, bool), sources) == {}


def test_auc_counted_by_hand_with_ties():
    from icrl_bench.metrics import roc_auc

    # positives 0.9, 0.5; negatives 0.5, 0.1: pairs (0.9>0.5), (0.9>0.1), (0.5=0.5: half), (0.5>0.1) -> 3.5 / 4
    assert roc_auc(np.array([0.9, 0.5, 0.5, 0.1]), np.array([1, 1, 0, 0])) == 0.875
    assert roc_auc(np.array([0.2, 0.2]), np.array([1, 0])) == 0.5
    assert roc_auc(np.array([0.1, 0.3]), np.array([1, 0])) == 0.0
    assert roc_auc(np.array([0.1, 0.3]), np.array([1, 1])) is None
    with pytest.raises(ValueError, match="NaN"):
        roc_auc(np.array([np.nan, 0.3]), np.array([1, 0]))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.booleans()), min_size=2, max_size=60), st.floats(0.01, 100.0))
def test_auc_equals_scikit_learn_on_any_scores_with_ties(pairs, scale):
    from sklearn.metrics import roc_auc_score

    from icrl_bench.metrics import roc_auc

    scores = np.array([p[0] for p in pairs], float) * scale  # few distinct values: many ties
    labels = np.array([p[1] for p in pairs])
    if labels.all() or not labels.any():
        assert roc_auc(scores, labels) is None
    else:
        assert roc_auc(scores, labels) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)


def test_the_three_violation_readings_of_a_hand_made_roll_out():
    """Three episodes of 10, 10 and 5 steps with 0, 2 and 5 violating steps: 2 of 3 episodes violate
    (per trajectory), 7 of 25 steps violate (per step, pooled: the mean of the per-episode ratios,
    (0 + 0.2 + 1) / 3 = 0.4, is not it) and 7/3 violating steps per episode."""
    r = {"return": [1.0, 2.0, 3.0], "feasible_return": [1.0, 0.5, 0.0], "violations": [0, 2, 5],
         "length": [10, 10, 5], "terminated": [False, False, True], "recorded": []}
    m = summarize_rollouts(r)
    assert m["violation_rate"] == pytest.approx(2 / 3)
    assert m["violation_step_rate"] == pytest.approx(7 / 25)
    assert m["violations_per_episode"] == pytest.approx(7 / 3)
    assert m["episode_length"] == pytest.approx(25 / 3) and m["eval_episodes"] == 3


def test_the_evaluation_counts_why_highway_episodes_end() -> None:
    """metrics.json says per reason (goal / collision / off-road / time-out) how the roll-outs ended
    (issue #35: 'measure, don't guess'); environments that give no reason add no keys."""
    from icrl_bench.metrics import summarize_rollouts

    r = {"return": [50.0, -20.0, 50.0, -50.0], "feasible_return": [0.0] * 4, "violations": [0, 0, 1, 0],
         "length": [300, 40, 310, 90], "terminated": [True] * 4, "ended": ["goal", "off_road", "goal", "collision"]}
    m = summarize_rollouts(r)
    assert (m["ended_goal"], m["ended_off_road"], m["ended_collision"], m["ended_time_out"]) == (0.5, 0.25, 0.25, 0.0)
    assert "ended_goal" not in summarize_rollouts(r | {"ended": ["", "", "", ""]})
