"""Named, versioned datasets: ``<scenario>-<kind>@<version>``.

Where things live:

- **committed**: ``datasets/<name>/<version>/manifest.json`` in this repository (the package folder
  ``clutterbench/datasets``). A committed manifest is the dataset's identity: every shard's sha256,
  the generator config, the code and SAPIEN versions and the lineage. Shards are never committed.
- **store**: ``<store>/<name>/<version>/`` holds the manifest and the shards, generated here or
  downloaded. The store is ``--store``, else ``$CLUTTERBENCH_STORE``, else
  ``~/.cache/clutterbench/datasets``. A store directory with ``manifest.json`` is complete
  (the manifest is written last).
- **remote**: ``<base>/<name>/<version>/<file>`` on any http(s)/file base URL (``data download``).

Lineage: a derived dataset's manifest names its parents and the sha256 of their manifests. Opening
it checks that the parents at hand are the ones it was made from.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

from .manifest import FORMAT_VERSION, MANIFEST, DatasetError, load_manifest, manifest_sha256, shard_paths, verify

REGISTRY_DIR = Path(__file__).resolve().parent


def registry_dir() -> Path:
    """Where committed manifests live: ``$CLUTTERBENCH_REGISTRY`` if set (a team's own registry, or a
    test's), else this repository's ``datasets/`` folder."""
    env = os.environ.get("CLUTTERBENCH_REGISTRY")
    return Path(env).expanduser() if env else REGISTRY_DIR
STORE_ENV = "CLUTTERBENCH_STORE"  # where datasets live when no --store is given
KINDS = ("clutters", "directions", "dynamics", "grasps", "certificates")
_NAME = re.compile(r"^[a-z0-9][a-z0-9_]*(-[a-z0-9_]+)*$")
_VERSION = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)$")


def default_store() -> Path:
    env = os.environ.get(STORE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "clutterbench" / "datasets"


def check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"dataset name {name!r} must be lower-case words joined by '-', like 'kitchen-clutters'")
    return name


def check_version(version: str) -> str:
    if not isinstance(version, str) or not _VERSION.match(version):
        raise ValueError(f"dataset version {version!r} must be a semantic version MAJOR.MINOR.PATCH, like '0.1.0'")
    return version


def dataset_name(scenario: str, kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"unknown record kind {kind!r}; expected one of {', '.join(KINDS)}")
    return check_name(f"{scenario}-{kind}")


def parse_ref(ref: str) -> tuple[str, str]:
    """``"kitchen-clutters@0.1.0"`` -> ``("kitchen-clutters", "0.1.0")``."""
    if not isinstance(ref, str) or ref.count("@") != 1:
        raise ValueError(f"dataset reference {ref!r} must look like NAME@VERSION, e.g. kitchen-clutters@0.1.0")
    name, version = ref.split("@")
    try:
        return check_name(name), check_version(version)
    except ValueError as e:
        raise ValueError(f"dataset reference {ref!r}: {e}") from None


def is_ref(s: str) -> bool:
    return isinstance(s, str) and "@" in s and "/" not in s


def committed_manifest_path(name: str, version: str) -> Path:
    return registry_dir() / check_name(name) / check_version(version) / MANIFEST


def store_dir(store: str | os.PathLike | None, name: str, version: str) -> Path:
    return Path(store if store is not None else default_store()) / check_name(name) / check_version(version)


MISMATCH = ".mismatch"


def mismatch_dir(release_dir: Path) -> Path:
    """Where `datagen regenerate` keeps a rebuild whose bytes differ from the release at ``release_dir``."""
    return release_dir.with_name(release_dir.name + MISMATCH)


def committed() -> list[tuple[str, str]]:
    """(name, version) of every manifest committed in the repository, sorted."""
    out = []
    for p in sorted(registry_dir().glob(f"*/*/{MANIFEST}")):
        name, version = p.parent.parent.name, p.parent.name
        if _NAME.match(name) and _VERSION.match(version):
            out.append((name, version))
    return sorted(out, key=lambda nv: (nv[0], version_key(nv[1])))


def version_key(version: str) -> tuple[int, ...]:
    """A MAJOR.MINOR.PATCH version as a tuple that sorts in release order."""
    return tuple(int(x) for x in version.split("."))


def in_store(store: str | os.PathLike | None = None) -> list[tuple[str, str]]:
    root = Path(store if store is not None else default_store())
    out = []
    for p in sorted(root.glob(f"*/*/{MANIFEST}")) if root.is_dir() else []:
        name, version = p.parent.parent.name, p.parent.name
        if _NAME.match(name) and _VERSION.match(version):
            out.append((name, version))
    return out


@dataclasses.dataclass
class Dataset:
    """An opened dataset: its directory and manifest. ``store`` is the store it was found in (the folder
    holding ``<name>/<version>/``): its parents are looked up there first."""

    dir: Path
    manifest: dict

    @property
    def store(self) -> Path:
        return self.dir.parent.parent

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def version(self) -> str | None:
        return self.manifest.get("version")

    @property
    def kind(self) -> str | None:
        return self.manifest.get("kind")

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}" if self.version else str(self.dir)

    @property
    def manifest_sha256(self) -> str:
        return manifest_sha256(self.dir / MANIFEST)

    def shards(self, stream: str, split: str) -> list[Path]:
        return shard_paths(self.dir, self.manifest, stream, split)

    def splits(self) -> list[str]:
        return sorted({s["split"] for s in self.manifest["shards"]} | set(self.manifest.get("splits", {})))

    def verify(self) -> list[str]:
        return verify(self.dir)

    def parent(self, kind: str, store: str | os.PathLike | None = None) -> "Dataset":
        """The parent dataset of this ``kind``: from this dataset's own store, else from ``store``."""
        for p in self.manifest.get("lineage", []):
            if p.get("kind") == kind or p["name"].endswith(f"-{kind}"):
                return open_dataset(f"{p['name']}@{p['version']}", store=store, near=self)
        raise DatasetError(f"dataset {self.ref} has no {kind} parent in its lineage")


def _locate(name: str, version: str, store, near: "Dataset | Path | None") -> Path:
    """Store directory of name@version: in the store of ``near`` (a dataset, or a dataset directory)
    when it is there, else in ``store`` (default: :func:`default_store`)."""
    if near is not None:
        own = (near.store if isinstance(near, Dataset) else Path(near).parent.parent) / name / version
        if (own / MANIFEST).is_file():
            return own
    return store_dir(store, name, version)


def open_dataset(ref_or_dir: str | os.PathLike, store: str | os.PathLike | None = None, check_lineage: bool = True,
                 near: "Dataset | None" = None) -> Dataset:
    """Open ``NAME@VERSION`` (from the store of ``near``, a related dataset, when it is there, else from
    ``store``) or a dataset directory, checking format and lineage.

    Errors name the fix: generate or download a missing dataset, regenerate one whose parents
    changed, or regenerate one written by an incompatible format version.
    """
    s = str(ref_or_dir)
    if is_ref(s):
        name, version = parse_ref(s)
        d = _locate(name, version, store, near)
        if not (d / MANIFEST).is_file():
            how = (f"download it (`clutterbench data download {s}`) or rebuild it from the committed manifest "
                   f"(`clutterbench datagen regenerate {s}`)" if committed_manifest_path(name, version).is_file()
                   else f"make it with `clutterbench datagen {name.rsplit('-', 1)[-1]} ... --version {version}`")
            raise DatasetError(f"dataset {s} is not in the store {d.parent.parent}; {how}")
    else:
        d = Path(s)
        if not d.exists():
            raise DatasetError(f"dataset {s!r} is neither an existing directory nor a reference that must look like "
                               "NAME@VERSION, e.g. kitchen-clutters@0.1.0")
    m = load_manifest(d)
    ds = Dataset(d, m)
    if check_lineage:
        for p in m.get("lineage", []):
            pd = _locate(p["name"], p["version"], store, d)
            pref = f"{p['name']}@{p['version']}"
            if not (pd / MANIFEST).is_file():
                raise DatasetError(f"dataset {ds.ref} was made from {pref}, which is not in the store {pd.parent.parent}; "
                                   f"download or regenerate {pref} first")
            got = manifest_sha256(pd / MANIFEST)
            if got != p["manifest_sha256"]:
                raise DatasetError(f"dataset {ds.ref} was made from {pref} with manifest sha256 {p['manifest_sha256'][:16]}…, "
                                   f"but the {pref} at {pd} has {got[:16]}…; regenerate {ds.ref} from this parent "
                                   f"(or bump its version), or fetch the matching {pref}")
    return ds


def lineage_entry(parent: Dataset) -> dict:
    return {"name": parent.name, "version": parent.version, "kind": parent.kind, "manifest_sha256": parent.manifest_sha256}


__all__ = ["FORMAT_VERSION", "KINDS", "Dataset", "DatasetError", "open_dataset", "parse_ref", "default_store", "committed",
           "in_store", "store_dir", "committed_manifest_path", "lineage_entry", "version_key", "dataset_name", "check_version", "is_ref"]
