"""Dataset downloads: verified, resumable, never leave a corrupt file under a final name.

Real HTTP servers on 127.0.0.1 (``clutterbench.datasets.serve.serve`` and subclasses of its handler that
drop connections, ignore ranges or tamper with bytes on the fly), real files, no mocks.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import http.client
import importlib.util
import io
import json
import os
import shutil
import socket
import threading
import urllib.parse
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from clutterbench.datasets.manifest import DatasetError, write_json_atomic
from clutterbench.datasets.shards import ShardSetWriter, sha256_file
from clutterbench.datasets.download import download_dataset
from clutterbench.datasets.manifest import manifest_sha256
from clutterbench.datasets.registry import default_store
from clutterbench.datasets.serve import RangeRequestHandler, serve

NAME, VERSION = "toyset", "1.2.0"


# ----------------------------------------------------------------------------------------------
# datasets and servers
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Remote:
    root: Path  # what the server serves
    manifest: dict

    @property
    def dir(self) -> Path:
        return self.root / NAME / VERSION

    @property
    def shards(self) -> list[dict]:
        return self.manifest["shards"]

    def data(self, shard: dict) -> bytes:
        return (self.dir / shard["file"]).read_bytes()

    @property
    def total_bytes(self) -> int:
        return sum(s["bytes"] for s in self.shards)


def make_remote(root: Path, seed: int, samples: int, per_shard: int, floats: int) -> Remote:
    out = root / NAME / VERSION
    out.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    w = ShardSetWriter(out, "clutters", "train", maxcount=per_shard)
    for i in range(samples):
        w.write(f"s{i:04d}", {"x.npy": rng.standard_normal(floats).astype(np.float32), "meta.json": {"i": i}})
    shards = w.close()
    manifest = {"format_version": "1.0.0", "name": NAME, "version": VERSION, "shards": [s.to_json() for s in shards]}
    write_json_atomic(out / "manifest.json", manifest)
    return Remote(root, manifest)


@pytest.fixture(scope="module")
def remote(tmp_path_factory) -> Remote:
    """3 shards of ~330 KB of random float32 arrays."""
    r = make_remote(tmp_path_factory.mktemp("remote"), seed=7, samples=15, per_shard=5, floats=16_000)
    assert len(r.shards) == 3 and all(s["bytes"] > 300_000 for s in r.shards)
    return r


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Remote:
    """3 shards of ~10 KB, for many quick corruption trials."""
    r = make_remote(tmp_path_factory.mktemp("tiny"), seed=11, samples=6, per_shard=2, floats=200)
    assert len(r.shards) == 3
    return r


class Recording(RangeRequestHandler):
    """Records every GET (unquoted path, Range header) and the body bytes sent per path."""

    def do_GET(self) -> None:
        with self.server.lock:
            self.server.requests.append((urllib.parse.unquote(self.path), self.headers.get("Range")))
        super().do_GET()

    def count(self, n: int) -> None:
        with self.server.lock:
            self.server.sent[urllib.parse.unquote(self.path)] += n

    def copy_body(self, f, start: int, length: int) -> None:
        super().copy_body(f, start, length)
        self.count(length)


class Dropping(Recording):
    """For the first ``server.drop_first`` requests of each shard: full headers, part of the body, then close.

    The part is ``server.cut(n, length)`` bytes for the n-th request of that shard (default: half).
    """

    def copy_body(self, f, start: int, length: int) -> None:
        with self.server.lock:
            n = self.server.drops[self.path]
            self.server.drops[self.path] += 1
        if not self.path.endswith(".tar") or n >= self.server.drop_first:
            return super().copy_body(f, start, length)
        cut = self.server.cut(n, length)
        f.seek(start)
        self.wfile.write(f.read(cut))
        self.count(cut)
        self.close_connection = True
        self.connection.shutdown(socket.SHUT_RDWR)


class IgnoringRange(Dropping):
    """Drops connections like Dropping and always answers 200 with the whole file."""

    @staticmethod
    def parse_range(header: str, size: int):
        return None


class Tampering(Recording):
    """Serves ``server.flip = (file, pos)`` with that byte flipped, ``server.truncate = (file, n)`` cut to n bytes."""

    def open_resource(self, path: Path):
        flip, truncate = self.server.flip, self.server.truncate
        if flip and path.name == flip[0]:
            data = bytearray(path.read_bytes())
            data[flip[1]] ^= 0xFF
            return io.BytesIO(bytes(data)), len(data), None
        if truncate and path.name == truncate[0]:
            data = path.read_bytes()[: truncate[1]]
            return io.BytesIO(data), len(data), None
        return super().open_resource(path)


@pytest.fixture(autouse=True)
def no_proxy(monkeypatch):
    """Talk to 127.0.0.1 directly even where the environment sets an HTTP proxy."""
    for var in ("http_proxy", "https_proxy", "all_proxy", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("no_proxy", "*")
    monkeypatch.setenv("NO_PROXY", "*")


@pytest.fixture
def start_server():
    """``start_server(root, handler)`` -> (server, base URL); every server is shut down afterwards."""
    running = []

    def _start(root: Path, handler: type[RangeRequestHandler] = Recording):
        srv = serve(root, handler_class=handler)
        srv.lock = threading.Lock()
        srv.requests, srv.sent, srv.drops = [], Counter(), Counter()
        srv.drop_first, srv.flip, srv.truncate = 0, None, None
        srv.cut = lambda n, length: length // 2
        t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        t.start()
        running.append((srv, t))
        return srv, f"http://127.0.0.1:{srv.server_address[1]}"

    yield _start
    for srv, t in running:
        srv.shutdown()
        srv.server_close()
        t.join(timeout=5)


def shard_url_path(shard: dict) -> str:
    return f"/{NAME}/{VERSION}/{shard['file']}"


def shard_requests(srv, shard: dict) -> list[str | None]:
    return [rng for path, rng in srv.requests if path == shard_url_path(shard)]


def assert_complete(dest: Path, remote: Remote) -> None:
    for s in remote.shards:
        p = dest / s["file"]
        assert p.stat().st_size == s["bytes"]
        assert sha256_file(p) == s["sha256"]
    assert json.loads((dest / "manifest.json").read_text()) == remote.manifest
    assert sorted(os.listdir(dest)) == sorted([s["file"] for s in remote.shards] + ["manifest.json"])


def all_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


# ----------------------------------------------------------------------------------------------
# downloads
# ----------------------------------------------------------------------------------------------


def test_full_download_then_rerun_downloads_nothing(remote, start_server, tmp_path):
    srv, base = start_server(remote.root)
    store = tmp_path / "store"
    dest = download_dataset(base, NAME, VERSION, store, progress=False)
    assert dest == store / NAME / VERSION
    assert_complete(dest, remote)
    assert all_files(store) == all_files(dest)  # nothing written outside <store>/<name>/<version>
    for s in remote.shards:
        assert shard_requests(srv, s) == [None]
    assert sum(srv.sent.values()) == remote.total_bytes + (remote.dir / "manifest.json").stat().st_size

    srv.requests.clear()
    again = download_dataset(base, NAME, VERSION, store, manifest=remote.manifest, progress=False)
    assert again == dest
    assert srv.requests == [(f"/{NAME}/{VERSION}/manifest.json", None)]
    assert_complete(dest, remote)


def test_progress_bar_goes_to_stderr(tiny, start_server, tmp_path, capsys):
    _, base = start_server(tiny.root)
    download_dataset(base, NAME, VERSION, tmp_path / "store", progress=True)
    out, err = capsys.readouterr()
    assert out == ""
    assert f"{NAME} {VERSION}" in err


def test_dropped_connections_are_resumed_not_restarted(remote, start_server, tmp_path):
    srv, base = start_server(remote.root, Dropping)
    srv.drop_first = 2
    dest = download_dataset(base, NAME, VERSION, tmp_path / "store", progress=False, retries=3)
    assert_complete(dest, remote)
    for s in remote.shards:
        ranges = shard_requests(srv, s)
        assert len(ranges) == 3
        assert ranges[0] is None
        assert all(r is not None and r.startswith("bytes=") and r.endswith("-") for r in ranges[1:])
        assert int(ranges[1][6:-1]) == s["bytes"] // 2  # resumed exactly where the first transfer broke off
    served = sum(n for path, n in srv.sent.items() if path.endswith(".tar"))
    assert remote.total_bytes <= served < 1.2 * remote.total_bytes


def test_server_ignoring_range_still_works(remote, start_server, tmp_path):
    srv, base = start_server(remote.root, IgnoringRange)
    srv.drop_first = 2
    dest = download_dataset(base, NAME, VERSION, tmp_path / "store", progress=False, retries=3)
    assert_complete(dest, remote)
    for s in remote.shards:
        ranges = shard_requests(srv, s)
        assert len(ranges) == 3 and ranges[0] is None and all(r is not None for r in ranges[1:])
        assert srv.sent[shard_url_path(s)] == 2 * (s["bytes"] // 2) + s["bytes"]  # restarted from zero


def test_too_many_drops_fail_but_keep_the_partial_for_later(tiny, start_server, tmp_path):
    srv, base = start_server(tiny.root, Dropping)
    srv.drop_first = 10**6  # always breaks off: half the body the first time, nothing after that
    srv.cut = lambda n, length: length // 2 if n == 0 else 0
    store = tmp_path / "store"
    with pytest.raises(DatasetError, match="after 1 retries"):
        download_dataset(base, NAME, VERSION, store, progress=False, retries=1)
    dest = store / NAME / VERSION
    first = tiny.shards[0]
    assert not (dest / first["file"]).exists() and not (dest / "manifest.json").exists()
    part = dest / (first["file"] + ".partial")
    assert part.read_bytes() == tiny.data(first)[: first["bytes"] // 2]
    srv.drop_first = 0
    srv.requests.clear()
    download_dataset(base, NAME, VERSION, store, progress=False)
    assert_complete(dest, tiny)
    assert shard_requests(srv, first) == [f"bytes={first['bytes'] // 2}-"]


def test_corrupted_byte_is_refused_and_nothing_is_left(remote, start_server, tmp_path):
    srv, base = start_server(remote.root, Tampering)
    bad = remote.shards[1]
    pos = bad["bytes"] // 3
    srv.flip = (bad["file"], pos)
    data = bytearray(remote.data(bad))
    data[pos] ^= 0xFF
    served_sha = hashlib.sha256(data).hexdigest()
    store = tmp_path / "store"
    with pytest.raises(DatasetError) as err:
        download_dataset(base, NAME, VERSION, store, progress=False)
    msg = str(err.value)
    assert bad["file"] in msg and served_sha in msg and bad["sha256"] in msg
    assert f"{base}/{NAME}/{VERSION}/{bad['file']}" in msg
    dest = store / NAME / VERSION
    assert not (dest / bad["file"]).exists()
    assert not (dest / (bad["file"] + ".partial")).exists()
    assert not (dest / "manifest.json").exists()
    for s in remote.shards[2:]:
        assert not (dest / s["file"]).exists()


def test_random_flips_and_truncations_are_all_caught(tiny, start_server, tmp_path):
    srv, base = start_server(tiny.root, Tampering)
    rng = np.random.default_rng(2024)
    offsets = np.cumsum([0] + [s["bytes"] for s in tiny.shards])
    flips = sorted(set(rng.choice(tiny.total_bytes, size=24, replace=False).tolist()) | {0, tiny.total_bytes - 1})
    trials = []
    for g in flips:
        i = int(np.searchsorted(offsets, g, side="right")) - 1
        trials.append(("flip", i, int(g - offsets[i])))
    for _ in range(10):
        i = int(rng.integers(len(tiny.shards)))
        trials.append(("truncate", i, int(rng.integers(0, tiny.shards[i]["bytes"]))))

    for t, (how, i, n) in enumerate(trials):
        shard = tiny.shards[i]
        data = bytearray(tiny.data(shard))
        if how == "flip":
            srv.flip, srv.truncate = (shard["file"], n), None
            data[n] ^= 0xFF
        else:
            srv.flip, srv.truncate = None, (shard["file"], n)
            data = data[:n]
        store = tmp_path / f"store{t}"
        with pytest.raises(DatasetError) as err:
            download_dataset(base, NAME, VERSION, store, progress=False, retries=1)
        msg = str(err.value)
        assert shard["file"] in msg and shard["sha256"] in msg and hashlib.sha256(data).hexdigest() in msg, (how, i, n, msg)
        dest = store / NAME / VERSION
        assert not (dest / shard["file"]).exists() and not (dest / "manifest.json").exists(), (how, i, n)
        assert sorted(p.name for p in dest.iterdir()) == sorted(s["file"] for s in tiny.shards[:i]), (how, i, n)
    assert len(trials) >= 30


def test_committed_manifest_that_differs_is_refused(remote, start_server, tmp_path):
    srv, base = start_server(remote.root)
    committed = copy.deepcopy(remote.manifest)
    committed["shards"][0]["samples"] += 1
    store = tmp_path / "store"
    with pytest.raises(DatasetError, match="different build") as err:
        download_dataset(base, NAME, VERSION, store, manifest=committed, progress=False)
    remote_sha = hashlib.sha256((remote.dir / "manifest.json").read_bytes()).hexdigest()
    assert remote_sha == manifest_sha256(remote.manifest)
    assert manifest_sha256(committed) in str(err.value) and remote_sha in str(err.value)
    assert not store.exists()
    assert all(not path.endswith(".tar") for path, _ in srv.requests)


def test_resume_across_runs_asks_only_for_the_rest(remote, start_server, tmp_path):
    srv, base = start_server(remote.root)
    store = tmp_path / "store"
    dest = store / NAME / VERSION
    dest.mkdir(parents=True)
    shard = remote.shards[1]
    half = shard["bytes"] // 2
    (dest / (shard["file"] + ".partial")).write_bytes(remote.data(shard)[:half])
    download_dataset(base, NAME, VERSION, store, progress=False)
    assert_complete(dest, remote)
    assert shard_requests(srv, shard) == [f"bytes={half}-"]
    assert srv.sent[shard_url_path(shard)] == shard["bytes"] - half
    for s in (remote.shards[0], remote.shards[2]):
        assert shard_requests(srv, s) == [None]


def test_bad_partial_from_an_earlier_run_is_replaced(remote, start_server, tmp_path):
    srv, base = start_server(remote.root)
    store = tmp_path / "store"
    dest = store / NAME / VERSION
    dest.mkdir(parents=True)
    shard = remote.shards[0]
    prefix = bytearray(remote.data(shard)[:1000])
    prefix[10] ^= 0x01
    (dest / (shard["file"] + ".partial")).write_bytes(prefix)
    download_dataset(base, NAME, VERSION, store, progress=False)
    assert_complete(dest, remote)
    assert shard_requests(srv, shard) == ["bytes=1000-", None]


def test_wrong_local_shard_is_downloaded_again(remote, start_server, tmp_path):
    srv, base = start_server(remote.root)
    store = tmp_path / "store"
    dest = download_dataset(base, NAME, VERSION, store, progress=False)
    shard = remote.shards[2]
    data = bytearray((dest / shard["file"]).read_bytes())
    data[-5] ^= 0x80
    (dest / shard["file"]).write_bytes(data)
    srv.requests.clear()
    download_dataset(base, NAME, VERSION, store, progress=False)
    assert_complete(dest, remote)
    assert [p for p, _ in srv.requests if p.endswith(".tar")] == [shard_url_path(shard)]


@pytest.mark.parametrize("as_uri", [False, True], ids=["plain-path", "file-url"])
def test_local_sources(remote, tmp_path, as_uri):
    base = remote.root.as_uri() if as_uri else str(remote.root)
    store = tmp_path / "store"
    dest = store / NAME / VERSION
    dest.mkdir(parents=True)
    shard = remote.shards[0]
    (dest / (shard["file"] + ".partial")).write_bytes(remote.data(shard)[:1234])  # resumes locally too
    assert download_dataset(base, NAME, VERSION, store, progress=False) == dest
    assert_complete(dest, remote)
    with pytest.raises(DatasetError, match="does not exist"):
        download_dataset(base, NAME, "9.9.9", store, progress=False)


def test_fsspec_source(tiny, tmp_path):
    fsspec = pytest.importorskip("fsspec")
    fs = fsspec.filesystem("memory")
    root = "/clutterbench-test-download"
    try:
        for s in [*tiny.shards, {"file": "manifest.json"}]:
            fs.pipe(f"{root}/{NAME}/{VERSION}/{s['file']}", (tiny.dir / s["file"]).read_bytes())
        dest = download_dataset(f"memory://{root}", NAME, VERSION, tmp_path / "store", progress=False)
        assert_complete(dest, tiny)
    finally:
        fs.rm(root, recursive=True)
    with pytest.raises(DatasetError, match="nosuchproto"):
        download_dataset("nosuchproto://bucket/data", NAME, VERSION, tmp_path / "store2", progress=False)
    if importlib.util.find_spec("s3fs") is None:
        with pytest.raises(DatasetError, match="pip install s3fs"):
            download_dataset("s3://bucket/data", NAME, VERSION, tmp_path / "store3", progress=False, retries=0)


def test_missing_dataset_is_a_clear_404(remote, start_server, tmp_path):
    _, base = start_server(remote.root)
    with pytest.raises(DatasetError, match=r"404") as err:
        download_dataset(base, NAME, "0.0.1", tmp_path / "store", progress=False)
    assert f"{base}/{NAME}/0.0.1/manifest.json" in str(err.value)
    assert not (tmp_path / "store").exists()


class Busy(Recording):
    """Answers ``503 Service Unavailable`` to the first ``server.busy`` requests, then serves normally."""

    def do_GET(self) -> None:
        with self.server.lock:
            busy = self.server.busy > 0
            self.server.busy -= 1
            self.server.requests.append((urllib.parse.unquote(self.path), self.headers.get("Range")))
        if busy:
            self._plain(503, "Service Unavailable")
            return
        RangeRequestHandler.do_GET(self)


def test_a_busy_server_is_retried_then_named(tiny, start_server, tmp_path):
    srv, base = start_server(tiny.root, Busy)
    srv.busy = 2
    dest = download_dataset(base, NAME, VERSION, tmp_path / "store", progress=False, retries=2)
    assert_complete(dest, tiny)
    assert [p for p, _ in srv.requests[:3]] == [f"/{NAME}/{VERSION}/manifest.json"] * 3  # two 503s, then the answer
    srv.busy = 10**6
    with pytest.raises(DatasetError, match=r"after 2 retries: the server answered HTTP 503") as err:
        download_dataset(base, NAME, VERSION, tmp_path / "store2", progress=False, retries=2)
    assert f"{base}/{NAME}/{VERSION}/manifest.json" in str(err.value)
    assert not (tmp_path / "store2" / NAME / VERSION / "manifest.json").exists()


def test_unreachable_server_fails_after_retries(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    base = f"http://127.0.0.1:{port}"
    with pytest.raises(DatasetError, match="after 1 retries") as err:
        download_dataset(base, NAME, VERSION, tmp_path / "store", progress=False, retries=1, timeout=2)
    assert f"{base}/{NAME}/{VERSION}/manifest.json" in str(err.value)


def test_manifest_with_unsafe_file_names_is_refused(tiny, start_server, tmp_path):
    root = tmp_path / "evil"
    shutil.copytree(tiny.root, root)
    m = copy.deepcopy(tiny.manifest)
    m["shards"][0]["file"] = "../../escape.tar"
    write_json_atomic(root / NAME / VERSION / "manifest.json", m)
    _, base = start_server(root)
    store = tmp_path / "store"
    with pytest.raises(DatasetError, match="plain file name"):
        download_dataset(base, NAME, VERSION, store, progress=False)
    assert not store.exists() and not (tmp_path / "escape.tar").exists()


@pytest.mark.parametrize(
    "name,version",
    [("../x", "1.0"), ("a/b", "1.0"), ("..", "1.0"), ("", "1.0"), (".hidden", "1.0"), ("ok", "../1"), ("ok", "a\\b"), ("ok", "1..2")],
)
def test_bad_names_are_refused(tmp_path, name, version):
    with pytest.raises(ValueError, match="simple name"):
        download_dataset(str(tmp_path / "nowhere"), name, version, tmp_path / "store", progress=False)
    assert not (tmp_path / "store").exists()


def test_default_store(monkeypatch, tmp_path):
    monkeypatch.setenv("CLUTTERBENCH_STORE", str(tmp_path / "s"))
    assert default_store() == tmp_path / "s"
    monkeypatch.delenv("CLUTTERBENCH_STORE")
    assert default_store() == Path.home() / ".cache" / "clutterbench" / "datasets"


# ----------------------------------------------------------------------------------------------
# the server itself
# ----------------------------------------------------------------------------------------------


def test_server_ranges_errors_and_traversal(tmp_path, start_server):
    root = tmp_path / "share"
    (root / "d").mkdir(parents=True)
    data = np.random.default_rng(5).integers(0, 256, 5000, dtype=np.uint8).tobytes()
    (root / "d" / "f.bin").write_bytes(data)
    (root / "d" / "g.tar.partial").write_bytes(b"incomplete")
    (root / "d" / ".secret").write_bytes(b"hidden")
    (tmp_path / "outside.txt").write_bytes(b"outside")
    (root / "d" / "link").symlink_to(tmp_path / "outside.txt")
    srv, _ = start_server(root, RangeRequestHandler)
    port = srv.server_address[1]
    size = len(data)

    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)  # one keep-alive connection throughout

    def get(path: str, headers: dict | None = None, method: str = "GET"):
        conn.request(method, path, headers=headers or {})
        r = conn.getresponse()
        return r, r.read()

    r, body = get("/d/f.bin")
    assert r.status == 200 and body == data and r.headers["Content-Length"] == str(size)
    assert r.headers["Accept-Ranges"] == "bytes"
    r, body = get("/d/f.bin", {"Range": "bytes=100-"})
    assert r.status == 206 and body == data[100:] and r.headers["Content-Range"] == f"bytes 100-{size - 1}/{size}"
    assert r.headers["Content-Length"] == str(size - 100)
    r, body = get("/d/f.bin", {"Range": "bytes=10-19"})
    assert r.status == 206 and body == data[10:20] and r.headers["Content-Range"] == f"bytes 10-19/{size}"
    r, body = get("/d/f.bin", {"Range": "bytes=-7"})
    assert r.status == 206 and body == data[-7:]
    r, body = get("/d/f.bin", {"Range": f"bytes={size - 1}-99999999"})
    assert r.status == 206 and body == data[-1:]
    r, body = get("/d/f.bin", {"Range": f"bytes={size}-"})
    assert r.status == 416 and r.headers["Content-Range"] == f"bytes */{size}"
    r, body = get("/d/f.bin", {"Range": "bytes=x-y"})  # malformed: ignored
    assert r.status == 200 and body == data
    r, body = get("/d/f.bin", {"Range": "bytes=0-1,5-6"})  # multi-range: served whole
    assert r.status == 200 and body == data
    r, body = get("/d/f.bin", {"Range": "bytes=5-", "If-Range": '"stale-etag"'})  # changed file: served whole
    assert r.status == 200 and body == data
    r, body = get("/d/f.bin", method="HEAD")
    assert r.status == 200 and body == b"" and r.headers["Content-Length"] == str(size)
    r, body = get("/d/f.bin?x=1")
    assert r.status == 200 and body == data
    for missing in ("/d/nope.bin", "/d", "/", "/d/g.tar.partial", "/d/.secret"):
        r, _ = get(missing)
        assert r.status == 404, missing
    for escape in ("/../outside.txt", "/d/../../outside.txt", "/%2e%2e/outside.txt", "/d/%2E%2E/%2E%2E/outside.txt", "/d/link"):
        r, body = get(escape)
        assert r.status == 403 and b"outside" not in body, escape
    conn.close()

    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    conn.request("PUT", "/d/f.bin", body=b"overwrite")
    assert conn.getresponse().status == 501
    conn.close()
    assert (root / "d" / "f.bin").read_bytes() == data


def test_serve_refuses_a_missing_directory(tmp_path):
    with pytest.raises(ValueError, match="not a directory"):
        serve(tmp_path / "missing")
