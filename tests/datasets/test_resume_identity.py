"""An interrupted generator run resumes only under the code and on the CPU family that began it:
units of another generator version or another machine are refused, never mixed into one dataset (a
sundries grasps run once resumed 70 units made on another machine and wrote a manifest that no
rebuild matches)."""

import json
import pathlib
import shutil

import pytest

from clutterbench.datagen import pipeline
from clutterbench.datasets.manifest import MANIFEST


class Killed(RuntimeError):
    """The stand-in for a SIGKILL right after the work folder's identity is written."""


def _interrupt(monkeypatch, store, cfg, fingerprint, cpu=None):
    """Begin a clutters run whose identity names ``fingerprint`` (and ``cpu``); it dies before its first unit."""
    cpu = cpu or pipeline.cpu_model()
    monkeypatch.setattr(pipeline, "code_fingerprint", lambda: fingerprint)
    monkeypatch.setattr(pipeline, "cpu_model", lambda: cpu)

    def killed(*a, **k):
        raise Killed("killed")

    monkeypatch.setattr(pipeline, "make_executor", killed)
    with pytest.raises(Killed):
        pipeline.generate_stage("clutters", cfg, "0.9.0", store, progress=False)
    monkeypatch.undo()


def test_a_run_begun_under_other_code_is_refused(tmp_path, tiny_cfg, monkeypatch):
    store = tmp_path / "store"
    _interrupt(monkeypatch, store, tiny_cfg, "a" * 64)
    work = store / "demo-clutters" / "0.9.0.partial"
    before = (work / "identity.json").read_bytes()
    assert json.loads(before)["code"] == "a" * 64
    with pytest.raises(ValueError, match=r"other generator code \(source fingerprint aaaaaaaaaaaa; this code's [0-9a-f]{12}\).*delete that folder"):
        pipeline.generate_stage("clutters", tiny_cfg, "0.9.0", store, progress=False)
    assert (work / "identity.json").read_bytes() == before, "the interrupted run's identity is left as it was"
    assert not (store / "demo-clutters" / "0.9.0" / MANIFEST).exists()


def test_a_work_folder_from_before_fingerprints_is_refused_by_name(tmp_path, tiny_cfg, monkeypatch):
    store = tmp_path / "store"
    _interrupt(monkeypatch, store, tiny_cfg, pipeline.code_fingerprint())
    ident = store / "demo-clutters" / "0.9.0.partial" / "identity.json"
    old = json.loads(ident.read_text())
    ident.write_text(json.dumps({k: v for k, v in old.items() if k not in ("code", "cpu")}))
    with pytest.raises(ValueError, match=r"other generator code \(from before work folders recorded a source fingerprint; this code's"):
        pipeline.generate_stage("clutters", tiny_cfg, "0.9.0", store, progress=False)
    assert not (store / "demo-clutters" / "0.9.0" / MANIFEST).exists()


def test_a_run_begun_on_another_cpu_is_refused(tmp_path, tiny_cfg, monkeypatch):
    store = tmp_path / "store"
    _interrupt(monkeypatch, store, tiny_cfg, pipeline.code_fingerprint(), cpu="VendorX Test CPU 9000 (not this machine)")
    with pytest.raises(ValueError, match=r"another CPU \('VendorX Test CPU 9000 \(not this machine\)'; this one is .*resume it on such a CPU"):
        pipeline.generate_stage("clutters", tiny_cfg, "0.9.0", store, progress=False)
    assert not (store / "demo-clutters" / "0.9.0" / MANIFEST).exists()


def test_a_run_begun_under_this_code_resumes(tmp_path, tiny_cfg, tiny, monkeypatch):
    store = tmp_path / "store"
    _interrupt(monkeypatch, store, tiny_cfg, pipeline.code_fingerprint())
    ds = pipeline.generate_stage("clutters", tiny_cfg, "0.9.0", store, progress=False)
    assert [s["sha256"] for s in ds.manifest["shards"]] == [s["sha256"] for s in tiny["clutters"].manifest["shards"]]


def test_the_fingerprint_changes_with_any_generator_source_file(tmp_path, monkeypatch):
    src = tmp_path / "datagen"
    src.mkdir()
    for f in pathlib.Path(pipeline.__file__).parent.glob("*.py"):
        shutil.copy(f, src / f.name)
    monkeypatch.setattr(pipeline, "__file__", str(src / "pipeline.py"))
    here = pipeline.code_fingerprint()
    assert here == pipeline.code_fingerprint()
    (src / "grasp_candidates.py").write_text((src / "grasp_candidates.py").read_text() + "\nTILT = 21.0\n")
    assert pipeline.code_fingerprint() != here
