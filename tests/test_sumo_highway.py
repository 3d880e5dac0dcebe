"""The SUMO stand-in for HighD: layout, determinism, complete traversals, gaps and the traffic mix."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

libsumo = pytest.importorskip("libsumo")

from icrl_bench.errors import IcrlBenchError  # noqa: E402
from icrl_bench.registry.builders import sumo_highway as sh  # noqa: E402

MINUTES = 2.0
FRAMES = int(MINUTES * 60 * 25)


def _read(path: Path) -> dict[str, np.ndarray]:
    """A CSV's columns: numbers as float arrays, other columns as str arrays."""
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("standin")
    progress: list[float] = []
    paths = sh.simulate_highway(out, 7, sh.TrafficConfig(minutes=MINUTES), seed=0, progress=progress.append)
    return {"dir": out, "paths": paths, "progress": progress, "tracks": _read(paths[0]), "meta": _read(paths[1]),
            "recording": _read(paths[2])}


HIGHD_HEADERS = {
    "tracks": "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,"
              "backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,"
              "leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId",
    "tracksMeta": "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,"
                  "minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges",
    "recordingMeta": "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,"
                     "totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings",
}


def test_files_have_exactly_the_highd_header_columns(recording):
    assert [p.name for p in recording["paths"]] == ["07_tracks.csv", "07_tracksMeta.csv", "07_recordingMeta.csv"]
    for path, name in zip(recording["paths"], HIGHD_HEADERS):
        lines = path.read_text().splitlines()
        assert lines[0] == HIGHD_HEADERS[name]
        assert all(line.count(",") == lines[0].count(",") for line in lines)
    assert sorted(p.name for p in recording["dir"].iterdir()) == sorted(p.name for p in recording["paths"])  # no temps
    assert recording["progress"] == sorted(recording["progress"]) and recording["progress"][-1] == 1.0


def test_recording_meta(recording):
    rec, meta = recording["recording"], recording["meta"]
    assert rec["id"][0] == 7 and rec["frameRate"][0] == 25 and rec["locationId"][0] == 0 and rec["speedLimit"][0] == -1
    assert rec["duration"][0] == MINUTES * 60
    assert rec["upperLaneMarkings"][0] == "8.0;11.75;15.5;19.25"
    assert rec["lowerLaneMarkings"][0] == "21.5;25.25;29.0;32.75"
    assert rec["numVehicles"][0] == len(meta["id"]) == rec["numCars"][0] + rec["numTrucks"][0]
    assert rec["numTrucks"][0] == np.sum(meta["class"] == "Truck")
    assert rec["totalDrivenTime"][0] == pytest.approx(len(recording["tracks"]["frame"]) / 25, abs=0.01)
    assert rec["totalDrivenDistance"][0] == pytest.approx(meta["traveledDistance"].sum(), abs=0.01 * len(meta["id"]))


def test_same_seed_gives_identical_bytes_another_seed_differs(tmp_path):
    config = sh.TrafficConfig(minutes=0.5)
    runs = [sh.simulate_highway(tmp_path / name, 1, config, seed) for name, seed in (("a", 3), ("b", 3), ("c", 4))]
    for a, b in zip(runs[0], runs[1]):
        assert a.read_bytes() == b.read_bytes()
    assert runs[0][0].read_bytes() != runs[2][0].read_bytes()


def test_every_track_is_one_complete_traversal(recording):
    t, meta = recording["tracks"], recording["meta"]
    assert np.array_equal(meta["id"], np.arange(1, len(meta["id"]) + 1))
    assert set(np.unique(t["id"])) == set(meta["id"])
    for i, first, last, n, direction, length in zip(meta["id"], meta["initialFrame"], meta["finalFrame"],
                                                    meta["numFrames"], meta["drivingDirection"], meta["width"]):
        rows = np.flatnonzero(t["id"] == i)
        rows = rows[np.argsort(t["frame"][rows])]
        frames, x, vx = t["frame"][rows], t["x"][rows], t["xVelocity"][rows]
        assert np.array_equal(frames, np.arange(first, last + 1)) and n == len(rows)
        assert 1 < first and last < FRAMES  # not inside at the first frame nor at the last
        assert np.all(t["width"][rows] == length)
        sign = 1 if direction == 2 else -1
        assert np.all(np.diff(x) * sign > 0) and np.all(vx * sign > 0)
        assert np.all((x < sh.SECTION + 0.01) & (x + length > -0.01))  # some part inside, every row (2 decimals)
        # the first row is the first frame the box overlaps the section, the last row the last one
        entered, remaining = (x[0] + length, sh.SECTION - x[-1]) if sign > 0 else (sh.SECTION - x[0], x[-1] + length)
        step = np.abs(vx[[0, -1]]) / 25 + 0.02
        assert -0.01 < entered <= step[0] and -0.01 < remaining <= step[1]
        travelled = abs(x[-1] - x[0])
        assert meta["traveledDistance"][i - 1] == pytest.approx(travelled, abs=0.02)
        assert travelled > sh.SECTION - 2


def test_boxes_lanes_and_velocities(recording):
    t, meta = recording["tracks"], recording["meta"]
    direction = meta["drivingDirection"][t["id"].astype(int) - 1]
    upper = direction == 1
    assert set(np.unique(t["laneId"][upper])) <= {2, 3, 4} and set(np.unique(t["laneId"][~upper])) <= {6, 7, 8}
    centre = t["y"] + t["height"] / 2
    markings = np.array(sh.UPPER_MARKINGS + sh.LOWER_MARKINGS)
    clear = np.abs(centre[:, None] - markings[None, :]).min(axis=1) > 0.02  # not on a marking, up to rounding
    assert clear.mean() > 0.99
    assert np.array_equal(np.searchsorted(markings, centre[clear]) + 1, t["laneId"][clear])
    trucks = meta["class"] == "Truck"
    assert np.all((meta["width"][trucks] >= 10) & (meta["width"][trucks] <= 18) & (meta["height"][trucks] == 2.5))
    assert np.all((meta["width"][~trucks] >= 4.2) & (meta["width"][~trucks] <= 5.2))
    assert np.all((meta["height"][~trucks] >= 1.7) & (meta["height"][~trucks] <= 2.0))
    assert np.abs(meta["maxXVelocity"][trucks]).max() <= 25.6
    for i in meta["id"].astype(int):
        rows = t["id"] == i
        speed = np.abs(t["xVelocity"][rows])
        assert meta["minXVelocity"][i - 1] == pytest.approx(speed.min(), abs=0.011)
        assert meta["maxXVelocity"][i - 1] == pytest.approx(speed.max(), abs=0.011)
        lanes = t["laneId"][rows][np.argsort(t["frame"][rows])]
        assert meta["numLaneChanges"][i - 1] == np.count_nonzero(np.diff(lanes))
    # the velocity is the motion of the box: x moves by xVelocity / 25 per frame
    order = np.lexsort((t["frame"], t["id"]))
    same = np.diff(t["id"][order]) == 0
    dx = np.diff(t["x"][order])[same] * 25
    v = (t["xVelocity"][order][1:][same] + t["xVelocity"][order][:-1][same]) / 2
    assert np.abs(dx - v).max() < 1.0
    assert np.any(meta["numLaneChanges"] > 0) and np.abs(t["yVelocity"]).max() > 0.3


def _row_of(t: dict[str, np.ndarray]) -> dict[tuple[int, int], int]:
    return {(int(f), int(i)): r for r, (f, i) in enumerate(zip(t["frame"], t["id"]))}


def test_dhw_is_the_bumper_gap_to_the_preceding_vehicle(recording):
    t, meta = recording["tracks"], recording["meta"]
    row_of = _row_of(t)
    direction = meta["drivingDirection"][t["id"].astype(int) - 1]
    has = t["precedingId"] > 0
    assert has.mean() > 0.3
    assert np.all(t["dhw"][~has] == 0) and np.all(t["thw"][~has] == 0) and np.all(t["ttc"][~has] == 0)
    for r in np.flatnonzero(has):
        p = row_of[(int(t["frame"][r]), int(t["precedingId"][r]))]
        assert t["laneId"][p] == t["laneId"][r]
        if direction[r] == 2:
            gap = t["x"][p] - (t["x"][r] + t["width"][r])
        else:
            gap = t["x"][r] - (t["x"][p] + t["width"][p])
        assert t["dhw"][r] == pytest.approx(gap, abs=0.03)
        assert gap > 0
        assert t["thw"][r] == pytest.approx(t["dhw"][r] / abs(t["xVelocity"][r]), abs=0.011)
        assert t["precedingXVelocity"][r] == t["xVelocity"][p]
        closing = abs(t["xVelocity"][r]) - abs(t["xVelocity"][p])
        if closing > 0.5:
            assert t["ttc"][r] == pytest.approx(t["dhw"][r] / closing, rel=0.05)
        elif closing < -0.02:
            assert t["ttc"][r] == 0
        assert t["followingId"][p] == t["id"][r]
    with_gap = meta["minDHW"] > 0
    assert np.all(meta["minDHW"][~with_gap] == -1)
    for i in meta["id"][with_gap].astype(int):
        rows = (t["id"] == i) & (t["dhw"] > 0)
        assert meta["minDHW"][i - 1] == t["dhw"][rows].min()


def test_preceding_is_the_nearest_vehicle_ahead_in_the_lane(recording):
    t, meta = recording["tracks"], recording["meta"]
    sign = np.where(meta["drivingDirection"][t["id"].astype(int) - 1] == 2, 1.0, -1.0)
    s = sign * (t["x"] + t["width"] / 2)
    order = np.lexsort((s, t["laneId"], t["frame"]))
    same_group = (np.diff(t["frame"][order]) == 0) & (np.diff(t["laneId"][order]) == 0)
    expected = np.zeros(len(s), int)
    expected[order[:-1][same_group]] = t["id"][order[1:][same_group]]
    assert np.array_equal(t["precedingId"], expected)


def test_side_neighbours_are_on_the_drivers_left_and_right(recording):
    t, meta = recording["tracks"], recording["meta"]
    row_of = _row_of(t)
    lower = meta["drivingDirection"][t["id"].astype(int) - 1] == 2
    s = np.where(lower, 1.0, -1.0) * (t["x"] + t["width"] / 2)  # box centre along the driving direction
    front, rear = s + t["width"] / 2, s - t["width"] / 2
    found = 0
    for side, offset in (("left", np.where(lower, -1, 1)), ("right", np.where(lower, 1, -1))):
        for kind in ("Preceding", "Alongside", "Following"):
            column = t[side + kind + "Id"]
            for r in np.flatnonzero(column > 0):
                found += 1
                p = row_of[(int(t["frame"][r]), int(column[r]))]
                assert t["laneId"][p] == t["laneId"][r] + offset[r]
                if kind == "Preceding":
                    assert rear[p] > front[r] - 0.02
                elif kind == "Following":
                    assert front[p] < rear[r] + 0.02
                else:
                    assert rear[p] <= front[r] + 0.02 and front[p] >= rear[r] - 0.02
    assert found > 100


def test_traffic_mix_is_highway_like(recording):
    t, meta = recording["tracks"], recording["meta"]
    crossings_per_minute = len(meta["id"]) / MINUTES
    fast_share = np.mean(meta["maxXVelocity"] > 40)
    close_share = np.mean((t["dhw"] > 0) & (t["dhw"] < 20))
    truck_share = np.mean(meta["class"] == "Truck")
    assert 30 <= crossings_per_minute <= 65, crossings_per_minute
    assert 0.04 <= fast_share <= 0.25, fast_share
    assert 0.002 <= close_share <= 0.12, close_share
    assert 0.1 <= truck_share <= 0.4, truck_share
    for direction in (1, 2):
        assert np.sum(meta["drivingDirection"] == direction) >= 0.25 * len(meta["id"])


def test_aggressive_packs_depart_together_and_keep_the_flow():
    config = sh.TrafficConfig(aggressive_share=0.25, pack_size=4)
    vehicles = sh._draw_vehicles(np.random.default_rng(3), config, 3600.0)
    for direction in (1, 2):  # the vehicles still come at flow_per_hour (Poisson: within 4 %)
        assert abs(sum(v.direction == direction for v in vehicles) - 1600) < 64
    packs = [v for v in vehicles if v.aggressive]
    share = len(packs) / len(vehicles)
    assert abs(share - 0.25 * 4 / (1 + 0.25 * 3)) < 0.04, share  # the arrivals' share, counted in drivers
    by_direction = {d: [v for v in packs if v.direction == d] for d in (1, 2)}
    for members in by_direction.values():
        members.sort(key=lambda v: int(v.sumo_id.removeprefix("lower").removeprefix("upper")))  # drawn in order
        for k in range(0, len(members), 4):
            pack = members[k:k + 4]
            assert [v.lane for v in pack] == [2] * 4  # the left lane
            assert np.allclose(np.diff([v.depart for v in pack]), sh.PACK_HEADWAY, atol=sh.STEP / 2)
            assert all(b.speed > a.speed for a, b in zip(pack, pack[1:])) and pack[0].speed >= 42.0
            assert all(0.2 <= v.tau <= 0.35 for v in pack)
    plain = sh._draw_vehicles(np.random.default_rng(3), sh.TrafficConfig(), 3600.0)
    assert not any(v.aggressive for v in plain)


def test_aggressive_packs_speed_and_tailgate_where_the_others_do_not(recording, tmp_path):
    paths = sh.simulate_highway(tmp_path, 1, sh.TrafficConfig(minutes=MINUTES, aggressive_share=0.2), seed=0)
    meta = _read(paths[1])

    def both(m: dict) -> float:  # above 40 m/s and under 20 m behind the vehicle ahead, in one traversal
        return float(np.mean((m["maxXVelocity"] > 40) & (m["minDHW"] > 0) & (m["minDHW"] < 20)))

    assert both(recording["meta"]) < 0.03
    assert both(meta) > 0.2, both(meta)


def test_libsumo_is_closed_after_an_error(tmp_path):
    def fail(fraction: float) -> None:
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        sh.simulate_highway(tmp_path, 1, sh.TrafficConfig(minutes=0.5), 0, progress=fail)
    assert not libsumo.isLoaded()
    assert not list(tmp_path.iterdir())


def test_missing_libsumo_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "libsumo", None)
    with pytest.raises(IcrlBenchError, match=r"libsumo==1\.28\.0"):
        sh.simulate_highway(tmp_path, 1, sh.TrafficConfig(), 0)


def test_shipped_network_matches_the_highd_geometry():
    root = ET.parse(sh.NET_FILE).getroot()
    markings = np.array(sh.UPPER_MARKINGS + sh.LOWER_MARKINGS)
    expected = {"lower": {0: 8, 1: 7, 2: 6}, "upper": {0: 2, 1: 3, 2: 4}}  # SUMO lane 0 is the driver's right
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            (x0, y0), (x1, y1) = (tuple(map(float, p.split(","))) for p in lane.get("shape").split())
            assert float(lane.get("width")) == 3.75 and float(lane.get("length")) == 1200
            assert y0 == y1 and np.searchsorted(markings, -y0) + 1 == expected[edge.get("id")][int(lane.get("index"))]
            start, end = (x0, x1)
            assert (end > start) == (edge.get("id") == "lower")
            assert min(start, end) < 0 and max(start, end) > sh.SECTION
            assert abs(start - (0 if end > start else sh.SECTION)) >= 500  # settles upstream of the section


def test_network_sources_are_the_shipped_ones(tmp_path):
    for path in sh.write_network_sources(tmp_path):
        assert path.read_text() == (sh.DATA_DIR / path.name).read_text()


def _netconvert() -> str | None:
    found = shutil.which("netconvert")
    if found:
        return found
    try:
        import sumo
    except ImportError:
        return None
    candidate = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    return str(candidate) if candidate.is_file() else None


def test_netconvert_regenerates_the_shipped_network(tmp_path):
    netconvert = _netconvert()
    if netconvert is None:
        pytest.skip("netconvert is not on PATH and the 'sumo' package (eclipse-sumo) is not installed")
    sh.write_network_sources(tmp_path)
    subprocess.run([netconvert, "--node-files", "highway.nod.xml", "--edge-files", "highway.edg.xml",
                    "--output-file", "highway.net.xml", "--offset.disable-normalization", "true",
                    "--no-turnarounds", "true"], cwd=tmp_path, check=True, capture_output=True)
    made = (tmp_path / "highway.net.xml").read_text()
    if "netconvert 1.28.0" not in made:
        pytest.skip("the shipped network was made by netconvert 1.28.0; this one is another version")

    def strip(text: str) -> str:
        return re.sub(r"<!--.*?-->", "", text, flags=re.DOTALL)

    assert strip(made) == strip(sh.NET_FILE.read_text())
