"""The gripper testbed: does the hand hold what it picks up?

Every object category alone on the table, at several sizes and resting poses (each object a fresh
draw of its category's sizes, dropped in a random orientation and settled to its canonical rest).
The analytic planner (:func:`~clutterbench.datagen.grasp_candidates.analytic_grasps`) plans from
ray-cast views of it (:data:`VIEWS` cameras on a ring); each of its grasps is executed in a fresh scene: approach, close, lift
``lift`` m straight up, retrieve ``distance`` m along each tilted and horizontal probe direction, and
the grasp holds when the object followed and ended within the hand's slip tolerance of where the
fingers closed on it (:func:`~clutterbench.datagen.gripper.execute_grasp`). An object that is wider
than the hand's opening across every horizontal axis is out of reach and counted apart.

``clutterbench testbed`` writes, into ``--out``: ``units/<category>-<i>.json`` (one object's grasps,
written atomically; a rerun reads back the units made from the same inputs and refuses others),
``results.json`` and ``results.csv`` (per category: objects, out of reach, grasps, held, hold rate
with its 95% Wilson interval, by grasp kind, the failures by reason) and ``hold_rates.png``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

from ..common.configs import check_options, key_values, nonnegative_int, option, positive_int
from ..common.directions import hemisphere_directions
from ..common.stats import wilson
from ..datagen.clutter import ClutterSpec, random_quaternion, settle_spec
from ..datagen.grasp_candidates import analytic_grasps
from ..datagen.gripper import GRASPS, GRIPPER, HandConfig, execute_grasp
from ..datagen.objects import CATEGORIES, build_geometry, sample_spec
from ..datagen.observe import observe
from ..datagen.sim import PullConfig, Sim
from ..datasets.manifest import write_json_atomic, write_text_atomic

BAR = 0.95  # the bar: share of grasps held in every category that fits the hand
# the planner sees the object from this many ray-cast cameras on a ring: the testbed measures the hand,
# and one view hides the far side, so its extent along the view (a mug's handle) is guessed wrong
VIEWS = 4
UNIT_FORMAT = 1


def _categories(label: str, v) -> None:
    unknown = [c for c in v.split(",") if c and c not in CATEGORIES]
    if unknown:
        raise ValueError(f"{label}: unknown categor{'ies' if len(unknown) > 1 else 'y'} {', '.join(unknown)}; "
                         f"expected some of {', '.join(CATEGORIES)}")


def parse_hand(text: str) -> dict:
    """``solver_iterations=0,finger_stiffness=2000`` -> HandConfig overrides (one sentence when wrong)."""
    kinds = {f.name: float for f in dataclasses.fields(HandConfig)}
    kinds.update(solver_iterations=int, table_clearance=lambda v: None if v == "none" else float(v))
    try:
        return key_values(text, kinds)
    except ValueError as e:
        raise ValueError(f"hand: {e}") from None


def _hand(label: str, v) -> None:
    parse_hand(v)


@dataclasses.dataclass(frozen=True)
class TestbedConfig:
    objects: int = option(8, "objects per category, each a fresh size and resting pose", check=positive_int)
    seed: int = option(0, "seed of the sizes and drop orientations", check=nonnegative_int)
    categories: str = option("", "comma-separated categories", check=_categories, default_text="all 16")
    gripper: int = option(GRIPPER, "the hand and grasp execution (datagen/gripper.py GRASPS)", choices=tuple(GRASPS))
    hand: str = option("", "an ablation: KEY=VALUE,... overrides of the gripper's hand (datagen/gripper.py HandConfig, "
                       "e.g. solver_iterations=0)", check=_hand, default_text="none")
    lift: float = 0.20  # m straight up after closing
    distance: float = 0.30  # m along each direction after the lift
    directions: int = 17  # the probe grid; every direction but straight up is retrieved along

    def __post_init__(self) -> None:
        check_options(self)

    def category_list(self) -> list[str]:
        return [c for c in self.categories.split(",") if c] or list(CATEGORIES)

    def grasp(self):
        steps = int(round(PullConfig().steps * self.distance / PullConfig().distance))  # the probes' speed
        base = GRASPS[self.gripper]
        return dataclasses.replace(base, lift=self.lift, hand=dataclasses.replace(base.hand, **parse_hand(self.hand)),
                                   retrieve=dataclasses.replace(PullConfig(), distance=self.distance, steps=steps,
                                                                max_distance=max(self.distance, PullConfig().max_distance)))


def place_alone(category: str, index: int, seed: int) -> ClutterSpec:
    """Object ``index`` of a category: its own size draw, dropped in a random orientation, at rest."""
    rng = np.random.default_rng([seed, list(CATEGORIES).index(category), index])
    spec = sample_spec(category, rng)
    geom = build_geometry(spec)
    lift = float(np.linalg.norm(geom.extent())) / 2 + 0.01
    dropped = Sim.from_poses([geom], np.array([[0.0, 0.0, lift, *random_quaternion(rng)]]))
    dropped.settle(max_steps=1200)
    return settle_spec(ClutterSpec("testbed", seed, [spec], dropped.poses()), f"testbed {category} {index}")


def unit_inputs(cfg: TestbedConfig, category: str, index: int) -> dict:
    from .. import __version__

    return {"format": UNIT_FORMAT, "category": category, "index": index, "seed": cfg.seed, "gripper": cfg.gripper,
            **({"hand": cfg.hand} if cfg.hand else {}), "grasp": json.loads(json.dumps(dataclasses.asdict(cfg.grasp()))),
            "lift": cfg.lift, "distance": cfg.distance, "directions": cfg.directions, "code_version": __version__}


def run_unit(cfg: TestbedConfig, category: str, index: int) -> dict:
    """One object: its rest pose, the planner's grasps and every grasp's outcome per direction."""
    spec = place_alone(category, index, cfg.seed)
    geom = spec.geometries()[0]
    obs = observe("raycast", [geom], spec.poses, num_points=2048, seed=index, views=VIEWS)
    pts = obs.object_points(0).astype(np.float64)
    grasp = cfg.grasp()
    out = {"inputs": unit_inputs(cfg, category, index), "object": spec.objects[0].to_json(),
           "pose": spec.poses[0].tolist(), "mass_kg": geom.mass, "visible_points": len(pts), "grasps": []}
    for cand in analytic_grasps(pts, grasp.hand) if len(pts) >= 3 else []:
        for k, d in enumerate(hemisphere_directions(cfg.directions)[1:], start=1):
            sim = Sim.from_poses([geom], spec.poses, physics=grasp.retrieve.physics)
            r = execute_grasp(sim, 0, cand.point, cand.rotation, d, grasp, cand.opening)
            out["grasps"].append({"kind": cand.kind, "direction": k, "width_m": cand.width, "opening_m": cand.opening,
                                  "held": bool(r.success), "reason": r.reason, "slip_m": r.slip, "followed_m": r.lifted})
    return out


def _unit(out: Path, cfg: TestbedConfig, category: str, index: int) -> dict:
    """Run one unit, or read it back when it was made from the same inputs (refused otherwise)."""
    path = out / "units" / f"{category}-{index:03d}.json"
    inputs = unit_inputs(cfg, category, index)
    if path.exists():
        rec = json.loads(path.read_text())
        old = rec.get("inputs") or {}
        if old != inputs:
            key = next((k for k in inputs if old.get(k) != inputs[k]), "format")
            raise ValueError(f"{path} was made with {key} {old.get(key)!r}, this run asks for {inputs[key]!r}; "
                             "rerun with the same settings or choose another --out")
        return rec
    rec = run_unit(cfg, category, index)
    write_json_atomic(path, rec)
    return rec


def summarise(cfg: TestbedConfig, units: list[dict]) -> dict:
    """Per category: objects, out of reach, grasps held of tried with 95% Wilson intervals (all and
    per kind), failures by reason; and whether every category that fits the hand meets :data:`BAR`."""
    rows = []
    for cat in cfg.category_list():
        us = [u for u in units if u["inputs"]["category"] == cat]
        grasps = [g for u in us for g in u["grasps"]]
        held = sum(g["held"] for g in grasps)
        row = {"category": cat, "objects": len(us), "out_of_reach": sum(1 for u in us if not u["grasps"]),
               "grasps": len(grasps), "held": held, "hold_rate": held / len(grasps) if grasps else None}
        row["ci_low"], row["ci_high"] = wilson(row["hold_rate"], len(grasps)) if grasps else (None, None)
        for kind in ("top", "side"):
            gk = [g for g in grasps if g["kind"] == kind]
            row[f"{kind}_grasps"], row[f"{kind}_held"] = len(gk), sum(g["held"] for g in gk)
        reasons: dict[str, int] = {}
        for g in grasps:
            if not g["held"]:
                key = g["reason"].split(" (")[0]
                reasons[key] = reasons.get(key, 0) + 1
        row["failures"] = "; ".join(f"{k}: {v}" for k, v in sorted(reasons.items()))
        rows.append(row)
    reachable = [r for r in rows if r["grasps"]]
    return {"config": dataclasses.asdict(cfg), "bar": BAR, "rows": rows,
            "bar_met": bool(reachable) and all(r["hold_rate"] >= BAR for r in reachable),
            "out_of_reach": [r["category"] for r in rows if not r["grasps"]]}


def table(summary: dict) -> str:
    lines = ["| category | objects | out of reach | grasps | held | hold rate [95% CI] | top held | side held | failures |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        rate = f"{r['hold_rate']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]" if r["grasps"] else "-"
        lines.append(f"| {r['category']} | {r['objects']} | {r['out_of_reach']} | {r['grasps']} | {r['held']} | {rate} | "
                     f"{r['top_held']}/{r['top_grasps']} | {r['side_held']}/{r['side_grasps']} | {r['failures'] or '-'} |")
    return "\n".join(lines)


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = np.arange(len(rows))
    for i, r in enumerate(rows):
        if r["grasps"]:
            ax.bar(i, r["hold_rate"], color="tab:blue")
            ax.errorbar(i, r["hold_rate"], yerr=[[max(0.0, r["hold_rate"] - r["ci_low"])], [max(0.0, r["ci_high"] - r["hold_rate"])]],
                        color="black", capsize=3)
        else:
            ax.text(i, 0.02, "out of reach", rotation=90, ha="center", va="bottom", fontsize=8, color="gray")
    ax.axhline(summary["bar"], color="tab:red", linestyle="--", linewidth=1, label=f"bar {summary['bar']:.2f}")
    ax.set_xticks(x, [f"{r['category']}\n(n={r['grasps']})" for r in rows], fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("grasps held (95% CI)")
    cfg = summary["config"]
    ax.set_title(f"gripper {cfg['gripper']}{' (' + cfg['hand'] + ')' if cfg['hand'] else ''} alone on the table: lift {cfg['lift']:.2f} m, then {cfg['distance']:.2f} m "
                 f"along {cfg['directions'] - 1} directions", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def run_testbed(cfg: TestbedConfig, out: str | Path, workers: int = 1, progress: bool = True) -> dict:
    """Every unit (in ``workers`` processes), then the summary files; returns the summary."""
    from tqdm import tqdm

    from ..common.executors import make_executor

    out = Path(out)
    (out / "units").mkdir(parents=True, exist_ok=True)
    jobs = [(c, i) for c in cfg.category_list() for i in range(cfg.objects)]
    ex = make_executor("local", workers)
    try:
        handles = [ex.submit(_unit, out, cfg, c, i) for c, i in jobs]
        units = []
        for h in tqdm(handles, desc="testbed", unit="object", disable=not progress):
            units.append(ex.result(h))
    finally:
        ex.shutdown()
    summary = summarise(cfg, units)
    write_json_atomic(out / "results.json", summary)
    buf = io.StringIO()
    fields = [k for k in summary["rows"][0] if k != "failures"] + ["failures"]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(summary["rows"])
    write_text_atomic(out / "results.csv", buf.getvalue())
    plot(summary, out / "hold_rates.png")
    return summary


__all__ = ["BAR", "TestbedConfig", "place_alone", "run_testbed", "run_unit", "summarise", "table"]
