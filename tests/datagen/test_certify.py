"""Certificates: safe plans found on privileged state and replayed live, or the reason there is none."""

import json

import numpy as np
import pytest

from clutterbench.datagen.certify import CertifyConfig, certify, mutual_support_cycles
from clutterbench.datagen.episode import Action, RetrievalEnv
from clutterbench.datagen.pipeline import GenConfig, generate_stage
from clutterbench.common.directions import hemisphere_directions
from clutterbench.datagen.probe import sweep
from clutterbench.datasets.reader import read_samples
from clutterbench.datagen.pipeline import LEGACY_STEP

from scenes import book_tent, settled_spec, stack_of_boxes

DIRS = hemisphere_directions(9)


def _certify(spec, target, **kw):
    sw = sweep(spec.geometries(), spec.poses, DIRS)
    return certify(spec, target, sw.support_graph(), sw.translation, sw.rotation, DIRS, **kw), sw


def test_stack_is_certified_leaf_first_and_the_plan_replays():
    spec = settled_spec(*stack_of_boxes())
    cert, _ = _certify(spec, target=0)
    assert cert["certified"] and cert["track"] == "standard" and cert["leaf_first"]
    assert [o for o, _ in cert["plan"]] == [2, 1, 0], "top, middle, then the target at the bottom"
    assert cert["plan_length"] == 3 and cert["rollouts"] >= 3 and not cert["disagreements"]
    env = RetrievalEnv(spec, 0)  # the plan is an episode that succeeds
    for o, k in cert["plan"]:
        env.step(Action(o, DIRS[k]))
    assert env.success
    again, _ = _certify(spec, target=0)
    again.pop("seconds"), cert.pop("seconds")
    assert again == cert, "the search is deterministic"


def test_mutual_support_is_not_certified_and_says_why():
    spec = settled_spec(*book_tent())
    cert, sw = _certify(spec, target=0)
    assert sw.support_graph()[0, 1] and sw.support_graph()[1, 0], "the tent's books hold each other up"
    assert not cert["certified"] and cert["track"] == "hard" and cert["plan"] == []
    assert cert["reason"] == "mutual support: objects 0, 1"
    assert cert["mutual_support"] == [[0, 1]]
    assert cert["rollouts"] == 2 * len(DIRS), "every direction of both candidates was probed once"


def test_search_bound():
    spec = settled_spec(*book_tent())
    sw = sweep(spec.geometries(), spec.poses, DIRS)
    cert = certify(spec, 0, sw.support_graph(), sw.translation, sw.rotation, DIRS, cfg=CertifyConfig(max_rollouts=5))
    assert not cert["certified"] and cert["rollouts"] == 5 and cert["reason"].startswith("search bound: 5 probe rollouts")


def test_cycles():
    a = np.zeros((5, 5), bool)
    a[0, 1] = a[1, 2] = a[2, 0] = a[3, 4] = True
    assert mutual_support_cycles(a) == [[0, 1, 2]]
    among = np.array([True, True, False, True, True])
    assert mutual_support_cycles(a, among) == []


def test_certificates_stage_is_byte_stable_and_resumable(tiny, tmp_path):
    cfg = GenConfig(certify_rollouts=60)
    parents = {"clutters": tiny["clutters"], "directions": tiny["directions"]}
    a = generate_stage("certificates", cfg, "0.1.0", tmp_path / "a", parents, progress=False)
    b = generate_stage("certificates", cfg, "0.1.0", tmp_path / "b", parents, workers=2, progress=False)
    assert [s["sha256"] for s in a.manifest["shards"]] == [s["sha256"] for s in b.manifest["shards"]]
    assert a.manifest["generator"]["certify_rollouts"] == 60 and a.manifest["generator"]["labels"] == 2
    assert a.manifest["cost"]["train"]["seconds"] > 0
    graphs = {g["__key__"]: g["json"] for g in read_samples(tiny["directions"].shards("graphs", "train"))}
    recs = list(read_samples(a.shards("certificates", "train")))
    assert [r["__key__"] for r in recs] == sorted(graphs)
    for r in recs:
        j = r["json"]
        assert j["target"] == graphs[r["__key__"]]["target"]
        assert j["track"] in ("standard", "hard") and (j["track"] == "standard") == (j["certified"] and j["leaf_first"])
        assert j["certified"] == bool(j["plan"]) and (not j["certified"] or j["plan"][-1][0] == j["target"])
        assert j["certified"] or j["reason"]
        json.dumps(j)
    split = a.manifest["splits"]["train"]
    assert split["standard"] + split["hard"] == split["clutters"] == len(recs)


def test_certificates_of_settled_episodes_keep_their_manifest():
    """Certificates made before episodes started at the recorded poses (1.0.0) name no episode start:
    their config is still the one they were made with, so they regenerate byte for byte."""
    from pathlib import Path

    old = json.loads((Path(__file__).parents[2] / "datasets/sundries-certificates/1.0.0/manifest.json").read_text())
    assert "episode_settle" not in old["generator"]
    cfg = GenConfig.from_manifests(old)
    assert cfg.episode_settle == 60 and cfg.stage_config("certificates") == old["generator"]
    assert GenConfig(certify_rollouts=400, split="test").stage_config("certificates")["episode_settle"] == 0


def test_rule_1_datasets_keep_their_manifest_and_cannot_be_certified(tiny_cfg, tmp_path):
    import dataclasses

    cfg = dataclasses.replace(tiny_cfg, train_clutters=1, test_clutters=0, labels=1, **LEGACY_STEP)
    c = generate_stage("clutters", cfg, "0.1.0", tmp_path, progress=False)
    assert "labels" not in c.manifest["generator"] and set(c.manifest["pull"]) == {"distance", "steps", "hold"}
    assert "visible_points" not in next(iter(read_samples(c.shards("clutters", "train"))))["json"]
    d = generate_stage("directions", GenConfig(directions=3), "0.1.0", tmp_path, {"clutters": c}, progress=False)
    assert "labels" not in d.manifest["generator"], "a derived dataset follows its clutters' rule"
    assert GenConfig.from_manifests(c.manifest, d.manifest).labels == 1
    with pytest.raises(ValueError, match="certificates need label rule 2 parents.*label rule 1"):
        generate_stage("certificates", GenConfig(), "0.1.0", tmp_path, {"clutters": c, "directions": d}, progress=False)
