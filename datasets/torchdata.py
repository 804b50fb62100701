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
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

__all__ = [
    "Batch",
    "DirectionsView",
    "GraspsView",
    "PairsView",
    "ScenesView",
    "ShardIterable",
    "clutter_key",
    "collate",
    "decode_field",
    "decode_npy",
    "directions_view",
    "grasps_view",
    "identity",
    "load_scenes",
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
    header = bytes(mv[:offset])
    info = _NPY_HEADERS.get(header)
    if info is None:
        parsed = _parse_npy_header(header)
        if parsed is None:  # version 3 or object dtype: let numpy decide (object arrays are refused)
            return np.load(io.BytesIO(bytes(mv)), allow_pickle=False)
        if len(_NPY_HEADERS) >= _NPY_HEADERS_MAX:
            _NPY_HEADERS.clear()
        info = _NPY_HEADERS[header] = parsed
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
