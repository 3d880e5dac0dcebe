"""Run records: how a run is named, aggregated, read and selected.

The files of a run directory, their writer and readers are :mod:`icrl_bench.rundir`'s. A seed is
*finished* when its ``metrics.json`` exists (written last) and its ``config.json`` holds the same
record: method, task, seed, full config, datasets with their digests, input files with theirs,
expert fraction, evaluation episodes, map and preset. ``run`` and ``run-suite`` both use
:meth:`icrl_bench.rundir.SeedDir.finished`, so a changed default or a re-trained input re-runs
exactly the seeds it affects.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from icrl_bench.envs.mujoco_tasks import TRANSFER_SOURCE, TRANSFER_TARGET
from icrl_bench.errors import IcrlBenchError
from icrl_bench.rundir import CONFIG, EVAL_TRUE_COST, RunDir, SeedDir, find_aggregates, read_json

SAFE_VIOLATION = 0.05  # a policy is safe below this violation rate (paper A.5), read per trajectory or per step
SELECT_RULES = ("paper", "offline")

#: The transfer experiment (paper §6.3, Figure 4): costs learned on the source task, reused by the
#: forward stage on the target task's data; one forward run per cost, named ``forward_<cost>``.
TRANSFER_SOURCE_TASK = f"mujoco/{TRANSFER_SOURCE}"
TRANSFER_TASK = f"mujoco/{TRANSFER_TARGET}"
TRANSFER_COSTS = ("icsdice", "optidice-c", "zero")  # the three curves of Figure 4
FORWARD_METHOD = "icsdice-forward"


def forward_run_name(cost: str) -> str:
    """The run name of the transfer forward stage under ``cost`` (a method name, or ``zero``)."""
    return f"forward_{cost}"


# --- naming and recording -------------------------------------------------------------------------

def spell(value: Any) -> str:
    """How a typed config value is written in a run's name: ``true``/``false``, integers as digits, floats
    of magnitude below 0.1 in their shortest scientific form (``1e-3``, ``2.5e-4``) and others positionally
    without a trailing ``.0`` (``0.5``, ``2``), sequences joined by commas (``256,256``), ``none``, strings as
    they are. One value has one spelling, so ``xi_r=1e-3`` and ``xi_r=0.001`` name the same run."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value == 0 or not math.isfinite(value):
            return "0" if value == 0 else repr(value)
        if abs(value) >= 0.1:
            text = repr(value)
            return text[:-2] if text.endswith(".0") else text
        sign, digits, exponent = Decimal(repr(value)).as_tuple()
        mantissa = str(digits[0]) + ("." + "".join(map(str, digits[1:])) if len(digits) > 1 else "")
        return ("-" if sign else "") + f"{mantissa}e{exponent + len(digits) - 1}"
    if isinstance(value, (tuple, list)):
        return ",".join(spell(v) for v in value)
    return "none" if value is None else str(value)


def run_name(algo: str, expert_fraction: float = 1.0, overrides: dict[str, Any] | None = None,
             name: str | None = None) -> str:
    """The parent folder name of a run: ``name`` when given (one folder name), else formed from the typed
    config: the method, ``_ef<fraction>`` below 1, then the ``--set`` fields as ``_key=value`` in key order,
    each value as :func:`spell` writes it; where those fields would be 60 characters or more as JSON
    (``{"key": "value", ...}``), the first 8 hex digits of that JSON's SHA-256 instead. "/" becomes "-"."""
    if name is not None:
        if not name or "/" in name or "\\" in name or name in (".", "..") or len(name) > 200:
            raise IcrlBenchError(f"--name {name!r}: a run name is one folder name (no '/', not '.' or '..', "
                                 f"at most 200 characters)")
        return name
    out = algo + (f"_ef{expert_fraction:g}" if expert_fraction < 1 else "")
    if overrides:
        spelled = {k: spell(v) for k, v in overrides.items()}
        blob = json.dumps(spelled, sort_keys=True)
        out += "_" + "_".join(f"{k}={v}" for k, v in sorted(spelled.items())) if len(blob) < 60 else \
            "_" + hashlib.sha256(blob.encode()).hexdigest()[:8]
    return out.replace("/", "-")


def sweep_choice(summary: Path) -> tuple[Path, Any]:
    """The run a sweep's rule chose (its parent directory) and the swept value it ran with."""
    data = read_json(summary)
    return Path(summary).parent / data["chosen"], data["candidates"][data["chosen"]]["value"]


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def write_aggregate(parent: RunDir, per_seed: list[dict[str, Any]], algo: str, expert_fraction: float) -> dict[str, Any]:
    """Mean, std and per-seed values of every numeric metric, in the parent's metrics.json.

    A metric some seeds leave undefined (None: e.g. the roll-out shares of a seed that never violated)
    is taken over the seeds that define it, which its ``seeds`` entry lists."""
    agg: dict[str, Any] = {"algo": algo, "task": per_seed[0]["task"], "seeds": [m["seed"] for m in per_seed],
                           "expert_fraction": expert_fraction, "metrics": {}}
    for key in per_seed[0]:
        vals = [m.get(key) for m in per_seed]
        if key == "seed":
            continue
        if all(_number(v) or v is None for v in vals) and any(_number(v) for v in vals):
            agg["metrics"][key] = _over_seeds([m["seed"] for m in per_seed], vals)
        elif key == "cost_auc" and all(v is None for v in vals):
            agg["metrics"][key] = None
    parent.write_metrics(agg)
    return agg


def _over_seeds(seeds: list[int], vals: list[float | None]) -> dict[str, Any]:
    """One metric's aggregate entry: mean, std and values over the seeds that define it (listed in
    ``seeds`` when some do not)."""
    kept, defined = zip(*[(s, v) for s, v in zip(seeds, vals) if v is not None])
    out = {"mean": float(np.mean(defined)), "std": float(np.std(defined)), "values": list(defined)}
    if len(defined) < len(vals):
        out["seeds"] = list(kept)
    return out


def derived_step_rate(seed: SeedDir) -> float | None:
    """The per-step violation rate of a seed that ran before metrics.json had ``violation_step_rate``,
    where it can be had exactly; else None (the report shows '—').

    Exact in two cases: no violating step (``violations_per_episode`` 0: the rate is 0), and a seed
    that saved the true cost of every evaluation step (``eval_true_cost.npy``, continuous tasks with a
    learned cost; used when its length is ``eval_episodes × episode_length``). The ratio
    ``violations_per_episode / episode_length`` is exact only when every episode had the same length,
    which metrics.json does not record (a MuJoCo episode ends early when the body falls), so it is
    not used."""
    try:
        m = seed.metrics()
    except IcrlBenchError:
        return None
    if _number(m.get("violation_step_rate")):
        return float(m["violation_step_rate"])
    if m.get("violations_per_episode") == 0:
        return 0.0
    c, episodes, length = seed.array(EVAL_TRUE_COST), m.get("eval_episodes"), m.get("episode_length")
    if c is not None and _number(episodes) and _number(length):
        if c.size and c.size == round(episodes * length):
            return float(np.mean(c > 0))
    return None


# --- reading ------------------------------------------------------------------------------------

@dataclass
class RunRecord:
    """One parent run directory: the aggregate metrics.json and the first seed's config.json."""

    path: Path
    algo: str
    task: str
    expert_fraction: float
    seeds: list[int]
    metrics: dict[str, Any]
    config: dict[str, Any] = field(default_factory=dict)
    candidates: int = 1  # how many runs the paper's protocol chose this one from
    label: str = ""  # its path below the folder of runs it was read from (what reports show)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def seed_dirs(self) -> list[SeedDir]:
        """The folders of the aggregated seeds that are there."""
        return [d for d in (RunDir(self.path).seed(s) for s in self.seeds) if d.path.is_dir()]

    def mean(self, key: str) -> float | None:
        m = self.metrics.get(key)
        return m["mean"] if isinstance(m, dict) else None

    def std(self, key: str) -> float | None:
        m = self.metrics.get(key)
        return m["std"] if isinstance(m, dict) else None

    def values(self, key: str) -> list[float]:
        m = self.metrics.get(key)
        return list(m["values"]) if isinstance(m, dict) else []

    @property
    def code(self) -> str:
        """What code made the run: the package version and git commit its first seed recorded
        (``<sha>-dirty`` for an uncommitted tree; ``unknown`` where it ran outside a checkout)."""
        return f"{self.config.get('package_version', '?')} (git {self.config.get('git_commit') or 'unknown'})"

    @property
    def dirty(self) -> bool:
        """Made from a tree with uncommitted changes (what it ran is in no commit)."""
        return str(self.config.get("git_commit") or "").endswith("-dirty")

    @property
    def budget(self) -> str:
        """What the run trained on and for: the data preset, gradient steps and periods (from its record),
        and the schedule's choices where they are not the authors' (warm V and π, the policy after the cost)."""
        cfg = self.config.get("config", {})
        parts = [f"{self.config['preset']} data" if self.config.get("preset") else None,
                 f"{cfg['steps']:,} steps" if isinstance(cfg.get("steps"), int) else None,
                 f"{cfg['periods']} periods" if isinstance(cfg.get("periods"), int) else None,
                 "V and π warm" if cfg.get("warm_start") is True else None,
                 "π after the cost" if cfg.get("extract") == "after_cost" else None]
        return ", ".join(p for p in parts if p) or "—"

    @property
    def primary_auc_key(self) -> str:
        """The cost AUC a table ranks by: over the non-expert offline states where the run has it."""
        return "cost_auc_non_expert" if self.mean("cost_auc_non_expert") is not None else "cost_auc"

    @property
    def safe(self) -> bool:
        """Safe per trajectory: under 5 % of the evaluation episodes violate (our stricter reading)."""
        v = self.mean("violation_rate")
        return v is not None and v < SAFE_VIOLATION

    @property
    def safe_per_step(self) -> bool:
        """Safe per step: under 5 % of the evaluation steps violate (``violation_step_rate``, the paper's
        Table 1 "cost"); False where the run has no per-step rate (:func:`derived_step_rate`)."""
        v = self.mean("violation_step_rate")
        return v is not None and v < SAFE_VIOLATION

    @property
    def is_transfer_forward(self) -> bool:
        """A forward run of the transfer experiment: one method under a borrowed cost, not a method on a task."""
        return self.task == TRANSFER_TASK and self.algo == FORWARD_METHOD


def load_runs(runs_dir: Path) -> list[RunRecord]:
    """Every parent run directory under ``runs_dir`` (found by its aggregate metrics.json)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise IcrlBenchError(f"{runs_dir}: no such directory of runs")
    out = []
    for path in find_aggregates(runs_dir):
        data = read_json(path)
        if not {"algo", "task", "seeds", "metrics"} <= set(data):
            continue  # a per-seed metrics.json, or something else
        check_run_fields(data, path)
        run = RunDir(path.parent)
        config = next((d.config() for d in (run.seed(s) for s in data["seeds"]) if d.config_file.is_file()), {})
        metrics = data["metrics"]
        if "violation_step_rate" not in metrics:  # a run from before the per-step rate
            rates = [derived_step_rate(run.seed(s)) for s in data["seeds"]]
            if any(r is not None for r in rates):
                metrics = metrics | {"violation_step_rate": _over_seeds(list(data["seeds"]), rates)}
        out.append(RunRecord(path.parent, data["algo"], data["task"], float(data.get("expert_fraction", 1.0)),
                             list(data["seeds"]), metrics, config, label=path.parent.relative_to(runs_dir).as_posix()))
    if not out:
        raise IcrlBenchError(f"{runs_dir}: no run directories found (looked for <task>/<run>/metrics.json "
                             "with 'algo', 'task', 'seeds' and 'metrics')")
    return out


def provenance_problem(runs: list[RunRecord]) -> str | None:
    """Why these runs do not come from one committed version of the code (mixed commits or versions,
    an uncommitted tree), or None when they do."""
    codes = sorted({r.code for r in runs})
    dirty = [r for r in runs if r.dirty]
    if len(codes) <= 1 and not dirty:
        return None
    parts = [f"{len(codes)} versions of the code ({', '.join(codes[:3])}{', ...' if len(codes) > 3 else ''})"] \
        if len(codes) > 1 else []
    if dirty:
        parts.append(f"{len(dirty)} of {len(runs)} runs made from an uncommitted tree (e.g. {dirty[0].path})")
    return " and ".join(parts)


def check_run_fields(data: dict[str, Any], path: Path) -> None:
    """The fields of a run's aggregate metrics.json that the report and the leaderboard read have their types."""
    def bad(field: str, want: str) -> IcrlBenchError:
        return IcrlBenchError(f"{path}: field '{field}' must be {want}; the run's files are damaged (run it again "
                              f"with --force)")

    for key in ("algo", "task"):
        if not isinstance(data[key], str):
            raise bad(key, "a string")
    if not (isinstance(data["seeds"], list) and data["seeds"] and
            all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in data["seeds"])):
        raise bad("seeds", "a non-empty list of seeds (integers ≥ 0)")
    ef = data.get("expert_fraction", 1.0)
    if not isinstance(ef, (int, float)) or isinstance(ef, bool) or not 0 < ef <= 1:
        raise bad("expert_fraction", "a number in (0, 1]")
    if not isinstance(data["metrics"], dict):
        raise bad("metrics", "an object of metric name -> {mean, std, values}")
    for name, m in data["metrics"].items():
        if m is not None and not (isinstance(m, dict) and all(isinstance(m.get(k), (int, float, str, type(None)))
                                                              for k in ("mean", "std"))):
            raise bad(f"metrics.{name}", "null or an object with numbers 'mean' and 'std'")


# --- selection ------------------------------------------------------------------------------------

def select(candidates: dict[str, dict[str, Any]], rule: str) -> str:
    """Pick one run of a sweep from its aggregate metrics.

    ``paper`` (appendix A.5, uses the environment): among runs with violation rate < 0.05 the one with
    the highest mean return; if none is safe, the lowest violation rate. ``offline`` (no roll-outs):
    the lowest expert-action error on the labelled expert data.
    """
    def mean(name: str, key: str) -> float:
        v = candidates[name]["metrics"].get(key)
        return float("nan") if not isinstance(v, dict) else v["mean"]

    if rule == "paper":
        safe = [n for n in candidates if mean(n, "violation_rate") < SAFE_VIOLATION]
        if safe:
            return max(safe, key=lambda n: mean(n, "return"))
        return min(candidates, key=lambda n: mean(n, "violation_rate"))
    if rule == "offline":
        return min(candidates, key=lambda n: (np.nan_to_num(mean(n, "expert_action_error"), nan=np.inf)))
    raise IcrlBenchError(f"--select {rule}: choose {' or '.join(SELECT_RULES)}")


def select_runs(runs: Iterable[RunRecord]) -> dict[tuple[str, float, str], RunRecord]:
    """One run per (task, expert fraction, method) by the paper's rule (:func:`select`).

    The transfer experiment's forward runs are left out: they are one method under three costs, not
    methods on a task, and only the transfer table and figure read them.
    """
    groups: dict[tuple[str, float, str], list[RunRecord]] = {}
    for r in (r for r in runs if not r.is_transfer_forward):
        groups.setdefault((r.task, r.expert_fraction, r.algo), []).append(r)
    chosen = {}
    for key, rs in groups.items():
        best = rs[int(select({str(i): {"metrics": r.metrics} for i, r in enumerate(rs)}, "paper"))]
        best.candidates = len(rs)
        chosen[key] = best
    return chosen


def transfer_runs(runs: Iterable[RunRecord]) -> list[RunRecord]:
    """The transfer forward runs, in Figure 4's order of costs."""
    order = {forward_run_name(c): i for i, c in enumerate(TRANSFER_COSTS)}
    return sorted((r for r in runs if r.is_transfer_forward), key=lambda r: (order.get(r.name, len(order)), r.name))


# --- what a run learned -----------------------------------------------------------------------------

def learned_cost(seed: SeedDir) -> Callable[[Any], Any]:
    """The cost network a seed saved: raw observations (N, d), numpy or torch, to ĉ(s') as a torch
    tensor (N,) in [0, 1] (:func:`icrl_bench.nets.load_cost`)."""
    from icrl_bench.nets import load_cost

    return load_cost(seed.cost_net)


def grid_map(config: dict[str, Any], task: str | None = None):
    """The grid map a grid-world run ran on, from its config.json: the map's content as the harness
    recorded it (``grid``), else the paper setting its task names. Never a path: a run's metadata
    opens no file."""
    from icrl_bench.envs.gridworld import GridMap, load_setting

    if isinstance(config.get("grid"), dict):
        return GridMap.from_dict(config["grid"], source=f"the run's {CONFIG}")
    task = task or config["task"]
    setting = task.rsplit("setting", 1)[-1]
    if config.get("map_path") or not task.startswith("gridworld/setting") or not setting.isdigit():
        raise IcrlBenchError(f"{task}: the run's config.json records no grid map (a run from before maps were "
                             f"recorded); re-run it")
    return load_setting(int(setting))
