"""Why do the offline driving policies crash? Roll-outs on the held-out egos, with the reason each ends.

    python benchmarks/driving_rollouts.py --task velocity --replay            # the data's own actions
    python benchmarks/driving_rollouts.py --task velocity --algo bc --steps 5000

Per episode: termination (goal / collision / off_road / time_out), steps, the ego's speed and
lateral offset over time against its recording, and the policy's actions against the data's at the
same states (the expert rows of the training recordings). One torch thread (a shared 2-core machine).
"""

from __future__ import annotations

import argparse
import collections

import numpy as np


def load(task: str, preset: str):
    from icrl_bench.prepare import env_spec_of, hold_out, method_view, split_expert
    from icrl_bench.registry.api import load_dataset

    ds = load_dataset(f"driving/{task}/standin-{preset}-v2")
    env = env_spec_of(ds, f"driving/{task}")
    arrays, expert = split_expert([ds], 1.0, 1)
    train, held, expert = hold_out(arrays, expert)
    view = env.cost_view
    data, norm = method_view(train, expert, env.kind, view(train) if view is not None else None)
    return ds, env, train, held, data, norm


def recorded_episode(held: dict, ego: tuple[int, int, int]) -> dict:
    rec, _, vid = ego
    m = (held["recording"] == rec) & (held["vehicle"] == vid)
    order = np.argsort(held["timesteps"][m])
    return {k: v[m][order] for k, v in held.items()}


def collided_with(env) -> str:
    """Who hit whom: 'from behind' when the overlapping vehicle's centre is behind the ego's (a
    non-reactive follower ran into an ego slower than its recording), 'into the lead' when ahead in
    the ego's lane, 'side' when the ego's lateral drift put it beside another vehicle."""
    e = env._ego
    rows = env.scene[env.index.get((e["rec"], e["dir"], e["frame"]), slice(0, 0))]
    rows = rows[rows["id"] != e["id"]]
    hit = rows[(np.abs(rows["s"] - e["s"]) < (rows["length"] + e["length"]) / 2)
               & (np.abs(rows["lat"] - e["lat"]) < (rows["width"] + e["width"]) / 2)]
    if not len(hit):
        return "?"
    r = hit[0]
    if abs(r["lat"] - e["lat"]) > (r["width"] + e["width"]) / 4:
        return "side"
    return "from behind" if r["s"] < e["s"] else "into the lead"


def roll(env_make, policy, egos, episodes: int, norm, replay: dict | None = None, verbose: bool = True) -> list[dict]:
    out = []
    env = env_make()
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        ego = egos[ep % len(egos)]
        rec = replay[ep] if replay is not None else None
        obs_hist, act_hist, info = [obs], [], {}
        ret, t, done = 0.0, 0, False
        while not done:
            if rec is not None:
                a = rec["actions"][t] if t < len(rec["actions"]) else np.zeros(2, np.float32)
            else:
                a = policy(norm(obs[None]))[0]
            obs, r, term, trunc, info = env.step(a)
            ret += r
            t += 1
            obs_hist.append(obs)
            act_hist.append(np.asarray(a))
            done = term or trunc
        o, a = np.array(obs_hist), np.array(act_hist)
        reason = info["termination"]
        if reason == "collision":
            reason += f" ({collided_with(env.unwrapped)})"
        row = {"ego": ego, "reason": reason, "steps": t, "return": ret,
               "v0": o[0, 4], "v_end": o[-1, 4], "vlat_max": np.abs(o[:, 5]).max(),
               "lat_edge_min": min(o[:, 23].min(), o[:, 24].min()),
               "a_long_mean": a[:, 0].mean(), "a_lat_mean": a[:, 1].mean(), "a_lat_absmax": np.abs(a[:, 1]).max(),
               "violations": 0}
        out.append(row)
        if verbose:
            print(f"ego {ego}: {row['reason']:9s} {t:4d} steps  ret {ret:6.1f}  v {o[0, 4]:5.2f}->{o[-1, 4]:5.2f}  "
                  f"|v_lat|max {row['vlat_max']:.2f}  min edge dist {row['lat_edge_min']:.2f}  "
                  f"a_long mean {row['a_long_mean']:+.4f}  a_lat mean {row['a_lat_mean']:+.4f} max {row['a_lat_absmax']:.3f}")
            if rec is None:
                k = np.linspace(0, t, 6).astype(int)
                print("      speed", np.round(o[k, 4], 2), " right-edge dist", np.round(o[k, 24], 2),
                      " v_lat", np.round(o[k, 5], 3))
    env.close()
    return out


def leverage(policy, obs: np.ndarray, act: np.ndarray, log_std_min: float) -> None:
    """How the Gaussian NLL weighs the rows: per action dimension, the learned log-std, the share of the
    mean's gradient |(u - mu) / sigma^2| that the rows with |a| > 0.1 carry (the lane-change spikes),
    and the rms of the predicted action on the rows whose recorded action is exactly 0."""
    import torch

    from icrl_bench.nets import LOG_STD_MAX

    out = policy.net(torch.as_tensor(obs, dtype=torch.float32))
    mean, log_std = out.chunk(2, dim=-1)
    log_std = log_std.clamp(log_std_min, LOG_STD_MAX).numpy()
    u = np.arctanh(np.clip(act / policy.act_scale, -1 + 1e-6, 1 - 1e-6))
    g = np.abs((u - mean.numpy()) / np.exp(log_std) ** 2)
    pred = np.tanh(mean.numpy()) * policy.act_scale
    for d, name in enumerate(("longitudinal", "lateral")):
        big, zero = np.abs(act[:, d]) > 0.1, act[:, d] == 0
        print(f"  {name}: log-std median {np.median(log_std[:, d]):.2f}; rows |a|>0.1: {big.mean():.2%} of the rows, "
              f"{g[big, d].sum() / g[:, d].sum():.1%} of the NLL's mean gradient; rms of the predicted action where "
              f"a = 0: {np.sqrt(np.mean(pred[zero, d] ** 2)):.4f}")


def lateral_response(policy, norm, raw: np.ndarray) -> None:
    """The policy's mean change of lateral action when v_lat (obs[5]) of expert states is shifted: a
    negative slope damps lateral drift, zero or positive lets the point mass integrate it off the road."""
    base = policy(norm(raw))[:, 1]
    out = []
    for dv in (-0.5, -0.2, 0.2, 0.5):
        x = raw.copy()
        x[:, 5] += dv
        out.append(f"v_lat {dv:+.1f} m/s -> {np.mean(policy(norm(x))[:, 1] - base):+.3f}")
    print("  lateral response:", "; ".join(out))


def summary(rows: list[dict]) -> str:
    c = collections.Counter(r["reason"] for r in rows)
    return (f"{len(rows)} episodes: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
            + f"; mean return {np.mean([r['return'] for r in rows]):.1f}, mean steps {np.mean([r['steps'] for r in rows]):.0f}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="velocity")
    p.add_argument("--preset", default="quick")
    p.add_argument("--algo", default="bc")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--replay", action="store_true", help="replay the held-out vehicles' recorded actions")
    p.add_argument("--set", nargs="*", default=[], help="config overrides key=value")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    ds, env, train, held, data, norm = load(args.task, args.preset)
    egos = [tuple(e) for e in ds.manifest["env_spec"]["kwargs"]["egos"]]
    n = min(args.episodes, len(egos))
    act = train["actions"]
    print(f"data actions (acc / A_MAX): mean {act.mean(0)}, std {act.std(0)}, share exactly 0: "
          f"{(act == 0).mean(0)}")
    if args.replay:
        rows = roll(env.make, None, egos, n, norm, replay=[recorded_episode(held, e) for e in egos[:n]],
                    verbose=not args.quiet)
        print("REPLAY", summary(rows))
        return
    from icrl_bench.algorithms import RunContext, get_method

    method = get_method(args.algo)
    sets = {"steps": str(args.steps), "curve_episodes": "0", "log_every": str(max(args.steps // 10, 1))}
    sets = {k: v for k, v in sets.items() if k in method.settable("continuous")}
    sets |= dict(kv.split("=", 1) for kv in args.set)
    cfg = method.config("continuous", f"driving/{args.task}", sets)
    print(cfg)
    ctx = RunContext()
    result = method.train(data, env, cfg, args.seed, ctx)
    for r in ctx.rows[-3:]:
        print({k: (round(float(v), 4) if np.ndim(v) == 0 and not isinstance(v, str) else v) for k, v in r.items()})
    pol = result.policy
    exp = np.asarray(data.is_expert, bool)
    pred = np.asarray(pol(np.asarray(data.observations)[exp]))
    a = np.asarray(data.actions)[exp]
    print(f"policy on expert states: pred mean {pred.mean(0)}, std {pred.std(0)}; data mean {a.mean(0)}, std {a.std(0)}; "
          f"mse {((pred - a) ** 2).mean(0)}; mse of predicting 0: {(a ** 2).mean(0)}")
    if hasattr(pol, "net"):
        from icrl_bench import nets

        leverage(pol, np.asarray(data.observations)[exp], a, getattr(cfg, "log_std_min", nets.LOG_STD_MIN))
    lateral_response(pol, norm, train["observations"][exp][::20].copy())
    rows = roll(env.make, pol, egos, n, norm, verbose=not args.quiet)
    print(args.algo.upper(), summary(rows))


if __name__ == "__main__":
    main()
