"""User mesh directories: layouts, repair and refusal, convex decomposition with a cache, real physics."""

import json

import numpy as np
import pytest
import trimesh

from clutterbench.datagen.meshes import BadMesh, file_sha256, load_clean_mesh, mesh_geometry, scan_mesh_dir
from clutterbench.datagen.objects import ObjectSpec, build_geometry
from clutterbench.datagen.probe import probe

from scenes import box, settled_spec


def bowl_mesh():
    prof = np.array([[0.0, 0.0], [0.06, 0.0], [0.08, 0.05], [0.072, 0.05], [0.054, 0.007], [0.0, 0.007]])
    return trimesh.creation.revolve(prof, sections=24)


@pytest.fixture
def mesh_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("CLUTTERBENCH_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "meshes"
    (root / "bowl").mkdir(parents=True)
    bowl_mesh().export(root / "bowl" / "b1.obj")
    (root / "block").mkdir()
    trimesh.creation.box((0.04, 0.05, 0.06)).export(root / "block" / "cube.ply")
    sn = root / "02880940" / "4b32d2c623b54dd4fe296ad57d60d898" / "models"
    sn.mkdir(parents=True)
    bowl_mesh().export(sn / "model_normalized.obj")
    (root / "taxonomy.json").write_text(json.dumps([{"synsetId": "02880940", "name": "bowl,bowls", "children": []}]))
    return root


def test_scan_both_layouts(mesh_dir):
    assets = scan_mesh_dir(mesh_dir)
    assert [(a.category, a.model) for a in assets] == [("bowl", "4b32d2c623b54dd4fe296ad57d60d898"), ("block", "cube"), ("bowl", "b1")]


def test_convex_mesh_is_one_hull_and_scaled(mesh_dir):
    g = mesh_geometry({"path": str(mesh_dir / "block" / "cube.ply"), "size": 0.12, "density": 700})
    assert len(g.parts) == 1
    assert np.isclose(g.extent().max(), 0.12) and np.isclose(g.mass, 700 * g.visual.volume)


def test_concave_mesh_decomposed_cached_and_hollow(mesh_dir):
    path = mesh_dir / "bowl" / "b1.obj"
    params = {"path": str(path), "size": 0.16, "sha256": file_sha256(path), "density": 900}
    g = mesh_geometry(params)
    assert len(g.parts) > 3, "a bowl needs several convex parts"
    cached = sorted((mesh_dir.parent / "cache" / "convex").glob("*.npz"))
    assert len(cached) == 1
    again = mesh_geometry(params)
    assert all(np.array_equal(a, b) for a, b in zip(g.parts, again.parts))
    assert sorted((mesh_dir.parent / "cache" / "convex").glob("*.npz")) == cached
    # the decomposition keeps the bowl hollow: a small box dropped in rests below the rim
    bowl = ObjectSpec("mesh", params)
    small, _ = box(0, 0, 0, (0.03, 0.03, 0.02))
    spec = settled_spec([bowl, small], np.array([[0, 0, 0.026, 1, 0, 0, 0], [0, 0, 0.08, 1, 0, 0, 0]], float))
    assert spec.poses[1, 2] < 0.035
    assert probe(spec.geometries(), spec.poses, 0, np.array([0, 0, 1.0])).translation[1] > 0.1


def test_changed_file_is_refused(mesh_dir):
    path = mesh_dir / "block" / "cube.ply"
    with pytest.raises(BadMesh, match="has changed"):
        build_geometry(ObjectSpec("mesh", {"path": str(path), "size": 0.1, "sha256": "0" * 64}))


@pytest.mark.parametrize("content, reason", [
    ("", "holds no triangles|could not be read"),
    ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "non-finite"),
])
def test_bad_files_are_refused_by_name(tmp_path, content, reason):
    p = tmp_path / "bad.obj"
    p.write_text(content)
    with pytest.raises(BadMesh, match=reason) as e:
        load_clean_mesh(p)
    assert str(p) in str(e.value)


def test_open_surface_beyond_repair_is_refused(tmp_path):
    m = trimesh.creation.box((0.1, 0.1, 0.1))
    m.update_faces(np.arange(len(m.faces)) < 6)  # half the box: three open faces
    p = tmp_path / "open.obj"
    m.export(p)
    with pytest.raises(BadMesh, match="not watertight after repair") as e:
        load_clean_mesh(p)
    assert str(p) in str(e.value)
