"""The ``clutterbench`` command line: datagen, data, train, eval, view, demo."""

from __future__ import annotations

import argparse
import json
import shutil

import numpy as np
import subprocess
import sys
from pathlib import Path


class UsageError(Exception):
    """Bad input: printed as one sentence, exit status 2."""


def _int_arg(name: str, minimum: int):
    """argparse type: an integer >= ``minimum``, with a one-sentence error naming the option."""
    kind = "a positive integer" if minimum == 1 else "a non-negative integer"

    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {s!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {v}")
        return v

    return conv


def _positive(name):
    return _int_arg(name, 1)


def _nonnegative(name):
    return _int_arg(name, 0)


def _positive_float(name):
    def conv(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a positive number, got {s!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{name} must be a positive number, got {v}")
        return v

    return conv


# ----------------------------------------------------------------------------- commands

def cmd_datagen(a) -> int:
    from .datagen.pipeline import GenConfig, generate_dataset

    cfg = GenConfig(scenario=a.scenario, train_clutters=a.clutters, test_clutters=a.test_clutters, seed=a.seed,
                    directions=a.directions, num_points=a.points, particles=a.particles, shard_size=a.shard_size,
                    observation=a.observation, grasps=a.grasps, depth_noise=a.depth_noise, views=a.views)
    m = generate_dataset(a.out, cfg, workers=a.workers, progress=not a.quiet)
    _print_summary(a.out, m)
    return 0


def _print_summary(directory, m) -> None:
    print(f"dataset {m['name']} in {directory} (format {m['format_version']}, config {m.get('config_hash', '?')})")
    for split, s in m.get("summary", {}).get("splits", {}).items():
        print(f"  {split}: {s['clutters']} clutters, {s['objects']} objects, {s['rollouts']} rollouts, "
              f"{s['pairs']} dynamics pairs ({s.get('adjacent_pairs', s['pairs'])} adjacent, {s['positives']} moved)"
              + (f", {s['grasps']} grasps ({s['grasp_successes']} held, {s['safe_grasps']} safe)" if s.get("grasps") else ""))
    rejected = m.get("summary", {}).get("rejected", [])
    print(f"  rejected piles: {len(rejected)}")
    print(f"  {len(m['shards'])} shards, {sum(s['bytes'] for s in m['shards']) / 1e6:.1f} MB")


def cmd_data(a) -> int:
    from .datasets.manifest import load_manifest, verify

    if a.action == "verify":
        m = load_manifest(a.dir)
        problems = verify(a.dir)
        for p in problems:
            print(f"FAIL {p}", file=sys.stderr)
        if problems:
            print(f"{a.dir}: {len(problems)} of {len(m['shards'])} shards failed verification", file=sys.stderr)
            return 1
        print(f"{a.dir}: all {len(m['shards'])} shards verified ({sum(s['samples'] for s in m['shards'])} samples)")
        return 0
    from .datasets.datasheet import write_datasheet

    m = load_manifest(a.dir)
    _print_summary(a.dir, m)
    for s in m["shards"]:
        print(f"  {s['file']}: {s['samples']} samples, {s['bytes']} bytes, sha256 {s['sha256'][:16]}…")
    print(f"datasheet: {write_datasheet(a.dir, a.out)}")
    return 0


def _parse_overrides(items: list[str]) -> dict:
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UsageError(f"override {it!r} must look like key=value")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def cmd_train(a) -> int:
    from .models import create_model
    from .zoo.train import TrainConfig, train

    overrides = _parse_overrides(a.set)
    create_model(a.arch, **overrides)  # unknown names and keys fail before anything is read or written
    out = Path(a.out)
    if out.exists() and any(out.iterdir()) and not a.force:
        raise UsageError(f"checkpoint folder {out} already exists; pass --force to replace it or choose another --out")
    cfg = TrainConfig(steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed)
    m = train(a.arch, a.data, out, cfg, overrides, progress=not a.quiet)
    print(f"checkpoint {out}: train loss {m['train_loss_first10']:.3f} -> {m['train_loss_last10']:.3f}, "
          f"train acc {m['train']['accuracy']:.3f}" + (f", test acc {m['test']['accuracy']:.3f} (n={m['test']['samples']})" if "test" in m else ""))
    return 0


def cmd_eval(a) -> int:
    from .eval.env import EpisodeConfig
    from .eval.methods import create_method
    from .eval.runner import evaluate

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if not methods:
        raise UsageError("--methods must name at least one method")
    checkpoints = {}
    if a.checkpoint:
        from .zoo.checkpoint import load_checkpoint

        checkpoints["dynamics"] = load_checkpoint(a.checkpoint)
    for m in methods:
        create_method(m, checkpoints)  # names and needed checkpoints are checked before any episode
    cfg = EpisodeConfig(max_steps=a.max_steps, observation=a.observation)
    r = evaluate(a.data, methods, a.out, episodes=a.episodes, checkpoints=checkpoints, cfg=cfg, rerun=not a.no_rerun,
                 progress=not a.quiet)
    print(r["table"])
    print(f"results: {Path(a.out) / 'results.json'}" + ("" if a.no_rerun else f", recordings: {Path(a.out) / 'recordings'}"))
    return 0


def cmd_view(a) -> int:
    path = Path(a.recording)
    if not path.is_file() or path.suffix != ".rrd":
        raise UsageError(f"recording {path} must be an existing .rrd file")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if a.web:
        cmd = [exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(a.port), str(path)]
        print(f"serving the web viewer on http://127.0.0.1:{a.port} (Ctrl-C stops it)")
    else:
        cmd = [exe, str(path)]
    if a.print_command:
        print(" ".join(cmd))
        return 0
    return subprocess.call(cmd)


def cmd_scene(a) -> int:
    from .datagen.clutter import UnstableClutter, settle_spec, spec_from_user_json
    from .datagen.sim import pose_change

    path = Path(a.spec)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"clutter spec {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise UsageError(f"clutter spec {path} is not valid JSON ({e.msg} at line {e.lineno})") from None
    spec = spec_from_user_json(raw, str(path))
    try:
        settled = settle_spec(spec, str(path))
    except UnstableClutter as e:
        raise UsageError(str(e)) from None
    dt, dr = pose_change(spec.poses, settled.poses)
    for k, o in enumerate(spec.objects):
        print(f"  {k:2d} {o.category:8s} settled {dt[k] * 100:5.1f} cm / {np.rad2deg(dr[k]):5.1f} deg from the written pose")
    if a.out:
        from .datasets.manifest import write_json_atomic

        write_json_atomic(a.out, settled.to_json())
        print(f"settled spec: {a.out}")
    return 0


def cmd_demo(a) -> int:
    from .demo import run_demo

    return run_demo(Path(a.out), fresh=a.fresh, quiet=a.quiet)


# ----------------------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clutterbench", description="Datasets, model zoo and evaluator for safe object retrieval from clutter.")
    p.add_argument("--version", action="version", version=f"clutterbench {__import__('clutterbench').__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    g = sub.add_parser("datagen", help="generate clutters, probes and dynamics pairs as webdataset shards",
                       description="Drop piles in SAPIEN, observe them, probe every object along q directions in fresh scenes, "
                                   "and write clutters/directions/dynamics shards plus manifest.json.")
    g.add_argument("--out", required=True, help="dataset directory (new or empty; an identical dataset there is kept)")
    g.add_argument("--scenario", default="demo", help="scenario name (default: demo)")
    g.add_argument("--clutters", type=_positive("clutters"), default=8, help="training clutters (default: 8)")
    g.add_argument("--test-clutters", type=_nonnegative("test-clutters"), default=4, help="held-out clutters (default: 4)")
    g.add_argument("--seed", type=_nonnegative("seed"), default=0, help="base seed (default: 0)")
    g.add_argument("--directions", type=_positive("directions"), default=9, help="probe directions per object, 1+2k (default: 9)")
    g.add_argument("--points", type=_positive("points"), default=4096, help="points per observation (default: 4096)")
    g.add_argument("--particles", type=_positive("particles"), default=256, help="particles per object in dynamics pairs (default: 256)")
    g.add_argument("--shard-size", type=_positive("shard-size"), default=500, help="samples per shard (default: 500)")
    g.add_argument("--workers", type=_positive("workers"), default=1, help="worker processes (same bytes for any count)")
    g.add_argument("--grasps", type=_nonnegative("grasps"), default=4, help="candidate gripper grasps per visible object (default: 4; 0 = none)")
    g.add_argument("--views", type=_positive("views"), default=1, help="cameras on a ring around the pile (default: 1)")
    g.add_argument("--depth-noise", type=float, default=0.0, help="std (m) of noise along each viewing ray (default: 0)")
    g.add_argument("--observation", default="raycast", help="observation backend: raycast (default) or sapien (needs Vulkan)")
    g.add_argument("--quiet", action="store_true", help="no progress bars")
    g.set_defaults(fn=cmd_datagen)

    d = sub.add_parser("data", help="inspect and verify datasets", description="info: summary, shard list and a markdown datasheet (counts, category and chain-depth "
                                   "histograms, label balance); verify: every shard's size and sha256 against the manifest.")
    d.add_argument("action", choices=["info", "verify"], help="info: summary and shards; verify: check sizes and sha256")
    d.add_argument("dir", help="dataset directory holding manifest.json")
    d.add_argument("--out", help="info: where to write the datasheet (default: DIR/datasheet.md)")
    d.set_defaults(fn=cmd_data)

    from .models import list_models

    t = sub.add_parser("train", help="train a registered model on a dataset into a checkpoint folder",
                       description=f"Train a model from the registry. Architectures: {', '.join(list_models())}.")
    t.add_argument("arch", help="architecture name (see `clutterbench train --help`)")
    t.add_argument("--data", required=True, help="dataset directory")
    t.add_argument("--out", required=True, help="checkpoint folder to write (config.json, model.safetensors, metrics.json)")
    t.add_argument("--steps", type=_positive("steps"), default=200, help="optimiser steps (default: 200)")
    t.add_argument("--batch-size", type=_positive("batch-size"), default=16, help="pairs per step (default: 16)")
    t.add_argument("--lr", type=_positive_float("lr"), default=1e-3, help="Adam learning rate (default: 1e-3)")
    t.add_argument("--seed", type=_nonnegative("seed"), default=0, help="seed for init and batches (default: 0)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="model config override (repeatable)")
    t.add_argument("--force", action="store_true", help="replace an existing checkpoint folder")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(fn=cmd_train)

    from .eval.methods import METHODS

    e = sub.add_parser("eval", help="run retrieval episodes for several methods and compare them",
                       description="Methods: " + "; ".join(f"{k}: {v.doc.rstrip('.')}" for k, v in sorted(METHODS.items())),
                       epilog="An existing --out is resumed: finished episodes are read back, not rerun.")
    e.add_argument("--data", required=True, help="dataset directory (its test clutters are the episodes)")
    e.add_argument("--methods", default="naive,wo-dp,oracle", help="comma-separated method names (default: naive,wo-dp,oracle)")
    e.add_argument("--checkpoint", help="dynamics predictor checkpoint folder (needed by wo-dp)")
    e.add_argument("--out", required=True, help="run folder (config.json, episodes/, recordings/, results.json)")
    e.add_argument("--episodes", type=_positive("episodes"), help="number of test clutters (default: all)")
    e.add_argument("--max-steps", type=_positive("max-steps"), default=12, help="step limit per episode (default: 12)")
    e.add_argument("--observation", default="raycast", help="observation backend: raycast (default) or sapien (needs Vulkan)")
    e.add_argument("--no-rerun", action="store_true", help="do not write .rrd recordings")
    e.add_argument("--quiet", action="store_true", help="no progress bars")
    e.set_defaults(fn=cmd_eval)

    v = sub.add_parser("view", help="open an episode recording (.rrd) in the rerun viewer")
    v.add_argument("recording", help="path to a .rrd file written by `clutterbench eval`")
    v.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead of a native window")
    v.add_argument("--port", type=_positive("port"), default=9090, help="web viewer port (default: 9090)")
    v.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    v.set_defaults(fn=cmd_view)

    s = sub.add_parser("scene", help="check and settle a hand-written clutter spec (JSON)",
                       description="Validate a clutter spec (docs/clutter-spec.md), settle it in SAPIEN to the poses at "
                                   "which a rebuilt scene stays still, and print how far each object moved.")
    s.add_argument("spec", help="clutter spec JSON file")
    s.add_argument("--out", help="write the settled spec here")
    s.set_defaults(fn=cmd_scene)

    m = sub.add_parser("demo", help="the main job on the embedded default: datagen -> train -> eval, prints the table")
    m.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    m.add_argument("--fresh", action="store_true", help="delete --out first instead of reusing finished stages")
    m.add_argument("--quiet", action="store_true", help="no progress bars")
    m.set_defaults(fn=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.fn(a)
    except (UsageError, ValueError, KeyError, FileNotFoundError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"clutterbench {a.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception as e:  # dataset/checkpoint errors carry their own fix
        from .datasets.manifest import DatasetError
        from .zoo.checkpoint import CheckpointError

        if isinstance(e, (DatasetError, CheckpointError)):
            print(f"clutterbench {a.command}: error: {e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
