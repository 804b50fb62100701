"""Episode runner and comparative evaluation: every method through the same loop
observe -> plan -> act -> measure, per-episode JSON records, an aggregate table and .rrd logs."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..datagen.clutter import ClutterSpec
from ..datasets.loaders import load_episodes
from ..datasets.manifest import write_json_atomic
from ..datasets.registry import open_dataset
from .env import EpisodeConfig, RetrievalEnv
from .methods import Policy, create_method


def run_episode(policy: Policy, spec: ClutterSpec, target: int, cfg: EpisodeConfig = EpisodeConfig(), seed: int = 0,
                recorder=None, episode: str = "") -> dict:
    """Run one retrieval episode; returns its JSON record (with seeds, so it can be replayed)."""
    t0 = time.perf_counter()
    env = RetrievalEnv(spec, target, cfg, seed)
    policy.reset(env)
    plan_s = 0.0
    steps = []
    while not env.done:
        obs = env.observe()
        t = time.perf_counter()
        action = policy.act(obs)
        plan_s += time.perf_counter() - t
        res = env.step(action)
        steps.append({**res.to_json(), "log": action.info.get("log", [action.info.get("reason", "")])})
        if recorder is not None:
            recorder.step(len(steps) - 1, obs, action, action.info.get("graph"), res, action.info.get("log"))
    record = {
        "episode": episode, "method": policy.name, "seed": seed, "clutter_seed": spec.seed, "target": target,
        "n_objects": env.n, "success": bool(env.success), "target_retrieved": bool(not env.present[target]),
        "steps": len(steps), "displacement_cm": float(sum(s["displacement_cm"] for s in steps)),
        "moved_objects": sorted({m for s in steps for m in s["moved"]}), "queries": int(policy.queries),
        "time_s": {"total": time.perf_counter() - t0, "observe": env.timing["observe"], "plan": plan_s, "act": env.timing["act"]},
        "step_records": steps, "episode_config": _cfg_json(cfg),
    }
    if recorder is not None:
        recorder.close(f"{policy.name}: success={record['success']} steps={record['steps']} "
                       f"displacement={record['displacement_cm']:.2f} cm")
    return record


def _cfg_json(cfg: EpisodeConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def aggregate(records: list[dict], methods: list[str]) -> dict:
    """Per-method metrics (DESIGN.md §5). Steps are averaged over the episodes every method solved."""
    by = {m: {r["episode"]: r for r in records if r["method"] == m} for m in methods}
    episodes = sorted({r["episode"] for r in records})
    common = [e for e in episodes if all(e in by[m] and by[m][e]["success"] for m in methods)]
    out = {}
    for m in methods:
        rs = [by[m][e] for e in episodes if e in by[m]]
        succ = np.array([r["success"] for r in rs], float)
        disp = np.array([r["displacement_cm"] for r in rs], float)
        steps = np.array([by[m][e]["steps"] for e in common], float)
        out[m] = {
            "episodes": len(rs),
            "success_rate": float(succ.mean()) if len(rs) else float("nan"),
            "success_std": float(succ.std()) if len(rs) else float("nan"),
            "displacement_cm": float(disp.mean()) if len(rs) else float("nan"),
            "displacement_std": float(disp.std()) if len(rs) else float("nan"),
            "steps_common": float(steps.mean()) if len(steps) else float("nan"),
            "steps_common_std": float(steps.std()) if len(steps) else float("nan"),
            "common_episodes": len(common),
            "queries": float(np.mean([r["queries"] for r in rs])) if rs else float("nan"),
            "time_s": float(np.mean([r["time_s"]["total"] for r in rs])) if rs else float("nan"),
        }
    return out


def markdown_table(agg: dict) -> str:
    rows = ["| method | episodes | success rate | displacement (cm) | steps (common) | queries | time/episode (s) |",
            "|---|---|---|---|---|---|---|"]
    for m, a in agg.items():
        rows.append(f"| {m} | {a['episodes']} | {a['success_rate']:.2f} ± {a['success_std']:.2f} | "
                    f"{a['displacement_cm']:.2f} ± {a['displacement_std']:.2f} | "
                    f"{a['steps_common']:.2f} ± {a['steps_common_std']:.2f} (n={a['common_episodes']}) | "
                    f"{a['queries']:.1f} | {a['time_s']:.2f} |")
    return "\n".join(rows)


def evaluate(data, methods: list[str], out: str | Path, episodes: int | None = None,
             checkpoints: dict | None = None, cfg: EpisodeConfig = EpisodeConfig(), rerun: bool = True,
             progress: bool = True, split: str = "test", store: str | Path | None = None) -> dict:
    """Run every method on the first ``episodes`` clutters of ``split`` of a directions dataset
    (``NAME@VERSION``, a directory, or an opened Dataset; targets come from its graphs); writes ``out``:

    ``config.json`` (resolved), ``episodes/<method>/<episode>.json``, ``recordings/<method>/<episode>.rrd``,
    ``results.json`` and ``results.md``. Episodes already recorded are not run again (resume).
    """
    out = Path(out)
    ds = data if not isinstance(data, (str, Path)) else open_dataset(data, store=store)
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    policies = {m: create_method(m, checkpoints) for m in methods}  # bad names fail before any work
    clutters = load_episodes(ds, split, store=store)
    if not clutters:
        raise ValueError(f"dataset {ds.ref} has no {split!r} clutters to evaluate on")
    clutters = clutters[: episodes or len(clutters)]
    out.mkdir(parents=True, exist_ok=True)
    resolved = {"data": ds.ref, "manifest_sha256": ds.manifest_sha256, "dataset": ds.name,
                "split": split, "methods": methods, "episodes": len(clutters), "episode_config": _cfg_json(cfg),
                "checkpoints": {k: getattr(v, "checkpoint_config", {}).get("training", {}).get("data", "") for k, v in (checkpoints or {}).items()}}
    write_json_atomic(out / "config.json", resolved)

    from tqdm import tqdm

    records = []
    bar = tqdm(total=len(clutters) * len(methods), desc="eval", unit="episode", disable=not progress, file=sys.stderr)
    for c in clutters:
        meta = c["json"]
        target = int(c["graph"]["json"]["target"])
        spec = ClutterSpec.from_json(meta["clutter"])
        ep = c["__key__"]
        for m, policy in policies.items():
            path = out / "episodes" / m / f"{ep}.json"
            if path.is_file():
                records.append(json.loads(path.read_text()))
            else:
                rec = None
                if rerun:
                    from .rerun_log import EpisodeRecorder

                    rec = EpisodeRecorder(out / "recordings" / m / f"{ep}.rrd", f"{m}-{ep}", len(spec.objects), target,
                                          [o.category for o in spec.objects])
                r = run_episode(policy, spec, target, cfg, seed=spec.seed, recorder=rec, episode=ep)
                path.parent.mkdir(parents=True, exist_ok=True)
                write_json_atomic(path, r)
                records.append(r)
            bar.update(1)
    bar.close()
    agg = aggregate(records, methods)
    table = markdown_table(agg)
    write_json_atomic(out / "results.json", {"config": resolved, "metrics": agg})
    (out / "results.md").write_text(table + "\n")
    return {"metrics": agg, "table": table, "records": records}
