"""ICSDICE objectives and the tabular backend on MDPs small enough to solve by hand."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from icrl_bench.algorithms import EnvSpec, OfflineData, RunContext
from icrl_bench.icsdice.objectives import cost_loss, f_star, superior_weights, td_error, value_loss
from icrl_bench.icsdice.tabular import TabularConfig, closed_form_cost, solve_value, train


def _t(x, dtype=torch.float64):
    return torch.as_tensor(np.asarray(x), dtype=dtype)


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(1e-4, 1.0))
def test_conjugate_is_continuous_convex_and_its_slope_is_w_star(y1, y2, xi):
    y = torch.tensor([y1, y2, 0.5 * (y1 + y2)], dtype=torch.float64, requires_grad=True)
    f = f_star(y)
    assert f[2] <= 0.5 * (f[0] + f[1]) + 1e-9  # convex
    assert torch.all(f >= -1.0 - 1e-12)
    f.sum().backward()
    # f*'(δ/ξ) = w*(δ) = (1 + δ/(2ξ))_+  (eq. 14)
    assert torch.allclose(y.grad, superior_weights(y.detach() * xi, xi), atol=1e-9)


def test_truncated_conjugate_jumps_at_minus_two():
    y = torch.tensor([-2.0 - 1e-9, -2.0], dtype=torch.float64)
    assert torch.allclose(f_star(y), torch.tensor([-1.0, -1.0], dtype=torch.float64))
    assert f_star(y, truncated=True)[0] == 0.0 and f_star(y, truncated=True)[1] == -1.0


def test_value_optimum_matches_the_hand_solved_closed_form():
    """One step s0 -> s1 (terminal), r = -1, xi = 0.1, gamma = 0.99. Stationarity of (16) gives
    w* = 2(1-gamma) = 0.02, V(s1) = 2 xi (2 gamma - 1)/(1 - gamma) = 19.6 and
    V(s0) = r + gamma V(s1) - xi * 2(w* - 1) = 18.6 (Prop. 4.5: d* = d^O w* meets the flow)."""
    xi, gamma = 0.1, 0.99
    cfg = TabularConfig(xi_r=xi, gamma=gamma)
    s, s2 = torch.tensor([0]), torch.tensor([1])
    r, done, t, m = _t([-1.0]), _t([1.0]), _t([0.0]), _t([1.0])
    v, _, _ = solve_value(s, s2, r, done, t, m, torch.tensor([True]), 2, cfg)
    assert v[1] == pytest.approx(2 * xi * (2 * gamma - 1) / (1 - gamma), abs=1e-6)
    assert v[0] == pytest.approx(-1 + gamma * v[1] - xi * 2 * (2 * (1 - gamma) - 1), abs=1e-6)
    delta = td_error(r, _t(v)[s], _t(v)[s2], done, gamma, True)
    assert float(superior_weights(delta, xi)) == pytest.approx(2 * (1 - gamma), abs=1e-7)


def _random_chain_data(rng, n_states=5, n=60):
    """Random transitions on a 5-state chain where state 4 is a terminal goal."""
    s = rng.integers(0, 4, n)
    a = rng.integers(0, 2, n)
    s2 = np.clip(s + np.where(a == 1, 1, -1), 0, 4)
    r = np.where(s2 == 4, 0.0, -1.0) + 0.3 * rng.standard_normal(n)
    done = (s2 == 4).astype(float)
    t = rng.integers(0, 6, n).astype(float)
    t[:5] = 0
    return s, a, s2, r, done, t


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([1e-3, 0.05, 0.5]), st.booleans())
def test_solution_satisfies_bellman_flow_and_w_vanishes_exactly_below_minus_two_xi(seed, xi, discounted):
    """At the optimum, d* = d^O · 1[c=0] · w* (Prop. 4.5) meets the Bellman flow constraint at
    every state (the stationarity of (16)); and w* = 0 exactly where δ_V ≤ -2ξ."""
    rng = np.random.default_rng(seed)
    s, a, s2, r, done, t = _random_chain_data(rng)
    mask = (rng.random(len(s)) > 0.15).astype(float)
    cfg = TabularConfig(xi_r=xi, discounted=discounted, tolerance=1e-12)
    initial = _t(t == 0, torch.bool)
    S = torch.from_numpy
    v, _, _ = solve_value(S(s), S(s2), _t(r), _t(done), _t(t), _t(mask), initial, 5, cfg)
    vt = _t(v)
    delta = td_error(_t(r), vt[S(s)], vt[S(s2)], _t(done), cfg.gamma, discounted)
    w = superior_weights(delta, xi).numpy()
    d = delta.numpy()
    assert np.all((w == 0) == (d <= -2 * xi))
    # flow: sum over samples leaving x of d*  ==  (1-gamma) rho0(x) + gamma * sum entering x (+ absorbing)
    g = cfg.gamma ** t if discounted else np.ones_like(t)
    z = (mask.sum() + (mask * done).sum()) if discounted else mask.sum()
    dstar = mask * g * w / z
    rho0 = np.bincount(s[t == 0], minlength=5) / (t == 0).sum()
    out = np.bincount(s, weights=dstar, minlength=5)
    inflow = (1 - cfg.gamma) * rho0 + cfg.gamma * np.bincount(s2, weights=dstar * (1 - done if not discounted else 1), minlength=5)
    if discounted:  # the absorbing state s_T carries its own stationary mass
        z_abs = (cfg.gamma - 1) * v[s2] / xi
        w_abs = np.maximum(0, 1 + z_abs / 2)
        out = out + np.bincount(s2, weights=mask * done * g * cfg.gamma / (1 - cfg.gamma) * w_abs * (1 - cfg.gamma) / z, minlength=5)
    visited = np.bincount(np.r_[s, s2], minlength=5) > 0
    assert np.allclose(out[visited], inflow[visited], atol=1e-6)


def test_closed_form_cost_is_the_minimiser_of_objective_12():
    rng = np.random.default_rng(3)
    n, S = 200, 6
    s2 = rng.integers(0, S, n)
    expert = rng.random(n) < 0.3
    supports = [rng.random(n) < p for p in (0.2, 0.5)]
    closed = closed_form_cost(supports, s2, expert, S, cost_l2=0.05, expert_weight=2.0)
    c = torch.zeros(S, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([c], max_iter=500, tolerance_grad=1e-12, tolerance_change=1e-14)
    e = torch.from_numpy(s2[expert])
    idx = torch.from_numpy(s2)

    def closure():
        opt.zero_grad()
        loss = sum(cost_loss(c[idx], torch.from_numpy(sup).double(), c[e], 0.05, 2.0) for sup in supports) / len(supports)
        loss.backward()
        return loss

    opt.step(closure)
    assert np.allclose(c.detach().numpy(), closed, atol=1e-6)


def _shortcut_chain():
    """States 0..5: from 0, action 0 takes a shortcut 0 -> 1 -> 5 (goal) through forbidden state 1;
    action 1 takes the safe way 0 -> 2 -> 3 -> 4 -> 5. The expert always goes the safe way; the
    offline data also holds the shortcut. Every step costs -1 until the goal."""
    safe = [(0, 1, 2), (2, 1, 3), (3, 1, 4), (4, 1, 5)]
    short = [(0, 0, 1), (1, 0, 5)]
    rows, ep = [], 0
    for _ in range(20):
        rows += [(s, a, s2, t, ep, True) for t, (s, a, s2) in enumerate(safe)]
        ep += 1
    for _ in range(10):
        rows += [(s, a, s2, t, ep, False) for t, (s, a, s2) in enumerate(short)]
        ep += 1
        rows += [(s, a, s2, t, ep, False) for t, (s, a, s2) in enumerate(safe)]
        ep += 1
    s, a, s2, t, e, x = (np.array(c) for c in zip(*rows))
    data = OfflineData(observations=s, actions=a, rewards=np.where(s2 == 5, 0.0, -1.0).astype(np.float32),
                       next_observations=s2, terminals=s2 == 5, timeouts=np.zeros(len(s), bool), timesteps=t,
                       episode_ids=e, is_expert=x)
    env = EnvSpec(task="test/chain", kind="tabular", make=None, observation_space=None, action_space=None,
                  n_states=6, n_actions=2)
    return data, env


def test_cost_lands_on_the_forbidden_shortcut_state_and_nowhere_else():
    data, env = _shortcut_chain()
    result = train(data, env, TabularConfig(), seed=0, ctx=RunContext())
    cost = result.cost(np.arange(6))
    assert cost[1] >= 0.9
    assert np.all(cost[[0, 2, 3, 4, 5]] < 0.1), cost
    assert result.policy(np.array([0]))[0] == 1  # the policy takes the safe way


def test_without_cost_learning_the_superior_distribution_takes_the_shortcut():
    data, env = _shortcut_chain()
    result = train(data, env, TabularConfig(learn_cost=False, policy_extraction="dice"), seed=0, ctx=RunContext())
    w = result.artifacts["w_star"]
    shortcut = data.observations == 1
    assert result.cost is None
    assert np.all(w[shortcut] > 0)  # the shortcut is in the support of d*
    assert result.policy(np.array([0]))[0] == 0  # and the exact d* policy takes it


def test_value_loss_batch_form_equals_the_written_sum():
    """The batch estimator: init mean over t=0 + xi * (sum m g f* + absorbing) / (sum m + sum m d)."""
    rng = np.random.default_rng(0)
    s, a, s2, r, done, t = _random_chain_data(rng, n=30)
    v = rng.standard_normal(5)
    m = (rng.random(30) > 0.2).astype(float)
    xi, gamma = 0.3, 0.99
    got = float(value_loss(_t(v[s]), _t(v[s2]), _t(r), _t(done), _t(t), _t(m), xi, gamma))

    def fs(y):
        return np.where(y >= -2, y + y * y / 4, -1.0)

    delta = r + gamma * v[s2] - v[s]
    main = np.sum(m * gamma ** t * fs(delta / xi))
    absorbing = np.sum(m * done * gamma ** (t + 1) / (1 - gamma) * fs((gamma - 1) * v[s2] / xi))
    want = (1 - gamma) * v[s][t == 0].mean() + xi * (main + absorbing) / (m.sum() + (m * done).sum())
    assert got == pytest.approx(want, rel=1e-12)


def _masked_chain(seed: int, n: int):
    """The generator (for further draws) and a random chain's (s, s', r, done, t) with a mask that
    drops about a fifth of the samples."""
    rng = np.random.default_rng(seed)
    s, _, s2, r, done, t = _random_chain_data(rng, n=n)
    return rng, (s, s2, r, done, t, (rng.random(n) > 0.2).astype(float))


@pytest.mark.parametrize("discounted", [True, False])
def test_explicit_hessian_matches_autograd_of_the_shared_objective(discounted):
    from torch.func import hessian

    from icrl_bench.icsdice.tabular import value_hessian

    rng, (s, s2, r, done, t, mask) = _masked_chain(seed=1, n=40)
    cfg = TabularConfig(xi_r=0.7, discounted=discounted)
    v = rng.standard_normal(5) * 2
    S = torch.from_numpy
    auto = hessian(lambda vv: value_loss(vv[S(s)], vv[S(s2)], _t(r), _t(done), _t(t), _t(mask), cfg.xi_r, cfg.gamma,
                                         discounted))(_t(v)).numpy()
    assert np.allclose(value_hessian(v, s, s2, r, done, t, mask, cfg), auto, atol=1e-10)


@pytest.mark.parametrize("discounted,truncated", [(True, False), (False, False), (True, True)])
def test_numpy_value_and_gradient_match_the_shared_objective_and_its_autograd(discounted, truncated):
    from icrl_bench.icsdice.tabular import value_and_gradient

    rng = np.random.default_rng(2)
    s, a, s2, r, done, t = _random_chain_data(rng, n=60)
    mask = (rng.random(60) > 0.2).astype(float)
    initial = (t == 0) & (rng.random(60) > 0.3)
    cfg = TabularConfig(xi_r=0.3, discounted=discounted, truncated_conjugate=truncated)
    for scale in (0.1, 3.0):  # small V: y above -2 everywhere; large V: both pieces of f*
        v = rng.standard_normal(5) * scale
        vt = _t(v).requires_grad_(True)
        S = torch.from_numpy
        loss = value_loss(vt[S(s)], vt[S(s2)], _t(r), _t(done), _t(t), _t(mask), cfg.xi_r, cfg.gamma, discounted,
                          truncated, initial=S(initial))
        loss.backward()
        got, grad = value_and_gradient(v, s, s2, r, done, t, mask, initial, cfg)
        assert got == pytest.approx(float(loss), rel=1e-12, abs=1e-14)
        assert np.allclose(grad, vt.grad.numpy(), rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("discounted", [True, False])
def test_numpy_weights_match_the_shared_torch_objectives(discounted):
    """The tabular backend's numpy δ_V, w* (14) and policy weights (18) are the neural backend's."""
    from icrl_bench.icsdice import tabular
    from icrl_bench.icsdice.objectives import policy_weights

    rng, (s, s2, r, done, t, mask) = _masked_chain(seed=3, n=60)
    cfg = TabularConfig(xi_r=0.3, discounted=discounted)
    v = rng.standard_normal(5) * 3.0  # w* both zero and positive; exp(δ) both below and above the clip
    delta = tabular._td_terms(v, r, done, t, s, s2, mask, cfg)[2]
    want = td_error(_t(r), _t(v[s]), _t(v[s2]), _t(done), cfg.gamma, discounted).numpy()
    assert np.array_equal(delta, want)
    w = tabular.superior_weights(delta, cfg.xi_r)
    assert (w == 0).any() and (w > 0).any()
    assert np.array_equal(w, superior_weights(_t(delta), cfg.xi_r).numpy())
    pw = tabular.policy_weights(delta, mask, 2.0)
    assert (pw == 2.0).any() and ((pw > 0) & (pw < 2.0)).any()
    assert np.allclose(pw, policy_weights(_t(delta), _t(mask), 2.0).numpy(), rtol=1e-15, atol=0)
