"""Reports of an evaluation run, finished or partial: every figure with its 95% bootstrap CI, and
``ours`` against every other method on the same episodes (paired bootstrap; McNemar's exact test
for success), split by certificate track when the episodes carry one.

``clutterbench report RUN [--paper] [--failures] [--track T]`` reads the episode records under RUN
(``<scenario>/episodes/<method>/<episode>.json`` of ``eval --scenarios``, or ``episodes/...`` of a
single-dataset run) and writes ``report.md``, ``report.csv``, ``report.json`` and
``report-plots/<metric>.png`` into RUN (or ``--out``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

from ..common.configs import check_options, nonnegative_int, option
from ..datagen.certify import TRACKS
from ..datasets.manifest import write_json_atomic, write_text_atomic
from .failures import FAILURE_KINDS, SAID_NO_CUTS, failure_cell, failure_counts, said_no_summary
from .paper import paper_cell
from ..common.stats import Interval, bootstrap_mean, cluster_bootstrap, paired

# metric key, column title, digits, value of one episode record
METRICS = [
    ("success_rate", "success", 2, lambda r: float(r["success"])),
    ("displacement_cm", "displacement (cm)", 2, lambda r: r["displacement_cm"]),
    ("steps_common", "steps (common)", 2, lambda r: r["steps"]),
    ("steps_solved", "steps (own successes)", 2, lambda r: r["steps"]),
    ("relation_success", "relation success", 2, lambda r: r.get("relation_success")),
    ("direction_success", "direction success", 2, lambda r: r.get("direction_success")),
    ("queries", "queries", 1, lambda r: r["queries"]),
    ("time_s", "time/episode (s)", 2, lambda r: r["time_s"]["total"]),
]
PAIRED = [("success_rate", True), ("displacement_cm", False)]
REFERENCE = "ours"


def load_run(run: str | Path) -> dict[str, dict[str, dict[str, dict]]]:
    """scenario -> method -> episode -> record, from every ``episodes`` folder under ``run``; the
    scenario is the folder holding ``episodes`` (the run itself for a single-dataset run)."""
    run = Path(run)
    if not run.is_dir():
        raise ValueError(f"run folder {run} does not exist")
    out: dict[str, dict[str, dict[str, dict]]] = {}
    for ep_dir in sorted(run.glob("**/episodes")):
        if not ep_dir.is_dir():
            continue
        scenario = ep_dir.parent.name if ep_dir.parent != run else _scenario_of(run)
        methods = _method_order(ep_dir.parent, [p.name for p in ep_dir.iterdir() if p.is_dir()])
        per = out.setdefault(scenario, {})
        for m in methods:
            recs = {}
            for p in sorted((ep_dir / m).glob("*.json")):
                try:
                    r = json.loads(p.read_text())
                except json.JSONDecodeError as e:
                    raise ValueError(f"episode record {p} is not valid JSON ({e.msg}); delete it to rerun that episode") from None
                recs[r["episode"]] = r
            if recs:
                per[m] = recs
    if not any(out.values()):
        raise ValueError(f"run folder {run} holds no episode records (episodes/<method>/<episode>.json)")
    return out


def _scenario_of(run: Path) -> str:
    cfg = run / "config.json"
    if cfg.is_file():
        d = json.loads(cfg.read_text()).get("dataset", "")
        if d:
            return d.rsplit("-", 1)[0] if d.endswith("-directions") else d
    return run.name


def _method_order(folder: Path, found: list[str]) -> list[str]:
    cfg = folder / "config.json"
    order = json.loads(cfg.read_text()).get("methods", []) if cfg.is_file() else []
    return [m for m in order if m in found] + sorted(m for m in found if m not in order)


def _track_of(r: dict) -> str | None:
    return (r.get("certificate") or {}).get("track")


def select(per: dict[str, dict[str, dict]], track: str) -> dict[str, dict[str, dict]]:
    if track == "all":
        return per
    return {m: {e: r for e, r in recs.items() if _track_of(r) == track} for m, recs in per.items()}


def _compared(methods: list[str]) -> list[str]:
    from .methods import METHODS

    return [m for m in methods if m not in METHODS or METHODS[m].group not in ("bound", "diagnostic")] or methods


def summarise(per: dict[str, dict[str, dict]], seed: int = 0, reference: str = REFERENCE) -> dict:
    """Per method: every metric's mean with its CI; steps over the episodes every compared method
    solved (a bound or diagnostic counts only the common episodes it solved too); and ``reference``
    (ours) against every other method, paired on the episodes both ran."""
    methods = list(per)
    episodes = sorted({e for recs in per.values() for e in recs})
    compared = _compared(methods)
    common = [e for e in episodes if all(e in per[m] and per[m][e]["success"] for m in compared)]
    out: dict = {"methods": {}, "paired": {}, "common_episodes": len(common)}
    for k, m in enumerate(methods):
        recs = per[m]
        row = {"episodes": len(recs)}
        for key, _, _, value in METRICS:
            if key == "steps_common":
                mine = [e for e in common if e in recs and (m in compared or recs[e]["success"])]
                vals = [value(recs[e]) for e in mine]
            elif key == "steps_solved":
                vals = [value(r) for r in recs.values() if r["success"]]
            else:
                vals = [value(r) for r in recs.values()]
            row[key] = bootstrap_mean(vals, seed=seed * 1000 + k)
        out["methods"][m] = row
    if reference in per:
        for k, m in enumerate(x for x in methods if x != reference):
            out["paired"][m] = {key: paired({e: value_of(key)(r) for e, r in per[reference].items()},
                                            {e: value_of(key)(r) for e, r in per[m].items()}, seed=seed * 1000 + 500 + k,
                                            binary=binary) for key, binary in PAIRED}
    return out


def grasp_rates(per: dict[str, dict[str, dict]], seed: int = 0) -> dict[str, dict]:
    """Per method, over the grasps of its gripper-execution episodes: how many, the share that held
    (the object was retrieved) and the share that was safe (held, and no other object moved in that
    step), each pooled over grasps with a 95% bootstrap CI over whole episodes; and the same over each
    object's first grasp in an episode (``first_*``: a failed grasp's retries, which the hard objects
    pile up, left out). Empty for kinematic runs."""
    out = {}
    for k, (m, recs) in enumerate(per.items()):
        rows = []  # (held, safe, episode, the object's first grasp in its episode) per grasp
        for e, r in recs.items():
            if r.get("grasp_failures") is None:
                continue  # kinematic
            tried = set()
            for s in r["step_records"]:
                ok = bool(s["retrieved"])
                rows.append((float(ok), float(ok and not s["moved"]), e, s["obj"] not in tried))
                tried.add(s["obj"])
        if rows:
            held, safe, groups, _ = map(list, zip(*rows))
            fh, fs, fg = (list(c) for c in zip(*[x[:3] for x in rows if x[3]]))
            out[m] = {"grasps": len(held), "episodes": len(set(groups)),
                      "hold_rate": cluster_bootstrap(held, groups, seed=seed * 1000 + 700 + k),
                      "safe_rate": cluster_bootstrap(safe, groups, seed=seed * 1000 + 800 + k),
                      "first_grasps": len(fg),
                      "first_hold_rate": cluster_bootstrap(fh, fg, seed=seed * 1000 + 900 + k),
                      "first_safe_rate": cluster_bootstrap(fs, fg, seed=seed * 1000 + 950 + k),
                      "planner": next(iter({r.get("grasp_planner") for r in recs.values()} - {None}), None)}
    return out


def value_of(key: str):
    return next(v for k, _, _, v in METRICS if k == key)


def plan_lengths(per: dict[str, dict[str, dict]], seed: int = 0) -> dict[str, dict]:
    """Each method's steps against the certificate's plan length, on the certified episodes it solved."""
    out = {}
    for k, (m, recs) in enumerate(per.items()):
        solved = {e: r for e, r in recs.items() if r["success"] and (r.get("certificate") or {}).get("plan_length")}
        if not solved:
            continue
        out[m] = {"n": len(solved), "steps": bootstrap_mean([r["steps"] for r in solved.values()], seed * 1000 + k),
                  "plan_length": bootstrap_mean([r["certificate"]["plan_length"] for r in solved.values()], seed * 1000 + k),
                  "extra_steps": paired({e: r["steps"] for e, r in solved.items()},
                                        {e: r["certificate"]["plan_length"] for e, r in solved.items()}, seed * 1000 + 900 + k)}
    return out


def markdown(report: dict, paper: bool = False, failures: bool = False) -> str:
    lines = [f"# Report: {report['run']}", "",
             "Every cell: mean [95% bootstrap CI] over the episodes (n in the episodes column; steps over the episodes "
             f"every compared method solved; steps (own successes) over the method's own). Paired: {report['reference']} − method on the same episodes, [95% paired bootstrap CI], "
             "McNemar's exact p for success; * marks a CI that excludes zero (for success, with p < 0.05 too).", ""]
    for scenario, tracks in report["scenarios"].items():
        for track, s in tracks.items():
            methods = list(s["summary"]["methods"])
            lines += [f"## {scenario} — {track} track" if track != "all" else f"## {scenario}", ""]
            head = ["method", "episodes"]
            for key, title, _, _ in METRICS:
                head.append(title + (f" (n={s['summary']['common_episodes']})" if key == "steps_common" else ""))
                if paper and key in ("success_rate", "displacement_cm", "steps_common"):
                    head.append("paper")
            lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            for m in methods:
                row = s["summary"]["methods"][m]
                cells = [m, str(row["episodes"])]
                for key, _, digits, _ in METRICS:
                    cells.append(row[key].fmt(digits))
                    if paper and key in ("success_rate", "displacement_cm", "steps_common"):
                        cells.append(paper_cell(key, m, scenario))
                lines.append("| " + " | ".join(cells) + " |")
            if s["summary"]["paired"]:
                lines += ["", f"Paired differences, {report['reference']} − method:", "",
                          f"| method | episodes | Δ success | {report['reference']} better / worse | Δ displacement (cm) |", "|---|---|---|---|---|"]
                for m, p in s["summary"]["paired"].items():
                    sr, dc = p["success_rate"], p["displacement_cm"]
                    lines.append(f"| {m} | {sr.diff.n} | {sr.fmt(2)} | {sr.wins} / {sr.losses} | {dc.fmt(2)} |")
            if s["plans"]:
                lines += ["", "Steps against the certificate's plan length, on the certified episodes each method solved:", "",
                          "| method | episodes | steps | plan length | steps − plan length |", "|---|---|---|---|---|"]
                for m, p in s["plans"].items():
                    lines.append(f"| {m} | {p['n']} | {p['steps'].fmt(2)} | {p['plan_length'].fmt(2)} | {p['extra_steps'].fmt(2)} |")
            if s.get("grasps"):
                lines += ["", "Grasps (gripper execution), pooled over each method's grasps, 95% bootstrap CI over episodes "
                              "(safe: held, and nothing else moved in that step):", "",
                          "| method | planner | episodes | grasps | held | safe | first grasps of an object | held | safe |",
                          "|---|---|---|---|---|---|---|---|---|"]
                for m, g in s["grasps"].items():
                    lines.append(f"| {m} | {g['planner']} | {g['episodes']} | {g['grasps']} | {g['hold_rate'].fmt(2)} | {g['safe_rate'].fmt(2)} "
                                 f"| {g['first_grasps']} | {g['first_hold_rate'].fmt(2)} | {g['first_safe_rate'].fmt(2)} |")
            if failures:
                lines += ["", "Failed episodes by the first disturbing step's cause:", "",
                          "| method | episodes | failed | " + " | ".join(FAILURE_KINDS) + " |", "|---|---|---|" + "---|" * len(FAILURE_KINDS)]
                for m, c in s["failures"].items():
                    lines.append(f"| {m} | {s['summary']['methods'][m]['episodes']} | {sum(c.values())} | "
                                 + " | ".join(failure_cell(c, k) for k in FAILURE_KINDS) + " |")
                if s.get("said_no"):
                    cuts = " | ".join(f"above {c}" for c in SAID_NO_CUTS)
                    lines += ["", "Where the predictor said a neighbour would not move and it did (\"said no\"): the P(moved) it "
                                  "gave, the largest over those neighbours in that step (a relation threshold below it would "
                                  "have kept the relation):", "",
                              f"| method | failures | median P | quartiles | {cuts} |", "|---|---|---|---|" + "---|" * len(SAID_NO_CUTS)]
                    for m, q in s["said_no"].items():
                        lines.append(f"| {m} | {q['n']} | {q['median']:.2f} | {q['q25']:.2f}–{q['q75']:.2f} | "
                                     + " | ".join(str(q["above"][str(c)]) for c in SAID_NO_CUTS) + " |")
            lines.append("")
    return "\n".join(lines)


def csv_text(report: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scenario", "track", "method", "metric", "mean", "ci_low", "ci_high", "n", "vs", "p_value", "significant"])
    for scenario, tracks in report["scenarios"].items():
        for track, s in tracks.items():
            for m, row in s["summary"]["methods"].items():
                for key, _, _, _ in METRICS:
                    iv = row[key]
                    w.writerow([scenario, track, m, key, *_nums(iv), iv.n, "", "", ""])
            for m, g in s.get("grasps", {}).items():
                for key in ("hold_rate", "safe_rate", "first_hold_rate", "first_safe_rate"):
                    iv = g[key]
                    w.writerow([scenario, track, m, f"grasp_{key}", *_nums(iv), iv.n, "", "", ""])
            for m, p in s["summary"]["paired"].items():
                for key, _ in PAIRED:
                    pr = p[key]
                    w.writerow([scenario, track, report["reference"], f"{key}_diff", *_nums(pr.diff), pr.diff.n, m,
                                "" if pr.p_value is None else f"{pr.p_value:.6g}", int(pr.significant)])
    return buf.getvalue()


def _nums(iv: Interval) -> list[str]:
    return ["" if not iv.n else f"{x:.6g}" for x in (iv.mean, iv.low, iv.high)]


def plots(report: dict, out: Path) -> list[Path]:
    """One PNG per headline metric and track: grouped bars (scenario × method) with 95% CI error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    scenarios = list(report["scenarios"])
    tracks = list(dict.fromkeys(t for s in report["scenarios"].values() for t in s))
    empty = Interval(float("nan"), float("nan"), float("nan"), 0)
    for track in tracks:
        rows = {s: report["scenarios"][s][track]["summary"]["methods"] for s in scenarios if track in report["scenarios"][s]}
        methods = list(dict.fromkeys(m for r in rows.values() for m in r))
        for key, title, _, _ in METRICS[:6]:
            fig, ax = plt.subplots(figsize=(max(4.8, 1.6 + 0.45 * len(methods) * len(scenarios)), 3.4), dpi=100)
            w = 0.8 / max(1, len(methods))
            for k, m in enumerate(methods):
                ivs = [rows.get(s, {}).get(m, {}).get(key, empty) for s in scenarios]
                mean = np.array([iv.mean if iv.n else 0.0 for iv in ivs])
                err = [[iv.mean - iv.low if iv.n else 0 for iv in ivs], [iv.high - iv.mean if iv.n else 0 for iv in ivs]]
                x = np.arange(len(scenarios)) + (k - (len(methods) - 1) / 2) * w
                ax.bar(x, mean, w, yerr=err, capsize=2, label=m)
            ax.set_xticks(np.arange(len(scenarios)), scenarios)
            ax.set_ylabel(title)
            ax.set_title(f"{title}, {track} track, 95% CI" if track != "all" else f"{title}, 95% CI", fontsize=9)
            paths.append(finish_chart(fig, ax, len(methods), out / (f"{key}.png" if track == "all" else f"{key}-{track}.png")))
    return paths


def finish_chart(fig, ax, n_methods: int, path: Path) -> Path:
    """Legend under the bars, then the PNG written atomically (no timestamp, so bytes repeat)."""
    ax.legend(fontsize=7, ncol=min(n_methods, 5), loc="upper center", bbox_to_anchor=(0.5, -0.12), frameon=False)
    return save_png(fig, path)


def save_png(fig, path: Path, dpi: float | None = None) -> Path:
    """``fig`` laid out and written to ``path`` atomically, without a timestamp (the same bytes on every run)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = path.with_name(path.name + ".partial.png")
    fig.savefig(tmp, metadata={"Software": None}, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path


def build_report(run: str | Path, track: str = "auto", seed: int = 0, failures: bool = False, reference: str = REFERENCE) -> dict:
    """The report's figures. ``track``: ``all``, ``standard``, ``hard``, or ``auto`` (all, plus each
    track the records carry a certificate for)."""
    if track not in ("auto", "all", *TRACKS):
        raise ValueError(f"track {track!r} must be one of auto, all, {', '.join(TRACKS)}")
    data = load_run(run)
    methods = sorted({m for per in data.values() for m in per})
    if reference not in methods:
        raise ValueError(f"reference method {reference!r} has no episodes in {run}; the run holds {', '.join(methods)}")
    rep = {"run": str(run), "reference": reference, "scenarios": {}}
    for scenario, per in data.items():
        seen = {_track_of(r) for recs in per.values() for r in recs.values()}
        have = [t for t in TRACKS if t in seen]
        if track != "auto":
            tracks = [track]
        elif len(seen) == 1 and have:  # every episode is on one track: one section, named by it
            tracks = have
        else:
            tracks = ["all"] + have
        rep["scenarios"][scenario] = {}
        for t in tracks:
            sel = {m: recs for m, recs in select(per, t).items() if recs}
            if not sel:
                continue
            rep["scenarios"][scenario][t] = {"summary": summarise(sel, seed, reference), "plans": plan_lengths(sel, seed),
                                             "grasps": grasp_rates(sel, seed),
                                             "failures": {m: failure_counts(recs.values()) for m, recs in sel.items()} if failures else {},
                                             "said_no": {m: q for m, recs in sel.items() for q in [said_no_summary(recs.values())]
                                                         if q is not None} if failures else {}}
    return rep


def against(run: str | Path, other: str | Path, track: str = "auto", seed: int = 0) -> dict:
    """This run − ``other``, each method against itself on the episodes both runs hold (paired
    bootstrap; McNemar's exact test for success): what a new checkpoint, solver setting or code
    change did to the same episodes. An episode counts as the same only when both records were made
    from the same clutter (its sha256) and target; otherwise it is refused, naming the episode.
    ``track`` standard or hard keeps that track's episodes; auto or all keeps every shared one.

    Returns scenario -> method -> {"success_rate", "displacement_cm": Paired, "checkpoints": {arch:
    [here, there]} for the checkpoints that differ}."""
    mine, theirs = load_run(run), load_run(other)
    out: dict = {}
    for scenario, per in mine.items():
        there = theirs.get(scenario, {})
        if track in TRACKS:
            per, there = select(per, track), select(there, track)
        rows = {}
        for k, m in enumerate(x for x in per if there.get(x)):
            a, b = per[m], there[m]
            shared = sorted(set(a) & set(b))
            if not shared:
                continue
            for e in shared:
                ia, ib = a[e].get("inputs", {}), b[e].get("inputs", {})
                for key in ("clutter_sha256", "target"):
                    if ia.get(key) != ib.get(key):
                        raise ValueError(f"episode {e} of {m} is not the same episode in {run} and {other}: its {key} "
                                         f"is {str(ia.get(key))[:16]} here and {str(ib.get(key))[:16]} there")
            ck_a, ck_b = _checkpoints_of(a[shared[0]]), _checkpoints_of(b[shared[0]])
            # paired() pairs on the episodes both hold
            rows[m] = {key: paired({e: value_of(key)(r) for e, r in a.items()}, {e: value_of(key)(r) for e, r in b.items()},
                                   seed=seed * 1000 + 900 + k, binary=binary) for key, binary in PAIRED}
            rows[m]["checkpoints"] = {x: [ck_a.get(x), ck_b.get(x)] for x in sorted(set(ck_a) | set(ck_b))
                                      if ck_a.get(x) != ck_b.get(x)}
        if rows:
            out[scenario] = rows
    if not out:
        raise ValueError(f"runs {run} and {other} share no episode of any method")
    return out


def _checkpoints_of(rec: dict) -> dict[str, str]:
    """arch -> the checkpoint an episode record ran with: its zoo name, and its weights' hash where
    the record's inputs give one (a zoo name can be re-published with other weights)."""
    ids = (rec.get("inputs") or {}).get("checkpoints") or {}
    out = {a: str(n) for a, n in (rec.get("checkpoints") or {}).items()}
    for a, ident in ids.items():
        if isinstance(ident, dict) and ident.get("weights_sha256"):
            out[a] = f"{ident.get('name') or out.get(a, a)} (weights {ident['weights_sha256'][:8]})"
    return out


def against_markdown(report: dict) -> list[str]:
    """The ``--against`` section: this run − the other, per method."""
    if not report.get("against"):
        return []
    lines = [f"## Against {report['against_run']}", "",
             "This run − that run, each method against itself on the episodes both hold (95% paired bootstrap CI; "
             "McNemar's exact p for success; * where the CI excludes zero, for success with p < 0.05 too).", "",
             "| scenario | method | episodes | Δ success | better / worse here | Δ displacement (cm) | checkpoints here → there |",
             "|---|---|---|---|---|---|---|"]
    for scenario, rows in report["against"].items():
        for m, p in rows.items():
            sr, dc = p["success_rate"], p["displacement_cm"]
            ck = ", ".join(f"{x}: {h or '–'} → {t or '–'}" for x, (h, t) in p["checkpoints"].items()) or "the same"
            lines.append(f"| {scenario} | {m} | {sr.diff.n} | {sr.fmt(2)} | {sr.wins} / {sr.losses} | {dc.fmt(2)} | {ck} |")
    return lines + [""]


def report_json(report: dict) -> dict:
    def conv(x):
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if hasattr(x, "to_json"):
            return x.to_json()
        return x

    return conv(report)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    """What `clutterbench report` shows (the flags are generated from these fields)."""

    paper: bool = option(False, "put the paper's Tables I-III beside success, displacement and steps")
    failures: bool = option(False, "add the failure attribution (the first disturbing step's cause)")
    track: str = option("auto", "which episodes (auto: all, plus each certificate track present)",
                        choices=("auto", "all", *TRACKS))
    seed: int = option(0, "bootstrap seed", check=nonnegative_int)
    reference: str = option(REFERENCE, "the method every other is paired against")
    against: str = option("", "another run of the same episodes: pair each method here with itself there "
                              "(this run − that run), e.g. new checkpoints against old")
    plots: bool = True

    def __post_init__(self) -> None:
        check_options(self)


def write_report(run: str | Path, out: str | Path | None = None, config: ReportConfig | None = None) -> tuple[str, list[Path]]:
    """Build the report and write ``report.md``, ``report.csv``, ``report.json`` and plots (each atomically)."""
    c = config or ReportConfig()
    rep = build_report(run, c.track, c.seed, c.failures, c.reference)
    if c.against:
        if not Path(c.against).is_dir():
            raise ValueError(f"--against {c.against}: expected another eval run folder, and there is none there")
        rep["against_run"], rep["against"] = str(c.against), against(run, c.against, c.track, c.seed)
    out = Path(out) if out is not None else Path(run)
    out.mkdir(parents=True, exist_ok=True)
    paper, failures, with_plots = c.paper, c.failures, c.plots
    md = markdown(rep, paper, failures) + "\n".join(against_markdown(rep))
    for name, text in (("report.md", md), ("report.csv", csv_text(rep))):
        write_text_atomic(out / name, text)
    write_json_atomic(out / "report.json", report_json(rep))
    pngs = plots(rep, out / "report-plots") if with_plots else []
    return md, pngs
