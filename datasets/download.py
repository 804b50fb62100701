"""Download datasets (and zoo checkpoints) into a local store, verified and resumable.

Remote layout: a dataset ``name`` at ``version`` is ``<base>/<name>/<version>/manifest.json`` plus the
shard files that manifest lists, next to it. The local store mirrors it: ``<store>/<name>/<version>/``
holds the same files. A local directory that holds ``manifest.json`` is a complete dataset, because the
manifest is always written last and atomically.

Every file goes to ``<file>.partial``; an interrupted transfer is continued from the bytes already there
(HTTP ``Range: bytes=N-``), and only a file whose size and sha256 match what the manifest (or the zoo
index) says is renamed to its final name. Sources: ``http://`` / ``https://`` URLs through ``requests``
(its urllib3 adapter retries refused connections and 408/429/5xx answers with backoff), ``file://`` URLs
and plain paths, and any other scheme through ``fsspec``. What stays this module's own is the resume: a
body that breaks off is continued from where it stopped, and only consecutive fruitless attempts count
against ``retries``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import stat
import sys
import time
import urllib.parse
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

from tqdm import tqdm

from .manifest import MANIFEST, DatasetError, manifest_sha256, write_json_atomic
from .shards import TMP_SUFFIX, sha256_file

CHUNK = 1 << 18
MAX_MANIFEST_BYTES = 64 << 20
USER_AGENT = "clutterbench-store/1"
BACKOFF_S = 0.1

# HTTP statuses worth retrying: the server may answer differently in a moment.
RETRY_STATUSES = frozenset({408, 425, 429, 500, 502, 503, 504})
# fsspec protocols and the pip package that implements each one.
_FSSPEC_BACKENDS = {
    "s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs", "abfs": "adlfs", "abfss": "adlfs",
    "hf": "huggingface_hub", "sftp": "paramiko", "ssh": "paramiko", "hdfs": "pyarrow", "webdav": "webdav4",
}
_SIMPLE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
_SHA256 = re.compile(r"[0-9a-fA-F]{64}")


# ----------------------------------------------------------------------------------------------
# checks and local files
# ----------------------------------------------------------------------------------------------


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


def file_ok(path: Path, size: int, sha256: str) -> bool:
    """``path`` is a regular file (not a link) of ``size`` bytes with this sha256."""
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
    """A failure worth another attempt (the connection broke, a timeout, retries of a request used up)."""


class _RangeRefused(Exception):
    """The server refused our Range request (416): the local prefix does not fit the remote file."""


class _Body:
    def __init__(self, stream, start: int, length: int | None, errors: tuple = (OSError, ValueError)):
        self.stream, self.start, self.length, self.errors = stream, start, length, errors

    def read(self, n: int) -> bytes:
        try:
            return self.stream.read(n)
        except self.errors as e:
            raise _Transient(f"the transfer broke off ({type(e).__name__}: {e})") from e

    def close(self) -> None:
        try:
            self.stream.close()
        except self.errors:
            pass  # closing a broken connection may fail again; nothing is lost

    def __enter__(self) -> _Body:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Source:
    """Where files come from: ``location(*parts)`` names one, ``open(location, offset)`` streams it."""

    def __init__(self, base: str, timeout: float, retries: int = 5):
        self.timeout, self.retries = timeout, retries
        split = urllib.parse.urlsplit(base)
        scheme = split.scheme.lower()
        if scheme in ("http", "https"):
            self.kind = "http"
            self.base = base.rstrip("/")
            self.session = _http_session(retries)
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
        import requests
        import urllib3

        headers = {"User-Agent": USER_AGENT, "Accept-Encoding": "identity"}
        if offset:
            headers["Range"] = f"bytes={offset}-"
        try:  # the session's adapter has already retried what a moment may fix: what is left is final
            resp = self.session.get(url, headers=headers, stream=True, timeout=self.timeout)
        except requests.RequestException as e:
            reason = getattr(e.args[0], "reason", None) if e.args else None
            raise DatasetError(f"could not download {url} after {self.retries} retries: "
                               f"the request failed ({reason or e})") from None
        length_header = resp.headers.get("Content-Length")
        length = int(length_header) if length_header and length_header.strip().isdigit() else None
        if resp.status_code == 200:
            return _Body(resp.raw, 0, length, (OSError, ValueError, requests.RequestException, urllib3.exceptions.HTTPError))
        if resp.status_code == 206 and offset:
            m = re.fullmatch(r"\s*bytes\s+(\d+)-(\d+)/(\d+|\*)\s*", resp.headers.get("Content-Range", ""))
            if m and int(m[1]) == offset:
                return _Body(resp.raw, offset, length, (OSError, ValueError, requests.RequestException,
                                                         urllib3.exceptions.HTTPError))
            resp.close()
            return self._open_http(url, 0)  # a range we did not ask for: start over with a plain request
        resp.close()
        if resp.status_code == 416 and offset:
            raise _RangeRefused(f"the server refused the range request from byte {offset} (HTTP 416)")
        more = f" after {self.retries} retries" if resp.status_code in RETRY_STATUSES else ""
        raise DatasetError(f"could not download {url}{more}: the server answered HTTP {resp.status_code} {resp.reason}")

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


def _http_session(retries: int):
    """A requests session whose adapter retries what a moment may fix before an answer arrives: refused or
    reset connections, timeouts, and 408/425/429/5xx answers (honouring Retry-After), ``retries`` times
    with backoff. A body that breaks off after the headers is not retried here; :func:`_download`
    resumes it from the bytes it got."""
    import requests
    from requests.adapters import HTTPAdapter
    from urllib3.util.retry import Retry

    retry = Retry(total=retries, connect=retries, read=retries, status=retries, other=0, backoff_factor=BACKOFF_S,
                  status_forcelist=sorted(RETRY_STATUSES), allowed_methods=frozenset({"GET"}), raise_on_status=False,
                  respect_retry_after_header=True)
    s = requests.Session()
    adapter = HTTPAdapter(max_retries=retry)
    s.mount("http://", adapter)
    s.mount("https://", adapter)
    return s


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


def _fetch_manifest(source: Source, url: str, retries: int) -> dict:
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


def _download(source: Source, url: str, part: Path, size: int, bar: tqdm, retries: int) -> None:
    """Bring ``part`` to the full body of ``url`` (resuming from what it holds); does not verify it."""
    failures = 0
    while True:
        have = _size(part)
        if have > size:  # more than promised: cannot be a prefix of the right file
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
# the public functions
# ----------------------------------------------------------------------------------------------


def download_files(source: Source, prefix: Sequence[str], files: Sequence[dict], dest: Path, bar: tqdm,
                   retries: int = 5, what: str = "shard", expected_by: str = "the manifest") -> None:
    """Bring each file ``{"file", "bytes", "sha256"}`` of ``<source>/<prefix...>/<file>`` to ``dest/<file>``.

    A file already there with the right size and sha256 is kept (and counted on ``bar``); any other is
    removed, downloaded to ``<file>.partial`` (resumed across attempts and runs), verified and only
    then renamed to its final name. A verified mismatch raises :class:`DatasetError` naming both
    sha256s and deletes the copy; a bad prefix left by an earlier run gets one clean download first.
    """
    for s in files:
        final = dest / s["file"]
        if file_ok(final, s["bytes"], s["sha256"]):
            bar.update(s["bytes"])
            continue
        part = dest / (s["file"] + TMP_SUFFIX)
        url = source.location(*prefix, s["file"])
        _remove_if_present(final)  # a wrong file never stays under the final name
        if _size(part) and not part.is_file():
            _remove_if_present(part)
        resumed = _size(part)
        bar.update(resumed)
        for attempt in (0, 1):
            _download(source, url, part, s["bytes"], bar, retries)
            got_bytes = _size(part)
            digest = sha256_file(part) if part.exists() else hashlib.sha256(b"").hexdigest()
            if got_bytes == s["bytes"] and digest == s["sha256"].lower():
                break
            bar.update(-got_bytes)
            _remove_if_present(part)
            if attempt == 0 and resumed:
                continue  # the prefix left by an earlier run was bad: one clean download from zero
            raise DatasetError(
                f"{what} {s['file']} downloaded from {url} has sha256 {digest} ({got_bytes} bytes) but "
                f"{expected_by} expects sha256 {s['sha256'].lower()} ({s['bytes']} bytes), "
                "so the copy was deleted"
            )
        os.replace(part, final)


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
    content, otherwise :class:`DatasetError` is raised naming both canonical sha256s. Shards are brought
    in by :func:`download_files`, with up to ``retries`` consecutive fruitless attempts each. The manifest
    is written last, atomically, so the directory is complete exactly when it holds ``manifest.json``.
    ``progress`` shows one tqdm bar over all bytes on stderr; ``timeout`` is the per-socket-operation
    network timeout in seconds.
    """
    _check_simple_name("name", name)
    _check_simple_name("version", version)
    if not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries {retries!r} must be a non-negative integer")
    source = Source(str(base_url), timeout, retries)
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
    if not all(file_ok(dest / s["file"], s["bytes"], s["sha256"]) for s in shards):
        # the directory is about to change: it must not claim to be complete meanwhile
        _remove_if_present(dest / MANIFEST)
    with tqdm(total=sum(s["bytes"] for s in shards), unit="B", unit_scale=True, unit_divisor=1024,
              desc=f"{name} {version}", disable=not progress, file=sys.stderr) as bar:
        download_files(source, (name, version), shards, dest, bar, retries)
    _remove_if_present(dest / (MANIFEST + TMP_SUFFIX))
    write_json_atomic(dest / MANIFEST, remote)
    return dest
