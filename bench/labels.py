"""Label agreement of a physics setting: rollouts/s and the labels it makes, against the old step
(PhysX's own 1 cm contact offset, 1/240 s, 60 + 60 steps: what every dataset before the settings ran).

    .venv/bin/python bench/labels.py [--scenarios kitchen,desk] [--clutters 3] [--directions 17]
        [--candidate contact_offset=0.006,timestep=1/120,hold=15,settle=15] [--candidate cells=coarse] [--certificates]
    .venv/bin/python bench/labels.py --data kitchen-clutters@1.0.0 --store runs/store --split test --clutters 4

For each clutter (made by the clutters stage in a temporary store, or read from ``--data``) the full
directions sweep (every object x every direction: one fresh-scene probe each, datagen/probe.py) runs
under every setting, interleaved clutter by clutter so the machine's noise falls on all of them:

- ``default``: that old step (datagen/sim.py PhysicsConfig, PullConfig; new datasets default to
  datagen/pipeline.py GEN_PULL, one of the candidates this bench measured);
- ``floor``: the default again, with every pose shifted 1 um along x. Nothing physical changes, so
  whatever disagrees here is the simulator's own sensitivity: no setting can agree with the default
  better than the default agrees with itself. Read each candidate's agreement against this row;
- each ``--candidate``: KEY=VALUE pairs of PhysicsConfig fields (``contact_offset``,
  ``solver_iterations``, ``timestep`` in s or as ``1/120``) and of the retrieval step's timing
  (``steps``: physics steps of the 20 cm pull, so fewer is a faster pull; ``hold``, ``settle``:
  steps held still after the pull, and steps settled after the object is taken away; PullConfig).
  Timing keys count steps of the candidate's time step; unset, they last as long as the default's.
  ``cells=coarse`` cuts the shells' walls into fewer convex cells (datagen/objects.py CELLS) and
  brings the pile to rest in that geometry first, as a clutters release in it would make it: its
  objects shift (the run prints by how much), so its agreement mixes the new geometry with a
  slightly different pile, and the ``moved share`` column (the share of moved labels, itself no
  agreement) says whether the labels' statistics kept.

Agreement with ``default`` (share of equal labels; 95% CI from a bootstrap over whole clutters):
moved labels of every (pulled, direction, other) triple and of the adjacent pairs alone (the local
dynamics predictor's data); ``moved_stable``: the moved labels of the triples whose label the floor
reproduced (a 1 um shift did not flip it), so a candidate's disagreement there is its own and not
the simulator's sensitivity (empty for the default row, which defines them); the ground-truth support graph's entries and whole graphs; each object's
best direction; with ``--certificates``, the certificate's track (standard / hard / uncertified) of
the baseline's target, searched and replayed live in each setting.

The last table times the project's probe against a bare loop of the same SAPIEN calls (build, pull,
hold, remove, settle, read poses) on the same rollouts, checks that both end in the same poses, and
prints the ratio of their rollouts/s (the project's overhead). Every figure comes from this run.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from clutterbench.common.configs import UnknownKey, key_values
from clutterbench.common.directions import hemisphere_directions
from clutterbench.common.stats import cluster_bootstrap
from clutterbench.datagen.certify import CertifyConfig, certify
from clutterbench.datagen.clutter import ClutterSpec, canonical_rest
from clutterbench.datagen.episode import EpisodeConfig
from clutterbench.datagen.objects import CELLS, build_geometry, with_cells
from clutterbench.datagen.pipeline import GenConfig, generate_stage
from clutterbench.datagen.probe import choose_target, probe, sweep
from clutterbench.datagen.sim import PHYSX_DEFAULTS, TABLE_HALF, TIMESTEP, MovementThresholds, PhysicsConfig, PullConfig, Sim
from clutterbench.datagen.step import retrieve
from clutterbench.datasets.loaders import load_clutters

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import sapien
    import sapien.physx as physx

FLOOR_SHIFT = 1e-6  # m: the floor setting's shift of every pose


TIMING = ("steps", "hold", "settle")  # PullConfig fields a candidate may set


@dataclasses.dataclass(frozen=True)
class Setting:
    """One compared setting: its retrieval step, the poses' shift (the floor) and the shells' cells."""

    name: str
    pull: PullConfig
    shift: float = 0.0
    cells: str = "fine"


def _seconds(text: str) -> float:
    """``0.004`` or ``1/240`` -> seconds."""
    num, slash, den = text.partition("/")
    return float(num) / float(den) if slash else float(text)


def parse_candidate(text: str) -> Setting:
    """``contact_offset=0.006,hold=30`` -> the setting (one clear sentence when wrong). Timing keys are
    steps of the candidate's ``timestep``; unset, they last as long as the default's."""
    kinds = {f.name: int for f in dataclasses.fields(PhysicsConfig)} | {k: int for k in TIMING} | \
        {"contact_offset": float, "timestep": _seconds, "cells": str}
    try:
        kw = key_values(text, kinds)
    except UnknownKey as e:
        raise SystemExit(f"bench/labels.py: --candidate {text!r}: expected KEY=VALUE pairs with KEY one of {e.keys}")
    except ValueError as e:
        raise SystemExit(f"bench/labels.py: --candidate {text!r}: {e}")
    cells = kw.pop("cells", "fine")
    if cells not in CELLS:
        raise SystemExit(f"bench/labels.py: --candidate {text!r}: cells must be one of {', '.join(CELLS)}, got {cells!r}")
    try:
        physics = PhysicsConfig(**{k: kw.pop(k) for k in list(kw) if k not in TIMING})
        physics.validate()
        timing = {k: kw.get(k, physics.steps(getattr(PullConfig(), k))) for k in TIMING}
        cfg = PullConfig(physics=physics, **timing)
        cfg.validate()
    except ValueError as e:
        raise SystemExit(f"bench/labels.py: --candidate {text!r}: {e}")
    if cfg.measured_held:
        raise SystemExit(f"bench/labels.py: --candidate {text!r}: settle must be at least 1 step (0 is label rule 1)")
    return Setting(label(cfg, cells), cfg, cells=cells)


def label(cfg: PullConfig, cells: str = "fine") -> str:
    ref = {**dataclasses.asdict(PHYSX_DEFAULTS), **{k: getattr(PullConfig(), k) for k in TIMING}}
    now = {**dataclasses.asdict(cfg.physics), **{k: getattr(cfg, k) for k in TIMING}}
    text = [f"{k}={'1/%d' % round(1 / v) if k == 'timestep' else v}" for k, v in now.items() if v != ref[k]]
    return ",".join(text + ([f"cells={cells}"] if cells != "fine" else [])) or "default"


def pile_in(spec: ClutterSpec, cells: str) -> ClutterSpec:
    """The pile with its shells cut into ``cells``: the same objects, brought to rest in the new
    geometry as the clutters stage would (so a few objects shift)."""
    if cells == "fine":
        return spec
    objects = [with_cells(o, cells) for o in spec.objects]
    rest = canonical_rest([build_geometry(o) for o in objects], spec.poses, f"pile {spec.seed} in {cells} cells")
    return dataclasses.replace(spec, objects=objects, poses=rest)


def clutters_of(args) -> list[dict]:
    if args.data:
        from clutterbench.datasets.manifest import DatasetError

        try:
            return load_clutters(args.data, args.split, store=args.store)[: args.clutters]
        except (DatasetError, FileNotFoundError, ValueError) as e:
            raise SystemExit(f"bench/labels.py: --data {args.data}: {e}")
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in args.scenarios.split(","):
            cfg = GenConfig(scenario=s, train_clutters=args.clutters, test_clutters=0)
            ds = generate_stage("clutters", cfg, "0.1.0", tmp, workers=1, progress=False)
            out += [dict(c, scenario=s) for c in load_clutters(ds, "train")]
    return out


def bare_rollout(geoms, poses: np.ndarray, i: int, d: np.ndarray, pull: PullConfig) -> tuple[np.ndarray, float]:
    """The probe's physics in plain SAPIEN calls, none of the project's: final poses (n,7) and seconds."""
    t0 = time.perf_counter()
    scene = sapien.Scene([physx.PhysxCpuSystem()])
    scene.set_timestep(TIMESTEP)
    table = physx.PhysxRigidStaticComponent()
    table.attach(physx.PhysxCollisionShapeBox(half_size=np.array(TABLE_HALF, np.float32), material=physx.PhysxMaterial(0.6, 0.6, 0.0)))
    e = sapien.Entity()
    e.name = "table"
    e.add_component(table)
    e.set_pose(sapien.Pose(p=[0.0, 0.0, -TABLE_HALF[2]]))
    scene.add_entity(e)
    bodies, ents = [], []
    for g, p in zip(geoms, poses):
        mat = physx.PhysxMaterial(g.friction, g.friction, 0.0)
        b = physx.PhysxRigidDynamicComponent()
        for part in g.parts:
            s = physx.PhysxCollisionShapeConvexMesh(vertices=np.ascontiguousarray(part, np.float32), scale=np.ones(3, np.float32), material=mat)
            s.set_density(g.density)
            b.attach(s)
        b.set_max_depenetration_velocity(1.0)
        b.set_angular_damping(0.5)
        b.set_linear_damping(0.1)
        e = sapien.Entity()
        e.name = f"obj{len(bodies)}"
        e.add_component(b)
        e.set_pose(sapien.Pose(p=p[:3].astype(np.float32), q=p[3:7].astype(np.float32)))
        scene.add_entity(e)
        bodies.append(b)
        ents.append(e)

    def step():
        for j, b in enumerate(bodies):
            if b is not None and j != i:
                b.wake_up()
        scene.step()

    body = bodies[i]
    body.set_kinematic(True)
    start = np.asarray(body.entity_pose.p, np.float64)
    q = body.entity_pose.q
    d = d / np.linalg.norm(d)

    def target(dist):
        body.set_kinematic_target(sapien.Pose(p=(start + d * dist).astype(np.float32), q=q))
        step()

    per = pull.distance / pull.steps
    for s in range(1, pull.steps + 1):
        target(pull.distance * s / pull.steps)
    pulled, name = pull.distance, ents[i].name
    def touching() -> bool:
        for c in scene.get_contacts():
            names = {c.bodies[0].entity.name, c.bodies[1].entity.name}
            if name in names and "table" not in names and len(names) == 2 and c.points \
                    and min(x.separation for x in c.points) < pull.clearance:
                return True
        return False

    while pulled < pull.max_distance - 1e-9 and touching():
        goal = min(pull.max_distance, pulled + pull.extend)
        n = max(1, int(round((goal - pulled) / per)))
        for s in range(1, n + 1):
            target(pulled + (goal - pulled) * s / n)
        pulled = goal
    for _ in range(pull.hold):
        step()
    scene.remove_entity(ents[i])
    bodies[i] = None
    for _ in range(pull.settle):
        step()
    poses = np.array([np.r_[b.entity_pose.p, b.entity_pose.q] if b is not None else np.full(7, np.nan) for b in bodies])
    return poses, time.perf_counter() - t0


def project_rollout(geoms, poses: np.ndarray, i: int, d: np.ndarray, pull: PullConfig) -> tuple[np.ndarray, float]:
    """:func:`probe`'s rollout, returning the final poses (n,7) and seconds, to set beside the bare loop's."""
    t0 = time.perf_counter()
    sim = Sim.from_poses(geoms, poses, physics=pull.physics)
    retrieve(sim, i, d, pull)
    return sim.poses(), time.perf_counter() - t0


def agreement(rows: list[dict], name: str) -> str:
    iv = cluster_bootstrap([r[name] for r in rows], [r["clutter"] for r in rows])
    lo = "–" if not np.isfinite(iv.low) else f"{iv.low:.3f}"
    hi = "–" if not np.isfinite(iv.high) else f"{iv.high:.3f}"
    return f"{iv.mean:.3f} [{lo}, {hi}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="kitchen,desk", help="scenarios whose clutters are generated (without --data)")
    p.add_argument("--clutters", type=int, default=3, help="clutters per scenario (with --data: the first N of the split)")
    p.add_argument("--data", default="", help="read the clutters from this clutters dataset instead (NAME@VERSION or a folder)")
    p.add_argument("--store", default=None, help="dataset store of --data")
    p.add_argument("--split", default="test", help="split of --data")
    p.add_argument("--directions", type=int, default=17, help="probe directions per object (1+2k)")
    p.add_argument("--candidate", action="append", default=[],
                   help="a setting to compare: KEY=VALUE pairs of contact_offset, solver_iterations, timestep, steps, hold, "
                        "settle, cells, "
                        "e.g. contact_offset=0.006,hold=30 (repeatable)")
    p.add_argument("--certificates", action="store_true", help="also certify each clutter in each setting (slow)")
    p.add_argument("--overhead", type=int, default=4, help="rollouts timed against the bare SAPIEN loop (0: skip)")
    args = p.parse_args()
    if args.clutters < 1:
        raise SystemExit(f"bench/labels.py: --clutters must be at least 1, got {args.clutters}")
    try:
        dirs = hemisphere_directions(args.directions)
    except ValueError as e:
        raise SystemExit(f"bench/labels.py: --directions {args.directions}: {e}")
    settings = [Setting("default", PullConfig()), Setting("floor", PullConfig(), FLOOR_SHIFT)] + [parse_candidate(c) for c in args.candidate]
    th = MovementThresholds()
    clutters = clutters_of(args)
    warm = ClutterSpec.from_json(clutters[0]["json"]["clutter"])
    for st in settings:  # untimed: the first rollouts of a process pay for imports and caches
        probe(warm.geometries(), warm.poses, 0, dirs[0], pull=st.pull)
    rows = {st.name: [] for st in settings}
    speed = {}  # (scenario, setting) -> [rollouts, seconds]
    for c in clutters:
        meta, key = c["json"], c["__key__"]
        spec = ClutterSpec.from_json(meta["clutter"])
        scenario = c.get("scenario") or spec.scenario
        n = meta["n"]
        adj = c["adjacency.npy"].astype(bool)
        visible = np.zeros(n, bool)
        visible[meta["visible"]] = True
        off = ~np.eye(n, dtype=bool)
        base = base_graph = target = stable = None
        piles = {cells: pile_in(spec, cells) for cells in sorted({st.cells for st in settings})}
        for cells, pile in piles.items():
            if cells != "fine":
                shift = np.linalg.norm(pile.poses[:, :3] - spec.poses[:, :3], axis=1) * 1000
                print(f"  {scenario}/{key} in {cells} cells: {sum(len(g.parts) for g in pile.geometries())} convex parts "
                      f"(fine: {sum(len(g.parts) for g in spec.geometries())}); at rest, objects shifted by a median "
                      f"{np.median(shift):.1f} mm, at most {shift.max():.1f} mm", flush=True)
        for st in settings:
            name, pull, pile = st.name, st.pull, piles[st.cells]
            geoms, poses = pile.geometries(), pile.poses.copy()
            poses[:, 0] += st.shift
            t = time.perf_counter()
            sw = sweep(geoms, poses, dirs, th, pull)
            tally = speed.setdefault((scenario, name), [0, 0.0])
            tally[0] += n * len(dirs)
            tally[1] += time.perf_counter() - t
            graph = sw.support_graph()
            if base is None:
                base, base_graph, target = sw, graph, choose_target(graph, visible, meta["seed"])
            same = sw.moved == base.moved  # (pulled, direction, other)
            if name == "floor":  # the triples a 1 um shift does not flip: the default's reproducible labels
                stable = same & np.broadcast_to(off[:, None, :], same.shape)
            row = {"clutter": f"{scenario}/{key}", "scenario": scenario,
                   "moved_all": float(same[np.broadcast_to(off[:, None, :], same.shape)].mean()),
                   "moved_adjacent": float(same[np.broadcast_to((adj & off)[:, None, :], same.shape)].mean())
                   if (adj & off).any() else None,
                   "moved_stable": float(same[stable].mean()) if stable is not None and stable.any() else None,
                   "graph_entries": float((graph == base_graph)[off].mean()),
                   "graph_whole": float((graph == base_graph).all()),
                   "best_direction": float((sw.best_direction == base.best_direction).mean()),
                   "moved_share": float(sw.moved[np.broadcast_to(off[:, None, :], sw.moved.shape)].mean())}
            if args.certificates:
                cert = certify(pile, target, graph, sw.translation, sw.rotation, dirs,
                               EpisodeConfig(pull=pull), CertifyConfig(), seed=meta["seed"])
                row["track"] = cert["track"] if cert["certified"] else "uncertified"
            rows[name].append(row)
        if args.certificates:
            for name in rows:
                rows[name][-1]["certificate"] = float(rows[name][-1]["track"] == rows["default"][-1]["track"])
        print(f"  {rows['default'][-1]['clutter']}: {n} objects, {n * len(dirs)} rollouts per setting", flush=True)

    cols = ["moved_all", "moved_adjacent", "moved_stable", "graph_entries", "graph_whole", "best_direction"] + (["certificate"] if args.certificates else []) \
        + ["moved_share"]
    scen = sorted({r["scenario"] for r in rows["default"]})
    print(f"\nLabel agreement with the default physics ({len(clutters)} clutters, {args.directions} directions; "
          "95% CI over clutters)\n")
    print("| scenario | setting | rollouts/s (1 core) | speed-up | " + " | ".join(cols) + " |")
    print("|---" * (4 + len(cols)) + "|")
    for s in scen:
        base_rate = speed[(s, "default")][0] / speed[(s, "default")][1]
        for name in rows:
            sub = [r for r in rows[name] if r["scenario"] == s]
            rate = speed[(s, name)][0] / speed[(s, name)][1]
            vals = [agreement(sub, k) if any(r.get(k) is not None for r in sub) else "–" for k in cols]
            print(f"| {s} | {name} | {rate:.1f} | {rate / base_rate:.2f}x | " + " | ".join(vals) + " |")
    if args.certificates:
        print("\ncertificate tracks: " + "; ".join(f"{name}: " + ", ".join(r["track"] for r in rows[name]) for name in rows))

    if args.overhead:
        pull = PullConfig()
        c = clutters[0]
        spec = ClutterSpec.from_json(c["json"]["clutter"])
        geoms = spec.geometries()
        rng = np.random.default_rng(0)
        tp = tb = 0.0
        same = True
        for r in range(args.overhead):  # alternate which runs first, so neither gets the warmer caches
            i, k = int(rng.integers(c["json"]["n"])), int(rng.integers(len(dirs)))
            if r % 2:
                b, tb_ = bare_rollout(geoms, spec.poses, i, dirs[k], pull)
                a, ta = project_rollout(geoms, spec.poses, i, dirs[k], pull)
            else:
                a, ta = project_rollout(geoms, spec.poses, i, dirs[k], pull)
                b, tb_ = bare_rollout(geoms, spec.poses, i, dirs[k], pull)
            tp, tb = tp + ta, tb + tb_
            same &= bool(np.array_equal(np.nan_to_num(a, nan=-9.0), np.nan_to_num(b, nan=-9.0)))
        print(f"\nOverhead against bare SAPIEN ({args.overhead} rollouts of {c['__key__']}): project {args.overhead / tp:.2f} "
              f"rollouts/s, bare loop {args.overhead / tb:.2f} rollouts/s, ratio {tb / tp:.2f}x of bare; same final poses: {same}")


if __name__ == "__main__":
    main()
