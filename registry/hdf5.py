"""HDF5, the training format: one file per dataset, arrays under ``/data``, manifest as an attribute."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from icrl_bench.dataset import FIELD_DOCS, Dataset, MANIFEST_FORMAT_VERSION, check_manifest
from icrl_bench.errors import DatasetError
from icrl_bench.files import dumps, fsync_path
from icrl_bench.registry.validate import (MAX_MANIFEST_BYTES, check_declared_arrays, check_manifest_bounds,
                                          check_regular_file, hdf5_objects, loads_bounded)

FORMAT_TAG = "icrl-bench-dataset"
CHUNK_ROWS = 65_536
#: Object formats of HDF5 1.8 at the lowest (large attributes such as the manifest need its dense storage)
#: and 1.10 at the highest: files that HDF5 >= 1.10 tools (h5dump, h5py of any release) read. Left at
#: "latest", h5py 3.16 (HDF5 2.0) writes layout messages no HDF5 1.x reader knows.
LIBVER = ("v108", "v110")
# "auto": gzip + shuffle on integer and boolean arrays (flags, ids, timesteps shrink many-fold), float
# arrays stored raw: simulator floats barely compress and decompressing them costs several times the load
# speed (benchmarks/bench_storage.py). gzip and shuffle are built into every HDF5; h5py's lzf is not
# (HDF5 tools read lzf arrays as empty). Set to None or "gzip" to store all arrays alike.
COMPRESSION = "auto"
GZIP_LEVEL = 4


def write_hdf5(path: Path, dataset: Dataset) -> None:
    """Write ``dataset`` to ``path`` and fsync it (the caller makes the write atomic)."""
    with h5py.File(path, "w", libver=LIBVER) as f:
        set_text_attrs(f, {"format": FORMAT_TAG, "manifest": dumps(dataset.manifest, sort_keys=True),
                           "id": str(dataset.manifest.get("id", "")),
                           "description": str(dataset.manifest.get("description", ""))})
        write_arrays(f.create_group("data"), dataset)
    fsync_path(path)


def write_arrays(group: h5py.Group, dataset: Dataset) -> None:
    """Every array of ``dataset`` into ``group``: 64k-row chunks with Fletcher-32 checksums, compressed as
    :data:`COMPRESSION` says, with its attributes (the store's ``/data`` and the D4RL export's root)."""
    for name, arr in sorted(dataset.arrays.items()):
        arr = np.ascontiguousarray(arr)
        chunks = (min(CHUNK_ROWS, max(1, len(arr))),) + arr.shape[1:] if arr.size else None
        comp = ("gzip" if arr.dtype.kind != "f" else None) if COMPRESSION == "auto" else COMPRESSION
        comp = comp if arr.size else None
        ds = group.create_dataset(name, data=arr, chunks=chunks, compression=comp,
                                  compression_opts=GZIP_LEVEL if comp == "gzip" else None,
                                  shuffle=comp is not None and arr.dtype.itemsize > 1,
                                  fletcher32=bool(arr.size))  # per-chunk checksum: corruption fails the read
        set_text_attrs(ds, array_attributes(name, dataset.manifest))


def set_text_attrs(obj: h5py.HLObject, attrs: dict[str, str | list[str]]) -> None:
    """Text attributes as fixed-length UTF-8 strings: they live in the object header, which carries a
    checksum. (h5py writes ``str`` as variable-length strings, kept in the global heap, which has none: a
    flipped byte there made HDF5 loop forever while reading an attribute.)"""
    for key, value in attrs.items():
        items = [value] if isinstance(value, str) else list(value)
        raw = [v.encode() for v in items]
        dtype = h5py.string_dtype("utf-8", length=max([1] + [len(r) for r in raw]))
        data = np.array(raw, dtype=dtype)
        obj.attrs.create(key, data[0] if isinstance(value, str) else data, dtype=dtype)


def text_attr(obj: h5py.HLObject, key: str) -> Any:
    """A text attribute as ``str`` (or a list of ``str``), whether stored fixed-length or variable-length."""
    value = obj.attrs[key]
    decode = lambda v: v.decode() if isinstance(v, bytes) else str(v)  # noqa: E731
    return [decode(v) for v in value] if isinstance(value, np.ndarray) and value.ndim else decode(value)


def array_attributes(name: str, manifest: dict[str, Any]) -> dict[str, str | list[str]]:
    """The attributes an array carries in the file: its description, unit, and for observations the name
    and unit of each index where the environment defines them (the manifest's ``observation_space.labels``)."""
    description, unit = FIELD_DOCS.get(name, ("", ""))
    attrs: dict[str, str | list[str]] = {"description": description}
    if unit:
        attrs["unit"] = unit
    labels = (manifest.get("observation_space") or {}).get("labels")
    if name in ("observations", "next_observations") and labels:
        attrs["column_names"] = [lab["name"] for lab in labels]
        attrs["column_units"] = [lab["unit"] for lab in labels]
    return attrs


def file_format(path: Path) -> dict[str, Any]:
    """How a dataset file is stored: its superblock version and the filters of its arrays. ``portable``: written
    with the object formats of :data:`LIBVER` (superblock version 2; "latest" writes 3, and with it layout
    messages HDF5 1.x cannot read) and only the filters every HDF5 has."""
    with open(path, "rb") as raw:
        head = raw.read(9)
    superblock = head[8] if head[:8] == b"\x89HDF\r\n\x1a\n" else None
    filters: set[str] = set()
    with _open(path) as opened:
        for name, ds in opened.arrays.items():
            if name.startswith("/data/"):
                filters |= {str(k) for k in ds._filters}
    portable = superblock is not None and superblock <= 2 and filters <= PORTABLE_FILTERS
    return {"format": "hdf5", "superblock_version": superblock, "filters": sorted(filters), "portable": portable}


#: Filters built into every HDF5 library (h5py's names for deflate, shuffle and the Fletcher-32 checksum).
PORTABLE_FILTERS = {"gzip", "shuffle", "fletcher32"}


def read_manifest_hdf5(path: Path) -> dict[str, Any]:
    """The manifest embedded in an HDF5 dataset file."""
    with _open(path) as opened:
        return _manifest(opened.f, path)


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
    with _open(path) as opened:
        manifest = _manifest(opened.f, path)
        if "data" not in opened.f:
            raise DatasetError(f"{path}: no '/data' group; not an icrl-bench dataset file")
        specs = manifest["arrays"]
        check_declared_arrays(opened.arrays, "data", specs, path)  # shapes and dtypes, before a byte is read
        arrays: dict[str, np.ndarray] = {}
        for name in names or list(specs):
            if name not in specs:
                raise DatasetError(f"{path}: no array '{name}' in the manifest")
            try:
                arrays[name] = opened.arrays[f"/data/{name}"][()]
            except OSError as e:
                raise DatasetError(f"{path}: array '{name}' cannot be read ({e}); the file is corrupt, rebuild it") from None
    return Dataset(arrays, manifest)


class _open:
    """An HDF5 file opened for reading, refused (one line) unless it is a regular file whose every object is a
    plain group or array stored in it; ``arrays`` holds its arrays by path (:func:`hdf5_objects`)."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> "_open":
        check_regular_file(Path(self.path), "dataset file")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(f"{self.path}: not a readable HDF5 file ({str(e).split('(')[0].strip()}); truncated or corrupt") from None
        try:
            self.arrays = hdf5_objects(self.f, Path(self.path))
        except BaseException:
            self.f.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.f.close()


def _manifest(f: h5py.File, path: Path) -> dict[str, Any]:
    for key in ("format", "manifest"):  # sizes first: an attribute is read whole
        if key in f.attrs and (size := f.attrs.get_id(key).get_storage_size()) > MAX_MANIFEST_BYTES:
            raise DatasetError(f"{path}: attribute '{key}' holds {size} bytes, more than the {MAX_MANIFEST_BYTES} "
                               f"a manifest may; not a file icrl-bench wrote")
    if "format" not in f.attrs or text_attr(f, "format") != FORMAT_TAG:
        raise DatasetError(f"{path}: attribute 'format' is not '{FORMAT_TAG}'; not an icrl-bench dataset file")
    if "manifest" not in f.attrs:
        raise DatasetError(f"{path}: attribute 'manifest' is missing or not JSON")
    try:
        text = text_attr(f, "manifest")
    except (KeyError, ValueError, UnicodeDecodeError):
        raise DatasetError(f"{path}: attribute 'manifest' is missing or not JSON") from None
    manifest = loads_bounded(text, path, "attribute 'manifest'")
    check_manifest_version(manifest, path)
    check_manifest_bounds(manifest, path)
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
        with _open(path) as opened:
            carried = {k[len(FILES_GROUP) + 2:]: ds for k, ds in opened.arrays.items() if k.startswith(f"/{FILES_GROUP}/")}
            for name, ds in carried.items():
                if "/" in name or ds.dtype != np.uint8 or len(ds.shape or ()) != 1:
                    raise DatasetError(f"{path}: '/{FILES_GROUP}/{name}' is not a side file (a 1-D uint8 array "
                                       f"directly under /{FILES_GROUP})")
            return {name: ds[()].tobytes() for name, ds in carried.items()}
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - as in read_hdf5
        raise DatasetError(f"{path}: its side files cannot be read ({e})") from None
