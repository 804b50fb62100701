"""Download datasets into a local store, and share a store over HTTP.

Remote layout: a dataset ``name`` at ``version`` is ``<base>/<name>/<version>/manifest.json`` plus the
shard files that manifest lists, next to it. The local store mirrors it: ``<store>/<name>/<version>/``
holds the same files. A local directory that holds ``manifest.json`` is a complete dataset, because the
manifest is always written last and atomically.

Downloads are resumable and verified: each shard goes to ``<file>.partial``, an interrupted transfer is
continued from the bytes already there (HTTP ``Range: bytes=N-``), and only a file whose size and sha256
match the manifest is renamed to its final name. Sources can be ``http://`` / ``https://`` URLs (standard
library only), ``file://`` URLs, plain local paths, or any other scheme through ``fsspec``.

:func:`serve` is the other side: a small read-only HTTP server with byte-range support, used by
``clutterbench data serve`` to share a store with colleagues.
"""

from __future__ import annotations

import email.utils
import hashlib
import http.client
import http.server
import io
import json
import os
import re
import socket
import socketserver
import stat
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from functools import partial
from pathlib import Path
from typing import BinaryIO

from tqdm import tqdm

from .manifest import MANIFEST, DatasetError, write_json_atomic
from .shards import TMP_SUFFIX, sha256_file

STORE_ENV = "CLUTTERBENCH_STORE"
SERVE_LOG_ENV = "CLUTTERBENCH_SERVE_LOG"
CHUNK = 1 << 18
MAX_MANIFEST_BYTES = 64 << 20
USER_AGENT = "clutterbench-store/1"
BACKOFF_S = 0.1

# HTTP statuses worth retrying: the server may answer differently in a moment.
_RETRY_STATUSES = frozenset({408, 425, 429, 500, 502, 503, 504})
# fsspec protocols and the pip package that implements each one.
_FSSPEC_BACKENDS = {
    "s3": "s3fs",
    "s3a": "s3fs",
    "gs": "gcsfs",
    "gcs": "gcsfs",
    "az": "adlfs",
    "abfs": "adlfs",
    "abfss": "adlfs",
    "hf": "huggingface_hub",
    "sftp": "paramiko",
    "ssh": "paramiko",
    "hdfs": "pyarrow",
    "webdav": "webdav4",
}
_SIMPLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
_SHA256 = re.compile(r"[0-9a-fA-F]{64}")


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


from .registry import default_store  # noqa: E402,F401  (re-exported: one definition of the store location)


def manifest_sha256(manifest: dict) -> str:
    """sha256 of a manifest's canonical JSON (the exact bytes ``write_json_atomic`` writes)."""
    text = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _check_simple_name(what: str, value: str) -> None:
    if not isinstance(value, str) or not _SIMPLE_NAME.fullmatch(value) or ".." in value:
        raise ValueError(
            f"dataset {what} {value!r} must be a simple name of letters, digits, '.', '_', '+' and '-' "
            "that starts with a letter or digit and contains no '/' and no '..'"
        )


def _check_manifest(manifest: object, where: str) -> list[dict]:
    """Check the parts of a manifest this module relies on; returns its shard list."""
    if not isinstance(manifest, dict) or not isinstance(manifest.get("shards"), list):
        raise DatasetError(f"the manifest from {where} is not a JSON object with a 'shards' list")
    seen: set[str] = set()
    for i, s in enumerate(manifest["shards"]):
        if not isinstance(s, dict):
            raise DatasetError(f"shard entry {i} in the manifest from {where} is {s!r}, expected a JSON object")
        file = s.get("file")
        if (
            not isinstance(file, str)
            or file in ("", ".", "..", MANIFEST)
            or file != os.path.basename(file)
            or "\\" in file
            or "\x00" in file
            or file.startswith(".")
            or file.endswith(TMP_SUFFIX)
        ):
            raise DatasetError(
                f"shard entry {i} in the manifest from {where} has file {file!r}, expected a plain file name "
                f"(no '/', not hidden, not {MANIFEST}, not ending in {TMP_SUFFIX})"
            )
        if file in seen:
            raise DatasetError(f"shard file {file!r} is listed twice in the manifest from {where}")
        seen.add(file)
        if not isinstance(s.get("sha256"), str) or not _SHA256.fullmatch(s["sha256"]):
            raise DatasetError(f"shard {file} in the manifest from {where} has sha256 {s.get('sha256')!r}, expected 64 hex digits")
        for key in ("bytes", "samples"):
            v = s.get(key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise DatasetError(f"shard {file} in the manifest from {where} has {key} {v!r}, expected a non-negative integer")
    return manifest["shards"]


def _file_ok(path: Path, size: int, sha256: str) -> bool:
    try:
        st = path.lstat()
    except FileNotFoundError:
        return False
    return stat.S_ISREG(st.st_mode) and st.st_size == size and sha256_file(path) == sha256.lower()


def _remove_if_present(path: Path) -> None:
    """Remove a file or symlink we own inside the dataset directory (never follows the link)."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise DatasetError(f"{path} is a directory but must be a file (or absent); move it out of the store")
    path.unlink()


def _open_partial(path: Path, append: bool) -> BinaryIO:
    """Open ``path`` for writing without following a symlink, so nothing is written outside the store."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
    flags |= getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
    return os.fdopen(os.open(path, flags, 0o644), "ab" if append else "wb")


def _size(path: Path) -> int:
    try:
        return path.lstat().st_size
    except FileNotFoundError:
        return 0


# ----------------------------------------------------------------------------------------------
# sources: an opened body is a readable stream that starts at byte ``start`` of the remote file
# ----------------------------------------------------------------------------------------------


class _Transient(Exception):
    """A failure worth retrying (connection refused/reset, timeout, 5xx)."""


class _RangeRefused(Exception):
    """The server refused our Range request (416): the local prefix does not fit the remote file."""


class _Body:
    def __init__(self, stream, start: int, length: int | None):
        self.stream, self.start, self.length = stream, start, length

    def read(self, n: int) -> bytes:
        try:
            return self.stream.read(n)
        except (OSError, http.client.HTTPException, ValueError) as e:
            # ValueError: urllib raises it when reading a response whose socket was closed under it
            raise _Transient(f"the transfer broke off ({type(e).__name__}: {e})") from e

    def close(self) -> None:
        try:
            self.stream.close()
        except (OSError, ValueError, http.client.HTTPException):
            pass  # closing a broken connection may fail again; nothing is lost

    def __enter__(self) -> _Body:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Source:
    """Where a dataset comes from; ``open(location, offset)`` gives a :class:`_Body`."""

    def __init__(self, base: str, timeout: float):
        self.timeout = timeout
        split = urllib.parse.urlsplit(base)
        scheme = split.scheme.lower()
        if scheme in ("http", "https"):
            self.kind = "http"
            self.base = base.rstrip("/")
            self.opener = urllib.request.build_opener()
        elif scheme == "file":
            if split.netloc not in ("", "localhost"):
                raise DatasetError(f"file URL {base!r} names host {split.netloc!r}; only local file:// URLs are supported")
            self.kind = "path"
            self.base = urllib.request.url2pathname(split.path)
        elif scheme == "" or len(scheme) == 1:  # a plain path (one letter: a Windows drive)
            self.kind = "path"
            self.base = os.path.expanduser(base)
        else:
            self.kind = "fsspec"
            self.base = base.rstrip("/")
            self.fsspec = _import_fsspec(base, scheme)

    def location(self, *parts: str) -> str:
        if self.kind == "http":
            return "/".join([self.base, *(urllib.parse.quote(p) for p in parts)])
        if self.kind == "path":
            return str(Path(self.base).joinpath(*parts))
        return "/".join([self.base, *parts])

    def open(self, location: str, offset: int) -> _Body:
        if self.kind == "http":
            return self._open_http(location, offset)
        if self.kind == "path":
            return self._open_path(location, offset)
        return self._open_fsspec(location, offset)

    def _open_http(self, url: str, offset: int) -> _Body:
        headers = {"User-Agent": USER_AGENT, "Accept-Encoding": "identity"}
        if offset:
            headers["Range"] = f"bytes={offset}-"
        try:
            resp = self.opener.open(urllib.request.Request(url, headers=headers), timeout=self.timeout)
        except urllib.error.HTTPError as e:
            e.close()
            if e.code == 416 and offset:
                raise _RangeRefused(f"the server refused the range request from byte {offset} (HTTP 416)") from e
            if e.code in _RETRY_STATUSES:
                raise _Transient(f"the server answered HTTP {e.code} {e.reason}") from e
            raise DatasetError(f"could not download {url}: the server answered HTTP {e.code} {e.reason}") from e
        except urllib.error.URLError as e:
            raise _Transient(f"could not connect ({e.reason})") from e
        except (OSError, http.client.HTTPException, ValueError) as e:
            raise _Transient(f"the request failed ({type(e).__name__}: {e})") from e
        length_header = resp.headers.get("Content-Length")
        length = int(length_header) if length_header and length_header.strip().isdigit() else None
        if resp.status == 200:
            return _Body(resp, 0, length)
        if resp.status == 206 and offset:
            m = re.fullmatch(r"\s*bytes\s+(\d+)-(\d+)/(\d+|\*)\s*", resp.headers.get("Content-Range", ""))
            if m and int(m[1]) == offset:
                return _Body(resp, offset, length)
            resp.close()
            # a range we did not ask for: start over with a plain request
            return self._open_http(url, 0)
        resp.close()
        raise DatasetError(f"could not download {url}: the server answered HTTP {resp.status}, expected 200 or 206")

    def _open_path(self, path: str, offset: int) -> _Body:
        try:
            f = open(path, "rb")
        except (FileNotFoundError, NotADirectoryError) as e:
            raise DatasetError(f"could not copy {path}: the file does not exist") from e
        except IsADirectoryError as e:
            raise DatasetError(f"could not copy {path}: it is a directory, expected a file") from e
        except OSError as e:
            raise _Transient(f"could not open the file ({e})") from e
        size = os.fstat(f.fileno()).st_size
        start = offset if offset <= size else 0
        f.seek(start)
        return _Body(f, start, size - start)

    def _open_fsspec(self, url: str, offset: int) -> _Body:
        try:
            f = self.fsspec.open(url, "rb").open()
        except FileNotFoundError as e:
            raise DatasetError(f"could not download {url}: it does not exist") from e
        except ImportError as e:
            backend = _FSSPEC_BACKENDS.get(urllib.parse.urlsplit(url).scheme.lower())
            hint = f", install it with `pip install {backend}`" if backend else ""
            raise DatasetError(f"could not download {url}: fsspec lacks the backend for this scheme ({e}){hint}") from e
        except ValueError as e:
            raise DatasetError(f"could not download {url}: fsspec cannot read this URL ({e})") from e
        except OSError as e:
            raise _Transient(f"could not open the file ({e})") from e
        if offset:
            try:
                f.seek(offset)
                return _Body(f, offset, None)
            except (OSError, ValueError, io.UnsupportedOperation):
                f.close()  # cannot seek: read it again from the start
                return self._open_fsspec(url, 0)
        return _Body(f, 0, None)


def _import_fsspec(url: str, scheme: str):
    backend = _FSSPEC_BACKENDS.get(scheme)
    try:
        import fsspec
    except ImportError:
        install = "fsspec" + (f" {backend}" if backend else "")
        raise DatasetError(
            f"cannot download {url}: {scheme}:// URLs are read through fsspec, install it with `pip install {install}`"
        ) from None
    return fsspec


def _retry_or_raise(failures: int, retries: int, url: str, why: str, extra: str = "") -> None:
    if failures > retries:
        raise DatasetError(f"could not download {url} after {retries} retries: {why}{extra}")
    time.sleep(BACKOFF_S * failures)


def _fetch_manifest(source: _Source, url: str, retries: int) -> dict:
    failures = 0
    while True:
        try:
            with source.open(url, 0) as body:
                data = bytearray()
                while block := body.read(CHUNK):
                    data += block
                    if len(data) > MAX_MANIFEST_BYTES:
                        raise DatasetError(f"the manifest at {url} is over {MAX_MANIFEST_BYTES} bytes, which no manifest is")
                if body.length is not None and len(data) != body.length:
                    raise _Transient(f"the transfer broke off after {len(data)} of {body.length} bytes")
            break
        except _Transient as e:
            failures += 1
            _retry_or_raise(failures, retries, url, str(e))
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"the manifest at {url} is not valid JSON ({e})") from e


def _download_shard(source: _Source, url: str, part: Path, size: int, bar: tqdm, retries: int) -> None:
    """Bring ``part`` to the full body of ``url`` (resuming from what it holds); does not verify it."""
    failures = 0
    while True:
        have = _size(part)
        if have > size:  # more than the manifest promises: cannot be a prefix of the right file
            _remove_if_present(part)
            bar.update(-have)
            have = 0
        if have == size and size > 0:
            return
        received = 0
        try:
            with source.open(url, have) as body:
                if body.start != have:  # the source ignored our range: start over from byte zero
                    bar.update(-have)
                    have = 0
                with _open_partial(part, append=body.start > 0) as out:
                    try:
                        while have <= size and (block := body.read(CHUNK)):
                            out.write(block)
                            received += len(block)
                            have += len(block)
                            bar.update(len(block))
                    finally:
                        out.flush()
                        os.fsync(out.fileno())
                if have > size:
                    return  # too long; verification reports it
                if body.length is not None and received < body.length:
                    raise _Transient(f"the transfer broke off after {received} of {body.length} bytes")
            return
        except _RangeRefused as e:
            bar.update(-_size(part))
            _remove_if_present(part)
            failures += 1
            _retry_or_raise(failures, retries, url, str(e))
        except _Transient as e:
            if received:
                failures = 0  # progress was made: only consecutive fruitless attempts count
            failures += 1
            _retry_or_raise(
                failures, retries, url, str(e),
                f"; the {_size(part)} bytes received so far are kept in {part} and the next download resumes from them",
            )


# ----------------------------------------------------------------------------------------------
# download
# ----------------------------------------------------------------------------------------------


def download_dataset(
    base_url: str,
    name: str,
    version: str,
    store: str | os.PathLike,
    manifest: dict | None = None,
    progress: bool = True,
    retries: int = 5,
    timeout: float = 30.0,
) -> Path:
    """Download dataset ``name`` at ``version`` from ``base_url`` into ``store``; returns its local directory.

    The remote files are ``<base_url>/<name>/<version>/manifest.json`` and the shards it lists; they land
    in ``<store>/<name>/<version>/`` and nothing is written anywhere else. ``base_url`` may be an
    ``http(s)://`` URL, a ``file://`` URL, a local path, or any URL fsspec reads (``s3://``, ``gs://``...).

    If ``manifest`` (the one committed in the repository) is given, the remote manifest must have the same
    content, otherwise :class:`DatasetError` is raised naming both canonical sha256s. Shards already in the
    store with the right size and sha256 are kept; others are downloaded to ``<file>.partial``, resumed
    after interruptions (HTTP ``Range``) with up to ``retries`` consecutive fruitless retries each, and
    renamed to their final name only once their size and sha256 match the manifest. The manifest is
    written last, atomically, so the directory is complete exactly when it holds ``manifest.json``.
    ``progress`` shows one tqdm bar over all bytes on stderr; ``timeout`` is the per-socket-operation
    network timeout in seconds.
    """
    _check_simple_name("name", name)
    _check_simple_name("version", version)
    if not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries {retries!r} must be a non-negative integer")
    source = _Source(str(base_url), timeout)
    manifest_url = source.location(name, version, MANIFEST)
    remote = _fetch_manifest(source, manifest_url, retries)
    if manifest is not None and manifest != remote:
        raise DatasetError(
            f"the committed manifest for {name} {version} has sha256 {manifest_sha256(manifest)} but {manifest_url} "
            f"serves one with sha256 {manifest_sha256(remote)}, so the remote serves a different build of the dataset"
        )
    shards = _check_manifest(remote, manifest_url)

    dest = Path(store).expanduser() / name / version
    dest.mkdir(parents=True, exist_ok=True)
    todo, done_bytes = [], 0
    for s in shards:
        if _file_ok(dest / s["file"], s["bytes"], s["sha256"]):
            done_bytes += s["bytes"]
        else:
            todo.append(s)
    if todo:
        # the directory is about to change: it must not claim to be complete meanwhile
        _remove_if_present(dest / MANIFEST)
    total = sum(s["bytes"] for s in shards)
    with tqdm(
        total=total, initial=done_bytes, unit="B", unit_scale=True, unit_divisor=1024,
        desc=f"{name} {version}", disable=not progress, file=sys.stderr,
    ) as bar:
        for s in todo:
            final = dest / s["file"]
            part = dest / (s["file"] + TMP_SUFFIX)
            url = source.location(name, version, s["file"])
            _remove_if_present(final)  # a wrong file never stays under the final name
            if _size(part) and not part.is_file():
                _remove_if_present(part)
            resumed = _size(part)
            bar.update(resumed)
            for attempt in (0, 1):
                _download_shard(source, url, part, s["bytes"], bar, retries)
                got_bytes = _size(part)
                digest = sha256_file(part) if part.exists() else hashlib.sha256(b"").hexdigest()
                if got_bytes == s["bytes"] and digest == s["sha256"].lower():
                    break
                bar.update(-got_bytes)
                _remove_if_present(part)
                if attempt == 0 and resumed:
                    continue  # the prefix left by an earlier run was bad: one clean download from zero
                raise DatasetError(
                    f"shard {s['file']} downloaded from {url} has sha256 {digest} ({got_bytes} bytes) but the manifest "
                    f"expects sha256 {s['sha256'].lower()} ({s['bytes']} bytes), so the copy was deleted"
                )
            os.replace(part, final)
    _remove_if_present(dest / (MANIFEST + TMP_SUFFIX))
    write_json_atomic(dest / MANIFEST, remote)
    return dest


# ----------------------------------------------------------------------------------------------
# serving
# ----------------------------------------------------------------------------------------------


class _Forbidden(Exception):
    """A request for a path outside the served directory (answered 403)."""


class RangeNotSatisfiable(Exception):
    """A ``Range`` header asks for bytes the file does not have (answered with HTTP 416)."""


class RangeRequestHandler(http.server.BaseHTTPRequestHandler):
    """Serves the files under ``directory`` read-only, with single byte-range support.

    GET and HEAD only. ``Range: bytes=N-``, ``bytes=N-M`` and ``bytes=-S`` give 206 with ``Content-Range``;
    a range starting past the end gives 416; a malformed or multi-part range is ignored (full 200, as
    RFC 9110 allows). Missing files, directories, hidden files and ``*.partial`` files are 404; paths that
    climb out of ``directory`` (``..``, symlinks) are 403. Logging is off unless ``$CLUTTERBENCH_SERVE_LOG``
    is set. Subclasses may override :meth:`open_resource`, :meth:`parse_range` and :meth:`copy_body`.
    """

    server_version = "clutterbench-serve/1"
    protocol_version = "HTTP/1.1"
    timeout = 60  # seconds an idle keep-alive connection is held
    disable_nagle_algorithm = True  # headers and body go out in separate writes; do not wait for ACKs
    chunk_size = CHUNK

    def __init__(self, *args, directory: str | os.PathLike, **kwargs):
        self.root = Path(directory).resolve()
        super().__init__(*args, **kwargs)

    # -- hooks ---------------------------------------------------------------------------------

    def resolve_path(self, request_path: str) -> Path | None:
        """The file a request path names, None if it names nothing servable; raises _Forbidden on traversal."""
        raw = request_path
        if "://" in raw.split("?", 1)[0]:  # absolute-form request target
            raw = urllib.parse.urlsplit(raw).path
        raw = raw.split("?", 1)[0].split("#", 1)[0]
        try:
            decoded = urllib.parse.unquote(raw, errors="strict")
        except UnicodeDecodeError:
            return None
        parts = decoded.split("/")
        if any(p == ".." or "\\" in p or "\x00" in p for p in parts):
            raise _Forbidden(request_path)
        parts = [p for p in parts if p not in ("", ".")]
        if not parts or any(p.startswith(".") for p in parts) or parts[-1].endswith(TMP_SUFFIX):
            return None
        target = self.root.joinpath(*parts).resolve()
        if not target.is_relative_to(self.root):
            raise _Forbidden(request_path)
        return target

    def open_resource(self, path: Path) -> tuple[BinaryIO, int, float | None]:
        """Open a file to serve; returns (binary stream, size in bytes, mtime or None). Raises OSError if absent."""
        f = open(path, "rb")
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            f.close()
            raise IsADirectoryError(str(path))
        return f, st.st_size, st.st_mtime

    @staticmethod
    def parse_range(header: str, size: int) -> tuple[int, int] | None:
        """Parse a ``Range`` header into (first, last) byte, both inclusive; None means serve everything.

        Raises :class:`RangeNotSatisfiable` when the range starts at or past the end of the file.
        """
        m = re.fullmatch(r"\s*bytes\s*=\s*(\d*)\s*-\s*(\d*)\s*", header)
        if not m or (not m[1] and not m[2]):
            return None  # malformed or multi-range: ignore it
        if not m[1]:  # suffix range: the last S bytes
            suffix = int(m[2])
            if suffix == 0 or size == 0:
                raise RangeNotSatisfiable(header)
            return max(0, size - suffix), size - 1
        first = int(m[1])
        if m[2] and int(m[2]) < first:
            return None  # invalid syntax: ignore it
        if first >= size:
            raise RangeNotSatisfiable(header)
        last = min(int(m[2]), size - 1) if m[2] else size - 1
        return first, last

    def copy_body(self, f: BinaryIO, start: int, length: int) -> None:
        """Write ``length`` bytes of ``f`` from ``start`` to the client."""
        f.seek(start)
        remaining = length
        while remaining > 0:
            block = f.read(min(self.chunk_size, remaining))
            if not block:
                break  # the file shrank while serving: close so the client sees a short body
            self.wfile.write(block)
            remaining -= len(block)
        if remaining:
            self.close_connection = True

    # -- request handling ----------------------------------------------------------------------

    def do_GET(self) -> None:
        """Serve a file, or the requested byte range of it."""
        self._serve(send_body=True)

    def do_HEAD(self) -> None:
        """Like GET without the body."""
        self._serve(send_body=False)

    def _plain(self, code: int, message: str, headers: dict[str, str] | None = None) -> None:
        body = f"{code} {message}\n".encode()
        self.send_response(code)
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _serve(self, send_body: bool) -> None:
        if self.headers.get("Content-Length", "0").strip() not in ("", "0"):
            self.close_connection = True  # we do not read request bodies, so do not reuse this connection
        try:
            try:
                path = self.resolve_path(self.path)
            except _Forbidden:
                self._plain(403, "Forbidden: the path leaves the served directory")
                return
            if path is None:
                self._plain(404, "Not Found")
                return
            try:
                f, size, mtime = self.open_resource(path)
            except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError):
                self._plain(404, "Not Found")
                return
            with f:
                etag = f'"{int((mtime or 0) * 1e6):x}-{size:x}"'
                headers = {"Accept-Ranges": "bytes", "ETag": etag}
                if mtime is not None:
                    headers["Last-Modified"] = email.utils.formatdate(mtime, usegmt=True)
                rng = None
                range_header = self.headers.get("Range")
                if_range = self.headers.get("If-Range")
                if range_header and (if_range is None or if_range.strip() in (etag, headers.get("Last-Modified"))):
                    try:
                        rng = self.parse_range(range_header, size)
                    except RangeNotSatisfiable:
                        self._plain(416, "Range Not Satisfiable", {**headers, "Content-Range": f"bytes */{size}"})
                        return
                if rng is None:
                    code, start, length = 200, 0, size
                else:
                    code, start, length = 206, rng[0], rng[1] - rng[0] + 1
                    headers["Content-Range"] = f"bytes {rng[0]}-{rng[1]}/{size}"
                self.send_response(code)
                for k, v in headers.items():
                    self.send_header(k, v)
                ctype = "application/json" if path.suffix == ".json" else "application/octet-stream"
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(length))
                self.end_headers()
                if send_body:
                    self.copy_body(f, start, length)
        except (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, TimeoutError):
            self.close_connection = True  # the client went away; nothing to answer

    def log_message(self, format: str, *args) -> None:
        """Quiet unless ``$CLUTTERBENCH_SERVE_LOG`` is set (then the usual stderr access log)."""
        if os.environ.get(SERVE_LOG_ENV):
            super().log_message(format, *args)


class _StoreServer(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def server_bind(self) -> None:
        # HTTPServer.server_bind does a reverse DNS lookup of the host, which can hang offline
        socketserver.TCPServer.server_bind(self)
        host, port = self.server_address[:2]
        self.server_name, self.server_port = str(host), port


class _StoreServer6(_StoreServer):
    address_family = socket.AF_INET6


def serve(
    directory: str | os.PathLike,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    handler_class: type[RangeRequestHandler] = RangeRequestHandler,
) -> http.server.ThreadingHTTPServer:
    """A threaded HTTP server sharing ``directory`` read-only with byte-range support; not yet started.

    Run ``server.serve_forever()`` (in a thread or the foreground), then ``shutdown()`` and
    ``server_close()``. ``port=0`` picks a free port: read it from ``server.server_address[1]``.
    """
    root = Path(directory).expanduser()
    if not root.is_dir():
        raise ValueError(f"cannot serve {str(directory)!r}: it is not a directory")
    cls = _StoreServer6 if ":" in host else _StoreServer
    return cls((host, port), partial(handler_class, directory=root.resolve()))
