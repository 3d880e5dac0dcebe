"""Dataset releases: files a maintainer uploads once, and a pull that fetches, verifies and registers them.

``write_release`` exports stored catalogue datasets as self-contained HDF5 files into a folder, beside a
lock (``release.lock.json``: id -> file name, size, file SHA-256, data digest, recipe fingerprint).
The maintainer uploads the folder's files anywhere a URL reaches and commits the lock, with that URL,
as :data:`RELEASE_LOCK`. ``pull`` fetches an id's file (pooch's downloaders: HTTP(S) resumed with a
Range request, DOI/Zenodo, FTP; a local folder is copied), checks it against the lock, then registers
it exactly as an import does, with ``pulled`` as its provenance. A file the lock does not describe is
refused in one line and nothing is registered.
"""

from __future__ import annotations

import json
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any, Callable

import pooch
from rich.console import Console
from rich.progress import (BarColumn, DownloadColumn, Progress, TaskID, TextColumn, TimeRemainingColumn,
                           TransferSpeedColumn)

from icrl_bench.errors import DatasetError, IcrlBenchError
from icrl_bench.files import file_sha256, write_json_atomic
from icrl_bench.provenance import now_utc
from icrl_bench.registry.api import _recipe, export_dataset, read_for_store, register_file, verify_dataset
from icrl_bench.registry.catalog import pinned_digest
from icrl_bench.registry.store import Store

#: The project's release lock: what ``data pull`` verifies against (package data; filled from a release).
RELEASE_LOCK = Path(__file__).resolve().parent / "release.lock.json"
LOCK_NAME = "release.lock.json"  # the lock inside a release folder
LOCK_FORMAT = 1
ENTRY_FIELDS = {"file": str, "size": int, "sha256": str, "data_sha256": str, "recipe_fingerprint": str}
Bar = Callable[[int], "RichBar | None"]  # a progress bar for a transfer starting at a byte offset, or none
RETRIES = 3  # further tries of a cut HTTP transfer, each resuming where the last stopped
CHUNK = 1 << 16  # bytes per read and write of a local copy
#: Bytes per write of a download (and per step of the bar): a cut transfer loses the chunk in flight (urllib3
#: drops a short read), so a resume starts at the last whole chunk.
HTTP_CHUNK = 1 << 14
SCHEMES = ("http", "https", "ftp", "sftp", "doi")  # what pooch.choose_downloader fetches


def file_name(dataset_id: str) -> str:
    """An id's file in a release: ``gridworld/setting1/expert-v1`` -> ``gridworld__setting1__expert-v1.h5``."""
    return dataset_id.replace("/", "__") + ".h5"


# --- the lock -----------------------------------------------------------------------------------------

def read_lock(path: str | Path) -> dict[str, Any]:
    """A release lock, its fields checked; raise one line naming the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise IcrlBenchError(f"{path}: no release lock there (give --lock the release.lock.json of a release)")
    try:
        lock = json.loads(path.read_text())
    except (ValueError, RecursionError):  # RecursionError: nested deeper than any lock
        raise IcrlBenchError(f"{path}: not valid JSON; take the release.lock.json of a release") from None
    if not isinstance(lock, dict) or lock.get("format") != LOCK_FORMAT:
        raise IcrlBenchError(f"{path}: field 'format' is not {LOCK_FORMAT}; not a release lock of this version "
                             f"(upgrade icrl-bench, or take the lock of another release)")
    if lock.get("url") is not None and not isinstance(lock["url"], str):
        raise IcrlBenchError(f"{path}: field 'url' must be the release's base URL (a string) or null")
    if not isinstance(lock.get("datasets"), dict):
        raise IcrlBenchError(f"{path}: field 'datasets' must map dataset ids to their files")
    for dataset_id, entry in lock["datasets"].items():
        for field, kind in ENTRY_FIELDS.items():
            if not isinstance(entry, dict) or not isinstance(entry.get(field), kind):
                raise IcrlBenchError(f"{path}: datasets.{dataset_id}.{field} is missing or not a {kind.__name__}; "
                                     f"write the lock again (icrl-bench data release)")
        if Path(entry["file"]).name != entry["file"] or entry["file"] in (".", "..") or "\\" in entry["file"]:
            raise IcrlBenchError(f"{path}: datasets.{dataset_id}.file {entry['file']!r} is not a plain file name")
    return lock


# --- writing a release --------------------------------------------------------------------------------

def write_release(ids: list[str], out_dir: str | Path, root: str | Path | None = None) -> dict[str, Any]:
    """Export stored catalogue datasets into ``out_dir`` as HDF5 files and merge them into
    ``out_dir/release.lock.json`` (so a release can be written in parts). Each must verify, and be of its
    catalogue recipe and (where pinned) of a pinned digest. Returns the lock."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise IcrlBenchError(f"--out {out_dir}: a file; give a folder for the release's files")
    checked = [_releasable(i, root) for i in ids]  # every id checked before any file is written
    lock_path = out_dir / LOCK_NAME
    lock = read_lock(lock_path) if lock_path.exists() else {"format": LOCK_FORMAT, "url": None, "datasets": {}}
    for manifest in checked:
        name = file_name(manifest["id"])
        path = export_dataset(manifest["id"], "hdf5", out_dir / name, root)
        lock["datasets"][manifest["id"]] = {"file": name, "size": path.stat().st_size,
                                            "sha256": file_sha256(path),
                                            "data_sha256": manifest["sha256"],
                                            "recipe_fingerprint": manifest["recipe_fingerprint"]}
    write_json_atomic(lock_path, lock)
    return lock


def _releasable(dataset_id: str, root: str | Path | None) -> dict[str, Any]:
    """The stored manifest of ``dataset_id`` once it verifies and is its catalogue recipe's pinned data."""
    recipe = _recipe(dataset_id)  # a catalogue id, else one line
    verify_dataset(dataset_id, root)  # in the store, hashes, structure and side files
    manifest = Store(root).manifest(dataset_id)
    if manifest.get("recipe_fingerprint") != recipe.fingerprint():
        raise DatasetError(f"{Store(root).path(dataset_id)}: its recipe_fingerprint is not the catalogue's "
                           f"{dataset_id}; rebuild it (icrl-bench data rm {dataset_id}; icrl-bench build-data "
                           f"{dataset_id}) before releasing it")
    pin = pinned_digest(dataset_id)
    if pin != manifest["sha256"]:
        raise DatasetError(f"{Store(root).path(dataset_id)}: its data (sha256 {manifest['sha256'][:12]}) is not "
                           f"the catalogue's pinned {dataset_id} ({pin[:12] if pin else 'not pinned yet'}); release "
                           f"only pinned data (pin a build first: python -m icrl_bench.registry.pin STORE)")
    return manifest


# --- the progress bar ---------------------------------------------------------------------------------

def download_progress(console: Console) -> Progress:
    """A rich progress display for downloads (bytes, speed, time left) on ``console``."""
    return Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                    TimeRemainingColumn(), console=console, transient=False)


class RichBar:
    """pooch's custom progress-bar protocol (a settable ``total``, ``update``, ``reset``, ``close``) over
    one task of a rich :class:`Progress`; ``start`` bytes (a resumed part) count as done already."""

    def __init__(self, progress: Progress, task: TaskID, start: int = 0):
        self.progress, self.task, self.start = progress, task, start
        self._total: int | None = None
        self.progress.update(task, completed=start)

    @property
    def total(self) -> int | None:
        return self._total

    @total.setter
    def total(self, remaining: int) -> None:  # pooch sets the response's length: the bytes still to come
        self._total = remaining
        self.progress.update(self.task, total=self.start + remaining if remaining else None)

    def update(self, n: int) -> None:
        self.progress.advance(self.task, n)

    def reset(self) -> None:
        self.progress.update(self.task, completed=self.start)

    def close(self) -> None:
        self.progress.refresh()


# --- pulling ------------------------------------------------------------------------------------------

def pull(ids: list[str], source: str | None, root: str | Path | None = None, lock: str | Path | None = None,
         progress: Progress | None = None) -> dict[str, str]:
    """Fetch ids of a release from ``source`` (a base URL, a folder; default: the lock's ``url``), check
    each file against the release lock (default :data:`RELEASE_LOCK`) and register it as an import would,
    with ``pulled`` as its provenance. Returns {id: "pulled" | "exists"}. A file that does not match the
    lock is deleted and refused in one line; that id is not registered (ids before it stay)."""
    lock_path = Path(lock) if lock is not None else RELEASE_LOCK
    release = read_lock(lock_path)
    source = source if source is not None else release["url"]
    if not source:
        raise IcrlBenchError(f"{lock_path}: field 'url' is null (no release uploaded yet); give --from URL_OR_DIR, "
                             f"the place a release's files are")
    if _is_url(source) and urllib.parse.urlparse(source).scheme not in SCHEMES:
        raise IcrlBenchError(f"--from {source}: a URL of scheme '{urllib.parse.urlparse(source).scheme}', which "
                             f"nothing fetches; give an http(s)://, ftp://, sftp:// or doi: URL, or a folder")
    store = Store(root)
    for dataset_id in ids:  # every id checked before anything is fetched
        _check_entry(dataset_id, release, lock_path, store)
    status = {}
    for dataset_id in ids:
        entry = release["datasets"][dataset_id]
        if store.exists(dataset_id):
            status[dataset_id] = "exists"
            continue
        with store.lock(f"{dataset_id}.download"):  # one download of an id at a time; not the id's own lock
            if store.exists(dataset_id):  # another pull registered it while this one waited
                status[dataset_id] = "exists"
                continue
            status[dataset_id] = _pull_one(dataset_id, entry, source, store, lock_path, progress)
    return status


def _check_entry(dataset_id: str, release: dict[str, Any], lock_path: Path, store: Store) -> None:
    """Refuse an id the lock does not hold, whose recipe is not the catalogue's, or whose stored data differs."""
    entry = release["datasets"].get(dataset_id)
    if entry is None:
        raise IcrlBenchError(f"{lock_path}: the release lock has no {dataset_id}; build it instead "
                             f"(icrl-bench build-data {dataset_id})")
    recipe = _recipe(dataset_id)
    if entry["recipe_fingerprint"] != recipe.fingerprint():
        raise IcrlBenchError(f"{lock_path}: datasets.{dataset_id}.recipe_fingerprint is not the catalogue's recipe "
                             f"of {dataset_id}; the lock is of another icrl-bench version: take that version's lock, "
                             f"or build the id (icrl-bench build-data {dataset_id})")
    if store.exists(dataset_id) and store.manifest(dataset_id).get("sha256") != entry["data_sha256"]:
        have = store.manifest(dataset_id).get("sha256", "")
        raise DatasetError(f"{store.path(dataset_id)}: holds other data (sha256 {have[:12]}…) than the release's "
                           f"{dataset_id} ({entry['data_sha256'][:12]}…); remove it (icrl-bench data rm "
                           f"{dataset_id}) to pull the release's")


def _pull_one(dataset_id: str, entry: dict[str, Any], source: str, store: Store, lock_path: Path,
              progress: Progress | None) -> str:
    """Fetch, check and register one id; returns "pulled"."""
    where = source.rstrip("/") + "/" + entry["file"]
    part = store.root / "downloads" / (entry["file"] + ".part")
    part.parent.mkdir(parents=True, exist_ok=True)
    task = progress.add_task(dataset_id, total=entry["size"]) if progress is not None else None
    bar: Bar = (lambda start: RichBar(progress, task, start)) if progress is not None else (lambda start: None)
    resumed = _fetch(source, entry, part, bar)
    problem = _mismatch(part, entry, where, lock_path)
    if problem and resumed:  # the bytes kept from before may be another file's: once more from scratch
        part.unlink()
        _fetch(source, entry, part, bar)
        problem = _mismatch(part, entry, where, lock_path)
    if problem:
        part.unlink(missing_ok=True)
        raise DatasetError(problem)
    try:
        ds = read_for_store(part)  # the checks of an import: hashes, structure, recipe, pins
    except IcrlBenchError:
        part.unlink()
        raise
    if ds.manifest["id"] != dataset_id or ds.manifest["sha256"] != entry["data_sha256"]:
        part.unlink()
        raise DatasetError(f"{where}: holds {ds.manifest['id']} (sha256 {ds.manifest['sha256'][:12]}…), the release "
                           f"lock ({lock_path}) says {dataset_id} ({entry['data_sha256'][:12]}…): a foreign file; "
                           f"nothing registered")
    origin = source if _is_url(source) else str(_local_dir(source).resolve())
    register_file(ds, part, store.root, "pulled",
                  {"from": origin, "file": entry["file"], "file_sha256": entry["sha256"], "at": now_utc()})
    part.unlink()
    return "pulled"


def _mismatch(part: Path, entry: dict[str, Any], where: str, lock_path: Path) -> str | None:
    """What is wrong with a fetched part against its lock entry (size, then SHA-256), or None."""
    size = _size(part)
    if size != entry["size"]:
        kind = "truncated" if size < entry["size"] else "too long"
        return (f"{where}: {size} bytes, the release lock ({lock_path}) says {entry['size']}: the file is {kind} "
                f"or not this release's; nothing registered")
    got = file_sha256(part)
    if got != entry["sha256"]:
        return (f"{where}: sha256 {got[:12]}…, the release lock ({lock_path}) says {entry['sha256'][:12]}…: the "
                f"file is damaged or not this release's; nothing registered")
    return None


# --- fetching -----------------------------------------------------------------------------------------

def _is_url(source: str) -> bool:
    """A URL pooch fetches (http, https, ftp, sftp, doi:), as against a folder (a path or file:// URL)."""
    scheme = urllib.parse.urlparse(source).scheme
    return scheme not in ("", "file") and len(scheme) > 1  # one letter: a Windows drive


def _local_dir(source: str) -> Path:
    if source.startswith("file://"):
        return Path(urllib.request.url2pathname(urllib.parse.urlparse(source).path))
    return Path(source).expanduser()


def _fetch(source: str, entry: dict[str, Any], part: Path, bar: Bar) -> bool:
    """Bring ``part`` up to the lock's size from ``source``, resuming what it holds. Returns whether any
    transfer started from kept bytes (a resume)."""
    if _size(part) > entry["size"]:
        part.unlink()  # longer than the file: not a start of it
    if not _is_url(source):
        return _copy_local(_local_dir(source) / entry["file"], part, bar)
    url = source.rstrip("/") + "/" + entry["file"]
    if urllib.parse.urlparse(source).scheme in ("http", "https"):
        return _fetch_http(url, entry["size"], part, bar)
    part.unlink(missing_ok=True)  # no resume but over HTTP
    try:
        pooch.choose_downloader(url, progressbar=bar(0) or False)(url, str(part), None)
    except (ValueError, OSError) as e:  # requests' errors are OSErrors; pooch's DOI look-ups raise ValueError
        raise DatasetError(f"{url}: {e}".splitlines()[0]) from None
    return False


def _fetch_http(url: str, size: int, part: Path, bar: Bar) -> bool:
    """Download ``url`` into ``part`` with pooch, from the part's size on (a Range request); a cut transfer
    is tried again, resuming, up to :data:`RETRIES` times."""
    import requests

    resumed, whole_again = False, False
    for attempt in range(RETRIES + 1):
        have = _size(part)
        if have == size:
            return resumed
        resumed = resumed or have > 0
        downloader = pooch.HTTPDownloader(progressbar=bar(have) or False, chunk_size=HTTP_CHUNK,
                                          headers={"Range": f"bytes={have}-"} if have else {})
        try:
            with open(part, "ab") as f:
                downloader(url, f, None)
        except requests.HTTPError as e:
            code = e.response.status_code if e.response is not None else "?"
            raise DatasetError(f"{url}: HTTP {code}; is --from (or the lock's url) the place this release's files "
                               f"were uploaded to?") from None
        except (requests.ConnectionError, requests.exceptions.ChunkedEncodingError, requests.Timeout) as e:
            if attempt == RETRIES:
                kept = _size(part)
                if not kept:
                    part.unlink(missing_ok=True)
                raise DatasetError(f"{url}: the transfer failed {RETRIES + 1} times ({type(e).__name__}); run the pull "
                                   f"again" + (f" to resume from the {kept} bytes kept in {part}" if kept else "")) from None
            time.sleep(attempt)  # 0 s, 1 s, 2 s
            continue
        if have and _size(part) > size and not whole_again:  # the server ignored Range: the whole file
            part.unlink()
            whole_again = True
            continue
        return resumed
    return resumed


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def _copy_local(src: Path, part: Path, bar: Bar) -> bool:
    """Copy the bytes of ``src`` the part does not hold yet, in chunks, advancing the bar."""
    if not src.is_file():
        raise DatasetError(f"{src}: not found; give --from the folder holding the release's files "
                           f"(the one with {LOCK_NAME})")
    have = _size(part)
    progress = bar(have)
    if progress is not None:
        progress.total = src.stat().st_size - have
    with open(src, "rb") as fin, open(part, "ab") as fout:
        fin.seek(have)
        for block in iter(lambda: fin.read(CHUNK), b""):
            fout.write(block)
            if progress is not None:
                progress.update(len(block))
    return have > 0
