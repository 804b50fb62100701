"""The model zoo: a committed index of trained checkpoints (``zoo/index.json``), each with the
sha256 and size of every file and where to get it.

- ``url`` of an entry is either ``repo:<path>`` (the checkpoint is committed in this repository,
  e.g. the embedded defaults under ``zoo/weights/``) or a base URL (http(s), file://, a path; s3://
  and the like through fsspec) holding ``<base>/<name>/<file>``.
- ``pull`` copies a remote entry into the local zoo cache (``$CLUTTERBENCH_ZOO``, else
  ``~/.cache/clutterbench/zoo``), resuming interrupted transfers and checking every sha256.
- ``resolve(name)`` finds a checkpoint folder by name and verifies its files against the index
  before anything is loaded; ``load_checkpoint`` accepts zoo names through it.
- ``push`` publishes a checkpoint folder: copies its files to a destination directory (or into
  the repository) and writes its index entry.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from ..datasets.manifest import write_json_atomic
from ..datasets.shards import sha256_file
from .checkpoint import CARD, CONFIG, METRICS, WEIGHTS, CheckpointError

REPO_ROOT = Path(__file__).resolve().parent.parent
INDEX_FORMAT = "1.0.0"
FILES = (CONFIG, WEIGHTS, METRICS, CARD)
MAX_EMBEDDED_BYTES = 5 * 1024 * 1024


def index_path() -> Path:
    env = os.environ.get("CLUTTERBENCH_ZOO_INDEX")
    return Path(env).expanduser() if env else Path(__file__).resolve().parent / "index.json"


def cache_dir() -> Path:
    env = os.environ.get("CLUTTERBENCH_ZOO")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "clutterbench" / "zoo"


def load_index() -> dict:
    p = index_path()
    if not p.is_file():
        return {"format_version": INDEX_FORMAT, "models": {}}
    idx = json.loads(p.read_text())
    if str(idx.get("format_version", "")).split(".")[0] != INDEX_FORMAT.split(".")[0]:
        raise CheckpointError(f"zoo index {p} has format {idx.get('format_version')!r}; this clutterbench reads {INDEX_FORMAT}")
    return idx


def _entry(name: str) -> dict:
    models = load_index()["models"]
    if name not in models:
        raise CheckpointError(f"unknown zoo model {name!r}; the zoo has: {', '.join(sorted(models)) or '(none)'}")
    return models[name]


def _check_name(name: str) -> str:
    if not isinstance(name, str) or name.count(".") != 1 or "/" in name or name.startswith(".") or name.endswith("."):
        raise ValueError(f"zoo name {name!r} must look like ARCH.TAG, e.g. ldp-particle.kitchen")
    return name


def local_dir(name: str) -> Path:
    e = _entry(name)
    if e["url"].startswith("repo:"):
        return REPO_ROOT / e["url"][5:] / name
    return cache_dir() / name


def verify_files(directory: Path, files: dict) -> list[str]:
    problems = []
    for f, info in sorted(files.items()):
        p = directory / f
        if not p.is_file():
            problems.append(f"{f} is missing")
        elif p.stat().st_size != info["bytes"]:
            problems.append(f"{f} has {p.stat().st_size} bytes, the index says {info['bytes']}")
        elif sha256_file(p) != info["sha256"]:
            problems.append(f"{f} has sha256 {sha256_file(p)[:16]}…, the index says {info['sha256'][:16]}…")
    return problems


def resolve(name: str) -> Path:
    """The verified local folder of zoo model ``name``; errors say how to get it."""
    e = _entry(_check_name(name))
    d = local_dir(name)
    if not d.is_dir():
        raise CheckpointError(f"zoo model {name} is not in the local cache {d.parent}; fetch it with `clutterbench zoo pull {name}`")
    problems = verify_files(d, e["files"])
    if problems:
        raise CheckpointError(f"zoo model {name} at {d} does not match the index: {problems[0]}; "
                              f"run `clutterbench zoo pull {name}` to fetch it again")
    return d


def pull(name: str, base_url: str | None = None, progress: bool = True, retries: int = 5) -> Path:
    """Fetch zoo model ``name`` into the cache (a committed one is only verified)."""
    from tqdm import tqdm

    from ..datasets.download import Source, download_files
    from ..datasets.manifest import DatasetError

    e = _entry(_check_name(name))
    if e["url"].startswith("repo:") and base_url is None:
        return resolve(name)
    source = Source(base_url or e["url"], 30.0, retries)
    dest = cache_dir() / name
    dest.mkdir(parents=True, exist_ok=True)
    files = [{"file": f, **info} for f, info in sorted(e["files"].items())]
    with tqdm(total=sum(i["bytes"] for i in files), unit="B", unit_scale=True, desc=name, disable=not progress) as bar:
        try:
            download_files(source, (name,), files, dest, bar, retries, what=f"file of zoo model {name}:",
                           expected_by="the zoo index")
        except DatasetError as err:
            raise CheckpointError(str(err)) from None
    return resolve(name)


def push(checkpoint: str | os.PathLike, name: str, dest: str, summary: dict | None = None, replace: bool = False) -> dict:
    """Publish a checkpoint folder as zoo model ``name``: copy its files to ``dest`` (a directory;
    a path inside this repository is recorded as ``repo:``) and write the index entry.

    A name stands for one set of weights: publishing other weights under a name the index already has
    is refused unless ``replace``; the new entry then lists the weights it supersedes (``superseded``:
    their sha256 and training data, oldest first), so that a run that names the old sha256 can be
    traced. The same weights again (a refreshed card) need no ``replace``."""
    from .checkpoint import load_checkpoint

    _check_name(name)
    src = Path(checkpoint)
    model = load_checkpoint(src)  # a broken checkpoint is never published
    arch = json.loads((src / CONFIG).read_text())["arch"]
    if name.split(".")[0] != arch:
        raise ValueError(f"zoo name {name!r} must start with the checkpoint's architecture {arch!r}")
    files = {f: {"sha256": sha256_file(src / f), "bytes": (src / f).stat().st_size} for f in FILES if (src / f).is_file()}
    old = load_index()["models"].get(name)
    old_weights = (old or {}).get("files", {}).get(WEIGHTS, {}).get("sha256")
    superseded = list((old or {}).get("superseded", []))
    if old_weights and old_weights != files[WEIGHTS]["sha256"]:
        if not replace:
            raise ValueError(f"zoo model {name!r} is already published with other weights (sha256 {old_weights[:12]}, "
                             f"trained on {old.get('data') or 'unknown data'}); publish these under another tag, or "
                             f"replace it on purpose (zoo push --replace), which records the old weights as superseded")
        superseded.append({"weights_sha256": old_weights, "data": old.get("data", ""),
                           "manifest_sha256": old.get("manifest_sha256", "")})
    dest_dir = Path(dest).resolve()
    try:
        rel = dest_dir.relative_to(REPO_ROOT)
        url = f"repo:{rel.as_posix()}"
        size = sum(i["bytes"] for i in files.values())
        if size > MAX_EMBEDDED_BYTES:
            raise ValueError(f"checkpoint {src} is {size / 1e6:.1f} MB; embedded zoo models must be at most "
                             f"{MAX_EMBEDDED_BYTES / 1e6:.1f} MB (publish it to a remote base URL instead)")
    except ValueError as e:
        if "embedded zoo models" in str(e):
            raise
        url = dest_dir.as_uri()
    out = dest_dir / name
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in files:
        shutil.copyfile(src / f, tmp / f)
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)
    metrics = json.loads((src / METRICS).read_text()) if (src / METRICS).is_file() else {}
    cfg = json.loads((src / CONFIG).read_text())
    entry = {"arch": arch, "role": getattr(model, "ROLE", "?"), "url": url, "files": files,
             "params": sum(p.numel() for p in model.parameters()), "data": cfg.get("training", {}).get("data", ""),
             "manifest_sha256": cfg.get("training", {}).get("manifest_sha256", ""),
             "summary": summary if summary is not None else _summary(metrics)}
    if superseded:
        entry["superseded"] = superseded
    idx = load_index()
    idx["models"][name] = entry
    idx["models"] = dict(sorted(idx["models"].items()))
    write_json_atomic(index_path(), idx)
    return entry


def _summary(metrics: dict) -> dict:
    """Headline held-out numbers for the index (test split; val if there is no test). A checkpoint
    that carries a setting fitted on validation (a direction predictor's ``up_margin``) is summarised
    as it behaves, at that setting (``test_calibrated``)."""
    carried = (metrics.get("calibration") or {}).get("up_margin") is not None
    m = (metrics.get("test_calibrated") if carried else None) or metrics.get("test") or metrics.get("val") or {}
    return {k: v for k, v in m.items() if isinstance(v, (int, float)) and k in (
        "accuracy", "f1", "direction_success", "up_direction_success", "score_l1", "safe_f1", "value_l1",
        "pick_safe", "first_safe", "pick_safe_gain", "target_direction_success", "samples", "leaf_direction_success", "leaf_up_direction_success", "leaf_gain_over_up")}
