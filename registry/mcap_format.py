"""MCAP, the interchange format: one JSON message per transition, manifest as metadata.

Each transition is a message on topic ``/icrl_bench/transitions`` with schema
``icrl_bench.Transition`` (a JSON schema, so tools such as Foxglove can decode it); its fields are
the dataset's array names, each holding that row's value, and ``row``, the row index. The time axis
is the simulation's: ``log_time`` is the build's start (the manifest's ``created_at``) plus
``row * dt``, the environment's step length (episodes laid end to end), so a timeline shows the data
at the speed the robot lived it; ``sequence`` is the row index too. The manifest is the metadata
record ``icrl_bench.manifest`` (key ``json``); the files saved next to the data (the policies that
generated it) are MCAP attachments under their names. Chunks are zstd-compressed with CRCs on.
float32 values are written as their shortest float32 decimals, checked at export to read back to the
same bits (float64 decimals otherwise), so a round trip reproduces every array hash.

Whole columns are encoded and decoded at once by orjson (a row-by-row ``json`` loop managed 15k
transitions/s; benchmarks/bench_storage.py prints today's figures).
"""

from __future__ import annotations

import datetime
import itertools
import os
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from icrl_bench.dataset import Dataset, FIELDS
from icrl_bench.errors import DatasetError
from icrl_bench.files import dumps
from icrl_bench.registry.hdf5 import check_manifest_version
from icrl_bench.registry.validate import check_manifest_bounds, check_regular_file, loads_bounded

SCHEMA_NAME = "icrl_bench.Transition"
TOPIC = "/icrl_bench/transitions"
METADATA_NAME = "icrl_bench.manifest"
ROW = "row"  # the row index, in every message


def _json_schema(manifest: dict[str, Any]) -> dict[str, Any]:
    props: dict[str, Any] = {ROW: {"type": "integer", "description": "row index in the dataset"}}
    for name, spec in manifest["arrays"].items():
        kind = np.dtype(spec["dtype"]).kind
        scalar = {"b": "boolean", "i": "integer", "u": "integer"}.get(kind, "number")
        props[name] = {"type": scalar} if len(spec["shape"]) == 1 else {"type": "array", "items": {"type": scalar}}
    return {"title": SCHEMA_NAME, "type": "object", "properties": props, "required": sorted(props)}


def log_times(manifest: dict[str, Any], n: int, dt: float) -> np.ndarray:
    """Each row's ``log_time`` in nanoseconds: the build's start (``created_at``) plus ``row * dt`` seconds."""
    try:
        start = datetime.datetime.fromisoformat(str(manifest.get("created_at")).replace("Z", "+00:00"))
        start_ns = int(start.timestamp()) * 1_000_000_000
    except ValueError:
        start_ns = 0
    return start_ns + np.round(np.arange(n) * dt * 1e9).astype(np.int64)


def _row_texts(array: np.ndarray) -> list[bytes]:
    """Each row of ``array`` as JSON text. float32 values are written as their shortest float32 decimals
    (half the text of float64's, and faster to parse) when every one reads back to the same bits through a
    float64 parse, as every reader's will; else as float64 decimals, which always do."""
    text = orjson.dumps(array, option=orjson.OPT_SERIALIZE_NUMPY)
    if array.dtype == np.float32 and array.size:
        back = np.asarray(orjson.loads(text), dtype=np.float64).astype(np.float32)
        if not np.array_equal(back.view(np.uint32), array.view(np.uint32)):
            text = orjson.dumps(array.astype(np.float64), option=orjson.OPT_SERIALIZE_NUMPY)
    elif array.dtype.kind == "f":
        text = orjson.dumps(array.astype(np.float64), option=orjson.OPT_SERIALIZE_NUMPY)
    if array.ndim == 1:
        return text[1:-1].split(b",") if len(array) else []
    return [b"[" + t + b"]" for t in text[2:-2].split(b"],[")] if array.size else [b"[]"] * len(array)


def write_mcap(path: Path, dataset: Dataset, progress: Any = None, files: dict[str, bytes] | None = None,
               dt: float = 1.0) -> None:
    """Export ``dataset`` (and its side ``files``, as attachments) to an MCAP file at ``path`` (fsynced);
    ``dt``: the environment's step length in seconds, the time between two messages."""
    names = sorted(dataset.arrays)
    n = len(dataset)
    columns = [_row_texts(np.ascontiguousarray(dataset.arrays[k])) for k in names]
    template = b"{" + b",".join(b'"%s":%%s' % k.encode() for k in [*names, ROW]) + b"}"
    times = log_times(dataset.manifest, n, dt).tolist()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="icrl-bench")
        schema = w.register_schema(SCHEMA_NAME, "jsonschema", dumps(_json_schema(dataset.manifest)).encode())
        chan = w.register_channel(TOPIC, "json", schema)
        w.add_metadata(METADATA_NAME, {"json": dumps(dataset.manifest, sort_keys=True)})
        start = times[0] if times else 0
        for name, data in sorted((files or {}).items()):
            w.add_attachment(create_time=start, log_time=start, name=name, media_type="application/octet-stream",
                             data=data)
        for i, row in enumerate(zip(*columns)):
            w.add_message(chan, log_time=times[i], publish_time=times[i], sequence=i % (1 << 32),
                          data=template % (*row, b"%d" % i))
            if progress is not None and i % 10_000 == 0:
                progress(i)
        w.finish()
        f.flush()
        os.fsync(f.fileno())


def _column(values: list[Any], dtype: np.dtype, width: int | None) -> np.ndarray:
    """One field of every message as an array (rows checked for their length, then read as one flat run)."""
    if width is None:
        return np.array(values, dtype=dtype)
    if any(not isinstance(v, list) or len(v) != width for v in values):
        raise ValueError(f"rows of different lengths (expected {width} values each)")
    flat = np.fromiter(itertools.chain.from_iterable(values), dtype=dtype, count=len(values) * width)
    return flat.reshape(len(values), width)


def _scan(path: Path) -> tuple[dict[str, Any] | None, list[bytes]]:
    """One pass over the file's records (chunk and data CRCs checked): the manifest and our messages' data."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    manifest, data = None, []
    with open(path, "rb") as f:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Message):
                data.append((record.channel_id, record.data))
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                manifest = loads_bounded(record.metadata["json"], path, f"metadata '{METADATA_NAME}'")
    ours = {cid for cid, c in channels.items() if c.topic == TOPIC and c.message_encoding == "json"
            and c.schema_id in schemas and schemas[c.schema_id].name == SCHEMA_NAME}
    return manifest, [d for cid, d in data if cid in ours]


def read_mcap(path: Path) -> Dataset:
    """Import an MCAP file written by :func:`write_mcap` (or by anyone using the same schema)."""
    check_regular_file(Path(path), "dataset file")
    try:
        manifest, texts = _scan(path)
        if manifest is None:
            raise DatasetError(f"{path}: no '{METADATA_NAME}' metadata; not an icrl-bench dataset "
                               f"(export one with `icrl-bench data export ID --format mcap`)")
        check_manifest_version(manifest, path)
        check_manifest_bounds(manifest, path)
        specs = manifest.get("arrays") or {}
        missing = [k for k in FIELDS if k not in specs]
        if missing:
            raise DatasetError(f"{path}: manifest field 'arrays' lacks '{missing[0]}'")
        rows = orjson.loads(b"[" + b",".join(texts) + b"]")
        if rows and all(ROW in r for r in rows):  # the row index orders the messages (read in file order)
            order = [r[ROW] for r in rows]
            if sorted(order) != list(range(len(rows))):
                raise DatasetError(f"{path}: field '{ROW}' of the messages is not each row index 0..{len(rows) - 1} once")
            if order != sorted(order):
                rows = [rows[i] for i in np.argsort(order, kind="stable")]
        cols = {k: [r[k] for r in rows] for k in specs}
    except DatasetError:
        raise
    except KeyError as e:
        raise DatasetError(f"{path}: a message lacks field {e}; not written with the {SCHEMA_NAME} schema") from None
    except Exception as e:  # noqa: BLE001 - any failure of the reader on these bytes means a damaged file
        raise DatasetError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e}); truncated or corrupt") from None
    if not texts:
        raise DatasetError(f"{path}: no messages with schema '{SCHEMA_NAME}' on topic '{TOPIC}'")
    arrays = {}
    for k, spec in specs.items():
        width = spec["shape"][1] if len(spec["shape"]) == 2 else None
        try:
            a = _column(cols[k], np.dtype(spec["dtype"]), width) if len(spec["shape"]) <= 2 else \
                np.array(cols[k], dtype=np.dtype(spec["dtype"]))
        except (TypeError, ValueError) as e:  # a value of the wrong type, or rows of different lengths
            raise DatasetError(f"{path}: field '{k}' of the messages does not make a {spec['dtype']} array "
                               f"({type(e).__name__}: {str(e).splitlines()[0][:80]})") from None
        if list(a.shape) != spec["shape"]:
            raise DatasetError(f"{path}: array '{k}' has shape {list(a.shape)}, manifest says {spec['shape']}")
        arrays[k] = a
    return Dataset(arrays, manifest)


def read_mcap_files(path: Path) -> dict[str, bytes]:
    """The side files an MCAP dataset file carries as attachments (name -> bytes)."""
    try:
        with open(path, "rb") as f:
            return {a.name: bytes(a.data) for a in make_reader(f, validate_crcs=True).iter_attachments()}
    except Exception as e:  # noqa: BLE001 - as in read_mcap
        raise DatasetError(f"{path}: its attachments cannot be read ({type(e).__name__}: {e})") from None
