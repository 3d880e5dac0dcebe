"""Batched members: a k-member run equals k separate runs with the same seeds."""

import dataclasses

import numpy as np
import pytest
import torch

from icrl_bench.algorithms import EnvSpec, OfflineData, RunContext
from icrl_bench.nets import MLP, MemberFunction, MemberPolicy, TanhGaussianPolicy
from icrl_bench.sampling import MixtureSampler, generators


class _Box:
    high = np.ones(3, np.float32)


def synthetic_data(seed=0, n=600, d=6):
    """Random continuous transitions: 3-dim actions in (-1, 1), 50-step episodes, every third one expert."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n + 1, d)).astype(np.float32)
    t = np.arange(n) % 50
    return OfflineData(observations=obs[:-1], actions=np.tanh(rng.standard_normal((n, 3))).astype(np.float32),
                       rewards=rng.standard_normal(n).astype(np.float32), next_observations=obs[1:],
                       terminals=(t == 49), timeouts=np.zeros(n, bool), timesteps=t, episode_ids=np.arange(n) // 50,
                       is_expert=(np.arange(n) // 50) % 3 == 0)


def synthetic_env():
    """A continuous EnvSpec with a 3-dim action box and no environment to roll out."""
    return EnvSpec(task="test/box", kind="continuous", make=None, observation_space=None, action_space=_Box())


def run_algorithm_1(data, cfg, members, policy=True):
    """ICSDICE's periods (value and actor steps, support, cost steps, mask) on ``members`` seeds at once."""
    from icrl_bench.icsdice.neural import ICSDICEModel

    model = ICSDICEModel(data, [data.is_expert] * len(members), synthetic_env(), cfg, members, policy=policy)
    for k in range(cfg.periods):
        if k:
            model.new_forward_nets()
        for _ in range(cfg.steps // cfg.periods):
            model.forward_step()
        model.add_support()
        for _ in range(cfg.cost_steps):
            model.cost_step()
        model.update_mask()
    return model


def test_batched_members_match_separate_runs():
    from icrl_bench.icsdice.neural import NeuralConfig

    torch.set_num_threads(1)
    cfg = NeuralConfig(steps=60, periods=2, cost_steps=20, batch_offline=32, batch_expert=16,
                       value_hidden=(32, 32), cost_hidden=(16,), actor_hidden=(32, 32), curve_episodes=0)
    data = synthetic_data()
    seeds = [3, 7, 11]

    def run(members):
        return run_algorithm_1(data, cfg, members)

    batched = run(seeds)
    x = torch.as_tensor(data.observations[:50])
    for m, s in enumerate(seeds):
        alone = run([s])
        assert np.allclose(MemberPolicy(batched.actor, m)(x.numpy()), MemberPolicy(alone.actor, 0)(x.numpy()), atol=1e-4)
        assert np.allclose(MemberFunction(batched.cost, m, "sigmoid")(x.numpy()),
                           MemberFunction(alone.cost, 0, "sigmoid")(x.numpy()), atol=1e-4)
        for k in range(cfg.periods):  # the same support of w* (float ties at the boundary aside)
            assert (batched.supports[k][m] != alone.supports[k][0]).float().mean() < 0.01
    # and the members really are different models
    assert not np.allclose(MemberPolicy(batched.actor, 0)(x.numpy()), MemberPolicy(batched.actor, 1)(x.numpy()))


def test_member_views_match_the_batched_forward():
    gens = generators([1, 2])
    net = MLP(2, 4, [8], 1, gens)
    pol = TanhGaussianPolicy(2, 4, 3, [8], gens, act_scale=0.4)
    x = torch.randn(5, 4)
    full = net(x.expand(2, -1, -1))[..., 0]
    act = pol.act(x.expand(2, -1, -1))
    for m in range(2):
        assert np.allclose(MemberFunction(net, m)(x.numpy()), full[m].detach().numpy(), atol=1e-6)
        assert np.allclose(MemberPolicy(pol, m)(x.numpy()), act[m].detach().numpy(), atol=1e-6)
    assert float(act.detach().abs().max()) <= 0.4


def test_tanh_gaussian_log_prob_is_a_density():
    """Integrates to 1 over the scaled action interval (1-D, numerically), and sample() agrees."""
    pol = TanhGaussianPolicy(1, 2, 1, [4], generators([0]), act_scale=2.0)
    obs = torch.zeros(1, 20_001, 2)
    a = torch.linspace(-2 + 1e-4, 2 - 1e-4, 20_001).reshape(1, -1, 1)
    density = pol.log_prob(obs, a).exp()[0]
    assert float(torch.trapezoid(density.detach(), a[0, :, 0])) == pytest.approx(1.0, abs=2e-3)
    acts, logp = pol.sample(obs[:, :5], torch.randn(1, 5, 1))
    assert torch.allclose(logp, pol.log_prob(obs[:, :5], acts), atol=1e-4)


def test_mixture_sampler_draws_half_expert_and_respects_labels():
    labelled = np.zeros(100, bool)
    labelled[:10] = True
    s = MixtureSampler([labelled, ~labelled], generators([0, 1]))
    idx = s.offline(40)
    assert idx.shape == (2, 40)
    assert labelled[idx[0, 20:]].all() and not labelled[idx[0, :20]].any()
    assert (~labelled)[idx[1, 20:]].all()
    assert labelled[s.expert(8)[0]].all()


@pytest.mark.parametrize("extract", ["with_value", "after_cost"])
def test_a_killed_icsdice_run_resumes_after_its_last_period(tmp_path, extract):
    """Interrupt period 3 of 3; the rerun resumes from the checkpoint of period 2 and ends where an
    uninterrupted run ends (in either extraction order: the extraction's generators are checkpointed too)."""
    from icrl_bench.icsdice.neural import NeuralConfig, train_members

    torch.set_num_threads(1)
    cfg = NeuralConfig(steps=90, periods=3, cost_steps=10, batch_offline=32, batch_expert=16, value_hidden=(16,),
                       cost_hidden=(16,), actor_hidden=(16,), curve_episodes=0, log_every=10, extract=extract)
    data = synthetic_data()
    x = data.observations[:40]
    whole = train_members([data], synthetic_env(), cfg, [5], [RunContext(tmp_path / "a")])[0]

    class Killed(Exception):
        pass

    def kill(fraction, text):
        if text.startswith("period 3/3"):
            raise Killed

    with pytest.raises(Killed):
        train_members([data], synthetic_env(), cfg, [5], [RunContext(tmp_path / "b", progress=kill)])
    assert (tmp_path / "b" / "checkpoints" / "icsdice.pt").exists()
    ctx = RunContext(tmp_path / "b")
    resumed = train_members([data], synthetic_env(), cfg, [5], [ctx])[0]
    assert np.allclose(resumed.policy(x), whole.policy(x), atol=1e-6)
    assert np.allclose(resumed.cost(x), whole.cost(x), atol=1e-6)
    assert [r.get("step") for r in ctx.rows] == [r.get("step") for r in whole.log]
    assert not (tmp_path / "b" / "checkpoints" / "icsdice.pt").exists()  # removed once finished
    assert ctx.resumed_seconds > 0  # the killed part's training time is carried into the run's train_seconds


def test_extracting_the_policy_after_the_cost_changes_the_policy_alone(tmp_path):
    """Algorithm 1's order (``extract="after_cost"``) trains V, O_k and the cost exactly as the authors'
    order does (the extraction draws from its own generators); only the actor differs."""
    from icrl_bench.icsdice.neural import NeuralConfig, train_members

    torch.set_num_threads(1)
    data, x = synthetic_data(), synthetic_data().observations[:40]
    runs = {}
    for order in ("with_value", "after_cost"):
        cfg = NeuralConfig(steps=60, periods=2, cost_steps=10, batch_offline=32, batch_expert=16, value_hidden=(16,),
                           cost_hidden=(16,), actor_hidden=(16,), curve_episodes=0, log_every=10, extract=order)
        runs[order] = train_members([data], synthetic_env(), cfg, [4], [RunContext(tmp_path / order)])[0]
    a, b = runs["with_value"], runs["after_cost"]
    assert np.array_equal(a.artifacts["support_history"], b.artifacts["support_history"])
    assert np.allclose(a.cost(x), b.cost(x), atol=1e-6)
    assert not np.allclose(a.policy(x), b.policy(x), atol=1e-3)
    assert any("extract_loss" in r for r in b.log) and not any("extract_loss" in r for r in a.log)


def test_the_policy_extracted_after_the_cost_leaves_the_masked_transitions_out():
    """Half the transitions act at +0.8, half at -0.8; masking the -0.8 ones, the extracted policy acts
    near +0.8, and the weights are (18)'s exactly: m · min(exp(δ_V), 10) with the frozen V."""
    from icrl_bench.icsdice.neural import ICSDICEModel, NeuralConfig
    from icrl_bench.icsdice.objectives import td_error

    torch.set_num_threads(1)
    data = synthetic_data()
    plus = np.arange(len(data.actions)) % 2 == 0
    data.actions[:] = np.where(plus[:, None], 0.8, -0.8).astype(np.float32)
    cfg = NeuralConfig(steps=0, periods=1, batch_offline=64, batch_expert=32, value_hidden=(16,), cost_hidden=(16,),
                       actor_hidden=(32,), curve_episodes=0, extract="after_cost")
    model = ICSDICEModel(data, [data.is_expert], synthetic_env(), cfg, [2])
    model.mask = torch.as_tensor(plus, dtype=torch.float32)[None]
    with torch.no_grad():
        v = model.value(torch.cat([model.obs, model.nobs])[None])[0, :, 0]
    v_s, v_s2 = v[:len(model.obs)], v[len(model.obs):]
    delta = td_error(model.rew, v_s, v_s2, model.done, cfg.gamma, cfg.discounted)
    expected = torch.as_tensor(plus, dtype=torch.float32) * torch.clamp(torch.exp(delta), max=10.0)
    assert torch.allclose(model.extraction_weights()[0], expected, atol=1e-5)
    model.extract_policy(400)
    act = MemberPolicy(model.actor, 0)(data.observations[:200])
    assert float(np.mean(act)) > 0.6


def test_device_names_resolve():
    from icrl_bench.errors import IcrlBenchError
    from icrl_bench.training import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(IcrlBenchError, match="choose auto, cpu or cuda"):
        resolve_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(IcrlBenchError) as e:
            resolve_device("cuda")
        assert "\n" not in str(e.value) and "--device cpu" in str(e.value)


def test_member_views_are_cpu_snapshots_taken_when_made():
    """Evaluation reads a copy of the member's weights: training on afterwards (on any device)
    does not change a policy or cost already handed to the harness."""
    gens = generators([1, 2])
    pol = TanhGaussianPolicy(2, 4, 3, [8], gens)
    net = MLP(2, 4, [8], 1, gens)
    x = np.random.default_rng(0).standard_normal((5, 4)).astype(np.float32)
    p, f = MemberPolicy(pol, 1), MemberFunction(net, 1)
    before_p, before_f = p(x), f(x)
    with torch.no_grad():
        for prm in [*pol.parameters(), *net.parameters()]:
            prm.add_(1.0)
    assert np.array_equal(p(x), before_p) and np.array_equal(f(x), before_f)
    assert not np.allclose(MemberPolicy(pol, 1)(x), before_p)  # a new view sees the new weights


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="no CUDA device here"))])
def test_icsdice_trains_on_a_device_and_evaluates_on_the_cpu(device):
    """Data, pools and generators on the device, no host sync needed by a step; the results come
    back as CPU numpy functions. On the CPU the run equals the default (device auto) run exactly."""
    import dataclasses

    from icrl_bench.icsdice.neural import NeuralConfig, train_members

    torch.set_num_threads(1)
    cfg = NeuralConfig(steps=40, periods=2, cost_steps=5, batch_offline=32, batch_expert=16, value_hidden=(16,),
                       cost_hidden=(16,), actor_hidden=(16,), curve_episodes=0, log_every=10)
    data = synthetic_data()
    x = data.observations[:20]
    on = train_members([data] * 2, synthetic_env(), dataclasses.replace(cfg, device=device), [1, 2],
                       [RunContext(), RunContext()])
    for r in on:
        assert r.policy(x).shape == (20, 3) and r.cost(x).shape == (20,)
        assert isinstance(r.policy(x), np.ndarray)
    if device == "cpu":
        default = train_members([data] * 2, synthetic_env(), cfg, [1, 2], [RunContext(), RunContext()])
        assert all(np.array_equal(a.policy(x), b.policy(x)) and np.array_equal(a.cost(x), b.cost(x))
                   for a, b in zip(on, default))


def test_image_cost_members_match_separate_runs_and_their_cpu_views():
    """The CNN cost of the driving gap task: grouped convolutions keep the members independent, and a
    member's numpy view computes what the batched network does."""
    from icrl_bench.icsdice.neural import NeuralConfig
    from icrl_bench.nets import MemberCNN, member_function

    torch.set_num_threads(1)
    cfg = NeuralConfig(steps=20, periods=1, cost_steps=10, batch_offline=16, batch_expert=8, value_hidden=(16,),
                       cost_hidden=(8,), actor_hidden=(16,), curve_episodes=0)
    data = synthetic_data(n=300)
    data.cost_observations = np.random.default_rng(1).integers(0, 256, (300, 3, 16, 32), dtype=np.uint8)
    seeds = [3, 7]

    def run(members):
        return run_algorithm_1(data, cfg, members)

    batched = run(seeds)
    assert isinstance(batched.cost, MemberCNN)
    images = data.cost_observations[:40]
    full = torch.sigmoid(batched.cost(torch.as_tensor(images).expand(2, *images.shape))[..., 0]).detach().numpy()
    for m, s in enumerate(seeds):
        view = member_function(batched.cost, m, "sigmoid")(images)
        assert np.allclose(view, full[m], atol=1e-5)
        alone = member_function(run([s]).cost, 0, "sigmoid")(images)
        assert np.allclose(view, alone, atol=1e-4)
    assert not np.allclose(full[0], full[1])


def test_without_the_policy_the_value_supports_and_cost_are_bit_for_bit_the_same():
    """policy=False (the known-answer tests) leaves out the actor's steps and nothing else: the actor's
    loss reaches no other network, and the actor is still made, so later networks draw the same weights."""
    from icrl_bench.icsdice.neural import NeuralConfig

    torch.set_num_threads(1)
    cfg = NeuralConfig(steps=40, periods=2, cost_steps=10, batch_offline=32, batch_expert=16, value_hidden=(16, 16),
                       cost_hidden=(16,), actor_hidden=(16, 16), curve_episodes=0)
    data = synthetic_data()
    full, alone = run_algorithm_1(data, cfg, [3, 7]), run_algorithm_1(data, cfg, [3, 7], policy=False)
    for net in ("value", "cost"):
        a, b = getattr(full, net).state_dict(), getattr(alone, net).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), net
    assert all(torch.equal(x, y) for x, y in zip(full.supports, alone.supports)) and torch.equal(full.mask, alone.mask)
    # the actor trained in one and not in the other (a fresh one of the last period: its initial weights)
    fresh = run_algorithm_1(data, dataclasses.replace(cfg, steps=0), [3, 7], policy=False)
    w = "trunk.net.0.weight"
    assert torch.equal(alone.actor.state_dict()[w], fresh.actor.state_dict()[w])
    assert not torch.equal(full.actor.state_dict()[w], alone.actor.state_dict()[w])


@pytest.mark.slow  # ~5 s with a warm inductor cache, ~40 s cold (CI is cold)
def test_a_compiled_step_trains_as_the_eager_one_and_compiles_once():
    """``compile=True`` runs the same losses through torch.compile: the same training up to rounding,
    and one graph for every period (fresh nets each period must not recompile)."""
    from torch._dynamo.utils import counters

    from icrl_bench.icsdice.neural import NeuralConfig

    torch.set_num_threads(1)
    kw = dict(steps=60, periods=2, cost_steps=20, batch_offline=32, batch_expert=16, value_hidden=(32, 32),
              cost_hidden=(16,), actor_hidden=(32, 32), curve_episodes=0)
    data, x = synthetic_data(), synthetic_data().observations[:50]
    eager = run_algorithm_1(data, NeuralConfig(**kw), [3, 7])
    counters.clear()
    fast = run_algorithm_1(data, NeuralConfig(compile=True, **kw), [3, 7])
    assert counters["stats"]["unique_graphs"] == 1
    assert not np.array_equal(MemberPolicy(eager.actor, 0)(x), MemberPolicy(eager.actor, 1)(x))
    for m in range(2):
        assert np.allclose(MemberPolicy(eager.actor, m)(x), MemberPolicy(fast.actor, m)(x), atol=1e-3)
        cost = [MemberFunction(model.cost, m, "sigmoid")(x) for model in (eager, fast)]
        assert np.allclose(*cost, atol=1e-3)


def test_a_failed_compilation_is_one_line_naming_the_fix(monkeypatch):
    from icrl_bench.errors import IcrlBenchError
    from icrl_bench.training import compiled

    class BackendCompilerFailed(Exception):
        pass

    def broken(*args, **kwargs):
        raise BackendCompilerFailed("backend='inductor' raised:\nCppCompileError: C++ compile error\n...")

    monkeypatch.setattr(torch, "compile", lambda fn, **kw: broken)
    with pytest.raises(IcrlBenchError, match=r"^--set compile=true: torch.compile of the losses failed "
                                             r"\(backend='inductor' raised:\); install a C\+\+ compiler"):
        compiled(lambda: 0, "the losses")()
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):  # the function's own errors are not hidden
        compiled(lambda: 0, "the losses")()


def test_the_driving_tasks_floor_the_policy_std_and_the_floor_holds():
    """Issue #35: on the driving data (actions on a 0.031 lattice, almost all exactly 0) the authors'
    log-std floor of -20 lets the NLL ignore the rare rows that stop a lane change, the policy never
    damps lateral velocity and drives off the road. Every Table 2 method gets the driving floor on
    driving and HighD tasks, keeps the authors' elsewhere, and its policy's σ never goes below it."""
    from icrl_bench.algorithms import DRIVING_LOG_STD_MIN, get_method
    from icrl_bench.nets import LOG_STD_MIN

    for name in ("bc", "optidice-c", "icsdice", "icsdice-nodiscount"):
        method = get_method(name)
        for task in ("driving/velocity", "driving/distance", "highd/velocity"):
            assert method.config("continuous", task).log_std_min == DRIVING_LOG_STD_MIN, (name, task)
        assert method.config("continuous", "mujoco/ant-ls").log_std_min == LOG_STD_MIN, name
    pol = TanhGaussianPolicy(1, 2, 2, [8], generators([0]), log_std_min=DRIVING_LOG_STD_MIN)
    opt = torch.optim.Adam(pol.parameters(), lr=1e-2)
    obs, zero = torch.randn(1, 64, 2), torch.zeros(1, 64, 2)
    for _ in range(300):  # every action exactly 0: the free NLL would shrink σ without bound
        loss = -pol.log_prob(obs, zero).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    ceiling = 2 * (-DRIVING_LOG_STD_MIN - 0.5 * np.log(2 * np.pi))  # log density of two N(0, σ_min) at their mean
    with torch.no_grad():
        logp = pol.log_prob(obs, zero)
    assert float(logp.max()) <= ceiling + 1e-4
    assert float(logp.mean()) > ceiling - 0.5  # it reached the floor
    with pytest.raises(ValueError, match="log_std_min"):
        TanhGaussianPolicy(1, 2, 2, [8], generators([0]), log_std_min=3.0)
