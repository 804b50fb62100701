"""A generator killed with SIGKILL at random moments and restarted ends with the same bytes as an
uninterrupted run: no record duplicated or missing, nothing half-written looking complete."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from clutterbench.datasets.manifest import MANIFEST, verify

TINY_VERSION = "0.1.0"

KINDS = ("clutters", "directions", "dynamics", "grasps")


def _cli_args(store, t):
    return [sys.executable, "-m", "clutterbench.cli", "datagen", "all", "--scenario", t["scenario"], "--clutters", str(t["train_clutters"]),
            "--test-clutters", str(t["test_clutters"]), "--seed", str(t["seed"]), "--directions", str(t["directions"]),
            "--points", str(t["num_points"]), "--particles", str(t["particles"]), "--shard-size", str(t["shard_size"]),
            "--grasps", str(t["grasps"]), "--version", TINY_VERSION, "--store", str(store), "--quiet"]


def _check_nothing_looks_complete_unless_it_is(store):
    for kind in KINDS:
        d = store / f"demo-{kind}" / TINY_VERSION
        if (d / MANIFEST).is_file():
            assert verify(d) == [], f"{d} has a manifest but does not verify"
        for p in d.glob("*.tar") if d.is_dir() else []:
            assert p.stat().st_size % 512 == 0, f"{p} is a torn shard under its final name"


def _markers(store):
    """Finished work units on disk now. The generator removes a stage's work folder when the stage is
    done, possibly while this globs it: then look again."""
    while True:
        try:
            return len(list(store.glob("*/*.partial/units/*/*.json")))
        except FileNotFoundError:
            continue


def _kill_and_resume(store, t, kills, rng, max_delay):
    """Each run is killed either after a random delay or right after a random number (1-3) of
    further work units finished (so kills land inside stages, not only in start-up); the first run
    always the second way, and it waits for its units however slowly a loaded machine starts the
    generator (a fixed delay can end inside the imports of every run)."""
    interrupted = mid_stage = 0
    for k in range(kills):
        proc = subprocess.Popen(_cli_args(store, t), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if k > 0 and rng.random() < 0.5:
            time.sleep(float(rng.uniform(0.3, max_delay)))
        else:
            goal, deadline = _markers(store) + int(rng.integers(1, 4)), time.time() + 300.0
            while proc.poll() is None and _markers(store) < goal and time.time() < deadline:
                time.sleep(0.005)
        if proc.poll() is None:
            mid_stage += _markers(store) > 0  # some units of a stage done, stage unfinished
            os.kill(proc.pid, signal.SIGKILL)
            interrupted += 1
        proc.wait()
        _check_nothing_looks_complete_unless_it_is(store)
    r = subprocess.run(_cli_args(store, t), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert interrupted >= 1 and mid_stage >= 1, f"no kill landed inside a stage (interrupted {interrupted}, mid-stage {mid_stage})"
    return interrupted


def _assert_same_bytes(store, tiny):
    for kind in KINDS:
        d = store / f"demo-{kind}" / TINY_VERSION
        ref = tiny[kind].dir
        assert (d / MANIFEST).read_bytes() == (ref / MANIFEST).read_bytes(), kind
        for s in tiny[kind].manifest["shards"]:
            assert (d / s["file"]).read_bytes() == (ref / s["file"]).read_bytes(), s["file"]
        assert sorted(p.name for p in d.iterdir()) == sorted(p.name for p in ref.iterdir() if p.name != "datasheet.md")
        assert not (d.parent / f"{TINY_VERSION}.partial").exists(), "the work folder is removed once the manifest is written"


def test_sigkill_at_random_moments_then_resume_gives_identical_bytes(tmp_path, tiny, tiny_cfg):
    store = tmp_path / "store"
    _kill_and_resume(store, tiny_cfg.to_json(), kills=4, rng=np.random.default_rng(0), max_delay=6.0)
    _assert_same_bytes(store, tiny)


@pytest.mark.slow
def test_many_sigkills(tmp_path, tiny, tiny_cfg):
    for trial in range(3):
        store = tmp_path / f"store{trial}"
        _kill_and_resume(store, tiny_cfg.to_json(), kills=10, rng=np.random.default_rng(100 + trial), max_delay=4.0)
        _assert_same_bytes(store, tiny)
