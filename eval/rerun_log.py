"""One rerun recording (``.rrd``) per episode.

Entities, on the ``step`` timeline:

- ``world/points``         the observed cloud, class id = object id (coloured per object)
- ``world/support``        3-D arrows from supporter to supported object (centroids)
- ``world/action``         the chosen retrieval direction at the manipulated object
- ``world/grasp``          gripper execution: the grasp point and the approach axis (green: held)
- ``graph``                the support graph as graph nodes and edges
- ``displacement/obj_<k>`` each object's translation in that step (cm)
- ``log``                  the decisions as text
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40], [128, 0, 0],
     [170, 255, 195], [128, 128, 0], [255, 215, 180], [0, 0, 128], [128, 128, 128], [255, 255, 255]], dtype=np.uint8)


class EpisodeRecorder:
    def __init__(self, path: str | Path, episode: str, n_objects: int, target: int, categories: list[str]):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self.rec = rr.RecordingStream("clutterbench", recording_id=episode)
        self.rec.save(str(self.tmp))
        labels = [rr.AnnotationInfo(id=k, label=f"{k}:{categories[k]}" + (" (target)" if k == target else ""),
                                    color=PALETTE[k % len(PALETTE)].tolist()) for k in range(n_objects)]
        self.rec.log("world", rr.AnnotationContext(labels), static=True)
        self.rec.log("log", rr.TextLog(f"episode {episode}: {n_objects} objects, target {target} ({categories[target]})"), static=True)
        self.n, self.target, self.categories = n_objects, target, categories

    def step(self, k: int, obs, action, graph_json: dict | None, result=None, log: list[str] | None = None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=k)
        rec.log("world/points", rr.Points3D(obs.points, class_ids=obs.labels, radii=0.002))
        cent = {int(o): obs.object_points(o).mean(0) for o in obs.visible()}
        if graph_json is not None:
            edges = [(i, j) for i, j in graph_json["edges"] if i in cent and j in cent]
            nodes = sorted({int(x) for e in graph_json["edges"] for x in e} | {graph_json["target"]})
            rec.log("graph", rr.GraphNodes([str(v) for v in nodes], labels=[f"{v}:{self.categories[v]}" for v in nodes],
                                           colors=[PALETTE[v % len(PALETTE)] for v in nodes]))
            rec.log("graph", rr.GraphEdges([(str(i), str(j)) for i, j in graph_json["edges"]], graph_type="directed"))
            if edges:
                o = np.array([cent[i] for i, _ in edges])
                v = np.array([cent[j] for _, j in edges]) - o
                rec.log("world/support", rr.Arrows3D(origins=o, vectors=v, colors=[[255, 255, 255]] * len(edges),
                                                     labels=[f"{i}->{j}" for i, j in edges]))
            else:
                rec.log("world/support", rr.Clear(recursive=False))
        if action.obj in cent:
            rec.log("world/action", rr.Arrows3D(origins=[cent[action.obj]], vectors=[np.asarray(action.direction) * 0.1],
                                                colors=[[255, 0, 0]], labels=[f"retrieve {action.obj}"]))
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
        for line in log or []:
            rec.log("log", rr.TextLog(line))
        if result is not None:
            for o, dt in enumerate(result.translation):
                if dt is not None:
                    rec.log(f"displacement/obj_{o}", rr.Scalars(dt * 100.0))
            if result.grasp is not None and not result.grasp["success"]:
                rec.log("log", rr.TextLog(f"step {k}: grasp on {result.obj} failed ({result.grasp['reason']})", level="WARN"))
            if result.moved:
                rec.log("log", rr.TextLog(f"step {k}: objects {result.moved} moved", level="WARN"))
            if result.fell:
                rec.log("log", rr.TextLog(f"step {k}: objects {result.fell} fell off the table and were taken away",
                                          level="WARN"))

    def close(self, summary: str) -> Path:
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
