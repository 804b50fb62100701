"""Scenarios and clutter generation: objects dropped one at a time into a pile that settles.

A clutter is fully described by a JSON spec (``ClutterSpec.to_json``): the objects (category +
parameters), their settled poses, the scenario and seed. Rebuilding a scene from the spec gives
the same physics bit for bit, so every probe and every evaluation episode can be replayed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .objects import CATEGORIES, CELLS, ObjectGeometry, ObjectSpec, build_geometry, check_params, sample_spec, with_cells
from .sim import TABLE_HALF, Sim, pose_change, vec_to_pose


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A category mix (name -> weight), an object-count range and the drop area half-width (m)."""

    name: str
    categories: dict
    min_objects: int
    max_objects: int
    spread: float = 0.08
    doc: str = ""


SCENARIOS: dict[str, Scenario] = {}


def register_scenario(name: str, *, min_objects: int, max_objects: int, spread: float = 0.08):
    """Decorator registering a scenario: the function returns its category mix (category -> weight)
    and its docstring says what the piles are. Like the model and method registries, it checks what
    it is given: known categories, positive weights, ``1 <= min_objects <= max_objects``, a positive
    drop spread, and a name no other function holds.

    >>> @register_scenario("mugs", min_objects=3, max_objects=6)  # doctest: +SKIP
    ... def mugs():
    ...     "Mugs and cups only."
    ...     return {"mug": 2, "cup": 1}
    """

    def decorator(fn):
        mix = fn()
        unknown = sorted(set(mix) - set(CATEGORIES))
        if not isinstance(name, str) or not name or not name.replace("_", "").isalnum() or not name.islower():
            raise ValueError(f"scenario name {name!r} must be a lower-case word (letters, digits, '_')")
        if unknown:
            raise ValueError(f"scenario {name!r} names unknown categories {unknown}; expected some of {sorted(CATEGORIES)}")
        if not mix or any(not isinstance(w, (int, float)) or isinstance(w, bool) or not w > 0 for w in mix.values()):
            raise ValueError(f"scenario {name!r} needs a non-empty mix of positive weights, got {mix!r}")
        if not (isinstance(min_objects, int) and isinstance(max_objects, int) and 1 <= min_objects <= max_objects):
            raise ValueError(f"scenario {name!r} needs 1 <= min_objects <= max_objects, got {min_objects!r} and {max_objects!r}")
        if not spread > 0:
            raise ValueError(f"scenario {name!r} needs a positive drop spread (m), got {spread!r}")
        old = SCENARIOS.get(name)
        if old is not None and getattr(old, "_source", None) != (fn.__module__, fn.__qualname__):
            raise ValueError(f"scenario {name!r} is already registered")
        sc = Scenario(name, dict(mix), min_objects=min_objects, max_objects=max_objects, spread=spread,
                      doc=" ".join((fn.__doc__ or "").split()))
        object.__setattr__(sc, "_source", (fn.__module__, fn.__qualname__))
        SCENARIOS[name] = sc
        return fn

    return decorator


@register_scenario("demo", min_objects=5, max_objects=7, spread=0.07)
def _demo():
    """Skeleton mix of boxes, cans and bowls (concave); small piles for the embedded demo."""
    return {"box": 0.5, "can": 0.25, "bowl": 0.25}


@register_scenario("kitchen", min_objects=10, max_objects=20, spread=0.10)
def _kitchen():
    """Dishes in a sink-like pile: plates, bowls, mugs, cups, glasses, a bottle, a can, a jar, a board."""
    return {"plate": 3, "bowl": 3, "mug": 2, "cup": 2, "glass": 1, "bottle": 1, "can": 1, "jar": 1, "tray": 1}


@register_scenario("desk", min_objects=10, max_objects=20, spread=0.10)
def _desk():
    """Books and notebooks piled with pens, small boxes, a toy block, a mug and a cup."""
    return {"book": 4, "tablet": 2, "pen": 2, "box": 2, "block": 1, "mug": 1, "cup": 1, "tray": 1}


@register_scenario("food", min_objects=10, max_objects=20, spread=0.10)
def _food():
    """Groceries: fruit, bananas, cans, jars, cereal boxes, a bottle, a plate and a bowl."""
    return {"fruit": 3, "banana": 2, "can": 2, "jar": 2, "box": 2, "bottle": 1, "plate": 1, "bowl": 1}


@register_scenario("sundries", min_objects=10, max_objects=20, spread=0.10)
def _sundries():
    """A bit of everything: boxes, blocks, a can, a jar, a book, a pen, a cup, a bottle, fruit, a tray."""
    return {"box": 3, "block": 2, "can": 1, "jar": 1, "book": 1, "pen": 1, "cup": 1, "bottle": 1, "fruit": 1, "tray": 1}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {sorted(SCENARIOS)}")
    return SCENARIOS[name]


REST_ROUNDS = 3
REST_CHECK_STEPS = 180  # the length of a probe rollout (PullConfig.steps + hold)
REST_TRANSLATION = 0.002  # m
REST_ROTATION = float(np.deg2rad(2.0))
EXPLODED_SPEED = 5.0  # m/s: nothing dropped from a few cm moves this fast unless PhysX blew up


class UnstableClutter(RuntimeError):
    """The pile did not come to rest on the table; the message says why."""


@dataclasses.dataclass
class ClutterSpec:
    scenario: str
    seed: int
    objects: list[ObjectSpec]
    poses: np.ndarray  # (n,7) settled poses

    def geometries(self) -> list[ObjectGeometry]:
        return [build_geometry(o) for o in self.objects]

    def to_json(self) -> dict:
        return {
            "scenario": self.scenario,
            "seed": int(self.seed),
            "objects": [o.to_json() for o in self.objects],
            "poses": [[float(x) for x in p] for p in self.poses],
        }

    @staticmethod
    def from_json(d: dict) -> "ClutterSpec":
        return ClutterSpec(
            scenario=d["scenario"],
            seed=int(d["seed"]),
            objects=[ObjectSpec.from_json(o) for o in d["objects"]],
            poses=np.asarray(d["poses"], dtype=np.float64).reshape(-1, 7),
        )


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def off_table(poses: np.ndarray) -> np.ndarray:
    return (np.abs(poses[:, 0]) > TABLE_HALF[0]) | (np.abs(poses[:, 1]) > TABLE_HALF[1]) | (poses[:, 2] < -0.01)


def canonical_rest(geoms: list[ObjectGeometry], poses: np.ndarray, what: str) -> np.ndarray:
    """Poses at which a scene rebuilt from them stays still for a probe rollout.

    A rebuild is not the scene it was recorded from (contacts are re-made, small penetrations are
    pushed apart), so rebuild + settle awake repeats until a fresh rebuild moves less than 2 mm /
    2 deg in ``REST_CHECK_STEPS``; raises :class:`UnstableClutter` naming ``what`` otherwise.
    """
    for _ in range(REST_ROUNDS):
        re = Sim.from_poses(geoms, poses)
        re.settle_awake()
        poses = re.poses()
        check = Sim.from_poses(geoms, poses)
        check.step_awake(REST_CHECK_STEPS)
        dt, dr = pose_change(poses, check.poses())
        if off_table(poses).any():
            raise UnstableClutter(f"{what}: objects {np.flatnonzero(off_table(poses)).tolist()} left the table while settling")
        if dt.max() < REST_TRANSLATION and dr.max() < REST_ROTATION:
            return poses
    raise UnstableClutter(f"{what}: rebuilt pile does not stay still (object {int(np.argmax(dt))} moved "
                          f"{dt.max() * 1000:.1f} mm in {REST_CHECK_STEPS} steps after {REST_ROUNDS} rounds)")


def spec_from_user_json(d, source: str = "clutter spec") -> ClutterSpec:
    """Validate a hand-written clutter spec (see docs/clutter-spec.md); errors name the field."""
    if not isinstance(d, dict):
        raise ValueError(f"{source} must be a JSON object with 'objects' and 'poses', got {type(d).__name__}")
    objs, poses = d.get("objects"), d.get("poses")
    if not isinstance(objs, list) or not objs:
        raise ValueError(f"{source}: 'objects' must be a non-empty list")
    if not isinstance(poses, list) or len(poses) != len(objs):
        raise ValueError(f"{source}: 'poses' must list one pose per object ({len(objs)}), got {poses if not isinstance(poses, list) else len(poses)}")
    specs, out = [], []
    for k, (o, p) in enumerate(zip(objs, poses)):
        if not isinstance(o, dict) or "category" not in o or not isinstance(o.get("params", {}), dict):
            raise ValueError(f"{source}: object {k} must be {{'category': ..., 'params': {{...}}}}, got {o!r}")
        spec = ObjectSpec(str(o["category"]), dict(o.get("params", {})))
        try:
            check_params(spec.category, spec.params)
        except ValueError as e:
            raise ValueError(f"{source}: object {k} ({spec.category}): {e}") from None
        try:
            build_geometry(spec)
        except KeyError as e:
            raise ValueError(f"{source}: object {k} ({spec.category}) is missing parameter {e}") from None
        except (ValueError, TypeError) as e:
            raise ValueError(f"{source}: object {k} ({spec.category}): {e}") from None
        try:
            v = np.asarray(p, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: pose {k} must be numbers, got {p!r}") from None
        if v.shape == (3,):
            v = np.concatenate([v, [1.0, 0.0, 0.0, 0.0]])
        if v.shape != (7,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{source}: pose {k} must be [x, y, z] or [x, y, z, qw, qx, qy, qz] in metres, got {p!r}")
        qn = np.linalg.norm(v[3:])
        if abs(qn - 1) > 1e-2:
            raise ValueError(f"{source}: pose {k} has a quaternion of norm {qn:.3f}; expected a unit quaternion (w, x, y, z)")
        v[3:] /= qn
        if abs(v[0]) > TABLE_HALF[0] or abs(v[1]) > TABLE_HALF[1] or v[2] < 0:  # the object's centre over the table top
            raise ValueError(f"{source}: pose {k} at {v[:3].round(3).tolist()} is not above the table "
                             f"(|x| <= {TABLE_HALF[0]}, |y| <= {TABLE_HALF[1]}, z >= 0 m for the object's centre)")
        specs.append(spec)
        out.append(v)
    return ClutterSpec(scenario=str(d.get("scenario", "custom")), seed=int(d.get("seed", 0)), objects=specs, poses=np.stack(out))


def settle_spec(spec: ClutterSpec, what: str = "clutter spec") -> ClutterSpec:
    """The spec with its poses replaced by the canonical rest poses (hand-written poses float or overlap)."""
    return dataclasses.replace(spec, poses=canonical_rest(spec.geometries(), spec.poses, what))


def generate_clutter(scenario: str, seed: int, max_redrops: int = 3, cells: str = "fine") -> ClutterSpec:
    """Drop a pile for ``scenario`` from ``seed``; raises :class:`UnstableClutter` with its reason.
    ``cells``: the shells' wall decomposition (:data:`CELLS`); the same seed draws the same objects
    in either, their walls cut into other cells (and so a pile settled a little differently)."""
    sc = get_scenario(scenario)
    rng = np.random.default_rng(seed)
    n = int(rng.integers(sc.min_objects, sc.max_objects + 1))
    names = sorted(sc.categories)
    w = np.array([sc.categories[c] for c in names], dtype=float)
    cats = rng.choice(names, size=n, p=w / w.sum())
    objects = [with_cells(sample_spec(str(c), rng), cells) for c in cats]
    geoms = [build_geometry(o) for o in objects]

    sim = Sim()

    def drop(k: int, g: ObjectGeometry, first: bool) -> None:
        """Place object k just above the pile top at a random xy and orientation, then let it fall."""
        radius = float(np.linalg.norm(g.extent()) / 2)
        xy = rng.uniform(-sc.spread, sc.spread, size=2)
        z = sim.top_z_over(xy, radius) + radius + 0.005
        pose = np.concatenate([xy, [z], random_quaternion(rng)])
        if first:
            sim.add_object(g, pose)
        else:
            sim.bodies[k].set_linear_velocity(np.zeros(3))
            sim.bodies[k].set_angular_velocity(np.zeros(3))
            sim.entities[k].set_pose(vec_to_pose(pose))
        sim.settle(max_steps=240, speed=0.02)
        if sim.max_speed() > EXPLODED_SPEED:
            raise UnstableClutter(f"seed {seed}: simulation exploded while dropping object {k} ({g.category})")

    for k, g in enumerate(geoms):
        for attempt in range(max_redrops + 1):
            drop(k, g, first=attempt == 0)
            if not off_table(sim.poses()[k : k + 1])[0]:
                break
        else:
            raise UnstableClutter(f"seed {seed}: object {k} ({g.category}) rolled off the table {max_redrops + 1} times")
    # Later drops knock earlier objects off: re-drop those onto the pile, a bounded number of rounds.
    for _ in range(max_redrops + 1):
        sim.settle(max_steps=1200, speed=0.005)
        off = np.flatnonzero(off_table(sim.poses()))
        if not len(off):
            break
        for k in off:
            drop(int(k), geoms[k], first=False)
    else:
        raise UnstableClutter(f"seed {seed}: objects {off.tolist()} kept leaving the table after {max_redrops + 1} re-drop rounds")
    # Canonicalise: every probe and episode starts from a scene rebuilt from the recorded poses and
    # stepped awake, so the recorded poses are those at which such a rebuild is at rest.
    poses = canonical_rest(geoms, sim.poses(), f"seed {seed}")
    return ClutterSpec(scenario=scenario, seed=seed, objects=objects, poses=poses)


__all__ = ["CATEGORIES", "SCENARIOS", "register_scenario", "ClutterSpec", "Scenario", "UnstableClutter", "canonical_rest", "generate_clutter",
           "get_scenario", "settle_spec", "spec_from_user_json"]
