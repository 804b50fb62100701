"""Procedural object library.

Every object is described by a JSON-able :class:`ObjectSpec` (category + parameters, metres and
kg/m^3) and turned into :class:`ObjectGeometry`: a list of convex parts (the collision geometry,
also used as the visual mesh so that observations see exactly what physics simulates), its volume,
mass and friction.

Concave objects (the bowl) are decomposed analytically: the revolved wall is cut into
``sectors x bands`` small convex cells, each the hull of its eight corner points. A single concave
mesh handed to PhysX would become one filled hull (wrong physics, see DESIGN.md §2), and analytic
parts are exact and cost nothing, where CoACD takes seconds per mesh.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from typing import Callable

import numpy as np
import trimesh

PRISM_SIDES = 16  # an exact PhysX cylinder lying on a flat top rocks; a 16-sided prism is stable


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One object: ``category`` names a generator in :data:`CATEGORIES`, ``params`` its shape."""

    category: str
    params: dict

    def to_json(self) -> dict:
        return {"category": self.category, "params": dict(self.params)}

    @staticmethod
    def from_json(d: dict) -> "ObjectSpec":
        return ObjectSpec(category=d["category"], params=dict(d["params"]))


@dataclasses.dataclass
class ObjectGeometry:
    """Collision/visual geometry of one object, in the object frame (metres).

    ``parts``: list of (V_k, 3) float64 vertex arrays, each the vertex set of one convex hull.
    """

    category: str
    parts: list[np.ndarray]
    density: float
    friction: float

    @functools.cached_property
    def hulls(self) -> list[trimesh.Trimesh]:
        return [trimesh.convex.convex_hull(p) for p in self.parts]

    @property
    def volume(self) -> float:
        """Sum of the convex parts' volumes (m^3); parts only share faces, never overlap."""
        return float(sum(h.volume for h in self.hulls))

    @property
    def mass(self) -> float:
        return self.density * self.volume

    def mesh(self) -> trimesh.Trimesh:
        """All convex parts as one triangle mesh (for ray casting and particle sampling)."""
        return trimesh.util.concatenate(self.hulls)

    def mesh_hash(self) -> str:
        h = hashlib.sha256()
        for p in self.parts:
            h.update(np.ascontiguousarray(p, dtype=np.float64).tobytes())
        return h.hexdigest()[:16]

    def extent(self) -> np.ndarray:
        v = np.concatenate(self.parts)
        return v.max(0) - v.min(0)


# ----------------------------------------------------------------------------- generators

def _box(p: dict) -> list[np.ndarray]:
    hx, hy, hz = np.asarray(p["size"], dtype=np.float64) / 2
    corners = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return [corners]


def _prism(p: dict) -> list[np.ndarray]:
    r, h = float(p["radius"]), float(p["height"])
    a = np.arange(PRISM_SIDES) * (2 * np.pi / PRISM_SIDES)
    ring = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    top = np.concatenate([ring, np.full((PRISM_SIDES, 1), h / 2)], axis=1)
    bot = np.concatenate([ring, np.full((PRISM_SIDES, 1), -h / 2)], axis=1)
    return [np.concatenate([bot, top])]


def revolved_shell_parts(profile: np.ndarray, thickness: float, sectors: int) -> list[np.ndarray]:
    """Convex cells of a thin shell revolved about z.

    profile: (M, 2) outer (radius, z) polyline from the base edge up to the rim. Each cell spans one
    angular sector and one profile segment; its inner face is offset inward by ``thickness``.
    """
    cells = []
    angles = np.arange(sectors + 1) * (2 * np.pi / sectors)
    for m in range(len(profile) - 1):
        (r0, z0), (r1, z1) = profile[m], profile[m + 1]
        ring_pts = [(r0, z0), (r1, z1), (r0 - thickness, z0), (r1 - thickness, z1)]
        for k in range(sectors):
            pts = []
            for a in (angles[k], angles[k + 1]):
                c, s = np.cos(a), np.sin(a)
                pts += [(r * c, r * s, z) for r, z in ring_pts]
            cells.append(np.asarray(pts, dtype=np.float64))
    return cells


def _bowl(p: dict) -> list[np.ndarray]:
    """Bowl: flat disc base plus a curved revolved wall; origin at the base centre + half height."""
    R, h, t = float(p["radius"]), float(p["height"]), float(p["thickness"])
    rb = R * float(p["base_ratio"])
    # wall bulges outward: quarter-ellipse from (rb, t) to (R, h)
    s = np.linspace(0.0, 1.0, 4)
    prof = np.stack([rb + (R - rb) * np.sin(s * np.pi / 2), t + (h - t) * (1 - np.cos(s * np.pi / 2))], axis=1)
    walls = revolved_shell_parts(prof, t, sectors=12)
    a = np.arange(PRISM_SIDES) * (2 * np.pi / PRISM_SIDES)
    ring = np.stack([rb * np.cos(a), rb * np.sin(a)], axis=1)
    base = np.concatenate([np.c_[ring, np.zeros(PRISM_SIDES)], np.c_[ring, np.full(PRISM_SIDES, t)]])
    parts = [base] + walls
    return [q - np.array([0.0, 0.0, h / 2]) for q in parts]


@dataclasses.dataclass(frozen=True)
class Category:
    """A procedural category: parameter sampler, part builder, density (kg/m^3), friction."""

    name: str
    sample: Callable[[np.random.Generator], dict]
    build: Callable[[dict], list[np.ndarray]]
    density: float
    friction: float
    concave: bool = False


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 4)


CATEGORIES: dict[str, Category] = {
    c.name: c
    for c in [
        Category(
            "box",
            lambda rng: {"size": [_u(rng, 0.05, 0.12), _u(rng, 0.05, 0.12), _u(rng, 0.025, 0.07)]},
            _box,
            density=400.0,
            friction=0.6,
        ),
        Category(
            "can",
            lambda rng: {"radius": _u(rng, 0.025, 0.04), "height": _u(rng, 0.06, 0.11)},
            _prism,
            density=500.0,
            friction=0.5,
        ),
        Category(
            "bowl",
            lambda rng: {
                "radius": _u(rng, 0.055, 0.08),
                "height": _u(rng, 0.035, 0.055),
                "thickness": 0.006,
                "base_ratio": _u(rng, 0.45, 0.6),
            },
            _bowl,
            density=900.0,
            friction=0.5,
            concave=True,
        ),
    ]
}


def build_geometry(spec: ObjectSpec) -> ObjectGeometry:
    """Turn a spec into geometry; unknown categories fail with the list of known ones."""
    if spec.category not in CATEGORIES:
        raise ValueError(f"unknown object category {spec.category!r}; expected one of {sorted(CATEGORIES)}")
    cat = CATEGORIES[spec.category]
    parts = cat.build(spec.params)
    for part in parts:
        if not np.all(np.isfinite(part)) or len(part) < 4:
            raise ValueError(f"object {json.dumps(spec.to_json())} has a degenerate convex part")
    return ObjectGeometry(category=cat.name, parts=parts, density=cat.density, friction=cat.friction)


def sample_spec(category: str, rng: np.random.Generator) -> ObjectSpec:
    return ObjectSpec(category=category, params=CATEGORIES[category].sample(rng))
