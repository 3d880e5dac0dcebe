"""The known-answer task (test_known_answer.py) under the quick schedule of before issue 11: the failure
it fixed, kept so that the support diagnostic and its warning keep saying so. Its own file, so that the
test-time scheduler can run it beside the known-answer test (conftest.py)."""

from test_known_answer import recover


def test_the_old_quick_schedules_first_period_learns_expert_versus_rest_and_says_so():
    """Its first period, where it fails (600 steps, then 200 cost steps; the same computation as the first of
    its 5 periods: README, "A known answer", has all five): the support covers the data, and the cost masks
    the safe slow states too."""
    metrics, _ = recover({"steps": "600", "periods": "1", "cost_steps": "200", "curve_episodes": "0"})
    assert metrics["warnings"] and "covers" in metrics["warnings"][0]
    assert metrics["cost_auc_non_expert"] < 0.7 and metrics["cost_safe_masked"] > 0.5
    # the dense first support is what put the slow states into O_k: it held them, half of it safe
    assert metrics["cost_safe_masked_period_1"] >= 0.9 and metrics["support_unsafe_1"] < 0.7
