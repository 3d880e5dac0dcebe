"""Result files: atomic JSON and CSV writers and file digests shared by the registry, the harness and the report."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import uuid
from pathlib import Path
from typing import Any


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def strict_json(data: Any) -> Any:
    """``data`` with every non-finite float written as the string "inf", "-inf" or "nan", so that
    strict JSON parsers (JavaScript's, Python's with a strict parse_constant) read it."""
    if isinstance(data, float) and not math.isfinite(data):
        return "nan" if math.isnan(data) else ("inf" if data > 0 else "-inf")
    if isinstance(data, dict):
        return {k: strict_json(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict_json(v) for v in data]
    return data


def dumps(data: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``data`` (see :func:`strict_json`); what every file and ``--json`` output uses."""
    return json.dumps(strict_json(data), allow_nan=False, **kwargs)


def fsync_path(path: Path) -> None:
    """Flush a written file, or a directory's entries after a rename, to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data: object) -> None:
    """Write strict JSON to ``path`` through a temporary file, fsync and a rename (never half a file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(dumps(data, indent=2, sort_keys=True))
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:  # an error or Ctrl-C (a full disk, a value that is not JSON) leaves no hidden file behind
        tmp.unlink(missing_ok=True)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows of dicts as CSV; the columns are every key, in first-seen order."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
