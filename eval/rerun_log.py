"""One rerun recording (``.rrd``) per episode, with its layout (a blueprint) saved inside.

Entities, on the ``step`` timeline (step k shows the state before action k; the last step, the
state after the last action):

- ``world/points``         the observed cloud, class id = object id (coloured per object)
- ``world/support``        the method's predicted support edges as 3-D arrows, supporter -> supported
                           object (centroids), orange
- ``world/truth``          the ground-truth support edges of the first state, teal (when known)
- ``world/action``         the chosen retrieval direction at the manipulated object, red
- ``world/grasp``          gripper execution: the grasp point and the approach axis (green: held)
- ``world/hand/<phase>``   gripper execution: the hand's palm and fingers as boxes at the pre-grasp
                           pose, where the fingers closed and at the end of the motion (green: held,
                           orange: failed; the pre-grasp pose grey)
- ``world/hand/path``      the palm's path through the grasp, lift and retrieval
- ``world/hand/pads``      where the pads touched the object when they closed
- ``graph``                the predicted support graph as graph nodes and edges
- ``displacement/obj_<k>`` each object's translation in that step (cm), in one plot with
- ``displacement/moved``   the movement threshold (1 cm), so that millimetre noise never fills the plot
- ``log``                  the decisions as text, from the header at step 0 to the summary

The blueprint opens a 3-D view, the graph, the displacement plot and the decisions log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40], [128, 0, 0],
     [170, 255, 195], [128, 128, 0], [255, 215, 180], [0, 0, 128], [128, 128, 128], [255, 255, 255]], dtype=np.uint8)
PREDICTED, TRUTH, ACTION = [255, 120, 0], [0, 150, 160], [220, 0, 0]  # readable on the viewer's light and dark themes
HELD, FAILED, PREGRASP = [0, 200, 0], [255, 128, 0], [170, 170, 170]  # the hand's boxes


def blueprint():
    """The layout saved with every recording."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="pile", origin="world"),
            rrb.Vertical(rrb.GraphView(name="predicted support graph", origin="graph"),
                         rrb.TimeSeriesView(name="displacement per step (cm)", origin="displacement"),
                         rrb.TextLogView(name="decisions", origin="log")),
            column_shares=[3, 2]),
        collapse_panels=True)


class EpisodeRecorder:
    def __init__(self, path: str | Path, episode: str, n_objects: int, target: int, categories: list[str],
                 truth_edges: list | None = None, moved_cm: float = 1.0):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self.rec = rr.RecordingStream("clutterbench", recording_id=episode)
        self.rec.save(str(self.tmp), default_blueprint=blueprint())
        labels = [rr.AnnotationInfo(id=k, label=f"{k}:{categories[k]}" + (" (target)" if k == target else ""),
                                    color=PALETTE[k % len(PALETTE)].tolist()) for k in range(n_objects)]
        self.rec.log("world", rr.AnnotationContext(labels), static=True)
        self.rec.log("displacement/moved", rr.SeriesLines(colors=[[150, 150, 150]], names=["moved threshold"]), static=True)
        # timed, not static: static data on an entity would hide every later entry of the log
        self.rec.set_time("step", sequence=0)
        self.rec.log("log", rr.TextLog(f"episode {episode}: {n_objects} objects, target {target} ({categories[target]})"))
        self.n, self.target, self.categories, self.moved_cm = n_objects, target, categories, moved_cm
        self.truth = [tuple(map(int, e)) for e in truth_edges] if truth_edges is not None else None
        self.steps = 0

    def _arrows(self, entity: str, edges: list, cent: dict, colour: list, tag: str) -> None:
        edges = [(i, j) for i, j in edges if i in cent and j in cent]
        if not edges:
            self.rec.log(entity, self.rr.Clear(recursive=False))
            return
        o = np.array([cent[i] for i, _ in edges])
        v = np.array([cent[j] for _, j in edges]) - o
        self.rec.log(entity, self.rr.Arrows3D(origins=o, vectors=v, colors=[colour] * len(edges), radii=0.003,
                                              labels=[f"{tag} {i}->{j}" for i, j in edges]))

    def _state(self, k: int, obs) -> dict:
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=k)
        rec.log("world/points", rr.Points3D(obs.points, class_ids=obs.labels, radii=0.002))
        cent = {int(o): obs.object_points(o).mean(0) for o in obs.visible()}
        if self.truth is not None:
            self._arrows("world/truth", self.truth if k == 0 else [], cent, TRUTH, "truth")
        return cent

    def step(self, k: int, obs, action, graph_json: dict | None, result=None, log: list[str] | None = None) -> None:
        rr, rec = self.rr, self.rec
        cent = self._state(k, obs)
        self.steps = k + 1
        if graph_json is not None:
            nodes = sorted({int(x) for e in graph_json["edges"] for x in e} | {graph_json["target"]})
            rec.log("graph", rr.GraphNodes([str(v) for v in nodes], labels=[f"{v}:{self.categories[v]}" for v in nodes],
                                           colors=[PALETTE[v % len(PALETTE)] for v in nodes]))
            rec.log("graph", rr.GraphEdges([(str(i), str(j)) for i, j in graph_json["edges"]], graph_type="directed"))
            self._arrows("world/support", [tuple(e) for e in graph_json["edges"]], cent, PREDICTED, "predicted")
        if action.obj in cent:
            rec.log("world/action", rr.Arrows3D(origins=[cent[action.obj]], vectors=[np.asarray(action.direction) * 0.1],
                                                colors=[ACTION], radii=0.004, labels=[f"retrieve {action.obj}"]))
        grasp = getattr(action, "grasp", None)
        if grasp is not None:
            p = np.asarray(grasp["point"], float)
            z = np.asarray(grasp["rotation"], float)[:, 2]
            ok = bool(result.grasp["success"]) if result is not None and result.grasp else None
            colour = [0, 255, 0] if ok else ([255, 128, 0] if ok is False else [200, 200, 200])
            rec.log("world/grasp", rr.Arrows3D(origins=[p - 0.08 * z], vectors=[0.08 * z], colors=[colour],
                                               labels=[f"grasp {action.obj}" + ("" if ok is None else (": held" if ok else ": failed"))]))
        else:
            rec.log("world/grasp", rr.Clear(recursive=False))
        self._hand((result.grasp or {}).get("hand") if result is not None else None,
                   bool(result.grasp["success"]) if result is not None and result.grasp else None)
        for line in log or []:
            rec.log("log", rr.TextLog(line))
        if result is not None:
            rec.log("displacement/moved", rr.Scalars(self.moved_cm))
            for o, dt in enumerate(result.translation):
                if dt is not None and np.isfinite(dt):
                    rec.log(f"displacement/obj_{o}", rr.Scalars(dt * 100.0))
            if result.grasp is not None and not result.grasp["success"]:
                rec.log("log", rr.TextLog(f"step {k}: grasp on {result.obj} failed ({result.grasp['reason']})", level="WARN"))
            if result.moved:
                rec.log("log", rr.TextLog(f"step {k}: objects {result.moved} moved", level="WARN"))
            if result.fell:
                rec.log("log", rr.TextLog(f"step {k}: objects {result.fell} fell off the table and were taken away",
                                          level="WARN"))

    def _hand(self, trace: dict | None, held: bool | None) -> None:
        """The gripper of this step (``GraspOutcome.trace``): its boxes per phase, the palm's path, the pads."""
        rr, rec = self.rr, self.rec
        rec.log("world/hand", rr.Clear(recursive=True))
        if not trace:
            return
        colour = HELD if held else FAILED
        for ph in trace.get("phases", []):
            boxes = ph["boxes"]
            q = [[b["quaternion"][1], b["quaternion"][2], b["quaternion"][3], b["quaternion"][0]] for b in boxes]  # xyzw
            rec.log(f"world/hand/{ph['phase']}", rr.Boxes3D(
                centers=[b["center"] for b in boxes], half_sizes=[b["half_size"] for b in boxes],
                quaternions=[rr.Quaternion(xyzw=x) for x in q], colors=[PREGRASP if ph["phase"] == "pre-grasp" else colour] * len(boxes),
                labels=[ph["phase"] if b["link"] == "rx" else "" for b in boxes], radii=0.001))
        if len(trace.get("path", [])) >= 2:
            rec.log("world/hand/path", rr.LineStrips3D([trace["path"]], colors=[colour], radii=0.002, labels=["palm path"],
                                                       show_labels=False))
        if trace.get("pads"):
            rec.log("world/hand/pads", rr.Points3D(trace["pads"], colors=[colour], radii=0.004, show_labels=False,
                                                    labels=["pads closed here"] * len(trace["pads"])))

    def final(self, obs) -> None:
        """The state after the last action: the cloud, and no arrows of a step that is over."""
        self._state(self.steps, obs)
        for entity in ("world/support", "world/action", "world/grasp"):
            self.rec.log(entity, self.rr.Clear(recursive=False))
        self.rec.log("world/hand", self.rr.Clear(recursive=True))

    def close(self, summary: str) -> Path:
        self.rec.set_time("step", sequence=self.steps)
        self.rec.log("log", self.rr.TextLog(summary))
        self.rec.flush()
        self.rec.disconnect()
        self.tmp.replace(self.path)
        return self.path


def recording_entities(path: str | Path) -> set[str]:
    """Entity paths stored in a ``.rrd`` file (read back with rerun's own reader)."""
    from rerun.chunk import RrdReader

    summary = str(RrdReader(str(path)).store().summary())
    return {line.split()[0] for line in summary.splitlines() if line.startswith("/")}


def recording_rows(path: str | Path) -> dict[str, dict[str, int]]:
    """Rows per entity of a ``.rrd`` file, split into ``static`` and ``timed`` (read back with rerun's
    own reader), and ``blueprints``: how many layouts the file carries."""
    import re

    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out: dict[str, dict[str, int]] = {}
    for line in str(reader.store().summary()).splitlines():
        m = re.match(r"(/\S*) rows=(\d+) static=(True|False)", line)
        if m:
            row = out.setdefault(m.group(1), {"static": 0, "timed": 0})
            row["static" if m.group(3) == "True" else "timed"] += int(m.group(2))
    out["blueprints"] = {"static": len(reader.blueprints()), "timed": 0}
    return out
