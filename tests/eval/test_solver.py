"""The recursive solver: hand-built relations, cycles, graph adjustment, and a real SAPIEN stack."""

import numpy as np
import pytest

from clutterbench.datagen.episode import EpisodeConfig
from clutterbench.eval import methods as M
from clutterbench.eval.methods import create_method
from clutterbench.eval.runner import run_episode
from clutterbench.eval.solver import SupportGraph, broadcast, next_to_retrieve

from scenes import settled_spec, stack_of_boxes

UP = np.array([0.0, 0.0, 1.0])


def relations(supports: dict[int, set[int]], neighbours: dict[int, set[int]]):
    """Callables answering from a known support relation."""
    calls = []

    def dynamics(queries):
        calls.append(len(queries))
        return np.array([1.0 if j in supports.get(i, set()) else 0.0 for i, j, _ in queries])

    return (lambda i: UP), (lambda i: neighbours.get(i, set())), dynamics, calls


def order_of(graph, height):
    order = []
    while True:
        k = next_to_retrieve(graph, height)
        order.append(k)
        if k == graph.target:
            return order
        graph.remove_node(k)


def test_chain_order_and_batched_levels():
    # 0 supports 1 supports 2; 3 touches 0 but is not supported by it
    sup = {0: {1}, 1: {2}}
    nb = {0: {1, 3}, 1: {0, 2}, 2: {1}, 3: {0}}
    direction, neighbours, dynamics, calls = relations(sup, nb)
    g = SupportGraph(0)
    broadcast(g, [0], direction, neighbours, dynamics)
    assert g.edges() == [(0, 1), (1, 2)]
    assert calls == [2, 1, 0][: len(calls)] and len(calls) == 2  # one batch per frontier level, parents skipped
    assert order_of(g, lambda k: float(k)) == [2, 1, 0]


def test_tree_and_side_by_side():
    # target 0 supports 1 and 2; 2 supports 4; 3 is beside 0, touching, unsupported
    sup = {0: {1, 2}, 2: {4}}
    nb = {0: {1, 2, 3}, 1: {0, 2}, 2: {0, 1, 4}, 3: {0}, 4: {2}}
    direction, neighbours, dynamics, _ = relations(sup, nb)
    g = SupportGraph(0)
    broadcast(g, [0], direction, neighbours, dynamics)
    assert 3 not in g.nodes
    order = order_of(g, lambda k: {1: 0.1, 2: 0.05, 4: 0.12}.get(k, 0.0))
    assert order[-1] == 0 and order.index(4) < order.index(2) and set(order) == {0, 1, 2, 4}


def test_cycle_guard():
    sup = {0: {1}, 1: {0, 2}, 2: {0}}  # mutual support would make a cycle
    nb = {0: {1, 2}, 1: {0, 2}, 2: {0, 1}}
    direction, neighbours, dynamics, _ = relations(sup, nb)
    g = SupportGraph(0)
    broadcast(g, [0], direction, neighbours, dynamics)
    assert (1, 0) not in g.edges() and (2, 0) not in g.edges()
    assert order_of(g, lambda k: 0.0)[-1] == 0


def test_graph_adjustment_finds_object_revealed_later():
    # 5 is hidden at first (no neighbours); once revealed it is supported by 1
    sup = {0: {1}, 1: {5}}
    nb = {0: {1}, 1: {0}}
    direction, neighbours, dynamics, _ = relations(sup, nb)
    g = SupportGraph(0)
    broadcast(g, [0], direction, neighbours, dynamics)
    assert g.edges() == [(0, 1)]
    nb[1] = {0, 5}  # the occluder went away
    nb[5] = {1}
    k = next_to_retrieve(g, lambda k: 0.0)
    assert k == 1
    new = broadcast(g, [k], direction, neighbours, dynamics)
    assert new == {5} and next_to_retrieve(g, lambda k: 0.0) == 5


def test_real_three_box_stack_is_solved_top_first():
    objects, poses = stack_of_boxes()
    spec = settled_spec(objects, poses)
    rec = run_episode(create_method("oracle-up"), spec, target=0, cfg=EpisodeConfig(), seed=1, episode="stack")
    assert [s["obj"] for s in rec["step_records"]] == [2, 1, 0]
    assert rec["success"] and rec["displacement_cm"] == 0.0 and 3 not in rec["moved_objects"]
    naive = run_episode(create_method("naive"), spec, target=0, cfg=EpisodeConfig(), seed=1, episode="stack")
    assert not naive["success"] and naive["steps"] == 1 and {1, 2} <= set(naive["moved_objects"])
    assert naive["displacement_cm"] > 10


def test_the_oracle_asks_about_every_present_object_not_only_the_adjacent():
    objects, poses = stack_of_boxes()
    spec = settled_spec(objects, poses)
    view = run_episode(create_method("oracle-view"), spec, target=0, cfg=EpisodeConfig(), seed=1, episode="stack")
    every = run_episode(create_method("oracle"), spec, target=0, cfg=EpisodeConfig(), seed=1, episode="stack")
    assert [s["obj"] for s in every["step_records"]] == [s["obj"] for s in view["step_records"]] == [2, 1, 0]
    assert every["success"] and every["queries"] > view["queries"]
    # the far box (3) is never adjacent to the stack, yet the oracle asks about it
    assert all(3 not in s["neighbours"] for s in view["step_records"])
    with pytest.raises(ValueError, match="neighbours must be 'view'"):
        M.SolverPolicy("x", M.UpDirection(), M.OracleDynamics(), neighbours="near")


def test_stack_episode_with_the_sapien_camera():
    objects, poses = stack_of_boxes()
    spec = settled_spec(objects, poses)
    cfg = EpisodeConfig(observation="sapien")
    rec = run_episode(create_method("oracle-up"), spec, target=0, cfg=cfg, seed=1, episode="stack")
    assert [s["obj"] for s in rec["step_records"]] == [2, 1, 0] and rec["success"]


def test_recheck_drops_edges_that_no_longer_hold():
    from clutterbench.eval.solver import SupportGraph

    g = SupportGraph(0)
    g.add_edge(0, 1), g.add_edge(1, 2), g.add_edge(0, 3)
    g.remove_edge(0, 1)
    assert g.prune() == [1, 2] and g.edges() == [(0, 3)]


def test_graph_adjustment_keeps_edges_it_cannot_see_instead_of_raising():
    """A supporter hidden in the current view (here the cube under the tray) cannot be asked about:
    the recheck keeps its edge rather than feeding the LDP an object with no points (which raised
    "cannot sample particles" in 5 sundries episodes)."""
    import json

    from clutterbench.datagen.clutter import settle_spec, spec_from_user_json
    from clutterbench.datagen.episode import RetrievalEnv
    from clutterbench.eval.methods import LDPDynamics, SolverPolicy, UpDirection
    from clutterbench.eval.runner import _load_model, resolve_checkpoints

    spec = settle_spec(spec_from_user_json(json.loads(open("examples/cube-under-tray.json").read()), "cube-under-tray"))
    env = RetrievalEnv(spec, 2)
    obs = env.observe()
    assert 0 not in set(int(v) for v in obs.visible()), "the cube is hidden under the tray"
    ldp = LDPDynamics(_load_model(resolve_checkpoints(["ldp-particle"], "demo")["ldp-particle"]))
    policy = SolverPolicy("ours", UpDirection(), ldp)
    policy.reset(env)
    policy.graph = SupportGraph(2)
    policy.graph.add_edge(2, 1)
    policy.graph.add_edge(1, 0)  # the tray (1) "moves" the hidden cube (0): a stale edge from an earlier view
    policy.graph.directions.update({1: UP, 2: UP})
    ldp.bind(env, obs)
    visible = set(int(v) for v in obs.visible())
    with pytest.raises(ValueError, match="no observed points"):
        ldp([(1, 0, UP)])  # what the recheck used to ask
    assert policy._recheck(0, set(), lambda q: ldp(q), [], seen=lambda k: k in visible) is False
    assert (1, 0) in policy.graph.edges()
