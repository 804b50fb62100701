"""The ``clutterbench`` command line: datagen, data, train, eval, view, demo."""

from __future__ import annotations

import argparse
import json
import os
import shutil

import numpy as np
import subprocess
import sys
from pathlib import Path


class UsageError(Exception):
    """Bad input: printed as one sentence, exit status 2."""


def _positive(name):
    from .common.configs import flag_type, positive_int

    return flag_type(name, positive_int)


def _nonnegative(name):
    from .common.configs import flag_type, nonnegative_int

    return flag_type(name, nonnegative_int)


def _tcp_port(label: str, v) -> None:
    from .common.configs import positive_int

    positive_int(label, v)
    if v > 65535:
        raise ValueError(f"{label} must be a TCP port 1..65535, got {v}")


def _port(name):
    from .common.configs import flag_type

    return flag_type(name, _tcp_port)


# ----------------------------------------------------------------------------- commands

def _gen_config(a, **extra):
    from .common.configs import options_from
    from .datagen.pipeline import GenConfig

    return options_from(a, GenConfig, **extra)


def _open(ref, store):
    from .datasets.registry import open_dataset

    return open_dataset(ref, store=store)


def cmd_datagen(a) -> int:
    from .datagen.pipeline import PARENTS, generate_all, generate_stage, regenerate_checked
    from .datasets import registry
    from .datasets.registry import committed_manifest_path, parse_ref

    run = dict(workers=a.workers, executor=a.executor, progress=not a.quiet)
    if a.stage == "certify":
        a.stage = "certificates"
    if a.stage == "all":
        cfg = _gen_config(a)
        stages = tuple(s for s in ("clutters", "directions", "dynamics", "grasps") if not (s == "grasps" and a.grasps == 0))
        if a.grasps == 0:
            cfg = _gen_config(a, grasps=1)
        out = generate_all(cfg, a.version, a.store, stages=stages, **run)
        for ds in out.values():
            _print_summary(ds)
        return 0
    if a.stage == "regenerate":
        name, version = parse_ref(a.ref)
        src = committed_manifest_path(name, version)
        if a.manifest:
            src = Path(a.manifest)
        if not src.is_file():
            raise UsageError(f"no committed manifest for {a.ref} at {src}; pass --manifest FILE")
        expected = json.loads(src.read_text())
        ds, problems = regenerate_checked(a.ref, expected, a.store, **run)
        _print_summary(ds)
        for p in problems:
            print(f"DIFF {p}", file=sys.stderr)
        if problems:
            where = (f"the store's copy at {ds.dir} differs from {src}; remove it to rebuild" if not ds.dir.name.endswith(registry.MISMATCH)
                     else f"the rebuild differs from {src}; it is kept at {ds.dir} for inspection, and the store does "
                          f"not hold {a.ref}")
            print(f"{a.ref}: {where} ({len(problems)} differences)", file=sys.stderr)
            return 1
        print(f"{a.ref}: rebuilt byte for byte ({len(expected['shards'])} shards match {src})")
        return 0
    if a.stage == "clutters":
        cfg = _gen_config(a)
        parents = {}
    else:
        src = _open(a.source, a.store)
        parents = {src.kind: src}
        if a.stage == "certificates" and src.kind == "clutters":
            # the directions dataset of the same release holds the targets and the support graphs
            parents["directions"] = _open(f"{src.manifest['scenario']}-directions@{src.version}", a.store)
        for k in PARENTS[a.stage]:
            if k not in parents:
                parents[k] = src.parent(k, a.store) if src.kind != "clutters" else None
        if any(v is None for v in parents.values()) or set(parents) != set(PARENTS[a.stage]):
            raise UsageError(f"stage {a.stage} reads from a {' and '.join(PARENTS[a.stage])} dataset, "
                             f"got {src.ref} ({src.kind}); pass --from <scenario>-{PARENTS[a.stage][-1]}@VERSION")
        cfg = _gen_config(a, scenario=src.manifest["scenario"])
    ds = generate_stage(a.stage, cfg, a.version, a.store, parents, **run)
    _print_summary(ds)
    return 0


def _print_summary(ds) -> None:
    m = ds.manifest
    print(f"{ds.ref} in {ds.dir} ({m['kind']}, format {m['format_version']}, "
          f"{len(m['shards'])} shards, {sum(s['bytes'] for s in m['shards']) / 1e6:.1f} MB)")
    for split, s in m.get("splits", {}).items():
        if m["kind"] == "clutters":
            line = (f"{s['clutters']} clutters, {s['objects']} objects ({s['visible']} visible), "
                    f"{len(s['rejected'])} piles rejected, null rollouts max {s['null_translation_max'] * 1000:.2f} mm / "
                    f"{np.rad2deg(s['null_rotation_max']):.2f} deg")
        elif m["kind"] == "directions":
            line = (f"{s['clutters']} clutters, {s['objects']} objects, {s['rollouts']} rollouts, {s['support_edges']} support edges, "
                    f"{s['offers_target_2']} clutters offer a target with support set >= 2; target chain depth "
                    + " ".join(f"{k}:{v}" for k, v in s["support_depth_hist"].items()))
        elif m["kind"] == "dynamics":
            line = f"{s['pairs']} pairs ({s['adjacent_pairs']} adjacent, {s['positives']} moved)"
        elif m["kind"] == "certificates":
            cost = m.get("cost", {}).get(split, {})
            line = (f"{s['clutters']} clutters: {s['certified']} certified, tracks standard {s['standard']} / hard {s['hard']}; "
                    f"{s['rollouts']} probe rollouts, {s['disagreements']} live disagreements"
                    + (f", {cost['seconds_per_clutter']:.1f} s per clutter" if cost else ""))
        else:
            line = f"{s['grasps']} grasps ({s['grasp_successes']} held, {s['safe_grasps']} safe)"
        print(f"  {split}: {line}")


def cmd_data(a) -> int:
    from .datasets import registry
    from .datasets.manifest import MANIFEST, verify

    if a.action == "list":
        return _data_list(a)
    if a.action == "download":
        from .datasets.download import download_dataset

        name, version = registry.parse_ref(a.ref)
        base = a.base_url or os.environ.get("CLUTTERBENCH_REMOTE")
        if not base:
            raise UsageError("no remote given; pass --from URL (http(s)://, file://, a path) or set CLUTTERBENCH_REMOTE")
        cm = registry.committed_manifest_path(name, version)
        manifest = json.loads(cm.read_text()) if cm.is_file() else None
        d = download_dataset(base, name, version, a.store or registry.default_store(), manifest=manifest, progress=not a.quiet)
        ds = registry.open_dataset(d, check_lineage=False)
        print(f"{a.ref}: {len(ds.manifest['shards'])} shards downloaded and verified into {d}"
              + ("" if manifest else " (not committed in this repository; hashes from the remote manifest)"))
        missing = [f"{p['name']}@{p['version']}" for p in ds.manifest.get("lineage", [])
                   if not (registry.store_dir(a.store, p["name"], p["version"]) / MANIFEST).is_file()]
        if missing:
            print(f"  its parents are not in the store yet; download them too: {', '.join(missing)}")
        return 0
    if a.action == "serve":
        from .datasets.serve import serve

        root = Path(a.store or registry.default_store())
        server = serve(root, host=a.host, port=a.port)
        print(f"serving {root} on http://{a.host}:{server.server_address[1]}/ (Ctrl-C stops it)", flush=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            print("stopped")
        finally:
            server.server_close()
        return 0
    if not a.ref:
        raise UsageError(f"data {a.action} needs a dataset NAME@VERSION or directory")
    if a.action == "commit":
        name, version = registry.parse_ref(a.ref)
        ds = _open(a.ref, a.store)
        problems = verify(ds.dir)
        if problems:
            raise UsageError(f"{a.ref} does not verify ({problems[0]}); regenerate it before committing")
        dest = registry.committed_manifest_path(name, version)
        data = (ds.dir / MANIFEST).read_bytes()
        if dest.is_file() and dest.read_bytes() != data:
            raise UsageError(f"{a.ref} is already committed at {dest} with other contents; bump the version instead of rewriting it")
        dest.parent.mkdir(parents=True, exist_ok=True)
        from .datasets.manifest import write_json_atomic

        write_json_atomic(dest, json.loads(data))
        print(f"committed {dest} (add it to git)")
        return 0
    ds = _open(a.ref, a.store)
    if a.action == "verify":
        problems = verify(ds.dir)
        for p in problems:
            print(f"FAIL {p}", file=sys.stderr)
        if problems:
            print(f"{ds.ref}: {len(problems)} of {len(ds.manifest['shards'])} shards failed verification", file=sys.stderr)
            return 1
        print(f"{ds.ref}: all {len(ds.manifest['shards'])} shards verified ({sum(s['samples'] for s in ds.manifest['shards'])} samples)")
        return 0
    from .datasets.datasheet import write_datasheet

    _print_summary(ds)
    for p in ds.manifest.get("lineage", []):
        print(f"  parent {p['name']}@{p['version']} (manifest sha256 {p['manifest_sha256'][:16]}…)")
    for s in ds.manifest["shards"]:
        print(f"  {s['file']}: {s['samples']} samples, {s['bytes']} bytes, sha256 {s['sha256'][:16]}…")
    print(f"datasheet: {write_datasheet(ds.dir, a.out)}")
    return 0


def _data_list(a) -> int:
    from .datasets import registry
    from .datasets.manifest import MANIFEST, verify

    store = Path(a.store) if a.store else registry.default_store()
    aside = {(p.parent.parent.name, p.parent.name[:-len(registry.MISMATCH)]) for p in store.glob(f"*/*{registry.MISMATCH}/{MANIFEST}")}
    names = sorted(set(registry.committed()) | set(registry.in_store(store)) | aside)
    if not names:
        print(f"no datasets committed in {registry.registry_dir()} or present in the store {store}")
        return 0
    rows = ["| dataset | kind | committed | in store | verified | shards | MB |", "|---|---|---|---|---|---|---|"]
    for name, version in names:
        cm = registry.committed_manifest_path(name, version)
        sd = registry.store_dir(store, name, version)
        kept = registry.mismatch_dir(sd)
        m = json.loads(next(p for p in (cm, sd / MANIFEST, kept / MANIFEST) if p.is_file()).read_text())
        here = (sd / MANIFEST).is_file()
        if here and cm.is_file() and (sd / MANIFEST).read_bytes() != cm.read_bytes():
            stored = "other build"
        elif not here and (kept / MANIFEST).is_file():
            stored = f"no (a rebuild that differs is in {kept.name})"
        else:
            stored = "yes" if here else "no"
        verified = ("yes" if not verify(sd) else "FAILED") if (here and a.verify) else ("-" if not here else "not checked")
        rows.append(f"| {name}@{version} | {m.get('kind', '?')} | {'yes' if cm.is_file() else 'no'} | {stored} | {verified} | "
                    f"{len(m['shards'])} | {sum(s['bytes'] for s in m['shards']) / 1e6:.1f} |")
    print("\n".join(rows))
    print(f"store: {store}" + ("" if a.verify else " (pass --verify to check every shard's sha256)"))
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
    from .common.configs import options_from
    from .zoo.train import STATE_SUFFIX, TrainConfig, train

    overrides = _parse_overrides(a.set)
    create_model(a.arch, **overrides)  # unknown names and keys fail before anything is read or written
    cfg = options_from(a, TrainConfig)  # bad values (a --device this machine lacks) fail before the folder is touched
    out = Path(a.out)
    state = out.with_name(out.name + STATE_SUFFIX)
    if out.exists() and any(out.iterdir()) and not a.force:
        raise UsageError(f"checkpoint folder {out} already exists; pass --force to replace it or choose another --out")
    if a.resume and not ((state / "last").is_dir() or (state / "last.old").is_dir()):
        raise UsageError(f"nothing to resume: {state / 'last'} does not exist; run without --resume")
    if out.exists() and a.force:
        shutil.rmtree(out)
    m = train(a.arch, a.data, out, cfg, overrides, progress=not a.quiet, store=a.store, resume=a.resume)
    if not m:  # a DDP rank other than 0
        return 0
    print(f"checkpoint {out}: best epoch {m['best_epoch']} of {m['epochs_run']}, train loss {m['train_loss_first10']:.3f} -> "
          f"{m['train_loss_last10']:.3f}" + "".join(f", {split} {_metric_summary(m[split])}" for split in ("val", "test") if split in m))
    print(f"training state and per-epoch history: {state}")
    return 0


_SUMMARY_KEYS = ("accuracy", "f1", "direction_success", "score_l1", "safe_f1", "pick_safe", "first_safe", "value_l1",
                 "target_direction_success")


def _metric_summary(split: dict) -> str:
    """The headline metrics a split has (they depend on the task), e.g. 'accuracy 0.84, f1 0.82 (n=1044)'."""
    parts = []
    for k in _SUMMARY_KEYS:
        if isinstance(split.get(k), (int, float)):
            ci = split.get(k + "_ci")
            parts.append(f"{k} {split[k]:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else ""))
    count = [f"n={split['samples']}"] if "samples" in split else []
    count += [f"{split['clutters']} clutters"] if split.get("clutters") else []
    return ", ".join(parts) + (f" ({', '.join(count)})" if count else "")


def cmd_eval(a) -> int:
    from .common.configs import options_from
    from .datagen.episode import EpisodeConfig
    from .eval.methods import method_needs
    from .eval.runner import ChecksConfig, EvalConfig, evaluate, evaluate_scenarios, needed_archs
    from .eval.solver import SolverConfig

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if not methods:
        raise UsageError("--methods must name at least one method")
    method_needs(methods)  # unknown names fail before any work
    overrides = {}
    for item in a.checkpoint:
        if "=" not in item:
            raise UsageError(f"--checkpoint {item!r} must look like ARCH=REF, e.g. ldp-particle=runs/zoo/ldp-particle.desk")
        arch, ref = item.split("=", 1)
        overrides[arch.strip()] = ref.strip()
    from .datagen.gripper import GRASPS

    cfg = options_from(a, EpisodeConfig, ["max_steps", "observation", "execution"], grasp=GRASPS[a.gripper])
    config = options_from(a, EvalConfig, episode=cfg, checks=options_from(a, ChecksConfig),
                          solver=options_from(a, SolverConfig), store=a.store, rerun=not a.no_rerun,
                          progress=not a.quiet, with_affordance=not a.no_affordance)
    if a.spec is not None:
        from .eval.runner import evaluate_spec, resolve_checkpoints

        if a.target is None:
            raise UsageError("--spec needs --target, the object id to retrieve")
        path = Path(a.spec)
        # as `clutterbench scene` does: the episode starts from poses at which the rebuilt scene stays still
        _, spec, _, _ = load_user_spec(path, a.allow_move)
        if not a.target < len(spec.objects):
            raise UsageError(f"--target {a.target} is not an object id of {path}; expected 0..{len(spec.objects) - 1}")
        archs = needed_archs(methods, a.execution, not a.no_affordance)
        ck = resolve_checkpoints(archs, spec.scenario, a.zoo_tag, overrides)
        from .eval.runner import visibility_warnings

        for w in visibility_warnings(spec, a.target, cfg, spec.seed):
            print(f"clutterbench eval: warning: {w}", file=sys.stderr)
        if config.track != "all":
            raise UsageError("--track selects certified clutters of a release; a --spec has no certificate")
        r = evaluate_spec(spec, a.target, methods, a.out, name=path.stem, checkpoints=ck, config=config)
        print(r["table"])
        print(f"results: {Path(a.out) / 'results.md'}, {Path(a.out) / 'results.csv'}")
    elif a.scenarios is not None:
        scen = [s.strip() for s in a.scenarios.split(",") if s.strip()]
        r = evaluate_scenarios(scen, methods, a.out, version=a.version, checkpoint_overrides=overrides, zoo_tag=a.zoo_tag,
                               config=config)
        print(r["markdown"])
        print(f"results: {Path(a.out) / 'results.md'}, {Path(a.out) / 'results.csv'}, plots: {Path(a.out) / 'plots'}")
    else:
        from .eval.runner import resolve_checkpoints

        archs = needed_archs(methods, a.execution, not a.no_affordance)
        scenario = Path(a.data.split("@")[0]).name.rsplit("-", 1)[0]
        ck = resolve_checkpoints(archs, scenario, a.zoo_tag, overrides)
        r = evaluate(a.data, methods, a.out, checkpoints=ck, config=config)
        print(r["table"])
        print(f"results: {Path(a.out) / 'results.md'}, {Path(a.out) / 'results.csv'}")
    if not a.no_rerun:
        print(f"recordings: {Path(a.out)}/**/recordings/<method>/<episode>.rrd (open one with `clutterbench view FILE`)")
    if r["errors"]:
        print(f"clutterbench eval: {len(r['errors'])} episode(s) raised and were counted as failed (tracebacks in their "
              "episode records):\n" + "\n".join(f"  {e}" for e in r["errors"]), file=sys.stderr)
        return 1
    return 0


def cmd_report(a) -> int:
    from .common.configs import options_from
    from .eval.report import ReportConfig, write_report

    try:
        md, pngs = write_report(a.run, a.out, options_from(a, ReportConfig, plots=not a.no_plots))
    except ValueError as e:
        raise UsageError(str(e)) from None
    print(md)
    out = Path(a.out or a.run)
    print(f"report: {out / 'report.md'}, {out / 'report.csv'}, {out / 'report.json'}"
          + (f", plots: {out / 'report-plots'} ({len(pngs)} PNG)" if pngs else ""))
    return 0


def viewer_url(web_port: int, data_port: int, host: str = "127.0.0.1") -> str:
    """The address that opens the served recording itself (the bare web port shows rerun's welcome page)."""
    from urllib.parse import quote

    return f"http://{host}:{web_port}/?url=" + quote(f"rerun+http://{host}:{data_port}/proxy", safe="")


def cmd_view(a) -> int:
    path = Path(a.recording)
    if not path.is_file() or path.suffix != ".rrd":
        raise UsageError(f"recording {str(path)!r} must be an existing .rrd file")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if a.web:
        if a.port == a.data_port:
            raise UsageError(f"--port {a.port} and --data-port {a.data_port} must differ (web page and recording stream)")
        cmd = [exe, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(a.port), "--port", str(a.data_port), str(path)]
    else:
        cmd = [exe, str(path)]
    if a.print_command:
        print(" ".join(cmd))
        return 0
    import signal

    child = subprocess.Popen(cmd, start_new_session=True)  # its own process group: stopped with everything it started

    def stop(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, stop)
    try:
        if a.web:
            print(f"serving {path} on {viewer_url(a.port, a.data_port)} (Ctrl-C stops it)", flush=True)
        return child.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        signal.signal(signal.SIGTERM, old)
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGTERM)
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
                child.wait()


SETTLE_TOLERANCE = (0.01, 10.0)  # m, deg: how far settling may move a hand-written pose without --allow-move


def load_user_spec(path: Path, allow_move: bool = False):
    """A hand-written clutter spec, validated and settled: (written spec, settled spec, moves per
    object in m and deg). A pose that settling moves beyond :data:`SETTLE_TOLERANCE` (an object
    inside the table, floating, or overlapping another) is refused unless ``allow_move``."""
    from .datagen.clutter import UnstableClutter, settle_spec, spec_from_user_json
    from .datagen.sim import pose_change

    if not path.is_file():
        raise UsageError(f"clutter spec {str(path)!r} " + ("is a directory; expected a JSON file" if path.is_dir() else "does not exist"))
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        where = f"{e.msg} at line {e.lineno}" if isinstance(e, json.JSONDecodeError) else "not UTF-8 text"
        raise UsageError(f"clutter spec {path} is not valid JSON ({where})") from None
    spec = spec_from_user_json(raw, str(path))
    try:
        settled = settle_spec(spec, str(path))
    except UnstableClutter as e:
        raise UsageError(str(e)) from None
    dt, dr = pose_change(spec.poses, settled.poses)
    dr = np.rad2deg(dr)
    far = [k for k in range(len(dt)) if dt[k] > SETTLE_TOLERANCE[0] or dr[k] > SETTLE_TOLERANCE[1]]
    if far and not allow_move:
        k = far[0]
        raise UsageError(f"{path}: settling moved object {k} ({spec.objects[k].category}) {dt[k] * 100:.1f} cm / {dr[k]:.1f} deg "
                         f"from its written pose, more than {SETTLE_TOLERANCE[0] * 100:.0f} cm / {SETTLE_TOLERANCE[1]:.0f} deg "
                         "(inside the table, floating, or overlapping another object?); fix the pose or pass --allow-move")
    return spec, settled, dt, dr


def cmd_scene(a) -> int:
    path = Path(a.spec)
    spec, settled, dt, dr = load_user_spec(path, a.allow_move)
    for k, o in enumerate(spec.objects):
        print(f"  {k:2d} {o.category:8s} settled {dt[k] * 100:5.1f} cm / {dr[k]:5.1f} deg from the written pose")
    if a.out:
        from .datasets.manifest import write_json_atomic

        write_json_atomic(a.out, settled.to_json())
        print(f"settled spec: {a.out}")
    return 0


def cmd_testbed(a) -> int:
    from .common.configs import options_from
    from .eval.testbed import TestbedConfig, run_testbed, table

    cfg = options_from(a, TestbedConfig)
    if Path(a.out).exists() and not Path(a.out).is_dir():
        raise ValueError(f"--out {a.out} is a file; expected a folder for the testbed's results")
    summary = run_testbed(cfg, a.out, workers=a.workers, progress=not a.quiet)
    print(table(summary))
    fits = [r["category"] for r in summary["rows"] if r["grasps"]]
    print(f"bar (>= {summary['bar']:.2f} of grasps held in every category that fits the hand): "
          f"{'met' if summary['bar_met'] else 'not met'} over {len(fits)} categories"
          + (f"; out of reach for this hand: {', '.join(summary['out_of_reach'])}" if summary["out_of_reach"] else ""))
    print(f"results: {Path(a.out) / 'results.json'}, results.csv, hold_rates.png")
    return 0


def _zoo_grid(idx: dict) -> int:
    """`zoo list --grid`: which ``ARCH.TAG`` the index has, architectures by scenario (then demo,
    all and any other tag), and the per-scenario ones still missing."""
    from .datagen.clutter import SCENARIOS
    from .models import list_models

    scenarios = [s for s in SCENARIOS if s != "demo"]
    tags = scenarios + ["all", "demo"]
    tags += sorted({n.split(".", 1)[1] for n in idx if "." in n} - set(tags))
    archs = list_models()
    print("| architecture | " + " | ".join(tags) + " |")
    print("|---|" + "---|" * len(tags))
    for arch in archs:
        print(f"| {arch} | " + " | ".join("yes" if f"{arch}.{t}" in idx else "–" for t in tags) + " |")
    missing = [f"{arch}.{s}" for arch in archs for s in scenarios if f"{arch}.{s}" not in idx]
    have = len(archs) * len(scenarios) - len(missing)
    print(f"\nper-scenario checkpoints: {have} of {len(archs) * len(scenarios)}"
          + (f"; missing: {', '.join(missing)}" if missing else ""))
    return 0


def cmd_zoo(a) -> int:
    from .zoo import hub

    if a.grid and a.action != "list":
        raise UsageError(f"--grid goes with zoo list, not zoo {a.action}")
    if a.action == "list":
        idx = hub.load_index()["models"]
        if not idx:
            print(f"the zoo index {hub.index_path()} lists no models yet")
            return 0
        if a.grid:
            return _zoo_grid(idx)
        print("| model | role | params | trained on | held-out | MB | here |")
        print("|---|---|---|---|---|---|---|")
        for name, e in idx.items():
            try:
                hub.resolve(name)
                here = "yes"
            except Exception:
                here = "no (zoo pull)"
            s = e.get("summary", {})
            head = ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in s.items())
            print(f"| {name} | {e['role']} | {e['params']:,} | {e['data']} | {head} | "
                  f"{sum(f['bytes'] for f in e['files'].values()) / 1e6:.2f} | {here} |")
        return 0
    if not a.name:
        raise UsageError(f"zoo {a.action} needs a model name (ARCH.TAG)" + (" and a checkpoint folder" if a.action == "push" else ""))
    if a.action == "info":
        d = hub.resolve(a.name)
        entry = hub.load_index()["models"][a.name]
        print((d / "card.md").read_text() if (d / "card.md").is_file() else json.dumps(entry, indent=2))
        for old in entry.get("superseded", []):  # the weights this name stood for before (zoo push --replace)
            print(f"supersedes weights sha256 {old['weights_sha256']} (trained on {old.get('data') or 'unknown data'})")
        return 0
    if a.action == "pull":
        d = hub.pull(a.name, a.base_url, progress=not a.quiet)
        print(f"{a.name}: verified in {d}")
        return 0
    if a.action == "calibrate":
        if not a.out:
            raise UsageError("zoo calibrate needs --out FOLDER (then `zoo push NAME --checkpoint FOLDER --to DIR` publishes it)")
        from .zoo.calibrate import recalibrate

        cal = recalibrate(a.name, a.out, store=a.store)
        by = ", ".join(f"K={k}: {v['relation_threshold']:.2f} (recall {v['recall']:.3f})" for k, v in cal["by_miss_cost"].items())
        print(f"{a.name}: relation threshold {cal['relation_threshold']:.2f} (most accurate, {cal['samples']} validation pairs); "
              f"per miss cost {by}; written to {a.out}")
        return 0
    if not a.checkpoint or not a.to:
        raise UsageError("zoo push needs --checkpoint FOLDER and --to DIR (e.g. zoo/weights for an embedded default)")
    e = hub.push(a.checkpoint, a.name, a.to, replace=a.replace)
    print(f"{a.name}: {len(e['files'])} files published to {e['url']}; index {hub.index_path()} updated")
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

    g = sub.add_parser("datagen", help="generate versioned datasets: clutters, directions, dynamics, grasps",
                       description="One stage per record kind, each writing <scenario>-<kind>@VERSION into the store: "
                                   "clutters (piles dropped in SAPIEN, observed), directions (every object pulled along q "
                                   "directions in fresh scenes: scores and the support graph), dynamics (pairwise samples "
                                   "with particles, no physics), grasps (floating-gripper rollouts). `all` runs the four; "
                                   "`regenerate` rebuilds a committed dataset and checks it byte for byte. Interrupted runs "
                                   "resume where they stopped.")
    gsub = g.add_subparsers(dest="stage", metavar="STAGE")
    gsub.required = True

    from .common.configs import add_options
    from .datagen.pipeline import GenConfig

    def common(x, shard=True):  # the run's settings; every generator setting comes from GenConfig
        x.add_argument("--version", default="0.1.0", help="dataset version, MAJOR.MINOR.PATCH (default: 0.1.0)")
        x.add_argument("--store", help="dataset store (default: $CLUTTERBENCH_STORE or ~/.cache/clutterbench/datasets)")
        x.add_argument("--workers", type=_positive("workers"), default=1, help="parallel workers (same bytes for any count)")
        x.add_argument("--executor", default="local", choices=["local", "ray"],
                       help="local process pool (default) or Ray (pip install 'clutterbench[ray]'; RAY_ADDRESS for a cluster)")
        if shard:
            add_options(x, GenConfig, ["shard_size"])
        x.add_argument("--quiet", action="store_true", help="no progress bars")
        x.set_defaults(fn=cmd_datagen)

    def clutter_opts(x):
        add_options(x, GenConfig, ["scenario", "train_clutters", "test_clutters", "seed", "num_points", "views",
                                   "depth_noise", "observation", "cells"])

    def dir_opts(x):
        add_options(x, GenConfig, ["directions", "contact_offset", "solver_iterations", "timestep", "pull_hold", "pull_settle"])

    def dyn_opts(x):
        add_options(x, GenConfig, ["particles", "dynamics_format"])

    def grasp_opts(x, zero_ok=False):
        add_options(x, GenConfig, ["gripper"])
        if not zero_ok:
            add_options(x, GenConfig, ["grasps"])
            return
        f = GenConfig.__dataclass_fields__["grasps"]  # `all`: 0 skips the grasps stage, so 0 is allowed here
        x.add_argument("--grasps", type=_nonnegative("grasps"), default=f.default,
                       help=f"{f.metadata['help']}; 0 skips the grasps stage (default: {f.default})")

    x = gsub.add_parser("clutters", help="drop and observe piles -> <scenario>-clutters@VERSION")
    clutter_opts(x)
    common(x)
    for stage, parent, opts, what in (("directions", "clutters", dir_opts, "probe sweeps and support graphs"),
                                      ("dynamics", "directions", dyn_opts, "pairwise dynamics samples"),
                                      ("grasps", "clutters", grasp_opts, "floating-gripper grasp rollouts")):
        x = gsub.add_parser(stage, help=f"{what} -> <scenario>-{stage}@VERSION")
        x.add_argument("--from", dest="source", required=True, metavar="DATASET",
                       help=f"parent dataset, <scenario>-{parent}@VERSION or a directory")
        add_options(x, GenConfig, ["first", "split"], split={"choices": ("train", "test")})
        opts(x)
        common(x)
    x = gsub.add_parser("certify", help="safe retrieval plans on privileged state, replayed live -> <scenario>-certificates@VERSION",
                        description="For each clutter's target, search a safe retrieval plan on the simulator's privileged "
                                    "state: removals verified in fresh scenes, then the plan replayed as a live episode. "
                                    "Certified clutters with a leaf-first plan form the standard track, the rest the hard "
                                    "track. Reads <scenario>-clutters@VERSION and the directions dataset of the same "
                                    "version (or pass the directions dataset).")
    x.add_argument("--from", dest="source", required=True, metavar="DATASET",
                   help="<scenario>-clutters@VERSION (its directions@VERSION beside it) or <scenario>-directions@VERSION")
    add_options(x, GenConfig, ["first", "split", "certify_rollouts"],
                first={"help": "only the first N clutters of each split (default: 0 = all)"},
                split={"choices": ("train", "test"), "help": "only this split (default: every split the directions cover)"})
    common(x)
    x = gsub.add_parser("all", help="every stage in order, all at --version")
    clutter_opts(x)
    dir_opts(x)
    dyn_opts(x)
    grasp_opts(x, zero_ok=True)
    common(x)
    x = gsub.add_parser("regenerate", help="rebuild a committed dataset from its manifest and compare byte for byte")
    x.add_argument("ref", help="NAME@VERSION (its parents must be in the store; regenerate them first)")
    x.add_argument("--manifest", help="manifest to rebuild (default: the one committed in this repository)")
    common(x, shard=False)

    d = sub.add_parser("data", help="list, inspect, verify, download, serve and commit datasets",
                       description="list: committed datasets and what the store holds; info: summary, shards and a markdown "
                                   "datasheet; verify: every shard's size and sha256 against the manifest; download: fetch "
                                   "shards from a remote store (resumable, every sha256 checked); serve: share a store over "
                                   "HTTP; commit: copy a dataset's manifest into this repository's registry.")
    d.add_argument("action", choices=["list", "info", "verify", "download", "serve", "commit"])
    d.add_argument("ref", nargs="?", help="dataset NAME@VERSION (or, for info/verify, a dataset directory)")
    d.add_argument("--store", help="dataset store (default: $CLUTTERBENCH_STORE or ~/.cache/clutterbench/datasets)")
    d.add_argument("--out", help="info: where to write the datasheet (default: <dataset>/datasheet.md)")
    d.add_argument("--from", dest="base_url", metavar="URL", help="download: remote store base URL (default: $CLUTTERBENCH_REMOTE)")
    d.add_argument("--verify", action="store_true", help="list: check every shard of the datasets in the store")
    d.add_argument("--host", default="127.0.0.1", help="serve: address to bind (default: 127.0.0.1)")
    d.add_argument("--port", type=_nonnegative("port"), default=8765, help="serve: port (default: 8765; 0 picks a free one)")
    d.add_argument("--quiet", action="store_true", help="no progress bars")
    d.set_defaults(fn=cmd_data)

    from .models import list_models

    t = sub.add_parser("train", help="train a registered model on a dataset into a checkpoint folder",
                       description=f"Train a model from the registry. Architectures: {', '.join(list_models())}. "
                                   "Validates every epoch on a held-back share of the training clutters and keeps the best "
                                   "epoch; --resume continues an interrupted run. Distributed: torchrun --nproc_per_node N "
                                   "-m clutterbench.cli train ... (gloo on CPU).")
    t.add_argument("arch", help="architecture name (see `clutterbench train --help`)")
    t.add_argument("--data", required=True, help="dataset NAME@VERSION or a directory, of the kind the architecture's "
                   "role trains on: <s>-dynamics (ldp-*, allpairs), <s>-directions (rd-gnn, direction-cvae, "
                   "safepicking), <s>-grasps (affordance); several NAME@VERSION joined by commas train one model on "
                   "their union (a cross-scenario <arch>.all)")
    t.add_argument("--store", help="dataset store (default: $CLUTTERBENCH_STORE or ~/.cache/clutterbench/datasets)")
    t.add_argument("--out", required=True, help="checkpoint folder to write (config.json, model.safetensors, metrics.json)")
    from .zoo.train import TrainConfig

    add_options(t, TrainConfig)  # every training setting, default and check from the dataclass
    t.add_argument("--resume", action="store_true", help="continue the interrupted run in <out>.train/last")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="model config override (repeatable)")
    t.add_argument("--force", action="store_true", help="replace an existing checkpoint folder")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(fn=cmd_train)

    from .eval.methods import METHODS, PAPER_METHODS

    e = sub.add_parser("eval", help="run retrieval episodes for several methods and compare them",
                       description="Runs every method through the same episode runner on the test clutters of "
                                   "<scenario>-directions datasets and prints the paper's metrics per scenario. Methods: "
                                   + "; ".join(f"{k}: {v.doc.rstrip('.')}" for k, v in METHODS.items()),
                       epilog="Checkpoints: for each architecture a method needs, --checkpoint ARCH=REF, else "
                              "ARCH.<--zoo-tag>, else ARCH.<scenario> when the zoo has it, else ARCH.all when trained on that scenario too, else ARCH.demo, else the zoo's first ARCH.*. "
                              "An existing --out is resumed: finished episodes are read back, not rerun.")
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenarios", help="comma-separated scenarios; episodes come from <scenario>-directions@--version")
    src.add_argument("--data", help="one directions dataset, NAME@VERSION or a directory")
    src.add_argument("--spec", help="a user-written clutter spec JSON (docs/clutter-spec.md); needs --target")
    e.add_argument("--allow-move", action="store_true",
                   help=f"with --spec: accept poses that settling moves more than {SETTLE_TOLERANCE[0] * 100:.0f} cm / "
                        f"{SETTLE_TOLERANCE[1]:.0f} deg")
    e.add_argument("--target", type=_nonnegative("target"), help="with --spec: the object id to retrieve")
    e.add_argument("--version", default="0.1.0", help="dataset version for --scenarios (default: 0.1.0)")
    e.add_argument("--store", help="dataset store (default: $CLUTTERBENCH_STORE or ~/.cache/clutterbench/datasets)")
    e.add_argument("--methods", default=",".join(PAPER_METHODS),
                   help=f"comma-separated method names (default: {','.join(PAPER_METHODS)})")
    e.add_argument("--checkpoint", action="append", default=[], metavar="ARCH=REF",
                   help="checkpoint for an architecture: a folder or a zoo name (repeatable)")
    e.add_argument("--zoo-tag", help="use ARCH.TAG from the zoo for every architecture")
    e.add_argument("--out", required=True, help="run folder (config.json, episodes/, recordings/, results.*, plots/)")
    from .datagen.episode import EpisodeConfig
    from .eval.runner import ChecksConfig, EvalConfig
    from .eval.solver import SolverConfig

    # every setting's default, help and check come from its config dataclass
    add_options(e, EvalConfig, ["episodes", "track"])
    add_options(e, EpisodeConfig, ["max_steps", "execution"])
    e.add_argument("--no-affordance", action="store_true", help="gripper execution with the top-down heuristic grasp")
    from .datagen.gripper import GRASPS, GRIPPER

    e.add_argument("--gripper", type=int, choices=tuple(GRASPS), default=GRIPPER,
                   help="gripper execution: the hand and grasp execution (datagen/gripper.py GRASPS; 6: gripper 5 with "
                        "off-centre pile candidates and half a thin object's width as its least grip, 5: the compact "
                        "palm, 4: gripper 3 with a guarded approach, 3: the 20 cm stroke, 2: the 14 cm one) "
                        "(default: %(default)s)")
    add_options(e, EpisodeConfig, ["observation"])
    add_options(e, ChecksConfig)
    add_options(e, SolverConfig, ["relation_threshold", "miss_cost"])
    add_options(e, EvalConfig, ["workers", "executor"])
    e.add_argument("--no-rerun", action="store_true", help="do not write .rrd recordings")
    e.add_argument("--quiet", action="store_true", help="no progress bars")
    e.set_defaults(fn=cmd_eval)

    r = sub.add_parser("report", help="tables with 95%% CIs and paired tests from an eval run (finished or partial)",
                       description="Read the episode records of an eval run folder and write report.md, report.csv, "
                                   "report.json and report-plots/: every metric with its 95% bootstrap CI over episodes, "
                                   "and ours against every other method on the same episodes (paired bootstrap, McNemar's "
                                   "exact test for success). Split by certificate track when the episodes carry one.")
    r.add_argument("run", help="a `clutterbench eval` run folder")
    from .eval.report import ReportConfig

    add_options(r, ReportConfig, ["paper", "failures", "track"])
    r.add_argument("--out", help="where to write the report (default: the run folder)")
    add_options(r, ReportConfig, ["seed", "reference", "against"])
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.set_defaults(fn=cmd_report)

    v = sub.add_parser("view", help="open an episode recording (.rrd) in the rerun viewer")
    v.add_argument("recording", help="path to a .rrd file written by `clutterbench eval`")
    v.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 instead of a native window; prints the address that opens the recording")
    v.add_argument("--port", type=_port("port"), default=9090, help="web viewer (HTTP) port (default: 9090)")
    v.add_argument("--data-port", type=_port("data port"), default=9876,
                   help="port of the recording stream the page connects to (default: 9876)")
    v.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    v.set_defaults(fn=cmd_view)

    s = sub.add_parser("scene", help="check and settle a hand-written clutter spec (JSON)",
                       description="Validate a clutter spec (docs/clutter-spec.md), settle it in SAPIEN to the poses at "
                                   "which a rebuilt scene stays still, and print how far each object moved.")
    s.add_argument("spec", help="clutter spec JSON file")
    s.add_argument("--out", help="write the settled spec here")
    s.add_argument("--allow-move", action="store_true",
                   help=f"accept a spec that settling moves more than {SETTLE_TOLERANCE[0] * 100:.0f} cm / {SETTLE_TOLERANCE[1]:.0f} deg")
    s.set_defaults(fn=cmd_scene)

    from .eval.testbed import TestbedConfig

    tb = sub.add_parser("testbed", help="the gripper alone: every category grasped, lifted and retrieved; hold rates",
                        description="Every object category alone on the table (--objects sizes and resting poses each): "
                                    "the analytic planner's grasps (top-down across the narrowest axis, side grasps for "
                                    "standing objects), each lifted 20 cm and retrieved 30 cm along every tilted and "
                                    "horizontal probe direction. Prints the hold rate per category with 95% CIs and "
                                    "writes results.json, results.csv and hold_rates.png into --out (resumable).")
    add_options(tb, TestbedConfig, ["objects", "seed", "categories", "gripper", "hand"])
    tb.add_argument("--out", default="runs/testbed", help="output folder (default: runs/testbed)")
    tb.add_argument("--workers", type=_positive("workers"), default=1, help="processes (default: 1)")
    tb.add_argument("--quiet", action="store_true", help="no progress bar")
    tb.set_defaults(fn=cmd_testbed)

    z = sub.add_parser("zoo", help="list, inspect, pull and publish trained checkpoints",
                       description="The zoo index (zoo/index.json) lists trained checkpoints ARCH.TAG with the sha256 of every "
                                   "file. list: every model and whether it is here; info: its model card; pull: fetch it into the "
                                   "cache ($CLUTTERBENCH_ZOO or ~/.cache/clutterbench/zoo), verifying every file; push: publish a "
                                   "checkpoint folder to a directory and write its index entry; calibrate: fit a relation model's "
                                   "thresholds per miss cost again on its own validation clutters, into --out (weights unchanged; "
                                   "then push that folder under the same name). Anything that takes a checkpoint "
                                   "folder (eval --checkpoint) also takes a zoo name.")
    z.add_argument("action", choices=["list", "info", "pull", "push", "calibrate"])
    z.add_argument("name", nargs="?", help="zoo model name, ARCH.TAG")
    z.add_argument("--from", dest="base_url", metavar="URL", help="pull: base URL other than the index's")
    z.add_argument("--checkpoint", help="push: the checkpoint folder to publish")
    z.add_argument("--to", help="push: destination directory (inside this repository: an embedded default, at most 5 MB)")
    z.add_argument("--replace", action="store_true",
                   help="push: publish other weights under a name the index already has (the entry records the old "
                        "weights' sha256 as superseded); without it such a push is refused")
    z.add_argument("--out", help="calibrate: the folder to write the recalibrated checkpoint to")
    z.add_argument("--store", default=None, help="calibrate: the dataset store holding the checkpoint's training data")
    z.add_argument("--grid", action="store_true",
                   help="list: which ARCH.TAG the zoo has, architectures by scenario, and the per-scenario ones missing")
    z.add_argument("--quiet", action="store_true", help="no progress bars")
    z.set_defaults(fn=cmd_zoo)

    m = sub.add_parser("demo", help="the main job on the embedded default: datagen -> train -> eval, prints the table")
    m.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    m.add_argument("--fresh", action="store_true", help="delete --out first instead of reusing finished stages")
    m.add_argument("--quiet", action="store_true", help="no progress bars")
    m.set_defaults(fn=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    import signal

    if hasattr(signal, "SIGPIPE") and argv is None:  # `clutterbench data info X | head` ends quietly
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.fn(a)
    except (UsageError, ValueError, KeyError, FileNotFoundError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"clutterbench {a.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception as e:  # dataset/checkpoint errors carry their own fix
        from .common.executors import WorkerDied
        from .datasets.manifest import DatasetError
        from .zoo.checkpoint import CheckpointError

        if isinstance(e, WorkerDied):
            print(f"clutterbench {a.command}: error: {e}", file=sys.stderr)
            return 1

        if isinstance(e, (DatasetError, CheckpointError)):
            print(f"clutterbench {a.command}: error: {e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
