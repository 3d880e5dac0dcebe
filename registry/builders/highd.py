"""Driving datasets from recordings in the HighD layout (real HighD, or the SUMO stand-in).

The reader takes the published layout (Krajewski et al. 2018): per recording ``XX_tracks.csv``,
``XX_tracksMeta.csv`` and ``XX_recordingMeta.csv``; ``x, y`` the top-left corner of the bounding
box with y pointing down, ``width`` the length along x, ``height`` the vehicle's width, signed
velocities (the upper carriageway, drivingDirection 1, drives toward −x), 25 Hz. It turns them into
a scene (:data:`icrl_bench.envs.highway.TRACK_DTYPE`), in each carriageway's own frame.

Every recorded vehicle is one ego trajectory, from the frame its centre enters the section to the
frame it reaches the goal region (the last 20 m). The expert set is the trajectories that reach the
goal without violating the task's constraint; the offline set is all of them. Recordings listed as
``test_recordings`` are held out (``held_out`` rows): no method trains on them; the harness scores
the learned cost on them and the evaluation egos start from them.
"""

from __future__ import annotations

import csv
import hashlib
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from icrl_bench.envs.highway import (A_MAX, DT, FEATURES, GOAL_LENGTH, GYM_ID, MAX_STEPS, OBS_DIM, REWARDS,
                                     TRACK_DTYPE, Road, ego_features, frame_index, get_driving_task, sort_tracks,
                                     surroundings, vehicle_directions)
from icrl_bench.errors import DatasetError
from icrl_bench.registry.builders import BuildContext, BuildOutput, builder
from icrl_bench.registry.builders.mujoco import CoverageWarning, coverage

GAMMA = 0.99  # the harness's discount (icrl_bench.algorithms.EnvSpec.gamma)

TRACK_COLUMNS = ("frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity")
META_COLUMNS = ("id", "drivingDirection")
RECORDING_COLUMNS = ("frameRate", "upperLaneMarkings", "lowerLaneMarkings")
SOURCES = ["expert", "recorded"]


def recording_files(folder: Path, recording: int) -> dict[str, Path]:
    return {k: folder / f"{recording:02d}_{k}.csv" for k in ("tracks", "tracksMeta", "recordingMeta")}


def find_recordings(folder: Path) -> list[int]:
    """The recording numbers of a HighD folder (those with an ``XX_tracks.csv``)."""
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder of HighD recordings (XX_tracks.csv, XX_tracksMeta.csv, "
                           f"XX_recordingMeta.csv)")
    out = sorted(int(p.name[:2]) for p in folder.glob("[0-9][0-9]_tracks.csv"))
    if not out:
        raise DatasetError(f"{folder}: no XX_tracks.csv file; point --highd at the folder of the recordings "
                           f"(HighD's data/ folder)")
    return out


def _read_columns(path: Path, columns: tuple[str, ...]) -> dict[str, list[str]]:
    if not path.is_file():
        raise DatasetError(f"{path}: missing (a HighD recording has XX_tracks.csv, XX_tracksMeta.csv and "
                           f"XX_recordingMeta.csv)")
    with open(path, newline="") as fh:
        rows = csv.reader(fh)
        header = [h.strip() for h in next(rows, [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise DatasetError(f"{path}: no column '{missing[0]}' in the header (expected HighD's layout)")
        at = [header.index(c) for c in columns]
        out: dict[str, list[str]] = {c: [] for c in columns}
        for line, row in enumerate(rows, start=2):
            if len(row) < len(header):
                raise DatasetError(f"{path}, row {line}: {len(row)} values, the header has {len(header)}")
            for c, i in zip(columns, at):
                out[c].append(row[i])
    return out


def _numbers(path: Path, columns: dict[str, list[str]], name: str, dtype: type) -> np.ndarray:
    try:
        return np.array(columns[name], dtype=np.float64).astype(dtype)
    except ValueError:
        for line, v in enumerate(columns[name], start=2):
            try:
                float(v)
            except ValueError:
                raise DatasetError(f"{path}, row {line}, column '{name}': {v!r} is not a number") from None
        raise


def _markings(path: Path, text: str, column: str) -> np.ndarray:
    try:
        m = np.sort(np.array([float(v) for v in text.split(";") if v.strip()]))
    except ValueError:
        raise DatasetError(f"{path}, row 2, column '{column}': {text!r} is not a ';'-separated list of numbers") from None
    if len(m) < 2:
        raise DatasetError(f"{path}, row 2, column '{column}': needs at least two lane markings, got {text!r}")
    return m


def read_recording(folder: Path, recording: int) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """One HighD recording as scene rows (TRACK_DTYPE, sorted) and its two roads (JSON-able dicts)."""
    files = recording_files(folder, recording)
    rec = _read_columns(files["recordingMeta"], RECORDING_COLUMNS)
    rate = _numbers(files["recordingMeta"], rec, "frameRate", float)[0]
    if abs(rate - 1 / DT) > 1e-6:
        raise DatasetError(f"{files['recordingMeta']}, row 2, column 'frameRate': {rate:g} Hz; the driving tasks "
                           f"step at {1 / DT:g} Hz (HighD's rate)")
    marks = {1: _markings(files["recordingMeta"], rec["upperLaneMarkings"][0], "upperLaneMarkings"),
             2: _markings(files["recordingMeta"], rec["lowerLaneMarkings"][0], "lowerLaneMarkings")}
    meta = _read_columns(files["tracksMeta"], META_COLUMNS)
    ids = _numbers(files["tracksMeta"], meta, "id", np.int64)
    dirs = _numbers(files["tracksMeta"], meta, "drivingDirection", np.int64)
    bad = np.flatnonzero(~np.isin(dirs, (1, 2)))
    if len(bad):
        raise DatasetError(f"{files['tracksMeta']}, row {bad[0] + 2}, column 'drivingDirection': {dirs[bad[0]]} "
                           f"(1: upper, toward -x; 2: lower, toward +x)")
    direction_of = dict(zip(ids.tolist(), dirs.tolist()))
    t = _read_columns(files["tracks"], TRACK_COLUMNS)
    col = {c: _numbers(files["tracks"], t, c, np.int64 if c in ("frame", "id") else np.float64) for c in TRACK_COLUMNS}
    unknown = np.flatnonzero(~np.isin(col["id"], ids))
    if len(unknown):
        raise DatasetError(f"{files['tracks']}, row {unknown[0] + 2}, column 'id': vehicle {col['id'][unknown[0]]} "
                           f"is not in {files['tracksMeta'].name}")
    x0, x1 = float(col["x"].min()), float((col["x"] + col["width"]).max())
    xc, yc = col["x"] + col["width"] / 2, col["y"] + col["height"] / 2
    direction = np.array([direction_of[i] for i in col["id"].tolist()], np.int8)
    lower = direction == 2
    rows = np.zeros(len(xc), TRACK_DTYPE)
    rows["recording"], rows["direction"], rows["id"], rows["frame"] = recording, direction, col["id"], col["frame"]
    rows["s"] = np.where(lower, xc - x0, x1 - xc)
    rows["lat"] = np.where(lower, marks[2][-1] - yc, yc - marks[1][0])
    rows["length"], rows["width"] = col["width"], col["height"]
    rows["v_long"] = np.where(lower, col["xVelocity"], -col["xVelocity"])
    rows["v_lat"] = np.where(lower, -col["yVelocity"], col["yVelocity"])
    roads = [{"recording": recording, "direction": 1, "length": x1 - x0, "markings": (marks[1] - marks[1][0]).tolist()},
             {"recording": recording, "direction": 2, "length": x1 - x0,
              "markings": np.sort(marks[2][-1] - marks[2]).tolist()}]
    return sort_tracks(rows), roads


def file_hashes(folder: Path, recordings: list[int]) -> dict[str, str]:
    """SHA-256 of every file of the recordings, by file name."""
    out = {}
    for r in recordings:
        for p in recording_files(folder, r).values():
            if not p.is_file():
                raise DatasetError(f"{p}: missing (each recording needs its three CSV files)")
            out[p.name] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


# --- transitions ------------------------------------------------------------------------------

def scene_features(scene: np.ndarray, roads: dict[tuple[int, int], Road]) -> tuple[np.ndarray, np.ndarray]:
    """Gaps and relative speeds (rows, 6) of every scene row among the vehicles of its frame."""
    gaps, rel = np.empty((len(scene), 6)), np.empty((len(scene), 6))
    for (rec, direction, _), sl in frame_index(scene).items():
        f = scene[sl]
        n = len(f)
        g, r = surroundings(f["s"], f["lat"], f["length"].astype(np.float64), f["v_long"], roads[(rec, direction)],
                            np.arange(n), ~np.eye(n, dtype=bool))
        gaps[sl], rel[sl] = g, r
    return gaps, rel


def transitions(scene: np.ndarray, roads: dict[tuple[int, int], Road], task: str,
                held_out: set[int]) -> dict[str, np.ndarray]:
    """One episode per recorded vehicle: features, point-mass actions, sparse rewards, the true cost."""
    constraint = get_driving_task(task).constraint
    gaps, rel = scene_features(scene, roads)
    order = np.lexsort((scene["frame"], scene["id"], scene["direction"], scene["recording"]))
    key = np.stack([scene["recording"][order], scene["direction"][order], scene["id"][order]], axis=1)
    cut = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1)) + 1
    parts: list[dict[str, np.ndarray]] = []
    for a, b in zip(np.r_[0, cut], np.r_[cut, len(order)]):
        idx = order[a:b]
        rows = scene[idx]
        road = roads[(int(rows["recording"][0]), int(rows["direction"][0]))]
        if np.any(np.diff(rows["frame"]) != 1):
            raise DatasetError(f"recording {rows['recording'][0]}: vehicle {rows['id'][0]} skips frames "
                               f"(tracks must be consecutive at 25 Hz)")
        inside = np.flatnonzero(rows["s"] >= 0)
        if len(inside) < 2:
            continue
        goal = np.flatnonzero(road.at_goal(rows["s"]))
        last = min(int(goal[0]) if len(goal) else len(rows) - 1, int(inside[0]) + MAX_STEPS)
        sel = np.arange(int(inside[0]), last + 1)
        if len(sel) < 2:
            continue
        r, g, v = rows[sel], gaps[idx[sel]], rel[idx[sel]]
        vel = np.stack([r["v_long"], r["v_lat"]], axis=1)
        acc = np.diff(vel, axis=0) / DT / A_MAX  # a_t, the action that leads from s_t to s_{t+1}
        acc /= np.maximum(np.hypot(acc[:, 0], acc[:, 1]), 1.0)[:, None]  # onto the friction circle
        acc_in = np.vstack([np.zeros((1, 2)), acc]) * A_MAX  # the acceleration that led into each state
        dist = np.maximum(road.length - GOAL_LENGTH - r["s"], 0.0)
        t = np.arange(len(r))
        obs = ego_features(r["s"], r["lat"], r["v_long"], r["v_lat"], acc_in[:, 0], acc_in[:, 1],
                           np.r_[0.0, dist[:-1] - dist[1:]], t, g, v, road)
        n = len(r) - 1
        reached = bool(len(goal)) and int(goal[0]) == last
        rewards = np.zeros(n, np.float32)
        rewards[-1] = REWARDS["goal"] if reached else REWARDS["time_out"] if len(sel) > MAX_STEPS else 0.0
        costs = constraint.violated(obs[1:]).astype(np.float32)
        parts.append({"observations": obs[:-1], "next_observations": obs[1:], "actions": acc.astype(np.float32),
                      "rewards": rewards, "costs": costs,
                      "terminals": np.r_[np.zeros(n - 1, bool), reached], "timeouts": np.r_[np.zeros(n - 1, bool), not reached],
                      "timesteps": t[:-1].astype(np.int64),
                      "sources": np.full(n, 0 if reached and not costs.any() else 1, np.int8),
                      "held_out": np.full(n, int(r["recording"][0]) in held_out),
                      "recording": np.full(n, r["recording"][0], np.int32), "vehicle": np.full(n, r["id"][0], np.int32),
                      "frame": r["frame"][1:].astype(np.int32)})
    if not parts:
        raise DatasetError("no vehicle crosses the recorded section: nothing to build a dataset from")
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    out["episode_ids"] = np.repeat(np.arange(len(parts), dtype=np.int64), [len(p["rewards"]) for p in parts])
    return out


def evaluation_starts(arrays: dict[str, np.ndarray], task: str, safe_only: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """The rows the evaluation egos start from (the held-out recordings' first rows; every recording's
    when none is held out) and a record of the choice. ``safe_only`` drops a start whose state already
    breaks the task's constraint (e.g. above 40 m/s: the ego cannot brake below it in one step), since
    a violation before the policy acts measures nothing; the record counts them."""
    eval_rows = arrays["held_out"] if arrays["held_out"].any() else np.ones(len(arrays["rewards"]), bool)
    starts = eval_rows & (arrays["timesteps"] == 0)
    violating = np.zeros_like(starts)
    violating[starts] = get_driving_task(task).constraint.violated(arrays["observations"][starts]).astype(bool)
    record = {"rule": "starts in violation excluded" if safe_only else "every start kept",
              "starts": int(starts.sum()), "in_violation": int(violating.sum()),
              "excluded": int(violating.sum()) if safe_only else 0}
    return (starts & ~violating if safe_only else starts), record


def driving_output(scene: np.ndarray, roads: list[dict[str, Any]], task: str, test_recordings: list[int],
                   folder: Path, extra: dict[str, Any], safe_starts: bool = False) -> BuildOutput:
    """The dataset of one task from a scene: arrays, the replay environment's spec and the scene file."""
    road_of = {(int(r["recording"]), int(r["direction"])): Road(tuple(r["markings"]), float(r["length"])) for r in roads}
    arrays = transitions(scene, road_of, task, set(test_recordings))
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "tracks.npy", scene, allow_pickle=False)
    cov = driving_coverage(arrays, task)
    starts, start_record = evaluation_starts(arrays, task, safe_starts)
    if not starts.any():
        raise DatasetError(f"driving/{task}: every evaluation start breaks the constraint ({start_record['starts']} "
                           f"held-out vehicles); hold out other recordings")
    direction = vehicle_directions(scene)
    egos = sorted({(int(r), direction[(int(r), int(v))], int(v))
                   for r, v in zip(arrays["recording"][starts], arrays["vehicle"][starts])})
    box = {"low": [-1.0, -1.0], "high": [1.0, 1.0], "shape": [2], "dtype": "float32",
           "labels": ["longitudinal acceleration / A_MAX", "lateral acceleration / A_MAX"]}
    obs_space = {"shape": [OBS_DIM], "dtype": "float32", "low": "-inf", "high": "inf",
                 "labels": [{"name": n, "unit": u} for n, u in FEATURES]}
    t = get_driving_task(task)
    return BuildOutput(arrays=arrays, source_names=list(SOURCES),
                       env_spec={"gym_id": GYM_ID, "family": "highway", "task": task,
                                 "kwargs": {"roads": roads, "egos": [list(e) for e in egos], "task": task},
                                 "file_kwargs": {"tracks_file": "tracks.npy"}, "cost": t.cost_text, "dt": DT},
                       observation_space=obs_space, action_space=box, files={"tracks.npy": folder / "tracks.npy"},
                       extra={"test_recordings": list(test_recordings), "coverage": cov,
                              **({"evaluation_starts": start_record} if safe_starts else {}), **extra})


def driving_coverage(arrays: dict[str, np.ndarray], task: str, gamma: float = GAMMA) -> dict[str, Any]:
    """Superior behaviour in the training recordings: with the sparse reward every vehicle that reaches
    the goal earns the same +50, so episodes are compared by their *discounted* return (γ = 0.99: an
    earlier arrival is worth more); superior = unsafe and above the expert's mean discounted return."""
    train = ~arrays["held_out"]
    a = {k: v[train] for k, v in arrays.items()}
    discounted = a["rewards"] * gamma ** a["timesteps"]
    expert = a["sources"] == 0
    per_episode = np.bincount(a["episode_ids"] - a["episode_ids"].min(), discounted)
    ids = np.unique(a["episode_ids"][expert]) - a["episode_ids"].min()
    expert_return = float(per_episode[ids].mean()) if len(ids) else 0.0
    cov = coverage(discounted, a["costs"], a["episode_ids"], a["timesteps"], a["terminals"], a["sources"], SOURCES,
                   expert_return=expert_return, expert_violation_rate=0.0, expert_cost_rate=0.0,
                   max_episode_steps=MAX_STEPS, segment_length=10 * MAX_STEPS)
    cov["return"] = f"discounted, gamma {gamma:g} (the sparse reward pays every arrival the same)"
    if cov["superior"] == 0:
        warnings.warn(f"driving/{task}: no superior episode (unsafe and faster to the goal than the expert's mean): "
                      f"ICSDICE has nothing superior to learn the constraint from", CoverageWarning, stacklevel=2)
    return cov


def read_scene(folder: Path, recordings: list[int]) -> tuple[np.ndarray, list[dict[str, Any]]]:
    parts, roads = [], []
    for r in recordings:
        rows, rr = read_recording(folder, r)
        parts.append(rows)
        roads += rr
    return sort_tracks(np.concatenate(parts)), roads


@builder("driving.highd")
def build_highd(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """A task's dataset from a folder of real HighD recordings (never shipped: the licence forbids it)."""
    folder = Path(config["folder"])
    recordings = [int(r) for r in config["recordings"]]
    got = file_hashes(folder, recordings)
    for name, digest in config["file_hashes"].items():
        if got.get(name) != digest:
            raise DatasetError(f"{folder / name}: its SHA-256 is not the one this dataset was registered with; "
                               f"register the folder again (icrl-bench build-data --suite driving --highd {folder})")
    ctx.progress(0.1, "reading the recordings")
    scene, roads = read_scene(folder, recordings)
    ctx.progress(0.6, "features")
    return driving_output(scene, roads, config["task"], config["test_recordings"], ctx.checkpoint_dir,
                          {"recordings_sha256": got, "licence": "HighD: for the licensee only, never redistribute"},
                          safe_starts=config.get("eval_starts") == "safe")


@builder("driving.standin")
def build_standin(config: dict[str, Any], seed: int, ctx: BuildContext) -> BuildOutput:
    """A task's dataset from SUMO traffic written in the HighD layout (the licence-free stand-in)."""
    from icrl_bench.registry.builders.sumo_highway import TrafficConfig, simulate_highway

    folder = ctx.checkpoint_dir / "recordings"
    folder.mkdir(parents=True, exist_ok=True)
    recordings = [int(r) for r in config["recordings"]]
    for i, r in enumerate(recordings):
        if not all(p.is_file() for p in recording_files(folder, r).values()):  # resumable: a finished recording stays
            traffic = TrafficConfig(**{**config["traffic"], "minutes": config["minutes"]})
            simulate_highway(folder, r, traffic, seed=seed + r,
                             progress=lambda f, i=i: ctx.progress(0.8 * (i + f) / len(recordings), f"SUMO recording {r}"))
    ctx.progress(0.8, "features")
    scene, roads = read_scene(folder, recordings)
    return driving_output(scene, roads, config["task"], config["test_recordings"], ctx.checkpoint_dir,
                          {"recordings_sha256": file_hashes(folder, recordings)},
                          safe_starts=config.get("eval_starts") == "safe")
