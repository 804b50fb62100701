"""Torch-ready streaming datasets over webdataset shard files.

``ShardIterable`` streams decoded samples from a list of shards (see ``shards.py``) through a
``torch.utils.data.DataLoader``; a *view* turns each raw sample into a training item (or drops it).
Every epoch is an exact cover of the samples over all DDP ranks x DataLoader workers, whatever the
number of shards; see ``split_plan`` for the rule.

    ds = ShardIterable(shard_paths(d, load_manifest(d), "dynamics", "train"), view=pairs_view(), seed=0)
    loader = DataLoader(ds, batch_size=64, num_workers=2, collate_fn=collate)
    for epoch in range(epochs):
        ds.set_epoch(epoch)          # before iterating; not seen by persistent workers
        for batch in loader: ...

The reader parses tar headers itself (ustar, pax and GNU long names) from 4 MiB reads and decodes
``.npy`` members with a cached header parse plus ``np.frombuffer``: about 30 us per dynamics sample
(4 members, 14 kB) against about 400 us for ``tarfile`` + ``np.load`` or webdataset's ``.decode()``
(``bench/loader.py``). ``read_shard(path, engine="tarfile")`` is the reference built on
``tarfile``'s streaming mode; both give the same samples.

``ShardBatches`` is the batched fast path: the same split, but it yields ready batches (stacked
tensors) built per shard with numpy passes instead of per-sample Python: a whole-shard read, a
vectorised tar index, one npy header parse per field and shard, memcpy-speed gathers and a
vectorised scan for JSON scalars. About 6-9 us per dynamics sample on the 2-CPU bench machine
against about 40 us for ``ShardIterable`` + ``pairs_view`` + ``collate`` (``bench/loader.py``):

    ds = pairs_batches(shard_paths(d, load_manifest(d), "dynamics", "train"), batch_size=64, seed=0)
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        for batch in ds.loader(num_workers=2): ...   # batch["pts_i"]: (64, r, 3) f32, batch["key"]: list
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import mmap
import os
import tarfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

__all__ = [
    "Batch",
    "DirectionsView",
    "GraspsView",
    "PairsView",
    "ScenesView",
    "ShardBatches",
    "ShardIterable",
    "clutter_key",
    "collate",
    "decode_field",
    "decode_npy",
    "directions_view",
    "grasps_view",
    "identity",
    "load_scenes",
    "pairs_batches",
    "pairs_view",
    "read_shard",
    "scenes_view",
    "split_plan",
]

CHUNK = 4 << 20  # bytes read from a shard at a time by the fast reader
_BLOCK = 512
_ZERO_BLOCK = bytes(_BLOCK)
_USTAR = (b"ustar\x0000", b"ustar  \x00")  # POSIX ustar/pax, GNU


# ---------------------------------------------------------------------------------------------
# decoding

_json_decode = json.JSONDecoder().decode

_NPY_MAGIC = b"\x93NUMPY"
_NPY_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...], bool, int]] = {}
_NPY_HEADERS_MAX = 4096


def _parse_npy_header(header: bytes) -> tuple[np.dtype, tuple[int, ...], bool, int] | None:
    """(dtype, shape, fortran_order, count) of an .npy header, or None when np.load must handle it."""
    fp = io.BytesIO(header)
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    else:
        return None
    if dtype.hasobject:
        return None
    return dtype, tuple(shape), bool(fortran), int(np.prod(shape, dtype=np.int64))


def _npy_info(header: bytes) -> tuple[np.dtype, tuple[int, ...], bool, int] | None:
    """``_parse_npy_header`` through a cache keyed by the header bytes."""
    info = _NPY_HEADERS.get(header)
    if info is None:
        info = _parse_npy_header(header)
        if info is None:
            return None
        if len(_NPY_HEADERS) >= _NPY_HEADERS_MAX:
            _NPY_HEADERS.clear()
        _NPY_HEADERS[header] = info
    return info


def decode_npy(data: bytes | memoryview) -> np.ndarray:
    """An ``.npy`` payload as a fresh, writable array (same result as ``np.load(..., allow_pickle=False)``).

    The header of each distinct dtype/shape is parsed once and cached; the data is copied out of
    ``data`` with ``np.frombuffer``, so the array never pins the reader's buffer.
    """
    mv = memoryview(data)
    if len(mv) < 10 or mv[:6] != _NPY_MAGIC:
        raise ValueError(f"npy payload starts with {bytes(mv[:6])!r}; expected the .npy magic {_NPY_MAGIC!r}")
    if mv[6] == 1:
        offset = 10 + (mv[8] | (mv[9] << 8))
    else:
        if len(mv) < 12:
            raise ValueError(f"npy payload of {len(mv)} bytes is truncated; expected a complete .npy header")
        offset = 12 + int.from_bytes(mv[8:12], "little")
    info = _npy_info(bytes(mv[:offset]))
    if info is None:  # version 3 or object dtype: let numpy decide (object arrays are refused)
        return np.load(io.BytesIO(bytes(mv)), allow_pickle=False)
    dtype, shape, fortran, count = info
    if len(mv) - offset < count * dtype.itemsize:
        raise ValueError(f"npy payload holds {len(mv) - offset} data bytes; expected {count * dtype.itemsize} for {dtype}{list(shape)}")
    flat = np.frombuffer(mv, dtype=dtype, count=count, offset=offset)
    if fortran:
        return flat.reshape(shape[::-1]).T.copy(order="F")
    return flat.reshape(shape).copy()


def decode_field(name: str, data: bytes | memoryview) -> Any:
    """Decode one member payload by field name: ``*.npy`` to an array, ``json``/``*.json`` to a dict, else bytes."""
    if name == "npy" or name.endswith(".npy"):
        return decode_npy(data)
    if name == "json" or name.endswith(".json"):
        return _json_decode(str(data, "utf-8"))  # skips json.loads' encoding detection: shards hold UTF-8
    return bytes(data)


# ---------------------------------------------------------------------------------------------
# tar reading


def _split_name(name: str) -> tuple[str, str] | None:
    """(key, field) of a member name, split at the first dot of its base name (webdataset's rule)."""
    slash = name.rfind("/") + 1
    dot = name.find(".", slash)
    if dot < 0:
        return None
    return name[:dot], name[dot + 1:]


def _octal(field: bytes, path: Path, at: int) -> int:
    if field[:1] and field[0] & 0x80:  # GNU base-256 for sizes >= 8 GiB
        return int.from_bytes(field[1:], "big")
    text = field.rstrip(b"\x00 ").strip()
    try:
        return int(text, 8) if text else 0
    except ValueError:
        raise ValueError(f"shard {path} has a tar header at byte {at} with size field {field!r}; expected an octal number") from None


_PAX_CACHE: dict[bytes, tuple[str | None, int | None]] = {}


def _pax_records(data: bytes) -> tuple[str | None, int | None]:
    """(path, size) overrides of a pax extended header (other records, e.g. mtime, are ignored)."""
    hit = _PAX_CACHE.get(data)
    if hit is not None:
        return hit
    records, pos = {}, 0
    while pos < len(data) and data[pos] != 0:
        space = data.index(b" ", pos)
        length = int(data[pos:space])
        k, _, v = data[space + 1:pos + length - 1].partition(b"=")  # drop the trailing newline
        records[k.decode("utf-8")] = v.decode("utf-8", "surrogateescape")
        pos += length
    out = (records.get("path"), int(records["size"]) if "size" in records else None)
    if "path" not in records and len(_PAX_CACHE) < 256:  # per-member paths would only fill the cache
        _PAX_CACHE[data] = out
    return out


def _refill(f, rest: memoryview, size: int) -> tuple[bytearray, int]:
    """A new buffer holding ``rest`` then up to ``size`` more bytes of ``f`` (read straight into it), and its fill."""
    buf = bytearray(len(rest) + size)
    buf[:len(rest)] = rest
    n = len(rest)
    view = memoryview(buf)
    while n < len(buf):
        got = f.readinto(view[n:])
        if not got:
            break
        n += got
    return buf, n


def _iter_raw_fast(path: Path, chunk: int = CHUNK) -> Iterator[tuple[str, list[tuple[str, memoryview]]]]:
    """(key, [(field, payload), ...]) of each sample, parsing tar headers straight from big read chunks.

    Handles ustar (with name prefix), pax extended headers (path, size) and GNU long names; skips
    non-file members and names without a dot. Headers without the ustar magic must pass the tar
    checksum. Member parsing and grouping share one loop: this is the hot path of the loader.
    """
    key: str | None = None
    fields: list[tuple[str, memoryview]] = []
    with open(path, "rb", buffering=0) as f:
        buf = bytearray()
        mv = memoryview(buf)
        n = pos = 0  # len(buf), start of the next header in buf
        base = 0  # file offset of buf[0]
        long_name: str | None = None
        pax_path: str | None = None
        pax_size: int | None = None
        while True:
            if n - pos < _BLOCK:
                base += pos
                buf, n = _refill(f, mv[pos:n], chunk)
                mv, pos = memoryview(buf), 0
                if n < _BLOCK:
                    if bytes(mv[:n]).strip(b"\x00"):
                        raise ValueError(f"shard {path} ends inside a tar header at byte {base}; expected a complete tar file")
                    break
            magic = buf[pos + 257:pos + 265]
            if magic not in _USTAR:
                hdr = buf[pos:pos + _BLOCK]
                if hdr == _ZERO_BLOCK:
                    break
                if _octal(hdr[148:156], path, base + pos) != sum(hdr[:148]) + 256 + sum(hdr[156:]):
                    raise ValueError(f"shard {path} has a bad tar header checksum at byte {base + pos}; expected a tar file (re-download or regenerate it)")
            if pax_size is not None:
                size = pax_size
            else:
                try:
                    size = int(buf[pos + 124:pos + 135], 8)
                except ValueError:
                    size = _octal(buf[pos + 124:pos + 136], path, base + pos)
            start = pos + _BLOCK
            end = start + size
            if end > n:
                base += pos
                buf, n = _refill(f, mv[pos:n], max(chunk, end - n))
                mv = memoryview(buf)
                start, end, pos = start - pos, end - pos, 0
                if end > n:
                    raise ValueError(f"shard {path} ends inside a tar member at byte {base + n}; expected {end - n} more bytes")
            kind = buf[pos + 156]
            if kind == 48 or kind == 0 or kind == 55:  # regular file ('0', NUL, '7')
                if long_name is not None:
                    name = long_name
                elif pax_path is not None:
                    name = pax_path
                else:
                    name = buf[pos:pos + 100].split(b"\x00", 1)[0].decode("utf-8", "surrogateescape")
                    if buf[pos + 345] and magic == _USTAR[0]:  # POSIX ustar name prefix
                        name = buf[pos + 345:pos + 500].split(b"\x00", 1)[0].decode("utf-8", "surrogateescape") + "/" + name
                long_name = pax_path = pax_size = None
                dot = name.find(".", name.rfind("/") + 1)  # webdataset: key = name up to the base name's first dot
                if dot >= 0:
                    k = name[:dot]
                    if k != key:
                        if key is not None:
                            yield key, fields
                        key, fields = k, [(name[dot + 1:], mv[start:end])]
                    else:
                        field = name[dot + 1:]
                        for other, _ in fields:
                            if other == field:
                                raise ValueError(f"shard {path} repeats field {field!r} of sample {k!r}; expected each field once per sample")
                        fields.append((field, mv[start:end]))
            elif kind == 120:  # 'x': pax extended header for the next member
                pax_path, pax_size = _pax_records(bytes(mv[start:end]))
            elif kind == 76:  # 'L': GNU long name for the next member
                long_name = buf[start:end].split(b"\x00", 1)[0].decode("utf-8", "surrogateescape")
            elif kind != 103 and kind != 75:  # not 'g'/'K': directories, links, ...: skipped, like webdataset
                long_name = pax_path = pax_size = None
            pos = start + ((size + _BLOCK - 1) & ~(_BLOCK - 1))
    if key is not None:
        yield key, fields


def _iter_members_tarfile(path: Path) -> Iterator[tuple[str, bytes]]:
    """(name, payload) of each regular file member via ``tarfile`` in streaming mode (the reference reader)."""
    with open(path, "rb") as f, tarfile.open(fileobj=f, mode="r|") as tar:
        for info in tar:
            if info.isreg():
                yield info.name, tar.extractfile(info).read()


def _iter_raw(path: Path, engine: str = "fast") -> Iterator[tuple[str, list[tuple[str, Any]]]]:
    """(key, [(field, payload), ...]) of each sample: consecutive members grouped by key."""
    if engine == "fast":
        yield from _iter_raw_fast(path)
        return
    if engine != "tarfile":
        raise ValueError(f"reader engine {engine!r} is unknown; expected 'fast' or 'tarfile'")
    key = None
    fields: list[tuple[str, Any]] = []
    for name, data in _iter_members_tarfile(path):
        split = _split_name(name)
        if split is None:
            continue
        k, field = split
        if k != key:
            if key is not None:
                yield key, fields
            key, fields = k, []
        elif any(f == field for f, _ in fields):
            raise ValueError(f"shard {path} repeats field {field!r} of sample {k!r}; expected each field once per sample")
        fields.append((field, data))
    if key is not None:
        yield key, fields


def _decode(key: str, fields: list[tuple[str, Any]], shard: str, index: int) -> dict:
    out = {"__key__": key, "__shard__": shard, "__index__": index}
    for field, data in fields:
        if field.endswith(".npy") or field == "npy":
            out[field] = decode_npy(data)
        else:
            out[field] = decode_field(field, data)
    return out


def read_shard(path: str | os.PathLike, engine: str = "fast") -> Iterator[dict]:
    """Decoded samples of one shard in file order.

    Each sample is ``{"__key__": key, "__shard__": file name, "__index__": position in the shard,
    field: value, ...}`` with ``*.npy`` fields as numpy arrays and ``json``/``*.json`` as dicts (other
    fields stay bytes). Members are grouped by key, the name split at the first dot of its base name;
    members without a dot and non-file members are skipped. ``engine="tarfile"`` uses the standard
    library's streaming tar reader and ``np.load`` (slow, for reference).
    """
    path = Path(path)
    for index, (key, fields) in enumerate(_iter_raw(path, engine)):
        if engine == "tarfile":
            yield {"__key__": key, "__shard__": path.name, "__index__": index,
                   **{f: (np.load(io.BytesIO(d), allow_pickle=False) if f == "npy" or f.endswith(".npy") else decode_field(f, d))
                      for f, d in fields}}
        else:
            yield _decode(key, fields, path.name, index)


# ---------------------------------------------------------------------------------------------
# splitting


def split_plan(n_shards: int, n_consumers: int, consumer: int) -> list[tuple[int, int, int]]:
    """Which samples one consumer reads in an epoch: ``(position, stride, offset)`` triples.

    ``position`` indexes the epoch's shard order; the consumer keeps the samples of that shard whose
    index in the shard is ``offset`` modulo ``stride``. The rule, with S shards and n consumers
    (consumer = rank * num_workers + worker_id):

    * the first ``n * (S // n)`` shards of the order are split at shard level: consumer c reads
      positions c, c + n, c + 2n, ... whole (stride 1);
    * each of the remaining ``r = S % n`` shards is split at sample level among the consumers
      congruent to it modulo r: consumer c reads tail shard ``c % r`` and keeps the samples with
      index % k == c // r, where k is the number of consumers reading that shard.

    So with S >= n and n dividing S every shard is read once; with fewer shards than consumers (or
    a remainder) a tail shard is read by about n / r consumers, each decoding only its share.
    Together the consumers cover every sample exactly once.
    """
    if n_shards < 0:
        raise ValueError(f"shard count {n_shards} must be >= 0")
    if n_consumers < 1:
        raise ValueError(f"consumer count {n_consumers} must be >= 1")
    if not 0 <= consumer < n_consumers:
        raise ValueError(f"consumer {consumer} must be in [0, {n_consumers})")
    full = n_consumers * (n_shards // n_consumers)
    plan = [(p, 1, 0) for p in range(consumer, full, n_consumers)]
    r = n_shards - full
    if r:
        tail = consumer % r
        stride = len(range(tail, n_consumers, r))
        plan.append((full + tail, stride, consumer // r))
    return plan


def _dist_rank_world() -> tuple[int, int] | None:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return None


def identity(sample: dict) -> dict:
    """The default view: the raw decoded sample."""
    return sample


def _shuffled(items: Iterable, size: int, rng: np.random.Generator) -> Iterator:
    """A seeded shuffle buffer: fill ``size`` items, then emit a random one for each new item."""
    buf: list = []
    picks: list[int] = []
    for item in items:
        if len(buf) < size:
            buf.append(item)
            continue
        if not picks:
            picks = rng.integers(0, size, 4096).tolist()
        j = picks.pop()
        out, buf[j] = buf[j], item
        yield out
    order = rng.permutation(len(buf)).tolist()
    for j in order:
        yield buf[j]


class _ShardSplit(IterableDataset):
    """What ``ShardIterable`` and ``ShardBatches`` share: the shard list, rank and world size, the
    per-epoch shard order and the exact-cover split (``split_plan``) over ranks x DataLoader workers."""

    def _init_split(self, shards: list[str | os.PathLike], shuffle: bool, seed: int, rank: int | None, world_size: int | None,
                    samples: list[int] | None) -> None:
        self.shards = [Path(s) for s in shards]
        if not self.shards:
            raise ValueError("shard list is empty; expected at least one shard file")
        if seed < 0:
            raise ValueError(f"seed {seed} must be >= 0")
        if (rank is None) != (world_size is None):
            raise ValueError(f"rank {rank} and world_size {world_size} must be given together or both left out")
        if world_size is not None:
            if world_size < 1:
                raise ValueError(f"world_size {world_size} must be >= 1")
            if not 0 <= rank < world_size:
                raise ValueError(f"rank {rank} must be in [0, world_size {world_size})")
        if samples is not None:
            samples = [int(s) for s in samples]
            if len(samples) != len(self.shards):
                raise ValueError(f"samples lists {len(samples)} counts for {len(self.shards)} shards; expected one count per shard")
            if any(s < 0 for s in samples):
                raise ValueError(f"samples {samples} holds a negative count; expected counts >= 0")
        self.shuffle = shuffle
        self.seed = seed
        self.rank, self.world_size = rank, world_size
        self.samples = samples
        self.epoch = 0
        self._captured: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose shard order and shuffle the next iteration uses."""
        if epoch < 0:
            raise ValueError(f"epoch {epoch} must be >= 0")
        self.epoch = int(epoch)

    def num_samples(self) -> int:
        """Total samples over all shards (before any filter), from ``samples``."""
        if self.samples is None:
            raise ValueError("num_samples needs the per-shard sample counts; pass samples=[s['samples'] for s in manifest shards]")
        return sum(self.samples)

    def __getstate__(self) -> dict:
        # Pickled in the parent when a DataLoader starts spawned workers: record the process group
        # there, where it is initialised, so the workers split by the right rank.
        state = self.__dict__.copy()
        if self.rank is None and state.get("_captured") is None:
            state["_captured"] = _dist_rank_world()
        return state

    def rank_world(self) -> tuple[int, int]:
        """(rank, world_size) in force: explicit, else the process group's, else (0, 1)."""
        if self.rank is not None:
            return self.rank, self.world_size
        return self._captured or _dist_rank_world() or (0, 1)

    def consumer(self) -> tuple[int, int]:
        """(consumer id, consumer count) of the calling process (rank x DataLoader worker)."""
        rank, world = self.rank_world()
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        return rank * nw + wid, world * nw

    def shard_order(self) -> list[int]:
        """Shard indices in this epoch's order (the same on every rank and worker)."""
        if not self.shuffle:
            return list(range(len(self.shards)))
        return np.random.default_rng([self.seed, self.epoch, 0]).permutation(len(self.shards)).tolist()

    def plan(self, consumer: int, n_consumers: int) -> list[tuple[Path, int, int]]:
        """``(shard, stride, offset)`` that a consumer reads this epoch (see ``split_plan``)."""
        order = self.shard_order()
        return [(self.shards[order[p]], stride, offset) for p, stride, offset in split_plan(len(order), n_consumers, consumer)]


class ShardIterable(_ShardSplit):
    """Decoded, viewed samples streamed from shard files, an exact cover per epoch over ranks x workers.

    ``shards`` are shard files (e.g. ``manifest.shard_paths(...)``). ``view`` maps a raw sample (see
    ``read_shard``) to a training item, or to None to drop it; it runs after the split, so the
    unfiltered stream is what the ranks and workers partition. The split follows ``split_plan`` with
    consumer = rank * num_workers + worker_id over world_size * num_workers consumers; every rank
    must pass the same shard list and use the same DataLoader ``num_workers``. ``rank``/``world_size`` default to
    ``torch.distributed`` when it is initialised (read when the DataLoader hands the dataset to
    its workers or starts iterating), else 0 and 1.

    With ``shuffle`` the shard order is permuted per epoch from (seed, epoch), the same on every
    rank, and each consumer passes its items through a ``buffer_size`` shuffle buffer seeded from
    (seed, epoch, consumer). Without it each consumer reads its shards in the given order. The same
    seed and epoch give the same sequence. ``set_epoch`` must be called before the DataLoader
    starts iterating (persistent workers keep the epoch they started with).

    Ranks may get different numbers of items (shards differ in size, filters drop items): a DDP
    loop must stop all ranks together (e.g. a fixed step count or ``Join``).
    ``samples`` (per-shard sample counts, from the manifest) enables ``num_samples()``.
    """

    def __init__(self, shards: list[str | os.PathLike], view: Callable[[dict], Any | None] = identity, shuffle: bool = True,
                 seed: int = 0, buffer_size: int = 1000, rank: int | None = None, world_size: int | None = None,
                 samples: list[int] | None = None) -> None:
        super().__init__()
        self._init_split(shards, shuffle, seed, rank, world_size, samples)
        if buffer_size < 1:
            raise ValueError(f"buffer_size {buffer_size} must be >= 1")
        self.view = view
        self.buffer_size = buffer_size

    def _items(self, plan: list[tuple[Path, int, int]]) -> Iterator:
        view = self.view
        for path, stride, offset in plan:
            name = path.name
            for index, (key, fields) in enumerate(_iter_raw(path)):
                if stride > 1 and index % stride != offset:
                    continue
                item = view(_decode(key, fields, name, index))
                if item is not None:
                    yield item

    def __iter__(self) -> Iterator:
        c, n = self.consumer()
        items = self._items(self.plan(c, n))
        if self.shuffle and self.buffer_size > 1:
            return _shuffled(items, self.buffer_size, np.random.default_rng([self.seed, self.epoch, 1, c]))
        return items


# ---------------------------------------------------------------------------------------------
# collation


WIRE_BYTES = 1 << 20  # batches with at most this many tensor bytes pickle as one byte string (measured: cheaper below ~1 MiB)


def _rebuild_batch(blob: bytes, specs: list[tuple[str, int, int, torch.dtype | None, tuple[int, ...] | None]], plain: dict) -> Batch:
    flat = torch.frombuffer(bytearray(blob), dtype=torch.uint8) if blob else torch.empty(0, dtype=torch.uint8)
    out = Batch()
    for name, offset, nbytes, dtype, shape in specs:
        out[name] = plain[name] if dtype is None else flat[offset:offset + nbytes].view(dtype).view(shape)
    return out


class Batch(dict):
    """A collated batch: a plain dict of field -> tensor (or list), as returned by ``collate``.

    Pickling (what a DataLoader worker does to hand a batch to the main process) packs its CPU
    tensors into one byte string when they total at most ``WIRE_BYTES``: for small batches that is
    several times cheaper than torch's default of one shared-memory file descriptor per tensor.
    Larger batches pickle the default way.
    """

    def __copy__(self) -> Batch:
        return Batch(self)

    def __reduce__(self):
        specs: list = []
        parts: list = []
        plain = {}
        total = 0
        for name, v in self.items():
            if isinstance(v, torch.Tensor) and v.device.type == "cpu" and v.layout == torch.strided and not v.requires_grad:
                data = v.resolve_conj().resolve_neg().contiguous().reshape(-1).view(torch.uint8).numpy()
                pad = -total % 64  # keep every tensor's offset aligned for .view(dtype)
                if pad:
                    parts.append(bytes(pad))
                specs.append((name, total + pad, data.nbytes, v.dtype, tuple(v.shape)))
                parts.append(data)
                total += pad + data.nbytes
            else:
                specs.append((name, 0, 0, None, None))
                plain[name] = v
        if total > WIRE_BYTES:
            return Batch, (dict(self),)
        return _rebuild_batch, (b"".join(parts), specs, plain)


def collate(items: list[dict]) -> Batch:
    """Batch a list of item dicts: tensors and arrays stacked, numbers to a tensor, strings kept as lists.

    For ``DataLoader(ds, batch_size=..., collate_fn=collate)``. Tensors of one field must share a
    shape (variable-size fields such as scene points need batch_size=1 or a padding collate).
    """
    if not items:
        raise ValueError("collate got an empty batch; expected at least one item")
    out = Batch()
    for name, first in items[0].items():
        values = [it[name] for it in items]
        if isinstance(first, torch.Tensor):
            try:
                out[name] = torch.stack(values)
            except RuntimeError:
                shapes = sorted({tuple(v.shape) for v in values})
                raise ValueError(f"field {name!r} has shapes {shapes} in one batch; expected one shape (use batch_size=1 or pad)") from None
        elif isinstance(first, np.ndarray):
            out[name] = torch.from_numpy(np.stack(values))
        elif isinstance(first, (bool, int, float, np.number, np.bool_)):
            out[name] = torch.as_tensor(values)
        else:
            out[name] = values
    return out


# ---------------------------------------------------------------------------------------------
# batched fast path


class _TarIndex(NamedTuple):
    """The members of one shard buffer grouped into samples, as ``read_shard`` groups them."""

    keys: list[str]
    fields: list[str]  # field names: the columns of start and size
    start: np.ndarray  # (samples, fields) int64 offset of each payload in the buffer; -1 where a sample lacks the field
    size: np.ndarray  # (samples, fields) int64 payload bytes


_MAGIC_AT_256 = int(np.frombuffer(b"\x00" + _USTAR[0][:7], "<u8")[0])  # bytes 256-263 of a POSIX header: end of linkname, "ustar\0" "0"
_NAME_COLS = np.arange(100)
_OCTAL_WEIGHTS = 8.0 ** np.arange(10, -1, -1)  # exact in float64 for 11 digits


def _column(buf: np.ndarray, nblk: int, offset: int, dtype: Any) -> np.ndarray:
    """Bytes ``offset:offset+itemsize`` of every 512-byte block as one strided array (no copy)."""
    return np.ndarray((nblk,), dtype, buf, offset, (_BLOCK,))


def _index_vectorised(buf: np.ndarray) -> _TarIndex | None:
    """The index of a regular shard buffer in a few numpy passes, or None when ``_index_sequential`` must decide.

    Regular is what ``ShardSetWriter`` (webdataset's ``TarWriter``) writes: POSIX ustar headers with
    the magic, 11 octal size digits and no name prefix, for regular files, each one optionally after a
    pax header whose records set neither path nor size, all pax headers alike, then an end-of-archive
    block. The header blocks are predicted from the first sample's layout when every sample spans
    the same blocks (``_predicted_headers``), else found as the blocks with the magic; either way the
    chain check (each header's size leads exactly to the next header, the last to a zero block)
    rules out look-alike blocks inside payloads. Anything else (GNU long names, name prefixes,
    per-member pax paths, truncation, a repeated field, ...) returns None.
    """
    nblk = len(buf) // _BLOCK
    if nblk == 0:
        return None
    heads = _column(buf, nblk, 0, np.dtype((np.void, _HEAD)))
    cand = _predicted_headers(buf, nblk)
    if cand is not None:  # (samples, headers per sample) up to the end of the buffer: keep the samples before the first without magic
        head = heads[cand.ravel()].view(np.uint8).reshape(cand.shape + (_HEAD,))
        ok = (head[:, :, 256:264].copy().view("<u8")[..., 0] == _MAGIC_AT_256).all(1)
        ns = int(np.argmin(ok)) if not ok.all() else len(ok)
        index = _index_candidates(buf, nblk, cand[:ns].ravel(), head[:ns].reshape(-1, _HEAD)) if ns else None
        if index is not None:
            return index
    cand = np.flatnonzero(_column(buf, nblk, 256, "<u8") == _MAGIC_AT_256)
    return _index_candidates(buf, nblk, cand, heads[cand].view(np.uint8).reshape(-1, _HEAD))


_HEAD = 264  # header bytes read per member: name .. typeflag .. magic


def _predicted_headers(buf: np.ndarray, nblk: int) -> np.ndarray | None:
    """Header blocks of a shard whose samples all span the same blocks, predicted from the first
    sample (read header by header) and its stride: (samples that fit in the buffer, headers per
    sample); None if the first sample is unusual. ``_index_candidates`` verifies the prediction."""
    mv = memoryview(buf)
    magic = _MAGIC_AT_256.to_bytes(8, "little")
    rel: list[int] = []
    key = pax = boundary = None
    blk = 0
    while blk < nblk:
        hdr = mv[blk * _BLOCK:(blk + 1) * _BLOCK]
        if hdr[256:264].tobytes() != magic:
            return None
        try:
            size = int(hdr[124:135].tobytes(), 8)
        except ValueError:
            return None
        if hdr[156] == 120:  # pax header of the next member
            if pax is not None:
                return None
            pax = blk
        elif hdr[156] in (48, 0, 55):
            k = hdr[:100].tobytes().split(b"\x00", 1)[0].split(b".", 1)[0]
            if key is None:
                key = k
            elif k != key:
                boundary = pax if pax is not None else blk
                break
            if pax is not None:
                rel.append(pax)
                pax = None
            rel.append(blk)
        else:
            return None
        blk += 1 + (size + _BLOCK - 1) // _BLOCK
    if boundary is None:
        return None
    blk = boundary
    stride = blk  # sample 1 starts where the first sample's last member ended
    cand = np.arange(nblk // stride)[:, None] * stride + np.asarray(rel)[None, :]
    return cand[cand[:, -1] < nblk]


def _index_candidates(buf: np.ndarray, nblk: int, cand: np.ndarray, head: np.ndarray) -> _TarIndex | None:
    """``_index_vectorised`` from candidate header blocks with the magic (ascending; the true headers must be
    a prefix of them) and their first ``_HEAD`` bytes."""
    if len(cand) == 0 or cand[0] != 0:
        return None
    digits = head[:, 124:135] - np.uint8(48)
    if (digits > 7).any():
        return None
    size = (digits @ _OCTAL_WEIGHTS).astype(np.int64)
    nxt = cand + 1 + (size + _BLOCK - 1) // _BLOCK
    broken = np.flatnonzero(nxt[:-1] != cand[1:])
    last = int(broken[0]) if len(broken) else len(cand) - 1  # candidates after the end-of-archive block are ignored
    end = int(nxt[last])
    if end >= nblk or buf[end * _BLOCK:(end + 1) * _BLOCK].any():  # the chain must stop at an end-of-archive block
        return None
    cand, size, head = cand[:last + 1], size[:last + 1], head[:last + 1]
    kind = head[:, 156]
    regular = (kind == 48) | (kind == 0) | (kind == 55)
    if not regular.all():
        pax = kind == 120
        if not (regular | pax).all():
            return None
        p = np.flatnonzero(pax)
        if p[-1] == len(cand) - 1 or not regular[p + 1].all():
            return None
        s0 = int(size[p[0]])
        if s0 > _BLOCK or (size[p] != s0).any():
            return None
        if s0:
            records = _column(buf, nblk, 0, np.dtype((np.void, s0)))[cand[p] + 1]
            if not (records == records[0]).all():
                return None
            try:
                if _pax_records(records[0].tobytes()) != (None, None):
                    return None
            except ValueError:
                return None
    members, msize = cand[regular], size[regular]
    if _column(buf, nblk, 345, np.uint8)[members].any():  # ustar name prefixes
        return None
    names = head[regular, :100]
    start = (members + 1) * _BLOCK
    index = _group_periodic(names, start, msize)
    return index if index is not None else _group_general(names, start, msize)


_KEY_HASH = np.random.default_rng(0).random(100) + 1.0  # weights telling consecutive keys apart (equal hashes only cost a fallback)


def _group_periodic(names: np.ndarray, start: np.ndarray, size: np.ndarray) -> _TarIndex | None:
    """Group member names (rows of 100 bytes) when every sample has the same fields in the same order
    and all keys have one length (our writer's shards); None otherwise."""
    nm = len(names)
    row0 = names[0].tobytes()
    d = row0.find(b".")
    if d <= 0:
        return None
    key0 = row0[:d + 1]
    per = 1
    while per < nm and names[per, :d + 1].tobytes() == key0:  # members of the first sample
        per += 1
    if nm % per or b"/" in names[:per].tobytes():
        return None
    ns = nm // per
    keyb = np.ascontiguousarray(names[:, :d])
    raw = keyb.tobytes()
    if b"." in raw or b"\x00" in raw or b"/" in raw or not (names[:, d] == 46).all():
        return None
    tails = np.ascontiguousarray(names[:, d:]).tobytes()
    if tails != tails[:per * (100 - d)] * ns:  # the first sample's field sequence everywhere
        return None
    kb = keyb.reshape(ns, per, d)
    if per > 1 and not (kb[:, 1:] == kb[:, :1]).all():
        return None
    h = kb[:, 0].astype(np.float64) @ _KEY_HASH[:d]
    if ns > 1 and (h[1:] == h[:-1]).any():  # consecutive samples with one key (or a hash tie): the sequential walk decides
        return None
    fields = [names[j, d + 1:].tobytes().split(b"\x00", 1)[0].decode("utf-8", "surrogateescape") for j in range(per)]
    if len(set(fields)) != per or not all(fields):
        return None
    keys = [k.decode("utf-8", "surrogateescape") for k in keyb[::per].view(f"S{d}").ravel().tolist()]
    return _TarIndex(keys, fields, start.reshape(ns, per), size.reshape(ns, per))


def _group_general(names: np.ndarray, start: np.ndarray, size: np.ndarray) -> _TarIndex | None:
    """Group member names (rows of 100 bytes) into samples by webdataset's rule, vectorised; None for a repeated field."""
    nul = names == 0
    length = np.where(nul.any(1), nul.argmax(1), 100)
    inside = _NAME_COLS < length[:, None]
    slash = (names == 47) & inside
    if slash.any():
        last_slash = np.where(slash.any(1), 99 - slash[:, ::-1].argmax(1), -1)
        inside &= _NAME_COLS > last_slash[:, None]
    dots = (names == 46) & inside
    has_dot = dots.any(1)
    if not has_dot.all():  # names without a dot are skipped, as webdataset does
        names, dots, length, start, size = names[has_dot], dots[has_dot], length[has_dot], start[has_dot], size[has_dot]
        if len(names) == 0:
            return _TarIndex([], [], np.empty((0, 0), np.int64), np.empty((0, 0), np.int64))
    dot = dots.argmax(1)
    flen = length - dot - 1
    if flen.min() <= 0:
        return None
    keyb = names * (_NAME_COLS < dot[:, None])
    first = np.ones(len(names), bool)
    first[1:] = (keyb[1:] != keyb[:-1]).any(1)
    sample = np.cumsum(first) - 1
    ns = int(sample[-1]) + 1
    width = int(flen.max())
    fb = np.take_along_axis(names, np.minimum(dot[:, None] + 1 + np.arange(width), 99), 1)
    fb[np.arange(width) >= flen[:, None]] = 0
    uniq, fid = np.unique(np.ascontiguousarray(fb).view(np.dtype((np.void, width))).ravel(), return_inverse=True)
    nf = len(uniq)
    cell = sample * nf + fid.ravel()
    if np.bincount(cell, minlength=ns * nf).max() > 1:  # a repeated field: the sequential walk names it
        return None
    starts = np.full((ns, nf), -1, np.int64)
    starts.reshape(-1)[cell] = start
    sizes = np.zeros((ns, nf), np.int64)
    sizes.reshape(-1)[cell] = size
    fields = [u.tobytes().rstrip(b"\x00").decode("utf-8", "surrogateescape") for u in uniq]
    keys = [k.decode("utf-8", "surrogateescape") for k in np.ascontiguousarray(keyb[first]).view("S100").ravel().tolist()]
    return _TarIndex(keys, fields, starts, sizes)


def _index_sequential(buf: np.ndarray, path: Path) -> _TarIndex:
    """The index by walking the headers one at a time, with ``_iter_raw_fast``'s rules and errors, and
    stricter at the end: a file must end with an end-of-archive block (a shard cut at a member
    boundary is refused rather than read as a shorter shard)."""
    mv = memoryview(buf)
    n = len(buf)
    keys: list[str] = []
    rows: list[dict[str, tuple[int, int]]] = []
    seen: dict[str, None] = {}
    key: str | None = None
    current: dict[str, tuple[int, int]] = {}
    long_name: str | None = None
    pax_path: str | None = None
    pax_size: int | None = None
    pos = 0
    while True:
        if n - pos < _BLOCK:
            if mv[pos:n].tobytes().strip(b"\x00"):
                raise ValueError(f"shard {path} ends inside a tar header at byte {pos}; expected a complete tar file")
            raise ValueError(f"shard {path} ends at byte {n} without an end-of-archive block; expected a complete tar file "
                             "(truncated? re-download or regenerate it)")
        hdr = mv[pos:pos + _BLOCK].tobytes()
        magic = hdr[257:265]
        if magic not in _USTAR:
            if hdr == _ZERO_BLOCK:
                break
            if _octal(hdr[148:156], path, pos) != sum(hdr[:148]) + 256 + sum(hdr[156:]):
                raise ValueError(f"shard {path} has a bad tar header checksum at byte {pos}; expected a tar file (re-download or regenerate it)")
        if pax_size is not None:
            size = pax_size
        else:
            try:
                size = int(hdr[124:135], 8)
            except ValueError:
                size = _octal(hdr[124:136], path, pos)
        start = pos + _BLOCK
        end = start + size
        if end > n:
            raise ValueError(f"shard {path} ends inside a tar member at byte {n}; expected {end - n} more bytes")
        kind = hdr[156]
        if kind == 48 or kind == 0 or kind == 55:
            if long_name is not None:
                name = long_name
            elif pax_path is not None:
                name = pax_path
            else:
                name = hdr[:100].split(b"\x00", 1)[0].decode("utf-8", "surrogateescape")
                if hdr[345] and magic == _USTAR[0]:
                    name = hdr[345:500].split(b"\x00", 1)[0].decode("utf-8", "surrogateescape") + "/" + name
            long_name = pax_path = pax_size = None
            dot = name.find(".", name.rfind("/") + 1)
            if dot >= 0:
                k, field = name[:dot], name[dot + 1:]
                if k != key:
                    key, current = k, {}
                    keys.append(k)
                    rows.append(current)
                elif field in current:
                    raise ValueError(f"shard {path} repeats field {field!r} of sample {k!r}; expected each field once per sample")
                current[field] = (start, size)
                seen[field] = None
        elif kind == 120:
            pax_path, pax_size = _pax_records(mv[start:end].tobytes())
        elif kind == 76:
            long_name = mv[start:end].tobytes().split(b"\x00", 1)[0].decode("utf-8", "surrogateescape")
        elif kind != 103 and kind != 75:
            long_name = pax_path = pax_size = None
        pos = start + ((size + _BLOCK - 1) & ~(_BLOCK - 1))
    fields = sorted(seen)
    col = {f: i for i, f in enumerate(fields)}
    starts = np.full((len(rows), len(fields)), -1, np.int64)
    sizes = np.zeros((len(rows), len(fields)), np.int64)
    for i, row in enumerate(rows):
        for f, (s, z) in row.items():
            starts[i, col[f]] = s
            sizes[i, col[f]] = z
    return _TarIndex(keys, fields, starts, sizes)


def _index_tar(buf: np.ndarray, path: Path) -> _TarIndex:
    """Sample keys and payload offsets of a whole shard held in ``buf`` (vectorised when the shard is regular)."""
    index = _index_vectorised(buf)
    return index if index is not None else _index_sequential(buf, path)


def _npy_header_len(buf: np.ndarray, start: int, size: int) -> int | None:
    """Bytes of the .npy header of the payload at ``start``, or None when it is not a complete one."""
    if size < 10 or buf[start:start + 6].tobytes() != _NPY_MAGIC:
        return None
    if buf[start + 6] == 1:
        hl = 10 + int(buf[start + 8]) + (int(buf[start + 9]) << 8)
    elif size >= 12:
        hl = 12 + int.from_bytes(buf[start + 8:start + 12].tobytes(), "little")
    else:
        return None
    return hl if hl <= size else None


class _Specs:
    """(dtype, shape, data bytes) of the npy layouts met in one iteration, by id."""

    def __init__(self) -> None:
        self.items: list[tuple[np.dtype, tuple[int, ...], int]] = []
        self._ids: dict[tuple[np.dtype, tuple[int, ...]], int] = {}

    def id(self, dtype: np.dtype, shape: tuple[int, ...], count: int) -> int:
        got = self._ids.get((dtype, shape))
        if got is None:
            got = self._ids[(dtype, shape)] = len(self.items)
            self.items.append((dtype, shape, count * dtype.itemsize))
        return got


_MAX_LAYOUTS = 8  # distinct npy headers per field and shard gathered in bulk; samples beyond them decode one by one


def _npy_column(buf: np.ndarray, base: int, starts: np.ndarray, sizes: np.ndarray, specs: _Specs, path: Path,
                keys: list[str], field: str) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """Where one npy field's data lies for each sample: (data offset + base, layout id or -1, {sample: decoded array}).

    The header of the first unassigned sample is parsed, then every sample whose payload size and
    header bytes equal it (one vectorised comparison) shares its layout; this repeats for a few
    distinct headers. Samples left over, and those numpy must read itself (Fortran order, format
    version 3, truncated data), are decoded with ``decode_npy`` and filled in one by one.
    """
    k = len(starts)
    off = np.zeros(k, np.int64)
    spec = np.full(k, -1, np.int64)
    slow: dict[int, np.ndarray] = {}
    todo = np.ones(k, bool)
    for _ in range(_MAX_LAYOUTS):
        left = np.flatnonzero(todo)
        if not len(left):
            break
        j0 = int(left[0])
        s0, z0 = int(starts[j0]), int(sizes[j0])
        hl = _npy_header_len(buf, s0, z0)
        info = None
        if hl is not None:
            try:
                info = _npy_info(buf[s0:s0 + hl].tobytes())
            except ValueError:
                info = None
        if info is None or info[2] or z0 - hl < info[3] * info[0].itemsize:
            todo[j0] = False
            slow[j0] = _decode_member(buf, s0, z0, path, keys[j0], field)
            continue
        dtype, shape, _, count = info
        same = left[sizes[left] == z0]
        headers = np.ndarray((len(buf) - hl + 1,), np.dtype((np.void, hl)), buf, 0, (1,))[starts[same]]
        match = same[headers == headers[0]]
        spec[match] = specs.id(dtype, shape, count)
        off[match] = starts[match] + hl + base
        todo[match] = False
    for j in np.flatnonzero(todo).tolist():
        slow[j] = _decode_member(buf, int(starts[j]), int(sizes[j]), path, keys[j], field)
    return off, spec, slow


def _decode_member(buf: np.ndarray, start: int, size: int, path: Path, key: str, field: str) -> np.ndarray:
    try:
        return decode_npy(memoryview(buf)[start:start + size])
    except ValueError as e:
        raise ValueError(f"shard {path} sample {key!r} field {field!r}: {e}") from None


_NUMBER_CHARS = np.zeros(256, bool)
_NUMBER_CHARS[np.frombuffer(b"0123456789.eE+-", np.uint8)] = True
_NUMBER_WIDTH = 32  # longest number text read from a JSON scan


class _JsonScan(NamedTuple):
    text: np.ndarray  # the joined payloads (uint8, zero-padded)
    at: dict[str, np.ndarray]  # name -> offset in text of each sample's value, -1 where the object lacks the name


_MASKS: dict[int, np.ndarray] = {}


def _prefix_masks(width: int) -> np.ndarray:
    """Row n: n bytes of 0xFF then zeros, ``width`` bytes in all, as one void item per row (n = 0..width)."""
    masks = _MASKS.get(width)
    if masks is None:
        if len(_MASKS) > 64:
            _MASKS.clear()
        table = np.where(np.arange(width)[None, :] < np.arange(width + 1)[:, None], 255, 0).astype(np.uint8)
        masks = _MASKS[width] = table.view(np.dtype((np.void, width))).ravel()
    return masks


def _scan_json(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray, names: list[str]) -> _JsonScan | None:
    """Where the top-level values of ``names`` start in each JSON payload, found without parsing.

    The payloads are gathered into rows of one width, NUL-padded (JSON text cannot hold NUL), and
    each ``"name":`` is found from the colons with a few vectorised byte comparisons; in nested
    objects only matches at depth 1 outside strings count (quote parity: there are no escapes).
    None when the scan cannot be sure: a backslash, whitespace at a colon (not compact JSON), a
    colon not after a quote (e.g. in a string), a name twice in one object, very uneven sizes; the
    caller then parses with ``json``. The text is assumed to be valid JSON (it is not validated).
    """
    k = len(starts)
    if not k:
        return None
    width = int(sizes.max()) + 1
    if width > 4 * int(sizes.mean()) + 256 or int(starts.max()) + width > len(buf):
        return None
    text = np.zeros(k * width + _NUMBER_WIDTH, np.uint8)
    rows = text[:k * width].reshape(k, width)
    rows[:] = np.ndarray((len(buf) - width + 1,), np.dtype((np.void, width)), buf, 0, (1,))[starts].view(np.uint8).reshape(k, width)
    np.bitwise_and(rows, _prefix_masks(width)[sizes].view(np.uint8).reshape(k, width), out=rows)
    raw = text.tobytes()
    if b"\\" in raw:  # escapes
        return None
    colons = np.flatnonzero(text == 58)
    after = text[colons + 1]
    if (text[colons - 1] != 34).any() or ((after == 32) | (after == 10) | (after == 9) | (after == 13)).any():
        return None
    depth = parity = None
    if raw.count(b"{") != k or b"[" in raw or (rows[:, 0] != 123).any():  # not all flat objects: keep depth 1 only
        parity = np.cumsum(text == 34)  # odd at an opening quote
        outside = (parity & 1) == 0
        depth = np.cumsum(((text == 123) | (text == 91)) & outside, dtype=np.int64)
        depth -= np.cumsum(((text == 125) | (text == 93)) & outside, dtype=np.int64)
    at = {}
    for name in names:
        pattern = json.dumps(name).encode() + b":"
        if b"\\" in pattern:
            return None
        last = colons[text[colons - 2] == pattern[-3]] if len(pattern) > 3 else colons  # the name's last character first
        first = last[last >= len(pattern) - 1] - (len(pattern) - 1)
        first = first[np.ndarray((len(text) - len(pattern) + 1,), np.dtype((np.void, len(pattern))), text, 0, (1,))[first]
                      == np.void(pattern)]
        pos = first + len(pattern) - 1
        if depth is not None:
            keep = (depth[first] == 1) & ((parity[first] & 1) == 1)
            pos, first = pos[keep], first[keep]
        sample = first // width
        if len(sample) > 1 and not (np.diff(sample) > 0).all():
            return None
        where = np.full(k, -1, np.int64)
        where[sample] = pos + 1
        at[name] = where
    return _JsonScan(text, at)


def _json_numbers(text: np.ndarray, at: np.ndarray, dtype: np.dtype) -> np.ndarray | None:
    """The JSON scalars (``true``, ``false``, ``null``, numbers) starting at ``at`` in ``text`` as ``dtype``; None for other values."""
    c = text[at]
    t = c == 116
    if (t | (c == 102)).all():  # all booleans
        return t.astype(dtype)
    f, null = c == 102, c == 110
    num = (c == 45) | ((c >= 48) & (c <= 57))
    if not (t | f | null | num).all() or (null.any() and dtype.kind not in "fc"):
        return None
    integral = dtype.kind in "iub"
    out = np.empty(len(at), np.int64 if integral else np.float64)
    out[t], out[f] = 1, 0
    if null.any():
        out[null] = np.nan
    if num.any():
        w = np.ndarray((len(text) - _NUMBER_WIDTH + 1,), np.dtype((np.void, _NUMBER_WIDTH)), text, 0, (1,))[at[num]]
        w = w.view(np.uint8).reshape(-1, _NUMBER_WIDTH)
        ok = _NUMBER_CHARS[w]
        if ok.all(1).any():  # a number longer than the window
            return None
        w[np.arange(_NUMBER_WIDTH) >= ok.argmin(1)[:, None]] = 0
        try:
            out[num] = w.view(f"S{_NUMBER_WIDTH}").ravel().astype(out.dtype)
        except ValueError:
            return None
    return out.astype(dtype, copy=False)


def _json_dtype(d: Any) -> np.dtype:
    if isinstance(d, torch.dtype):
        try:
            return torch.empty(0, dtype=d).numpy().dtype
        except TypeError:
            raise ValueError(f"json field dtype {d} has no numpy equivalent; expected e.g. torch.float32 or torch.int64") from None
    return np.dtype(d)


def _readinto_all(f, dest: np.ndarray, chunk: int = 1 << 20) -> int:
    """Fill ``dest`` from ``f`` (1 MiB reads: measured a little faster than one big read); bytes read."""
    view = memoryview(dest)
    n = 0
    while n < len(view):
        got = f.readinto(view[n:n + chunk])
        if not got:
            break
        n += got
    return n


def _readahead(path: Path) -> None:
    """Ask the kernel to start reading a file into the page cache (returns at once)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_WILLNEED)
    except (OSError, AttributeError):
        return  # read-ahead is only a hint; platforms without it read normally
    finally:
        os.close(fd)


_ARENAS: list[np.ndarray] = []  # arenas of finished iterations, reused by the next (saves page faults per epoch)


class _Store:
    """Memory for the shards one consumer holds, as numbered spaces (numpy uint8 arrays).

    ``io="read"``: shards are read whole (one ``readinto``) into fixed regions of one arena, reused
    shard after shard, so a batch gathers from all held shards in one fancy-index; a shard larger
    than a region gets a space of its own. ``io="mmap"``: each shard is a read-only shared map of the
    file (MAP_POPULATE), one space each: no copy into user memory, a gather per shard.
    """

    def __init__(self, io: str, region: int, regions: int) -> None:
        self.io = io
        self.region = -(-region // 4096) * 4096
        self.spaces: dict[int, np.ndarray] = {}
        self.windows: dict[tuple[int, int], np.ndarray] = {}
        self.free: list[tuple[int, int]] = []
        self.arena: np.ndarray | None = None
        self._next = 0
        if io == "read" and self.region:
            need = self.region * regions
            for i, a in enumerate(_ARENAS):
                if need <= len(a) <= 2 * need:
                    self.arena = _ARENAS.pop(i)
                    break
            else:
                self.arena = np.empty(need, np.uint8)
            space = self._add(self.arena)
            self.free = [(space, b) for b in range(self.region * (regions - 1), -1, -self.region)]

    def _add(self, arr: np.ndarray) -> int:
        space, self._next = self._next, self._next + 1
        self.spaces[space] = arr
        return space

    def load(self, path: Path) -> tuple[int, int, np.ndarray]:
        """(space, offset, bytes) of a whole shard file now in memory."""
        if self.io == "mmap":
            with open(path, "rb") as f:
                if os.fstat(f.fileno()).st_size == 0:
                    return self._add(np.empty(0, np.uint8)), 0, np.empty(0, np.uint8)
                m = mmap.mmap(f.fileno(), 0, flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0), prot=mmap.PROT_READ)
            arr = np.frombuffer(m, np.uint8)
            return self._add(arr), 0, arr
        with open(path, "rb", buffering=0) as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                return self._add(np.empty(0, np.uint8)), 0, np.empty(0, np.uint8)
            with contextlib.suppress(OSError, AttributeError):  # an optional hint; reads work the same without it
                os.posix_fadvise(f.fileno(), 0, 0, os.POSIX_FADV_SEQUENTIAL)
            if size <= self.region:
                if not self.free:
                    self._grow()
                space, base = self.free.pop()
            else:
                space, base = self._add(np.empty(size, np.uint8)), 0
            dest = self.spaces[space][base:base + size]
            try:
                n = _readinto_all(f, dest)
            except BaseException:
                self.release(space, base)
                raise
        return space, base, dest[:n]

    def _grow(self) -> None:
        """One more region at the end of the arena (more shards held than regions): a copy, offsets stay valid."""
        old = self.arena
        self.arena = np.empty(len(old) + self.region, np.uint8)
        self.arena[:len(old)] = old
        self.spaces[0] = self.arena
        self.free.append((0, len(old)))
        for key in [k for k in self.windows if k[0] == 0]:
            del self.windows[key]

    def release(self, space: int, base: int) -> None:
        arr = self.spaces.get(space)
        if arr is None:
            return
        if self.io == "read" and arr is self.arena:
            self.free.append((space, base))
            return
        del self.spaces[space]
        for key in [k for k in self.windows if k[0] == space]:
            del self.windows[key]

    def window(self, space: int, nbytes: int) -> np.ndarray:
        """Every ``nbytes`` run of a space as one void item per start byte: ``window[offsets]`` is a memcpy gather."""
        w = self.windows.get((space, nbytes))
        if w is None:
            arr = self.spaces[space]
            w = self.windows[(space, nbytes)] = np.ndarray((len(arr) - nbytes + 1,), np.dtype((np.void, nbytes)), arr, 0, (1,))
        return w

    def close(self) -> None:
        self.windows.clear()
        self.spaces.clear()
        if self.arena is not None and len(_ARENAS) < 2:
            _ARENAS.append(self.arena)
        self.arena = None


class _Slot:
    """One held shard: where it is and what the consumer takes from it (``count`` samples, in file order)."""

    __slots__ = ("base", "count", "json", "keys", "last", "off", "path", "slow", "space", "spec")

    def __init__(self, path: Path, space: int, base: int) -> None:
        self.path, self.space, self.base = path, space, base
        self.count = 0
        self.keys: list[str] = []
        self.off: list[np.ndarray] = []
        self.spec: list[np.ndarray] = []
        self.slow: list[dict[int, np.ndarray]] = []
        self.json: dict[str, np.ndarray] = {}
        self.last = -1


def _to_tensor(arr: np.ndarray) -> torch.Tensor:
    if not arr.dtype.isnative:
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return torch.from_numpy(arr)


class _Pool:
    """The samples of the held shards not yet batched, one row each, in the order they will be batched.

    Columns of ``table``: slot, sample within the slot, space, then (data offset, layout id) per npy
    field. When shards join, the rows left and the new ones are shuffled together.
    """

    def __init__(self, store: _Store, specs: _Specs, fields: list[tuple[str, str]], json_fields: list[tuple[str, np.dtype]],
                 batch_size: int) -> None:
        self.store, self.specs, self.fields, self.batch_size = store, specs, fields, batch_size
        self.json_names = [n for n, _ in json_fields]
        self.table = np.empty((0, 3 + 2 * len(fields)), np.int64)
        self.json = {n: np.empty(0, d) for n, d in json_fields}
        self.keys: list[str] = []
        self.pos = 0
        self.uniform = [False] * len(fields)
        self.one_space = False
        self._new: list[tuple[int, _Slot]] = []

    @property
    def left(self) -> int:
        return len(self.table) - self.pos + sum(s.count for _, s in self._new)

    def add(self, sid: int, slot: _Slot) -> None:
        self._new.append((sid, slot))

    def settle(self, rng: np.random.Generator | None, held: dict[int, _Slot]) -> None:
        """Merge the shards added since the last call into the rows left (shuffled with ``rng``)."""
        tables, keys = [self.table[self.pos:]], self.keys[self.pos:]
        json_parts = {n: [self.json[n][self.pos:]] for n in self.json_names}
        for sid, slot in self._new:
            t = np.empty((slot.count, self.table.shape[1]), np.int64)
            t[:, 0], t[:, 1], t[:, 2] = sid, np.arange(slot.count), slot.space
            for i in range(len(self.fields)):
                t[:, 3 + 2 * i], t[:, 4 + 2 * i] = slot.off[i], slot.spec[i]
            tables.append(t)
            keys += slot.keys
            for n in self.json_names:
                json_parts[n].append(slot.json[n])
        self._new = []
        table = np.concatenate(tables)
        json_cols = {n: np.concatenate(p) if len(p) > 1 else p[0] for n, p in json_parts.items()}
        perm = rng.permutation(len(table)) if rng is not None and len(table) > 1 else None
        one_space = len(table) == 0 or bool((table[:, 2] == table[0, 2]).all())
        if perm is not None and not one_space:  # group each batch's rows by space: one gather per space, then one concatenate
            spaces = table[perm, 2]
            perm = perm[np.argsort((np.arange(len(perm)) // self.batch_size) * (int(spaces.max()) + 1) + spaces, kind="stable")]
        if perm is not None:
            table = table[perm]
            json_cols = {n: v[perm] for n, v in json_cols.items()}
            keys = [keys[i] for i in perm.tolist()]
        self.table, self.json, self.keys, self.pos = table, json_cols, keys, 0
        self.one_space = one_space
        if len(table):
            self.uniform = [bool(table[0, 4 + 2 * i] >= 0 and (table[:, 4 + 2 * i] == table[0, 4 + 2 * i]).all())
                            for i in range(len(self.fields))]
            slots = table[:, 0]
            for sid, slot in held.items():
                hits = np.flatnonzero(slots == sid)
                slot.last = int(hits[-1]) if len(hits) else -1

    def take(self, size: int, held: dict[int, _Slot]) -> Batch:
        lo = self.pos
        hi = self.pos = min(lo + size, len(self.table))
        rows = self.table[lo:hi]
        out = Batch()
        for i, (name, _) in enumerate(self.fields):
            out[name] = _to_tensor(self._gather(rows, i, name, held))
        for n in self.json_names:
            out[n] = torch.from_numpy(self.json[n][lo:hi].copy())
        out["key"] = self.keys[lo:hi]
        return out

    def _gather(self, rows: np.ndarray, i: int, name: str, held: dict[int, _Slot]) -> np.ndarray:
        off, spec = rows[:, 3 + 2 * i], rows[:, 4 + 2 * i]
        b = len(rows)
        if self.uniform[i] and self.one_space:  # the common case: one memcpy gather
            dtype, shape, nbytes = self.specs.items[int(spec[0])]
            if not nbytes:
                return np.empty((b,) + shape, dtype)
            return self.store.window(int(rows[0, 2]), nbytes)[off].view(dtype).reshape((b,) + shape)
        spaces = rows[:, 2]
        if self.uniform[i]:  # one layout, several spaces, rows grouped by space (see settle)
            dtype, shape, nbytes = self.specs.items[int(spec[0])]
            if not nbytes:
                return np.empty((b,) + shape, dtype)
            cuts = [0, *(np.flatnonzero(spaces[1:] != spaces[:-1]) + 1).tolist(), b]
            parts = [self.store.window(int(spaces[lo]), nbytes)[off[lo:hi]] for lo, hi in itertools.pairwise(cuts)]
            return (np.concatenate(parts) if len(parts) > 1 else parts[0]).view(dtype).reshape((b,) + shape)
        ids = np.unique(spec).tolist()
        slow_rows = np.flatnonzero(spec < 0).tolist()
        slow = [held[int(rows[r, 0])].slow[i][int(rows[r, 1])] for r in slow_rows]
        layouts = [self.specs.items[s] for s in ids if s >= 0]
        shapes = sorted({shape for _, shape, _ in layouts} | {a.shape for a in slow})
        if len(shapes) > 1:
            raise ValueError(f"field {name!r} has shapes {shapes} in one batch; expected one shape (shards whose arrays differ cannot share a batch)")
        shape = shapes[0]
        out = np.empty((b,) + shape, np.result_type(*[d for d, _, _ in layouts], *[a.dtype for a in slow]))
        for s in ids:
            if s < 0:
                continue
            dtype, _, nbytes = self.specs.items[s]
            mask = spec == s
            for space in np.unique(spaces[mask]).tolist():
                sel = mask & (spaces == space)
                if nbytes:
                    out[sel] = self.store.window(space, nbytes)[off[sel]].view(dtype).reshape((-1,) + shape)
        for r, a in zip(slow_rows, slow):
            out[r] = a
        return out


class ShardBatches(_ShardSplit):
    """Ready batches (stacked tensors) from shard files, an exact cover per epoch over ranks x workers.

    The batched fast path for training: ``ds.loader(num_workers=k)``, i.e. ``DataLoader(ds,
    batch_size=None, num_workers=k, collate_fn=identity)`` (a plain ``DataLoader(ds,
    batch_size=None)`` works too, about 1 us per sample slower). Each batch is a ``Batch`` dict
    with, for every npy field, a tensor stacking it over the batch (``(b, *array shape)``), every
    json field as a ``(b,)`` tensor, and ``key`` (list of sample keys); ``b`` is ``batch_size``
    except for each consumer's last batch (dropped with ``drop_last``: each rank x worker then drops
    fewer than ``batch_size`` samples). Arrays of one field with different shapes cannot share a
    batch (ValueError naming the field); different dtypes are promoted, like ``torch.stack``.

    ``fields``: the npy members to stack, e.g. ``("pts_i.npy", "pts_j.npy", "direction.npy")``; each
    batch names them without ``.npy`` (``pts_i``) unless given as a mapping ``{name: member}``.
    ``json_fields``: top-level scalars (numbers, booleans, null) of each sample's ``json_member``
    to return, as a mapping ``{name: dtype}`` (torch or numpy dtype; a list of names means
    float32), e.g. ``{"moved": torch.float32}``. ``filter`` keeps samples by their json: a mapping
    ``{name: value}`` keeps those whose json has that value or lacks the name (``{"adjacent":
    True}`` is ``pairs_view()``'s rule), a callable gets the parsed json dict and says whether to
    keep it. ``pairs_batches`` sets all three for dynamics pairs.

    The split is ``ShardIterable``'s (``split_plan`` over consumer = rank * num_workers + worker,
    the same shard order per (seed, epoch)), and the filter runs after it, so over all ranks and
    workers every sample passing the filter is in exactly one batch per epoch. With ``shuffle`` a
    consumer holds ``shuffle_shards_in_memory`` shards at a time (more while they have fewer
    samples left than a batch) and draws its batches from all their samples in an order seeded by
    (seed, epoch, consumer); when a shard's last sample is taken the next shard joins and the
    samples left are reshuffled with its samples. Without ``shuffle``, samples come in plan and
    file order, in full batches across shard boundaries.

    Speed (``bench/loader.py``): a shard is read whole (``io="read"``: ``readinto`` a reused arena,
    so a batch gathers from all held shards at once; ``io="mmap"``: a read-only shared map, no copy
    into user memory, one gather per held shard). Its tar headers are indexed in a few numpy passes
    (``_index_vectorised``: headers predicted from the first sample's layout, else found by their
    magic, then checked as a chain; other tar files take a per-header walk with ``read_shard``'s
    rules). Each npy field's header is parsed once per shard and checked per sample by comparing
    header bytes (other headers: another gather group, or ``decode_npy`` per sample), and a batch
    field is one memcpy-speed gather. JSON scalars and the filter come from one vectorised byte
    scan per shard (compact JSON as our writer makes it; escapes, spaces, non-scalar values and
    callables fall back to ``json.loads`` per sample). With ``readahead`` the kernel is asked to read
    the next shards of the plan ahead (``posix_fadvise``), overlapping disk reads with the work.
    Shards must be complete: a file without its end-of-archive block is refused.
    """

    def __init__(self, shards: list[str | os.PathLike], fields: Sequence[str] | Mapping[str, str], batch_size: int = 64,
                 json_fields: Mapping[str, Any] | Sequence[str] | None = None,
                 filter: Mapping[str, Any] | Callable[[dict], bool] | None = None, drop_last: bool = False,
                 shuffle: bool = True, seed: int = 0, shuffle_shards_in_memory: int = 2, rank: int | None = None,
                 world_size: int | None = None, samples: list[int] | None = None, json_member: str = "json",
                 io: str = "read", readahead: bool = True) -> None:
        super().__init__()
        self._init_split(shards, shuffle, seed, rank, world_size, samples)
        if batch_size < 1:
            raise ValueError(f"batch_size {batch_size} must be >= 1")
        if shuffle_shards_in_memory < 1:
            raise ValueError(f"shuffle_shards_in_memory {shuffle_shards_in_memory} must be >= 1")
        if io not in ("read", "mmap"):
            raise ValueError(f"io {io!r} is unknown; expected 'read' or 'mmap'")
        if isinstance(fields, str):
            raise TypeError(f"fields {fields!r} is one string; expected a sequence of npy member names")
        items = list(fields.items()) if isinstance(fields, Mapping) else [(f.removesuffix(".npy"), f) for f in fields]
        if isinstance(json_fields, Mapping):
            jf = [(str(n), _json_dtype(d)) for n, d in json_fields.items()]
        else:
            jf = [(str(n), np.dtype(np.float32)) for n in (json_fields or ())]
        names = [n for n, _ in items] + [n for n, _ in jf] + ["key"]
        if len(set(names)) != len(names):
            raise ValueError(f"batch names {names} repeat; expected distinct names for fields, json_fields and 'key'")
        if not (filter is None or callable(filter) or isinstance(filter, Mapping)):
            raise ValueError(f"filter {filter!r} must be None, a mapping {{json name: value}} or a callable on the json dict")
        self.fields = items
        self.json_fields = jf
        self.filter = dict(filter) if isinstance(filter, Mapping) else filter
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.shuffle_shards_in_memory = shuffle_shards_in_memory
        self.json_member = json_member
        self.io = io
        self.readahead = readahead

    def loader(self, num_workers: int = 0, **kwargs) -> DataLoader:
        """``DataLoader(self, batch_size=None, num_workers=num_workers, collate_fn=identity, **kwargs)``: batches as
        they are made. (Leaving out ``collate_fn`` works too, but torch's ``default_convert`` then walks every
        batch, key list included: about 1 us per sample.)"""
        kwargs.setdefault("collate_fn", identity)
        return DataLoader(self, batch_size=None, num_workers=num_workers, **kwargs)

    def __iter__(self) -> Iterator[Batch]:
        c, n = self.consumer()
        rng = np.random.default_rng([self.seed, self.epoch, 2, c]) if self.shuffle else None
        return self._batches(self.plan(c, n), rng)

    def _batches(self, plan: list[tuple[Path, int, int]], rng: np.random.Generator | None) -> Iterator[Batch]:
        if not plan:
            return
        region = max(p.stat().st_size for p, _, _ in plan) if self.io == "read" else 0
        hold = self.shuffle_shards_in_memory if self.shuffle else 1
        store = _Store(self.io, region, min(hold + 1, len(plan)))  # + 1: the next shard joins before the last rows are taken
        specs = _Specs()
        pool = _Pool(store, specs, self.fields, self.json_fields, self.batch_size)
        held: dict[int, _Slot] = {}
        sid = nxt = advised = 0
        try:
            while True:
                loaded = False
                while nxt < len(plan) and (len(held) < hold or pool.left < self.batch_size):
                    while self.readahead and advised < min(nxt + hold + 1, len(plan)):  # keep the kernel reading ahead
                        _readahead(plan[advised][0])
                        advised += 1
                    path, stride, offset = plan[nxt]
                    nxt += 1
                    slot = self._load(store, specs, path, stride, offset)
                    if slot.count == 0:
                        store.release(slot.space, slot.base)
                        continue
                    held[sid] = slot
                    pool.add(sid, slot)
                    sid += 1
                    loaded = True
                if loaded:
                    pool.settle(rng, held)
                left = pool.left
                if left == 0 or (left < self.batch_size and self.drop_last):
                    return
                batch = pool.take(self.batch_size, held)
                for done in [s for s, slot in held.items() if slot.last < pool.pos]:
                    slot = held.pop(done)
                    store.release(slot.space, slot.base)
                yield batch
        finally:
            store.close()

    def _load(self, store: _Store, specs: _Specs, path: Path, stride: int, offset: int) -> _Slot:
        """Read one shard, index it and work out what this consumer takes from it (after split and filter)."""
        space, base, buf = store.load(path)
        slot = _Slot(path, space, base)
        try:
            index = _index_tar(buf, path)
            sel = np.arange(offset, len(index.keys), stride)
            if self.json_fields or self.filter is not None:
                sel, slot.json = self._json(buf, index, sel, path)
            keys = [index.keys[i] for i in sel.tolist()]
            for name, member in self.fields:
                starts, sizes = self._member(index, sel, keys, member, path)
                off, spec, slow = _npy_column(buf, base, starts, sizes, specs, path, keys, member)
                slot.off.append(off)
                slot.spec.append(spec)
                slot.slow.append(slow)
            slot.keys, slot.count = keys, len(keys)
        except BaseException:
            store.release(space, base)
            raise
        return slot

    @staticmethod
    def _member(index: _TarIndex, sel: np.ndarray, keys: list[str], member: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
        if not len(sel):
            return np.empty(0, np.int64), np.empty(0, np.int64)
        if member not in index.fields:
            raise ValueError(f"shard {path} has no {member!r} members (its fields: {index.fields}); expected every sample to have it")
        col = index.fields.index(member)
        starts, sizes = index.start[sel, col], index.size[sel, col]
        missing = np.flatnonzero(starts < 0)
        if len(missing):
            raise ValueError(f"shard {path} sample {keys[int(missing[0])]!r} has no {member!r} member; expected every sample to have it")
        return starts, sizes

    def _json(self, buf: np.ndarray, index: _TarIndex, sel: np.ndarray, path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(samples kept by the filter, {json field: values}) for the split's samples ``sel``."""
        keys = [index.keys[i] for i in sel.tolist()]
        starts, sizes = self._member(index, sel, keys, self.json_member, path)
        flt = self.filter
        got = None
        if not callable(flt) and all(isinstance(v, (bool, int, float, np.bool_, np.number)) for v in (flt or {}).values()):
            got = self._json_fast(buf, starts, sizes, flt or {})
        if got is None:
            mv = memoryview(buf)
            got = self._json_parsed([mv[s:s + z] for s, z in zip(starts.tolist(), sizes.tolist())], keys, path)
        keep, values = got
        if keep is not None:
            sel = sel[keep]
            values = {n: v[keep] for n, v in values.items()}
        return sel, values

    def _json_fast(self, buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray,
                   flt: dict) -> tuple[np.ndarray | None, dict[str, np.ndarray]] | None:
        names = list(dict.fromkeys([n for n, _ in self.json_fields] + list(flt)))
        scan = _scan_json(buf, starts, sizes, names)
        if scan is None:
            return None
        values = {}
        for name, dtype in self.json_fields:
            at = scan.at[name]
            if (at < 0).any():
                return None  # let json report the sample
            v = _json_numbers(scan.text, at, dtype)
            if v is None:
                return None
            values[name] = v
        keep = None
        for name, want in flt.items():
            at = scan.at[name]
            present = at >= 0
            v = np.full(len(at), np.nan)
            if present.any():
                got = _json_numbers(scan.text, at[present], np.dtype(np.float64))
                if got is None:
                    return None
                v[present] = got
            ok = ~present | (v == float(want))
            keep = ok if keep is None else keep & ok
        return keep, values

    def _json_parsed(self, payloads: list, keys: list[str], path: Path) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
        metas = []
        for key, p in zip(keys, payloads):
            try:
                metas.append(_json_decode(str(p, "utf-8")))
            except ValueError as e:
                raise ValueError(f"shard {path} sample {key!r} has a {self.json_member!r} member that is not JSON: {e}") from None
        values = {}
        for name, dtype in self.json_fields:
            col = []
            for key, meta in zip(keys, metas):
                try:
                    col.append(meta[name])
                except (KeyError, TypeError, IndexError):
                    raise ValueError(f"shard {path} sample {key!r} has no json field {name!r}; expected it in every sample") from None
            try:
                values[name] = np.asarray(col, dtype=dtype).reshape(len(col))
            except (TypeError, ValueError) as e:
                raise ValueError(f"shard {path} json field {name!r} does not convert to {dtype}: {e}") from None
        flt = self.filter
        if flt is None:
            return None, values
        if callable(flt):
            keep = np.fromiter((bool(flt(m)) for m in metas), bool, len(metas))
        else:
            keep = np.fromiter((all(m.get(k, v) == v for k, v in flt.items()) for m in metas), bool, len(metas))
        return keep, values


def pairs_batches(shards: list[str | os.PathLike], batch_size: int = 64, adjacent_only: bool = True, **kwargs) -> ShardBatches:
    """``ShardBatches`` of ``dynamics`` samples with ``pairs_view``'s fields and rule: ``pts_i``, ``pts_j``
    (b,r,3) f32, ``direction`` (b,3) f32, ``moved`` (b,) f32, ``key``; non-adjacent pairs dropped
    when ``adjacent_only``. Other arguments go to ``ShardBatches``."""
    return ShardBatches(shards, fields=("pts_i.npy", "pts_j.npy", "direction.npy"), batch_size=batch_size,
                        json_fields={"moved": torch.float32}, filter={"adjacent": True} if adjacent_only else None, **kwargs)


# ---------------------------------------------------------------------------------------------
# views


def clutter_key(key: str) -> str:
    """The clutter key ``c<seed:09d>`` a sample key starts with."""
    return key.split("_", 1)[0]


def _scene(scenes: dict[str, dict], key: str) -> dict:
    ck = clutter_key(key)
    try:
        return scenes[ck]
    except KeyError:
        raise KeyError(f"scene {ck!r} of sample {key!r} is not in scenes; expected load_scenes() of the same split's clutters shards") from None


def _scalar(x: float | bool) -> torch.Tensor:
    return torch.from_numpy(np.array(x, dtype=np.float32))  # 3x faster than torch.tensor(x)


def _index(x: int) -> torch.Tensor:
    return torch.from_numpy(np.array(x, dtype=np.int64))


def _with_scene(out: dict, scenes: dict[str, dict] | None, key: str, obj: int) -> dict:
    if scenes is not None:
        sc = _scene(scenes, key)
        out["points"] = torch.from_numpy(sc["points"])
        out["mask"] = torch.from_numpy(sc["labels"] == obj)
    return out


class PairsView:
    """View of ``dynamics`` samples (see ``pairs_view``); a class so spawned DataLoader workers can pickle it."""

    def __init__(self, adjacent_only: bool = True) -> None:
        self.adjacent_only = adjacent_only

    def __call__(self, s: dict) -> dict | None:
        meta = s["json"]
        if self.adjacent_only and not meta.get("adjacent", True):
            return None
        return {"pts_i": torch.from_numpy(s["pts_i.npy"]), "pts_j": torch.from_numpy(s["pts_j.npy"]),
                "direction": torch.from_numpy(s["direction.npy"]), "moved": _scalar(meta["moved"]), "key": s["__key__"]}


class DirectionsView:
    """View of ``directions`` samples (see ``directions_view``)."""

    def __init__(self, scenes: dict[str, dict] | None = None) -> None:
        self.scenes = scenes

    def __call__(self, s: dict) -> dict:
        meta = s["json"]
        obj = int(meta["object"])
        out = {"directions": torch.from_numpy(s["directions.npy"]), "scores": torch.from_numpy(s["scores.npy"]),
               "object": _index(obj), "best": _index(int(meta["best"])), "key": s["__key__"]}
        return _with_scene(out, self.scenes, s["__key__"], obj)


class GraspsView:
    """View of ``grasps`` samples (see ``grasps_view``)."""

    def __init__(self, scenes: dict[str, dict] | None = None) -> None:
        self.scenes = scenes

    def __call__(self, s: dict) -> dict:
        meta = s["json"]
        obj = int(meta["object"])
        out = {"point": torch.from_numpy(s["point.npy"].astype(np.float32, copy=False)),
               "rotation": torch.from_numpy(s["rotation.npy"].astype(np.float32, copy=False)),
               "success": _scalar(meta["success"]), "safe": _scalar(meta["safe"]), "disturbance": _scalar(meta["disturbance"]),
               "object": _index(obj), "key": s["__key__"]}
        return _with_scene(out, self.scenes, s["__key__"], obj)


class ScenesView:
    """View of ``clutters`` samples (see ``scenes_view``)."""

    def __call__(self, s: dict) -> dict:
        return {"points": torch.from_numpy(s["points.npy"]), "labels": torch.from_numpy(s["labels.npy"]),
                "adjacency": torch.from_numpy(s["adjacency.npy"].astype(bool)), "n": _index(int(s["json"]["n"])),
                "key": s["__key__"]}


def pairs_view(adjacent_only: bool = True) -> PairsView:
    """View of ``dynamics`` samples: ``pts_i``, ``pts_j`` (r,3) f32, ``direction`` (3,) f32, ``moved``
    (scalar f32 in {0, 1}) and ``key``; pairs not adjacent in the observation are dropped (None)
    when ``adjacent_only``."""
    return PairsView(adjacent_only)


def directions_view(scenes: dict[str, dict] | None = None) -> DirectionsView:
    """View of ``directions`` samples: ``directions`` (q,3) f32, ``scores`` (q,) f32, ``object`` and
    ``best`` (int64 scalars), ``key``; with ``scenes`` (from ``load_scenes``) also the clutter's
    ``points`` (N,3) f32 and ``mask`` (N,) bool of the object's points (labels == object)."""
    return DirectionsView(scenes)


def grasps_view(scenes: dict[str, dict] | None = None) -> GraspsView:
    """View of ``grasps`` samples: ``point`` (3,), ``rotation`` (3,3) f32, ``success``, ``safe`` (scalar
    f32 in {0, 1}), ``disturbance`` (scalar f32), ``object`` (int64 scalar), ``key``; with ``scenes``
    also ``points`` and ``mask`` as in ``directions_view``."""
    return GraspsView(scenes)


def scenes_view() -> ScenesView:
    """View of ``clutters`` samples: ``points`` (N,3) f32, ``labels`` (N,) int32, ``adjacency`` (n,n)
    bool, ``n`` (int64 scalar) and ``key``. N varies between clutters: batch with batch_size=1."""
    return ScenesView()


def load_scenes(shards: list[str | os.PathLike]) -> dict[str, dict]:
    """Clutter key -> ``{"points": (N,3) f32, "labels": (N,) i32}`` from ``clutters`` shards, for the
    ``scenes`` argument of ``directions_view`` and ``grasps_view``."""
    scenes: dict[str, dict] = {}
    for path in shards:
        for s in read_shard(path):
            scenes[s["__key__"]] = {"points": s["points.npy"], "labels": s["labels.npy"]}
    return scenes
