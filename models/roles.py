"""One forward contract per role. Every registered model sets ``ROLE`` (a class attribute) to one of
:data:`ROLES` and implements that role's methods; the trainer and the evaluator only rely on these.

Units: metres, world frame (z up), unit direction vectors. ``B`` batch, ``r`` particles per object,
``N`` scene points, ``n`` objects, ``K`` candidates.

``dynamics`` (``ldp-particle``, ``ldp-object``, ``allpairs``)
    ``forward(pts_i (B,r,3), pts_j (B,r,3), direction (B,3)) -> logits (B,)`` of P(j moves | i is
    retrieved along direction); ``predict_proba`` (same inputs) -> (B,) in [0, 1];
    ``loss(logits, target (B,) float {0,1}, pos_weight=None) -> scalar``. Trained on the
    ``dynamics`` records (``pairs_view``): adjacent pairs for the LDPs, all visible pairs for
    ``allpairs`` (moved directly or through others).

``graph`` (``rd-gnn``)
    ``forward(points (B,N,3), labels (B,N) long, n_objects (B,) long) -> logits (B,n,n)`` with
    ``n = max(n_objects)``; ``[b, i, j]`` is the logit that retrieving i moves j (the support
    relation); entries with i == j or beyond an item's ``n_objects`` are ignored by ``loss``.
    ``loss(logits, target (B,n,n) float, n_objects) -> scalar``. Trained on ``clutters`` scenes
    with the ``graphs`` records' support matrices.

``direction`` (``direction-cvae``, ``direction-corridor``)
    ``propose(points (B,N,3), mask (B,N) bool, k) -> directions (B,k,3)`` unit vectors in the upper
    hemisphere; ``score(points, mask, directions (B,k,3)) -> scores (B,k)`` predicted direction
    scores in (0, 1] (the dataset's ``scores.npy``); ``forward(points, mask, k) -> (directions,
    scores)``; ``loss(batch) -> (scalar, dict of parts)`` with reconstruction, KL and score L1.
    Trained on ``directions`` records joined with their scene (``directions_view(scenes)``).

``affordance`` (``affordance``)
    ``point_scores(points (B,N,3), mask (B,N) bool) -> (B,N)``: per point, M1 (graspable on the
    target) minus max M2 over nearby points of other objects (disturbance), only meaningful where
    ``mask``; ``propose(points, mask, point (B,3), k) -> rotations (B,k,3,3)`` grasp poses from
    the cVAE; ``score_grasps(points, mask, point, rotations) -> (B,k)``;
    ``loss(batch) -> (scalar, dict)``. Trained on ``grasps`` records with their scene.

``policy`` (``safepicking``)
    ``forward(object_features (B,n,F), valid (B,n) bool, target (B,) long) -> values (B,n,M)``:
    the learned value of extracting each object with each of ``M`` discrete motions;
    ``object_features(points, labels, n: int) -> (B,n,F)`` builds the object-level pose map from a
    scene (``n`` object slots; the caller marks the valid ones);
    ``loss(values, target_values, valid) -> scalar``.
"""

from __future__ import annotations

ROLES = ("dynamics", "graph", "direction", "affordance", "policy")


def role_of(model) -> str:
    role = getattr(model, "ROLE", None)
    if role not in ROLES:
        raise TypeError(f"model {type(model).__name__} declares role {role!r}; expected one of {', '.join(ROLES)}")
    return role
