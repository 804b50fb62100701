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


@pytest.mark.parametrize("clutters, message", [("0", "must be comma-separated positive integers"),
                                               ("ten", "must be comma-separated positive integers"),
                                               ("5", "train-clutters 5 is more than the 1 training clutters")])
def test_bad_clutter_counts_are_one_sentence(tiny_store, tmp_path, clutters, message):
    r = sweep(tiny_store, tmp_path / "curves", "--clutters", clutters)
    assert r.returncode != 0 and message in r.stderr, r.stderr[-1500:]
