"""The failure report's blame: which module's error caused a failed episode."""

from clutterbench.eval.failures import blame, failure_cell, failure_counts


def step(obj, moved, *, ok=True, best_moved=0, edges=(), neighbours=(1, 2, 3)):
    return {"obj": obj, "moved": list(moved), "grasp": None, "neighbours": list(neighbours),
            "direction_check": {"ok": ok, "best_moved": best_moved, "chosen_moved": len(moved)},
            "graph": {"edges": [list(e) for e in edges]}}


def episode(*steps, target=0, success=False):
    return {"step_records": list(steps), "target": target, "target_retrieved": True, "success": success}


def test_a_worse_direction_is_blamed_only_where_a_probed_direction_moved_nothing():
    # object 3 is pulled along a direction that moves 2, while another probed direction moved nothing
    assert blame(episode(step(3, [2], ok=False, best_moved=0))) == "direction"
    # every probed direction of object 3 moves something: it was not free to go, whatever the direction;
    # 2 was asked about and said "does not move", so the relation is to blame
    assert blame(episode(step(3, [2], ok=False, best_moved=1))) == "missed relation: said no"
    # the same for the target taken too early, and for a moved object the view did not put beside it
    assert blame(episode(step(0, [5], ok=False, best_moved=2))) == "target too early: not adjacent"
    # a moved object with no point in the view was hidden, not merely far from the retrieved one
    hidden = step(0, [5], ok=False, best_moved=2)
    hidden["visible"] = [0, 1, 2, 3]
    assert blame(episode(hidden)) == "target too early: hidden"
    hidden["visible"].append(5)
    assert blame(episode(hidden)) == "target too early: not adjacent"
    # two missed objects moved: 7, far from the target in the view, and 2, a neighbour the model said
    # would stay; 7 was most likely pushed through 2, so the model's "no" is the cause named
    assert blame(episode(step(0, [7, 2], ok=False, best_moved=1))) == "target too early: said no"
    assert blame(episode(step(0, [7], ok=False, best_moved=1))) == "target too early: not adjacent"
    # records written before best_moved was recorded keep their old reading
    old = step(3, [2], ok=False)
    del old["direction_check"]["best_moved"]
    assert blame(episode(old)) == "direction"


def test_the_first_disturbing_step_is_blamed_and_successes_are_not_counted():
    eps = [episode(step(4, []), step(3, [2], ok=False, best_moved=0)),
           episode(step(3, [1], ok=True, edges=[(3, 2)]), step(0, [])),
           episode(step(3, [2], ok=True, edges=[(1, 3)], neighbours=(1, 2)), target=0),
           episode(step(3, [], ok=True), success=True)]
    eps[2]["step_records"][0]["graph"]["edges"] = [[2, 3]]  # 2 supports 3 in the method's graph: mutual
    c = failure_counts(eps)
    assert c == {"direction": 1, "missed relation: said no": 1, "missed relation: mutual": 1}
    assert failure_cell(c, "missed relation") == "2 (mutual 1, said no 1)"


def test_said_no_records_the_probability_the_predictor_gave():
    """A "said no" failure names the largest P(moved) the predictor gave the retrieved object's
    unpredicted movers in that step; other failures, and records without ``asked``, give none."""
    from clutterbench.eval.failures import said_no_probability, said_no_summary

    s = step(0, [2, 3, 7], ok=False, best_moved=1, neighbours=(1, 2, 3))
    # 2 and 3 were asked about (0 -> 2 twice, along two directions); 7 was never a neighbour
    s["asked"] = [[0, 1, 0.9], [0, 2, 0.12], [0, 2, 0.31], [0, 3, 0.05], [1, 2, 0.99]]
    ep = episode(s)
    assert blame(ep) == "target too early: said no"
    assert said_no_probability(ep) == 0.31  # not 0.9 (1 did not move) nor 0.99 (not the retrieved object)
    del s["asked"]
    assert said_no_probability(ep) is None
    assert said_no_probability(episode(step(3, [2], ok=False, best_moved=0))) is None  # a direction failure
    a = episode(step(0, [2], ok=False, best_moved=1, neighbours=(2,)))
    b = episode(step(0, [2], ok=False, best_moved=1, neighbours=(2,)))
    a["step_records"][0]["asked"], b["step_records"][0]["asked"] = [[0, 2, 0.35]], [[0, 2, 0.05]]
    q = said_no_summary([a, b, {**b, "success": True}])
    assert q["n"] == 2 and abs(q["median"] - 0.2) < 1e-12 and q["above"] == {"0.4": 0, "0.3": 1, "0.2": 1, "0.1": 1}
    assert said_no_summary([episode(step(3, [2], ok=False, best_moved=0))]) is None
