"""MCAP, the interchange format: one JSON message per transition, manifest as metadata.

Each transition is a message on topic ``/icrl_bench/transitions`` with schema
``icrl_bench.Transition`` (a JSON schema, so tools such as Foxglove can decode it); its fields
are the dataset's array names, each holding that row's value. ``log_time`` is the row index in
nanoseconds, so row order survives any reader. The manifest is the metadata record
``icrl_bench.manifest`` (key ``json``); the files saved next to the data (the policies that
generated it) are MCAP attachments under their names. Chunks are zstd-compressed with CRCs on.
float32 values go through Python floats, which is exact, so a round trip reproduces every array hash.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from icrl_bench.dataset import Dataset, FIELDS
from icrl_bench.errors import DatasetError
from icrl_bench.files import dumps
from icrl_bench.registry.hdf5 import check_manifest_version

SCHEMA_NAME = "icrl_bench.Transition"
TOPIC = "/icrl_bench/transitions"
METADATA_NAME = "icrl_bench.manifest"


def _json_schema(manifest: dict[str, Any]) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for name, spec in manifest["arrays"].items():
        kind = np.dtype(spec["dtype"]).kind
        scalar = {"b": "boolean", "i": "integer", "u": "integer"}.get(kind, "number")
        props[name] = {"type": scalar} if len(spec["shape"]) == 1 else {"type": "array", "items": {"type": scalar}}
    return {"title": SCHEMA_NAME, "type": "object", "properties": props, "required": sorted(props)}


def write_mcap(path: Path, dataset: Dataset, progress: Any = None, files: dict[str, bytes] | None = None) -> None:
    """Export ``dataset`` (and its side ``files``, as attachments) to an MCAP file at ``path`` (fsynced)."""
    names = sorted(dataset.arrays)
    columns = [dataset.arrays[n].tolist() for n in names]
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="icrl-bench")
        schema = w.register_schema(SCHEMA_NAME, "jsonschema", dumps(_json_schema(dataset.manifest)).encode())
        chan = w.register_channel(TOPIC, "json", schema)
        w.add_metadata(METADATA_NAME, {"json": dumps(dataset.manifest, sort_keys=True)})
        for name, data in sorted((files or {}).items()):
            w.add_attachment(create_time=0, log_time=0, name=name, media_type="application/octet-stream", data=data)
        encode = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode  # strict JSON per message
        for i, row in enumerate(zip(*columns)):
            w.add_message(chan, log_time=i, publish_time=i, sequence=i % (1 << 32),
                          data=encode(dict(zip(names, row))).encode())
            if progress is not None and i % 10_000 == 0:
                progress(i)
        w.finish()
        f.flush()
        os.fsync(f.fileno())


def read_mcap(path: Path) -> Dataset:
    """Import an MCAP file written by :func:`write_mcap` (or by anyone using the same schema)."""
    if not Path(path).exists():
        raise DatasetError(f"{path}: file not found")
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            manifest = None
            for meta in reader.iter_metadata():
                if meta.name == METADATA_NAME:
                    manifest = json.loads(meta.metadata["json"])
            if manifest is None:
                raise DatasetError(f"{path}: no '{METADATA_NAME}' metadata; not an icrl-bench dataset "
                                   f"(export one with `icrl-bench data export ID --format mcap`)")
            check_manifest_version(manifest, path)
            specs = manifest.get("arrays") or {}
            missing = [k for k in FIELDS if k not in specs]
            if missing:
                raise DatasetError(f"{path}: manifest field 'arrays' lacks '{missing[0]}'")
            cols: dict[str, list] = {k: [] for k in specs}
            seen_schema = False
            for schema, channel, msg in reader.iter_messages(topics=[TOPIC]):
                if schema is None or schema.name != SCHEMA_NAME or channel.message_encoding != "json":
                    continue
                seen_schema = True
                row = json.loads(msg.data)
                for k in cols:
                    cols[k].append(row[k])
    except DatasetError:
        raise
    except KeyError as e:
        raise DatasetError(f"{path}: a message lacks field {e}; not written with the {SCHEMA_NAME} schema") from None
    except Exception as e:  # noqa: BLE001 - any failure of the reader on these bytes means a damaged file
        raise DatasetError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e}); truncated or corrupt") from None
    if not seen_schema:
        raise DatasetError(f"{path}: no messages with schema '{SCHEMA_NAME}' on topic '{TOPIC}'")
    arrays = {}
    for k, spec in specs.items():
        try:
            a = np.array(cols[k], dtype=np.dtype(spec["dtype"]))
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
