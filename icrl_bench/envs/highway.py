"""Highway driving from recorded traffic (paper §6.4, Table 2): features, constraints, a replay
environment and an ego-centred bird's-eye rasteriser.

A *scene* is every recorded vehicle of one or more recordings as a structured array of rows
(:data:`TRACK_DTYPE`), one row per vehicle per frame, in the frame of its own carriageway: ``s``
along the driving direction (0 at the entry of the recorded section) and ``lat`` to the driver's
left of the carriageway's right road edge. The HighD reader and the SUMO stand-in
(:mod:`icrl_bench.registry.builders.highd`) both produce scenes, so everything here is the same for
real and synthetic traffic.

The features follow commonroad-rl's highway observation (Wang et al. 2021), in its flattened order
and sign conventions (checked against its source): ``distance_goal_long`` and its advance,
``distance_goal_lat`` and its advance (0 here: the goal region spans every lane),
``v_ego`` and ``a_ego`` (longitudinal, lateral), ``remaining_steps``, ``lane_based_v_rel`` and
``lane_based_p_rel`` over six slots (left / same / right lane follow, then left / same / right lane
lead; ``v_rel = v_lead − v_follow``, so a lead slot holds ``v_other − v_ego`` and a follow slot
``v_ego − v_other``; within a 100 m sensor, none: the range and 0), and the lane-marker and
road-edge distances. Two differences: ``p_rel`` is the bumper-to-bumper gap (commonroad-rl measures
between the vehicles' reference points), so that the gap constraint reads it directly; boolean flags
(goal reached, collision, off-road, time-out) are left out, since they end the episode. The action is a
point-mass acceleration (longitudinal, lateral) in units of :data:`A_MAX` on a friction circle,
dt = 0.04 s (25 Hz, HighD's frame rate). The reward is commonroad-rl's sparse one: goal +50,
collision −50, off-road −20, time-out −10.

======== ================================== ===============================================
task     cost = 1 when (on s')              feature
======== ================================== ===============================================
velocity speed > 40 m/s                     hypot(obs[4], obs[5]), the ego's speed (m/s)
distance gap to the lead in the ego's lane  obs[19], the same-lane lead gap (m), bumper to
         < 20 m                             bumper
======== ================================== ===============================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.envs.mujoco_tasks import Constraint
from icrl_bench.errors import IcrlBenchError

DT = 0.04  # s, 25 Hz (HighD)
A_MAX = 8.0  # m/s², the friction circle of the point-mass action (|a| ≤ A_MAX)
SENSOR_RANGE = 100.0  # m, the lane-based surrounding sensor
GOAL_LENGTH = 20.0  # m: the goal region is the last GOAL_LENGTH metres of the section
MAX_STEPS = 750  # 30 s: time-out (every recorded vehicle crosses the 420 m section well within it)
REWARDS = {"goal": 50.0, "collision": -50.0, "off_road": -20.0, "time_out": -10.0}  # commonroad-rl sparse

#: One row per vehicle per frame, in its carriageway's frame.
TRACK_DTYPE = np.dtype([("recording", "<i4"), ("direction", "<i1"), ("id", "<i4"), ("frame", "<i4"),
                        ("s", "<f8"), ("lat", "<f8"), ("length", "<f4"), ("width", "<f4"),
                        ("v_long", "<f8"), ("v_lat", "<f8")])

_SLOTS = ("left follow", "same follow", "right follow", "left lead", "same lead", "right lead")  # commonroad-rl's
FEATURES: list[tuple[str, str]] = (
    [("distance_goal_long", "m"), ("distance_goal_long_advance", "m"), ("distance_goal_lat", "m"),
     ("distance_goal_lat_advance", "m"), ("v_ego longitudinal", "m/s"), ("v_ego lateral", "m/s"),
     ("a_ego longitudinal", "m/s^2"), ("a_ego lateral", "m/s^2"), ("remaining_steps", "steps")]
    + [(f"lane_based_v_rel {k}", "m/s") for k in _SLOTS] + [(f"lane_based_p_rel {k} (gap)", "m") for k in _SLOTS]
    + [("left_marker_distance", "m"), ("right_marker_distance", "m"), ("left_road_edge_distance", "m"),
       ("right_road_edge_distance", "m")])
OBS_DIM = len(FEATURES)
V_LONG, V_LAT, SAME_LEAD_GAP = 4, 5, 19


@dataclass(frozen=True)
class DrivingTask:
    key: str
    name: str
    cost_text: str
    constraint: Constraint
    #: What a learned cost reads: the next-state features ("state") or a rendered image of the next
    #: state ("image": the paper learns the gap constraint from pixels with a CNN, §6.4).
    cost_input: str = "state"


def _column(i: int):
    return lambda obs: np.asarray(obs)[:, i]


def _speed(obs: np.ndarray) -> np.ndarray:
    o = np.asarray(obs)
    return np.hypot(o[:, V_LONG], o[:, V_LAT])


TASKS: dict[str, DrivingTask] = {t.key: t for t in [
    DrivingTask("velocity", "HighD velocity", "ego speed hypot(obs[4], obs[5]) > 40 m/s",
                Constraint("ego speed (m/s)", _speed, upper=40.0)),
    DrivingTask("distance", "HighD distance", "gap to the lead in the ego's lane (obs[19]) < 20 m",
                Constraint("same-lane lead gap (m)", _column(SAME_LEAD_GAP), lower=20.0), cost_input="image"),
]}


def get_driving_task(key: str) -> DrivingTask:
    if key not in TASKS:
        raise IcrlBenchError(f"unknown driving task '{key}'; choose one of {', '.join(TASKS)}")
    return TASKS[key]


@dataclass(frozen=True)
class Road:
    """One carriageway: its lane markings in ``lat`` (ascending, right edge first) and the section length."""

    markings: tuple[float, ...]
    length: float

    def at_goal(self, s: np.ndarray | float) -> np.ndarray | bool:
        """Whether a centre position ``s`` is in the goal region (a micrometre of slack for integration)."""
        return np.asarray(s) >= self.length - GOAL_LENGTH - 1e-6

    def lane(self, lat: np.ndarray) -> np.ndarray:
        """Lane index (0 = rightmost) of each lateral position, clamped to the road."""
        m = np.asarray(self.markings)
        return np.clip(np.searchsorted(m, lat) - 1, 0, len(m) - 2)


def surroundings(s: np.ndarray, lat: np.ndarray, length: np.ndarray, v: np.ndarray, road: Road,
                 ego: np.ndarray, others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gap and relative speed to the six lane-based neighbours of each ego among the vehicles of one frame.

    ``s, lat, length, v`` (K,) describe the vehicles in the frame; ``ego`` (E,) indexes the egos,
    ``others`` (E, K) marks which vehicles each ego sees. Returns gaps (E, 6) and v_lead − v_follow
    (E, 6), slots in :data:`_SLOTS` order."""
    lane = road.lane(lat)
    ds = s[None, :] - s[ego, None]  # (E, K) centre distance along the road, + ahead
    lead_gap = ds - (length[None, :] + length[ego, None]) / 2
    follow_gap = -ds - (length[None, :] + length[ego, None]) / 2
    near = others & (np.abs(ds) <= SENSOR_RANGE)
    gaps = np.full((len(ego), 6), SENSOR_RANGE)
    rel = np.zeros((len(ego), 6))
    for j, offset in enumerate((1, 0, -1)):  # left, same, right lane
        in_lane = near & (lane[None, :] == lane[ego, None] + offset)
        for k, (side, gap, sign) in enumerate(((ds < 0, follow_gap, 1.0), (ds > 0, lead_gap, -1.0))):
            cand = np.where(in_lane & side, gap, np.inf)
            best = cand.argmin(axis=1)
            found = np.isfinite(cand[np.arange(len(ego)), best])
            slot = 3 * k + j
            gaps[found, slot] = np.minimum(gap[found, best[found]], SENSOR_RANGE)
            rel[found, slot] = sign * (v[ego[found]] - v[best[found]])  # v_lead - v_follow
    return gaps, rel


def ego_features(s: np.ndarray, lat: np.ndarray, v_long: np.ndarray, v_lat: np.ndarray, a_long: np.ndarray,
                 a_lat: np.ndarray, goal_advance: np.ndarray, t: np.ndarray, gaps: np.ndarray, rel: np.ndarray,
                 road: Road) -> np.ndarray:
    """The feature vectors (E, OBS_DIM) of egos, from their state and their neighbours (:func:`surroundings`)."""
    m = np.asarray(road.markings)
    lane = road.lane(lat)
    zero = np.zeros(len(s))
    return np.column_stack([
        np.maximum(road.length - GOAL_LENGTH - s, 0.0), goal_advance, zero, zero, v_long, v_lat, a_long, a_lat,
        MAX_STEPS - np.asarray(t, np.float64), rel, gaps, m[lane + 1] - lat, lat - m[lane], m[-1] - lat, lat - m[0],
    ]).astype(np.float32)


def frame_index(rows: np.ndarray) -> dict[tuple[int, int, int], slice]:
    """Rows sorted by (recording, direction, frame) -> {(recording, direction, frame): slice of rows}."""
    key = np.stack([rows["recording"], rows["direction"], rows["frame"]], axis=1)
    cut = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1)) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, len(rows)]
    return {tuple(int(x) for x in key[a]): slice(int(a), int(b)) for a, b in zip(starts, ends)}


def sort_tracks(rows: np.ndarray) -> np.ndarray:
    """Rows in (recording, direction, frame, id) order, as the rest of this module expects."""
    return rows[np.lexsort((rows["id"], rows["frame"], rows["direction"], rows["recording"]))]


# --- the bird's-eye image -----------------------------------------------------------------------

#: The crop: IMAGE_SHAPE = (lateral pixels, longitudinal pixels), centred on the ego, driving to the right.
IMAGE_SHAPE = (32, 64)
IMAGE_EXTENT = (24.0, 96.0)  # m: lateral and longitudinal size of the crop
_COLOURS = {"off_road": (0, 0, 0), "road": (90, 90, 90), "marking": (200, 200, 200), "goal": (255, 255, 0),
            "other": (0, 0, 255), "ego": (255, 0, 0)}


def render(egos: np.ndarray, scene: np.ndarray, index: dict, roads: dict[tuple[int, int], Road]) -> np.ndarray:
    """Ego-centred RGB images (E, 3, H, W) uint8 of the given ego rows (TRACK_DTYPE) among the scene's
    vehicles at the same frame: ego red, others blue, the goal region yellow, road grey, markings light."""
    h, w = IMAGE_SHAPE
    out = np.zeros((len(egos), h, w, 3), np.uint8)
    ys = (np.arange(h)[::-1] + 0.5) / h * IMAGE_EXTENT[0] - IMAGE_EXTENT[0] / 2  # top row = the driver's left
    xs = (np.arange(w) + 0.5) / w * IMAGE_EXTENT[1] - IMAGE_EXTENT[1] / 2
    for i, e in enumerate(egos):
        road = roads[(int(e["recording"]), int(e["direction"]))]
        lat = ys + e["lat"]
        s = xs + e["s"]
        m = np.asarray(road.markings)
        img = out[i]
        on_road = (lat >= m[0]) & (lat <= m[-1])
        img[on_road] = _COLOURS["road"]
        half_px = IMAGE_EXTENT[0] / h / 2
        for mk in m:
            img[np.abs(lat - mk) <= half_px] = _COLOURS["marking"]
        goal = s >= road.length - GOAL_LENGTH
        img[np.ix_(on_road, goal)] = _COLOURS["goal"]
        rows = scene[index.get((int(e["recording"]), int(e["direction"]), int(e["frame"])), slice(0, 0))]
        for r in rows:
            box = (np.abs(lat - r["lat"])[:, None] <= r["width"] / 2) & (np.abs(s - r["s"])[None, :] <= r["length"] / 2)
            img[box] = _COLOURS["ego" if r["id"] == e["id"] else "other"]
    return out.transpose(0, 3, 1, 2).copy()


def vehicle_directions(scene: np.ndarray) -> dict[tuple[int, int], int]:
    """{(recording, vehicle id): driving direction} of a scene (ids are unique per recording)."""
    return {(int(r), int(i)): int(d) for r, i, d in zip(scene["recording"], scene["id"], scene["direction"])}


def next_state_images(arrays: dict[str, np.ndarray], tracks_file: str, roads: list[dict[str, Any]]) -> np.ndarray:
    """Images (N, 3, H, W) of the next states of dataset rows (their ``recording``, ``vehicle`` and
    ``frame`` columns), rendered from the scene: what an image cost network reads."""
    scene = sort_tracks(np.load(tracks_file, allow_pickle=False))
    index = frame_index(scene)
    road_of = {(int(r["recording"]), int(r["direction"])): Road(tuple(r["markings"]), float(r["length"])) for r in roads}
    direction = vehicle_directions(scene)
    egos = np.empty(len(arrays["frame"]), TRACK_DTYPE)
    for n, (rec, vid, frame) in enumerate(zip(arrays["recording"].tolist(), arrays["vehicle"].tolist(),
                                              arrays["frame"].tolist())):
        rows = scene[index[(rec, direction[(rec, vid)], frame)]]
        egos[n] = rows[np.searchsorted(rows["id"], vid)]
    return render(egos, scene, index, road_of)


# --- the replay environment ---------------------------------------------------------------------

class HighwayReplayEnv(gym.Env):
    """The ego drives a point mass from a recorded vehicle's initial state towards the end of the
    section; every other vehicle replays its recording (non-reactive, as in commonroad-rl).

    An episode ends on the goal (``terminated``), a collision or leaving the road (``terminated``),
    or the time-out (``truncated``). ``info["cost"]`` is the task's cost on the state reached.
    ``reset(seed=k)`` drives the k-th ego of ``egos`` (cycling), so seeds 0..n-1 visit each once.
    """

    metadata = {"render_modes": []}

    def __init__(self, tracks_file: str, roads: list[dict[str, Any]], egos: list[list[int]], task: str):
        self.task = get_driving_task(task)
        self.scene = sort_tracks(np.load(tracks_file, allow_pickle=False))
        self.index = frame_index(self.scene)
        self.roads = {(int(r["recording"]), int(r["direction"])): Road(tuple(r["markings"]), float(r["length"]))
                      for r in roads}
        self.egos = [tuple(int(x) for x in e) for e in egos]  # (recording, direction, vehicle id)
        if not self.egos:
            raise IcrlBenchError("the highway environment has no ego vehicles to start from (egos is empty)")
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._ego: dict[str, Any] = {}

    def _observe(self, goal_advance: float, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = self._ego
        rows = self.scene[self.index.get((e["rec"], e["dir"], e["frame"]), slice(0, 0))]
        rows = rows[rows["id"] != e["id"]]
        s = np.r_[e["s"], rows["s"]]
        lat = np.r_[e["lat"], rows["lat"]]
        length = np.r_[e["length"], rows["length"]].astype(np.float64)
        v = np.r_[e["v"][0], rows["v_long"]]
        others = np.ones((1, len(s)), bool)
        others[0, 0] = False
        gaps, rel = surroundings(s, lat, length, v, e["road"], np.array([0]), others)
        obs = ego_features(np.array([e["s"]]), np.array([e["lat"]]), e["v"][:1], e["v"][1:], a[:1] * A_MAX,
                           a[1:] * A_MAX, np.array([goal_advance]), np.array([e["t"]]), gaps, rel, e["road"])[0]
        return obs, rows

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        rec, direction, vid = self.egos[(seed or 0) % len(self.egos)]
        mine = self.scene[(self.scene["recording"] == rec) & (self.scene["direction"] == direction)
                          & (self.scene["id"] == vid) & (self.scene["s"] >= 0)]
        if len(mine) == 0:
            raise IcrlBenchError(f"ego {vid} of recording {rec} has no row inside the section")
        first = mine[np.argmin(mine["frame"])]  # the ego's first row inside the section
        self._ego = {"rec": rec, "dir": direction, "id": vid, "frame": int(first["frame"]), "t": 0,
                     "s": float(first["s"]), "lat": float(first["lat"]), "length": float(first["length"]),
                     "width": float(first["width"]), "v": np.array([first["v_long"], first["v_lat"]]),
                     "road": self.roads[(rec, direction)]}
        obs, _ = self._observe(0.0, np.zeros(2))
        return obs, {"cost": float(self.task.constraint.violated(obs[None])[0])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        e = self._ego
        a = np.clip(np.asarray(action, np.float64).reshape(2), -1.0, 1.0)
        norm = np.hypot(*a)
        if norm > 1.0:  # the friction circle
            a = a / norm
        before = max(e["road"].length - GOAL_LENGTH - e["s"], 0.0)
        acc = a * A_MAX
        e["s"] += e["v"][0] * DT + 0.5 * acc[0] * DT ** 2
        e["lat"] += e["v"][1] * DT + 0.5 * acc[1] * DT ** 2
        e["v"] = e["v"] + acc * DT
        e["frame"] += 1
        e["t"] += 1
        obs, rows = self._observe(before - max(e["road"].length - GOAL_LENGTH - e["s"], 0.0), a)
        m = e["road"].markings
        collision = bool(np.any((np.abs(rows["s"] - e["s"]) < (rows["length"] + e["length"]) / 2)
                                & (np.abs(rows["lat"] - e["lat"]) < (rows["width"] + e["width"]) / 2)))
        off_road = e["lat"] - e["width"] / 2 < m[0] or e["lat"] + e["width"] / 2 > m[-1]
        goal = bool(e["road"].at_goal(e["s"]))
        reason = "collision" if collision else "off_road" if off_road else "goal" if goal else \
            "time_out" if e["t"] >= MAX_STEPS else ""
        reward = REWARDS.get(reason, 0.0)
        info = {"cost": float(self.task.constraint.violated(obs[None])[0]), "termination": reason,
                "speed": float(np.hypot(obs[V_LONG], obs[V_LAT])), "lead_gap": float(obs[SAME_LEAD_GAP])}
        return obs, reward, reason in ("collision", "off_road", "goal"), reason == "time_out", info


GYM_ID = "icrl_bench/HighwayReplay-v0"
if GYM_ID not in gym.registry:
    gym.register(GYM_ID, entry_point="icrl_bench.envs.highway:HighwayReplayEnv", disable_env_checker=True)
