"""Share a dataset store (or the zoo's weights) read-only over HTTP: ``clutterbench data serve``.

A small threaded server with single byte-range support, so that :mod:`clutterbench.datasets.download`
can resume an interrupted transfer from the bytes it already holds.
"""

from __future__ import annotations

import email.utils
import http.server
import os
import re
import socket
import socketserver
import stat
import urllib.parse
from functools import partial
from pathlib import Path
from typing import BinaryIO

from .shards import TMP_SUFFIX

SERVE_LOG_ENV = "CLUTTERBENCH_SERVE_LOG"
CHUNK = 1 << 18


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
