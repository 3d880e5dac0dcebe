"""Times the ICSDICE authors' own JAX value+actor step (``reward_train_step`` of their
``icrl/benchmark/ICSDICE.py``), imported unmodified from a checkout of their repository, on
synthetic Ant-sized data; run by ``benchmarks/bench_vs_authors.py``, which alternates it with ours.

    JAX_PYTHON benchmarks/authors_step.py --authors CHECKOUT   (then one line "go" per timed round)

Their module reads its data and settings from globals that their ``__main__`` block sets; this
script sets the same globals (their command's batch: 256 with beta 0.5, i.e. 384 unlabelled + 128
expert rows; value and cost nets 512-512, actor 256-256, as their classes define them) and runs
their step inside ``jax.lax.scan`` as their training loop does (1000 steps a scan). Nothing of
their code is copied here. Needs jax, flax and optax (not dependencies of this project).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
import types
from pathlib import Path


def load_authors(checkout: Path):
    """Their ICSDICE module, without their package's __init__ (it registers gym environments) and
    with the one import it needs from their environment code stubbed (no environment is used)."""
    for name in ("icrl", "icrl.env", "icrl.benchmark"):
        sys.modules.setdefault(name, types.ModuleType(name))
    stub = types.ModuleType("icrl.env.cost_env")
    stub.make_cost_env_no_xla = None
    sys.modules["icrl.env.cost_env"] = stub
    path = checkout / "icrl" / "benchmark" / "ICSDICE.py"
    spec = importlib.util.spec_from_file_location("icrl.benchmark.ICSDICE", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def setup(A, n: int, n_expert: int, obs_dim: int, act_dim: int, seed: int = 0):
    """The globals their __main__ sets, on synthetic data; returns their initial AgentState."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from flax.training.train_state import TrainState

    A.args = argparse.Namespace(batch_size=256, beta=0.5, debug=True, gamma=0.99, alpha=1e-4, cost_limit=0.9,
                                policy_lr=3e-4, q_lr=3e-4, cost_l2=5e-4)
    A.gamma, A.alpha, A.cost_limit = 0.99, 1e-4, 0.9
    rng = np.random.default_rng(seed)

    def block(rows):
        return (jnp.asarray(rng.standard_normal((rows, obs_dim)), jnp.float32),
                jnp.asarray(rng.standard_normal((rows, obs_dim)), jnp.float32),
                jnp.asarray(np.tanh(rng.standard_normal((rows, act_dim))), jnp.float32),
                jnp.asarray(rng.standard_normal(rows), jnp.float32),
                jnp.asarray(np.zeros(rows), jnp.float32),
                jnp.asarray(np.arange(rows) % 1000, jnp.float32))

    (A.policy_obs, A.policy_next_obs, A.policy_actions, A.policy_rewards, A.policy_dones, A.policy_timestep) = block(n)
    (A.expert_obs, A.expert_next_obs, A.expert_actions, A.expert_rewards, A.expert_dones, A.expert_timestep) = \
        block(n_expert)
    A.single_mask = np.ones(obs_dim)
    A.init_eff = 1000.0
    A.actor = A.Actor(action_dim=act_dim)
    A.vf = A.ValueCritic()
    A.vf.apply = jax.jit(A.vf.apply)
    key = jax.random.PRNGKey(seed)
    key, k1, k2, k3 = jax.random.split(key, 4)
    obs = A.policy_obs[:1]
    act = A.policy_actions[:1]
    actor_state = TrainState.create(apply_fn=A.actor.apply, params=A.actor.init(k1, obs), tx=optax.adam(3e-4))
    vf_state = TrainState.create(apply_fn=A.vf.apply, params=A.vf.init(k2, obs), tx=optax.adamw(3e-4))
    reward_vf_state = TrainState.create(apply_fn=A.vf.apply, params=A.vf.init(k3, obs), tx=optax.adamw(3e-4))
    qf = A.VectorCritic(n_critics=1)
    qf_state = A.RLTrainState.create(apply_fn=qf.apply, params=qf.init({"params": k1}, obs, act),
                                     target_params=qf.init({"params": k1}, obs, act), tx=optax.adam(3e-4))
    return A.AgentState(actor_state, vf_state, qf_state, qf_state, reward_vf_state, key)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--authors", type=Path, required=True, help="a checkout of the authors' repository")
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--n-expert", type=int, default=50_000)
    ap.add_argument("--scan", type=int, default=1000, help="steps per lax.scan (their loop: 1000)")
    args = ap.parse_args()
    import jax

    A = load_authors(args.authors)
    state = setup(A, args.n, args.n_expert, 27, 8)
    step = jax.jit(A.reward_train_step)

    def body(carry, _):
        carry, log = step(carry)
        return carry, log

    scan = jax.jit(lambda s: jax.lax.scan(body, s, (), length=args.scan))
    state, _ = scan(state)  # compile and warm up
    jax.block_until_ready(state)
    print(json.dumps({"ready": True, "jax": jax.__version__}), flush=True)
    for line in sys.stdin:
        if line.strip() != "go":
            break
        t0 = time.perf_counter()
        state, _ = scan(state)
        jax.block_until_ready(state)
        print(json.dumps({"steps_per_s": args.scan / (time.perf_counter() - t0)}), flush=True)


if __name__ == "__main__":
    main()
