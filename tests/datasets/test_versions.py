"""Names, versions, lineage, the committed registry and the store, through the API and the CLI."""

import json
import shutil
import threading

import pytest

from clutterbench.cli import main
from clutterbench.datasets.manifest import DatasetError, write_json_atomic
from clutterbench.datasets.registry import committed, open_dataset, parse_ref
from clutterbench.datasets.serve import serve


@pytest.fixture
def store_copy(tiny_store, tmp_path):
    dst = tmp_path / "store"
    shutil.copytree(tiny_store, dst, ignore=shutil.ignore_patterns("datasheet.md"))
    return dst


@pytest.fixture
def registry(tmp_path, monkeypatch):
    reg = tmp_path / "registry"
    reg.mkdir()
    monkeypatch.setenv("CLUTTERBENCH_REGISTRY", str(reg))
    return reg


@pytest.mark.parametrize("ref, message", [
    ("kitchen-clutters", "must look like NAME@VERSION"),
    ("kitchen-clutters@1", "semantic version"),
    ("Kitchen@0.1.0", "lower-case words"),
    ("a@b@0.1.0", "must look like NAME@VERSION"),
])
def test_bad_references(ref, message):
    with pytest.raises(ValueError, match=message):
        parse_ref(ref)


def test_lineage_is_checked_when_a_parent_changes(store_copy):
    ds = open_dataset("demo-dynamics@0.1.0", store=store_copy)
    assert [p["name"] for p in ds.manifest["lineage"]] == ["demo-clutters", "demo-directions"]
    # a parent rebuilt differently (here: its manifest edited) breaks the child's lineage
    pm = store_copy / "demo-directions" / "0.1.0" / "manifest.json"
    m = json.loads(pm.read_text())
    m["generator"]["directions"] = 5
    write_json_atomic(pm, m)
    with pytest.raises(DatasetError, match=r"demo-dynamics@0.1.0 was made from demo-directions@0.1.0 with manifest sha256 .*"
                                           r"regenerate demo-dynamics@0.1.0"):
        open_dataset("demo-dynamics@0.1.0", store=store_copy)
    shutil.rmtree(store_copy / "demo-clutters")
    with pytest.raises(DatasetError, match="which is not in the store"):
        open_dataset("demo-grasps@0.1.0", store=store_copy)


def test_other_format_major_version_names_the_fix(store_copy):
    pm = store_copy / "demo-clutters" / "0.1.0" / "manifest.json"
    m = json.loads(pm.read_text())
    m["format_version"] = "2.0.0"
    write_json_atomic(pm, m)
    with pytest.raises(DatasetError, match="format version '2.0.0' for a clutters dataset, but this clutterbench reads 1.0.0 "
                                           r"\(every kind\) and 2.0.0 \(dynamics\); regenerate"):
        open_dataset("demo-clutters@0.1.0", store=store_copy)


def test_list_commit_and_refuse_rewriting_a_committed_version(store_copy, registry, capsys):
    st = ["--store", str(store_copy)]
    assert main(["data", "commit", "demo-clutters@0.1.0", *st]) == 0
    assert committed() == [("demo-clutters", "0.1.0")]
    assert (registry / "demo-clutters" / "0.1.0" / "manifest.json").read_bytes() == \
        (store_copy / "demo-clutters" / "0.1.0" / "manifest.json").read_bytes()
    capsys.readouterr()
    assert main(["data", "list", "--verify", *st]) == 0
    out = capsys.readouterr().out
    assert "| demo-clutters@0.1.0 | clutters | yes | yes | yes |" in out
    assert "| demo-grasps@0.1.0 | grasps | no | yes | yes |" in out
    # a committed dataset that a store lacks: the error names both ways to get it
    with pytest.raises(DatasetError, match=r"demo-clutters@0.1.0 is not in the store .*; download it \(`clutterbench "
                                           r"data download demo-clutters@0.1.0`\) or rebuild it from the committed "
                                           r"manifest \(`clutterbench datagen regenerate demo-clutters@0.1.0`\)"):
        open_dataset("demo-clutters@0.1.0", store=store_copy / "empty")
    # a different build under a committed version is refused: bump the version instead
    pm = store_copy / "demo-clutters" / "0.1.0" / "manifest.json"
    original = pm.read_bytes()
    m = json.loads(pm.read_text())
    m["code_version"] = "9.9.9"
    write_json_atomic(pm, m)
    assert main(["data", "list", *st]) == 0
    assert "| demo-clutters@0.1.0 | clutters | yes | other build |" in capsys.readouterr().out
    assert main(["data", "commit", "demo-clutters@0.1.0", *st]) == 2
    assert "bump the version" in capsys.readouterr().err
    pm.write_bytes(original)
    # a dataset that does not verify is not committed
    shard = next((store_copy / "demo-grasps" / "0.1.0").glob("*.tar"))
    shard.write_bytes(shard.read_bytes()[:-1024])
    assert main(["data", "commit", "demo-grasps@0.1.0", *st]) == 2
    assert "does not verify" in capsys.readouterr().err
    assert main(["data", "list", "--verify", *st]) == 0
    assert "| demo-grasps@0.1.0 | grasps | no | yes | FAILED |" in capsys.readouterr().out


def test_download_from_a_served_store_then_use_it(tiny_store, registry, tmp_path, capsys):
    """A colleague serves their store (`clutterbench data serve`); we download by name and train/eval from it."""
    shutil.copytree(tiny_store / "demo-clutters", registry / "demo-clutters", ignore=shutil.ignore_patterns("*.tar", "datasheet.md"))
    server = serve(tiny_store, port=0)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        mine = tmp_path / "mine"
        for kind in ("clutters", "directions"):
            assert main(["data", "download", f"demo-{kind}@0.1.0", "--from", url, "--store", str(mine), "--quiet"]) == 0
        out = capsys.readouterr().out
        assert "not committed in this repository" in out  # directions: hashes from the remote manifest
        assert main(["data", "verify", "demo-directions@0.1.0", "--store", str(mine)]) == 0
        for kind in ("clutters", "directions"):
            for p in (tiny_store / f"demo-{kind}" / "0.1.0").glob("*.tar"):
                assert (mine / f"demo-{kind}" / "0.1.0" / p.name).read_bytes() == p.read_bytes()
        # a child downloaded without its parents says which to fetch; opening it names them too
        alone = tmp_path / "alone"
        assert main(["data", "download", "demo-dynamics@0.1.0", "--from", url, "--store", str(alone), "--quiet"]) == 0
        assert "download them too: demo-clutters@0.1.0, demo-directions@0.1.0" in capsys.readouterr().out
        with pytest.raises(DatasetError, match="made from demo-clutters@0.1.0, which is not in the store"):
            open_dataset("demo-dynamics@0.1.0", store=alone)
        # a download that needs a remote says how to give one
        assert main(["data", "download", "demo-dynamics@0.1.0", "--store", str(mine)]) == 2
        assert "pass --from URL" in capsys.readouterr().err
    finally:
        server.shutdown()
        server.server_close()


def test_regenerate_from_a_manifest_byte_for_byte(tiny, tmp_path, capsys):
    fresh = tmp_path / "fresh"
    st = ["--store", str(fresh), "--quiet"]
    # parents first, then the child: each rebuilt from its manifest alone, each compared byte for byte
    for kind in ("clutters", "directions"):
        assert main(["datagen", "regenerate", f"demo-{kind}@0.1.0", "--manifest", str(tiny[kind].dir / "manifest.json"), *st]) == 0
        assert "rebuilt byte for byte" in capsys.readouterr().out
    # a manifest whose shard hashes do not match what this code builds is reported
    m = json.loads((tiny["dynamics"].dir / "manifest.json").read_text())
    m["shards"][0]["sha256"] = "0" * 64
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(m))
    assert main(["datagen", "regenerate", "demo-dynamics@0.1.0", "--manifest", str(bad), *st]) == 1
    err = capsys.readouterr().err
    assert f"shard {m['shards'][0]['file']} rebuilt with sha256" in err
    # ... and the rebuild that differs is kept beside the release's place, never in it
    assert "the store does not hold demo-dynamics@0.1.0" in err
    assert not (fresh / "demo-dynamics" / "0.1.0").exists()
    assert (fresh / "demo-dynamics" / "0.1.0.mismatch" / "manifest.json").is_file()
    with pytest.raises(DatasetError, match=r"is not in the store .*; make it with `clutterbench datagen dynamics"):
        open_dataset("demo-dynamics@0.1.0", store=fresh)
    assert main(["data", "list", "--store", str(fresh)]) == 0
    listed = capsys.readouterr().out
    assert "no (a rebuild that differs is in 0.1.0.mismatch)" in listed, listed
    # a folder in the release's place that is no finished dataset is named, and nothing is built
    (fresh / "demo-dynamics" / "0.1.0").mkdir()
    (fresh / "demo-dynamics" / "0.1.0" / "stray.txt").write_text("x")
    assert main(["datagen", "regenerate", "demo-dynamics@0.1.0", "--manifest", str(bad), *st]) == 2
    assert "holds files but no manifest" in capsys.readouterr().err
    assert not (fresh / "demo-dynamics" / "0.1.0.rebuild").exists()
    shutil.rmtree(fresh / "demo-dynamics" / "0.1.0")
    # the release's own manifest then rebuilds into its place, byte for byte
    assert main(["datagen", "regenerate", "demo-dynamics@0.1.0", "--manifest", str(tiny["dynamics"].dir / "manifest.json"), *st]) == 0
    assert open_dataset("demo-dynamics@0.1.0", store=fresh).manifest["shards"] == tiny["dynamics"].manifest["shards"]
    # a store that already holds a copy is compared as it is, and a differing copy is named, not moved
    assert main(["datagen", "regenerate", "demo-dynamics@0.1.0", "--manifest", str(bad), *st]) == 1
    assert "the store's copy at" in capsys.readouterr().err and (fresh / "demo-dynamics" / "0.1.0" / "manifest.json").is_file()


def test_the_committed_registry_is_consistent(real_registry):
    """Every committed manifest reads with this format, names itself, and its lineage points at
    committed parents whose manifest bytes hash to what the child recorded."""
    from clutterbench.datasets.manifest import load_manifest, manifest_sha256
    from clutterbench.datasets.registry import committed_manifest_path

    names = committed()
    assert ("demo-dynamics", "0.1.0") in names
    for name, version in names:
        path = committed_manifest_path(name, version)
        m = load_manifest(path.parent)
        assert (m["name"], m["version"]) == (name, version) and m["kind"] == name.rsplit("-", 1)[1]
        assert m["shards"] and all(len(s["sha256"]) == 64 for s in m["shards"])
        for p in m["lineage"]:
            parent = committed_manifest_path(p["name"], p["version"])
            assert parent.is_file(), f"{name}@{version}: parent {p['name']}@{p['version']} is not committed"
            assert manifest_sha256(parent) == p["manifest_sha256"], f"{name}@{version}: lineage hash of {p['name']}"
