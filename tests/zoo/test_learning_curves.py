"""The learning-curve sweep trains one run per training-clutter count through the trainer, reads
finished runs back instead of retraining, and writes curves a reader can parse and look at."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMALL = ['--set', 'sa_centers=[16,4]', '--set', 'sa_neighbors=[8,8]', '--set', 'sa_mlps=[[8,16],[16,16]]',
         '--set', 'global_mlp=[16]', '--set', 'fp_mlps=[[16],[16],[16]]', '--set', 'head_hidden=[8]']


def sweep(tiny_store, out, *extra):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_curves.py"), "--archs", "ldp-particle",
                           "--data", "demo-dynamics@0.1.0", "--store", str(tiny_store), "--clutters", "1", "--epochs", "2",
                           "--batch-size", "4", "--val-fraction", "0.8", "--out", str(out), "--quiet", *SMALL, *extra],
                          capture_output=True, text=True, timeout=900)


def test_sweep_writes_curves_and_reads_finished_runs_back(tiny_store, tmp_path):
    r = sweep(tiny_store, tmp_path / "curves")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((tmp_path / "curves" / "curves.json").read_text())
    (run,) = doc["runs"]
    assert run["arch"] == "ldp-particle" and run["clutters"] == 1 and run["metric"] == "accuracy"
    assert len(run["val_curve"]) == 2 and run["test_lo"] <= run["test"] <= run["test_hi"] and run["test_samples"] > 0
    rows = list(csv.DictReader((tmp_path / "curves" / "curves.csv").open()))
    assert rows[0]["clutters"] == "1" and len(rows[0]["val_by_epoch"].split()) == 2
    for png in ("ldp-particle-epochs.png", "ldp-particle-clutters.png"):
        assert (tmp_path / "curves" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ck = tmp_path / "curves" / "ldp-particle" / "n001"
    stamp = (ck / "model.safetensors").stat().st_mtime_ns
    again = sweep(tiny_store, tmp_path / "curves")
    assert again.returncode == 0 and (ck / "model.safetensors").stat().st_mtime_ns == stamp  # read back, not retrained
    assert json.loads((tmp_path / "curves" / "curves.json").read_text())["runs"] == doc["runs"]
    # several curves folders on one plot (README's comparison figures)
    cmp = [sys.executable, str(ROOT / "scripts" / "compare_curves.py"), str(tmp_path / "curves")]
    r = subprocess.run(cmp + ["--bar", "0.9", "--out", str(tmp_path / "both.png")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr and (tmp_path / "both.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = subprocess.run(cmp + [str(tmp_path / "none"), "--out", str(tmp_path / "x.png")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "none/curves.csv does not exist" in r.stderr and not (tmp_path / "x.png").exists()
    r = subprocess.run(cmp + ["--up", "--out", str(tmp_path / "x.png")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--up needs a test_up column" in r.stderr and not (tmp_path / "x.png").exists()


def test_direction_curves_show_leaves_always_up_and_the_up_margin(tiny_store, tmp_path):
    """For the direction predictor the curves carry the leaves and always-up beside the held-out
    metric, at the paper's rule and at the calibrated up margin, each with its interval."""
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_curves.py"), "--archs", "direction-cvae",
                        "--data", "demo-directions@0.1.0", "--store", str(tiny_store), "--clutters", "1", "--epochs", "1",
                        "--batch-size", "4", "--val-fraction", "0.8", "--out", str(tmp_path / "c"), "--quiet",
                        "--set", "sa_centers=[16,4]", "--set", "sa_neighbors=[8,8]", "--set", "sa_mlps=[[8,16],[16,16]]",
                        "--set", "global_mlp=[16]", "--set", "object_points=0"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    (run,) = json.loads((tmp_path / "c" / "curves.json").read_text())["runs"]
    for name in ("test", "test_up", "test_leaf", "test_leaf_up", "calibrated", "calibrated_leaf"):
        assert run[f"{name}_lo"] <= run[name] <= run[f"{name}_hi"] and run[f"{name}_samples"] > 0, name
    assert run["test_leaf_samples"] <= run["test_samples"]
    row = next(csv.DictReader((tmp_path / "c" / "curves.csv").open()))
    assert float(row["calibrated_leaf"]) == run["calibrated_leaf"]
    assert (tmp_path / "c" / "direction-cvae-clutters.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("clutters, message", [("0", "must be comma-separated positive integers"),
                                               ("ten", "must be comma-separated positive integers"),
                                               ("5", "train-clutters 5 is more than the 1 training clutters")])
def test_bad_clutter_counts_are_one_sentence(tiny_store, tmp_path, clutters, message):
    r = sweep(tiny_store, tmp_path / "curves", "--clutters", clutters)
    assert r.returncode != 0 and message in r.stderr, r.stderr[-1500:]
