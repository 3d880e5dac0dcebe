"""Writes small recordings in the published HighD layout, for the reader's tests (no HighD data)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

UPPER = (8.0, 11.75, 15.5, 19.25)  # y of the lane markings, y pointing down
LOWER = (21.5, 25.25, 29.0, 32.75)
SECTION = 420.0
TRACK_HEADER = ["frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration",
                "yAcceleration", "frontSightDistance", "backSightDistance", "dhw", "thw", "ttc", "precedingXVelocity",
                "precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
                "rightPrecedingId", "rightAlongsideId", "rightFollowingId", "laneId"]
META_HEADER = ["id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class", "drivingDirection",
               "traveledDistance", "minXVelocity", "maxXVelocity", "meanXVelocity", "minDHW", "minTHW", "minTTC",
               "numLaneChanges"]
RECORDING_HEADER = ["id", "frameRate", "locationId", "speedLimit", "month", "weekDay", "startTime", "duration",
                    "totalDrivenDistance", "totalDrivenTime", "numVehicles", "numCars", "numTrucks",
                    "upperLaneMarkings", "lowerLaneMarkings"]


@dataclass
class Vehicle:
    """A vehicle at constant speed in the centre of a lane, from ``first_frame`` on (rows while its
    bounding box is inside the 420 m section)."""

    id: int
    direction: int  # 1: upper carriageway, toward -x; 2: lower, toward +x
    lane: int  # 0: the driver's rightmost lane
    speed: float  # m/s
    start: float  # m along the driving direction of the centre at first_frame (may be < 0: not yet inside)
    first_frame: int = 1
    length: float = 4.0
    width: float = 2.0


def lane_centre_y(direction: int, lane: int) -> float:
    """y of a lane's centre: the rightmost lane of the upper carriageway is its top one (y smallest)."""
    if direction == 1:
        return (UPPER[lane] + UPPER[lane + 1]) / 2
    return (LOWER[3 - lane] + LOWER[2 - lane]) / 2


def write_recording(folder: Path, recording: int, vehicles: list[Vehicle], frames: int) -> None:
    """Write XX_tracks.csv, XX_tracksMeta.csv and XX_recordingMeta.csv (the columns HighD has)."""
    folder.mkdir(parents=True, exist_ok=True)
    tracks, metas = [], []
    for v in vehicles:
        rows = []
        for f in range(v.first_frame, frames + 1):
            s = v.start + v.speed * (f - v.first_frame) * 0.04
            if s - v.length / 2 < 0 or s + v.length / 2 > SECTION:  # HighD: rows while the box is in view
                continue
            xc = s if v.direction == 2 else SECTION - s
            vx = v.speed if v.direction == 2 else -v.speed
            rows.append([f, v.id, round(xc - v.length / 2, 2), round(lane_centre_y(v.direction, v.lane) - v.width / 2, 2),
                         v.length, v.width, vx, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                         (2 if v.direction == 1 else 6) + (v.lane if v.direction == 1 else 2 - v.lane)])
        tracks += rows
        metas.append([v.id, v.length, v.width, rows[0][0], rows[-1][0], len(rows), "Car", v.direction, 0, v.speed,
                      v.speed, v.speed, -1, -1, -1, 0])
    tracks.sort(key=lambda r: (r[1], r[0]))
    _write(folder / f"{recording:02d}_tracks.csv", TRACK_HEADER, tracks)
    _write(folder / f"{recording:02d}_tracksMeta.csv", META_HEADER, metas)
    _write(folder / f"{recording:02d}_recordingMeta.csv", RECORDING_HEADER,
           [[recording, 25, 0, -1, 1, "Monday", "08:00", frames / 25, 0, 0, len(vehicles), len(vehicles), 0,
             ";".join(map(str, UPPER)), ";".join(map(str, LOWER))]])


def _write(path: Path, header: list[str], rows: list[list]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
