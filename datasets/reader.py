"""The one shard reader: samples of webdataset tar shards, and their decoding.

Every caller (training, evaluation, generation stages, datasheets, benchmarks, tools) reads shards
through this module. Tar iteration is webdataset's (``tar_file_iterator``, tarfile's streaming
mode); the key rule is webdataset's too (``base_plus_ext``): a member ``<key>.<field>`` belongs to
the sample named by its base name up to the first dot, and consecutive members with the same key
form one sample. The writer (:mod:`clutterbench.datasets.shards`) refuses keys with dots, so the
rule is never ambiguous.

Decoding: ``.json`` with :func:`json.loads`, ``.npy`` by parsing each distinct header once (cached)
and copying the data out with :func:`numpy.frombuffer`, the same arrays as ``np.load`` at a fraction
of its per-call cost (``bench/loader.py`` compares it with webdataset's ``.decode()`` in one run).
No other extension is read: shards hold no pickles.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
from webdataset.tariterators import base_plus_ext, tar_file_iterator

_NPY_MAGIC = b"\x93NUMPY"
_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...], bool, int]] = {}


def split_name(name: str) -> tuple[str, str]:
    """``(key, field)`` of a tar member name: the key rule of every reader of this project."""
    key, field = base_plus_ext(name)
    if key is None:
        raise ValueError(f"tar member {name!r} has no field after its key; expected a name like <key>.<field>.npy")
    return key, field


def _npy_header(header: bytes) -> tuple[np.dtype, tuple[int, ...], bool, int] | None:
    """(dtype, shape, fortran_order, count) of a version 1 or 2 header, or None (version 3: np.load reads it)."""
    info = _HEADERS.get(header)
    if info is None:
        fp = io.BytesIO(header)
        version = np.lib.format.read_magic(fp)
        if version not in ((1, 0), (2, 0)):
            return None
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(fp)
        if dtype.hasobject:
            raise ValueError(f"npy payload of dtype {dtype} holds Python objects; shards hold plain arrays only")
        info = dtype, tuple(shape), bool(fortran), int(np.prod(shape, dtype=np.int64))
        if len(_HEADERS) < 4096:
            _HEADERS[header] = info
    return info


def decode_npy(data: bytes | memoryview) -> np.ndarray:
    """An ``.npy`` payload as a fresh, writable array (what ``np.load(..., allow_pickle=False)`` gives)."""
    mv = memoryview(data)
    if len(mv) < 12 or mv[:6] != _NPY_MAGIC:
        raise ValueError(f"npy payload starts with {bytes(mv[:6])!r}; expected the .npy magic {_NPY_MAGIC!r}")
    offset = 10 + (mv[8] | (mv[9] << 8)) if mv[6] == 1 else 12 + int.from_bytes(mv[8:12], "little")
    info = _npy_header(bytes(mv[:offset]))
    if info is None:
        return np.load(io.BytesIO(bytes(mv)), allow_pickle=False)
    dtype, shape, fortran, count = info
    if len(mv) - offset < count * dtype.itemsize:
        raise ValueError(f"npy payload holds {len(mv) - offset} data bytes; expected {count * dtype.itemsize} for {dtype}{list(shape)}")
    flat = np.frombuffer(mv, dtype=dtype, count=count, offset=offset)
    return flat.reshape(shape[::-1]).T.copy(order="F") if fortran else flat.reshape(shape).copy()


def decode_field(field: str, data: bytes) -> Any:
    """A member's payload by its extension: ``.npy`` an array, ``.json`` a dict (or list, number)."""
    ext = field.rsplit(".", 1)[-1]
    if ext == "npy":
        return decode_npy(data)
    if ext == "json":
        return json.loads(data)
    raise ValueError(f"field {field!r} must end in .npy or .json (shards hold no other kind)")


def iter_raw(src: str | os.PathLike | bytes, fields: Iterable[str] | None = None) -> Iterator[tuple[str, dict[str, bytes]]]:
    """``(key, {field: bytes})`` of a tar shard (a path, or the bytes of one), samples in order.
    ``fields``: read only these fields (the others are skipped in the stream, not extracted); a
    sample with none of them is left out."""
    wanted = None if fields is None else frozenset(fields)
    select = None if wanted is None else (lambda name: base_plus_ext(name)[1] in wanted)
    stream = io.BytesIO(src) if isinstance(src, (bytes, bytearray, memoryview)) else open(src, "rb")
    with stream:
        key, sample = None, {}
        for member in tar_file_iterator(stream, select_files=select):
            k, field = split_name(member["fname"])
            if k != key and key is not None:
                yield key, sample
                sample = {}
            key = k
            sample[field] = member["data"]
        if key is not None:
            yield key, sample


def read_samples(paths: Iterable[str | os.PathLike], fields: Iterable[str] | None = None) -> Iterator[dict]:
    """Decoded samples (``{"__key__": key, field: array or dict}``) of shard files, in order."""
    fields = None if fields is None else tuple(fields)
    for path in paths:
        for key, raw in iter_raw(path, fields):
            yield {"__key__": key, **{f: decode_field(f, b) for f, b in raw.items()}}
