#!/usr/bin/env bash
# Issue 14: does one ldp-object trained on kitchen and food together beat each scenario's own on its
# held-out pairs? (the .all question on the two scenarios with 1.2.0 data). Needs kitchen- and food-dynamics@1.2.0 in runs/store.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
out=runs/exp/ldp-object.kitchen+food
[ -f "$out/model.safetensors" ] || .venv/bin/clutterbench train ldp-object --data kitchen-dynamics@1.2.0,food-dynamics@1.2.0 --store runs/store \
  --out "$out" --epochs 10 --lr 3e-3 --quiet --force
for s in kitchen food; do
  .venv/bin/python bench/compare_dynamics.py "$out" ldp-object.$s --data $s-dynamics@1.2.0 --store runs/store
done
date; echo UNION EXP DONE
