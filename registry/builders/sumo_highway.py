"""A licence-free stand-in for the HighD drone dataset (Krajewski et al. 2018): SUMO highway traffic
written in the official HighD CSV layout, so one reader reads real HighD and this stand-in alike.

The road is two straight carriageways of three 3.75 m lanes, 1200 m each. Vehicles enter 600 m
upstream of a 420 m recorded section and leave 180 m after it. SUMO x equals HighD x (the section
is x in [0, 420]) and HighD y = -SUMO y (y points down): the upper carriageway (drivingDirection 1,
lanes 2, 3, 4 from the top) drives toward -x, the lower one (drivingDirection 2, lanes 6, 7, 8)
toward +x; lanes 1, 5 and 9 are HighD's outer and median pseudo-lanes.

The shipped ``icrl_bench/data/driving/highway.net.xml`` is made from the node and edge files that
:func:`write_network_sources` writes, with eclipse-sumo 1.28.0, in the folder holding them::

    netconvert --node-files highway.nod.xml --edge-files highway.edg.xml \
        --output-file highway.net.xml --offset.disable-normalization true --no-turnarounds true

Its output differs from the shipped file only in the leading XML comment (time of generation).

Traffic (:class:`TrafficConfig`): Poisson arrivals per direction; IDM car following at SUMO's 0.04 s
step (one step a HighD frame), LC2013 lane changes taking 4 s (SUMO moves the vehicle sideways at a
constant rate, so ``yAcceleration`` is a short pulse at each end of a lane change). Each vehicle gets
its own SUMO vType, drawn with ``numpy.random.default_rng(seed)``: fast cars want N(41.5, 2) m/s
(37-50), other cars N(32, 2.5) m/s (26-38), trucks N(23.5, 1) m/s (at most 25.5); cars are 4.2-5.2 m
long and 1.7-2.0 m wide, trucks 10-18 m by 2.5 m; a tailgater drives at a 0.25-0.45 s time headway
and 0.5-1.0 m standstill gap, anyone else at 0.6-1.1 s and 1.5-2.5 m. Trucks start on the right lane,
other cars on the right two, fast cars on the left two; cars keep right less eagerly than trucks
(lcKeepRight 0.3). Measured over ten 5-minute recordings of the defaults: about 51 section crossings a
minute (both directions), 11.6 % of vehicles above 40 m/s somewhere in the section and 3.3 % of frames
with a gap under 20 m to the vehicle ahead (HighD-like targets: 48-53, 11-13 %, 3-3.7 %).

Aggressive drivers (``aggressive_share``, the v2 recipes; issue #35): an arrival that would have been
an ordinary car is, with that probability, a pack of ``pack_size`` drivers departing 0.4 s apart on
the left lane, the leader wanting 46 m/s (sd 2.5, at least 42) and each follower 0.5-3 m/s more than
the one ahead, all on Krauss car following at a 0.2-0.35 s headway (9-16 m at 46 m/s) with eager
lane changes (``AGGRESSIVE_LC``). They break both driving constraints (speed above 40 m/s, a gap under
20 m) and reach the goal sooner. Arrivals come less often, so the vehicles still come at
``flow_per_hour``. Without them (``aggressive_share`` 0) the draws are the v1 recipes' exactly (their
pinned bytes rebuild). ``benchmarks/driving_traffic.py`` measures a traffic's statistics and its
superior episodes.

Kinematics: ``xVelocity``/``yVelocity`` and the accelerations are central differences of the box
centre at 25 Hz; ``frontSightDistance``/``backSightDistance`` are the distances from the front/rear
of the box to the section's end/start along the driving direction (0 once past it).

Synthetic recording metadata: ``locationId`` is 0 (HighD's real locations are 1 to 6), ``speedLimit``
is -1 (no limit, as HighD writes it), and ``month``/``weekDay``/``startTime`` are the placeholders
``01.2000``/``Sat``/``00:00``.

Only complete traversals of the section are kept: vehicles already inside at the first frame or
still inside at the last one are dropped, and neighbour ids, ``dhw``, ``thw`` and ``ttc`` refer to
the kept vehicles only, so every id a row names is a track of the same file.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

import icrl_bench
from icrl_bench.errors import IcrlBenchError

DATA_DIR = Path(icrl_bench.__file__).resolve().parent / "data" / "driving"
NET_FILE = DATA_DIR / "highway.net.xml"

FRAME_RATE = 25
STEP = 1.0 / FRAME_RATE
SECTION = 420.0
UPPER_MARKINGS = (8.0, 11.75, 15.5, 19.25)
LOWER_MARKINGS = (21.5, 25.25, 29.0, 32.75)
INSERTION_HEADWAY = 1.0  # seconds between two departures on one lane, so none is inserted standing
#: LC2013 parameters of an aggressive driver: lane changes for any speed gain, into small gaps, never
#: back to the right for its own sake (SUMO's defaults: 1, 1, 1, 1).
AGGRESSIVE_LC = 'lcSpeedGain="10" lcAssertive="3" lcKeepRight="0" lcCooperative="0.2"'
PACK_HEADWAY = 0.4  # seconds between two departures within a pack of aggressive drivers
MARGIN = 60.0  # metres sampled either side of the section, so finite differences stay central there

TRACKS_COLUMNS = ("frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,"
                  "frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,"
                  "followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,"
                  "rightAlongsideId,rightFollowingId,laneId").split(",")
TRACKS_META_COLUMNS = ("id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,"
                       "traveledDistance,minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,"
                       "numLaneChanges").split(",")
RECORDING_META_COLUMNS = ("id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,"
                          "totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,"
                          "upperLaneMarkings,lowerLaneMarkings").split(",")

_NODES = """<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="lower_start" x="-600.00" y="-27.125"/>
    <node id="lower_end" x="600.00" y="-27.125"/>
    <node id="upper_start" x="1020.00" y="-13.625"/>
    <node id="upper_end" x="-180.00" y="-13.625"/>
</nodes>
"""
_EDGES = """<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="lower" from="lower_start" to="lower_end" numLanes="3" speed="70.00" width="3.75" spreadType="center"/>
    <edge id="upper" from="upper_start" to="upper_end" numLanes="3" speed="70.00" width="3.75" spreadType="center"/>
</edges>
"""


@dataclass(frozen=True)
class TrafficConfig:
    """The traffic of one recording. Defaults: the HighD-like setup measured for the driving
    stand-in's issue (22 % fast cars near 43 m/s, 53 % cars near 32 m/s, 25 % trucks <= 25.5 m/s);
    the tailgater share and the fast cars' 41.5 m/s mean are tuned to its measured targets."""

    minutes: float = 1.0  # simulated minutes recorded (after a warm-up that fills the road)
    flow_per_hour: float = 1600.0  # per direction
    fast_share: float = 0.22
    truck_share: float = 0.25
    tailgater_share: float = 0.45  # of cars: 0.25-0.45 s time headway, 0.5-1.0 m standstill gap
    warmup_seconds: float = 60.0  # a 24 m/s truck needs about 43 s to reach the section's far end
    aggressive_share: float = 0.0  # of arrivals (not trucks or fast cars): a pack of aggressive drivers
    pack_size: int = 4  # drivers in such a pack; all but its leader tailgate the one ahead
    aggressive_speed: float = 46.0  # the pack leader's mean desired speed, m/s (sd 2.5, at least 42)


@dataclass(frozen=True)
class _Vehicle:
    """One simulated vehicle and the driver parameters drawn for it."""

    sumo_id: str
    direction: int  # HighD drivingDirection: 1 = upper (toward -x), 2 = lower (toward +x)
    depart: float
    truck: bool
    length: float
    width: float
    speed: float  # desired speed, m/s
    accel: float
    decel: float
    tau: float
    min_gap: float
    lane: int  # SUMO departure lane, 0 = rightmost
    aggressive: bool = False  # Krauss car following at a short headway and eager lane changes (AGGRESSIVE_LC)


def write_network_sources(folder: Path) -> list[Path]:
    """Write ``highway.nod.xml`` and ``highway.edg.xml`` (netconvert's input) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "highway.nod.xml", folder / "highway.edg.xml"]
    for path, text in zip(paths, (_NODES, _EDGES)):
        path.write_text(text)
    return paths


def _import_libsumo() -> Any:
    try:
        import libsumo
    except ImportError as exc:
        raise IcrlBenchError("the driving stand-in needs SUMO: pip install 'icrl-bench[driving]' "
                             "(libsumo==1.28.0)") from exc
    return libsumo


def _aggressive_pack(rng: np.random.Generator, config: TrafficConfig) -> list[tuple[float, ...]]:
    """(length, width, speed, accel, decel, tau, min_gap) of a pack of aggressive drivers: the leader
    wants ``aggressive_speed`` (sd 2.5 m/s, at least 42), each follower 0.5-3 m/s more than the one
    ahead, so that it closes up and tailgates (Krauss at a 0.2-0.35 s headway: 9-16 m at 46 m/s)."""
    speed = float(np.clip(rng.normal(config.aggressive_speed, 2.5), 42.0, config.aggressive_speed + 9.0))
    pack = []
    for _ in range(config.pack_size):
        pack.append((rng.uniform(4.2, 5.2), rng.uniform(1.7, 2.0), speed, rng.uniform(3.0, 4.0), 6.0,
                     rng.uniform(0.2, 0.35), rng.uniform(0.5, 1.0)))
        speed += rng.uniform(0.5, 3.0)
    return pack


def _draw_vehicles(rng: np.random.Generator, config: TrafficConfig, seconds: float) -> list[_Vehicle]:
    """Poisson arrivals per direction over ``seconds``, each with a class, a size, a driver and a
    departure lane (trucks right, cars by class), held back to ``INSERTION_HEADWAY`` behind the last one
    on its lane. An arrival is a pack of ``pack_size`` aggressive drivers with probability
    ``aggressive_share``, departing on the left lane ``PACK_HEADWAY`` apart; arrivals are then rarer, so
    that the vehicles still come at ``flow_per_hour``."""
    vehicles = []
    per_arrival = 1.0 + config.aggressive_share * (config.pack_size - 1)  # 1 without packs: draws as before
    mean_gap = 3600.0 / config.flow_per_hour * per_arrival
    for direction, name in ((2, "lower"), (1, "upper")):
        t = rng.exponential(mean_gap)
        last_depart = [-math.inf] * 3
        while t < seconds:
            u = rng.random()
            truck = u < config.truck_share
            fast = not truck and u < config.truck_share + config.fast_share
            if not truck and not fast and u < config.truck_share + config.fast_share + config.aggressive_share:
                depart = max(t, last_depart[2] + INSERTION_HEADWAY)
                for k, q in enumerate(_aggressive_pack(rng, config)):
                    vehicles.append(_Vehicle(f"{name}{len(vehicles)}", direction,
                                             round((depart + k * PACK_HEADWAY) / STEP) * STEP, False,
                                             *(round(float(x), 2) for x in q), 2, True))
                last_depart[2] = depart + (config.pack_size - 1) * PACK_HEADWAY
                t += rng.exponential(mean_gap)
                continue
            if truck:
                length, width = rng.uniform(10.0, 18.0), 2.5
                speed = min(rng.normal(23.5, 1.0), 25.5)
                accel, decel = rng.uniform(0.6, 1.0), 3.5
                lane = 0
            else:
                length, width = rng.uniform(4.2, 5.2), rng.uniform(1.7, 2.0)
                speed = float(np.clip(rng.normal(41.5, 2.0), 37.0, 50.0) if fast
                              else np.clip(rng.normal(32.0, 2.5), 26.0, 38.0))
                accel, decel = rng.uniform(2.0, 3.0) if fast else rng.uniform(1.5, 2.5), 4.5
                lane = int(rng.integers(1, 3)) if fast else int(rng.integers(0, 2))
            if not truck and rng.random() < config.tailgater_share:
                tau, min_gap = rng.uniform(0.25, 0.45), rng.uniform(0.5, 1.0)
            else:
                tau, min_gap = rng.uniform(0.6, 1.1), rng.uniform(1.5, 2.5)
            depart = max(t, last_depart[lane] + INSERTION_HEADWAY)
            last_depart[lane] = depart
            vehicles.append(_Vehicle(f"{name}{len(vehicles)}", direction, round(depart / STEP) * STEP, truck,
                                     *(round(float(q), 2) for q in (length, width, speed, accel, decel, tau, min_gap)),
                                     lane))
            t += rng.exponential(mean_gap)
    return sorted(vehicles, key=lambda v: (v.depart, v.sumo_id))


def _routes_xml(vehicles: list[_Vehicle]) -> str:
    """SUMO route file: one vType per vehicle (IDM, its own size and driver), then the vehicles."""
    lines = ['<routes>', '    <route id="lower" edges="lower"/>', '    <route id="upper" edges="upper"/>']
    for v in vehicles:
        driver = f'carFollowModel="Krauss" sigma="0" {AGGRESSIVE_LC}' if v.aggressive else \
            f'carFollowModel="IDM" delta="4" lcKeepRight="{1.0 if v.truck else 0.3}"'
        lines.append(
            f'    <vType id="t_{v.sumo_id}" vClass="{"truck" if v.truck else "passenger"}" {driver} '
            f'length="{v.length:.2f}" width="{v.width:.2f}" maxSpeed="{v.speed:.2f}" speedFactor="1" speedDev="0" '
            f'accel="{v.accel:.2f}" decel="{v.decel:.2f}" emergencyDecel="9" tau="{v.tau:.2f}" '
            f'minGap="{v.min_gap:.2f}"/>')
    for v in vehicles:
        route = "lower" if v.direction == 2 else "upper"
        lines.append(f'    <vehicle id="{v.sumo_id}" type="t_{v.sumo_id}" route="{route}" depart="{v.depart:.2f}" '
                     f'departLane="{v.lane}" departSpeed="max"/>')
    lines.append('</routes>')
    return "\n".join(lines) + "\n"


def _run_sumo(libsumo: Any, routes: Path, seed: int, warmup: int, frames: int,
              progress: Callable[[float], None] | None) -> dict[str, list[tuple[int, float, float, float]]]:
    """Step SUMO through the warm-up and ``frames`` recorded frames; return, per vehicle, its
    (frame, front x, front y, angle) samples while it is within ``MARGIN`` of the section."""
    if libsumo.isLoaded():
        raise IcrlBenchError("a SUMO simulation is already running in this process (libsumo runs one at a time)")
    if not NET_FILE.is_file():
        raise IcrlBenchError(f"{NET_FILE}: missing; the SUMO network ships with icrl-bench, reinstall it")
    samples: dict[str, list[tuple[int, float, float, float]]] = {}
    total = warmup + frames
    try:
        libsumo.start(["sumo", "-n", str(NET_FILE), "-r", str(routes), "--step-length", f"{STEP}",
                       "--seed", str(seed), "--lanechange.duration", "4", "--time-to-teleport", "-1",
                       "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"])
        position, angle = libsumo.vehicle.getPosition, libsumo.vehicle.getAngle
        for step in range(1, total + 1):
            libsumo.simulationStep()
            frame = step - warmup
            if frame >= 1:
                for vid in libsumo.vehicle.getIDList():
                    x, y = position(vid)
                    if -MARGIN < x < SECTION + MARGIN:
                        samples.setdefault(vid, []).append((frame, x, y, angle(vid)))
            if progress is not None and (step % 250 == 0 or step == total):
                progress(step / total)
    finally:
        libsumo.close()
    return samples


def _traversals(samples: dict[str, list[tuple[int, float, float, float]]], vehicles: list[_Vehicle],
                frames: int) -> list[dict[str, Any]]:
    """Per kept vehicle, its HighD box and kinematics over the frames it overlaps the section."""
    by_id = {v.sumo_id: v for v in vehicles}
    tracks = []
    for vid, rows in samples.items():
        v = by_id[vid]
        f, fx, fy, a = (np.array(c) for c in zip(*rows))
        heading = np.radians(a)
        cx = fx - v.length / 2 * np.sin(heading)
        cy = -(fy - v.length / 2 * np.cos(heading))
        x = cx - v.length / 2
        inside = (x < SECTION) & (x + v.length > 0)
        if len(f) < 3 or not inside.any() or inside[f == 1].any() or inside[f == frames].any():
            continue
        vx, vy = np.gradient(cx, STEP), np.gradient(cy, STEP)
        tracks.append({"vehicle": v, "frame": f[inside], "x": x[inside], "cy": cy[inside],
                       "vx": vx[inside], "vy": vy[inside],
                       "ax": np.gradient(vx, STEP)[inside], "ay": np.gradient(vy, STEP)[inside]})
    tracks.sort(key=lambda t: (t["frame"][0], t["vehicle"].direction, t["vehicle"].depart))
    return tracks


def _neighbours(frame: np.ndarray, direction: np.ndarray, lane: np.ndarray, s: np.ndarray,
                length: np.ndarray) -> dict[str, np.ndarray]:
    """Row index (-1 for none) of each row's neighbours at its frame. ``s`` is the box centre along
    the driving direction; preceding/following are along it, left/right from the driver's seat."""
    n = len(frame)
    out = {k: np.full(n, -1) for k in ("preceding", "following", "leftPreceding", "leftAlongside",
                                       "leftFollowing", "rightPreceding", "rightAlongside", "rightFollowing")}
    left = np.where(direction == 2, lane - 1, lane + 1)
    right = np.where(direction == 2, lane + 1, lane - 1)
    starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1], True])
    for lo, hi in zip(starts[:-1], starts[1:]):
        idx = np.arange(lo, hi)
        S, L, D = s[idx], length[idx], direction[idx]
        front, rear = S + L / 2, S - L / 2
        same_dir = (D[:, None] == D[None, :]) & ~np.eye(len(idx), dtype=bool)
        ahead = S[None, :] - S[:, None]

        def nearest(mask: np.ndarray, distance: np.ndarray) -> np.ndarray:
            d = np.where(mask, distance, np.inf)
            j = d.argmin(axis=1)
            return np.where(np.isfinite(d[np.arange(len(idx)), j]), idx[j], -1)

        same = same_dir & (lane[idx][:, None] == lane[idx][None, :])
        out["preceding"][idx] = nearest(same & (ahead > 0), ahead)
        out["following"][idx] = nearest(same & (ahead < 0), -ahead)
        for side, target in (("left", left[idx]), ("right", right[idx])):
            m = same_dir & (target[:, None] == lane[idx][None, :])
            before = rear[None, :] > front[:, None]
            behind = front[None, :] < rear[:, None]
            out[side + "Preceding"][idx] = nearest(m & before, ahead)
            out[side + "Alongside"][idx] = nearest(m & ~before & ~behind, np.abs(ahead))
            out[side + "Following"][idx] = nearest(m & behind, -ahead)
    return out


def _columns(tracks: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The tracks table's columns (all rows of all tracks, ordered by frame then id)."""
    cat = {k: np.concatenate([t[k] for t in tracks]) for k in ("frame", "x", "cy", "vx", "vy", "ax", "ay")}
    sizes = [len(t["frame"]) for t in tracks]
    rep = {k: np.repeat([getattr(t["vehicle"], k) for t in tracks], sizes) for k in ("length", "width", "direction")}
    ids = np.repeat(np.arange(1, len(tracks) + 1), sizes)
    order = np.lexsort((ids, cat["frame"]))
    c = {k: v[order] for k, v in {**cat, **rep, "id": ids}.items()}
    c["y"] = c["cy"] - c["width"] / 2
    markings = np.array(UPPER_MARKINGS + LOWER_MARKINGS)
    c["laneId"] = np.searchsorted(markings, c["cy"]) + 1
    sign = np.where(c["direction"] == 2, 1.0, -1.0)
    s = sign * (c["x"] + c["length"] / 2)
    near = _neighbours(c["frame"], c["direction"], c["laneId"], s, c["length"])
    p = near["preceding"]
    has = p >= 0
    speed = np.abs(c["vx"])
    c["dhw"] = np.where(has, (s[p] - c["length"][p] / 2) - (s + c["length"] / 2), 0.0)
    c["thw"] = np.where(has & (speed > 0), c["dhw"] / np.where(speed > 0, speed, 1.0), 0.0)
    closing = speed - np.abs(c["vx"][p])
    c["ttc"] = np.where(has & (closing > 0), c["dhw"] / np.where(closing > 0, closing, 1.0), 0.0)
    c["precedingXVelocity"] = np.where(has, c["vx"][p], 0.0)
    for key, rows in near.items():
        c[key + "Id"] = np.where(rows >= 0, c["id"][rows], 0)
    front = np.where(sign > 0, SECTION - (c["x"] + c["length"]), c["x"])
    c["frontSightDistance"] = np.maximum(front, 0.0)
    c["backSightDistance"] = np.maximum(SECTION - c["length"] - front, 0.0)
    return c


def _rounded(values: Any) -> np.ndarray:
    """Values rounded to HighD's 2 decimals, without negative zeros."""
    return np.round(np.asarray(values, float), 2) + 0.0


def _write_atomic(path: Path, header: list[str], formats: list[str], rows: Iterable[list[Any]]) -> None:
    """Write a CSV under a temporary name beside ``path``, then move it into place."""
    line = ",".join(formats) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", newline="") as fh:
            fh.write(",".join(header) + "\n")
            fh.writelines(line % tuple(row) for row in rows)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _meta_rows(tracks: list[dict[str, Any]], c: dict[str, np.ndarray]) -> list[list[Any]]:
    """One tracksMeta row per track (ids 1, 2, ... in the order of ``tracks``)."""
    order = np.lexsort((c["frame"], c["id"]))
    rows = []
    for i, t, at in zip(range(1, len(tracks) + 1), tracks,
                        np.split(order, np.cumsum([len(t["frame"]) for t in tracks])[:-1])):
        v, speed = t["vehicle"], np.abs(c["vx"][at])
        mins = [float(c[k][at][c[k][at] > 0].min()) if (c[k][at] > 0).any() else -1.0 for k in ("dhw", "thw", "ttc")]
        rows.append([i, v.length, v.width, t["frame"][0], t["frame"][-1], len(at), "Truck" if v.truck else "Car",
                     v.direction, *_rounded([abs(t["x"][-1] - t["x"][0]), speed.min(), speed.max(), speed.mean(),
                                             *mins]), np.count_nonzero(np.diff(c["laneId"][at]))])
    return rows


def simulate_highway(out_dir: Path, recording_id: int, config: TrafficConfig, seed: int,
                     progress: Callable[[float], None] | None = None) -> list[Path]:
    """Simulate and write XX_tracks.csv, XX_tracksMeta.csv, XX_recordingMeta.csv (XX = recording_id,
    2 digits); returns the three paths."""
    libsumo = _import_libsumo()
    frames = round(config.minutes * 60 * FRAME_RATE)
    warmup = round(config.warmup_seconds * FRAME_RATE)
    vehicles = _draw_vehicles(np.random.default_rng(seed), config, (warmup + frames) * STEP)
    with tempfile.TemporaryDirectory() as tmp:
        routes = Path(tmp) / "highway.rou.xml"
        routes.write_text(_routes_xml(vehicles))
        samples = _run_sumo(libsumo, routes, seed, warmup, frames, progress)
    tracks = _traversals(samples, vehicles, frames)
    if not tracks:
        raise IcrlBenchError(f"a recording of {config.minutes:g} minutes has no complete traversal of the section; "
                             f"record longer (TrafficConfig.minutes)")
    c = _columns(tracks)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{recording_id:02d}_{name}.csv" for name in ("tracks", "tracksMeta", "recordingMeta")]

    whole = {"frame", "id", "laneId"} | {k for k in TRACKS_COLUMNS if k.endswith("Id")}
    named = {**c, "width": c["length"], "height": c["width"], "xVelocity": c["vx"], "yVelocity": c["vy"],
             "xAcceleration": c["ax"], "yAcceleration": c["ay"]}
    table = np.column_stack([named[k] if k in whole else _rounded(named[k]) for k in TRACKS_COLUMNS])
    rows = (row for lo in range(0, len(table), 10_000) for row in table[lo:lo + 10_000].tolist())
    _write_atomic(paths[0], TRACKS_COLUMNS, ["%d" if k in whole else "%.2f" for k in TRACKS_COLUMNS], rows)

    meta = _meta_rows(tracks, c)
    _write_atomic(paths[1], TRACKS_META_COLUMNS, "%d %.2f %.2f %d %d %d %s %d".split() + ["%.2f"] * 7 + ["%d"], meta)

    trucks = sum(t["vehicle"].truck for t in tracks)
    recording = [recording_id, FRAME_RATE, 0, -1.0, "01.2000", "Sat", "00:00", frames * STEP,
                 _rounded(sum(row[8] for row in meta)), _rounded(len(c["id"]) * STEP), len(tracks),
                 len(tracks) - trucks, trucks, ";".join(map(str, UPPER_MARKINGS)), ";".join(map(str, LOWER_MARKINGS))]
    _write_atomic(paths[2], RECORDING_META_COLUMNS, "%d %d %d %.2f %s %s %s %.2f %.2f %.2f %d %d %d %s %s".split(),
                  [recording])
    return paths
