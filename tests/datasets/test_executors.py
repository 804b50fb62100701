"""Every executor gives the same bytes: serial, a local process pool, and Ray."""

import pytest

from clutterbench.common.executors import make_executor
from clutterbench.datagen.pipeline import generate_all


def test_ray_executor_same_bytes_as_local(tiny, tiny_cfg, tmp_path):
    import ray

    try:
        out = generate_all(tiny_cfg, "0.1.0", tmp_path, workers=2, executor="ray", progress=False,
                           stages=("clutters", "directions"))
    finally:
        ray.shutdown()
    for kind, ds in out.items():
        assert (ds.dir / "manifest.json").read_bytes() == (tiny[kind].dir / "manifest.json").read_bytes(), kind
        for s in ds.manifest["shards"]:
            assert (ds.dir / s["file"]).read_bytes() == (tiny[kind].dir / s["file"]).read_bytes(), s["file"]


def test_bad_executor_and_workers():
    with pytest.raises(ValueError, match="unknown executor 'dask'; expected one of local, ray"):
        make_executor("dask", 2)
    with pytest.raises(ValueError, match="workers must be a positive integer, got 0"):
        make_executor("local", 0)


def _outcome(records):
    keep = ("method", "episode", "success", "steps", "displacement_cm", "queries", "relation_success", "direction_success")
    return [({k: r[k] for k in keep}, [(s["obj"], s["direction"]) for s in r["step_records"]]) for r in records]


def test_evaluator_runs_episodes_on_ray_like_locally(tiny, tmp_path):
    """The evaluator's episode jobs on Ray give the same episodes as in-process (recordings travel back as bytes)."""
    import ray

    from clutterbench.eval.runner import ChecksConfig, EvalConfig, evaluate

    kw = dict(progress=False, checks=ChecksConfig(relation_sources=1, direction_q=3))
    local = evaluate(tiny["directions"], ["naive", "oracle-up"], tmp_path / "local", config=EvalConfig(**kw))
    try:
        remote = evaluate(tiny["directions"], ["naive", "oracle-up"], tmp_path / "ray",
                          config=EvalConfig(executor="ray", workers=2, **kw))
    finally:
        ray.shutdown()
    assert _outcome(remote["records"]) == _outcome(local["records"])
    assert len(list((tmp_path / "ray").glob("recordings/*/*.rrd"))) == 2


def _dies_once(marker: str, value: int) -> int:
    """A job whose first try kills its own worker process (as the OOM killer or a user would)."""
    import os
    import signal
    from pathlib import Path

    m = Path(marker)
    if not m.exists():
        m.write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)
    return value * 10


def test_a_killed_pool_worker_is_replaced_and_the_unfinished_jobs_resubmitted(tmp_path, capsys):
    ex = make_executor("local", 2)
    try:
        handles = [ex.submit(_dies_once, str(tmp_path / "marker"), k) for k in range(6)]
        assert [ex.result(h) for h in handles] == [0, 10, 20, 30, 40, 50]
    finally:
        ex.shutdown()
    assert "a worker process died; restarting the pool" in capsys.readouterr().err


def _always_dies() -> int:
    import os
    import signal

    os.kill(os.getpid(), signal.SIGKILL)
    return 0


def test_a_job_that_always_kills_its_worker_ends_with_one_sentence():
    ex = make_executor("local", 2)
    try:
        with pytest.raises(RuntimeError, match="worker processes died repeatedly.*rerun the same command to resume"):
            ex.result(ex.submit(_always_dies))
    finally:
        ex.shutdown()
