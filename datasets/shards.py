"""Byte-deterministic webdataset shards.

A sample is a dict ``{"__key__": key, "<field>.npy": array, "<field>.json": dict}``; keys contain no
dots (webdataset splits file names at the first dot). Arrays are written with ``np.save`` and JSON
with sorted keys, tar members with a fixed mtime/owner/mode, so the same samples give the same
bytes on every run. A shard is written under a temporary name and renamed when closed: a shard file
with its final name is always complete. Shards are read back by :mod:`clutterbench.datasets.reader`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import webdataset as wds

TMP_SUFFIX = ".partial"


def encode_field(name: str, value) -> bytes:
    if name == "npy" or name.endswith(".npy"):
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(value), allow_pickle=False)
        return buf.getvalue()
    if name == "json" or name.endswith(".json"):
        return json.dumps(value, sort_keys=True, separators=(",", ":")).encode("utf-8")
    raise ValueError(f"field {name!r} must end in .npy or .json (no pickles)")


def encode_sample(key: str, fields: dict) -> dict:
    if "." in key or not key:
        raise ValueError(f"sample key {key!r} must be non-empty and contain no dots")
    out = {"__key__": key}
    for name, value in fields.items():
        out[name] = encode_field(name, value)
    return out


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclasses.dataclass
class ShardInfo:
    file: str
    stream: str
    split: str
    sha256: str
    bytes: int
    samples: int

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _tar_writer(stream) -> wds.TarWriter:
    return wds.TarWriter(stream, user="clutterbench", group="clutterbench", mode=0o444, encoder=False, mtime=0.0)


def encode_tar(samples: list[tuple[str, dict]]) -> bytes:
    """Deterministic tar bytes of ``(key, fields)`` samples (a work unit, or a whole small shard)."""
    buf = io.BytesIO()
    tar = _tar_writer(buf)
    for key, fields in samples:
        tar.write(encode_sample(key, fields))
    tar.tarstream.close()
    return buf.getvalue()


class ShardSetWriter:
    """Writes ``<stream>-<split>-%06d.tar`` shards of at most ``maxcount`` samples into ``directory``."""

    def __init__(self, directory: str | os.PathLike, stream: str, split: str, maxcount: int = 1000):
        if maxcount < 1:
            raise ValueError(f"shard size {maxcount} must be a positive number of samples")
        self.dir = Path(directory)
        self.stream, self.split, self.maxcount = stream, split, maxcount
        self.shards: list[ShardInfo] = []
        self._stream = None
        self._tar = None
        self._count = 0

    def _open(self) -> None:
        name = f"{self.stream}-{self.split}-{len(self.shards):06d}.tar"
        self._name = name
        self._stream = open(self.dir / (name + TMP_SUFFIX), "wb")
        self._tar = _tar_writer(self._stream)
        self._count = 0

    def _finish(self) -> None:
        self._tar.close()  # writes the end-of-archive blocks; the stream we opened is ours to close
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        tmp = self.dir / (self._name + TMP_SUFFIX)
        final = self.dir / self._name
        os.replace(tmp, final)
        self.shards.append(ShardInfo(self._name, self.stream, self.split, sha256_file(final), final.stat().st_size, self._count))
        self._tar = self._stream = None

    def write(self, key: str, fields: dict) -> None:
        self.write_raw(key, encode_sample(key, fields))

    def write_raw(self, key: str, fields: dict[str, bytes]) -> None:
        """Write already-encoded fields (``{field: bytes}``, as :func:`iter_raw` yields them)."""
        if self._tar is None:
            self._open()
        self._tar.write({**fields, "__key__": key})
        self._count += 1
        if self._count >= self.maxcount:
            self._finish()

    def close(self) -> list[ShardInfo]:
        if self._tar is not None:
            self._finish()
        return self.shards
