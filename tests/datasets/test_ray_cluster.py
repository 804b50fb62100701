"""Certification on a real Ray cluster (a head and a worker node started with `ray start` on this
machine): the worker node is killed mid-run, its tasks are retried on the head, and the dataset has
the same bytes as a local run."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from clutterbench.datagen.pipeline import GenConfig, generate_stage

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpus(address: str) -> float:
    code = f"import ray; ray.init(address={address!r}, log_to_driver=False); print(ray.cluster_resources().get('CPU', 0))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    return float(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 and out.stdout.strip() else 0.0


def _tasks_on(pgid: int) -> int:
    """Ray task processes (titled ``ray::<function>``) started by the node whose processes share
    ``pgid`` (a task process leads its own group; its parent, the node's raylet, does not)."""
    rows = [line.split(None, 3) for line in subprocess.run(["ps", "-e", "-o", "pid=,ppid=,pgid=,args="], capture_output=True,
                                                           text=True).stdout.splitlines()]
    group = {r[0]: r[2] for r in rows if len(r) == 4}
    return sum(1 for r in rows if len(r) == 4 and "ray::_run_unit" in r[3] and group.get(r[1]) == str(pgid))


@pytest.mark.slow
def test_certify_on_a_ray_cluster_survives_a_killed_worker_node(tiny, tmp_path):
    cfg = GenConfig(certify_rollouts=60)
    c, d = tiny["clutters"], tiny["directions"]
    local = generate_stage("certificates", cfg, "0.1.0", tmp_path / "local", {"clutters": c, "directions": d}, progress=False)

    port = _free_port()
    address = f"127.0.0.1:{port}"
    temp = tempfile.mkdtemp(prefix="cbray", dir="/tmp")  # short: Ray's socket paths must fit 107 characters
    nodes = []  # `ray start --block` per node, each leading its own process group (killed as a group)

    def node(*args):
        nodes.append(subprocess.Popen([str(BIN / "ray"), "start", "--block", "--node-ip-address=127.0.0.1", "--disable-usage-stats",
                                       *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        return nodes[-1]

    try:
        node("--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false", f"--temp-dir={temp}")
        deadline = time.time() + 120
        while _cpus(address) < 1:
            assert time.time() < deadline, "the head node did not start"
            time.sleep(2)
        worker = node(f"--address={address}", "--num-cpus=2")
        while _cpus(address) < 3:
            assert time.time() < deadline, "the worker node did not join the cluster"
            time.sleep(2)
        out = tmp_path / "cluster"
        driver = subprocess.Popen([str(BIN / "clutterbench"), "datagen", "certify", "--from", str(d.dir), "--store", str(out),
                                   "--version", "0.1.0", "--executor", "ray", "--workers", "3", "--max-rollouts", "60", "--quiet"],
                                  env={**os.environ, "RAY_ADDRESS": address}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 300
        while not _tasks_on(worker.pid):  # a certification task runs on the worker node
            assert driver.poll() is None, driver.communicate()
            assert time.time() < deadline, "no task reached the worker node"
            time.sleep(0.05)
        os.killpg(worker.pid, signal.SIGKILL)  # the worker node dies with its tasks in flight
        worker.wait()
        stdout, stderr = driver.communicate(timeout=600)
        assert driver.returncode == 0, stderr
        manifest = json.loads((out / "demo-certificates" / "0.1.0" / "manifest.json").read_text())
        assert {s["file"]: s["sha256"] for s in manifest["shards"]} == {s["file"]: s["sha256"] for s in local.manifest["shards"]}
        assert manifest["splits"] == local.manifest["splits"]
    finally:
        for p in nodes:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        shutil.rmtree(temp, ignore_errors=True)
