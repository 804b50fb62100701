"""`clutterbench eval` killed with SIGKILL at random moments, and a run whose pool worker is killed,
end with the same results as an uninterrupted run (apart from the timings)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow

METHODS = "naive,oracle-up,oracle"


def _cmd(store, out, *extra):
    return [sys.executable, "-m", "clutterbench.cli", "eval", "--data", "demo-directions@0.1.0", "--store", str(store),
            "--methods", METHODS, "--out", str(out), "--quiet", "--relation-sources", "1", "--direction-q", "3", *extra]


def _untimed(obj):
    """A record or results file without what legitimately differs between runs: timings and provenance."""
    if isinstance(obj, dict):
        return {k: _untimed(v) for k, v in obj.items() if not (k.startswith("time") or k == "provenance")}
    if isinstance(obj, list):
        return [_untimed(v) for v in obj]
    return obj


def _state(out):
    res = json.loads((out / "results.json").read_text())
    recs = {str(p.relative_to(out)): _untimed(json.loads(p.read_text())) for p in sorted(out.glob("episodes/*/*.json"))}
    return _untimed(res["metrics"]), recs, sorted(str(p.relative_to(out)) for p in out.glob("recordings/*/*.rrd"))


def test_sigkill_at_random_moments_then_resume_gives_the_uninterrupted_results(tiny_store, tmp_path):
    t0 = time.monotonic()
    assert subprocess.run(_cmd(tiny_store, tmp_path / "whole"), capture_output=True, timeout=600).returncode == 0
    whole = time.monotonic() - t0
    want = _state(tmp_path / "whole")
    rng = np.random.default_rng(12)
    kills = trials = 0
    while kills < 10:  # each trial: a fresh folder, killed until a try finishes on its own
        trials += 1
        assert trials <= 20, f"only {kills} kills landed in {trials - 1} trials"
        out = tmp_path / f"killed-{trials}"
        while True:
            p = subprocess.Popen(_cmd(tiny_store, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
            try:
                assert p.wait(timeout=float(rng.uniform(0.5, whole))) == 0
                break
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                kills += 1
            for f in out.glob("episodes/*/*.json"):
                json.loads(f.read_text())  # every record under its final name is whole
        assert _state(out) == want, f"trial {trials} differs from the uninterrupted run"
        assert not list(out.glob("**/*.partial"))


def test_a_killed_worker_of_a_two_worker_run_is_replaced(tiny_store, tmp_path):
    assert subprocess.run(_cmd(tiny_store, tmp_path / "whole"), capture_output=True, timeout=600).returncode == 0
    out = tmp_path / "run"
    p = subprocess.Popen(_cmd(tiny_store, out, "--workers", "2"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = None
    deadline = time.monotonic() + 120
    while victim is None and time.monotonic() < deadline and p.poll() is None:
        kids = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
        busy = [k for k in kids if float(open(f"/proc/{k}/stat").read().split()[13]) > 50]  # utime ticks: it took a job
        victim = busy[0] if busy else None
        time.sleep(0.2)
    assert victim is not None, "no worker process took a job"
    os.kill(int(victim), signal.SIGKILL)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert "a worker process died; restarting the pool" in err
    assert _state(out) == _state(tmp_path / "whole")
