"""Run directories with known numbers, written by the harness's own writer, for the report's tests."""

from icrl_bench.rundir import LEARNED_COST, TRUE_COST, RunDir, code_commit
from icrl_bench.runs import write_aggregate


def make_run(out, task, algo, values, ef=1.0, name=None, cost=None, curve=None, datasets=(), arrays=None, log=None,
             data=None):
    """A parent run directory written by the harness's own writer (SeedDir.write, write_aggregate);
    ``values``: metric -> per-seed values; ``data``: what the harness records of the datasets."""
    seeds = list(range(1, len(next(iter(values.values()))) + 1))
    parent = RunDir.at(out, task, name or algo + (f"_ef{ef:g}" if ef < 1 else ""))
    per_seed = []
    for i, s in enumerate(seeds):
        m = {k: v[i] for k, v in values.items()} | {"seed": s, "algo": algo, "task": task,
                                                    "cost_auc_states": "offline next-states"}
        record = {"algo": algo, "task": task, "seed": s, "expert_fraction": ef, "preset": "quick",
                  "datasets": [{"id": x, "sha256": "f" * 64} for x in datasets]}
        saved = dict(arrays or {})
        if cost is not None:
            saved |= {LEARNED_COST: cost[0], TRUE_COST: cost[1]}
        rows = log or [{"step": step, "eval_return": r, "eval_violation_rate": c} for step, r, c in curve or []]
        d = parent.seed(s)
        d.path.mkdir(parents=True)
        d.write(record, {"data": data}, rows, saved, m, commit=code_commit())
        per_seed.append(m)
    write_aggregate(parent, per_seed, algo, ef)
    return parent.path
