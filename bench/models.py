"""Model speed on this CPU: training samples/s and inference ms/sample for every registered
architecture (default configs), and the PointNet++ sampling/grouping ops against straightforward
reference implementations (outputs checked equal).

    .venv/bin/python bench/models.py [--archs ldp-particle,rd-gnn] [--steps 5] [--threads 2]
                                     [--data demo-dynamics@0.1.0,demo-directions@0.1.0 --store runs/demo/store --train-steps 30]

Inputs are synthetic scenes at the datasets' sizes (256 particles per object, 4096 scene points,
15 objects, 17 directions); every figure comes from the same run (best of --repeats).

With ``--data``, every listed architecture that trains on one of those datasets is also trained
through the real trainer (``clutterbench.zoo.train.train``: shards read by the project's reader into
memory, batches gathered per step) for ``--train-steps`` steps: training samples/s, the time to load
the split, and the share of the steps' time spent assembling batches (the project's aim: <= 10%).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from clutterbench.models import create_model, list_models
from clutterbench.models.pointnet2 import ball_query, farthest_point_sample, index_points, interpolate
from clutterbench.zoo.tasks import task_for


def scene(b: int, n_obj: int = 15, n_pts: int = 4096, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    centers = torch.rand(b, n_obj, 3, generator=g) * torch.tensor([0.3, 0.3, 0.15])
    labels = torch.randint(0, n_obj, (b, n_pts), generator=g)
    pts = centers[torch.arange(b)[:, None], labels] + 0.02 * torch.randn(b, n_pts, 3, generator=g)
    return pts, labels


def batch_for(role: str, b: int, q: int = 17) -> dict:
    g = torch.Generator().manual_seed(1)
    if role == "dynamics":
        d = torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=1)
        return {"pts_i": 0.03 * torch.randn(b, 256, 3, generator=g), "pts_j": 0.03 * torch.randn(b, 256, 3, generator=g) + 0.05,
                "direction": d, "moved": (torch.rand(b, generator=g) > 0.5).float()}
    pts, labels = scene(b)
    n = torch.full((b,), 15, dtype=torch.long)
    if role == "graph":
        return {"points": pts, "labels": labels, "n_objects": n, "support": (torch.rand(b, 15, 15, generator=g) > 0.9).float()}
    mask = labels == 0
    if role == "direction":
        dirs = torch.nn.functional.normalize(torch.randn(b, q, 3, generator=g), dim=-1)
        dirs[..., 2] = dirs[..., 2].abs()
        return {"points": pts, "mask": mask, "directions": dirs, "scores": torch.rand(b, q, generator=g)}
    if role == "affordance":
        rot = torch.linalg.qr(torch.randn(b, 3, 3, generator=g))[0]
        rot = rot * torch.linalg.det(rot)[:, None, None].sign()
        return {"points": pts, "mask": mask, "point": pts[:, 0], "rotation": rot, "success": torch.ones(b), "safe": torch.zeros(b),
                "disturbance": torch.rand(b, generator=g)}
    if role == "policy":
        return {"points": pts, "labels": labels, "n_objects": n, "target": torch.zeros(b, dtype=torch.long),
                "values": torch.rand(b, 15, q, generator=g)}
    raise ValueError(role)


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_arch(arch: str, steps: int, repeats: int) -> tuple[str, int, int, float, float]:
    torch.manual_seed(0)
    model = create_model(arch)
    task = task_for(model)
    b = 16 if task.role == "dynamics" else 4
    batch = batch_for(task.role, b)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def train_steps():
        model.train()
        for _ in range(steps):
            loss = task.loss(model, batch)
            opt.zero_grad()
            loss.backward()
            opt.step()

    @torch.no_grad()
    def infer():
        model.eval()
        if task.role == "dynamics":
            model.predict_proba(batch["pts_i"], batch["pts_j"], batch["direction"])
        elif task.role == "graph":
            model(batch["points"], batch["labels"], batch["n_objects"])
        elif task.role == "direction":
            model.select(batch["points"], batch["mask"], 16)
        elif task.role == "affordance":
            model.select(batch["points"], batch["mask"], 16)
        else:
            f = model.object_features(batch["points"], batch["labels"], 15)
            model(f, torch.ones(b, 15, dtype=torch.bool), batch["target"])

    train_steps()  # warm-up
    t_train = best_of(train_steps, repeats)
    infer()
    t_inf = best_of(infer, repeats)
    params = sum(p.numel() for p in model.parameters())
    return arch, params, b, steps * b / t_train, 1000 * t_inf / b


def fps_reference(xyz: np.ndarray, m: int) -> np.ndarray:
    """One cloud, plain numpy loop over the chosen points (the textbook algorithm)."""
    chosen = [0]
    d = np.full(len(xyz), np.inf)
    for _ in range(m - 1):
        d = np.minimum(d, ((xyz - xyz[chosen[-1]]) ** 2).sum(1))
        d[chosen] = -1
        chosen.append(int(np.argmax(d)))
    return np.array(chosen)


def ball_reference(radius: float, k: int, xyz: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """One cloud, a Python loop over centers: the first k in-ball points by index, padded."""
    out = np.empty((len(centers), k), np.int64)
    for c, p in enumerate(centers):
        d2 = ((xyz - p) ** 2).sum(1)
        inside = np.flatnonzero(d2 <= radius * radius)[:k]
        if len(inside) == 0:
            inside = np.array([int(np.argmin(d2))])
        out[c] = np.concatenate([inside, np.full(k - len(inside), inside[0])])
    return out


def bench_trainer(arch: str, data: str, store: str | None, steps: int, batch: int) -> tuple[float, float, float] | None:
    """(samples/s, load seconds, data-wait share) of ``steps`` real training steps of ``arch`` on ``data``,
    or None when the architecture does not train on that dataset's kind."""
    import tempfile

    from clutterbench.datasets.registry import open_dataset
    from clutterbench.zoo.train import TrainConfig, train

    ds = open_dataset(data, store=store)
    if task_for(create_model(arch)).kind != ds.kind:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        m = train(arch, ds, Path(tmp) / "ckpt", TrainConfig(epochs=1000, batch_size=batch, max_steps=steps, val_fraction=0.0),
                  progress=False)
    return m["samples_per_s"], m["load_s"], m["data_wait_share"]


COMPACT_LDP = dict(sa_centers=[64, 16], sa_neighbors=[16, 16], sa_mlps=[[32, 64], [64, 128]], global_mlp=[128],
                   fp_mlps=[[64], [64], [64]], head_hidden=[64])  # scripts/quality_runs.sh's compact width


def step_with_reference_ops(repeats: int) -> None:
    """One ldp-particle training step (forward, backward, update) with the PointNet++ ops of before
    issue 14's speed-up (squared distances through a (B, M, N, 3) difference, interpolation by
    gather and sum) against today's, alternating in this run."""
    import clutterbench.models.pointnet2 as P

    today = (P.square_distance, P.interpolate)

    def ref_distance(x, y):
        return (x.unsqueeze(2) - y.unsqueeze(1)).square().sum(-1)

    def ref_interpolate(f, i, w):
        return (P.index_points(f, i) * w.unsqueeze(-1)).sum(2)

    print("\n| ldp-particle training step | batch | reference ops (s) | today's (s) | speed-up |")
    print("|---|---|---|---|---|")
    for name, cfg, b in (("compact", COMPACT_LDP, 64), ("default", {}, 32)):
        model = create_model("ldp-particle", **cfg)
        g = torch.Generator().manual_seed(0)
        pi, pj = torch.randn(b, 256, 3, generator=g) * 0.03, torch.randn(b, 256, 3, generator=g) * 0.03 + 0.05
        d = torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=-1)
        y = torch.randint(0, 2, (b,), generator=g).float()
        opt = torch.optim.SGD(model.parameters(), 0.0)

        def step():
            loss = model.loss(model(pi, pj, d), y)
            opt.zero_grad()
            loss.backward()
            opt.step()

        times = {"ref": [], "today": []}
        try:
            for _ in range(max(3, repeats)):
                for arm, ops in (("ref", (ref_distance, ref_interpolate)), ("today", today)):
                    P.square_distance, P.interpolate = ops
                    times[arm].append(best_of(step, 1))
        finally:
            P.square_distance, P.interpolate = today
        ref, now = float(np.median(times["ref"])), float(np.median(times["today"]))
        print(f"| {name} width | {b} | {ref:.3f} | {now:.3f} | {ref / now:.2f}x |")


def affordance_grouped_step(repeats: int, objects: int = 2, grasps: int = 4) -> None:
    """One affordance training step on ``objects`` x ``grasps`` records: each record through the
    backbone (before issue 15) against the records of one object sharing one backbone pass."""
    torch.manual_seed(0)
    model = create_model("affordance")
    one = batch_for("affordance", objects)
    batch = {k: v.repeat_interleave(grasps, dim=0) for k, v in one.items()}
    group = torch.arange(objects).repeat_interleave(grasps)
    opt = torch.optim.SGD(model.parameters(), 0.0)

    def step(b):
        loss, _ = model.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()

    times = {"each": [], "grouped": []}
    for _ in range(max(3, repeats)):
        times["each"].append(best_of(lambda: step(batch), 1))
        times["grouped"].append(best_of(lambda: step({**batch, "group": group}), 1))
    each, grouped = float(np.median(times["each"])), float(np.median(times["grouped"]))
    n = objects * grasps
    print(f"\n| affordance training step | records | backbone per record (s) | per object (s) | speed-up |")
    print("|---|---|---|---|---|")
    print(f"| {objects} objects x {grasps} grasps | {n} | {each:.2f} | {grouped:.2f} | {each / grouped:.2f}x |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--archs", default=",".join(list_models()))
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--data", help="comma-separated datasets (NAME@VERSION) to train on through the real trainer")
    p.add_argument("--store", help="dataset store of --data (default: the configured one)")
    p.add_argument("--train-steps", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=32)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, {a.threads} threads\n")
    print("| architecture | parameters | batch | training samples/s | inference ms/sample |")
    print("|---|---|---|---|---|")
    for arch in a.archs.split(","):
        name, params, b, sps, ms = bench_arch(arch, a.steps, a.repeats)
        print(f"| {name} | {params:,} | {b} | {sps:.1f} | {ms:.2f} |")
    if a.data:
        print("\n| architecture | data | batch | training samples/s (real trainer) | load split (s) | data wait share |")
        print("|---|---|---|---|---|---|")
        for data in a.data.split(","):
            for arch in a.archs.split(","):
                r = bench_trainer(arch, data, a.store, a.train_steps, a.batch_size)
                if r is not None:
                    print(f"| {arch} | {data} | {a.batch_size} | {r[0]:.1f} | {r[1]:.1f} | {r[2]:.1%} |")

    step_with_reference_ops(a.repeats)
    if "affordance" in a.archs.split(","):
        affordance_grouped_step(a.repeats)
    print("\n| op | size | batched torch (ms) | reference (ms) | speed-up | same output |")
    print("|---|---|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for b, n, m in ((8, 512, 128), (8, 4096, 512)):
        xyz = torch.rand(b, n, 3, generator=g)
        t_fast = best_of(lambda: farthest_point_sample(xyz, m), a.repeats)
        ref = None

        def run_ref():
            nonlocal ref
            ref = np.stack([fps_reference(x, m) for x in xyz.numpy()])

        t_ref = best_of(run_ref, 1)
        same = np.array_equal(farthest_point_sample(xyz, m).numpy(), ref)
        print(f"| farthest point sampling | B={b}, N={n}, m={m} | {1000 * t_fast:.1f} | {1000 * t_ref:.1f} | {t_ref / t_fast:.1f}x | {same} |")
    for b, n, m, k, r in ((8, 512, 128, 16, 0.2), (8, 4096, 512, 32, 0.1)):
        xyz = torch.rand(b, n, 3, generator=g)
        centers = xyz[:, :m]
        t_fast = best_of(lambda: ball_query(r, k, xyz, centers), a.repeats)
        ref = None

        def run_ref():
            nonlocal ref
            ref = np.stack([ball_reference(r, k, x, c) for x, c in zip(xyz.numpy(), centers.numpy())])

        t_ref = best_of(run_ref, 1)
        same = np.array_equal(ball_query(r, k, xyz, centers).numpy(), ref)
        print(f"| ball query | B={b}, N={n}, M={m}, k={k} | {1000 * t_fast:.1f} | {1000 * t_ref:.1f} | {t_ref / t_fast:.1f}x | {same} |")
    # feature propagation's 3-NN interpolation, forward + backward: the dense batched matmul against the
    # gather-and-sum it replaced (the same values up to float rounding)
    for b, n, m, c in ((64, 512, 64, 64), (32, 512, 128, 128)):
        feats = torch.randn(b, m, c, generator=g, requires_grad=True)
        idx = torch.stack([torch.randperm(m, generator=g)[:3] for _ in range(b * n)]).reshape(b, n, 3)
        w = torch.rand(b, n, 3, generator=g)
        w = w / w.sum(-1, keepdim=True)

        def fwd_bwd(fn):
            fn(feats, idx, w).square().sum().backward()

        def gather(f, i, ww):
            return (index_points(f, i) * ww.unsqueeze(-1)).sum(2)

        t_fast = best_of(lambda: fwd_bwd(interpolate), a.repeats)
        t_ref = best_of(lambda: fwd_bwd(gather), a.repeats)
        same = bool(torch.allclose(interpolate(feats, idx, w), gather(feats, idx, w), atol=1e-5))
        print(f"| 3-NN interpolation, forward + backward | B={b}, N={n}, M={m}, C={c} | {1000 * t_fast:.1f} | {1000 * t_ref:.1f} | "
              f"{t_ref / t_fast:.1f}x | {same} (atol 1e-5) |")


if __name__ == "__main__":
    main()
