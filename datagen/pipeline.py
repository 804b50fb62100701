"""The generator: clutters -> observations -> probes -> webdataset shards + manifest.

Record kinds (one shard stream each, ``<kind>-<split>-%06d.tar``):

- ``clutters``   one per scene. ``json``: clutter spec (objects, settled poses, seed), target,
  visible objects; ``points.npy`` (N,3) f32 m; ``labels.npy`` (N,) i32; ``support.npy`` (n,n) u8
  ground-truth support graph; ``adjacency.npy`` (n,n) u8 observed adjacency.
- ``directions`` one per object per scene. ``directions.npy`` (q,3) f32; ``translation.npy`` and
  ``rotation.npy`` (q,n) f32 (m, rad) of every other object; ``scores.npy`` (q,) f32.
- ``dynamics``   one per (i, j, d): every direction for j adjacent to i in the observation, i's
  best direction and "up" for every other visible pair. ``pts_i.npy``, ``pts_j.npy`` (r,3) f32
  farthest-point-sampled particles of the observed clouds; ``direction.npy`` (3,) f32; ``json``:
  moved label, translation (m), rotation (rad), ``adjacent``, ``hops`` (observed-adjacency graph
  distance, -1 if unreachable), ``best_direction``.

- ``grasps``     one per candidate grasp of a visible object (``GenConfig.grasps`` per object) with
  the floating gripper: ``point.npy`` (3,) f32 surface point, ``rotation.npy`` (3,3) f32 gripper
  rotation (z = approach, y = opening); ``json``: success (the object followed a 20 cm lift),
  ``moved`` (other objects that moved), ``disturbance`` (m, summed translation of the others above
  the noise floor), ``safe`` (success and nothing else moved), reason.

Clutter ``json`` also holds the target's transitive ``support_set``, its ``support_depth`` (objects
on the longest support chain below it), and the largest null-rollout changes (the noise floor);
``contact.npy`` (n,n) u8 marks objects touching at rest (contact is not support).

Train and test clutters come from disjoint seed ranges (see :func:`clutter_seed`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .. import __version__
from ..datasets.manifest import MANIFEST, load_manifest, make_manifest, write_json_atomic
from ..datasets.shards import ShardSetWriter
from .clutter import UnstableClutter, generate_clutter, get_scenario
from .gripper import grasp_rollout, sample_grasps
from .observe import BACKENDS, Camera, adjacency, farthest_point_sample, observe
from .probe import choose_target, graph_hops, hemisphere_directions, longest_chain, null_probe, sweep, transitive_closure
from .sim import PullConfig, Sim, Thresholds

SPLIT_OFFSET = {"train": 0, "test": 500_000}
KINDS = ("clutters", "directions", "dynamics", "grasps")


@dataclasses.dataclass(frozen=True)
class GenConfig:
    scenario: str = "demo"
    train_clutters: int = 8
    test_clutters: int = 4
    seed: int = 0
    directions: int = 9
    num_points: int = 4096
    particles: int = 256
    shard_size: int = 500
    adjacency_eps: float = 0.04
    observation: str = "raycast"
    grasps: int = 4  # candidate grasps per visible object (0: no grasp records)
    depth_noise: float = 0.0  # m, std along the viewing ray
    views: int = 1  # cameras on a ring around the pile

    def validate(self) -> None:
        get_scenario(self.scenario)
        for name in ("train_clutters", "directions", "num_points", "particles", "shard_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name.replace('_', '-')} must be a positive integer, got {v!r}")
        if not isinstance(self.views, int) or self.views < 1:
            raise ValueError(f"views must be a positive integer, got {self.views!r}")
        if not self.depth_noise >= 0:
            raise ValueError(f"depth-noise must be zero or positive (m), got {self.depth_noise!r}")
        if not isinstance(self.grasps, int) or self.grasps < 0:
            raise ValueError(f"grasps must be zero or a positive integer, got {self.grasps!r}")
        if self.test_clutters < 0:
            raise ValueError(f"test-clutters must be zero or positive, got {self.test_clutters!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be zero or positive, got {self.seed!r}")
        hemisphere_directions(self.directions)
        if self.observation not in BACKENDS:
            raise ValueError(f"unknown observation backend {self.observation!r}; expected one of {sorted(BACKENDS)}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode()).hexdigest()[:16]


def clutter_seed(seed: int, split: str, index: int) -> int:
    """Seed of candidate clutter ``index`` of a split: disjoint ranges per split (1e6 per base seed)."""
    return seed * 1_000_000 + SPLIT_OFFSET[split] + index


def label_clutter(cfg: GenConfig, seed: int) -> dict | None:
    """All records of one clutter, or ``None`` (with the reason) if the pile was unstable."""
    try:
        spec = generate_clutter(cfg.scenario, seed)
    except UnstableClutter as e:
        return {"rejected": str(e)}
    geoms = spec.geometries()
    n = len(geoms)
    th, pull = Thresholds(), PullConfig()
    # Noise floor: two null rollouts per clutter (an object held still for a pull's length). Holding
    # an object makes it immovable, and in rare piles that alone topples a neighbour; such a pile's
    # labels would not be about retrieval, so it is rejected.
    null = [null_probe(geoms, spec.poses, i, pull) for i in sorted({0, n // 2})]
    for i, r in zip(sorted({0, n // 2}), null):
        if r.translation.max() > th.translation / 2 or r.rotation.max() > th.rotation / 2:
            j = int(np.argmax(r.translation))
            return {"rejected": f"seed {seed}: holding object {i} still moved object {j} by {r.translation[j] * 1000:.1f} mm / "
                                f"{np.rad2deg(r.rotation[j]):.1f} deg (null rollout above half the movement threshold)"}
    obs = observe(cfg.observation, geoms, spec.poses, camera=Camera(), num_points=cfg.num_points, seed=seed, depth_noise=cfg.depth_noise,
                  views=cfg.views)
    dirs = hemisphere_directions(cfg.directions)
    sw = sweep(geoms, spec.poses, dirs, th, pull)
    support = sw.support_graph()
    visible = np.zeros(n, bool)
    visible[obs.visible()] = True
    target = choose_target(support, visible, seed)
    adj = adjacency(obs, n, cfg.adjacency_eps)
    particles = {int(k): farthest_point_sample(obs.object_points(k), cfg.particles).astype(np.float32) for k in np.flatnonzero(visible)}
    rest = Sim.from_poses(geoms, spec.poses)
    rest.step(1)
    contact = rest.contacts()
    closure = transitive_closure(support)

    meta = {"clutter": spec.to_json(), "target": target, "visible": np.flatnonzero(visible).tolist(), "n": n,
            "support_set": np.flatnonzero(closure[target]).tolist(), "support_depth": longest_chain(support, target),
            "null_translation_max": float(max(r.translation.max() for r in null)),
            "null_rotation_max": float(max(r.rotation.max() for r in null))}
    clutter = {"json": meta, "points.npy": obs.points, "labels.npy": obs.labels,
               "support.npy": support.astype(np.uint8), "adjacency.npy": adj.astype(np.uint8), "contact.npy": contact.astype(np.uint8)}
    directions = []
    scores = sw.scores
    for i in range(n):
        directions.append({"json": {"object": i, "best": int(sw.best_direction[i]), "seed": seed},
                           "directions.npy": dirs.astype(np.float32),
                           "translation.npy": sw.translation[i].astype(np.float32),
                           "rotation.npy": sw.rotation[i].astype(np.float32),
                           "scores.npy": scores[i].astype(np.float32)})
    dynamics = []
    moved = sw.moved
    best = sw.best_direction
    hops = graph_hops(adj)
    up = 0  # hemisphere_directions puts straight up first
    for i in particles:
        for j in particles:
            if i == j:
                continue
            # Adjacent pairs under every probed direction (the local dynamics predictor's data);
            # all other visible pairs under i's best direction and up (for all-pairs models).
            ks = range(len(dirs)) if adj[i, j] else sorted({int(best[i]), up})
            for k in ks:
                dynamics.append(((int(i), int(j), k), {
                    "json": {"i": int(i), "j": int(j), "direction_index": k, "seed": seed, "adjacent": bool(adj[i, j]),
                             "hops": int(hops[i, j]), "best_direction": k == int(best[i]),
                             "moved": bool(moved[i, k, j]), "translation": float(sw.translation[i, k, j]),
                             "rotation": float(sw.rotation[i, k, j])},
                    "pts_i.npy": particles[i], "pts_j.npy": particles[j],
                    "direction.npy": dirs[k].astype(np.float32)}))
    grasps = []
    grng = np.random.default_rng([seed, 7])
    for i in particles if cfg.grasps else ():
        for gi, (point, rot) in enumerate(sample_grasps(obs.object_points(i).astype(np.float64), cfg.grasps, grng)):
            r = grasp_rollout(geoms, spec.poses, i, point, rot, th=th)
            others = np.ones(n, bool)
            others[i] = False
            disturbance = float(np.clip(r.translation[others] - th.floor, 0, None).sum())
            grasps.append(((i, gi), {"json": {"object": i, "index": gi, "seed": seed, "success": r.success, "reason": r.reason,
                                              "lifted": r.lifted, "moved": np.flatnonzero(r.moved).tolist(),
                                              "disturbance": disturbance, "safe": bool(r.success and not r.moved.any())},
                                     "point.npy": point.astype(np.float32), "rotation.npy": rot.astype(np.float32)}))
    return {"clutter": clutter, "directions": directions, "dynamics": dynamics, "grasps": grasps,
            "stats": {"n": n, "rollouts": n * len(dirs) + len(null), "pairs": len(dynamics),
                      "adjacent_pairs": sum(d[1]["json"]["adjacent"] for d in dynamics),
                      "positives": int(sum(d[1]["json"]["moved"] for d in dynamics)),
                      "null_translation_max": meta["null_translation_max"], "null_rotation_max": meta["null_rotation_max"],
                      "grasps": len(grasps), "grasp_successes": sum(g[1]["json"]["success"] for g in grasps),
                      "safe_grasps": sum(g[1]["json"]["safe"] for g in grasps)}}


def _candidates(cfg: GenConfig, split: str, count: int) -> list[int]:
    """Candidate seeds in order; rejected ones are skipped deterministically, 4x headroom bounds the search."""
    return [clutter_seed(cfg.seed, split, index) for index in range(count * 4 + 8)]


def _label_job(args):
    cfg, seed = args
    return label_clutter(cfg, seed)


def generate_dataset(out: str | os.PathLike, cfg: GenConfig, workers: int = 1, progress: bool = True) -> dict:
    """Generate (or confirm) the dataset of ``cfg`` in ``out``; returns the manifest.

    An ``out`` that already holds a different dataset, or files that are not a dataset, is refused
    before anything is written. Shards go to ``out/.partial`` and are moved into place, manifest last.
    """
    cfg.validate()
    if workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"output {out} exists and is not a directory")
        if (out / MANIFEST).is_file():
            m = load_manifest(out)
            if m["generator"] != cfg.to_json():
                raise ValueError(f"output directory {out} already holds a different dataset (config {m['generator']}); choose another --out")
            return m
        # shard files of an interrupted run (moved into place, manifest not yet written) are redone
        leftovers = [p.name for p in out.iterdir() if p.name != ".partial" and not _is_shard_name(p.name)]
        if leftovers:
            raise ValueError(f"output directory {out} is not empty and holds no clutterbench manifest ({len(leftovers)} entries); choose an empty or new --out")
    from tqdm import tqdm

    work = out / ".partial"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    shards, summary = [], {"rejected": [], "splits": {}}
    try:
        for split, count in (("train", cfg.train_clutters), ("test", cfg.test_clutters)):
            if count == 0:
                continue
            writers = {k: ShardSetWriter(work, k, split, cfg.shard_size) for k in KINDS}
            accepted = 0
            stats = {"clutters": 0, "objects": 0, "rollouts": 0, "pairs": 0, "adjacent_pairs": 0, "positives": 0,
                     "grasps": 0, "grasp_successes": 0, "safe_grasps": 0,
                     "null_translation_max": 0.0, "null_rotation_max": 0.0}
            bar = tqdm(total=count, desc=f"datagen {cfg.scenario}/{split}", unit="clutter", disable=not progress, file=sys.stderr)
            pool = ProcessPoolExecutor(workers) if workers > 1 else None
            candidates = _candidates(cfg, split, count)
            pos = 0
            while accepted < count and pos < len(candidates):
                # Label the next batch in parallel but consume it in seed order: same bytes for any
                # worker count. A batch never exceeds what is still needed (plus idle workers).
                batch = candidates[pos : pos + max(workers, count - accepted)]
                pos += len(batch)
                jobs = [(cfg, seed) for seed in batch]
                results = list(pool.map(_label_job, jobs)) if pool else map(_label_job, jobs)
                for rec, seed in zip(results, batch):
                    if accepted == count:
                        break
                    if "rejected" in rec:
                        summary["rejected"].append(rec["rejected"])
                        continue
                    key = f"c{seed:09d}"
                    writers["clutters"].write(key, rec["clutter"])
                    for d in rec["directions"]:
                        writers["directions"].write(f"{key}_o{d['json']['object']:02d}", d)
                    for (i, j, k), d in rec["dynamics"]:
                        writers["dynamics"].write(f"{key}_o{i:02d}_o{j:02d}_d{k:02d}", d)
                    for (i, gi), d in rec["grasps"]:
                        writers["grasps"].write(f"{key}_o{i:02d}_g{gi:02d}", d)
                    stats["clutters"] += 1
                    stats["objects"] += rec["stats"]["n"]
                    for f in ("rollouts", "pairs", "adjacent_pairs", "positives", "grasps", "grasp_successes", "safe_grasps"):
                        stats[f] += rec["stats"][f]
                    for f in ("null_translation_max", "null_rotation_max"):
                        stats[f] = max(stats[f], rec["stats"][f])
                    accepted += 1
                    bar.update(1)
            if pool:
                pool.shutdown(cancel_futures=True)
            bar.close()
            if accepted < count:
                raise RuntimeError(f"only {accepted} of {count} {split} clutters were stable; see rejections {summary['rejected'][:3]}")
            for w in writers.values():
                shards += w.close()
            summary["splits"][split] = stats
        for s in shards:
            os.replace(work / s.file, out / s.file)
        manifest = make_manifest(
            cfg.scenario, cfg.to_json(), shards,
            extra={"code_version": __version__, "sapien_version": _sapien_version(), "config_hash": cfg.config_hash(),
                   "thresholds": dataclasses.asdict(Thresholds()), "pull": dataclasses.asdict(PullConfig()),
                   "camera": dataclasses.asdict(Camera()), "summary": summary},
        )
        write_json_atomic(out / MANIFEST, manifest)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return manifest


def _is_shard_name(name: str) -> bool:
    return name.endswith(".tar") and name.split("-")[0] in KINDS


def _sapien_version() -> str:
    from importlib.metadata import version

    return version("sapien")
