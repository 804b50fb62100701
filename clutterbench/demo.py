"""The main job on the embedded default: generate a small dataset, train the particle LDP briefly,
and compare every method (ours, its ablations, the baselines and the bounds) on the held-out
clutters, with the zoo's embedded ``*.demo`` checkpoints for the other models."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from .datagen.pipeline import LEGACY_STEP, GenConfig, generate_all
from .eval.methods import PAPER_METHODS, method_needs
from .eval.runner import EvalConfig, evaluate, resolve_checkpoints
from .zoo.checkpoint import CONFIG, load_checkpoint
from .zoo.train import TrainConfig, train

# labels=1, dynamics_format=1: the committed demo release 0.1.0, which the zoo's *.demo checkpoints
# were trained on, was made with label rule 1 (datagen/step.py) and the first dynamics layout; the
# demo rebuilds it byte for byte (with the retrieval step of that time, LEGACY_STEP)
DEMO_DATA = GenConfig(scenario="demo", train_clutters=40, test_clutters=10, seed=0, directions=9, labels=1, dynamics_format=1,
                      **LEGACY_STEP)
DEMO_VERSION = "0.1.0"
DEMO_STAGES = ("clutters", "directions", "dynamics")  # the demo does not train the affordance model
# lr: the architecture's default (3e-4 for ldp-particle). The demo's old 3e-3 is in the range where
# the stability sweep collapsed (README "Training stability"): with the nearest-neighbour grouping it
# reached 0.699 held-out accuracy, against 0.825 at 3e-4 and 0.752 at 1e-3 (same data and epochs).
DEMO_TRAIN = TrainConfig(epochs=7, batch_size=32, seed=0)
# A compact PointNet++ (about 4x faster than the default) so the demo trains in ~2 min on 2 cores.
DEMO_MODEL = dict(sa_centers=[64, 16], sa_neighbors=[16, 16], sa_mlps=[[32, 64], [64, 128]], global_mlp=[128],
                  fp_mlps=[[64], [64], [64]], head_hidden=[64])
DEMO_METHODS = PAPER_METHODS + ["oracle-up"]


def _compare_with_registry(data: dict) -> list[str]:
    """One line per demo dataset: does it reproduce the manifest committed in this repository?"""
    from .datagen.pipeline import compare_manifests
    from .datasets.registry import committed_manifest_path

    lines = []
    for ds in data.values():
        path = committed_manifest_path(ds.name, ds.version)
        if not path.is_file():
            lines.append(f"{ds.ref}: no committed manifest to compare with")
            continue
        problems = compare_manifests(ds.manifest, json.loads(path.read_text()))
        lines.append(f"{ds.ref}: " + ("byte for byte the committed dataset (every shard's sha256 matches)" if not problems
                                      else f"DIFFERS from the committed manifest: {problems[0]} (+{len(problems) - 1} more)"))
    return lines


def run_demo(out: Path, fresh: bool = False, quiet: bool = False) -> int:
    if fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    times = {}
    t = time.perf_counter()
    store = out / "store"
    data = generate_all(DEMO_DATA, DEMO_VERSION, store, workers=min(2, os.cpu_count() or 1), progress=not quiet, stages=DEMO_STAGES)
    times["datagen_s"] = time.perf_counter() - t
    reproduced = _compare_with_registry(data)

    t = time.perf_counter()
    ckpt = out / "ldp-particle.demo"
    if not (ckpt / CONFIG).is_file():
        train("ldp-particle", data["dynamics"], ckpt, DEMO_TRAIN, overrides=DEMO_MODEL, progress=not quiet)
    load_checkpoint(ckpt)
    times["train_s"] = time.perf_counter() - t
    metrics = json.loads((ckpt / "metrics.json").read_text())

    t = time.perf_counter()
    checkpoints = resolve_checkpoints(method_needs(DEMO_METHODS), "demo", overrides={"ldp-particle": str(ckpt)})
    r = evaluate(data["directions"], DEMO_METHODS, out / "eval", checkpoints=checkpoints,
                 config=EvalConfig(progress=not quiet, store=store, workers=min(2, os.cpu_count() or 1)))
    times["eval_s"] = time.perf_counter() - t

    print()
    print(f"ldp-particle.demo: held-out relation accuracy {metrics['test']['accuracy']:.3f} "
          f"(F1 {metrics['test']['f1']:.3f}, n={metrics['test']['samples']}); train loss "
          f"{metrics['train_loss_first10']:.3f} -> {metrics['train_loss_last10']:.3f}")
    print()
    for line in reproduced:
        print(line)
    print()
    print("checkpoints: " + ", ".join(f"{a}={v}" for a, v in checkpoints.items()))
    print(r["table"])
    print()
    print("stage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()))
    print(f"outputs: {out} (store/demo-*/{DEMO_VERSION}/, ldp-particle.demo/, eval/results.json, eval/recordings/*/*.rrd)")
    (out / "demo_times.json").write_text(json.dumps(times, indent=2) + "\n")
    return 0
