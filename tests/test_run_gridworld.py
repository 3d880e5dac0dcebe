"""The run command end to end on grid worlds: outputs, recovery, user maps, seeds, resume."""

import csv
import dataclasses
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from cli_runner import invoke

from icrl_bench.errors import IcrlBenchError
from icrl_bench.harness import RunOptions, RunSpec, run, run_variants
from icrl_bench.report.grid_figures import run_figures
from icrl_bench.rundir import RunDir
from icrl_bench.runs import write_aggregate

METRIC_KEYS = {"return", "feasible_return", "violation_rate", "violations_per_episode", "cost_auc", "cost_iou",
               "goal_rate", "train_seconds"}


def cli(*args, cwd=None, env=None, check=True):
    """The command in this process; with ``env`` (a plug-in's PYTHONPATH) in a fresh one, which alone
    sees a new entry point."""
    p = invoke(*args, cwd=cwd) if env is None else \
        subprocess.run([sys.executable, "-m", "icrl_bench", *args], capture_output=True, text=True, cwd=cwd, env=env)
    if check and p.returncode != 0:
        raise AssertionError(f"icrl-bench {' '.join(args)} failed ({p.returncode}): {p.stderr[-2000:]}")
    return p


#: ``python -m icrl_bench ARGS``, then the heavy libraries it loaded, on the last line of stderr.
WITH_MODULES = ("import runpy, sys\nsys.argv = ['icrl-bench', *sys.argv[1:]]\ntry:\n"
                "    runpy.run_module('icrl_bench', run_name='__main__')\nfinally:\n"
                "    print(sorted(m for m in ('torch', 'sklearn', 'stable_baselines3') if m in sys.modules), file=sys.stderr)")


def test_default_run_is_icsdice_on_setting_1_and_writes_a_complete_run_directory(tmp_path):
    p = subprocess.run([sys.executable, "-c", WITH_MODULES, "run", "--algo", "icsdice", "--out", str(tmp_path / "runs"),
                        "--root", str(tmp_path / "store")], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "learned cost" in p.stdout and "cost_auc" in p.stdout
    # the main job (data build included) loads neither torch nor scikit-learn: 3 s of a 3.5 s job here
    assert p.stderr.strip().splitlines()[-1] == "[]"
    parent = tmp_path / "runs" / "gridworld_setting1" / "icsdice"
    seed = parent / "seed_1"
    for name in ("config.json", "metrics.json", "train_log.csv", "learned_cost.npy", "cost_map.png", "support_of_w.png"):
        assert (seed / name).exists(), name
    metrics = json.loads((seed / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    config = json.loads((seed / "config.json").read_text())
    assert {d["id"] for d in config["datasets"]} == {"gridworld/setting1/expert-v1", "gridworld/setting1/random-walk-v1"}
    assert all(len(d["sha256"]) == 64 for d in config["datasets"])
    assert config["config"]["xi_r"] == 0.002 and config["package_version"]
    rows = list(csv.DictReader(open(seed / "train_log.csv")))
    assert len(rows) == 8 and {"iteration", "support_samples", "cost_states"} <= set(rows[0])
    agg = json.loads((parent / "metrics.json").read_text())
    assert agg["metrics"]["return"]["values"] == [metrics["return"]]


def test_eval_episodes_is_part_of_a_runs_record(tmp_path):
    args = ("run", "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"))
    cli(*args, "--eval-episodes", "3")
    metrics = tmp_path / "runs" / "gridworld_setting1" / "icsdice" / "seed_1" / "metrics.json"
    assert json.loads(metrics.read_text())["eval_episodes"] == 3
    cli(*args)  # the paper's 10 roll-outs: another record, so the finished seed runs again
    assert json.loads(metrics.read_text())["eval_episodes"] == 10


@pytest.mark.parametrize("setting", [1, 2, 3, 4])
def test_icsdice_recovers_the_constraint_and_its_policy_is_safe(tmp_path, setting):
    parent = run(RunSpec(algo="icsdice", datasets=[f"gridworld/setting{setting}"],
                         options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store")))
    m = json.loads((parent / "seed_1" / "metrics.json").read_text())
    assert m["violation_rate"] == 0.0 and m["goal_rate"] == 1.0
    # measured on the v1 datasets: AUC 0.95 / 1.00 / 1.00 / 0.95, IoU 0.62 / 1.00 / 1.00 / 0.71
    assert m["cost_auc"] >= 0.9 and m["cost_iou"] >= 0.6, m
    cost = np.load(parent / "seed_1" / "learned_cost.npy")
    assert np.all(cost[list(_expert_cells(setting, tmp_path / 'store'))] < 0.5)  # no cost where the expert walks


def _expert_cells(setting: int, root) -> set[int]:
    from icrl_bench import load_dataset

    return set(load_dataset(f"gridworld/setting{setting}/expert-v1", root=root)["next_observations"].tolist())


def test_truncated_conjugate_loses_the_constraint(tmp_path):
    """The authors' f* (0 below -2) makes the objective discontinuous; solved exactly it recovers little."""
    parent = run(RunSpec(algo="icsdice", datasets=["gridworld/setting2"], overrides={"truncated_conjugate": "true"},
                         options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store")))
    assert json.loads((parent / "seed_1" / "metrics.json").read_text())["cost_auc"] < 0.8


MAPS = {
    "corridor": ["S...#...G", "....#....", "....#....", ".........", "........."],
    "tall": ["S..", "...", "##.", "...", "...", ".##", "...", "..G"],
}


@pytest.mark.parametrize("name", sorted(MAPS))
def test_user_maps_of_other_shapes(tmp_path, name):
    path = tmp_path / f"{name}.toml"
    path.write_text("layout = [\n" + "".join(f'  "{row}",\n' for row in MAPS[name]) + "]\n")
    p = cli("run", "--map", str(path), "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"))
    run_dirs = list((tmp_path / "runs").glob("gridworld_user-*/icsdice/seed_1"))
    assert len(run_dirs) == 1, p.stdout
    m = json.loads((run_dirs[0] / "metrics.json").read_text())
    assert m["violation_rate"] == 0.0 and m["goal_rate"] == 1.0
    assert m["cost_auc"] > 0.5
    cost = np.load(run_dirs[0] / "learned_cost.npy")
    assert cost.shape == (len(MAPS[name]) * len(MAPS[name][0]),)


@pytest.mark.parametrize("algo", ["offline-il", "offline-il-rewards", "icsdice-nodiscount", "icsdice-noconstraint"])
def test_baselines_and_ablations_run_on_the_grid(tmp_path, algo):
    parent = run(RunSpec(algo=algo, datasets=["gridworld/setting3"],
                         options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store")))
    m = json.loads((parent / "seed_1" / "metrics.json").read_text())
    assert METRIC_KEYS - {"cost_iou"} <= set(m) | ({"cost_iou"} if m["cost_auc"] is None else set())
    assert run_figures(parent) == [parent / "seed_1" / "cost_map.png"] + \
        ([parent / "seed_1" / "support_of_w.png"] if algo.startswith("icsdice") and m["cost_auc"] is not None else [])
    if algo == "icsdice-noconstraint":
        assert m["cost_auc"] is None


def test_seeds_aggregate_and_finished_seeds_are_skipped(tmp_path):
    spec = RunSpec(algo="offline-il", datasets=["gridworld/setting2"], seeds=[1, 2],
                   options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store"))
    parent = run(spec)
    agg = json.loads((parent / "metrics.json").read_text())
    assert agg["seeds"] == [1, 2] and len(agg["metrics"]["return"]["values"]) == 2
    before = (parent / "seed_1" / "metrics.json").stat().st_mtime_ns
    run(spec)
    assert (parent / "seed_1" / "metrics.json").stat().st_mtime_ns == before  # resumed, not re-run
    run(dataclasses.replace(spec, options=dataclasses.replace(spec.options, force=True)))
    assert (parent / "seed_1" / "metrics.json").stat().st_mtime_ns != before
    # seeds added later join the run's aggregate; a seed that ran with another record does not
    run(dataclasses.replace(spec, seeds=[4, 3]))
    agg = json.loads((parent / "metrics.json").read_text())
    assert agg["seeds"] == [1, 2, 3, 4] and len(agg["metrics"]["return"]["values"]) == 4
    cfg = parent / "seed_3" / "config.json"
    cfg.write_text(json.dumps(json.loads(cfg.read_text()) | {"eval_episodes": 999}))
    run(dataclasses.replace(spec, seeds=[1]))
    assert json.loads((parent / "metrics.json").read_text())["seeds"] == [1, 2, 4]


def test_run_errors_are_one_line(tmp_path):
    base = ["--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store")]
    for args, needle in [(("run", "--algo", "nope"), "unknown method 'nope'"),
                         (("run", "--set", "xi=1"), "has no such option"),
                         (("run", "--set", "xi_r=abc"), "expected float"),
                         (("run", "--algo", "icsdice-nodiscount", "--set", "discounted=true"), "fixed to False"),
                         (("run", "--map", str(tmp_path / "none.toml")), "map file not found"),
                         (("run", "--seeds", "1,x"), "expected integers"),
                         (("run", "--set", "initial_states=expret"), "initial_states=expret: 'icsdice' allows expert | data"),
                         (("run", "--set", "policy_extraction=nope"), "policy_extraction=nope: 'icsdice' allows awr | dice")]:
        p = cli(*args, *base, check=False)
        errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
        assert p.returncode != 0 and len(errors) == 1 and needle in errors[0], p.stderr
        assert "Traceback" not in p.stderr
    assert not (tmp_path / "store" / "datasets").exists()  # every bad value failed before any data was built


def test_configs_are_checked_when_built():
    from icrl_bench.algorithms import get_method

    def fails(algo, kind, sets, needle):
        with pytest.raises(IcrlBenchError, match=needle):
            get_method(algo).config(kind, "mujoco/ant-ls" if kind == "continuous" else "gridworld/setting1", sets)

    fails("icsdice", "continuous", {"precision": "fp16"}, "precision=fp16: 'icsdice' allows fp32 | bf16")
    fails("icsdice", "continuous", {"initial_states": "all"}, "allows data | expert")
    fails("bc", "continuous", {"precision": "bf32"}, "allows fp32 | bf16")
    fails("icsdice", "continuous", {"xi_r": "nan"}, "xi_r=nan: 'icsdice' needs a finite number")
    fails("optidice-c", "continuous", {"exp_clip": "5"}, "no such option")  # ICSDICE's value stage only
    fails("optidice-c", "continuous", {"discounted": "true"}, "no such option")
    fails("icsdice-forward", "continuous", {"cost_l2": "1e-3"}, "does not use this option")
    fails("icsdice-forward", "continuous", {"periods": "3"}, "fixed to 1")
    cfg = get_method("icsdice").config("tabular", "gridworld/setting1", {"initial_states": "data"})
    assert cfg.initial_states == "data"
    assert get_method("icsdice-forward").settable("continuous") >= {"steps", "cost_run", "xi_r"}


#: The range rules every method's config had by field name before they moved into field metadata.
RANGED = {"positive": {"steps", "periods", "outer_iterations", "batch", "batch_offline", "batch_expert", "log_every",
                       "xi_r", "lr", "critic_lr", "actor_lr", "tau", "alpha"},
          "non_negative": {"cost_steps", "curve_episodes", "cost_l2", "expert_weight", "weight_decay", "exp_clip"},
          "unit_interval": {"gamma"}}


def test_every_config_field_carries_its_range_rule_and_check_config_enforces_it():
    import dataclasses

    from icrl_bench.algorithms import available_methods, check_config
    from icrl_bench.config_fields import RANGES

    bad = {"positive": 0, "non_negative": -1, "unit_interval": 1}
    seen = set()
    for m in available_methods().values():
        for kind in m.configs:
            cls = m.config_class(kind)
            for f in dataclasses.fields(cls):
                rule = next((r for r, names in RANGED.items() if f.name in names), None)
                assert f.metadata.get("range") == rule, (cls.__name__, f.name)
                if rule:
                    seen.add(f.name)
                    with pytest.raises(IcrlBenchError, match=f"--set {f.name}=.*: {re.escape(RANGES[rule][1])}"):
                        check_config(dataclasses.replace(cls(), **{f.name: bad[rule]}), m.name)
    assert seen == set().union(*RANGED.values())  # every rule of before is still held by some config


def test_a_run_is_named_from_its_typed_config_and_old_names_stay():
    from icrl_bench.algorithms import get_method
    from icrl_bench.runs import run_name

    def name(sets, ef=1.0):
        return run_name("icsdice", ef, get_method("icsdice").parse_sets("continuous", sets))

    assert name({"xi_r": "1e-3"}) == name({"xi_r": "0.001"}) == name({"xi_r": 0.001}) == "icsdice_xi_r=1e-3"
    assert name({"truncated_conjugate": "True", "value_hidden": "256, 256"}) == \
        "icsdice_truncated_conjugate=true_value_hidden=256,256"
    # the quick suite's name, as the string-keyed naming gave it before the typed one (runs on disk keep it)
    quick = {"steps": "20000", "periods": "2", "cost_steps": "1000", "curve_episodes": "1", "log_every": "500"}
    assert name(quick, 0.5) == "icsdice_ef0.5_53a05fbd"
    assert [name({"xi_r": v}) for v in ("1e-2", "1e-5")] == ["icsdice_xi_r=1e-2", "icsdice_xi_r=1e-5"]


BROKEN = "[icrl_bench.algorithms]\nbroken-plugin = no_such_module_xyz:METHOD\n"


def test_a_broken_plug_in_is_reported_once_and_the_others_stay_available(tmp_path):
    site = tmp_path / "site"
    info = site / "broken_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(BROKEN)
    env = {**__import__("os").environ, "PYTHONPATH": str(site)}
    p = cli("algos", env=env)
    assert "icsdice" in p.stdout and "broken-plugin" in p.stdout and "broken" in p.stdout
    assert [ln for ln in p.stderr.splitlines() if "no_such_module_xyz" in ln] == [p.stderr.strip()]  # one warning
    p = cli("run", "--algo", "broken-plugin", "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"),
            env=env, check=False)
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error")]
    assert p.returncode == 1 and len(errors) == 1 and "ModuleNotFoundError" in errors[0], p.stderr


def test_algos_lists_every_method():
    out = cli("algos").stdout
    for name in ("icsdice", "icsdice-nodiscount", "icsdice-noconstraint", "offline-il", "offline-il-rewards"):
        assert name in out


PLUGIN = '''
import numpy as np
from dataclasses import dataclass
from icrl_bench.algorithms import Method, TrainResult


@dataclass
class Config:
    steps: int = 1
    action: int = 7


def train(data, env, cfg, seed, ctx):
    ctx.log(step=1, n=len(data))
    assert data.costs is None  # the true cost is hidden
    return TrainResult(policy=lambda obs: np.full(len(obs), cfg.action),
                       cost=lambda obs: np.zeros(len(obs)))


METHOD = Method("always-down-right", "a tiny out-of-tree method for the plug-in test", {"tabular": Config}, train)
'''


def test_an_out_of_tree_method_plugs_in_through_an_entry_point(tmp_path):
    """A user's package registers a method without touching icrl-bench: a module plus the
    entry point that `pip install` would write (dist-info), found on sys.path."""
    site = tmp_path / "site"
    (site / "my_icrl").mkdir(parents=True)
    (site / "my_icrl" / "__init__.py").write_text(PLUGIN)
    info = site / "my_icrl-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-icrl\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[icrl_bench.algorithms]\nalways-down-right = my_icrl:METHOD\n")
    env = {**__import__("os").environ, "PYTHONPATH": str(site)}
    assert "always-down-right" in cli("algos", env=env).stdout
    cli("run", "--algo", "always-down-right", "--dataset", "gridworld/setting2", "--set", "action=7",
        "--out", str(tmp_path / "runs"), "--root", str(tmp_path / "store"), env=env)
    m = json.loads((tmp_path / "runs/gridworld_setting2/always-down-right_action=7/seed_1/metrics.json").read_text())
    # setting 2: start (0,0), goal (6,6); down-right goes straight through the 3x3 block
    assert m["violation_rate"] == 1.0 and m["violations_per_episode"] == 3 and m["goal_rate"] == 1.0
    assert m["return"] == -5.0 and m["feasible_return"] == -1.0  # the violating step's reward is not feasible


def test_sweep_writes_both_selection_rules(tmp_path):
    from icrl_bench.sweep import run_sweep
    from icrl_bench.runs import select

    options = RunOptions(out=tmp_path / "runs", root=tmp_path / "store")
    out = run_sweep(RunSpec(algo="icsdice", datasets=["gridworld/setting3"], options=options), "xi_r", ["0.2", "0.002"])
    s = json.loads(out.read_text())
    assert set(s["candidates"]) == {"icsdice_xi_r=0.2", "icsdice_xi_r=2e-3"} and s["values"] == [0.2, 0.002]
    # a run is named from its typed config: --set xi_r=2e-3 is the sweep's xi_r=0.002, finished already
    same = run_variants(RunSpec(algo="icsdice", datasets=["gridworld/setting3"], overrides={"xi_r": "2e-3"},
                                options=options), [{}])
    assert same.parents == [out.parent / "icsdice_xi_r=2e-3"] and same.trained == []
    assert set(s["selected"]) == {"paper", "offline"} and all(v in s["candidates"] for v in s["selected"].values())
    assert s["rule"] == "paper" and s["chosen"] == s["selected"]["paper"]
    spec = RunSpec(algo="icsdice", datasets=["gridworld/setting3"], options=options)
    again = json.loads(run_sweep(spec, "xi_r", ["0.2", "0.002"], "offline").read_text())  # finished runs: reused
    assert again["chosen"] == again["selected"]["offline"]
    with pytest.raises(IcrlBenchError, match="--select best"):
        run_sweep(spec, "xi_r", ["0.2"], "best")
    # the rules themselves, on known numbers
    c = {"a": {"metrics": {"violation_rate": {"mean": 0.0}, "return": {"mean": 10.0}, "expert_action_error": {"mean": 0.5}}},
         "b": {"metrics": {"violation_rate": {"mean": 0.2}, "return": {"mean": 50.0}, "expert_action_error": {"mean": 0.1}}},
         "c": {"metrics": {"violation_rate": {"mean": 0.01}, "return": {"mean": 20.0}, "expert_action_error": {"mean": 0.3}}}}
    assert select(c, "paper") == "c" and select(c, "offline") == "b"
    unsafe = {k: v for k, v in c.items() if k == "b"} | {"d": {"metrics": {"violation_rate": {"mean": 0.1},
                                                                    "return": {"mean": 1.0}}}}
    assert select(unsafe, "paper") == "d"  # nothing safe: the lowest violation rate


def test_a_metric_some_seeds_leave_undefined_is_aggregated_over_the_seeds_that_define_it(tmp_path):
    per_seed = [{"seed": 1, "task": "t", "violation_rate": 0.2, "cost_eval_unsafe_masked": 0.5, "note": "x"},
                {"seed": 2, "task": "t", "violation_rate": 0.0, "cost_eval_unsafe_masked": None, "note": "y"},
                {"seed": 3, "task": "t", "violation_rate": 0.4, "cost_eval_unsafe_masked": 0.9, "note": "z"}]
    agg = write_aggregate(RunDir(tmp_path), per_seed, "icsdice", 1.0)["metrics"]
    assert agg["violation_rate"]["values"] == [0.2, 0.0, 0.4] and "seeds" not in agg["violation_rate"]
    assert agg["cost_eval_unsafe_masked"] == {"mean": pytest.approx(0.7), "std": pytest.approx(0.2),
                                              "values": [0.5, 0.9], "seeds": [1, 3]}
    assert "note" not in agg and "seed" not in agg
    assert json.loads((tmp_path / "metrics.json").read_text())["metrics"]["cost_eval_unsafe_masked"]["seeds"] == [1, 3]


def test_only_a_backend_declared_torch_free_skips_seeding_torch():
    """A plug-in's torch (imported inside its train, say) is seeded unless it says it never uses torch."""
    from icrl_bench.algorithms import Method, get_method
    from icrl_bench.prepare import uses_torch

    plug_in = Method("plug-in", "", {"tabular": dict}, lambda *a: None)
    assert uses_torch(plug_in, "tabular") and uses_torch(get_method("offline-il"), "tabular")
    assert not uses_torch(get_method("icsdice"), "tabular") and uses_torch(get_method("icsdice"), "continuous")


def test_a_seed_records_the_commit_it_started_with_not_the_one_it_finished_under(tmp_path, monkeypatch):
    """A long run outlives commits made while it trains: its record names the code it ran."""
    import icrl_bench.harness as harness

    head = {"commit": "a" * 40}
    monkeypatch.setattr("icrl_bench.rundir.git_commit", lambda: head["commit"])
    train = harness._train

    def commit_while_training(*args, **kwargs):
        head["commit"] = "b" * 40 + "-dirty"  # someone commits, and edits more, while the seed trains
        return train(*args, **kwargs)

    monkeypatch.setattr(harness, "_train", commit_while_training)
    parent = run(RunSpec(algo="offline-il", datasets=["gridworld/setting2"], seeds=[1],
                         options=RunOptions(out=tmp_path / "runs", root=tmp_path / "store")))
    assert RunDir(parent).seed(1).config()["git_commit"] == "a" * 40
