"""Dataset manifests: what a dataset holds, how it was made, and how to check it.

``manifest.json`` lists every shard with its sha256, size in bytes and sample count, plus the
generator config that made it. It is written last and atomically (temporary name, then rename),
so a directory with a manifest is a complete dataset.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

from .shards import sha256_file

FORMAT_VERSION = "1.0.0"
DYNAMICS_FORMAT_VERSION = "2.0.0"  # dynamics records with particles stored once per object (datagen/pipeline.py)
# major format -> the record kinds this clutterbench reads in it
READABLE = {"1": None, "2": {"dynamics"}}  # None: every kind
MANIFEST = "manifest.json"


class DatasetError(RuntimeError):
    """A dataset is missing, incomplete, corrupt or of the wrong format; the message names the fix."""


def _strict(obj):
    """NaN and infinities become null, so that every strict JSON reader (Node, jq, Go) parses the file."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """``data`` under a temporary name (this process's) renamed into place, after an fsync: a reader
    sees the old file or the whole new one, also with several writers and after a kill."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.partial")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """UTF-8 ``text``, written as :func:`write_bytes_atomic` writes."""
    write_bytes_atomic(path, text.encode("utf-8"))


def canonical_json(obj) -> str:
    """Strict JSON (NaN written as null), sorted keys, two-space indent: what every JSON file here holds."""
    return json.dumps(_strict(obj), indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    """:func:`canonical_json`, written as :func:`write_bytes_atomic` writes."""
    write_text_atomic(path, canonical_json(obj))


def manifest_sha256(manifest: dict | str | os.PathLike) -> str:
    """sha256 of a manifest as written: the bytes of a manifest file, or for a dict the bytes
    :func:`write_json_atomic` writes for it (the same thing for every manifest this project writes).
    Lineage entries record it, and downloads compare it."""
    if isinstance(manifest, dict):
        return hashlib.sha256(canonical_json(manifest).encode("utf-8")).hexdigest()
    return sha256_file(manifest)


def load_manifest(directory: str | os.PathLike) -> dict:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{directory} holds no {MANIFEST}, so it is not a complete dataset; generate it with `clutterbench datagen` "
                           "or fetch it with `clutterbench data download`")
    with open(path) as f:
        m = json.load(f)
    major = str(m.get("format_version", "?")).split(".")[0]
    if major not in READABLE or (READABLE[major] is not None and m.get("kind") not in READABLE[major]):
        raise DatasetError(
            f"{path} has format version {m.get('format_version')!r} for a {m.get('kind', '?')} dataset, but this clutterbench "
            f"reads {FORMAT_VERSION} (every kind) and {DYNAMICS_FORMAT_VERSION} (dynamics); regenerate the dataset with this version"
        )
    return m


def shard_paths(directory: str | os.PathLike, manifest: dict, stream: str, split: str) -> list[Path]:
    return [Path(directory) / s["file"] for s in manifest["shards"] if s["stream"] == stream and s["split"] == split]


def verify(directory: str | os.PathLike) -> list[str]:
    """Check every shard against the manifest; returns one sentence per problem (empty = verified)."""
    directory = Path(directory)
    m = load_manifest(directory)
    problems = []
    for s in m["shards"]:
        p = directory / s["file"]
        if not p.is_file():
            problems.append(f"shard {s['file']} is missing")
            continue
        size = p.stat().st_size
        if size != s["bytes"]:
            problems.append(f"shard {s['file']} has {size} bytes, manifest says {s['bytes']}")
            continue
        digest = sha256_file(p)
        if digest != s["sha256"]:
            problems.append(f"shard {s['file']} has sha256 {digest}, manifest says {s['sha256']}")
    return problems
