"""Episode runner and comparative evaluation.

Every method goes through the same loop ``observe -> plan -> act -> measure``. Per episode the
runner writes a JSON record (seeds included, so the episode replays) and a rerun recording; per
run it writes the resolved config, per-method metrics (DESIGN.md §5) as JSON, markdown and CSV,
and bar charts. Finished episodes are kept: an interrupted run resumes where it stopped.

Besides success, displacement and steps, two measurements score the predictors on the states the
episode actually visits, against the simulator (probes on a copy of the current state):

- relation prediction success: the share of the method's relation predictions ("retrieving i
  along d moves j") made in a step that the simulator agrees with (at most
  ``ChecksConfig.relation_sources`` source objects per step are probed, chosen by the seed);
- direction success: the chosen direction's disturbance is within ``DIRECTION_TOLERANCE`` of the
  best of ``ChecksConfig.direction_q`` hemisphere directions (the training metric, on live states).

Probes for measurement are timed separately and not part of a method's wall time.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..datagen.certify import TRACKS
from ..datagen.clutter import ClutterSpec
from ..common.directions import DIRECTION_TOLERANCE, hemisphere_directions
from ..datagen.probe import direction_rank, probe
from ..datasets.loaders import load_episodes
from ..datasets.manifest import write_bytes_atomic, write_json_atomic, write_text_atomic
from ..datasets.registry import open_dataset
from ..datagen.episode import EpisodeConfig, RetrievalEnv
from ..datagen.sim import TIMESTEP
from ..common.configs import check_options, nonnegative_int, optional, option, positive_int
from ..common.executors import EXECUTORS
from .methods import METHODS, Policy, create_method, method_needs, method_solver, unused_settings
from .solver import SolverConfig


@dataclasses.dataclass(frozen=True)
class ChecksConfig:
    """Measurement probes per step (0 turns a check off)."""

    relation_sources: int = option(4, "source objects probed per step to score relation predictions (0: off)",
                                   check=nonnegative_int)
    direction_q: int = option(9, "hemisphere directions probed per step to score the chosen direction (0: off)",
                              check=nonnegative_int)

    def __post_init__(self) -> None:
        check_options(self)


TRACK_CHOICES = ("all", *TRACKS)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Everything an evaluation takes besides what it evaluates (data, methods, checkpoints, run folder).

    ``episode``, ``checks`` and ``solver`` say what the episodes do: they are every record's inputs, so a
    resumed run with other values refuses the records it finds. The rest says how the run goes and
    changes no record (``with_affordance``: in gripper execution, plan grasps with the affordance
    checkpoint rather than the top-down heuristic; it is recorded as the run's grasp planner).
    """

    episode: EpisodeConfig = dataclasses.field(default_factory=EpisodeConfig)
    checks: ChecksConfig = dataclasses.field(default_factory=ChecksConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    episodes: int | None = option(None, "test clutters per scenario", check=optional(positive_int), default_text="all")
    track: str = option("all", "standard: certified clutters with a leaf-first plan; hard: the rest (needs "
                        "<scenario>-certificates made from the dataset for episodes that start as these do: the newest "
                        "in the store is used); all: every clutter", choices=TRACK_CHOICES)
    split: str = "test"
    store: str | None = None
    workers: int = option(1, "parallel episode workers", check=positive_int)
    executor: str = option("local", "local process pool or Ray (RAY_ADDRESS for a cluster)", choices=EXECUTORS)
    with_affordance: bool = True
    rerun: bool = True
    progress: bool = True
    plots: bool = True

    def __post_init__(self) -> None:
        check_options(self)


class ProbeCache:
    """The measurement checks of the episodes on one clutter: what to probe per step (``checks``) and
    the probe results already run, keyed by the exact physical state, so methods that visit the same
    state (every method's first step) share the measurement rollouts."""

    def __init__(self, checks: ChecksConfig | None = None):
        self.checks = checks if checks is not None else ChecksConfig()
        self.data: dict[tuple, object] = {}
        self.rollouts = 0

    def __call__(self, env: RetrievalEnv, i: int, d: np.ndarray):
        key = env.probe_key(i, d)
        if key not in self.data:
            self.data[key] = probe(env.geoms, env.poses(), int(i), np.asarray(d, float), env.present, env.cfg.pull)
            self.rollouts += 1
        return self.data[key]


def check_relations(env: RetrievalEnv, policy: Policy, cache: ProbeCache, step: int) -> list[int]:
    """[correct, checked] for the relations the policy predicted in this step."""
    checks = cache.checks
    rel = getattr(policy, "relations", [])
    if not rel or checks.relation_sources <= 0:
        return [0, 0]
    if policy.exact_relations:
        return [len(rel), len(rel)]
    sources = {}
    for i, _, d, _ in rel:
        sources.setdefault((int(i), np.asarray(d, float).round(9).tobytes()), np.asarray(d, float))
    keys = sorted(sources)
    if len(keys) > checks.relation_sources:
        rng = np.random.default_rng([env.seed, step, 7])
        keys = [keys[k] for k in sorted(rng.choice(len(keys), checks.relation_sources, replace=False))]
    keep = set(keys)
    th = env.cfg.thresholds
    truth = {}
    for k in keys:
        r = cache(env, k[0], sources[k])
        truth[k] = th.moved(r.translation, r.rotation)
    correct = total = 0
    for i, j, d, pred in rel:
        k = (int(i), np.asarray(d, float).round(9).tobytes())
        if k in keep:
            total += 1
            correct += int(bool(truth[k][j]) == bool(pred))
    return [correct, total]


def check_direction(env: RetrievalEnv, obj: int, d: np.ndarray, cache: ProbeCache) -> dict | None:
    """Is the chosen direction as good as the best probed one on the current state? It must move no
    more objects, and its disturbance (-log score) must be within ``DIRECTION_TOLERANCE`` of the best's
    (the ground truth's order: fewest objects moved, then the least disturbance)."""
    checks = cache.checks
    if checks.direction_q <= 0:
        return None
    th = env.cfg.thresholds

    def rank(v):
        r = cache(env, obj, v)
        count, dist = direction_rank(r.translation, r.rotation, th)
        return int(count), float(dist)

    chosen = rank(np.asarray(d, float) / np.linalg.norm(d))
    probed = [rank(v) for v in hemisphere_directions(checks.direction_q)]
    best = min(probed + [chosen])
    ok = chosen[0] == best[0] and chosen[1] <= best[1] + DIRECTION_TOLERANCE
    # every probed direction's [objects moved, disturbance], in hemisphere_directions order (up first):
    # what another direction would have done on this very state, for analyses after the run
    return {"ok": bool(ok), "chosen": chosen[1], "best": best[1], "chosen_moved": chosen[0], "best_moved": best[0],
            "probed": [[c, dist] for c, dist in probed]}


def run_episode(policy: Policy, spec: ClutterSpec, target: int, cfg: EpisodeConfig = EpisodeConfig(), seed: int = 0,
                recorder=None, episode: str = "", grasps=None, checks: ChecksConfig | ProbeCache | None = None) -> dict:
    """Run one retrieval episode; returns its JSON record (with seeds, so it can be replayed).

    ``grasps``: a grasp planner (:mod:`clutterbench.eval.grasping`) for ``gripper`` execution; ``checks``:
    the measurement probes per step, a :class:`ChecksConfig` or a :class:`ProbeCache` shared with the other
    methods' episodes on this clutter."""
    if cfg.execution == "gripper" and grasps is None:
        from .grasping import TopGrasp

        grasps = TopGrasp(cfg.grasp)
    cache = checks if isinstance(checks, ProbeCache) else ProbeCache(checks)
    t0 = time.perf_counter()
    env = RetrievalEnv(spec, target, cfg, seed)
    setup_s = time.perf_counter() - t0
    policy.reset(env)
    plan_s = check_s = 0.0
    steps = []
    failed_grasps: dict[int, int] = {}  # object -> its failed grasps so far: a retry takes the planner's next candidate
    while not env.done:
        obs = env.observe()
        t = time.perf_counter()
        action = policy.act(obs)
        if cfg.execution == "gripper" and action.grasp is None:
            attempt = failed_grasps.get(int(action.obj), 0)
            try:
                action.grasp = grasps.plan(obs, action.obj, seed * 1000 + len(steps), attempt=attempt)
            except ValueError as e:  # nothing observed to grasp: the step fails, the episode goes on
                action.info.setdefault("log", []).append(f"no grasp: {e}")
            if attempt:
                action.info.setdefault("log", []).append(f"grasp attempt {attempt + 1} on object {action.obj}: the planner's next candidate")
        plan_s += time.perf_counter() - t
        t = time.perf_counter()
        rel = check_relations(env, policy, cache, len(steps))
        dcheck = check_direction(env, action.obj, action.direction, cache)
        # what the view offered as neighbours of the retrieved object (failure attribution)
        neighbours = np.flatnonzero(env.adjacency(obs)[action.obj]).tolist()
        visible = [int(k) for k in obs.visible()]  # objects with any point in this view
        check_s += time.perf_counter() - t
        if cfg.execution == "gripper" and action.grasp is None:
            env.steps.append(_failed_step(env, action))
            res = env.steps[-1]
        else:
            res = env.step(action)
        if cfg.execution == "gripper" and not res.retrieved:
            failed_grasps[int(action.obj)] = failed_grasps.get(int(action.obj), 0) + 1
        step = {**res.to_json(), "log": action.info.get("log", []), "relations": rel, "direction_check": dcheck,
                "graph": action.info.get("graph"), "neighbours": neighbours, "visible": visible}
        if getattr(policy, "asked", None):  # [i, j, P(moved)] of every relation the dynamics was asked about (oracle: 0 or 1)
            step["asked"] = [[i, j, round(pk, 4)] for i, j, pk in policy.asked]
        steps.append(step)
        if recorder is not None:
            recorder.step(len(steps) - 1, obs, action, action.info.get("graph"), res, action.info.get("log"))
    rel_c = sum(s["relations"][0] for s in steps)
    rel_n = sum(s["relations"][1] for s in steps)
    dirs = [s["direction_check"]["ok"] for s in steps if s["direction_check"] is not None]
    record = {
        "episode": episode, "method": policy.name, "seed": seed, "clutter_seed": spec.seed, "target": target,
        "n_objects": env.n, "categories": [o.category for o in spec.objects], "success": bool(env.success), "target_retrieved": bool(env.target_retrieved),
        "steps": len(steps), "displacement_cm": float(sum(s["displacement_cm"] for s in steps)),
        "moved_objects": sorted({m for s in steps for m in s["moved"]}),
        "fell_objects": sorted({m for s in steps for m in s.get("fell", [])}), "queries": int(policy.queries),
        "relation_success": rel_c / rel_n if rel_n else None, "relations_checked": rel_n,
        "direction_success": float(np.mean(dirs)) if dirs else None,
        "grasp_failures": sum(1 for s in steps if not s["retrieved"]) if cfg.execution == "gripper" else None,
        "probe_rollouts": env.probe_rollouts,  # the oracle's own what-if rollouts (the checks' are apart)
        "time_s": {"total": setup_s + env.timing["observe"] + plan_s + env.timing["act"], "setup": setup_s,
                   "observe": env.timing["observe"], "plan": plan_s, "act": env.timing["act"], "checks": check_s},
        "step_records": steps, "episode_config": _cfg_json(cfg), "checks": dataclasses.asdict(cache.checks),
        "grasp_planner": getattr(grasps, "name", None),
    }
    record["failure"] = failure_reason(record)
    if recorder is not None:
        recorder.final(env.observe())  # after the record: the extra observation is not timed
        recorder.close(f"{policy.name}: success={record['success']} steps={record['steps']} "
                       f"displacement={record['displacement_cm']:.2f} cm" + (f"; {record['failure']}" if record["failure"] else ""))
    return record


def failure_reason(record: dict) -> str | None:
    """Why an episode failed, in one sentence (None when it succeeded): the first step that moved
    another object, a grasp that did not hold, or the step limit."""
    if record["success"]:
        return None
    for k, s in enumerate(record["step_records"]):
        if s["moved"]:
            return (f"step {k + 1} (object {s['obj']} along {np.round(s['direction'], 2).tolist()}) moved object(s) "
                    f"{', '.join(map(str, s['moved']))}")
        if not s.get("retrieved", True):
            return f"step {k + 1}: object {s['obj']} was not retrieved ({(s.get('grasp') or {}).get('reason', 'no grasp')})"
    return f"the target was still in the pile after {record['steps']} steps (the step limit)"


def _error_record(method: str, job: EpisodeJob, spec: ClutterSpec, error: str) -> dict:
    """A failed episode whose method raised: the same fields as :func:`run_episode`'s, plus the traceback."""
    return {"episode": job.episode, "method": method, "seed": spec.seed, "clutter_seed": spec.seed, "target": job.target,
            "n_objects": len(spec.objects), "categories": [o.category for o in spec.objects], "success": False, "target_retrieved": False, "steps": 0, "displacement_cm": 0.0,
            "moved_objects": [], "fell_objects": [], "queries": 0, "relation_success": None, "relations_checked": 0,
            "direction_success": None, "grasp_failures": None, "probe_rollouts": 0,
            "time_s": {"total": 0.0, "setup": 0.0, "observe": 0.0, "plan": 0.0, "act": 0.0, "checks": 0.0},
            "step_records": [], "episode_config": _cfg_json(job.cfg), "checks": dataclasses.asdict(job.checks),
            "grasp_planner": None, "error": error, "failure": f"the method raised {error.strip().splitlines()[-1]}"}


def _failed_step(env: RetrievalEnv, action):
    from ..datagen.episode import StepResult

    nan = [None] * env.n
    d = np.asarray(action.direction, float)
    return StepResult(int(action.obj), (d / np.linalg.norm(d)).tolist(), nan, nan, [], 0.0, False,
                      {"success": False, "reason": "no grasp planned"})


def _cfg_json(cfg) -> dict:
    """An episode config as JSON; the default physics of its pulls is not named (what records made
    before the setting existed hold, so their runs resume), nor the grasp of a kinematic episode,
    which grasps nothing."""
    return _episode_config(json.loads(json.dumps(dataclasses.asdict(cfg))))


def _episode_config(d: dict) -> dict:
    """:func:`_cfg_json`'s rules on an episode config already in JSON (as older records hold it)."""
    from ..datagen.sim import PHYSX_DEFAULTS, PhysicsConfig

    default = PHYSX_DEFAULTS.to_json()

    def strip(v):  # physics as its to_json (no time step at 1/240 s), and none at all where it is the default
        if isinstance(v, dict):
            v = {k: PhysicsConfig(**x).to_json() if k == "physics" else x for k, x in v.items()}
            return {k: strip(x) for k, x in v.items() if not (k == "physics" and x == default)}
        return v

    d = strip(d)
    if d.get("execution") == "kinematic":
        d.pop("grasp", None)
    elif isinstance(d.get("grasp"), dict):  # grasp settings added since, at the value older records were made with
        d["grasp"] = {k: v for k, v in d["grasp"].items() if not (k in GRASP_ADDED and v == GRASP_ADDED[k])}
    return d


# grasp settings added since gripper records were first written -> the value those records were made with
GRASP_ADDED = {"min_grip_share": 0.0, "offcentre": []}


# ----------------------------------------------------------------------------- aggregation

METRICS = [  # key in aggregate(), column title, digits
    ("success_rate", "success rate", 2), ("displacement_cm", "displacement (cm)", 2),
    ("steps_common", "steps (common)", 2), ("steps_solved", "steps (own successes)", 2), ("relation_success", "relation success", 2),
    ("direction_success", "direction success", 2), ("grasp_failures", "grasp failures", 2),
    ("queries", "queries", 1), ("time_s", "time/episode (s)", 2),
]


def _ms(values) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None], float)
    return (float(v.mean()), float(v.std())) if len(v) else (float("nan"), float("nan"))


def aggregate(records: list[dict], methods: list[str]) -> dict:
    """Per-method metrics (DESIGN.md §5), mean and std over episodes. Steps are averaged over the
    episodes every compared method solved ("same successful cases"); the bounds (oracle, naive) and
    diagnostics are references, not compared, unless nothing else is in the run."""
    from .methods import METHODS

    by = {m: {r["episode"]: r for r in records if r["method"] == m} for m in methods}
    episodes = sorted({r["episode"] for r in records})
    compared = [m for m in methods if m not in METHODS or METHODS[m].group not in ("bound", "diagnostic")] or methods
    common = [e for e in episodes if all(e in by[m] and by[m][e]["success"] for m in compared)]
    out = {}
    for m in methods:
        rs = [by[m][e] for e in episodes if e in by[m]]
        # a reference (bound) counts only the common episodes it solved too
        mine = [e for e in common if m in compared or (e in by[m] and by[m][e]["success"])]
        solved = [r for r in rs if r["success"]]
        a = {"episodes": len(rs), "common_episodes": len(mine), "solved_episodes": len(solved)}
        for key, values in (("success_rate", [float(r["success"]) for r in rs]),
                            ("displacement_cm", [r["displacement_cm"] for r in rs]),
                            ("steps_common", [by[m][e]["steps"] for e in mine]),
                            ("steps_solved", [r["steps"] for r in solved]),
                            ("relation_success", [r.get("relation_success") for r in rs]),
                            ("direction_success", [r.get("direction_success") for r in rs]),
                            ("grasp_failures", [r.get("grasp_failures") for r in rs]),
                            ("queries", [r["queries"] for r in rs]),
                            ("time_s", [r["time_s"]["total"] for r in rs])):
            a[key], a[_std_key(key)] = _ms(values)
        for part in ("observe", "plan", "act", "checks"):
            a[f"time_{part}_s"] = _ms([r["time_s"].get(part, 0.0) for r in rs])[0]
        a["pairs_possible"] = _ms([pairs_possible(r) for r in rs])[0]
        out[m] = a
    return out


def pairs_possible(r: dict) -> float:
    """All-pairs queries the episode's observations would need: sum over steps of m(m-1) for the m
    objects present at the step."""
    n, gone, total = r["n_objects"], 0, 0
    for s in r["step_records"]:
        m = n - gone
        total += m * (m - 1)
        gone += int(s.get("retrieved", True)) + len(s.get("fell", []))
    return float(total)


def _std_key(key: str) -> str:
    return "success_std" if key == "success_rate" else key + "_std"


def markdown_table(agg: dict) -> str:
    rows = ["| method | episodes | " + " | ".join(t for _, t, _ in METRICS) + " |",
            "|---|---|" + "---|" * len(METRICS)]
    for m, a in agg.items():
        cells = []
        for key, _, dig in METRICS:
            mean, std = a[key], a[_std_key(key)]
            cell = "–" if not np.isfinite(mean) else f"{mean:.{dig}f} ± {std:.{dig}f}"
            if key in ("steps_common", "steps_solved") and np.isfinite(mean):
                cell += f" (n={a['common_episodes' if key == 'steps_common' else 'solved_episodes']})"
            cells.append(cell)
        rows.append(f"| {m} | {a['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


# results.csv: one column per quantity, the unit in the name (cm, s; rates are fractions in [0, 1],
# steps and queries counts), each mean followed by its standard deviation over episodes as <name>_std
CSV_NAMES = {"time_s": "time_total_s"}


def csv_rows(agg: dict, scenario: str) -> list[dict]:
    rows = []
    for m, a in agg.items():
        row = {"scenario": scenario, "method": m, "episodes": a["episodes"]}
        for k, _, _ in METRICS:
            name = CSV_NAMES.get(k, k)
            row[name], row[name + "_std"] = a[k], a[_std_key(k)]
        row.update(common_episodes=a["common_episodes"], solved_episodes=a["solved_episodes"],
                   time_observe_s=a["time_observe_s"], time_plan_s=a["time_plan_s"], time_act_s=a["time_act_s"],
                   time_checks_s=a["time_checks_s"], pairs_possible=a["pairs_possible"])
        rows.append(row)
    return rows


def results_header(config: dict, scenario: str) -> str:
    """What a results table is about and how to read it (the head of results.md)."""
    ck = config.get("checkpoints", {})
    prov = config.get("provenance", {})
    return "\n".join([
        f"# {scenario}: {config.get('data')} ({config.get('split')} split, {config.get('episodes')} episodes"
        + (f", {config['track']} track" if config.get("track", "all") != "all" else "") + ")",
        "",
        f"- data: `{config.get('data')}`" + (f", manifest sha256 `{config['manifest_sha256']}`" if config.get("manifest_sha256") else "")
        + (f"; target {config['target']}" if "target" in config else ""),
        "- checkpoints: " + (", ".join(f"{a} = `{v['name']}` (weights sha256 `{v['weights_sha256'][:12]}`)" for a, v in ck.items()) or "none"),
        f"- written {prov.get('written_at', '?')} by clutterbench {prov.get('packages', {}).get('clutterbench', '?')}"
        + (f", git `{prov['git_commit'][:10]}`" + (" (uncommitted changes)" if prov.get("git_dirty") else "") if prov.get("git_commit") else ""),
        "- each cell is the mean ± the standard deviation over episodes (`clutterbench report` gives 95% CIs); "
        "\"–\": no episode to average over",
        "- steps (common): mean steps over the episodes every compared method solved (the paper's \"same successful "
        "cases\"; the bounds and diagnostics are not compared), (n=…) episodes; steps (own successes): over the "
        "method's own successes, (n=…) episodes",
        "- displacement in cm summed over the other objects per episode; time per episode in s (the checks' probes apart)",
        ""])


def write_csv(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def bar_charts(per_scenario: dict[str, dict], out: Path) -> list[Path]:
    """One PNG per headline metric: grouped bars (scenario x method) with std error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .report import finish_chart

    out.mkdir(parents=True, exist_ok=True)
    scenarios = list(per_scenario)
    methods = list(dict.fromkeys(m for agg in per_scenario.values() for m in agg))
    paths = []
    for key, title, _ in METRICS[:6]:
        fig, ax = plt.subplots(figsize=(1.2 + 0.5 * len(methods) * len(scenarios), 3.2), dpi=100)
        w = 0.8 / max(1, len(methods))
        for k, m in enumerate(methods):
            means = [per_scenario[s].get(m, {}).get(key, np.nan) for s in scenarios]
            stds = [per_scenario[s].get(m, {}).get(_std_key(key), np.nan) for s in scenarios]
            x = np.arange(len(scenarios)) + (k - (len(methods) - 1) / 2) * w
            means, stds = np.nan_to_num(means), np.nan_to_num(stds)
            lower = np.minimum(stds, means)  # every metric is >= 0: the bar's error does not go below 0
            ax.bar(x, means, w, yerr=[lower, stds], capsize=2, label=m)
        ax.set_xticks(np.arange(len(scenarios)), scenarios)
        ax.set_ylabel(title)
        paths.append(finish_chart(fig, ax, len(methods), out / f"{key}.png"))
    return paths


# ----------------------------------------------------------------------------- jobs

_MODELS: dict[str, object] = {}


def _load_model(ref: str):
    if ref not in _MODELS:
        from ..zoo.checkpoint import load_checkpoint

        _MODELS[ref] = load_checkpoint(ref)
    return _MODELS[ref]


@dataclasses.dataclass(frozen=True)
class EpisodeJob:
    """One clutter and every method still to run on it, as a worker receives it."""

    episode: str
    methods: tuple[str, ...]
    clutter: dict
    target: int
    cfg: EpisodeConfig
    checks: ChecksConfig
    solvers: dict[str, SolverConfig]  # method -> its solver (its relation threshold may come from its checkpoint: --miss-cost)
    checkpoints: dict[str, str]  # architecture -> checkpoint folder or zoo name
    inputs: dict[str, dict]  # method -> what its record must have been made from (the resume check)
    rerun: bool = True
    threads: int | None = None  # torch threads in a worker (1 when several workers share the cores)
    certificate: dict | None = None
    out: str | None = None  # the run folder, where a worker on this disk writes each record at once
    ground_truth: dict | None = None


def _episode_job(job: EpisodeJob) -> list[tuple[dict, bytes | None]]:
    """One clutter, every method still to run on it (in this process, sharing the measurement
    probes). Returns (record, rrd bytes) per method; the driver writes them."""
    if job.threads:
        import torch

        torch.set_num_threads(int(job.threads))
    models = {arch: _load_model(ref) for arch, ref in job.checkpoints.items()}
    cfg = job.cfg
    spec = ClutterSpec.from_json(job.clutter)
    grasps = None
    if cfg.execution == "gripper":
        from .grasping import AffordanceGrasp, TopGrasp

        grasps = AffordanceGrasp(models["affordance"], grasp=cfg.grasp) if "affordance" in models else TopGrasp(cfg.grasp)
    cache = ProbeCache(job.checks)
    out = []
    for m in job.methods:
        done = _finished(job, m)
        if done is not None:  # a resubmitted job (its worker died): this method's episode was written before
            out.append(done)
            continue
        policy = create_method(m, models, job.solvers[m])
        rrd = None
        with tempfile.TemporaryDirectory(prefix="clutterbench-rrd-") as tmp:
            rec = None
            if job.rerun:
                from .rerun_log import EpisodeRecorder

                truth = (job.ground_truth or {}).get("support_edges")
                rec = EpisodeRecorder(Path(tmp) / "e.rrd", f"{m}-{job.episode}", len(spec.objects), job.target,
                                      [o.category for o in spec.objects], truth_edges=truth,
                                      moved_cm=cfg.thresholds.translation * 100.0)
            try:
                r = run_episode(policy, spec, job.target, cfg, seed=spec.seed, recorder=rec, episode=job.episode,
                                grasps=grasps, checks=cache)
            except Exception:  # one method's error ends its episode as failed; the others go on
                import traceback

                r, rec = _error_record(m, job, spec, traceback.format_exc()), None
            if rec is not None:
                rrd = (Path(tmp) / "e.rrd").read_bytes()
        r["max_steps"] = cfg.max_steps
        if job.certificate:
            r["certificate"] = job.certificate
        if job.ground_truth:
            r["ground_truth"] = job.ground_truth
        r["inputs"], r["inputs_sha256"] = job.inputs[m], _sha256_json(job.inputs[m])
        r["checkpoints"] = {a: v["name"] for a, v in r["inputs"]["checkpoints"].items()}
        if job.out and Path(job.out).is_dir():  # at once: a kill later in the job keeps this method's episode
            _write_episode(Path(job.out), r, rrd)
        out.append((r, rrd))
    return out


def _finished(job: EpisodeJob, m: str) -> tuple[dict, bytes | None] | None:
    """The episode of method ``m`` that an earlier try of this job wrote, when its inputs match."""
    if not job.out:
        return None
    path = Path(job.out) / "episodes" / m / f"{job.episode}.json"
    if not path.is_file():
        return None
    rec = json.loads(path.read_text())
    if rec.get("inputs_sha256") != _sha256_json(job.inputs[m]):
        return None
    rrd = path.parent.parent.parent / "recordings" / m / f"{job.episode}.rrd"
    return rec, (rrd.read_bytes() if rrd.is_file() else None)


def _write_episode(out: Path, r: dict, rrd: bytes | None) -> None:
    """The recording first, then the record: an episode counts as done only with both in place."""
    m, ep = r["method"], r["episode"]
    if rrd is not None:
        p = out / "recordings" / m / f"{ep}.rrd"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(p, rrd)
    path = out / "episodes" / m / f"{ep}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, r)


def _sha256_json(obj) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _method_archs(method: str, checkpoints: dict[str, str]) -> list[str]:
    """The checkpoints a method's episode depends on: its own, plus the grasp planner's."""
    return [a for a in checkpoints if a in METHODS[method].needs or a == "affordance"]


def episode_inputs(method: str, episode: str, clutter: dict, target: int, cfg: EpisodeConfig, checks: "ChecksConfig",
                   solver: SolverConfig, checkpoints: dict[str, dict], grasp_planner: str | None) -> dict:
    """Everything a finished episode was made from; its sha256 keys the episode for resume."""
    from .. import __version__

    return {"method": method, "episode": episode, "clutter_sha256": _sha256_json(clutter), "target": int(target),
            "episode_config": _cfg_json(cfg), "checks": dataclasses.asdict(checks), "solver": dataclasses.asdict(solver),
            "checkpoints": checkpoints, "grasp_planner": grasp_planner, "code_version": __version__}


# inputs renamed since records were first written: (part, old name) -> new name. A record whose inputs
# equal the current ones under the new names was made from the same settings.
RENAMED_INPUTS = {("solver", "threshold"): "relation_threshold"}
# inputs added since records were first written: (part, name) -> the value that records without it were made with
ADDED_INPUTS = {("solver", "miss_cost"): None}


def _renamed(inputs: dict) -> dict:
    """A record's inputs under today's names and today's episode-config rules (a kinematic episode's
    config used to name the gripper's settings too)."""
    out = dict(inputs)
    for (part, old), new in RENAMED_INPUTS.items():
        if isinstance(out.get(part), dict) and old in out[part]:
            out[part] = {(new if k == old else k): v for k, v in out[part].items()}
    for (part, name), value in ADDED_INPUTS.items():
        if isinstance(out.get(part), dict) and name not in out[part]:
            out[part] = {**out[part], name: value}
    if isinstance(out.get("episode_config"), dict):
        out["episode_config"] = _episode_config(out["episode_config"])
    return out


def _check_resume(path: Path, rec: dict, inputs: dict) -> None:
    """A finished episode is read back only when it was made from the same inputs (under today's names,
    :data:`RENAMED_INPUTS`); otherwise the run is refused, naming the first input that differs."""
    if rec.get("inputs_sha256") == _sha256_json(inputs):
        return
    old = rec.get("inputs")
    if not isinstance(old, dict):
        raise ValueError(f"{path} was written by a clutterbench that did not record its inputs, so it cannot be resumed; "
                         "choose another --out")
    old = _renamed(old)
    if _sha256_json(old) == _sha256_json(inputs):
        return
    key = next((k for k in inputs if old.get(k) != inputs[k]), None)
    what = f"a different {key} ({_short(old.get(key))} there, {_short(inputs[key])} now)" if key else "different inputs"
    raise ValueError(f"{path.parent.parent.parent} holds {rec.get('method')} on {rec.get('episode')} made from {what}; "
                     "resume it with the same settings or choose another --out")


def _short(v) -> str:
    t = json.dumps(v, sort_keys=True)
    return t if len(t) <= 80 else t[:77] + "..."


def provenance() -> dict:
    """Where a run came from: the command line, the time, the git commit of the code and the versions
    of the packages that decide its numbers."""
    import datetime
    import importlib.metadata as md
    import subprocess

    def version(p):
        try:
            return md.version(p)
        except md.PackageNotFoundError:
            return None

    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True,
                                    text=True, timeout=10).stdout.strip()) if commit else None
    except (OSError, subprocess.SubprocessError):
        commit = dirty = None
    return {"command": [Path(sys.argv[0]).name, *sys.argv[1:]],
            "written_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": commit, "git_dirty": dirty,
            "packages": {p: version(p) for p in ("clutterbench", "sapien", "torch", "torch-geometric", "numpy", "trimesh",
                                                 "webdataset", "rerun-sdk")}}


def resolve_checkpoints(archs: list[str], scenario: str | None = None, zoo_tag: str | None = None,
                        overrides: dict[str, str] | None = None) -> dict[str, str]:
    """Which checkpoint each architecture uses: an explicit override (a folder or a zoo name), else
    ``ARCH.<zoo_tag>`` (and nothing else) when a tag is given, else (for the methods' direction slot,
    :data:`DIRECTION_SLOTS`) the scenario's direction predictor of any architecture with the largest
    held-out gain over always-up on leaves (named on stderr), else ``ARCH.<scenario>`` when the zoo
    has it, else the cross-scenario ``ARCH.all`` when its data holds the scenario's, else
    ``ARCH.demo``, else the zoo's first ``ARCH.*`` (e.g. ``affordance.food``); a
    fallback for a scenario is named in a warning on stderr."""
    from ..zoo.hub import load_index

    index = load_index()["models"]
    overrides = overrides or {}
    out = {}
    for a in archs:
        if a in overrides:
            out[a] = str(overrides[a])
            continue
        best = _best_direction(index, scenario) if a in DIRECTION_SLOTS and scenario and not zoo_tag else None
        if best is not None:
            if best != f"{a}.{scenario}":
                print(f"clutterbench eval: {a} uses {best}, the scenario's direction predictor with the largest held-out "
                      f"gain over always-up on leaves ({index[best]['summary']['leaf_gain_over_up']:+.3f})", file=sys.stderr)
            out[a] = best
            continue
        have = sorted(n for n in index if n.startswith(a + "."))
        pooled = [f"{a}.all"] if scenario and _trained_on(index.get(f"{a}.all"), scenario) else []
        names = [f"{a}.{zoo_tag}"] if zoo_tag else ([f"{a}.{scenario}"] if scenario else []) + pooled + [f"{a}.demo"] + have
        found = next((n for n in names if n in index), None)
        if found is None:
            raise ValueError(f"no checkpoint for architecture {a!r}: the zoo has {', '.join(have) or 'none'}; "
                             f"pass --checkpoint {a}=PATH or a --zoo-tag the zoo has")
        if scenario and not zoo_tag and found != f"{a}.{scenario}":
            print(f"clutterbench eval: warning: the zoo has no {a}.{scenario}; {a} uses {found} "
                  f"(trained on {index[found].get('data', 'unknown data')})", file=sys.stderr)
        out[a] = found
    return out


def _trained_on(entry: dict | None, scenario: str) -> bool:
    """Whether a zoo index entry's training data (``S-kind@V``, comma-separated for a union) holds ``scenario``'s."""
    return bool(entry) and any(part.startswith(f"{scenario}-") for part in str(entry.get("data", "")).split(","))


DIRECTION_SLOTS = ("direction-cvae",)  # the methods' direction predictor: any direction-role checkpoint serves it


def _best_direction(index: dict, scenario: str) -> str | None:
    """Of the zoo's direction-role checkpoints trained for ``scenario`` (``ARCH.<scenario>``), the one
    whose held-out leaves gain most over always-up (its index summary); None when none records it."""
    rated = [(m["summary"]["leaf_gain_over_up"], n) for n, m in index.items()
             if n.endswith(f".{scenario}") and m.get("role") == "direction" and "leaf_gain_over_up" in (m.get("summary") or {})]
    return max(rated)[1] if rated else None


def needed_archs(methods: list[str], execution: str = "kinematic", with_affordance: bool = True) -> list[str]:
    """The zoo architectures a run needs: the methods' own, plus ``affordance`` when it plans the
    grasps of ``gripper`` execution."""
    return method_needs(methods) + (["affordance"] if execution == "gripper" and with_affordance else [])


def _prepare_checkpoints(methods: list[str], cfg: EpisodeConfig, with_affordance: bool, checkpoints: dict | None,
                         scenario: str) -> tuple[dict[str, str], dict]:
    archs = needed_archs(methods, cfg.execution, with_affordance)
    checkpoints = dict(checkpoints or {})
    missing = [a for a in archs if a not in checkpoints]
    if missing:
        checkpoints.update(resolve_checkpoints(missing, scenario))
    checkpoints = {a: checkpoints[a] for a in archs}
    models = {a: _load_model(checkpoints[a]) for a in archs}  # bad checkpoints fail before any episode
    for m in methods:
        create_method(m, models)
    return checkpoints, models


def evaluate(data, methods: list[str], out: str | Path, checkpoints: dict[str, str] | None = None,
             config: EvalConfig | None = None) -> dict:
    """Run every method on the first ``config.episodes`` clutters of ``config.split`` of a directions dataset
    (``NAME@VERSION``, a directory, or an opened Dataset; targets come from its graphs); writes ``out``:

    ``config.json`` (resolved), ``episodes/<method>/<episode>.json``, ``recordings/<method>/<episode>.rrd``,
    ``results.json``, ``results.md`` and ``results.csv``. Episodes already recorded are not run
    again (resume). ``checkpoints`` maps a zoo architecture to a checkpoint folder or zoo name
    (see :func:`resolve_checkpoints`); in ``gripper`` execution an ``affordance`` checkpoint, when
    given, plans every method's grasps.

    ``config.track``: ``standard`` or ``hard`` keeps the clutters of that track of the release's
    certificates (``<scenario>-certificates`` at the dataset's version); ``all`` keeps every clutter.
    Whenever the certificates exist, every episode record carries its clutter's ``certificate``
    (track, plan length), so a report can split any run by track, and an episode whose certified
    plan is longer than ``config.episode.max_steps`` runs with the plan's length as its step limit
    (each record carries its ``max_steps``).
    """
    config = config or EvalConfig()
    cfg, episodes, split, store, track = config.episode, config.episodes, config.split, config.store, config.track
    ds = data if not isinstance(data, (str, Path)) else open_dataset(data, store=store)
    scenario = ds.name.rsplit("-", 1)[0]
    checkpoints, models = _prepare_checkpoints(methods, cfg, config.with_affordance, checkpoints, scenario)
    pull = _dataset_pull(ds)
    if pull is not None and cfg.execution == "gripper":  # the hand's drive is tuned at 1/240 s: the same step in it
        pull = pull.at_timestep(TIMESTEP)
    if pull is not None and pull != cfg.pull:  # episodes run the retrieval step their labels and certificates ran
        cfg = dataclasses.replace(cfg, pull=pull)
        config = dataclasses.replace(config, episode=cfg)
    clutters = load_episodes(ds, split, store=store)
    certs, cert_ref = load_certificates(ds, split, store, required=track != "all", cfg=cfg)
    if track != "all":
        clutters = [c for c in clutters if certs.get(c["__key__"], {}).get("track") == track]
    if not clutters:
        raise ValueError(f"dataset {ds.ref} has no {split!r} clutters" + (f" on the {track} track" if track != "all" else "")
                         + " to evaluate on")
    if episodes is not None and episodes > len(clutters):
        raise ValueError(f"--episodes {episodes} is more than the {len(clutters)} {split} clutters of {ds.ref}"
                         + (f" on the {track} track" if track != "all" else ""))
    clutters = clutters[: episodes or len(clutters)]
    eps = [(c["__key__"], c["json"]["clutter"], int(c["graph"]["json"]["target"])) for c in clutters]
    source = {"data": ds.ref, "manifest_sha256": ds.manifest_sha256, "dataset": ds.name, "split": split, "track": track,
              "certificates": cert_ref}
    source["certificate_of"] = {k: {"track": certs[k]["track"], "plan_length": certs[k]["plan_length"]}
                                for k, _, _ in eps if k in certs}
    source["ground_truth_of"] = {c["__key__"]: ground_truth(c["graph"]["support.npy"], f"{ds.ref} graphs") for c in clutters}
    return _evaluate_episodes(eps, source, scenario, methods, Path(out), checkpoints, models, config)


def _dataset_pull(ds):
    """The retrieval step (timing and PhysX setting) of a dataset's probes, from its manifest's
    ``pull``; None for label rule 1 datasets (measured while held: an episode cannot run that step)."""
    from ..datagen.sim import PullConfig

    pull = PullConfig.from_json(ds.manifest["pull"]) if isinstance(ds.manifest.get("pull"), dict) else None
    return None if pull is None or pull.measured_held else pull


def ground_truth(support: np.ndarray, source: str) -> dict:
    """The ground-truth support edges of an episode's first state, in the form of the methods' graphs
    (``[i, j]``: retrieving i along its best direction moves j), for records and failure reading."""
    return {"support_edges": np.argwhere(np.asarray(support, bool)).tolist(), "source": source}


def load_certificates(ds, split: str, store=None, required: bool = False,
                      cfg: EpisodeConfig = EpisodeConfig()) -> tuple[dict[str, dict], str | None]:
    """The certificates of a directions dataset: clutter key -> certificate record, and the
    certificates' ref (None when there are none and ``required`` is False).

    They are the newest ``<scenario>-certificates`` version in the dataset's store (or ``store``)
    that was made from ``ds`` and certified episodes that start as ``cfg``'s do (``settle_steps``);
    certificates of episodes that start otherwise certify other episodes and are never used."""
    from ..datagen.pipeline import GenConfig
    from ..datasets.manifest import DatasetError
    from ..datasets.reader import read_samples
    from ..datasets.registry import in_store, lineage_entry, version_key

    def settle(c) -> int:  # the start of the episodes c certified (old manifests do not name it)
        return GenConfig.from_manifests(c.manifest).episode_settle

    scenario = ds.name.rsplit("-", 1)[0]
    name = f"{scenario}-certificates"
    make = f"`clutterbench datagen certify --from {scenario}-clutters@{ds.version} --split {split} --version VERSION`"
    versions = {v for root in (ds.dir.parent.parent, store) if root is not None for n, v in in_store(root) if n == name}
    found = []
    for v in sorted(versions, key=version_key, reverse=True):
        try:
            found.append(open_dataset(f"{name}@{v}", store=store, near=ds))
        except (DatasetError, FileNotFoundError, ValueError):
            continue
    mine = [c for c in found if lineage_entry(ds) in c.manifest.get("lineage", [])]
    usable = [c for c in mine if settle(c) == cfg.settle_steps]
    if not usable:
        if mine:
            raise ValueError(f"{mine[0].ref} certified episodes that settle {settle(mine[0])} steps before their first step, "
                             f"but these episodes settle {cfg.settle_steps}; regenerate the certificates with this code ({make})")
        if found and required:
            raise ValueError(f"{', '.join(c.ref for c in found)} {'was' if len(found) == 1 else 'were'} not made from "
                             f"{ds.ref}; regenerate the certificates ({make})")
        if required:
            raise ValueError(f"--track needs the certificates of {ds.ref}, and the store has no {name}; make them with {make}")
        return {}, None
    cert = usable[0]
    if split not in cert.manifest["splits"]:
        if required:
            raise ValueError(f"{cert.ref} has no {split!r} split")
        return {}, cert.ref
    return {c["__key__"]: c["json"] for c in read_samples(cert.shards("certificates", split))}, cert.ref


def visibility_warnings(spec: ClutterSpec, target: int, cfg: EpisodeConfig = EpisodeConfig(), seed: int = 0) -> list[str]:
    """Sentences about what the episode's first observation cannot show: the target without a visible
    point, or a hidden object touching it (resting on it or under it), which a view-based method
    cannot ask about."""
    from ..datagen.observe import visible_points
    from ..datagen.sim import Sim

    env = RetrievalEnv(spec, target, cfg, seed)
    points = visible_points(env.observe().labels, env.n)  # the episode's own first observation
    out = []
    if points[target] == 0:
        out.append(f"the target, object {target}, has no visible point in the first observation: view-based methods cannot see it")
    sim = Sim.from_poses(env.geoms, env.poses(), physics=cfg.pull.physics)
    sim.step(1)
    touching = np.flatnonzero(sim.contacts()[target]).tolist()
    hidden = [k for k in touching if points[k] == 0]
    if hidden:
        out.append(f"object(s) {', '.join(map(str, hidden))} touch the target {target} but show no visible point: "
                   "view-based methods cannot ask whether they move")
    return out


def evaluate_spec(spec, target: int, methods: list[str], out: str | Path, name: str = "custom",
                  checkpoints: dict[str, str] | None = None, config: EvalConfig | None = None,
                  truth_directions: int = 17) -> dict:
    """One episode per method on a user-written clutter spec (a :class:`ClutterSpec`, docs/clutter-spec.md)
    with the given target; the same outputs as :func:`evaluate`. The records' ground-truth support
    edges come from a sweep of ``truth_directions`` hemisphere directions per object (as the
    generator's; 0: none). ``config``'s dataset fields (episodes, track, split, store) do not apply."""
    config = config or EvalConfig()
    cfg = config.episode
    n = len(spec.objects)
    if not isinstance(target, int) or not 0 <= target < n:
        raise ValueError(f"target {target!r} is not an object id of the spec; expected 0..{n - 1}")
    checkpoints, models = _prepare_checkpoints(methods, cfg, config.with_affordance, checkpoints, spec.scenario)
    source = {"data": f"spec:{name}", "manifest_sha256": None, "dataset": name, "split": "spec", "target": target}
    if truth_directions:
        from ..datagen.probe import sweep

        sw = sweep(spec.geometries(), spec.poses, hemisphere_directions(truth_directions), th=cfg.thresholds, pull=cfg.pull)
        source["ground_truth_of"] = {name: ground_truth(sw.support_graph(),
                                                        f"sweep of {truth_directions} directions per object")}
    return _evaluate_episodes([(name, spec.to_json(), int(target))], source, spec.scenario, methods, Path(out), checkpoints,
                              models, config)


def _evaluate_episodes(eps: list[tuple[str, dict, int]], source: dict, scenario: str, methods: list[str], out: Path,
                       checkpoints: dict[str, str], models: dict, config: EvalConfig) -> dict:
    cfg, checks, solver, workers = config.episode, config.checks, config.solver, config.workers
    for w in unused_settings(methods, solver):
        print(f"clutterbench eval: warning: {w}", file=sys.stderr)
    solvers = {}
    for m in methods:
        solvers[m], note = method_solver(m, models, solver)
        if note:
            print(f"clutterbench eval: warning: {note}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    for p in [*out.glob("episodes/*/*.partial"), *out.glob("recordings/*/*.partial"), *out.glob("*.partial")]:
        p.unlink()  # left by a killed run; never read
    from ..zoo.checkpoint import checkpoint_identity

    ids = {a: checkpoint_identity(ref) for a, ref in checkpoints.items()}
    planner = ("affordance" if "affordance" in checkpoints else "top") if cfg.execution == "gripper" else None
    resolved = {**{k: v for k, v in source.items() if not k.endswith("_of")}, "methods": methods, "episodes": len(eps), "episode_config": _cfg_json(cfg),
                "checks": dataclasses.asdict(checks), "solver": dataclasses.asdict(solver),
                "relation_thresholds": {m: s.relation_threshold for m, s in solvers.items()}, "checkpoints": ids,
                "checkpoint_data": {a: getattr(m, "checkpoint_config", {}).get("training", {}).get("data", "")
                                    for a, m in models.items()},
                "grasp_planner": planner, "provenance": provenance()}
    # no run-level check: every finished episode is checked against its own inputs below
    from tqdm import tqdm

    from ..common.executors import make_executor

    records: dict[tuple[str, str], dict] = {}
    jobs = []
    for ep, clutter, target in eps:
        # a certified plan longer than the step limit gets the steps it needs: a certified episode
        # never fails for the limit alone
        cert = source.get("certificate_of", {}).get(ep)
        plan = (cert or {}).get("plan_length") or 0
        ep_cfg = dataclasses.replace(cfg, max_steps=plan) if plan > cfg.max_steps else cfg
        todo, inputs = [], {}
        for m in methods:
            inputs[m] = episode_inputs(m, ep, clutter, target, ep_cfg, checks, solvers[m],
                                       {a: ids[a] for a in _method_archs(m, checkpoints)}, planner)
            path = out / "episodes" / m / f"{ep}.json"
            if path.is_file():
                rec = json.loads(path.read_text())
                _check_resume(path, rec, inputs[m])
                records[(m, ep)] = rec
            else:
                todo.append(m)
        if todo:
            jobs.append(EpisodeJob(ep, tuple(todo), clutter, target, ep_cfg, checks, {m: solvers[m] for m in todo}, checkpoints, inputs,
                                   rerun=config.rerun, threads=1 if workers > 1 else None, certificate=cert,
                                   out=str(out.resolve()), ground_truth=source.get("ground_truth_of", {}).get(ep)))
    write_json_atomic(out / "config.json", resolved)  # after every finished episode passed its check
    bar = tqdm(total=len(eps) * len(methods), initial=len(records), desc=f"eval {source['dataset']}", unit="episode",
               disable=not config.progress, file=sys.stderr)
    ex = make_executor(config.executor, workers)
    try:
        handles = [ex.submit(_episode_job, j) for j in jobs]
        for h in handles:
            for r, rrd in ex.result(h):
                if not (out / "episodes" / r["method"] / f"{r['episode']}.json").is_file():  # a worker without our disk
                    _write_episode(out, r, rrd)
                records[(r["method"], r["episode"])] = r
                bar.update(1)
    finally:
        ex.shutdown()
        bar.close()
    ordered = [records[(m, ep)] for ep, _, _ in eps for m in methods]
    errors = [f"{r['method']} on {r['episode']}: {r['error'].strip().splitlines()[-1]}" for r in ordered if r.get("error")]
    for e in errors:
        print(f"clutterbench eval: warning: {e} (counted as failed; traceback in its episode record)", file=sys.stderr)
    agg = aggregate(ordered, methods)
    table = markdown_table(agg)
    write_json_atomic(out / "results.json", {"config": resolved, "metrics": agg})
    write_text_atomic(out / "results.md", results_header(resolved, scenario) + "\n" + table + "\n")
    write_csv(out / "results.csv", csv_rows(agg, scenario))
    pngs = bar_charts({scenario: agg}, out / "plots") if config.plots else []
    return {"metrics": agg, "table": table, "records": ordered, "config": resolved, "errors": errors,
            "plots": [str(p) for p in pngs]}


def evaluate_scenarios(scenarios: list[str], methods: list[str], out: str | Path, version: str = "0.1.0",
                       checkpoint_overrides: dict[str, str] | None = None, zoo_tag: str | None = None,
                       config: EvalConfig | None = None) -> dict:
    """:func:`evaluate` on ``<scenario>-directions@<version>`` for each scenario into
    ``out/<scenario>/``, then the combined ``results.md`` (a table per scenario), ``results.csv``
    and ``plots/<metric>.png`` in ``out``."""
    out = Path(out)
    if not scenarios:
        raise ValueError("--scenarios must name at least one scenario")
    config = config or EvalConfig()
    archs = needed_archs(methods, config.episode.execution, config.with_affordance)
    per, rows, sections, errors = {}, [], [], []
    for s in scenarios:
        ck = resolve_checkpoints(archs, s, zoo_tag, checkpoint_overrides)
        r = evaluate(f"{s}-directions@{version}", methods, out / s, checkpoints=ck, config=config)
        per[s] = r["metrics"]
        errors += [f"{s}: {e}" for e in r["errors"]]
        rows += csv_rows(r["metrics"], s)
        sections.append(f"### {s} ({r['config']['data']}, {r['config']['episodes']} {r['config']['split']} clutters)\n\n"
                        f"{r['table']}\n\ncheckpoints: " + ", ".join(f"{a}={v}" for a, v in ck.items()) + "\n")
    out.mkdir(parents=True, exist_ok=True)
    md = "\n".join(sections)
    (out / "results.md").write_text(md)
    write_csv(out / "results.csv", rows)
    write_json_atomic(out / "results.json", {"scenarios": scenarios, "methods": methods, "metrics": per})
    pngs = bar_charts(per, out / "plots") if config.plots else []
    return {"metrics": per, "markdown": md, "plots": [str(p) for p in pngs], "errors": errors}


__all__ = ["ChecksConfig", "EvalConfig", "ProbeCache", "needed_archs", "pairs_possible", "aggregate", "evaluate", "evaluate_scenarios", "evaluate_spec", "markdown_table",
           "resolve_checkpoints", "run_episode"]
