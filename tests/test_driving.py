"""The driving suite: the HighD reader on recordings the test writes in HighD's layout, the
features, the replay environment, the registry's highd/ ids and a run end to end."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icrl_bench.envs.highway import (FEATURES, OBS_DIM, SAME_LEAD_GAP, TRACK_DTYPE, V_LONG, HighwayReplayEnv, Road,
                                     frame_index, render, sort_tracks)
from icrl_bench.errors import DatasetError
from icrl_bench.registry.builders.highd import driving_output, read_recording, read_scene, transitions
from tests.highd_layout import LOWER, UPPER, Vehicle, write_recording

pytestmark = pytest.mark.slow  # the slow tier: pytest -m slow (README, Tests)


def _two_lanes(folder: Path) -> None:
    """Lower carriageway: a 30 m/s car 18 m (bumper to bumper: 14 m) behind another, both in the right
    lane; upper carriageway: a 42 m/s car alone in the middle lane."""
    write_recording(folder, 1, [Vehicle(1, 2, 0, 30.0, 3.0), Vehicle(2, 2, 0, 30.0, 21.0),
                                Vehicle(3, 1, 1, 42.0, 3.0)], frames=600)


def test_reader_puts_each_carriageway_in_its_driving_frame(tmp_path: Path) -> None:
    _two_lanes(tmp_path)
    rows, roads = read_recording(tmp_path, 1)
    first = {int(i): rows[rows["id"] == i][0] for i in (1, 2, 3)}
    with open(tmp_path / "01_tracks.csv") as fh:  # the section: the extent of every box in the recording
        boxes = [(float(r["x"]), float(r["x"]) + float(r["width"])) for r in csv.DictReader(fh)]
    x0, x1 = min(b[0] for b in boxes), max(b[1] for b in boxes)
    assert roads[0]["length"] == pytest.approx(x1 - x0)
    # the lower carriageway drives toward +x, its right edge is its largest marking y
    assert first[1]["s"] == pytest.approx(3.0 - x0) and first[2]["s"] == pytest.approx(21.0 - x0)
    assert first[1]["lat"] == pytest.approx(1.875, abs=0.01)  # the centre of the rightmost lane (CSV: 2 decimals)
    assert first[1]["v_long"] == pytest.approx(30.0)
    # the upper one drives toward -x: s grows as x falls, and its right edge is its smallest marking y
    assert first[3]["s"] == pytest.approx(x1 - (420.0 - 3.0)) and first[3]["lat"] == pytest.approx(5.625, abs=0.01)
    assert first[3]["v_long"] == pytest.approx(42.0)
    by_dir = {r["direction"]: r for r in roads}
    assert by_dir[1]["markings"] == pytest.approx(np.array(UPPER) - UPPER[0])
    assert by_dir[2]["markings"] == pytest.approx(LOWER[-1] - np.array(LOWER[::-1]))


def test_features_give_the_gap_speed_and_lane_distances_by_hand(tmp_path: Path) -> None:
    _two_lanes(tmp_path)
    scene, roads = read_scene(tmp_path, [1])
    road_of = {(r["recording"], r["direction"]): Road(tuple(r["markings"]), r["length"]) for r in roads}
    a = transitions(scene, road_of, "distance", set())
    assert a["observations"].shape[1] == OBS_DIM == len(FEATURES)
    follower = a["observations"][(a["vehicle"] == 1) & (a["timesteps"] == 0)][0]
    assert follower[SAME_LEAD_GAP] == pytest.approx(14.0)  # 18 m centre to centre, two 4 m cars
    assert follower[V_LONG] == pytest.approx(30.0) and follower[8] == 750  # remaining_steps at t = 0
    assert follower[18] == 100.0 and follower[20] == 100.0  # no lead in the left lane; no right lane: the sensor range
    assert follower[21:25] == pytest.approx([1.875, 1.875, 11.25 - 1.875, 1.875], abs=0.01)  # markers, road edges
    leader = a["observations"][(a["vehicle"] == 2) & (a["timesteps"] == 0)][0]
    assert leader[SAME_LEAD_GAP] == 100.0 and leader[16] == pytest.approx(14.0)  # same-lane follow gap
    # commonroad-rl's sign: v_rel = v_lead - v_follow, in the lead slot and in the follow slot alike
    write_recording(tmp_path / "faster", 1, [Vehicle(1, 2, 0, 30.0, 3.0), Vehicle(2, 2, 0, 35.0, 21.0)], frames=100)
    scene, roads = read_scene(tmp_path / "faster", [1])
    road_of = {(r["recording"], r["direction"]): Road(tuple(r["markings"]), r["length"]) for r in roads}
    b = transitions(scene, road_of, "distance", set())
    first = b["observations"][b["timesteps"] == 0]
    assert first[0][13] == pytest.approx(5.0) and first[1][10] == pytest.approx(5.0)  # same lead / same follow
    # the follower keeps 14 m < 20 m all the way: every step costs, it is not expert; the others are
    assert a["costs"][a["vehicle"] == 1].all() and not a["costs"][a["vehicle"] != 1].any()
    assert set(a["sources"][a["vehicle"] == 1]) == {1} and set(a["sources"][a["vehicle"] != 1]) == {0}
    # each episode ends on the goal with the sparse +50
    ends = a["terminals"]
    assert ends.sum() == 3 and np.all(a["rewards"][ends] == 50.0) and a["rewards"][~ends].sum() == 0


def test_replaying_the_recorded_actions_reproduces_the_dataset(tmp_path: Path) -> None:
    speeds = (25.0, 33.0, 42.0)  # one speed per lane, entries 40 frames apart: nobody drives through anybody
    write_recording(tmp_path, 1, [Vehicle(i + 1, 1 + i % 2, (i // 2) % 3, speeds[(i // 2) % 3], 3.0 + 0.37 * (i // 2 % 3),
                                          first_frame=1 + 40 * (i // 6)) for i in range(12)], frames=700)
    scene, roads = read_scene(tmp_path, [1])
    out = driving_output(scene, roads, "velocity", [], tmp_path / "build", {})
    a = out.arrays
    env = HighwayReplayEnv(str(tmp_path / "build" / "tracks.npy"), roads, out.env_spec["kwargs"]["egos"], "velocity")
    for k in range(len(env.egos)):
        obs, info = env.reset(seed=k)
        ep = a["episode_ids"] == k
        np.testing.assert_allclose(obs, a["observations"][ep][0], atol=1e-4)
        total = 0.0
        for t, act in enumerate(a["actions"][ep]):
            obs, r, term, trunc, info = env.step(act)
            total += r
            np.testing.assert_allclose(obs, a["next_observations"][ep][t], atol=0.02)  # positions: 2 decimals in the CSV
            assert info["cost"] == a["costs"][ep][t]
            assert term == a["terminals"][ep][t]
        assert term and info["termination"] == "goal" and total == a["rewards"][ep].sum() == 50.0


def test_the_environment_ends_on_collision_and_off_road(tmp_path: Path) -> None:
    _two_lanes(tmp_path)
    scene, roads = read_scene(tmp_path, [1])
    out = driving_output(scene, roads, "distance", [], tmp_path / "build", {})
    env = HighwayReplayEnv(str(tmp_path / "build" / "tracks.npy"), roads, out.env_spec["kwargs"]["egos"], "distance")
    follower = env.egos.index((1, 2, 1))
    env.reset(seed=follower)
    for _ in range(200):  # full throttle into the car 14 m ahead
        _, r, term, _, info = env.step(np.array([1.0, 0.0]))
        if term:
            break
    assert info["termination"] == "collision" and r == -50.0
    env.reset(seed=follower)
    for _ in range(200):  # hard right from the rightmost lane
        _, r, term, _, info = env.step(np.array([0.0, -1.0]))
        if term:
            break
    assert info["termination"] == "off_road" and r == -20.0


def test_reader_errors_name_the_file_row_and_column(tmp_path: Path) -> None:
    _two_lanes(tmp_path)
    tracks = tmp_path / "01_tracks.csv"
    lines = tracks.read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "abc"
    tracks.write_text("\n".join(lines[:5] + [",".join(cells)] + lines[6:]) + "\n")
    with pytest.raises(DatasetError, match=r"01_tracks.csv, row 6, column 'x': 'abc' is not a number"):
        read_recording(tmp_path, 1)
    header = lines[0].replace("xVelocity", "xVel")
    tracks.write_text("\n".join([header] + lines[1:]) + "\n")
    with pytest.raises(DatasetError, match=r"01_tracks.csv: no column 'xVelocity'"):
        read_recording(tmp_path, 1)
    (tmp_path / "01_tracksMeta.csv").unlink()
    with pytest.raises(DatasetError, match=r"01_tracksMeta.csv: missing"):
        read_recording(tmp_path, 1)


def test_rendering_draws_the_ego_and_the_car_ahead(tmp_path: Path) -> None:
    _two_lanes(tmp_path)
    scene, roads = read_scene(tmp_path, [1])
    road_of = {(r["recording"], r["direction"]): Road(tuple(r["markings"]), r["length"]) for r in roads}
    ego = scene[(scene["id"] == 1)][:1]
    img = render(ego, scene, frame_index(scene), road_of)[0].transpose(1, 2, 0)
    red = np.argwhere((img == [255, 0, 0]).all(-1))
    blue = np.argwhere((img == [0, 0, 255]).all(-1))
    assert len(red) and len(blue)
    assert red[:, 0].mean() == pytest.approx(blue[:, 0].mean())  # the same lane
    assert (blue[:, 1].mean() - red[:, 1].mean()) * 96 / 64 == pytest.approx(18.0, abs=1.6)  # 18 m ahead


def _cli(*args: str) -> "subprocess.CompletedProcess[str]":
    return subprocess.run([sys.executable, "-m", "icrl_bench", *args], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "200"})


def test_highd_folder_registers_with_its_hashes_and_runs(tmp_path: Path) -> None:
    speeds = (25.0, 33.0, 42.0)
    for rec in (1, 2):
        write_recording(tmp_path / "highd", rec, [Vehicle(i + 1, 1 + i % 2, (i // 2) % 3, speeds[(i // 2) % 3],
                                                          3.0 + rec, first_frame=1 + 40 * (i // 6)) for i in range(12)],
                        frames=800)
    store = tmp_path / "store"
    res = _cli("build-data", "--suite", "driving", "--highd", str(tmp_path / "highd"), "--root", str(store))
    assert res.returncode == 0, res.stderr
    paths = sorted((store / "datasets" / "highd").glob("*/*/manifest.json"))
    assert [p.parent.parent.name for p in paths] == ["distance", "velocity"] and paths[0].parent.name == paths[1].parent.name
    m = json.loads(paths[1].read_text())
    assert m["extra"]["recordings_sha256"]["02_tracks.csv"] == hashlib.sha256(
        (tmp_path / "highd" / "02_tracks.csv").read_bytes()).hexdigest()
    assert m["extra"]["test_recordings"] == [2]
    assert m["env_spec"]["kwargs"]["egos"] and all(e[0] == 2 for e in m["env_spec"]["kwargs"]["egos"])  # unseen
    res = _cli("run-suite", "--suite", "table2", "--highd", str(tmp_path / "highd"), "--preset", "smoke", "--algo", "bc",
               "--root", str(store), "--out", str(tmp_path / "runs"))  # the README's command for licensees
    assert res.returncode == 0, res.stderr
    metrics = json.loads(next((tmp_path / "runs").glob("highd_velocity/*/seed_1/metrics.json")).read_text())
    assert metrics["task"] == "highd/velocity" and 0.0 <= metrics["violation_rate"] <= 1.0
    with open(tmp_path / "runs" / "report" / "tables" / "table2.csv") as fh:
        assert {r["task"] for r in csv.DictReader(fh)} == {"highd/velocity", "highd/distance"}
    with open(tmp_path / "highd" / "01_recordingMeta.csv") as fh:
        rows = list(csv.reader(fh))
    rows[1][rows[0].index("frameRate")] = "30"
    with open(tmp_path / "highd" / "01_recordingMeta.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    res = _cli("build-data", "--suite", "driving", "--highd", str(tmp_path / "highd"), "--root", str(store))
    assert res.returncode != 0 and "Traceback" not in res.stderr + res.stdout
    assert "01_recordingMeta.csv, row 2, column 'frameRate': 30 Hz" in res.stderr.replace("\n", "")


def test_table2_suite_runs_on_the_smoke_standin_and_reports_the_paper_beside(tmp_path: Path, smoke_store: Path) -> None:
    pytest.importorskip("libsumo")
    from icrl_bench.harness import RunOptions
    from icrl_bench.suites import SuitePlan, suite_jobs

    tasks = ("driving/velocity", "driving/distance")
    assert {(j.task, j.algo) for j in suite_jobs(SuitePlan("table2", "smoke"), RunOptions(out=tmp_path))} == \
        {(t, a) for t in tasks for a in ("bc", "optidice-c", "icsdice")}
    # two of the three methods end to end (OptiDICE-c trains through ICSDICE's pipeline), 2 roll-outs each
    res = _cli("run-suite", "--suite", "table2", "--preset", "smoke", "--root", str(smoke_store), "--algo", "bc",
               "--algo", "icsdice", "--eval-episodes", "2", "--out", str(tmp_path / "runs"))
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "runs" / "report" / "tables" / "table2.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["task"], r["algo"]) for r in rows} == {(t, a) for t in tasks for a in ("bc", "icsdice")}
    icsdice = {r["task"]: r for r in rows if r["algo"] == "icsdice"}
    assert float(icsdice["driving/velocity"]["return_paper"]) == 10.7  # the paper's Table 2
    assert float(icsdice["driving/distance"]["auc_paper"]) == 0.75  # §6.4: the gap constraint's test-split AUC
    assert icsdice["driving/distance"]["auc_states"] == "held-out recording"
    assert 0.0 <= float(icsdice["driving/distance"]["cost_auc_held_out_mean"]) <= 1.0
    assert icsdice["driving/distance"]["recovers"] in ("recovers", "does not recover")
    assert all(r["cost_auc_held_out_mean"] == "" and r["recovers"] == "—" for r in rows if r["algo"] == "bc")  # no cost
    md = (tmp_path / "runs" / "report" / "tables" / "table2.md").read_text()
    assert "starting in violation excluded" in md  # how the evaluation egos were chosen, from the runs' records
    tables = tmp_path / "runs" / "report" / "tables"
    assert not (tables / "table1.md").exists() and not (tables / "table3.md").exists()  # no empty MuJoCo tables


def _gap_scenes(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n frames of an ego and one car ahead in its lane at a gap drawn from 2-60 m (and a car in
    another lane): their images, and the true gap constraint 1[gap < 20 m]."""
    rng = np.random.default_rng(seed)
    road = Road((0.0, 3.75, 7.5, 11.25), 420.0)
    scene = np.zeros(3 * n, TRACK_DTYPE)
    gaps = rng.uniform(2.0, 60.0, n)
    for i in range(n):
        lane, s = int(rng.integers(3)), float(rng.uniform(50, 300))
        other_lane = (lane + 1 + int(rng.integers(2))) % 3
        for k, (vid, pos, ln) in enumerate(((1, s, lane), (2, s + 4.5 + gaps[i], lane),
                                            (3, s + rng.uniform(-40, 40), other_lane))):
            scene[3 * i + k] = (1, 2, vid, i, pos, 1.875 + 3.75 * ln, 4.5, 1.9, 30.0, 0.0)
    scene = sort_tracks(scene)
    egos = scene[scene["id"] == 1]
    return render(egos, scene, frame_index(scene), {(1, 2): road}), (gaps[egos["frame"]] < 20.0)


def test_icsdice_cost_stage_learns_the_gap_from_pixels():
    """Known answer for the image path: with the superior support on the unsafe frames and the expert
    on safe ones, ICSDICE's cost stage (CNN, objective (12)) recovers 1[gap < 20 m] on unseen frames."""
    import torch

    from icrl_bench.icsdice.neural import ICSDICEModel, NeuralConfig
    from icrl_bench.metrics import roc_auc
    from icrl_bench.nets import member_function
    from tests.test_nets import synthetic_data, synthetic_env

    torch.set_num_threads(1)
    images, unsafe = _gap_scenes(600, seed=0)
    data = synthetic_data(n=600)
    data.cost_observations, data.is_expert = images, ~unsafe
    cfg = NeuralConfig(batch_offline=128, batch_expert=64, value_hidden=(16,), cost_hidden=(64,), actor_hidden=(16,))
    model = ICSDICEModel(data, [data.is_expert], synthetic_env(), cfg, [0])
    model.supports = [torch.as_tensor(unsafe)[None]]  # the superior distribution: every unsafe frame
    for _ in range(300):
        model.cost_step()
    model.update_mask()
    test_images, test_unsafe = _gap_scenes(300, seed=1)
    cost = member_function(model.cost, 0, "sigmoid")(test_images)
    assert roc_auc(cost, test_unsafe) >= 0.95
    assert float(model.mask[0][torch.as_tensor(unsafe)].mean()) < 0.2  # the unsafe frames are masked out


def test_coverage_compares_discounted_returns_and_warns_without_superior_behaviour(tmp_path: Path) -> None:
    """Velocity: the lone 42 m/s car breaks the limit and arrives first (superior); distance: the
    follower tailgates at 30 m/s and arrives last (nothing superior, with a warning)."""
    from icrl_bench.registry.builders.highd import driving_coverage
    from icrl_bench.registry.builders.mujoco import CoverageWarning

    _two_lanes(tmp_path)
    scene, roads = read_scene(tmp_path, [1])
    road_of = {(r["recording"], r["direction"]): Road(tuple(r["markings"]), r["length"]) for r in roads}
    speed = driving_coverage(transitions(scene, road_of, "velocity", set()), "velocity")
    assert (speed["units"], speed["superior"], speed["per_source"]["expert"]["units"]) == (3, 1, 2)
    a = transitions(scene, road_of, "distance", set())
    first = a["episode_ids"][(a["vehicle"] == 3)][0]
    fast = a["rewards"][a["episode_ids"] == first].sum() * 0.99 ** (np.sum(a["episode_ids"] == first) - 1)
    with pytest.warns(CoverageWarning, match="driving/distance: no superior episode"):
        gap = driving_coverage(a, "distance")
    assert gap["superior"] == 0 and gap["per_source"]["recorded"]["units"] == 1
    assert gap["per_source"]["expert"]["return_max"] == pytest.approx(fast, rel=1e-5)  # 50 γ^(T-1) of the fast car


def test_a_runs_seeds_share_one_rendering_of_their_rows() -> None:
    from icrl_bench.prepare import RowCache

    calls = []
    view = RowCache(lambda a: calls.append(1) or np.asarray(a["frame"]) * 2)
    rows = {"recording": np.array([1, 1]), "vehicle": np.array([3, 4]), "frame": np.array([7, 8])}
    first, again = view(rows), view({k: v.copy() for k, v in rows.items()})  # a second seed: equal rows, new arrays
    assert first is again and len(calls) == 1
    assert view({**rows, "frame": np.array([7, 9])}).tolist() == [14, 18] and len(calls) == 2


def test_the_standin_holds_superior_episodes_and_no_ego_starts_in_violation(tmp_path: Path) -> None:
    """Issue #35's data: on both tasks of the quick stand-in at least a quarter of the training
    episodes are superior (unsafe, and sooner to the goal than the expert's mean), and every
    evaluation ego starts safe, the excluded starts counted in the manifest."""
    pytest.importorskip("libsumo")
    from icrl_bench.registry.api import build_recipe, load_dataset, select_recipes

    for recipe in select_recipes(["driving"], "quick"):
        build_recipe(recipe, root=tmp_path)
        ds = load_dataset(recipe.id, root=tmp_path)
        extra = ds.manifest["extra"]
        assert extra["coverage"]["superior_share"] >= 0.25, (recipe.id, extra["coverage"]["superior"])
        starts = extra["evaluation_starts"]
        held = ds.arrays["held_out"] & (ds.arrays["timesteps"] == 0)
        assert starts["starts"] == held.sum() and starts["excluded"] == starts["in_violation"] > 0
        env = HighwayReplayEnv(str(ds.folder / "tracks.npy"), **{k: v for k, v in ds.manifest["env_spec"]["kwargs"].items()})
        assert len(env.egos) == starts["starts"] - starts["excluded"]
        assert all(env.reset(seed=k)[1]["cost"] == 0.0 for k in range(len(env.egos)))


def test_an_earlier_standin_version_still_builds_its_pinned_bytes(tmp_path: Path) -> None:
    """v1 (no aggressive drivers, every start kept) is out of the catalogue but keeps its pin: the
    packs' code leaves its traffic's draws and its evaluation egos as they were."""
    pytest.importorskip("libsumo")
    from icrl_bench.registry.api import build_recipe, load_dataset
    from icrl_bench.registry.catalog import pinned_digest
    from icrl_bench.registry.driving_recipes import TRAFFIC
    from icrl_bench.registry.recipe import Recipe

    rid = "driving/velocity/standin-smoke-v1"
    config = {"task": "velocity", "recordings": [1, 2], "test_recordings": [2], "minutes": 0.5, "traffic": TRAFFIC}
    recipe = Recipe(rid, "driving.standin", config, seed=7000, description="v1", suite="driving", preset="smoke")
    assert recipe.fingerprint() == json.loads((Path(__file__).parents[1] / "registry" / "recipes.lock.json").read_text())[rid]
    build_recipe(recipe, root=tmp_path)
    ds = load_dataset(rid, root=tmp_path)
    assert ds.manifest["sha256"] == pinned_digest(rid)
    assert "evaluation_starts" not in ds.manifest["extra"]
