"""The run-directory contract: how a run is laid out, named, recorded, finished, read and selected.

The harness writes run directories; the suites, the report, the leaderboard and the command line
read them, all through this module. Layout (one parent per method and task, one child per seed)::

    OUT/<task>/<run name>/metrics.json          aggregate over its finished seeds: mean, std, per-seed values
    OUT/<task>/<run name>/seed_<n>/config.json  the record (what the seed ran with) + provenance
                                 /metrics.json  return, feasible_return, violation_rate, violation_step_rate,
                                                cost_auc...
                                 /train_log.csv
                                 /learned_cost.npy, true_cost.npy (+ other arrays the method returns)
                                 /cost.pt        a learned cost network (icrl_bench.nets.save_cost)
                                 /eval_feature.npy  the task's constrained feature on the evaluation states
                                 /eval_learned_cost.npy, eval_true_cost.npy  ĉ and the true cost there
                                 /eval_next_observations.npy  the evaluation states themselves (raw)

A seed is *finished* when its ``metrics.json`` exists (written last) and its ``config.json`` holds
the same record: method, task, seed, full config, datasets with their digests, input files with
theirs, expert fraction, evaluation episodes, map and preset. ``run`` and ``run-suite`` both use
:func:`seed_finished`, so a changed default or a re-trained input re-runs exactly the seeds it
affects.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from icrl_bench.algorithms import seed_dir
from icrl_bench.envs.mujoco_tasks import TRANSFER_SOURCE, TRANSFER_TARGET
from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import write_csv, write_json_atomic
from icrl_bench.provenance import git_commit, library_versions, now_utc, package_version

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


def parent_dir(out: Path, task: str, name: str) -> Path:
    """``OUT/<task with / as _>/<name>``."""
    return Path(out) / task.replace("/", "_") / name


def sweep_summary_path(out: Path, task: str, run: str, key: str) -> Path:
    """``OUT/<task>/<run>_sweep_<key>.json``: the summary of a sweep over ``key`` of the run named
    ``run`` (its name without the swept key), written by :func:`icrl_bench.sweep.run_sweep`."""
    return parent_dir(out, task, f"{run}_sweep_{key}.json")


def sweep_choice(summary: Path) -> tuple[Path, Any]:
    """The run a sweep's rule chose (its parent directory) and the swept value it ran with."""
    data = json.loads(Path(summary).read_text())
    return Path(summary).parent / data["chosen"], data["candidates"][data["chosen"]]["value"]


def seed_numbers(parent: Path) -> list[int]:
    """The seeds that have a folder in run directory ``parent`` (finished or not), ascending."""
    return sorted(int(n) for d in Path(parent).glob("seed_*") if (n := d.name.removeprefix("seed_")).isdigit())


def seed_finished(run_dir: Path, record: dict[str, Any]) -> bool:
    """True when ``run_dir`` holds a finished seed whose config.json matches ``record``."""
    done, cfg = Path(run_dir) / "metrics.json", Path(run_dir) / "config.json"
    if not (done.exists() and cfg.exists()):
        return False
    try:
        old = json.loads(cfg.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return {k: old.get(k) for k in record} == json.loads(json.dumps(record))


def write_seed(run_dir: Path, record: dict[str, Any], normalizer: dict[str, list[float]] | None,
               log: list[dict[str, Any]], arrays: dict[str, np.ndarray], metrics: dict[str, Any]) -> None:
    """Write a trained seed's directory: ``config.json`` (its record, the normaliser and provenance),
    ``train_log.csv``, one ``<name>.npy`` per array, ``metrics.json`` last."""
    write_json_atomic(run_dir / "config.json", record | {
        "package_version": package_version(), "git_commit": git_commit(), "libraries": library_versions(),
        "command": sys.argv, "created_at": now_utc(), "normalizer": normalizer})
    write_csv(run_dir / "train_log.csv", log)
    for name, arr in arrays.items():
        np.save(run_dir / f"{name}.npy", arr)
    write_json_atomic(run_dir / "metrics.json", metrics)  # written last: its presence marks the seed as finished


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def write_aggregate(parent: Path, per_seed: list[dict[str, Any]], algo: str, expert_fraction: float) -> dict[str, Any]:
    """Mean, std and per-seed values of every numeric metric, in ``parent/metrics.json``.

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
    write_json_atomic(parent / "metrics.json", agg)
    return agg


def _over_seeds(seeds: list[int], vals: list[float | None]) -> dict[str, Any]:
    """One metric's aggregate entry: mean, std and values over the seeds that define it (listed in
    ``seeds`` when some do not)."""
    kept, defined = zip(*[(s, v) for s, v in zip(seeds, vals) if v is not None])
    out = {"mean": float(np.mean(defined)), "std": float(np.std(defined)), "values": list(defined)}
    if len(defined) < len(vals):
        out["seeds"] = list(kept)
    return out


def derived_step_rate(seed_path: Path) -> float | None:
    """The per-step violation rate of a seed that ran before metrics.json had ``violation_step_rate``,
    where it can be had exactly; else None (the report shows '—').

    Exact in two cases: no violating step (``violations_per_episode`` 0: the rate is 0), and a seed
    that saved the true cost of every evaluation step (``eval_true_cost.npy``, continuous tasks with a
    learned cost; used when its length is ``eval_episodes × episode_length``). The ratio
    ``violations_per_episode / episode_length`` is exact only when every episode had the same length,
    which metrics.json does not record (a MuJoCo episode ends early when the body falls), so it is
    not used."""
    try:
        m = json.loads((seed_path / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if _number(m.get("violation_step_rate")):
        return float(m["violation_step_rate"])
    if m.get("violations_per_episode") == 0:
        return 0.0
    costs, episodes, length = seed_path / "eval_true_cost.npy", m.get("eval_episodes"), m.get("episode_length")
    if costs.exists() and _number(episodes) and _number(length):
        c = np.load(costs)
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

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def seed_dirs(self) -> list[Path]:
        return [seed_dir(self.path, s) for s in self.seeds if seed_dir(self.path, s).is_dir()]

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
    for path in sorted(runs_dir.rglob("metrics.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise IcrlBenchError(f"{path}: not a readable metrics.json ({e})") from None
        if not isinstance(data, dict) or not {"algo", "task", "seeds", "metrics"} <= set(data):
            continue  # a per-seed metrics.json, or something else
        config: dict[str, Any] = {}
        for s in data["seeds"]:
            cfg = seed_dir(path.parent, s) / "config.json"
            if cfg.exists():
                config = json.loads(cfg.read_text())
                break
        metrics = data["metrics"]
        if "violation_step_rate" not in metrics:  # a run from before the per-step rate
            rates = [derived_step_rate(seed_dir(path.parent, s)) for s in data["seeds"]]
            if any(r is not None for r in rates):
                metrics = metrics | {"violation_step_rate": _over_seeds(list(data["seeds"]), rates)}
        out.append(RunRecord(path.parent, data["algo"], data["task"], float(data.get("expert_fraction", 1.0)),
                             list(data["seeds"]), metrics, config))
    if not out:
        raise IcrlBenchError(f"{runs_dir}: no run directories found (looked for <task>/<run>/metrics.json "
                             "with 'algo', 'task', 'seeds' and 'metrics')")
    return out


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

def learned_cost(run: Path) -> Callable[[Any], Any]:
    """The cost network a seed directory saved (``cost.pt``): raw observations (N, d), numpy or torch,
    to ĉ(s') as a torch tensor (N,) in [0, 1] (:func:`icrl_bench.nets.load_cost`)."""
    from icrl_bench.nets import COST_FILE, load_cost

    return load_cost(Path(run) / COST_FILE)


def grid_map(config: dict[str, Any], task: str | None = None):
    """The grid map a grid-world run ran on, from its config record (a user map or a paper setting)."""
    from icrl_bench.envs.gridworld import GridMap, load_setting

    if config.get("map_path"):
        return GridMap.from_toml(config["map_path"])
    task = task or config["task"]
    return load_setting(int(task.rsplit("setting", 1)[1]))
