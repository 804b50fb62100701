"""User meshes: a directory of OBJ/GLB/PLY files as object categories (ShapeNet, YCB, your own).

Layouts understood by :func:`scan_mesh_dir`:

- ShapeNetCore v2: ``<root>/<synset>/<model>/models/model_normalized.obj`` (category = synset id,
  or its name when ``<root>/taxonomy.json`` is present);
- a plain folder per category: ``<root>/<category>/<anything>.{obj,glb,gltf,ply}``.

:func:`mesh_geometry` loads one file, repairs what trimesh can repair (merged vertices, winding,
small holes), refuses what it cannot with the file named, centres and scales it to a requested
size, and decomposes it into convex parts: one hull when the mesh is convex (volume within 2% of
its hull), else CoACD, cached on disk by the hash of the normalised mesh and the CoACD settings.
The normalised mesh itself is the visual mesh (what cameras see) and gives the volume for the mass.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import trimesh

from .objects import ObjectGeometry

MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply")
COACD_CONCAVITY = 0.05  # CoACD's concavity threshold
CONVEX_TOLERANCE = 0.02


class BadMesh(ValueError):
    """A mesh file that cannot be used; the message names the file and the reason."""


def cache_dir() -> Path:
    """Where convex decompositions are cached: $CLUTTERBENCH_CACHE/convex or ~/.cache/clutterbench/convex."""
    base = os.environ.get("CLUTTERBENCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "clutterbench")
    return Path(base) / "convex"


@dataclasses.dataclass(frozen=True)
class MeshAsset:
    category: str
    model: str
    path: Path


def scan_mesh_dir(root: str | os.PathLike) -> list[MeshAsset]:
    """Every usable mesh file under ``root``, sorted (category, model)."""
    root = Path(root)
    if not root.is_dir():
        raise BadMesh(f"mesh directory {root} does not exist")
    names = {}
    tax = root / "taxonomy.json"
    if tax.is_file():
        for entry in json.loads(tax.read_text()):
            names[entry["synsetId"]] = entry["name"].split(",")[0].strip()
    assets = []
    for cat_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        shapenet = sorted(cat_dir.glob("*/models/model_normalized.obj"))
        if shapenet:
            cat = names.get(cat_dir.name, cat_dir.name)
            assets += [MeshAsset(cat, p.parent.parent.name, p) for p in shapenet]
            continue
        for p in sorted(cat_dir.rglob("*")):
            if p.suffix.lower() in MESH_SUFFIXES and p.is_file():
                assets.append(MeshAsset(cat_dir.name, str(p.relative_to(cat_dir).with_suffix("")), p))
    if not assets:
        raise BadMesh(f"no {'/'.join(MESH_SUFFIXES)} meshes found under {root} (expected <category>/<file> or the ShapeNetCore v2 layout)")
    return assets


def load_clean_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load, merge and repair; raise :class:`BadMesh` naming the file when it stays unusable."""
    path = Path(path)
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)  # check raw data before any clean-up
    except Exception as e:  # trimesh raises many types on bad files
        raise BadMesh(f"mesh file {path} could not be read ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise BadMesh(f"mesh file {path} holds no triangles")
    if not np.all(np.isfinite(loaded.vertices)):
        raise BadMesh(f"mesh file {path} has non-finite (NaN or inf) vertex coordinates")
    m = trimesh.Trimesh(vertices=loaded.vertices, faces=loaded.faces, process=True)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if not m.is_watertight:
        trimesh.repair.fill_holes(m)
    trimesh.repair.fix_normals(m)
    if not m.is_watertight:
        open_edges = int(len(trimesh.grouping.group_rows(m.edges_sorted, require_count=1)))
        raise BadMesh(f"mesh file {path} is not watertight after repair ({open_edges} open edges); close it or pick another file")
    if m.volume <= 0:
        raise BadMesh(f"mesh file {path} encloses no volume after repair")
    return m


def normalise(mesh: trimesh.Trimesh, size: float) -> trimesh.Trimesh:
    """Centre at the bounding-box centre and scale so the longest extent is ``size`` m."""
    m = mesh.copy()
    lo, hi = m.bounds
    m.apply_translation(-(lo + hi) / 2)
    m.apply_scale(size / float(np.max(hi - lo)))
    return m


def convex_parts(mesh: trimesh.Trimesh, concavity: float = COACD_CONCAVITY) -> list[np.ndarray]:
    """Convex decomposition of a watertight mesh, cached by mesh hash (vertex arrays per part)."""
    hull = mesh.convex_hull
    if mesh.volume >= (1 - CONVEX_TOLERANCE) * hull.volume:
        return [np.asarray(hull.vertices, dtype=np.float64)]
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    h.update(f"coacd-1.0.14:{concavity}:seed0".encode())
    path = cache_dir() / f"{h.hexdigest()[:24]}.npz"
    if path.is_file():
        with np.load(path) as z:
            return [z[k] for k in sorted(z.files, key=lambda s: int(s[1:]))]
    import coacd

    coacd.set_log_level("error")
    parts = [np.asarray(v, np.float64) for v, _ in coacd.run_coacd(coacd.Mesh(mesh.vertices, mesh.faces), threshold=concavity, seed=0)]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial.npz")
    np.savez(tmp, **{f"p{i}": p for i, p in enumerate(parts)})
    os.replace(tmp, path)
    return parts


def file_sha256(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def mesh_geometry(params: dict) -> ObjectGeometry:
    """Geometry of a ``mesh`` object: params ``path``, ``size`` (m), ``density`` (kg/m^3),
    ``friction`` and, to pin the exact file, ``sha256`` (checked when present)."""
    path = Path(params["path"])
    if not path.is_file():
        raise BadMesh(f"mesh file {path} does not exist")
    if "sha256" in params and file_sha256(path) != params["sha256"]:
        raise BadMesh(f"mesh file {path} has changed: sha256 {file_sha256(path)}, the clutter spec says {params['sha256']}")
    mesh = normalise(load_clean_mesh(path), float(params["size"]))
    geom = ObjectGeometry(category=params.get("category", "mesh"), parts=convex_parts(mesh),
                          density=float(params.get("density", 500.0)), friction=float(params.get("friction", 0.5)))
    geom.visual = mesh
    return geom
