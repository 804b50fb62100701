"""The generators: one stage per record kind, each writing a versioned dataset ``<scenario>-<kind>``.

Stages and their parents (lineage):

- ``clutters``   (no parent) one record per scene, key ``c<seed:09d>``. ``json``: clutter spec
  (objects, settled poses, seed), ``n``, ``visible`` objects, the largest null-rollout changes
  (the noise floor); ``points.npy`` (N,3) f32 m; ``labels.npy`` (N,) i32; ``adjacency.npy`` (n,n)
  u8 observed adjacency; ``contact.npy`` (n,n) u8 objects touching at rest (contact is not support).
- ``directions`` (parent clutters) the probe sweep. Stream ``directions``, one record per object,
  key ``c<seed>_o<i:02d>``: ``directions.npy`` (q,3) f32, ``translation.npy``/``rotation.npy`` (q,n)
  f32 (m, rad) of every object when i is pulled along each direction, ``moved.npy`` (q,n) u8,
  ``scores.npy`` (q,) f32. Stream ``graphs``, one per clutter, key ``c<seed>``: ``support.npy``
  (n,n) u8 ground-truth support graph ([i, j] = retrieving i along its best direction moves j);
  ``json``: target, its transitive ``support_set`` and ``support_depth`` (longest support chain).
- ``dynamics``   (parents clutters, directions) one record per (i, j, d), key
  ``c<seed>_o<i>_o<j>_d<k>``: every direction for j adjacent to i in the observation, i's best
  direction and "up" for every other visible pair. ``json``: i, j, direction (3 floats, f32
  values), moved, translation (m), rotation (rad), adjacent, hops (observed-adjacency graph
  distance, -1 if unreachable), best_direction. Format 2 (``dynamics_format``, the default) stores
  each visible object's particles once per clutter, in stream ``particles`` (key ``c<seed>_o<i>``,
  ``particles.npy`` (r,3) f32 farthest-point-sampled, ``json``: object, seed); a pair refers to
  them by its clutter and i, j. Format 1 (the 0.x datasets) put ``pts_i.npy``, ``pts_j.npy`` and
  ``direction.npy`` in every pair record. No physics: labels come from the directions records.
- ``grasps``     (parent clutters) one record per candidate grasp of a visible object with the
  floating gripper, key ``c<seed>_o<i>_g<g:02d>``: ``point.npy`` (3,), ``rotation.npy`` (3,3) (z =
  approach, y = opening); ``json``: success (held through a 20 cm lift), moved (others that moved), opening (m, fingers before closing),
  disturbance (m), safe (held and nothing else moved), reason.

Train and test clutters come from disjoint seed ranges (:func:`clutter_seed`).

Crash safety: every clutter is a *work unit*. A finished unit is written to
``<out>.partial/units/<split>/`` (its tar files first, then a JSON marker, each atomically), so a
killed run restarts where it stopped. Shards are assembled from the units in seed order only when
all are done, moved into place, and the manifest is written last. The bytes do not depend on the
number of workers, the executor, or how many times the run was interrupted.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import os
import platform
import shutil
import sys
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .. import __version__
from ..common.directions import hemisphere_directions
from ..common.configs import check_options, nonnegative_int, nonnegative_number, one_of, option, optional, positive_int, positive_number
from ..common.executors import make_executor
from ..datasets.manifest import (DYNAMICS_FORMAT_VERSION, FORMAT_VERSION, MANIFEST, DatasetError, load_manifest,
                                 write_bytes_atomic, write_json_atomic)
from ..datasets.registry import Dataset, check_version, dataset_name, lineage_entry, mismatch_dir, open_dataset, parse_ref, store_dir
from ..datasets.loaders import particles_key
from ..datasets.reader import iter_raw, read_samples
from ..datasets.shards import ShardSetWriter, encode_tar
from .clutter import SCENARIOS, ClutterSpec, UnstableClutter, generate_clutter, get_scenario
from .objects import CELLS
from .observe import BACKENDS, Camera, Observation, adjacency, farthest_point_sample, observe, visible_points
from .probe import choose_target, graph_hops, longest_chain, null_probe, sweep, transitive_closure
from .gripper import GRASPS, GRIPPER
from .sim import PHYSX_DEFAULTS, MovementThresholds, PhysicsConfig, PullConfig, Sim
from .step import LABEL_RULE, LABEL_RULES, pull_config

SPLIT_OFFSET = {"train": 0, "test": 500_000}
SPLITS = ("train", "test")
STAGES = ("clutters", "directions", "dynamics", "grasps", "certificates")
TRAINING_STAGES = STAGES[:4]  # what `datagen all` makes; certificates are for evaluation releases
STREAMS = {"clutters": ("clutters",), "directions": ("directions", "graphs"), "dynamics": ("dynamics",), "grasps": ("grasps",),
           "certificates": ("certificates",)}
PARENTS = {"clutters": (), "directions": ("clutters",), "dynamics": ("clutters", "directions"), "grasps": ("clutters",),
           "certificates": ("clutters", "directions")}
STAGE_FIELDS = {
    "clutters": ("scenario", "train_clutters", "test_clutters", "seed", "num_points", "adjacency_eps", "observation",
                 "depth_noise", "views", "shard_size", "labels", "cells"),
    "directions": ("directions", "first", "split", "shard_size", "labels", "contact_offset", "solver_iterations", "timestep", "pull_hold",
                   "pull_settle"),
    "dynamics": ("particles", "first", "split", "shard_size", "labels", "dynamics_format"),
    "grasps": ("grasps", "first", "split", "shard_size", "labels", "gripper"),
    "certificates": ("certify_rollouts", "first", "split", "shard_size", "labels", "episode_settle", "contact_offset",
                     "solver_iterations", "timestep", "pull_hold", "pull_settle"),
}
# The PhysX setting of new directions and certificates (and so of their dynamics and episodes):
# contact offset 6 mm (from PhysX's 1 cm) and a 1/120 s time step (from 1/240 s), the pull as fast
# as before (20 cm in 60 steps) and hold and settle 1/8 s each (from 1/4 s). On kitchen piles it
# ran 3.2x the old step's rollouts/s with labels that agree with the old step's about as well as
# that step agrees with itself under a 1 um shift (bench/labels.py; README.md, "Cheaper labels").
# Datasets made before the fields record none and read back as the old step; the 1.1.0 training
# data of desk and sundries was made with 6 mm and 30 + 30 steps of 1/240 s, which they record.
GEN_PULL = PullConfig(steps=60, hold=15, settle=15, physics=PhysicsConfig(contact_offset=0.006, timestep=1 / 120))
# Scenarios whose new directions and certificates take another step: desk's labels moved under the
# 1/120 s step (moved labels 0.965 of the old step's over desk-directions@1.2.0's 80 test piles, the
# moved share +0.004), and at 1/180 s with hold and settle as long (22 steps each; 1.74x the old
# step's rollouts/s on 20 test piles, 1.82x on 4 generated ones) they agree 0.975, with graph
# entries 0.984 and no shift in the moved share (bench/label_versions.py on desk-directions@1.3.0;
# README.md, "Cheaper labels").
SCENARIO_PULL = {"desk": PullConfig(steps=90, hold=22, settle=22, physics=PhysicsConfig(contact_offset=0.006, timestep=1 / 180))}


def gen_pull(scenario: str) -> PullConfig:
    """The retrieval step new directions and certificates of ``scenario`` are made with."""
    return SCENARIO_PULL.get(scenario, GEN_PULL)


def _step_text(field: str) -> str:
    """A step field's default as the help shows it: the default step's, and the scenarios' own."""
    value = {"timestep": lambda p: f"1/{round(1 / p.physics.timestep)} s", "pull_hold": lambda p: str(p.hold),
             "pull_settle": lambda p: str(p.settle)}[field]
    return f"{value(GEN_PULL)}, " + ", ".join(f"{s} {value(p)}" for s, p in SCENARIO_PULL.items())


# the step settings of datasets that do not record them
LEGACY_STEP = {**dataclasses.asdict(PHYSX_DEFAULTS), "pull_hold": PullConfig().hold, "pull_settle": PullConfig().settle}
# certificates made before the field was recorded certified episodes that settled this long first
LEGACY_EPISODE_SETTLE = 60
# kept for readers of older code: the record kinds are the stage names
DYNAMICS_FORMATS = {1: "particles inside every pair record (0.x datasets)",
                    2: "particles once per object per clutter (stream `particles`), pairs refer to them"}
DYNAMICS_FORMAT = 2
ALL_STREAMS = frozenset(s for v in STREAMS.values() for s in v) | {"particles"}  # every shard name prefix a stage writes


def stage_streams(stage: str, cfg: "GenConfig") -> tuple[str, ...]:
    """The shard streams a stage writes with ``cfg`` (format 2 dynamics adds ``particles``)."""
    return ("particles", "dynamics") if stage == "dynamics" and cfg.dynamics_format >= 2 else STREAMS[stage]


def _known_scenario(label: str, v) -> None:
    get_scenario(v)


def _direction_count(label: str, v) -> None:
    positive_int(label, v)
    hemisphere_directions(v)  # 1 + 2k


def _split_or_all(label: str, v) -> None:
    if v not in ("", *SPLIT_OFFSET):
        raise ValueError(f"{label} must be one of {', '.join(SPLIT_OFFSET)} (or unset for every split), got {v!r}")


@dataclasses.dataclass(frozen=True)
class GenConfig:
    """Every generator setting; each stage records the fields it uses (:data:`STAGE_FIELDS`)."""

    scenario: str = option("demo", "scenario: " + ", ".join(SCENARIOS), check=_known_scenario)
    train_clutters: int = option(8, "training clutters", flag="clutters", check=positive_int)
    test_clutters: int = option(4, "held-out clutters", check=nonnegative_int)
    seed: int = option(0, "base seed; train and test seeds are disjoint", check=nonnegative_int)
    directions: int = option(17, "probe directions per object over the upper hemisphere, 1+2k", check=_direction_count)
    num_points: int = option(4096, "points per observation", flag="points", check=positive_int)
    particles: int = option(256, "particles per object", check=positive_int)
    shard_size: int = option(500, "samples per shard", check=positive_int)
    adjacency_eps: float = 0.04
    observation: str = option("raycast", "observation backend: raycast or sapien (needs Vulkan)", check=one_of(*BACKENDS))
    grasps: int = option(4, "candidate gripper grasps per visible object (gripper 2: at most this many; none for "
                         "an object wider than the hand)", check=positive_int)
    depth_noise: float = option(0.0, "std (m) of noise along each viewing ray", check=nonnegative_number)
    views: int = option(1, "cameras on a ring around the pile", check=positive_int)
    first: int = option(0, "only the first N clutters of each parent split", check=nonnegative_int, default_text="0 = all")
    split: str = option("", "only this parent split, e.g. an evaluation release of the test clutters",
                        check=_split_or_all, default_text="every split")
    labels: int = LABEL_RULE  # label rule (datagen/step.py LABEL_RULES); derived stages take their clutters'
    certify_rollouts: int = option(400, "fresh-scene probes the search may spend per clutter", flag="max-rollouts",
                                   check=positive_int)
    dynamics_format: int = option(DYNAMICS_FORMAT, "record layout: 2 stores each object's particles once per clutter, "
                                  "1 puts them in every pair record (the 0.x datasets)", choices=tuple(DYNAMICS_FORMATS))
    contact_offset: float = option(GEN_PULL.physics.contact_offset, "PhysX contact offset (m) of the probes' and "
                                   f"episodes' scenes; datasets before this option ran PhysX's {PHYSX_DEFAULTS.contact_offset} "
                                   "(datagen/sim.py PhysicsConfig; bench/labels.py measures a setting)", check=positive_number)
    solver_iterations: int = option(GEN_PULL.physics.solver_iterations, "PhysX solver position iterations per object "
                                    "in the probes' and episodes' scenes", check=positive_int)
    # the step's timing: unset (None), the scenario's (gen_pull; resolved once the scenario is known)
    timestep: float | None = option(None, "PhysX time step (s) of the probes' and episodes' scenes; the "
                                    "pull keeps its speed (20 cm in 0.5 s), and the hold and settle are counted in steps of it; "
                                    f"datasets before this option ran {PHYSX_DEFAULTS.timestep:.6g}", check=optional(positive_number),
                                    default_text=_step_text("timestep"))
    pull_hold: int | None = option(None, "physics steps the pulled object is held still after the pull, before it is "
                                   f"taken away; datasets before this option held {PullConfig().hold}", check=optional(nonnegative_int),
                                   default_text=_step_text("pull_hold"))
    pull_settle: int | None = option(None, "physics steps the scene settles after the object is taken away, before "
                                     f"the measurement; datasets before this option settled {PullConfig().settle}",
                                     check=optional(positive_int), default_text=_step_text("pull_settle"))
    gripper: int = option(GRIPPER, "the hand and grasp execution of the grasps stage (datagen/gripper.py GRASPS): 6, "
                          "gripper 5 with half a thin object's width as its least grip and off-centre candidates (the default); 5, "
                          "gripper 3's stroke on a compact palm, a 2 mm cloud clearance, 15-degree turns and a finger "
                          "on the object's top moved out; 4, "
                          "gripper 3 with a guarded approach (the wrist stops where a finger meets a neighbour); 3, a "
                          "20 cm stroke whose wrist settles before closing (README.md, \"Gripper\"); 2, the 14 cm hand of "
                          "the 1.1.0 grasps datasets; 1, the 9 cm hand of the 0.x ones", choices=tuple(GRASPS))
    cells: str = option("fine", "wall decomposition of the concave shells (bowl, plate, mug, cup, glass) in new "
                        "piles: fine (every release so far: bowl 37 convex cells, plate 33) or coarse (bowl 17, "
                        "plate 11; datagen/objects.py CELLS; README.md, \"Cheaper labels\")", choices=tuple(CELLS))
    episode_settle: int = 0  # certificates: settle steps of the certified episodes before their first step (EpisodeConfig.settle_steps)

    def __post_init__(self) -> None:
        check_options(self)
        if self.labels not in LABEL_RULES:
            raise ValueError(f"labels must be a label rule, one of {', '.join(map(str, LABEL_RULES))}, got {self.labels!r}")
        self.pull().validate()
        if not isinstance(self.episode_settle, int) or self.episode_settle < 0:
            raise ValueError(f"episode-settle must be zero or a positive integer, got {self.episode_settle!r}")

    def resolved(self) -> "GenConfig":
        """This config with the step's unset timing fields filled in from its scenario's step
        (:func:`gen_pull`): its time step, and its hold and settle lasting as long at the time step set."""
        pull = gen_pull(self.scenario)
        timestep = pull.physics.timestep if self.timestep is None else self.timestep
        at = dataclasses.replace(pull.physics, timestep=timestep)  # the scenario's hold and settle last as long at a set step
        unset = {"timestep": timestep, "pull_hold": at.steps(pull.hold, pull.physics.timestep),
                 "pull_settle": at.steps(pull.settle, pull.physics.timestep)}
        unset = {k: v for k, v in unset.items() if getattr(self, k) is None}
        return dataclasses.replace(self, **unset) if unset else self

    def stage_config(self, stage: str) -> dict:
        self = self.resolved()
        # ``first`` and ``split`` are recorded only when set, so full derived datasets keep the same config;
        # label rule 1, dynamics format 1 and the legacy episode settle are not recorded (what manifests
        # without the fields were made with)
        legacy = {"labels": 1, "dynamics_format": 1, "episode_settle": LEGACY_EPISODE_SETTLE, "gripper": 1, "cells": "fine",
                  **LEGACY_STEP}  # nor the retrieval step of the datasets before the step's settings
        return {f: getattr(self, f) for f in STAGE_FIELDS[stage]
                if not (f in ("first", "split") and not getattr(self, f)) and not (f in legacy and getattr(self, f) == legacy[f])}

    @property
    def physics(self) -> PhysicsConfig:
        """The PhysX settings of the probes and episodes of this config's stages."""
        return PhysicsConfig(self.contact_offset, self.solver_iterations, self.resolved().timestep)

    def pull(self, stage: str = "directions") -> PullConfig:
        """The retrieval step of a stage: the label rule's, in this config's physics (the clutters
        and grasps stages keep the default)."""
        if stage in ("clutters", "grasps"):
            return pull_config(self.labels)
        step = self.resolved()
        physics = step.physics
        pull = pull_config(self.labels, physics)  # rule 1 refuses any physics but PhysX's own
        return pull if pull.measured_held else dataclasses.replace(pull, steps=physics.steps(pull.steps), hold=step.pull_hold,
                                                                   settle=step.pull_settle)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_manifests(*manifests: dict) -> "GenConfig":
        """The config that made a dataset, from its parents' manifests and then its own (the last).
        ``first`` and ``split`` are the dataset's own: a dynamics dataset of a ``--first 80``
        directions dataset covers those 80 clutters without recording ``first`` itself."""
        fields = {}
        for m in manifests:
            fields.update({k: v for k, v in m["generator"].items() if m is manifests[-1] or k not in ("first", "split")})
        fields.setdefault("labels", 1)  # manifests from before label rule 2 do not name their rule
        fields.setdefault("dynamics_format", 1)  # nor those from before dynamics format 2 their layout
        fields.setdefault("gripper", 1)  # nor grasps datasets from before gripper 2 their hand
        for k, v in LEGACY_STEP.items():
            fields.setdefault(k, v)  # nor those from before the step's settings theirs (PhysX's own physics, 60 + 60 steps)
        if any(m.get("kind") == "certificates" for m in manifests):
            fields.setdefault("episode_settle", LEGACY_EPISODE_SETTLE)  # nor old certificates their episodes' start
        known = {f.name for f in dataclasses.fields(GenConfig)}
        return GenConfig(**{k: v for k, v in fields.items() if k in known})


def _reads_sweep(stage: str) -> bool:
    """Stages whose work units pair each clutter with its directions records (dynamics, certificates)."""
    return "directions" in PARENTS[stage]


def _by_object(key: str, directions: list[dict], n: int) -> dict[int, dict]:
    """A clutter's directions records by object id; every object 0..n-1 must have one."""
    by_obj = {d["json"]["object"]: d for d in directions}
    if sorted(by_obj) != list(range(n)):
        raise DatasetError(f"clutter {key}: directions records cover objects {sorted(by_obj)}, expected 0..{n - 1}")
    return by_obj


def clutter_seed(seed: int, split: str, index: int) -> int:
    """Seed of candidate clutter ``index`` of a split: disjoint ranges per split (1e6 per base seed)."""
    return seed * 1_000_000 + SPLIT_OFFSET[split] + index


def _candidates(cfg: GenConfig, split: str, count: int) -> list[int]:
    """Candidate seeds in order; rejected ones are skipped deterministically, 4x headroom bounds the search."""
    return [clutter_seed(cfg.seed, split, index) for index in range(count * 4 + 8)]


def _key(seed: int) -> str:
    return f"c{seed:09d}"


# ----------------------------------------------------------------------------- work units (run in workers)
# Each returns {"status": "accepted", "tars": {stream: bytes}, "stats": {...}} or {"status": "rejected", "reason": str}.

def clutters_unit(cfg: GenConfig, seed: int) -> dict:
    """Drop a pile, reject it if unstable, observe it."""
    try:
        spec = generate_clutter(cfg.scenario, seed, cells=cfg.cells)
    except UnstableClutter as e:
        return {"status": "rejected", "reason": str(e)}
    geoms = spec.geometries()
    n = len(geoms)
    th, pull = MovementThresholds(), cfg.pull("clutters")
    # Noise floor: two null rollouts per clutter (an object held still for a pull's length). Holding
    # an object makes it immovable, and in rare piles that alone topples a neighbour; such a pile's
    # labels would not be about retrieval, so it is rejected.
    held = sorted({0, n // 2})
    null = [null_probe(geoms, spec.poses, i, pull) for i in held]
    for i, r in zip(held, null):
        if r.translation.max() > th.translation / 2 or r.rotation.max() > th.rotation / 2:
            j = int(np.argmax(r.translation))
            return {"status": "rejected",
                    "reason": f"seed {seed}: holding object {i} still moved object {j} by {r.translation[j] * 1000:.1f} mm / "
                              f"{np.rad2deg(r.rotation[j]):.1f} deg (null rollout above half the movement threshold)"}
    obs = observe(cfg.observation, geoms, spec.poses, camera=Camera(), num_points=cfg.num_points, seed=seed,
                  depth_noise=cfg.depth_noise, views=cfg.views)
    adj = adjacency(obs, n, cfg.adjacency_eps)
    rest = Sim.from_poses(geoms, spec.poses)
    rest.step(1)
    contact = rest.contacts()
    visible = obs.visible().tolist()
    meta = {"clutter": spec.to_json(), "n": n, "seed": seed, "visible": [int(v) for v in visible],
            "null_translation_max": float(max(r.translation.max() for r in null)),
            "null_rotation_max": float(max(r.rotation.max() for r in null))}
    if cfg.labels >= 2:
        meta["visible_points"] = visible_points(obs.labels, n)
    rec = {"json": meta, "points.npy": obs.points, "labels.npy": obs.labels, "adjacency.npy": adj.astype(np.uint8),
           "contact.npy": contact.astype(np.uint8)}
    return {"status": "accepted", "tars": {"clutters": encode_tar([(_key(seed), rec)])},
            "stats": {"clutters": 1, "objects": n, "visible": len(visible), "rollouts": len(null),
                      "null_translation_max": meta["null_translation_max"], "null_rotation_max": meta["null_rotation_max"]}}


def directions_unit(cfg: GenConfig, clutter: dict) -> dict:
    """Pull every object along every direction in fresh scenes: direction scores and support graph."""
    meta = clutter["json"]
    spec = ClutterSpec.from_json(meta["clutter"])
    seed, n, key = meta["seed"], meta["n"], clutter["__key__"]
    geoms = spec.geometries()
    dirs = hemisphere_directions(cfg.directions)
    sw = sweep(geoms, spec.poses, dirs, MovementThresholds(), cfg.pull("directions"), rule=cfg.labels)
    support = sw.support_graph()
    visible = np.zeros(n, bool)
    visible[meta["visible"]] = True
    target = choose_target(support, visible, seed)
    closure = transitive_closure(support)
    moved, scores = sw.moved, sw.scores
    recs = [(f"{key}_o{i:02d}", {"json": {"object": i, "best": int(sw.best_direction[i]), "seed": seed},
                                 "directions.npy": dirs.astype(np.float32),
                                 "translation.npy": sw.translation[i].astype(np.float32),
                                 "rotation.npy": sw.rotation[i].astype(np.float32),
                                 "moved.npy": moved[i].astype(np.uint8),
                                 "scores.npy": scores[i].astype(np.float32)}) for i in range(n)]
    sizes = np.where(visible, closure.sum(1), -1)
    graph = {"json": {"seed": seed, "target": target, "support_set": np.flatnonzero(closure[target]).tolist(),
                      "support_depth": longest_chain(support, target), "visible": meta["visible"],
                      "best": sw.best_direction.tolist()},
             "support.npy": support.astype(np.uint8)}
    stats = {}
    if cfg.labels >= 2:
        points = meta["visible_points"]
        for k, (_, rec) in enumerate(recs):
            rec["json"]["visible_points"] = points[k]
        # objects that must go before the target but show no point in the view
        hidden = [int(k) for k in graph["json"]["support_set"] if points[k] == 0]
        graph["json"].update(visible_points=points, hidden_support=hidden)
        stats = {"targets_with_hidden_support": int(bool(hidden)), "mutual_support_clutters": int(bool((support & support.T).any()))}
    return {"status": "accepted", "tars": {"directions": encode_tar(recs), "graphs": encode_tar([(key, graph)])},
            "stats": {"clutters": 1, "objects": n, "rollouts": n * len(dirs), "support_edges": int(support.sum()),
                      "offers_target_2": int((sizes >= 2).any()), "target_support_set": len(graph["json"]["support_set"]),
                      "support_depth": graph["json"]["support_depth"], **stats}}


def dynamics_unit(cfg: GenConfig, clutter: dict, directions: list[dict]) -> dict:
    """Pairwise dynamics samples from the observation and the directions sweep (no physics)."""
    meta = clutter["json"]
    key, seed = clutter["__key__"], meta["seed"]
    obs = Observation(clutter["points.npy"], clutter["labels.npy"])
    adj = clutter["adjacency.npy"].astype(bool)
    hops = graph_hops(adj)
    by_obj = _by_object(key, directions, meta["n"])
    dirs = by_obj[0]["directions.npy"]
    particles = {int(k): farthest_point_sample(obs.object_points(k), cfg.particles).astype(np.float32) for k in meta["visible"]}
    up = 0  # hemisphere_directions puts straight up first
    points = meta.get("visible_points") if cfg.labels >= 2 else None
    shared = cfg.dynamics_format >= 2
    recs = []
    for i in particles:
        d = by_obj[i]
        best = int(d["json"]["best"])
        for j in particles:
            if i == j:
                continue
            # Adjacent pairs under every probed direction (the local dynamics predictor's data);
            # all other visible pairs under i's best direction and up (for all-pairs models).
            for k in (range(len(dirs)) if adj[i, j] else sorted({best, up})):
                direction = dirs[k].astype(np.float32)
                rec = {"json": {"i": i, "j": j, "direction_index": k, "seed": seed, "adjacent": bool(adj[i, j]),
                                "hops": int(hops[i, j]), "best_direction": k == best, "moved": bool(d["moved.npy"][k, j]),
                                "translation": float(d["translation.npy"][k, j]), "rotation": float(d["rotation.npy"][k, j]),
                                **({"visible_points_i": points[i], "visible_points_j": points[j]} if points else {}),
                                **({"direction": direction.tolist()} if shared else {})}}
                if not shared:
                    rec.update({"pts_i.npy": particles[i], "pts_j.npy": particles[j], "direction.npy": direction})
                recs.append((f"{key}_o{i:02d}_o{j:02d}_d{k:02d}", rec))
    adjacent = sum(r[1]["json"]["adjacent"] for r in recs)
    tars = {"dynamics": encode_tar(recs)}
    if shared:
        tars["particles"] = encode_tar([(particles_key(key, i), {"particles.npy": p, "json": {"object": i, "seed": seed}})
                                        for i, p in particles.items()])
    return {"status": "accepted", "tars": tars,
            "stats": {"clutters": 1, "pairs": len(recs), "adjacent_pairs": adjacent,
                      "positives": sum(r[1]["json"]["moved"] for r in recs),
                      "adjacent_positives": sum(r[1]["json"]["moved"] for r in recs if r[1]["json"]["adjacent"])}}


def grasps_unit(cfg: GenConfig, clutter: dict) -> dict:
    """Candidate grasps of every visible object, executed with the floating gripper (gripper 1: the
    0.x random candidates; gripper 2: :func:`~clutterbench.datagen.grasp_candidates.pile_grasps`)."""
    from .grasp_candidates import pile_grasps, pre_opening, sample_grasps
    from .gripper import grasp_rollout

    meta = clutter["json"]
    key, seed, n = clutter["__key__"], meta["seed"], meta["n"]
    spec = ClutterSpec.from_json(meta["clutter"])
    geoms = spec.geometries()
    obs = Observation(clutter["points.npy"], clutter["labels.npy"])
    th = MovementThresholds()
    rng = np.random.default_rng([seed, 7])
    grasp = GRASPS[cfg.gripper]
    recs = []
    for i in meta["visible"]:
        pts = obs.object_points(i).astype(np.float64)
        if cfg.gripper == 1:
            cands = [(point, rot, pre_opening(pts, rot, max_opening=grasp.hand.max_opening), {})
                     for point, rot in sample_grasps(pts, cfg.grasps, rng)]
        else:
            cands = [(c.point, c.rotation, c.opening, {"kind": c.kind, "cloud_hits": hits})
                     for c, hits in pile_grasps(obs.points, obs.labels, i, cfg.grasps, grasp)]
        for gi, (point, rot, opening, extra) in enumerate(cands):
            r = grasp_rollout(geoms, spec.poses, i, point, rot, cfg=grasp, th=th, opening=opening)
            others = np.ones(n, bool)
            others[i] = False
            disturbance = float(np.clip(r.translation[others] - th.floor, 0, None).sum())
            recs.append((f"{key}_o{i:02d}_g{gi:02d}", {
                "json": {"object": i, "index": gi, "seed": seed, "success": r.success, "reason": r.reason, "lifted": r.lifted,
                         "opening": opening,
                         "moved": np.flatnonzero(r.moved).tolist(), "disturbance": disturbance,
                         "safe": bool(r.success and not r.moved.any()),
                         **({"visible_points": len(pts)} if cfg.labels >= 2 else {}), **extra},
                "point.npy": np.asarray(point).astype(np.float32), "rotation.npy": np.asarray(rot).astype(np.float32)}))
    return {"status": "accepted", "tars": {"grasps": encode_tar(recs)},
            "stats": {"clutters": 1, "grasps": len(recs), "grasp_successes": sum(r[1]["json"]["success"] for r in recs),
                      "safe_grasps": sum(r[1]["json"]["safe"] for r in recs)}}


def certificates_unit(cfg: GenConfig, clutter: dict, directions: list[dict], graph: dict) -> dict:
    """A safe retrieval plan for the clutter's target, searched on privileged state and replayed live
    (:mod:`clutterbench.datagen.certify`); one record per clutter, key ``c<seed>``."""
    from .certify import CertifyConfig, certify
    from .episode import EpisodeConfig

    meta = clutter["json"]
    key, seed, n = clutter["__key__"], meta["seed"], meta["n"]
    spec = ClutterSpec.from_json(meta["clutter"])
    by_obj = _by_object(key, directions, n)
    tr = np.stack([by_obj[i]["translation.npy"] for i in range(n)]).astype(np.float64)
    ro = np.stack([by_obj[i]["rotation.npy"] for i in range(n)]).astype(np.float64)
    target = int(graph["json"]["target"])
    episode = EpisodeConfig(pull=cfg.pull("certificates"), settle_steps=cfg.episode_settle)
    cert = certify(spec, target, graph["support.npy"].astype(bool), tr, ro, by_obj[0]["directions.npy"].astype(np.float64),
                   episode, CertifyConfig(max_rollouts=cfg.certify_rollouts), seed=seed)
    seconds = cert.pop("seconds")  # wall time is not part of the bytes
    rec = {"seed": seed, "target": target, "support_set": graph["json"]["support_set"], **cert}
    stats = {"clutters": 1, "certified": int(cert["certified"]), "standard": int(cert["track"] == "standard"),
             "hard": int(cert["track"] == "hard"), "rollouts": cert["rollouts"],
             "disagreements": len(cert["disagreements"]), "mutual_support_clutters": int(bool(cert["mutual_support"]))}
    if cert["certified"]:
        stats["plan_length"] = cert["plan_length"]
    return {"status": "accepted", "tars": {"certificates": encode_tar([(key, {"json": rec})])}, "stats": stats,
            "cost": {"seconds": seconds}}


UNITS: dict[str, Callable[..., dict]] = {"clutters": clutters_unit, "directions": directions_unit,
                                         "dynamics": dynamics_unit, "grasps": grasps_unit, "certificates": certificates_unit}


def _run_unit(stage: str, cfg: GenConfig, args: tuple) -> dict:
    return UNITS[stage](cfg, *args)


# ----------------------------------------------------------------------------- the resumable stage driver

class _Units:
    """The finished work units of an interrupted or running stage, on disk."""

    def __init__(self, work: Path, split: str):
        self.dir = work / "units" / split
        self.dir.mkdir(parents=True, exist_ok=True)

    def marker(self, key: str) -> dict | None:
        p = self.dir / f"{key}.json"
        return json.loads(p.read_text()) if p.is_file() else None

    def save(self, key: str, res: dict) -> dict:
        for stream, data in res.get("tars", {}).items():
            write_bytes_atomic(self.dir / f"{key}.{stream}.tar", data)
        marker = {k: v for k, v in res.items() if k != "tars"}
        marker["streams"] = sorted(res.get("tars", {}))
        write_json_atomic(self.dir / f"{key}.json", marker)  # last: the unit is done
        return marker

    def tar(self, key: str, stream: str) -> Path:
        return self.dir / f"{key}.{stream}.tar"


def _drive(stage: str, cfg: GenConfig, jobs: Iterator[tuple[str, tuple]], needed: int | None, units: _Units, ex,
           window: int, bar) -> tuple[list[tuple[str, dict]], list[str]]:
    """Run jobs in order through ``ex`` with at most ``window`` in flight; stop at ``needed`` accepted.

    Returns ``(accepted [(key, marker)], rejection reasons)``, both in job order, whatever the
    completion order or which units were already on disk.
    """
    accepted, rejected = [], []
    pending: collections.deque = collections.deque()
    exhausted = False
    while True:
        while not exhausted and len(pending) < window and (needed is None or len(accepted) + len(pending) < needed):
            job = next(jobs, None)
            if job is None:
                exhausted = True
                break
            key, args = job
            marker = units.marker(key)
            pending.append((key, marker if marker is not None else ex.submit(_run_unit, stage, cfg, args), marker is not None))
        if not pending:
            break
        key, handle, done = pending.popleft()
        marker = handle if done else units.save(key, ex.result(handle))
        if marker["status"] == "accepted":
            accepted.append((key, marker))
            bar.update(1)
        else:
            rejected.append(marker["reason"])
        if needed is not None and len(accepted) == needed:
            break
    return accepted, rejected


def _sum_stats(markers: list[dict]) -> dict:
    out: dict = {}
    for m in markers:
        for k, v in m["stats"].items():
            if k.endswith("_max"):
                out[k] = max(out.get(k, 0.0), v)
            elif k in ("support_depth", "target_support_set", "plan_length"):
                out.setdefault(k + "_hist", {})
                out[k + "_hist"][str(v)] = out[k + "_hist"].get(str(v), 0) + 1
            else:
                out[k] = out.get(k, 0) + v
    for k in list(out):
        if k.endswith("_hist"):
            out[k] = dict(sorted(out[k].items(), key=lambda kv: int(kv[0])))
    return out


def _group_by_clutter(samples) -> Iterator[tuple[str, list[dict]]]:
    key, group = None, []
    for s in samples:
        k = s["__key__"].split("_", 1)[0]
        if k != key and key is not None:
            yield key, group
            group = []
        key = k
        group.append(s)
    if key is not None:
        yield key, group


def _parent_jobs(stage: str, parents: dict[str, Dataset], split: str, first: int = 0) -> Iterator[tuple[str, tuple]]:
    """Work units of a derived stage: the parent's clutters in order (the first ``first`` if set).
    Dynamics pairs each clutter with its directions records; a directions dataset made with
    ``--first`` covers a prefix of its clutters, and so does the dynamics dataset."""
    import itertools

    clutters = read_samples(parents["clutters"].shards("clutters", split))
    if first:
        clutters = itertools.islice(clutters, first)
    if _reads_sweep(stage):
        groups = _group_by_clutter(read_samples(parents["directions"].shards("directions", split)))
        graphs = read_samples(parents["directions"].shards("graphs", split)) if stage == "certificates" else None
        for c in clutters:
            gkey, group = next(groups, (None, None))
            if gkey is None:
                return
            if gkey != c["__key__"]:
                raise DatasetError(f"directions records of {parents['directions'].ref} are out of step with its clutters "
                                   f"(clutter {c['__key__']}, directions {gkey}); regenerate the directions dataset")
            if graphs is None:
                yield c["__key__"], (c, group)
            else:
                g = next(graphs)
                if g["__key__"] != c["__key__"]:
                    raise DatasetError(f"graphs records of {parents['directions'].ref} are out of step with its clutters "
                                       f"(clutter {c['__key__']}, graph {g['__key__']}); regenerate the directions dataset")
                yield c["__key__"], (c, group, g)
    else:
        for c in clutters:
            yield c["__key__"], (c,)


def _is_shard_name(name: str) -> bool:
    return name.endswith(".tar") and name.split("-")[0] in ALL_STREAMS


def _sapien_version() -> str:
    from importlib.metadata import version

    return version("sapien")


def cpu_model() -> str:
    """The CPU's vendor and model name (``/proc/cpuinfo``; elsewhere what :mod:`platform` says). PhysX's
    settles are bit-stable per CPU family, not across families (DESIGN.md §2), so an interrupted run
    resumes only on the CPU that began it."""
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines()[:30] if cpuinfo.is_file() else []
    info = {k.strip(): v.strip() for k, _, v in (line.partition(":") for line in lines)}
    if info.get("model name"):
        return f"{info.get('vendor_id', '')} {info['model name']}".strip()
    return f"{platform.machine()} {platform.processor()}".strip()


def code_fingerprint() -> str:
    """sha256 over the source of the packages that decide a dataset's bytes (the generators, their
    shared configs, the shard writer): an interrupted run resumes only under the code that began it,
    so that no dataset mixes units of two versions of the generator."""
    root = Path(__file__).resolve().parent
    from .. import common, datasets
    h = hashlib.sha256()
    for pkg in (root, Path(common.__file__).resolve().parent, Path(datasets.__file__).resolve().parent):
        for f in sorted(pkg.glob("*.py")):
            h.update(f"{pkg.name}/{f.name}\0".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def generate_stage(stage: str, cfg: GenConfig, version: str, store: str | os.PathLike | None = None,
                   parents: dict[str, Dataset] | None = None, out: str | os.PathLike | None = None, workers: int = 1,
                   executor: str = "local", progress: bool = True) -> Dataset:
    """Generate (or confirm, or resume) dataset ``<scenario>-<stage>@<version>``.

    ``parents`` maps parent kinds to opened datasets (:data:`PARENTS`). The dataset goes to
    ``out`` (default ``<store>/<name>/<version>``). A finished dataset with the same config and
    lineage is kept as it is; one with a different config or lineage is refused (bump the version).
    """
    if stage not in STAGES:
        raise ValueError(f"unknown datagen stage {stage!r}; expected one of {', '.join(STAGES)}")
    check_version(version)
    parents = parents or {}
    missing = [k for k in PARENTS[stage] if k not in parents]
    if missing:
        raise ValueError(f"stage {stage} needs parent dataset(s) {', '.join(missing)}")
    for k in PARENTS[stage]:
        if parents[k].kind != k:
            raise ValueError(f"dataset {parents[k].ref} is a {parents[k].kind} dataset, expected a {k} dataset")
    if stage != "clutters":
        scen = {p.manifest["scenario"] for p in parents.values()}
        if len(scen) != 1:
            raise ValueError(f"parent datasets come from different scenarios {sorted(scen)}")
        # a derived dataset's labels follow its clutters' rule (the records of one lineage agree)
        labels = parents["clutters"].manifest["generator"].get("labels", 1)
        # and their retrieval step the sweep's they come from (label rule 1 ran the legacy step only)
        reads = _reads_sweep(stage)
        made = parents["directions"].manifest["generator"] if reads else {}
        step = {k: made.get(k, v) for k, v in LEGACY_STEP.items()} if reads or labels == 1 else {}
        cfg = dataclasses.replace(cfg, scenario=scen.pop(), labels=labels, **step)
        if stage == "certificates" and cfg.labels < 2:
            raise ValueError(f"certificates need label rule 2 parents (1.0.0 releases and later); {parents['clutters'].ref} "
                             f"was made with label rule {cfg.labels}: {LABEL_RULES[cfg.labels]}")
        if _reads_sweep(stage):
            lin = {(p["name"], p["version"], p["manifest_sha256"]) for p in parents["directions"].manifest["lineage"]}
            c = parents["clutters"]
            if (c.name, c.version, c.manifest_sha256) not in lin:
                raise ValueError(f"{parents['directions'].ref} was not made from {c.ref}")
    cfg = cfg.resolved()  # the step's unset timing: the scenario's, now that the scenario is known
    name = dataset_name(cfg.scenario, stage)
    out = Path(out) if out is not None else store_dir(store, name, version)
    generator = cfg.stage_config(stage)
    lineage = [lineage_entry(parents[k]) for k in PARENTS[stage]]
    work = out.with_name(out.name + ".partial")
    if (out / MANIFEST).is_file():
        m = load_manifest(out)
        if m.get("generator") != generator or m.get("lineage", []) != lineage:
            raise ValueError(f"{name}@{version} already exists in {out} with a different config or lineage "
                             f"({json.dumps(m.get('generator'), sort_keys=True)}); bump --version or choose another store")
        shutil.rmtree(work, ignore_errors=True)  # a run killed after its manifest was written
        return open_dataset(out, check_lineage=False)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"output {out} exists and is not a directory")
        # a run killed while moving shards or writing the manifest leaves temporary files: ours to remove
        for p in out.iterdir():
            if p.name.endswith((".partial", ".tmp")) and (_is_shard_name(p.name.rsplit(".", 1)[0]) or p.name.startswith(MANIFEST)):
                p.unlink()
        foreign = [p.name for p in out.iterdir() if not _is_shard_name(p.name)]
        if foreign:
            raise ValueError(f"output directory {out} is not empty and holds no clutterbench manifest "
                             f"({len(foreign)} other entries); choose an empty or new location")
    identity = {"stage": stage, "generator": generator, "lineage": lineage, "format_version": FORMAT_VERSION,
                "code": code_fingerprint(), "cpu": cpu_model()}
    work.mkdir(parents=True, exist_ok=True)
    ident_path = work / "identity.json"
    if ident_path.is_file():
        old = json.loads(ident_path.read_text())
        same_config = {**old, "code": None, "cpu": None} == {**identity, "code": None, "cpu": None}
        if same_config and old.get("code") != identity["code"]:
            began = (f"source fingerprint {old['code'][:12]}" if old.get("code")
                     else "from before work folders recorded a source fingerprint")
            raise ValueError(f"{work} holds an interrupted run begun under other generator code ({began}; "
                             f"this code's {identity['code'][:12]}): its finished units would "
                             "not match what this code makes; resume it with the code that began it, or delete that folder")
        if same_config and old.get("cpu") != identity["cpu"]:
            raise ValueError(f"{work} holds an interrupted run begun on another CPU ({old.get('cpu')!r}; this one is "
                             f"{identity['cpu']!r}): piles and grasps settle bit for bit per CPU family only, so a dataset "
                             "of both machines' units would rebuild on neither; resume it on such a CPU, or delete that folder")
        if old != identity:
            raise ValueError(f"{work} holds an interrupted run with a different config ({json.dumps(old['generator'], sort_keys=True)}); "
                             "rerun with that config to resume it, or delete that folder")
    else:
        write_json_atomic(ident_path, identity)

    from tqdm import tqdm

    ex = make_executor(executor, workers)
    window = 2 * workers if executor == "ray" or workers > 1 else 1
    splits, accepted_keys, cost = {}, {}, {}
    try:
        for split, count in (("train", cfg.train_clutters), ("test", cfg.test_clutters)):
            if stage == "clutters":
                if count == 0:
                    continue
                cands = _candidates(cfg, split, count)
                jobs = ((_key(s), (s,)) for s in cands)
                needed, total = count, count
            else:
                if split not in parents["clutters"].manifest["splits"] or (cfg.split and split != cfg.split):
                    continue
                if _reads_sweep(stage) and split not in parents["directions"].manifest["splits"]:
                    continue  # the directions dataset covers one split only
                jobs = _parent_jobs(stage, parents, split, cfg.first)
                src = parents["directions"] if _reads_sweep(stage) else parents["clutters"]
                total = src.manifest["splits"][split]["clutters"]
                needed, total = None, min(total, cfg.first) if cfg.first else total
            units = _Units(work, split)
            bar = tqdm(total=total, desc=f"{name}@{version} {split}", unit="clutter", disable=not progress, file=sys.stderr)
            acc, rej = _drive(stage, cfg, jobs, needed, units, ex, window, bar)
            bar.close()
            if needed is not None and len(acc) < needed:
                raise RuntimeError(f"only {len(acc)} of {needed} {split} clutters were stable in {len(cands)} candidates; "
                                   f"first rejections: {rej[:3]}")
            info = _sum_stats([mk for _, mk in acc])
            seconds = [mk["cost"]["seconds"] for _, mk in acc if "cost" in mk]
            if seconds:
                cost[split] = {"seconds": float(sum(seconds)), "seconds_per_clutter": float(np.mean(seconds))}
            if stage == "clutters":
                last = int(acc[-1][0][1:]) if acc else cands[0]
                info["seed_range"] = [cands[0], last + 1]
                info["rejected"] = rej
            splits[split] = info
            accepted_keys[split] = (units, [k for k, _ in acc])
    finally:
        ex.shutdown()

    # Assemble shards from the units (in seed order), move them into place, manifest last.
    shard_dir = work / "shards"
    shutil.rmtree(shard_dir, ignore_errors=True)
    shard_dir.mkdir()
    shards = []
    for split, (units, keys) in accepted_keys.items():
        for stream in stage_streams(stage, cfg):
            w = ShardSetWriter(shard_dir, stream, split, cfg.shard_size)
            for key in keys:
                for k, fields in iter_raw(units.tar(key, stream)):
                    w.write_raw(k, fields)
            shards += w.close()
    out.mkdir(parents=True, exist_ok=True)
    for s in shards:
        os.replace(shard_dir / s.file, out / s.file)
    manifest = {"format_version": dataset_format(stage, cfg), "name": name, "version": version, "kind": stage, "scenario": cfg.scenario,
                "generator": generator, "lineage": lineage, "code_version": __version__, "sapien_version": _sapien_version(),
                "thresholds": dataclasses.asdict(MovementThresholds()), "pull": cfg.pull(stage).to_json(),
                "splits": splits, "shards": [s.to_json() for s in shards]}
    if stage == "clutters":
        manifest["camera"] = dataclasses.asdict(Camera())
    if cost:
        manifest["cost"] = cost  # wall time of this build: not compared when a dataset is rebuilt
    write_json_atomic(out / MANIFEST, manifest)
    shutil.rmtree(work, ignore_errors=True)
    return open_dataset(out, check_lineage=False)


def dataset_format(stage: str, cfg: GenConfig) -> str:
    """The manifest's format version: 2.0.0 for format 2 dynamics datasets, else the 1.x of every kind."""
    return DYNAMICS_FORMAT_VERSION if stage == "dynamics" and cfg.dynamics_format >= 2 else FORMAT_VERSION


def generate_all(cfg: GenConfig, version: str, store: str | os.PathLike | None = None, workers: int = 1,
                 executor: str = "local", progress: bool = True, stages: tuple[str, ...] = TRAINING_STAGES) -> dict[str, Dataset]:
    """Every stage of ``stages`` in order, all at ``version`` (default: clutters, directions, dynamics, grasps)."""
    out: dict[str, Dataset] = {}
    for stage in STAGES:
        if stage not in stages:
            continue
        parents = {}
        for k in PARENTS[stage]:
            if k not in out:
                out[k] = open_dataset(f"{dataset_name(cfg.scenario, k)}@{version}", store=store)
            parents[k] = out[k]
        out[stage] = generate_stage(stage, cfg, version, store, parents, workers=workers, executor=executor, progress=progress)
    return out


def regenerate(ref: str, manifest: dict, store: str | os.PathLike | None = None, out: str | os.PathLike | None = None,
               workers: int = 1, executor: str = "local", progress: bool = True) -> Dataset:
    """Rebuild a dataset from a (committed) manifest; its parents must be in the store already."""
    parents = {}
    manifests = []
    for p in manifest.get("lineage", []):
        ds = open_dataset(f"{p['name']}@{p['version']}", store=store)
        if ds.manifest_sha256 != p["manifest_sha256"]:
            raise DatasetError(f"{ref} was made from {ds.ref} with manifest sha256 {p['manifest_sha256'][:16]}…, but the store "
                               f"holds {ds.manifest_sha256[:16]}…; regenerate {ds.ref} first")
        parents[ds.kind] = ds
        manifests.append(ds.manifest)
    cfg = GenConfig.from_manifests(*manifests, manifest)
    return generate_stage(manifest["kind"], cfg, manifest["version"], store, parents, out=out, workers=workers,
                          executor=executor, progress=progress)


def regenerate_checked(ref: str, manifest: dict, store: str | os.PathLike | None = None, workers: int = 1,
                       executor: str = "local", progress: bool = True) -> tuple[Dataset, list[str]]:
    """Rebuild ``ref`` from ``manifest`` and compare it byte for byte (:func:`compare_manifests`).

    Only a rebuild that matches takes the release's place ``<store>/<name>/<version>``: it is made
    in ``<version>.rebuild`` beside it (a killed run resumes there) and moved in when it matches. A
    rebuild that differs (another machine's float bits, or other code) is moved to
    ``<version>.mismatch`` instead, so the store never holds, under the release's name, bytes that
    are not the release. A dataset the store already holds is compared as it is and left in place.

    Returns the dataset (where it now lies) and the differences (empty = byte for byte).
    """
    final = store_dir(store, *parse_ref(ref))
    if (final / MANIFEST).is_file():
        ds = open_dataset(final, check_lineage=False)
        return ds, compare_manifests(ds.manifest, manifest)
    if final.exists() and (not final.is_dir() or any(final.iterdir())):
        raise DatasetError(f"{final} holds files but no manifest (not a finished dataset); remove it to regenerate {ref}")
    staging = final.with_name(final.name + ".rebuild")
    ds = regenerate(ref, manifest, store, out=staging, workers=workers, executor=executor, progress=progress)
    problems = compare_manifests(ds.manifest, manifest)
    dest = final if not problems else mismatch_dir(final)
    if dest.exists() and dest != final:
        shutil.rmtree(dest)  # an earlier mismatching rebuild: this one replaces it
    if final.exists():
        final.rmdir()  # an empty folder (checked above)
    staging.rename(dest)
    return open_dataset(dest, check_lineage=False), problems


def compare_manifests(built: dict, expected: dict) -> list[str]:
    """Differences between a rebuilt manifest and the expected one, one sentence each (empty = identical).

    The clutterbench version that built it is not compared: newer code that makes the same bytes
    reproduces the dataset."""
    problems = []
    want = {s["file"]: s for s in expected["shards"]}
    got = {s["file"]: s for s in built["shards"]}
    for f in sorted(set(want) | set(got)):
        if f not in got:
            problems.append(f"shard {f} is in the expected manifest but was not rebuilt")
        elif f not in want:
            problems.append(f"shard {f} was rebuilt but is not in the expected manifest")
        elif got[f]["sha256"] != want[f]["sha256"]:
            problems.append(f"shard {f} rebuilt with sha256 {got[f]['sha256'][:16]}…, expected {want[f]['sha256'][:16]}…")
    for k in sorted(set(built) | set(expected)):
        if k not in ("shards", "code_version", "cost") and built.get(k) != expected.get(k):
            problems.append(f"manifest field {k!r} differs: rebuilt {json.dumps(built.get(k), sort_keys=True)[:120]}, "
                            f"expected {json.dumps(expected.get(k), sort_keys=True)[:120]}")
    return problems


def config_hash(manifest: dict) -> str:
    return hashlib.sha256(json.dumps(manifest["generator"], sort_keys=True).encode()).hexdigest()[:16]
