"""The MuJoCo baselines of Table 1: each learns what it should on tiny synthetic data, batched
members equal separate runs, and every method runs end to end through the CLI."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score
from test_nets import synthetic_data, synthetic_env

from icrl_bench.algorithms import RunContext
from icrl_bench.baselines import bc, ls_iq, optidice_c, smodice
from icrl_bench.errors import IcrlBenchError

pytestmark = pytest.mark.slow  # the slow tier: pytest -m slow (README, Tests)

TINY = (32, 32)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _expert_shifted(shift=3.0):
    """Synthetic data whose labelled expert states sit apart from the unlabelled ones along x0."""
    data = synthetic_data()
    data.observations[data.is_expert, 0] += shift
    return data


def test_bc_reproduces_a_deterministic_expert():
    data = synthetic_data()
    e = data.is_expert
    W = np.random.default_rng(5).standard_normal((6, 3)).astype(np.float32) * 0.5
    data.actions[e] = 0.9 * np.tanh(data.observations[e] @ W)
    cfg = bc.BCConfig(steps=400, batch=64, actor_hidden=(64, 64), lr=3e-3, curve_episodes=0, log_every=100)
    res = bc.train(data, synthetic_env(), cfg, 1, RunContext())
    assert np.abs(res.policy(data.observations[e]) - data.actions[e]).mean() < 0.05
    assert res.cost is None and [r["step"] for r in res.log] == [100, 200, 300, 400]


@pytest.mark.parametrize("method", ["bc", "ls-iq"])
def test_batched_members_match_separate_runs(method):
    data, seeds = synthetic_data(), [3, 7]
    if method == "bc":
        mod, cfg = bc, bc.BCConfig(steps=60, batch=32, actor_hidden=TINY, curve_episodes=0)
    else:
        mod, cfg = ls_iq, ls_iq.LSIQConfig(steps=60, batch_offline=32, batch_expert=16, critic_hidden=TINY,
                                           actor_hidden=TINY, curve_episodes=0)
    batched = mod.train_members([data] * 2, synthetic_env(), cfg, seeds, [RunContext(), RunContext()])
    x = data.observations[:50]
    for m, s in enumerate(seeds):
        alone = mod.train(data, synthetic_env(), cfg, s, RunContext())
        assert np.allclose(batched[m].policy(x), alone.policy(x), atol=1e-4)
        if alone.cost is not None:
            assert np.allclose(batched[m].cost(x), alone.cost(x), atol=1e-4)
    assert not np.allclose(batched[0].policy(x), batched[1].policy(x))


@pytest.mark.parametrize("with_rewards", [False, True])
def test_smodice_discriminator_separates_expert_from_offline_states(with_rewards):
    data = _expert_shifted()
    cfg = smodice.SMODICEConfig(steps=400, batch=64, disc_hidden=TINY, value_hidden=TINY, actor_hidden=TINY,
                                disc_fraction=0.75, lr=3e-3, curve_episodes=0, log_every=100, with_rewards=with_rewards)
    res = smodice.train(data, synthetic_env(), cfg, 1, RunContext())
    cost = res.cost(data.observations)  # 1 - D(s): high off the expert states
    assert roc_auc_score(~data.is_expert, cost) > 0.9 and 0 <= cost.min() and cost.max() <= 1
    assert {r["phase"] for r in res.log} == {"discriminator", "policy"}
    assert all(np.isfinite(r["value_loss"]) for r in res.log if r["phase"] == "policy")


def test_smodice_rejects_an_unknown_divergence():
    with pytest.raises(IcrlBenchError, match="f=tv: 'smodice' allows kl | chi2"):
        smodice.SMODICE.config("continuous", "mujoco/ant-ls", {"f": "tv"})


def test_optidice_normaliser_drives_the_mean_weight_to_one(tmp_path):
    from icrl_bench.nets import load_cost

    data = synthetic_data()
    cfg = optidice_c.OptiDICEConfig(steps=600, periods=1, cost_steps=20, batch_offline=64, batch_expert=32,
                                    value_hidden=TINY, cost_hidden=(16,), actor_hidden=TINY, xi_r=0.1, lr=1e-2,
                                    curve_episodes=0, log_every=100)
    model = optidice_c.OptiDICEModel(data, [data.is_expert], synthetic_env(), cfg, [1])
    start = float(model.mean_weight()[0])
    for _ in range(cfg.steps):
        model.forward_step()
    assert abs(start - 1) > 1.0 and abs(float(model.mean_weight()[0]) - 1) < 0.2
    # soft-chi2 w* > 0 everywhere; the run saves the cost net like ICSDICE
    assert (model.add_support() > 0).all()
    res = optidice_c.train(data, synthetic_env(), cfg, 1, RunContext(run_dir=tmp_path))
    x = data.next_observations[:20]
    assert np.allclose(load_cost(tmp_path / "cost.pt")(torch.as_tensor(x)).numpy(), res.cost(x), atol=1e-5)


def test_optidice_c_cost_is_a_self_normalised_expectation_under_d_star():
    """Huge w* on the expert's transitions (α small, λ not settled) must not push the expert's cost
    over the feasibility threshold: the superior term weighs samples by w*/mean(w*)."""
    data = synthetic_data()
    cfg = optidice_c.OptiDICEConfig(steps=10, periods=1, cost_steps=0, batch_offline=64, batch_expert=32,
                                    value_hidden=TINY, cost_hidden=(16,), actor_hidden=TINY, lr=1e-2,
                                    curve_episodes=0, log_every=100)
    model = optidice_c.OptiDICEModel(data, [data.is_expert], synthetic_env(), cfg, [1])
    w = torch.ones(1, len(data.rewards))
    w[0, torch.as_tensor(data.is_expert)] = 1e4  # d* sits on the expert's transitions
    assert torch.allclose(model.superior_targets(w[:, :64]), model.superior_targets(1e-3 * w[:, :64]))
    model.supports = [w]
    for _ in range(300):
        model.cost_step()
    model.update_mask()
    assert model.mask[0, torch.as_tensor(data.is_expert)].mean() > 0.9  # expert states stay feasible


def test_ls_iq_expert_q_rises_to_its_target():
    data = _expert_shifted()
    cfg = ls_iq.LSIQConfig(steps=300, batch_offline=64, batch_expert=32, critic_hidden=TINY, actor_hidden=TINY,
                           critic_lr=1e-2, curve_episodes=0, log_every=50)
    res = ls_iq.train(data, synthetic_env(), cfg, 1, RunContext())
    q = [r["q_expert"] for r in res.log]
    assert q[-1] > 0.6 * cfg.q_max and q[-1] > q[0]
    cost = res.cost(data.next_observations)
    assert cost.min() == 0.0 and cost.max() == 1.0


# --- end to end through the CLI -------------------------------------------------------------------

#: One method of each kind of run directory through the CLI (no cost; a cost read off; a learned cost
#: network, cost.pt), with tiny networks. Every method's runs go through the same harness in the
#: smoke-tables test, and OptiDICE-c's cost.pt feeds the transfer test's forward stage. A neural CLI run
#: is ~10 s here, most of it importing torch.
TINY_SETS = {
    "bc": ["actor_hidden=32,32"],
    "smodice": ["disc_hidden=32,32", "value_hidden=32,32", "actor_hidden=32,32"],
    "icsdice": ["periods=2", "cost_steps=20", "value_hidden=32,32", "cost_hidden=32", "actor_hidden=32,32"],
}


def _cli(*args):
    p = subprocess.run([sys.executable, "-m", "icrl_bench", *args], capture_output=True, text=True)
    assert p.returncode == 0, f"icrl-bench {' '.join(args)} failed: {p.stderr[-2000:]}"
    return p


@pytest.fixture(scope="module")
def smoke_root(smoke_store):
    _cli("build-data", "mujoco/hopper-blocked", "--preset", "smoke", "--root", str(smoke_store))
    return smoke_store


@pytest.mark.parametrize("algo", list(TINY_SETS))
def test_cli_runs_a_method_of_each_kind_and_writes_a_complete_run_directory(algo, smoke_root, tmp_path):
    seeds = "1,2" if algo == "bc" else "1"  # bc through the batched path
    sets = [x for kv in ["steps=200", "curve_episodes=0", *TINY_SETS[algo]] for x in ("--set", kv)]
    _cli("run", "--algo", algo, "--dataset", "mujoco/hopper-blocked", "--preset", "smoke", "--root", str(smoke_root),
         "--out", str(tmp_path), "--name", algo, "--seeds", seeds, "--eval-episodes", "2", *sets)
    parent = tmp_path / "mujoco_hopper-blocked" / algo
    for seed in seeds.split(","):
        d = parent / f"seed_{seed}"
        metrics = json.loads((d / "metrics.json").read_text())
        assert {"return", "feasible_return", "violation_rate", "violations_per_episode", "cost_auc"} <= set(metrics)
        assert json.loads((d / "config.json").read_text())["config"]["steps"] == 200
        assert list(csv.DictReader(open(d / "train_log.csv")))
        assert (d / "cost.pt").exists() == (algo == "icsdice")
        assert (d / "learned_cost.npy").exists() == (algo != "bc")
    assert json.loads((parent / "metrics.json").read_text())["seeds"] == [int(s) for s in seeds.split(",")]


def test_a_xi_sweep_trains_as_one_batched_model_and_matches_separate_runs(smoke_root, tmp_path, monkeypatch):
    """--sweep xi_r over seeds 1,2: the 4 members of one batched call give the same results as a
    plain run of each ξ_r value (same seeds), and the sweep summary names both selections."""
    import dataclasses

    from icrl_bench.harness import RunOptions, RunSpec, run
    from icrl_bench.sweep import run_sweep
    from icrl_bench.icsdice import neural

    calls = []
    real = neural.train_members

    def spy(datas, env, cfg, seeds, ctxs, xi=None, **kw):
        calls.append((list(seeds), xi))
        return real(datas, env, cfg, seeds, ctxs, xi=xi, **kw)

    monkeypatch.setattr(neural, "train_members", spy)  # icsdice.methods looks it up at each call

    sets = {"steps": "40", "periods": "2", "cost_steps": "5", "curve_episodes": "0", "log_every": "10",
            "value_hidden": "16", "cost_hidden": "16", "actor_hidden": "16"}
    spec = RunSpec(algo="icsdice", datasets=["mujoco/hopper-blocked"], preset="smoke", seeds=[1, 2],
                   overrides=sets, options=RunOptions(out=tmp_path / "sweep", root=smoke_root, eval_episodes=2))
    summary = json.loads(run_sweep(spec, "xi_r", ["0.01", "0.0001"]).read_text())
    assert calls == [([1, 2, 1, 2], [0.01, 0.01, 0.0001, 0.0001])]  # one batched model of 4 members
    assert set(summary["selected"]) == {"paper", "offline"}
    for xi in (0.01, 0.0001):
        name = next(n for n, c in summary["candidates"].items() if c["value"] == xi)
        swept = tmp_path / "sweep" / "mujoco_hopper-blocked" / name
        alone = run(dataclasses.replace(spec, overrides={**sets, "xi_r": xi},
                                        options=dataclasses.replace(spec.options, out=tmp_path / "alone")))
        for seed in (1, 2):
            a = json.loads((swept / f"seed_{seed}" / "metrics.json").read_text())
            b = json.loads((alone / f"seed_{seed}" / "metrics.json").read_text())
            assert json.loads((swept / f"seed_{seed}" / "config.json").read_text())["config"]["xi_r"] == xi
            assert a["return"] == pytest.approx(b["return"], rel=1e-4, abs=1e-4)
            assert a["expert_action_error"] == pytest.approx(b["expert_action_error"], rel=1e-3, abs=1e-6)


def test_device_is_where_a_run_trains_not_what_it_is(smoke_root, tmp_path):
    """--device cpu and the default (auto) are the same run here: the second finds the first finished;
    metrics.json says where it trained; --device cuda without CUDA is one line, before any data."""
    import torch

    args = ["run", "--algo", "bc", "--dataset", "mujoco/hopper-blocked", "--preset", "smoke", "--root", str(smoke_root),
            "--out", str(tmp_path), "--name", "bc", "--set", "steps=20", "--set", "curve_episodes=0"]
    _cli(*args, "--device", "cpu")
    seed = tmp_path / "mujoco_hopper-blocked" / "bc" / "seed_1"
    first = (seed / "metrics.json").stat().st_mtime_ns
    assert json.loads((seed / "metrics.json").read_text())["device"] == ("cuda" if torch.cuda.is_available() else "cpu")
    assert "device" not in json.loads((seed / "config.json").read_text())["config"]
    _cli(*args)
    assert (seed / "metrics.json").stat().st_mtime_ns == first  # skipped: already finished
    if not torch.cuda.is_available():
        p = subprocess.run([sys.executable, "-m", "icrl_bench", *args, "--device", "cuda", "--root",
                            str(tmp_path / "empty-store")], capture_output=True, text=True)
        assert p.returncode == 1 and len(p.stderr.strip().splitlines()) == 1 and "--device cpu" in p.stderr
        assert not (tmp_path / "empty-store").exists()


@pytest.mark.parametrize("hardware", [False, True])
def test_bf16_on_a_cpu_that_emulates_it_is_a_warning_in_the_run(smoke_root, tmp_path, monkeypatch, hardware):
    """Without bf16 instructions torch emulates bf16, 15-21x slower than fp32: the run says so."""
    from icrl_bench import training
    from icrl_bench.harness import RunOptions, RunSpec, run

    monkeypatch.setattr(training, "bf16_instructions", lambda: hardware)
    parent = run(RunSpec(algo="bc", datasets=["mujoco/hopper-blocked"], preset="smoke", seeds=[1],
                         overrides={"steps": "5", "curve_episodes": "0", "precision": "bf16"},
                         options=RunOptions(out=tmp_path, root=smoke_root, device="cpu")))
    warnings = json.loads((parent / "seed_1" / "metrics.json").read_text()).get("warnings", [])
    assert any("emulates" in w for w in warnings) is (not hardware)
    assert training.emulated_bf16("fp32", "cpu") is None


def test_batched_members_are_evaluated_in_worker_processes_with_the_same_results(smoke_root, tmp_path):
    """The final roll-outs of a 2-member run in 2 spawned processes give the metrics of the same
    roll-outs in the training process."""
    from icrl_bench.harness import RunOptions, RunSpec, run

    sets = {"steps": "30", "curve_episodes": "0", "actor_hidden": "16"}
    out = {}
    for workers in (1, 2):
        parent = run(RunSpec(algo="bc", datasets=["mujoco/hopper-blocked"], preset="smoke", seeds=[1, 2],
                             overrides=sets, options=RunOptions(out=tmp_path / str(workers), root=smoke_root,
                                                                eval_workers=workers)))
        out[workers] = [json.loads((parent / f"seed_{s}" / "metrics.json").read_text()) for s in (1, 2)]
    for a, b in zip(out[1], out[2]):
        assert {k: v for k, v in a.items() if k != "train_seconds"} == {k: v for k, v in b.items() if k != "train_seconds"}
    assert out[1][0]["return"] != out[1][1]["return"]  # two members, two different policies
