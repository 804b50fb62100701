"""The bench scripts run end to end on tiny inputs and print their tables (their figures are
measured by hand on a quiet machine; these only keep the scripts from rotting)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script, args, expect", [
    ("datagen.py", ["--scenarios", "demo", "--clutters", "1", "--directions", "3", "--grasps", "1"],
     ["| demo | directions |", "| demo | certificates |", "certification (demo):", "paper scale"]),
    ("models.py", ["--archs", "ldp-object", "--steps", "1", "--repeats", "1"],
     ["| ldp-object |", "| farthest point sampling |", "| ball query |"]),
    ("labels.py", ["--scenarios", "demo", "--clutters", "1", "--directions", "3", "--candidate", "contact_offset=0.006",
                   "--candidate", "timestep=1/120,hold=15", "--overhead", "1"],
     ["| moved_stable |", "| demo | default | ", "| demo | floor | ", "| demo | contact_offset=0.006 | ",
      "| demo | timestep=1/120,steps=60,hold=15,settle=30 | ", "same final poses: True"]),
    ("loader.py", ["--num-shards", "2", "--per-shard", "20", "--repeats", "1"],
     ["raw read", "| reader.read_samples |", "reader samples equal webdataset's: True"]),
])
def test_bench_script_runs(script, args, expect):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / script), *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for e in expect:
        assert e in r.stdout, f"{e!r} missing from bench/{script} output:\n{r.stdout}"


def test_eval_bench_runs(tiny_store):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "eval.py"), "--data", "demo-directions@0.1.0", "--store", str(tiny_store),
                        "--episodes", "1", "--max-steps", "2"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for e in ("| ours |", "| wo-rb |", "recursive broadcasting / all-pairs prediction"):
        assert e in r.stdout, f"{e!r} missing from bench/eval.py output:\n{r.stdout}"


def test_models_bench_trains_through_the_real_trainer(tiny_store):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "models.py"), "--archs", "ldp-object,rd-gnn", "--steps", "1", "--repeats", "1",
                        "--data", "demo-dynamics@0.1.0", "--store", str(tiny_store), "--train-steps", "3", "--batch-size", "4"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [x for x in r.stdout.splitlines() if x.startswith("| ldp-object | demo-dynamics@0.1.0 |")]
    assert len(rows) == 1 and rows[0].rstrip().endswith("% |"), r.stdout
    assert "| rd-gnn | demo-dynamics" not in r.stdout  # rd-gnn trains on directions datasets, not dynamics


@pytest.mark.parametrize("candidate, message", [
    ("friction=1", "expected KEY=VALUE pairs with KEY one of contact_offset, solver_iterations, timestep, steps, hold, settle, cells"),
    ("timestep=1/30", "physics timestep must be in [1/1000, 1/60] s, got 0.0333"),
    ("cells=medium", "cells must be one of fine, coarse, got 'medium'"),
    ("contact_offset=abc", "contact_offset must be a number, got 'abc'"),
    ("settle=0", "settle must be at least 1 step"),
    ("contact_offset=0.003", "must exceed the pull clearance 0.005 m"),
])
def test_labels_bench_refuses_a_bad_candidate_in_one_sentence(candidate, message):
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "labels.py"), "--scenarios", "demo", "--clutters", "1",
                        "--candidate", candidate], capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and message in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_label_versions_compares_two_directions_datasets_and_refuses_another_kind(tiny_store):
    from conftest import TINY_VERSION

    script = [sys.executable, str(ROOT / "bench" / "label_versions.py")]
    ref = f"demo-directions@{TINY_VERSION}"
    r = subprocess.run([*script, ref, ref, "--store", str(tiny_store)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    row = [x for x in r.stdout.splitlines() if x.startswith("| 1.000")]
    assert row and row[0].split(" | ")[:3] == ["| 1.000", "1.000", "1.000"], r.stdout  # a dataset agrees with itself
    assert "moved share b − a: 0.000" in r.stdout
    r = subprocess.run([*script, ref, f"demo-dynamics@{TINY_VERSION}", "--store", str(tiny_store)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode != 0 and r.stderr.strip() == (f"bench/label_versions.py: demo-dynamics@{TINY_VERSION} holds dynamics "
                                                       "records, expected a directions dataset")


def test_compare_dynamics_pairs_two_checkpoints_on_the_same_pairs(tiny_store):
    from conftest import TINY_VERSION

    script = [sys.executable, str(ROOT / "bench" / "compare_dynamics.py")]
    data = ["--data", f"demo-dynamics@{TINY_VERSION}", "--store", str(tiny_store)]
    r = subprocess.run([*script, "ldp-object.demo", "ldp-object.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "paired A - B: +0.0000 (no CI: 1 clutter); A right where B wrong 0, the reverse 0, McNemar p = 1" in r.stdout
    r = subprocess.run([*script, "ldp-particle.demo", "ldp-object.demo", *data, "--by-movement"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0 and "| ldp-particle.demo | " in r.stdout, r.stderr[-2000:]
    # the movement bands hold every scored pair once
    total = int(r.stdout.split(" pairs of ")[0].split()[-1].replace(",", ""))
    bands = [line.split(" | ") for line in r.stdout.splitlines() if line.startswith("| ") and "–" in line.split(" | ")[0]]
    assert bands and sum(int(b[1].replace(",", "")) for b in bands) == total
    assert "within 0.5–2x of the threshold" in r.stdout
    r = subprocess.run([*script, "ldp-object.demo", "allpairs.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "are scored on different pairs" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = subprocess.run([*script, "rd-gnn.demo", "ldp-object.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip() == ("compare_dynamics.py: error: rd-gnn.demo is a graph checkpoint (rd-gnn); "
                                                      "expected a dynamics one (ldp-particle, ldp-object, allpairs)")


def test_direction_labels_scores_one_checkpoint_on_several_directions_datasets(tiny_store):
    from conftest import TINY_VERSION

    script = [sys.executable, str(ROOT / "bench" / "direction_labels.py")]
    data = f"demo-directions@{TINY_VERSION}"
    r = subprocess.run([*script, "direction-cvae.demo", data, data, "--store", str(tiny_store), "--first", "1"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [line for line in r.stdout.splitlines() if line.startswith(f"| {data} |")]
    assert len(rows) == 2 and rows[0] == rows[1], r.stdout  # the same labels score the same
    r = subprocess.run([*script, "direction-cvae.demo", data, "--store", str(tiny_store), "--first", "99"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip().startswith("direction_labels.py: error: --first 99 is more than the "), r.stderr
    r = subprocess.run([*script, "direction-cvae.demo", f"demo-dynamics@{TINY_VERSION}", "--store", str(tiny_store)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip() == (f"direction_labels.py: error: demo-dynamics@{TINY_VERSION} holds "
                                                      "dynamics records, expected a directions dataset")
    r = subprocess.run([*script, "ldp-object.demo", data, "--store", str(tiny_store)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "is a dynamics checkpoint (ldp-object); expected a direction one" in r.stderr


def test_compare_directions_pairs_two_checkpoints_on_the_same_objects(tiny_store):
    from conftest import TINY_VERSION

    script = [sys.executable, str(ROOT / "bench" / "compare_directions.py")]
    data = ["--data", f"demo-directions@{TINY_VERSION}", "--store", str(tiny_store)]
    r = subprocess.run([*script, "direction-cvae.demo", "direction-cvae.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in r.stdout.splitlines() if line.startswith("| ") and " | " in line}
    assert set(rows) >= {"leaves", "all visible"}, r.stdout
    assert rows["all visible"][5].startswith("+0.0000") and rows["all visible"][6] == "0 / 0", r.stdout
    r = subprocess.run([*script, "direction-corridor.desk", "direction-cvae.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    leaves = next(line.split(" | ") for line in r.stdout.splitlines() if line.startswith("| leaves |"))
    # the same checkpoint's leaf success as its card's evaluation prints it
    one = subprocess.run([sys.executable, str(ROOT / "bench" / "direction_labels.py"), "direction-corridor.desk",
                          f"demo-directions@{TINY_VERSION}", "--store", str(tiny_store)], capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr[-2000:]
    row = next(line.split(" | ") for line in one.stdout.splitlines() if line.startswith(f"| demo-directions@{TINY_VERSION} |"))
    assert leaves[2].split()[0] == row[2].split()[0], (r.stdout, one.stdout)
    r = subprocess.run([*script, "ldp-object.demo", "direction-cvae.demo", *data], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and r.stderr.strip() == ("compare_directions.py: error: ldp-object.demo is a dynamics checkpoint "
                                                      "(ldp-object); expected a direction one (direction-cvae, direction-corridor)")
