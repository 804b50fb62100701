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
    visual: trimesh.Trimesh | None = None  # a user mesh's own watertight surface; None = the parts

    @functools.cached_property
    def hulls(self) -> list[trimesh.Trimesh]:
        return [trimesh.convex.convex_hull(p) for p in self.parts]

    @property
    def volume(self) -> float:
        """m^3: the visual mesh's when there is one (convex parts of a decomposition overlap), else
        the sum of the analytic parts' volumes (they only share faces)."""
        if self.visual is not None:
            return float(self.visual.volume)
        return float(sum(h.volume for h in self.hulls))

    @property
    def mass(self) -> float:
        return self.density * self.volume

    def mesh(self) -> trimesh.Trimesh:
        """The surface cameras see: the visual mesh, else all convex parts as one triangle mesh
        (built once; callers must not modify it)."""
        if self.visual is not None:
            return self.visual
        return self._parts_mesh

    @functools.cached_property
    def _parts_mesh(self) -> trimesh.Trimesh:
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


# The wall decomposition of the concave shells: (angular sectors, profile bands). An object's params
# may set ``sectors`` and ``bands`` (coarser cells: fewer PhysX shapes, so cheaper contacts; the hollow
# stays); unset, these, which every dataset made before the option has (their bytes stay the same).
SHELL_CELLS = {"bowl": (12, 3), "plate": (16, 2), "mug": (12, 1), "cup": (12, 1), "glass": (12, 1)}
COARSE_CELLS = {"bowl": (8, 2), "plate": (10, 1), "mug": (8, 1), "cup": (8, 1), "glass": (8, 1)}
CELLS = {"fine": SHELL_CELLS, "coarse": COARSE_CELLS}  # GenConfig.cells: the decomposition of new clutters
MIN_SECTORS = 6


def _cells(category: str, p: dict) -> dict:
    """{"sectors": S, "bands": B} of one shell object: its params' where set, else its category's."""
    sectors, bands = SHELL_CELLS[category]
    return {"sectors": int(p.get("sectors", sectors)), "bands": int(p.get("bands", bands))}


def _bowl(p: dict) -> list[np.ndarray]:
    """Bowl: flat disc base plus a curved revolved wall; origin at the base centre + half height."""
    R, h, t = float(p["radius"]), float(p["height"]), float(p["thickness"])
    rb = R * float(p["base_ratio"])
    # wall bulges outward: quarter-ellipse from (rb, t) to (R, h)
    cells = _cells("bowl", p)
    s = np.linspace(0.0, 1.0, cells["bands"] + 1)
    prof = np.stack([rb + (R - rb) * np.sin(s * np.pi / 2), t + (h - t) * (1 - np.cos(s * np.pi / 2))], axis=1)
    walls = revolved_shell_parts(prof, t, sectors=cells["sectors"])
    a = np.arange(PRISM_SIDES) * (2 * np.pi / PRISM_SIDES)
    ring = np.stack([rb * np.cos(a), rb * np.sin(a)], axis=1)
    base = np.concatenate([np.c_[ring, np.zeros(PRISM_SIDES)], np.c_[ring, np.full(PRISM_SIDES, t)]])
    parts = [base] + walls
    return [q - np.array([0.0, 0.0, h / 2]) for q in parts]


def _ring(r: float, z: float, sides: int, phase: float = 0.0) -> np.ndarray:
    a = phase + np.arange(sides) * (2 * np.pi / sides)
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(sides, z)], axis=1)


def revolved_solid_parts(profile: np.ndarray, sides: int = PRISM_SIDES) -> list[np.ndarray]:
    """Solid of revolution about z: one convex frustum per profile segment (exact for a polyline).

    profile: (M, 2) (radius, z) from the bottom up, z increasing.
    """
    return [np.concatenate([_ring(r0, z0, sides), _ring(r1, z1, sides)])
            for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:])]


def _shell(R: float, h: float, t: float, rb: float, bulge: float, bands: int, sectors: int, base_t: float | None = None) -> list[np.ndarray]:
    """Open vessel: base disc of radius ``rb`` plus a wall from (rb, base) to the rim (R, h).

    ``bulge`` in [0, 1] blends a straight wall (0) with a quarter-ellipse bulging outward (1).
    Origin at the centre of the bounding box.
    """
    base_t = t if base_t is None else base_t
    s = np.linspace(0.0, 1.0, bands + 1)
    straight = np.stack([rb + (R - rb) * s, base_t + (h - base_t) * s], axis=1)
    curved = np.stack([rb + (R - rb) * np.sin(s * np.pi / 2), base_t + (h - base_t) * (1 - np.cos(s * np.pi / 2))], axis=1)
    prof = (1 - bulge) * straight + bulge * curved
    walls = revolved_shell_parts(prof, t, sectors=sectors)
    base = np.concatenate([_ring(rb, 0.0, PRISM_SIDES), _ring(rb, base_t, PRISM_SIDES)])
    return [q - np.array([0.0, 0.0, h / 2]) for q in [base] + walls]


def _plate(p: dict) -> list[np.ndarray]:
    R, h = float(p["radius"]), float(p["height"])
    return _shell(R, h, float(p["thickness"]), R * float(p["base_ratio"]), bulge=0.3, **_cells("plate", p))


def _cup(p: dict) -> list[np.ndarray]:
    R, h = float(p["radius"]), float(p["height"])
    return _shell(R, h, float(p["thickness"]), R * float(p["base_ratio"]), bulge=0.0, **_cells("cup", p))


def _glass(p: dict) -> list[np.ndarray]:
    R, h = float(p["radius"]), float(p["height"])
    return _shell(R, h, float(p["thickness"]), R * float(p["base_ratio"]), bulge=0.0, **_cells("glass", p), base_t=0.008)


def _mug(p: dict) -> list[np.ndarray]:
    """Straight-walled cup plus a C-shaped handle of three boxes on +x."""
    R, h, t = float(p["radius"]), float(p["height"]), float(p["thickness"])
    body = _shell(R, h, t, R, bulge=0.0, **_cells("mug", p))
    reach, w, bar = float(p["handle_reach"]), 0.012, 0.008  # handle reach beyond the wall (m), width, bar thickness
    zt, zb = h / 2 - 0.015, -h / 2 + 0.015

    def slab(x0, x1, z0, z1):
        return np.array([[x, y, z] for x in (x0, x1) for y in (-w / 2, w / 2) for z in (z0, z1)])

    handle = [slab(R - t / 2, R + reach, zt - bar, zt), slab(R - t / 2, R + reach, zb, zb + bar),
              slab(R + reach - bar, R + reach, zb + bar, zt - bar)]
    return body + handle


def _bottle(p: dict) -> list[np.ndarray]:
    R, h, rn = float(p["radius"]), float(p["height"]), float(p["neck_radius"])
    zs = float(p["shoulder"]) * h
    prof = np.array([[R * 0.95, 0.0], [R, 0.01], [R, zs], [rn * 1.1, zs + (h - zs) * 0.6], [rn, h]])
    return [q - np.array([0.0, 0.0, h / 2]) for q in revolved_solid_parts(prof)]


def _jar(p: dict) -> list[np.ndarray]:
    R, h = float(p["radius"]), float(p["height"])
    lid = 0.015
    prof = np.array([[R * 0.92, 0.0], [R, 0.006], [R, h - lid - 0.006], [R * 0.9, h - lid], [R * 0.93, h - lid + 0.002], [R * 0.93, h]])
    return [q - np.array([0.0, 0.0, h / 2]) for q in revolved_solid_parts(prof)]


def _pen(p: dict) -> list[np.ndarray]:
    r, length = float(p["radius"]), float(p["length"])
    return [np.concatenate([_ring(r, -length / 2, 8), _ring(r, length / 2, 8)])]


def _fruit(p: dict) -> list[np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    r = float(p["radius"])
    return [np.asarray(sphere.vertices) * np.array([r, r, r * float(p["squash"])])]


def _banana(p: dict) -> list[np.ndarray]:
    """A tube of radius ``thickness`` bent along an arc of ``arc_radius`` over ``angle`` rad."""
    Ra, ang, r = float(p["arc_radius"]), float(p["angle"]), float(p["thickness"])
    segs = 6
    angles = np.linspace(-ang / 2, ang / 2, segs + 1)
    taper = 0.55 + 0.45 * np.sin(np.linspace(0, np.pi, segs + 1))  # thinner at both tips
    rings = []
    for a, k in zip(angles, taper):
        centre = np.array([Ra * np.sin(a), 0.0, Ra * (1 - np.cos(a))])
        tangent = np.array([np.cos(a), 0.0, np.sin(a)])
        u, v = np.array([0.0, 1.0, 0.0]), np.cross(tangent, [0.0, 1.0, 0.0])
        phi = np.arange(8) * (2 * np.pi / 8)
        rings.append(centre + r * k * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
    parts = [np.concatenate([a, b]) for a, b in zip(rings[:-1], rings[1:])]
    mid = np.concatenate(parts).mean(0)
    return [q - mid for q in parts]


def _block(p: dict) -> list[np.ndarray]:
    return _box({"size": p["size"]})


@dataclasses.dataclass(frozen=True)
class Category:
    """A procedural category: parameter sampler, part builder, density (kg/m^3), friction."""

    name: str
    sample: Callable[[np.random.Generator], dict]
    build: Callable[[dict], list[np.ndarray]]
    density: float
    friction: float
    concave: bool = False
    doc: str = ""


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 4)


def _shell_params(rng, radius, height, thickness, base_ratio):
    return {"radius": _u(rng, *radius), "height": _u(rng, *height), "thickness": thickness, "base_ratio": _u(rng, *base_ratio)}


def _block_size(rng):
    s = _u(rng, 0.025, 0.05)
    return {"size": [round(s * _u(rng, 0.9, 1.1), 4), round(s * _u(rng, 0.9, 1.1), 4), round(s * _u(rng, 0.9, 1.1), 4)]}


CATEGORIES: dict[str, Category] = {
    c.name: c
    for c in [
        # The first three are the skeleton's and keep their samplers byte for byte (the demo depends on them).
        Category("box", lambda rng: {"size": [_u(rng, 0.05, 0.12), _u(rng, 0.05, 0.12), _u(rng, 0.025, 0.07)]},
                 _box, density=400.0, friction=0.6, doc="packaging box, 5-12 x 5-12 x 2.5-7 cm"),
        Category("can", lambda rng: {"radius": _u(rng, 0.025, 0.04), "height": _u(rng, 0.06, 0.11)},
                 _prism, density=500.0, friction=0.5, doc="16-sided prism, r 2.5-4 cm, h 6-11 cm"),
        Category("bowl", lambda rng: {"radius": _u(rng, 0.055, 0.08), "height": _u(rng, 0.035, 0.055), "thickness": 0.006,
                                      "base_ratio": _u(rng, 0.45, 0.6)},
                 _bowl, density=900.0, friction=0.5, concave=True, doc="revolved shell, r 5.5-8 cm, h 3.5-5.5 cm"),
        Category("plate", lambda rng: _shell_params(rng, (0.08, 0.12), (0.015, 0.025), 0.005, (0.55, 0.7)),
                 _plate, density=2200.0, friction=0.4, concave=True, doc="shallow revolved shell, r 8-12 cm"),
        Category("mug", lambda rng: {"radius": _u(rng, 0.035, 0.045), "height": _u(rng, 0.08, 0.1), "thickness": 0.005,
                                     "handle_reach": _u(rng, 0.018, 0.025)},
                 _mug, density=2000.0, friction=0.5, concave=True, doc="straight shell + 3-box handle, r 3.5-4.5 cm"),
        Category("cup", lambda rng: _shell_params(rng, (0.035, 0.045), (0.08, 0.11), 0.004, (0.7, 0.8)),
                 _cup, density=800.0, friction=0.5, concave=True, doc="tapered paper/plastic cup"),
        Category("glass", lambda rng: _shell_params(rng, (0.03, 0.04), (0.09, 0.14), 0.004, (0.85, 0.95)),
                 _glass, density=2500.0, friction=0.3, concave=True, doc="drinking glass with a thick base"),
        Category("bottle", lambda rng: {"radius": _u(rng, 0.03, 0.04), "height": _u(rng, 0.18, 0.25),
                                        "neck_radius": _u(rng, 0.012, 0.015), "shoulder": _u(rng, 0.6, 0.7)},
                 _bottle, density=500.0, friction=0.4, doc="solid of revolution, body + shoulder + neck"),
        Category("jar", lambda rng: {"radius": _u(rng, 0.035, 0.05), "height": _u(rng, 0.07, 0.12)},
                 _jar, density=900.0, friction=0.5, doc="solid of revolution with a lid"),
        Category("book", lambda rng: {"size": [_u(rng, 0.15, 0.25), _u(rng, 0.10, 0.18), _u(rng, 0.015, 0.04)]},
                 _box, density=650.0, friction=0.6, doc="15-25 x 10-18 x 1.5-4 cm"),
        Category("tablet", lambda rng: {"size": [_u(rng, 0.18, 0.26), _u(rng, 0.12, 0.18), _u(rng, 0.006, 0.012)]},
                 _box, density=1500.0, friction=0.5, doc="tablet / notebook, 6-12 mm thick"),
        Category("pen", lambda rng: {"radius": _u(rng, 0.005, 0.008), "length": _u(rng, 0.12, 0.15)},
                 _pen, density=1100.0, friction=0.5, doc="8-sided prism, 12-15 cm"),
        Category("fruit", lambda rng: {"radius": _u(rng, 0.03, 0.045), "squash": _u(rng, 0.85, 1.0)},
                 _fruit, density=850.0, friction=0.6, doc="round fruit (apple, orange): squashed icosphere"),
        Category("banana", lambda rng: {"arc_radius": _u(rng, 0.1, 0.14), "angle": _u(rng, 1.6, 2.1), "thickness": _u(rng, 0.015, 0.019)},
                 _banana, density=900.0, friction=0.6, concave=True, doc="tapered tube bent along an arc, 6 convex segments"),
        Category("tray", lambda rng: {"size": [_u(rng, 0.2, 0.3), _u(rng, 0.12, 0.2), _u(rng, 0.01, 0.018)]},
                 _box, density=700.0, friction=0.5, doc="tray / cutting board"),
        Category("block", _block_size, _block, density=700.0, friction=0.6, doc="toy block, 2.5-5 cm"),
    ]
}


# Every category takes these physical overrides besides its shape (``mesh`` too); unset, the category's own.
MATERIAL_PARAMS = {"density": "kg/m^3, > 0", "friction": ">= 0"}
# The shells also take their wall decomposition (SHELL_CELLS): the least of each.
CELL_PARAMS = {"sectors": MIN_SECTORS, "bands": 1}
MESH_PARAMS = ("path", "size", "density", "friction", "sha256", "category")
_UNIT_RATIOS = ("base_ratio", "shoulder", "squash")  # fractions in (0, 1]


def shape_params(category: str) -> dict[str, str]:
    """The shape parameters of a procedural category and their form: ``"xyz"`` (three lengths in
    metres) or ``"number"`` (one positive number; lengths in metres, angles in radians)."""
    draw = CATEGORIES[category].sample(np.random.default_rng(0))
    return {k: "xyz" if isinstance(v, list) else "number" for k, v in draw.items()}


def _positive_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v)) and v > 0


def check_params(category: str, params: dict) -> None:
    """Refuse what a hand-written object's parameters cannot mean: unknown names, missing ones, values
    that are not positive finite numbers (or three of them for a size), ratios outside (0, 1], a wall
    thicker than its radius. The message names the parameter, its value and what was expected."""
    if category == "mesh":
        unknown = sorted(set(params) - set(MESH_PARAMS))
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r}; a mesh takes {', '.join(MESH_PARAMS)}")
        if "path" not in params:
            raise ValueError("missing parameter 'path' (the mesh file)")
        if not _positive_number(params.get("size")):
            raise ValueError(f"parameter 'size' must be one positive number (the longest extent in metres), got {params.get('size')!r}")
        shape = {}
    elif category not in CATEGORIES:
        raise ValueError(f"unknown object category {category!r}; expected one of {sorted(CATEGORIES)} or 'mesh'")
    else:
        shape = shape_params(category)
        optional = [*MATERIAL_PARAMS, *(CELL_PARAMS if category in SHELL_CELLS else ())]
        unknown = sorted(set(params) - set(shape) - set(optional))
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r}; a {category} takes {', '.join([*shape, *optional])}")
        missing = [k for k in shape if k not in params]
        if missing:
            raise ValueError(f"missing parameter {missing[0]!r}; a {category} takes {', '.join(shape)}")
    for k, form in shape.items():
        v = params[k]
        if form == "xyz":
            if not (isinstance(v, list) and len(v) == 3 and all(_positive_number(x) for x in v)):
                raise ValueError(f"parameter {k!r} must be a list of three positive numbers (x, y, z in metres), got {v!r}")
        elif not _positive_number(v):
            raise ValueError(f"parameter {k!r} must be a positive number, got {v!r}")
        elif k in _UNIT_RATIOS and v > 1:
            raise ValueError(f"parameter {k!r} must be a fraction in (0, 1], got {v!r}")
    if "thickness" in shape and "radius" in shape and params["thickness"] >= params["radius"]:
        raise ValueError(f"parameter 'thickness' ({params['thickness']!r}) must be less than 'radius' ({params['radius']!r})")
    for k, least in CELL_PARAMS.items():
        v = params.get(k, least)
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= least):
            raise ValueError(f"parameter {k!r} must be an integer of at least {least} (cells of the wall), got {v!r}")
    if "density" in params and not _positive_number(params["density"]):
        raise ValueError(f"parameter 'density' must be a positive number in kg/m^3, got {params['density']!r}")
    f = params.get("friction", 0.5)
    if not (isinstance(f, (int, float)) and not isinstance(f, bool) and np.isfinite(f) and f >= 0):
        raise ValueError(f"parameter 'friction' must be a number >= 0, got {f!r}")


def build_geometry(spec: ObjectSpec) -> ObjectGeometry:
    """Turn a spec into geometry; unknown categories fail with the list of known ones. ``density`` and
    ``friction`` in the params override the category's (generated objects never set them).

    Category ``mesh`` is a user mesh file (see :mod:`clutterbench.datagen.meshes`)."""
    if spec.category == "mesh":
        from .meshes import mesh_geometry

        return mesh_geometry(spec.params)
    if spec.category not in CATEGORIES:
        raise ValueError(f"unknown object category {spec.category!r}; expected one of {sorted(CATEGORIES)} or 'mesh'")
    cat = CATEGORIES[spec.category]
    parts = cat.build(spec.params)
    for part in parts:
        if not np.all(np.isfinite(part)) or len(part) < 4:
            raise ValueError(f"object {json.dumps(spec.to_json())} has a degenerate convex part")
    geom = ObjectGeometry(category=cat.name, parts=parts, density=float(spec.params.get("density", cat.density)),
                          friction=float(spec.params.get("friction", cat.friction)))
    if any(h.volume < 1e-9 for h in geom.hulls):
        raise ValueError(f"object {json.dumps(spec.to_json())} has a convex part of zero volume")
    return geom


def sample_spec(category: str, rng: np.random.Generator) -> ObjectSpec:
    return ObjectSpec(category=category, params=CATEGORIES[category].sample(rng))


def with_cells(spec: ObjectSpec, cells: str) -> ObjectSpec:
    """``spec`` with the wall decomposition ``cells`` (a key of :data:`CELLS`) in its params; the fine
    one leaves the params as they are (what every release before the option records)."""
    if cells not in CELLS:
        raise ValueError(f"unknown cells {cells!r}; expected one of {', '.join(CELLS)}")
    if cells == "fine" or spec.category not in CELLS[cells]:
        return spec
    sectors, bands = CELLS[cells][spec.category]
    return ObjectSpec(spec.category, {**spec.params, "sectors": sectors, "bands": bands})
