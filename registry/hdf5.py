"""HDF5, the training format: one file per dataset, arrays under ``/data``, manifest as an attribute."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from icrl_bench.dataset import Dataset, MANIFEST_FORMAT_VERSION, check_manifest
from icrl_bench.errors import DatasetError
from icrl_bench.files import dumps

FORMAT_TAG = "icrl-bench-dataset"
CHUNK_ROWS = 65_536
# "auto": lzf + shuffle on integer and boolean arrays (flags, ids, timesteps shrink many-fold),
# float arrays stored raw: simulator floats barely compress and decompressing them cost 3x the
# load speed in benchmarks/bench_storage.py (1M HalfCheetah rows: raw 5.1M rows/s, lzf 1.6M,
# gzip 1.2M; sizes 196 / 156 / 142 MB). Set to None, "lzf" or "gzip" to store all arrays alike.
COMPRESSION = "auto"


def write_hdf5(path: Path, dataset: Dataset) -> None:
    """Write ``dataset`` to ``path`` and fsync it (the caller makes the write atomic)."""
    with h5py.File(path, "w", libver="latest") as f:
        f.attrs["format"] = FORMAT_TAG
        f.attrs["manifest"] = dumps(dataset.manifest, sort_keys=True)
        g = f.create_group("data")
        for name, arr in sorted(dataset.arrays.items()):
            arr = np.ascontiguousarray(arr)
            chunks = (min(CHUNK_ROWS, max(1, len(arr))),) + arr.shape[1:] if arr.size else None
            comp = ("lzf" if arr.dtype.kind != "f" else None) if COMPRESSION == "auto" else COMPRESSION
            comp = comp if arr.size else None
            g.create_dataset(name, data=arr, chunks=chunks, compression=comp,
                             shuffle=comp is not None and arr.dtype.itemsize > 1,
                             fletcher32=bool(arr.size))  # per-chunk checksum: corruption fails the read
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_manifest_hdf5(path: Path) -> dict[str, Any]:
    """The manifest embedded in an HDF5 dataset file."""
    with _open(path) as f:
        return _manifest(f, path)


def read_hdf5(path: Path, names: list[str] | None = None) -> Dataset:
    """Read the arrays (all, or ``names``) and the manifest of an HDF5 dataset file."""
    try:
        return _read(path, names)
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - h5py's errors for damaged metadata: KeyError, RuntimeError, OSError...
        raise DatasetError(f"{path}: the HDF5 metadata cannot be read ({str(e).split('(')[0].strip() or type(e).__name__}); "
                           f"the file is corrupt, rebuild it") from None


def _read(path: Path, names: list[str] | None) -> Dataset:
    with _open(path) as f:
        manifest = _manifest(f, path)
        specs = manifest.get("arrays", {})
        if "data" not in f:
            raise DatasetError(f"{path}: no '/data' group; not an icrl-bench dataset file")
        g = f["data"]
        arrays: dict[str, np.ndarray] = {}
        for name in names or list(specs):
            if name not in g:
                raise DatasetError(f"{path}: missing array '{name}' listed in the manifest")
            spec = specs.get(name)
            ds = g[name]
            if spec and (list(ds.shape) != spec["shape"] or np.dtype(ds.dtype).str != spec["dtype"]):
                raise DatasetError(f"{path}: array '{name}' has shape {list(ds.shape)} {ds.dtype}, "
                                   f"manifest says {spec['shape']} {spec['dtype']}")
            try:
                arrays[name] = ds[()]
            except OSError as e:
                raise DatasetError(f"{path}: array '{name}' cannot be read ({e}); the file is corrupt, rebuild it") from None
    return Dataset(arrays, manifest)


class _open:
    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> h5py.File:
        if not Path(self.path).exists():
            raise DatasetError(f"{self.path}: file not found")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(f"{self.path}: not a readable HDF5 file ({str(e).split('(')[0].strip()}); truncated or corrupt") from None
        return self.f

    def __exit__(self, *exc: object) -> None:
        self.f.close()


def _manifest(f: h5py.File, path: Path) -> dict[str, Any]:
    if f.attrs.get("format") != FORMAT_TAG:
        raise DatasetError(f"{path}: attribute 'format' is not '{FORMAT_TAG}'; not an icrl-bench dataset file")
    try:
        manifest = json.loads(f.attrs["manifest"])
    except (KeyError, ValueError):
        raise DatasetError(f"{path}: attribute 'manifest' is missing or not JSON") from None
    check_manifest_version(manifest, path)
    return manifest


def check_manifest_version(manifest: dict[str, Any], where: object) -> None:
    """Refuse manifests of another format version, with the fix, and manifests whose fields a reader
    relies on have the wrong types."""
    v = manifest.get("format_version") if isinstance(manifest, dict) else None
    if v != MANIFEST_FORMAT_VERSION:
        raise DatasetError(f"{where}: field 'format_version' is {v!r}; this icrl-bench reads version "
                           f"{MANIFEST_FORMAT_VERSION} (upgrade icrl-bench or rebuild the dataset)")
    check_manifest(manifest, where)


FILES_GROUP = "files"  # an exported copy carries the dataset's side files here, one uint8 array each


def add_files_hdf5(path: Path, files: dict[str, bytes]) -> None:
    """Append side files to an HDF5 dataset file (an export) as ``/files/<name>`` byte arrays."""
    with h5py.File(path, "r+") as f:
        g = f.require_group(FILES_GROUP)
        for name, data in sorted(files.items()):
            g.create_dataset(name, data=np.frombuffer(data, dtype=np.uint8), fletcher32=True)


def read_files_hdf5(path: Path) -> dict[str, bytes]:
    """The side files an exported HDF5 dataset file carries (name -> bytes); {} for a store file."""
    try:
        with _open(path) as f:
            if FILES_GROUP not in f:
                return {}
            return {name: f[FILES_GROUP][name][()].tobytes() for name in f[FILES_GROUP]}
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - as in read_hdf5
        raise DatasetError(f"{path}: its side files cannot be read ({e})") from None
