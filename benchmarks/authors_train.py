"""Trains the ICSDICE authors' own JAX code (their ``icrl/benchmark/ICSDICE.py``, imported unmodified
from a checkout of their repository) on given arrays; run by ``benchmarks/authors_known_answer.py``.

    JAX_PYTHON benchmarks/authors_train.py --authors CHECKOUT --data IN.npz --out OUT.npz --seed 1 ...

Only the data layer is replaced: their ``__main__`` block loads files, builds an environment and sets
module globals; this script sets the same globals from ``IN.npz`` (observations already standardised,
the non-expert rows as their "policy" data, the labelled expert rows as their "expert" data) and then
drives their two jitted steps in the order their ``__main__`` does:

* ``steps // scan`` scans of ``scan`` steps (their loop: 1000); before every ``period``-th scan but the
  first, the superior support TD + 2α over all "policy" rows joins their weight buffer, ``scan`` steps of
  their ``train_step`` (the cost) run, and their value net and actor are re-initialised from a split
  of the agent's key; then ``scan`` steps of their ``reward_train_step`` (value and actor);
* so K periods get K − 1 cost updates, as in their code. After the last period the support is
  computed once more, for the table only (their cost never sees it).

Writes ``OUT.npz``: ``cost`` (their raw cost net on every next-state, times their ``single_mask``),
``support_unlabelled`` (per period) and ``seconds``; prints one JSON line. Nothing of their code is
copied here. Needs jax, flax and optax (not dependencies of this project).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from authors_step import load_authors


def set_globals(A, data: dict[str, np.ndarray], args: argparse.Namespace) -> None:
    """The module globals their ``__main__`` sets, from our arrays and settings."""
    import jax
    import jax.numpy as jnp

    A.args = argparse.Namespace(batch_size=args.batch_size, beta=args.beta, debug=True, gamma=args.gamma,
                                alpha=args.alpha, cost_limit=args.cost_limit, policy_lr=args.lr, q_lr=args.lr,
                                cost_l2=args.cost_l2)
    A.gamma, A.alpha, A.cost_limit = args.gamma, args.alpha, args.cost_limit
    expert = data["is_expert"].astype(bool)
    dones = (data["terminals"] & ~data["timeouts"]).astype(np.float32)
    for prefix, rows in (("policy", ~expert), ("expert", expert)):
        for name, col in (("obs", data["observations"]), ("next_obs", data["next_observations"]),
                          ("actions", data["actions"]), ("rewards", data["rewards"]), ("dones", dones),
                          ("timestep", data["timesteps"])):
            setattr(A, f"{prefix}_{name}", jnp.asarray(col[rows], jnp.float32))
    A.single_mask = np.ones(data["observations"].shape[1])
    first = data["timesteps"] == 0  # their importance weight of the initial-state term
    A.init_eff = 1.0 / (first[~expert].mean() * (1 - args.beta / 2) + first[expert].mean() * args.beta / 2)
    A.actor = A.Actor(action_dim=data["actions"].shape[1])
    A.vf = A.ValueCritic()
    A.vf.apply = jax.jit(A.vf.apply)


def initial_state(A, seed: int):
    """Their AgentState as their ``__main__`` builds it (the same key splits and optimisers)."""
    import jax
    import optax
    from flax.training.train_state import TrainState

    key = jax.random.PRNGKey(seed)
    key, actor_key, qf_key, _ = jax.random.split(key, 4)
    obs, act = A.policy_obs[:1], A.policy_actions[:1]
    adam, adamw = optax.adam(A.args.policy_lr), optax.adamw(A.args.q_lr)
    actor = TrainState.create(apply_fn=A.actor.apply, params=A.actor.init(actor_key, obs), tx=adam)
    cost = TrainState.create(apply_fn=A.vf.apply, params=A.vf.init(actor_key, obs), tx=adamw)
    value = TrainState.create(apply_fn=A.vf.apply, params=A.vf.init(actor_key, obs), tx=adamw)
    qf = A.VectorCritic(n_critics=1)
    q = A.RLTrainState.create(apply_fn=qf.apply, params=qf.init({"params": qf_key}, obs, act),
                              target_params=qf.init({"params": qf_key}, obs, act), tx=optax.adam(A.args.q_lr))
    return A.AgentState(actor, cost, q, q, value, key), (adam, adamw)


def support(A, value_params):
    """TD + 2α on every "policy" row under their value net: > 0 is their superior support."""
    v = lambda x: A.vf.apply(value_params, x).reshape(-1)  # noqa: E731
    return A.gamma * v(A.policy_next_obs) + A.policy_rewards - v(A.policy_obs) + 2 * A.alpha


def train(A, seed: int, steps: int, periods: int, scan: int) -> tuple[np.ndarray, list[float]]:
    """Their training loop's order on the globals set; returns ĉ on every next-state and the supports."""
    import flax
    import jax
    import jax.numpy as jnp
    from flax.training.train_state import TrainState

    @flax.struct.dataclass
    class Buffer:  # what their train_step reads: .weights (periods, rows) and .count
        weights: jnp.ndarray
        count: int

    if steps % scan or (steps // periods) % scan:
        raise SystemExit(f"steps {steps} and steps per period {steps // periods} must be multiples of {scan}")
    state, (adam, adamw) = initial_state(A, seed)
    buffer = Buffer(jnp.zeros((periods, len(A.policy_obs))), 0)
    value_step, cost_step = jax.jit(A.reward_train_step), jax.jit(A.train_step)
    value_scan = jax.jit(lambda s: jax.lax.scan(lambda c, _: (value_step(c)[0], None), s, (), length=scan)[0])
    cost_scan = jax.jit(lambda s, b: jax.lax.scan(lambda c, _: (cost_step(c, b)[0], None), s, (), length=scan)[0])
    per, shares = steps // periods // scan, []
    for g in range(steps // scan):
        if g and g % per == 0:
            tdv = support(A, state.reward_vf_state.params)
            shares.append(float((tdv > 0).mean()))
            buffer = Buffer(buffer.weights.at[buffer.count].set(tdv), buffer.count + 1)
            state = cost_scan(state, buffer)
            actor_key, _ = jax.random.split(state.key)
            state = state._replace(
                reward_vf_state=TrainState.create(apply_fn=A.vf.apply, params=A.vf.init(actor_key, A.policy_obs[:1]),
                                                  tx=adamw),
                actor_state=TrainState.create(apply_fn=A.actor.apply, params=A.actor.init(actor_key, A.policy_obs[:1]),
                                              tx=adam))
        state = value_scan(state)
    shares.append(float((support(A, state.reward_vf_state.params) > 0).mean()))  # the last period: unused
    return state, shares


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--authors", type=Path, required=True, help="a checkout of the authors' repository")
    ap.add_argument("--data", type=Path, required=True, help="arrays written by authors_known_answer.py")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=20_000, help="value/actor steps in all (their --total-timesteps)")
    ap.add_argument("--periods", type=int, default=2, help="steps / periods is their --update-period")
    ap.add_argument("--scan", type=int, default=1000, help="steps a scan, and cost steps an update (their loop: 1000)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--beta", type=float, default=0.5)
    ap.add_argument("--alpha", type=float, default=1e-4, help="ξ_r")
    ap.add_argument("--cost-l2", type=float, default=5e-4)
    ap.add_argument("--cost-limit", type=float, default=0.9)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--lr", type=float, default=3e-4)
    args = ap.parse_args()
    import jax

    A = load_authors(args.authors)
    data = dict(np.load(args.data))
    set_globals(A, data, args)
    t0 = time.perf_counter()
    state, shares = train(A, args.seed, args.steps, args.periods, args.scan)
    cost = np.asarray(A.vf.apply(state.vf_state.params, data["next_observations"] * A.single_mask)).reshape(-1)
    seconds = time.perf_counter() - t0
    np.savez(args.out, cost=cost.astype(np.float32), support_unlabelled=np.asarray(shares), seconds=seconds)
    print(json.dumps({"seed": args.seed, "seconds": seconds, "support_unlabelled": shares, "jax": jax.__version__}),
          flush=True)


if __name__ == "__main__":
    main()
