"""A dataset release end to end: `data release` writes the files and the lock, `data pull` fetches them over
HTTP (from a loopback server this file starts) or from a folder, resumes a cut download, refuses a file the
lock does not describe in one line, and registers what it accepts exactly as a build would."""

import json
import shutil
import subprocess
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from cli_runner import invoke

from icrl_bench.registry.api import build_dataset, load_dataset
from icrl_bench.registry.release import HTTP_CHUNK, LOCK_NAME, file_name
from icrl_bench.registry.store import Store

TASK = "gridworld/setting1"
IDS = ["gridworld/setting1/expert-v1", "gridworld/setting1/random-walk-v1"]


def cli(*args, root, check=True):
    p = invoke(*args, "--root", root, env={"COLUMNS": "200"})
    if check and p.returncode != 0:
        raise AssertionError(f"icrl-bench {' '.join(args)} failed ({p.returncode}): {p.stderr}")
    return p


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A store holding the grid-world setting 1 datasets, as a maintainer builds them."""
    root = tmp_path_factory.mktemp("built") / "store"
    build_dataset(TASK, root=root)
    return root


@pytest.fixture(scope="module")
def release(built, tmp_path_factory) -> Path:
    """The release folder `data release` writes from the built store (read-only for the tests: copy to edit)."""
    out = tmp_path_factory.mktemp("release") / "rel"
    said = cli("data", "release", TASK, "--out", str(out), root=built).stdout
    assert "wrote 2 datasets" in said
    return out


class Server:
    """A loopback HTTP server of one folder, in a thread: honours ``Range: bytes=N-`` with 206, records each
    request's path and Range header, and can cut its first response after ``cut_after`` bytes of the body
    or ignore Range (a server that always sends the whole file)."""

    def __init__(self, folder: Path, cut_after: int | None = None, ignore_range: bool = False):
        self.folder, self.cut_after, self.ignore_range = folder, cut_after, ignore_range
        self.requests: list[tuple[str, str | None]] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 - http.server's name
                rng = self.headers.get("Range")
                server.requests.append((self.path, rng))
                path = server.folder / self.path.lstrip("/")
                if not path.is_file():
                    self.send_error(404)
                    return
                data = path.read_bytes()
                start = int(rng.removeprefix("bytes=").rstrip("-")) if rng and not server.ignore_range else 0
                self.send_response(206 if start else 200)
                if start:
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                self.send_header("Content-Length", str(len(data) - start))
                self.end_headers()
                body = data[start:]
                if server.cut_after is not None and len(server.requests) == 1:
                    body = body[:server.cut_after]  # then the connection closes: a cut download
                    self.close_connection = True
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> "Server":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=10)


def pull(root, source, lock, *ids, check=True):
    return cli("data", "pull", *(ids or (TASK,)), "--from", str(source), "--lock", str(lock), root=root, check=check)


def assert_same_as_built(root: Path, built: Path, source: str) -> None:
    """Every id verifies, its manifest is the built one but for `pulled`, and its arrays are the built ones."""
    assert "ok" in cli("data", "verify", *IDS, root=root).stdout
    for i in IDS:
        got, want = Store(root).manifest(i), Store(built).manifest(i)
        assert got["pulled"]["from"] == source and got["pulled"]["file"] == file_name(i)
        assert {k: v for k, v in got.items() if k != "pulled"} == want
        a, b = load_dataset(i, root=root), load_dataset(i, root=built)
        assert a.arrays.keys() == b.arrays.keys() and all(np.array_equal(a.arrays[k], b.arrays[k]) for k in a.arrays)
    assert not list((root / "downloads").glob("*.part"))


def test_release_writes_the_files_and_a_lock_of_them(release, built):
    lock = json.loads((release / LOCK_NAME).read_text())
    assert lock["format"] == 1 and lock["url"] is None and sorted(lock["datasets"]) == IDS
    for i, entry in lock["datasets"].items():
        f = release / entry["file"]
        assert entry["file"] == file_name(i) and f.stat().st_size == entry["size"]
        assert entry["data_sha256"] == Store(built).manifest(i)["sha256"]
        assert entry["recipe_fingerprint"] == Store(built).manifest(i)["recipe_fingerprint"]


def test_pull_over_http_registers_the_ids_as_built(release, built, tmp_path):
    root = tmp_path / "store"
    with Server(release) as server:
        said = pull(root, server.url, release / LOCK_NAME).stdout
        assert "2 pulled, 0 already present" in said
        assert_same_as_built(root, built, server.url)
        assert "0 pulled, 2 already present" in pull(root, server.url, release / LOCK_NAME).stdout
    assert len(server.requests) == 2  # the second pull fetched nothing


#: Where the server cuts its first response: on a chunk boundary, as a cut keeps only whole chunks
CUT = 2 * HTTP_CHUNK


def test_a_cut_download_is_resumed_where_it_stopped(release, built, tmp_path):
    root, cut = tmp_path / "store", CUT
    assert cut < (release / file_name(IDS[0])).stat().st_size
    with Server(release, cut_after=cut) as server:
        pull(root, server.url, release / LOCK_NAME, IDS[0])
    first = f"/{file_name(IDS[0])}"
    assert server.requests[:2] == [(first, None), (first, f"bytes={cut}-")]
    assert Store(root).ids() == [IDS[0]] and "ok" in cli("data", "verify", IDS[0], root=root).stdout


def test_a_server_that_ignores_range_gets_the_whole_file_once_more(release, tmp_path):
    root = tmp_path / "store"
    with Server(release, cut_after=CUT, ignore_range=True) as server:
        pull(root, server.url, release / LOCK_NAME, IDS[0])
    assert [r for _, r in server.requests] == [None, f"bytes={CUT}-", None]
    assert Store(root).ids() == [IDS[0]]


def test_pull_from_a_folder(release, built, tmp_path):
    root = tmp_path / "store"
    assert "2 pulled" in pull(root, release, release / LOCK_NAME).stdout
    assert_same_as_built(root, built, str(release.resolve()))


def _refused(root: Path, p: subprocess.CompletedProcess, needle: str) -> None:
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert p.returncode == 1 and len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert Store(root).ids() == [] and not list((root / "downloads").glob("*.part"))


def _edited(release: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "rel"
    shutil.copytree(release, copy)
    return copy


def test_a_tampered_file_is_refused_and_nothing_registered(release, tmp_path):
    rel = _edited(release, tmp_path)
    f = rel / file_name(IDS[0])
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with Server(rel) as server:
        p = pull(tmp_path / "store", server.url, rel / LOCK_NAME, IDS[0], check=False)
    _refused(tmp_path / "store", p, "the file is damaged or not this release's; nothing registered")
    assert f"{server.url}{file_name(IDS[0])}: sha256" in p.stderr


def test_a_truncated_file_is_refused_and_nothing_registered(release, tmp_path):
    rel = _edited(release, tmp_path)
    f = rel / file_name(IDS[0])
    f.write_bytes(f.read_bytes()[:1000])
    _refused(tmp_path / "store", pull(tmp_path / "store", rel, rel / LOCK_NAME, IDS[0], check=False),
             "1000 bytes, the release lock")


def test_a_foreign_file_is_refused_and_nothing_registered(release, tmp_path):
    rel = _edited(release, tmp_path)
    shutil.copyfile(rel / file_name(IDS[1]), rel / file_name(IDS[0]))  # another id's file under this id's name
    _refused(tmp_path / "store", pull(tmp_path / "store", rel, rel / LOCK_NAME, IDS[0], check=False),
             "not this release's; nothing registered")
    # a lock that itself points an id at another id's file: its size and sha256 match, its manifest does not
    lock = json.loads((release / LOCK_NAME).read_text())
    lock["datasets"][IDS[0]].update({k: lock["datasets"][IDS[1]][k] for k in ("file", "size", "sha256")})
    (rel / LOCK_NAME).write_text(json.dumps(lock))
    shutil.copyfile(release / file_name(IDS[0]), rel / file_name(IDS[0]))
    _refused(tmp_path / "store", pull(tmp_path / "store", rel, rel / LOCK_NAME, IDS[0], check=False),
             "a foreign file; nothing registered")


def test_an_id_missing_from_the_lock_is_refused_before_anything_is_fetched(release, tmp_path):
    rel = _edited(release, tmp_path)
    lock = json.loads((rel / LOCK_NAME).read_text())
    del lock["datasets"][IDS[1]]
    (rel / LOCK_NAME).write_text(json.dumps(lock))
    with Server(rel) as server:
        p = pull(tmp_path / "store", server.url, rel / LOCK_NAME, check=False)
    _refused(tmp_path / "store", p, f"the release lock has no {IDS[1]}; build it instead (icrl-bench build-data {IDS[1]})")
    assert server.requests == []


def test_pull_without_a_source_says_to_give_one(tmp_path):
    lock = tmp_path / LOCK_NAME  # as the project's lock is until a first upload: no url
    lock.write_text(json.dumps({"format": 1, "url": None, "datasets": {}}))
    p = cli("data", "pull", TASK, "--lock", str(lock), root=tmp_path / "store", check=False)
    _refused(tmp_path / "store", p, "give --from URL_OR_DIR")


def test_release_of_an_id_not_in_the_store_is_one_line(tmp_path):
    p = cli("data", "release", "gridworld/setting2/expert-v1", "--out", str(tmp_path / "rel"), root=tmp_path / "store",
            check=False)
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert p.returncode == 1 and len(lines) == 1 and "not in the store" in lines[0], p.stderr
    assert not (tmp_path / "rel" / LOCK_NAME).exists()


def test_the_progress_bar_counts_the_bytes_kept_from_a_cut_transfer(release, tmp_path):
    import io

    from rich.console import Console

    from icrl_bench.registry.release import download_progress, pull as pull_ids

    with Server(release, cut_after=CUT) as server, download_progress(Console(file=io.StringIO())) as bars:
        assert pull_ids([IDS[0]], server.url, tmp_path / "store", lock=release / LOCK_NAME, progress=bars) == \
            {IDS[0]: "pulled"}
    (task,) = bars.tasks
    size = (release / file_name(IDS[0])).stat().st_size
    assert task.description == IDS[0] and task.total == size and task.completed == size


def test_a_kept_part_of_another_file_is_fetched_again_from_scratch(release, tmp_path):
    from icrl_bench.registry.release import pull as pull_ids

    root = tmp_path / "store"
    part = root / "downloads" / (file_name(IDS[0]) + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes((release / file_name(IDS[1])).read_bytes()[:5000])  # a cut download of other bytes
    assert pull_ids([IDS[0]], str(release), root, lock=release / LOCK_NAME) == {IDS[0]: "pulled"}
    assert Store(root).ids() == [IDS[0]] and not part.exists()


@pytest.mark.slow  # builds MuJoCo smoke data
def test_mujoco_smoke_data_round_trip_over_http_with_their_policy_files(smoke_store, tmp_path):
    """A MuJoCo smoke expert (its policy and normalisation files beside the arrays) pulled over HTTP is the
    pinned data, registered with the side files a build leaves."""
    expert = "mujoco/hopper-blocked/expert-smoke-v2"
    build_dataset(expert, root=smoke_store)
    out = tmp_path / "rel"
    cli("data", "release", expert, "--out", str(out), root=smoke_store)
    root = tmp_path / "store"
    with Server(out) as server:
        cli("data", "pull", expert, "--from", server.url, "--lock", str(out / LOCK_NAME), root=root)
    from icrl_bench.registry.catalog import pinned_digest

    got, want = Store(root).manifest(expert), Store(smoke_store).manifest(expert)
    assert got["sha256"] == want["sha256"] == pinned_digest(expert)
    assert sorted(got["files"]) == ["expert_obs_norm.npz", "expert_policy.zip"] == sorted(want["files"])
    for name in got["files"]:
        assert (Store(root).path(expert) / name).read_bytes() == (Store(smoke_store).path(expert) / name).read_bytes()
    assert "ok" in cli("data", "verify", expert, root=root).stdout
