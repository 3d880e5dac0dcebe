"""The on-disk store: ``ROOT/datasets/<id>/{data.h5, manifest.json}``, atomic writes, per-id locks.

A dataset appears under its id only by a directory rename, after every file in it is written
and fsynced; a build that dies leaves at most a scratch directory under ``ROOT/.tmp``, which the
next build of that id removes. A replacing write is journalled (see :class:`Store`), so a kill at
any point of it leaves the old or the new version under the id.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import shutil
import uuid
from pathlib import Path
from typing import Callable, Iterator

from icrl_bench.dataset import Dataset
from icrl_bench.errors import DatasetError, RecipeError
from icrl_bench.files import fsync_path, write_json_atomic
from icrl_bench.registry.catalog import CATALOGUE
from icrl_bench.registry.hdf5 import read_hdf5, write_hdf5
from icrl_bench.registry.validate import MAX_MANIFEST_BYTES, check_regular_file, loads_bounded

ID_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.+-]*/[a-z0-9][a-z0-9_.+-]*/([a-z0-9][a-z0-9_.+-]*)-v(\d+)$")
MAX_ID_LENGTH = 200  # characters; file systems limit a name to 255 bytes
DATA_FILE = "data.h5"
MANIFEST_FILE = "manifest.json"

#: Test hook: called with a label before every rename and removal a store write makes (a test sets it
#: to kill the process there, to check that a kill at that point leaves every id whole).
_FAULT: Callable[[str], None] | None = None


def _step(label: str) -> None:
    """Mark the next rename or removal of a store write, for :data:`_FAULT`."""
    if _FAULT is not None:
        _FAULT(label)


def _slug(dataset_id: str) -> str:
    return dataset_id.replace("/", "__")


def parse_id(dataset_id: str) -> tuple[str, int]:
    """Split ``namespace/env/name-vN`` into (id without version, N); raise on a malformed id."""
    m = ID_PATTERN.fullmatch(dataset_id) if isinstance(dataset_id, str) and len(dataset_id) <= MAX_ID_LENGTH else None
    if not m:
        shown = repr(dataset_id[:60] + ("..." if len(dataset_id) > 60 else "")) if isinstance(dataset_id, str) else \
            repr(dataset_id)
        raise RecipeError(f"dataset id {shown} is not of the form namespace/env/name-vN (lower case, at most "
                          f"{MAX_ID_LENGTH} characters, e.g. gridworld/setting1/random-walk-v1)")
    return dataset_id[: dataset_id.rindex("-v")], int(m.group(2))


def default_root() -> Path:
    """``$ICRL_BENCH_HOME``, else ``$XDG_CACHE_HOME/icrl-bench``, else ``~/.cache/icrl-bench``."""
    if os.environ.get("ICRL_BENCH_HOME"):
        return Path(os.environ["ICRL_BENCH_HOME"]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "icrl-bench"


class Store:
    """A dataset store rooted at a directory.

    Writing a new id is one rename of a complete, fsynced scratch directory onto ``datasets/<id>``.
    Replacing one (``data upgrade``, ``build-data --force``) takes two renames, old entry aside to
    ``.tmp`` and new one in, so it is journalled: before the first, ``.journal/<id>.json`` (written
    atomically and fsynced) names the two directories; after the last it is removed, then the old
    entry. Whoever next takes the id's lock (every write does, first) finishes a replacement that a
    kill left half done: the new version is moved in if it is not (roll forward), else the old one is
    put back; the journal only ever names a complete new version. A reader that finds the id absent
    while its journal exists waits for the lock the same way, so neither a kill nor a live replacement
    makes :meth:`exists` or :meth:`manifest` report the id missing. The layout is today's: stores
    written before the journal read as they are.
    """

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root).expanduser() if root else default_root()
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root}: a file, not a store directory (give --root a directory)")

    # --- paths --------------------------------------------------------------------------
    def inside(self, *parts: str) -> Path:
        """``ROOT/parts...``, refused when it or any folder between it and the root is a symbolic link: the
        store never reads, writes or deletes through a link (one could lead anywhere outside it)."""
        p = self.root
        for part in parts:
            p = p / part
            if p.is_symlink():
                raise DatasetError(f"{p}: a symbolic link inside the store {self.root}, which never follows one; "
                                   f"remove the link (rm {p}) and keep the store's files in the store itself")
        return p

    def path(self, dataset_id: str) -> Path:
        parse_id(dataset_id)
        return self.inside("datasets", *dataset_id.split("/"))

    def file(self, dataset_id: str, name: str) -> Path:
        """A file of the id's entry (its data, manifest or a side file), refused when it is a symbolic link."""
        parse_id(dataset_id)
        return self.inside("datasets", *dataset_id.split("/"), name)

    def data_path(self, dataset_id: str) -> Path:
        return self.file(dataset_id, DATA_FILE)

    def checkpoint_dir(self, dataset_id: str) -> Path:
        """Where a long build keeps its stage checkpoints (trained agents, partial buffers)."""
        parse_id(dataset_id)
        return self.inside("checkpoints", *dataset_id.split("/"))

    def exists(self, dataset_id: str) -> bool:
        if not self.path(dataset_id).exists():
            self._settle(dataset_id)
        return (self.path(dataset_id) / MANIFEST_FILE).exists()

    def ids(self) -> list[str]:
        journals = self.inside(".journal")
        for j in sorted(journals.glob("*.json")) if journals.is_dir() else []:
            with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
                journal_id = json.loads(j.read_text())["id"]
                if isinstance(journal_id, str) and ID_PATTERN.fullmatch(journal_id):
                    self._settle(journal_id)
        base = self.root / "datasets"
        if not base.exists():
            return []
        found = sorted(str(p.parent.relative_to(base)) for p in base.glob(f"*/*/*/{MANIFEST_FILE}"))
        return [i for i in found if self._plain_entry(i)]  # an entry reached through a link is not the store's

    def _plain_entry(self, dataset_id: str) -> bool:
        with contextlib.suppress(DatasetError, RecipeError):
            return self.file(dataset_id, MANIFEST_FILE).is_file()
        return False

    # --- reading ------------------------------------------------------------------------
    def manifest(self, dataset_id: str) -> dict:
        p = self.path(dataset_id) / MANIFEST_FILE
        if not p.parent.exists():
            self._settle(dataset_id)
        p = self.file(dataset_id, MANIFEST_FILE)
        if not p.exists() and p.parent.is_dir():
            raise DatasetError(f"{p.parent}: a damaged store entry (no {MANIFEST_FILE}); remove it "
                               f"(icrl-bench data rm {dataset_id}) and build or import it again")
        if not p.exists():
            fix = f"build it: icrl-bench build-data {dataset_id}" if any(r.id == dataset_id for r in CATALOGUE) else \
                "not a catalogue id: import its file (icrl-bench data import FILE), or see icrl-bench data list --all"
            raise DatasetError(f"dataset '{dataset_id}' is not in the store {self.root} ({fix})")
        try:
            check_regular_file(p, MANIFEST_FILE)
            with open(p, "rb") as fh:  # at most one byte past the bound: a huge file is refused, not read
                manifest = loads_bounded(fh.read(MAX_MANIFEST_BYTES + 1), p, MANIFEST_FILE)
        except DatasetError as e:
            raise DatasetError(f"{e}; remove the dataset (icrl-bench data rm {dataset_id}) and rebuild") from None
        if not isinstance(manifest, dict):
            raise DatasetError(f"{p}: not a manifest (a JSON object); remove the dataset (icrl-bench data rm "
                               f"{dataset_id}) and rebuild")
        return manifest

    def read(self, dataset_id: str, names: list[str] | None = None) -> Dataset:
        """The dataset's arrays; refused when its data file is not the one its manifest.json describes."""
        manifest = self.manifest(dataset_id)
        path = self.data_path(dataset_id)
        if not path.is_file():
            raise DatasetError(f"{path}: missing; remove the dataset (icrl-bench data rm {dataset_id}) and rebuild")
        ds = read_hdf5(path, names)
        for field, width in (("id", MAX_ID_LENGTH), ("sha256", 12)):
            if ds.manifest.get(field) != manifest.get(field):
                raise DatasetError(f"{path}: holds {field} {str(ds.manifest.get(field))[:width]!r} but "
                                   f"{self.path(dataset_id) / MANIFEST_FILE} describes {str(manifest.get(field))[:width]!r}: "
                                   f"the data file was replaced; remove the dataset (icrl-bench data rm "
                                   f"{dataset_id}) and rebuild")
        ds.folder = self.path(dataset_id)
        return ds

    # --- writing ------------------------------------------------------------------------
    @contextlib.contextmanager
    def lock(self, dataset_id: str, on_wait=None) -> Iterator[None]:
        """Exclusive lock on one id across processes (blocks; ``on_wait`` is called if it must)."""
        locks = self.inside(".locks")
        locks.mkdir(parents=True, exist_ok=True)
        try:  # never through a link, never truncating: a lock file is only ever created empty
            fd = os.open(locks / (_slug(dataset_id) + ".lock"), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as e:
            if e.errno != errno.ELOOP:
                raise
            raise DatasetError(f"{locks / (_slug(dataset_id) + '.lock')}: a symbolic link inside the store, which never "
                               f"follows one; remove it") from None
        with os.fdopen(fd, "r+") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if on_wait:
                    on_wait()
                fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                self._recover(dataset_id)
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def scratch(self, dataset_id: str) -> Path:
        """A fresh scratch directory for a build of ``dataset_id``; call under :meth:`lock`.

        Scratch directories left by earlier, killed builds of the same id are removed first.
        """
        tmp = self.inside(".tmp")
        tmp.mkdir(parents=True, exist_ok=True)
        slug = _slug(dataset_id)
        for stale in tmp.glob(f"{slug}.*"):
            shutil.rmtree(stale, ignore_errors=True)
        d = tmp / f"{slug}.{uuid.uuid4().hex[:12]}"
        d.mkdir()
        return d

    def commit(self, dataset: Dataset, scratch: Path, replace: bool = False) -> Path:
        """Write ``dataset`` into ``scratch`` and move it into place atomically; call under :meth:`lock`.

        With ``replace``, an entry already under the id is swapped for the new one through the journal
        (see :class:`Store`): a kill at any point leaves one of the two versions there.
        """
        dataset_id = dataset.manifest["id"]
        write_hdf5(scratch / DATA_FILE, dataset)
        write_json_atomic(scratch / MANIFEST_FILE, dataset.manifest)
        fsync_path(scratch)
        final = self.path(dataset_id)
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists() and not (final / MANIFEST_FILE).exists():
            raise DatasetError(f"{final}: a damaged store entry (no {MANIFEST_FILE}); remove it "
                               f"(icrl-bench data rm {dataset_id}) and build or import it again")
        if not final.exists():
            _step("rename new in")
            os.rename(scratch, final)
            fsync_path(final.parent)
            return final
        if not replace:
            raise RecipeError(f"dataset '{dataset_id}' already exists in {self.root}")
        if scratch.parent != self.root / ".tmp" or not _plain_name(scratch.name):
            raise DatasetError(f"{scratch}: not a scratch directory of {self.root} (take one from Store.scratch)")
        journal = self._journal(dataset_id)
        if not journal.parent.is_dir():
            journal.parent.mkdir(exist_ok=True)
            fsync_path(self.root)  # the journal must outlive a power cut, its folder's name too
        for half in journal.parent.glob(f".{journal.name}.*.tmp"):  # a journal a kill cut short: never used
            half.unlink(missing_ok=True)
        _step("write journal")
        write_json_atomic(journal, {"id": dataset_id, "new": scratch.name, "old": f"{scratch.name}.old"})
        fsync_path(journal.parent)
        try:
            _step("rename old aside")
            os.rename(final, scratch.parent / f"{scratch.name}.old")
            _step("rename new in")
            os.rename(scratch, final)
            fsync_path(final.parent)
            fsync_path(scratch.parent)
        except BaseException:  # an error, or Ctrl-C: the old entry goes back, the error stands
            with contextlib.suppress(OSError):
                self._recover(dataset_id, forward=False)
            raise
        self._recover(dataset_id)  # the new entry is in: removes the journal, then the old entry
        return final

    def _journal(self, dataset_id: str) -> Path:
        return self.inside(".journal", f"{_slug(dataset_id)}.json")

    def _settle(self, dataset_id: str) -> None:
        """Wait out (or finish, after a kill) a replacement of ``dataset_id`` that its journal says is under way."""
        if self._journal(dataset_id).exists():
            with contextlib.suppress(OSError), self.lock(dataset_id):  # a read-only store: read what is there
                pass

    def _recover(self, dataset_id: str, forward: bool = True) -> None:
        """Finish a replacement of ``dataset_id`` that its journal names, under the lock: with the new version in
        place if it is not (``forward``, what a kill gets), else the old one back."""
        journal = self._journal(dataset_id)
        if not journal.exists():
            return
        try:
            entry = json.loads(journal.read_text())
            names = [entry["new"], entry["old"]]
            ok = entry["id"] == dataset_id and all(isinstance(n, str) and _plain_name(n) for n in names)
        except (ValueError, TypeError, KeyError):
            ok = False
        if not ok:
            raise DatasetError(f"{journal}: not a journal of a replacement of '{dataset_id}'; move it out of the store "
                               f"and check the entry (icrl-bench data verify {dataset_id})")
        new, old = (self.inside(".tmp", n) for n in names)
        final = self.path(dataset_id)
        if not final.exists():
            back = new if forward and (new / MANIFEST_FILE).exists() or not old.exists() else old
            if back.exists():
                _step("recover: rename a version in")
                os.rename(back, final)
                fsync_path(final.parent)
        _step("remove journal")
        journal.unlink()
        _step("remove old")
        shutil.rmtree(old, ignore_errors=True)
        if new.exists():  # a replacement that never moved the old entry aside
            _step("remove new")
            shutil.rmtree(new, ignore_errors=True)

    def remove(self, dataset_id: str) -> None:
        """Delete a dataset: renamed out of the store first, so readers never see half of it."""
        final = self.path(dataset_id)
        if not final.exists():
            self._settle(dataset_id)  # a replacement a kill cut short: one of its versions comes back
        if not final.exists():
            raise DatasetError(f"dataset '{dataset_id}' is not in the store {self.root}")
        with self.lock(dataset_id):
            tmp = self.inside(".tmp")
            tmp.mkdir(parents=True, exist_ok=True)
            trash = tmp / f"{_slug(dataset_id)}.rm.{uuid.uuid4().hex[:12]}"  # a kill leaves it to the next scratch()
            _step("rename entry out")
            os.rename(final, trash)
            _step("remove entry")
            shutil.rmtree(trash, ignore_errors=True)


def _plain_name(name: str) -> bool:
    """Whether ``name`` is one path component (what a journal may name under ``.tmp``)."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name and "\0" not in name
