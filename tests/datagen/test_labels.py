"""Derived labels: chain depth, hop counts, the records' fields."""

from collections import Counter

import numpy as np

from clutterbench.datagen.probe import best_index, choose_target, direction_rank, graph_hops, longest_chain, transitive_closure
from clutterbench.datagen.sim import MovementThresholds
from clutterbench.datasets.loaders import load_clutters, load_pairs
from clutterbench.datasets.reader import read_samples


def test_longest_chain_and_cycles():
    a = np.zeros((5, 5), bool)
    a[0, 1] = a[1, 2] = a[2, 3] = a[0, 3] = True
    assert longest_chain(a, 0) == 3 and longest_chain(a, 3) == 0
    a[3, 0] = True  # mutual support closes a cycle
    assert longest_chain(a, 0) == 3
    full = np.ones((20, 20), bool)  # dense graphs stay cheap
    np.fill_diagonal(full, False)
    assert longest_chain(full, 0) == 19


def test_hops_and_target_rule():
    adj = np.zeros((4, 4), bool)
    adj[0, 1] = adj[1, 0] = adj[1, 2] = adj[2, 1] = True
    h = graph_hops(adj)
    assert h[0, 2] == 2 and h[0, 3] == -1 and h[2, 2] == 0
    sup = np.zeros((4, 4), bool)
    sup[1, 2] = sup[2, 3] = True
    assert transitive_closure(sup)[1].tolist() == [False, False, True, True]
    assert choose_target(sup, np.array([True, True, True, True])) == 1  # the only object supporting 2
    assert choose_target(sup, np.array([True, False, True, True])) == 2  # only visible objects; none supports 2
    wide = np.zeros((6, 6), bool)
    wide[0, [1, 2]] = wide[3, [4, 5]] = True
    picks = {choose_target(wide, np.ones(6, bool), seed) for seed in range(20)}
    assert picks == {0, 3}, "qualifying targets are drawn by seed"


def test_records_carry_labels(tiny):
    graphs = {g["__key__"]: g for g in read_samples(tiny["directions"].shards("graphs", "train"))}
    dirs = list(read_samples(tiny["directions"].shards("directions", "train")))
    for c in load_clutters(tiny["clutters"], "train"):
        meta, n = c["json"], c["json"]["n"]
        g = graphs[c["__key__"]]
        sup = g["support.npy"].astype(bool)
        target = g["json"]["target"]
        assert c["contact.npy"].shape == (n, n) and (c["contact.npy"] == c["contact.npy"].T).all()
        assert set(g["json"]["support_set"]) == set(np.flatnonzero(transitive_closure(sup)[target]))
        assert g["json"]["support_depth"] == longest_chain(sup, target)
        vis = np.zeros(n, bool)
        vis[meta["visible"]] = True
        assert target == choose_target(sup, vis, meta["seed"])
        assert meta["null_translation_max"] < 0.01, "null rollouts must stay under the movement threshold"
        assert meta["visible_points"] == np.bincount(c["labels.npy"], minlength=n).tolist()
        assert set(meta["visible"]) == {k for k in range(n) if meta["visible_points"][k] > 0}
        mine = [d for d in dirs if d["__key__"].startswith(c["__key__"] + "_")]
        assert [d["json"]["object"] for d in mine] == list(range(n))
        for d in mine:  # the support graph is the moved row under each object's best direction
            i, b = d["json"]["object"], d["json"]["best"]
            assert (d["moved.npy"][b].astype(bool) == sup[i]).all()
            # rule 2: fewest objects moved first, then the least disturbance
            assert b == int(best_index(d["translation.npy"].astype(np.float64), d["rotation.npy"].astype(np.float64), MovementThresholds()))
            count, _ = direction_rank(d["translation.npy"], d["rotation.npy"], MovementThresholds())
            assert count[b] == count.min()
            assert d["json"]["visible_points"] == meta["visible_points"][i]
        assert g["json"]["hidden_support"] == [k for k in g["json"]["support_set"] if meta["visible_points"][k] == 0]
    samples = list(read_samples(tiny["dynamics"].shards("dynamics", "train")))
    adjacent = [s for s in samples if s["json"]["adjacent"]]
    others = [s for s in samples if not s["json"]["adjacent"]]
    assert adjacent and all(s["json"]["hops"] == 1 for s in adjacent)
    assert all(s["json"]["hops"] != 1 for s in others)
    assert len(load_pairs(tiny["dynamics"], "train")["moved"]) == len(adjacent)
    assert len(load_pairs(tiny["dynamics"], "train", adjacent_only=False)["moved"]) == len(samples)
    # dynamics labels are exactly the directions sweep's
    by_key = {d["__key__"]: d for d in dirs}
    for s in samples[:50]:
        j = s["json"]
        d = by_key[s["__key__"].rsplit("_", 2)[0]]
        assert j["moved"] == bool(d["moved.npy"][j["direction_index"], j["j"]])
        assert np.array_equal(np.float32(j["direction"]), d["directions.npy"][j["direction_index"]].astype(np.float32))


def test_grasp_records(tiny, tiny_cfg):
    grasps = list(read_samples(tiny["grasps"].shards("grasps", "train")))
    clutters = load_clutters(tiny["clutters"], "train")
    # gripper 2 plans at most `grasps` candidates per visible object (none for one wider than the hand)
    per_object = Counter((g["__key__"].split("_o")[0], g["json"]["object"]) for g in grasps)
    assert grasps and max(per_object.values()) <= tiny_cfg.grasps
    assert set(per_object) <= {(c["__key__"], i) for c in clutters for i in c["json"]["visible"]}
    for g in grasps:
        assert g["json"]["kind"] in ("top", "side", "top-across", "top-yaw", "top-tilt", "normal", "normal-level") and g["json"]["cloud_hits"] >= 0
        r = g["rotation.npy"].astype(np.float64)
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-5)
        j = g["json"]
        assert j["safe"] == (j["success"] and not j["moved"])
    assert tiny["grasps"].manifest["splits"]["train"]["grasps"] == len(grasps)
