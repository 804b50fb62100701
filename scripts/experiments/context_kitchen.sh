#!/usr/bin/env bash
# Issue 14: ldp-particle with the pair's surroundings (context_points=64), the kitchen recipe of
# scripts/zoo_scenario.sh otherwise, paired with ldp-particle.kitchen on the held-out pairs (README.md,
# "What the pair does not show"). Needs kitchen-dynamics@1.2.0 in runs/store (resume/README.md); resumes after a kill.
# CENTERS='[80,20]' scales the backbone's sampling centres to the larger cloud (the confound the first run left open).
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
centers=${CENTERS:-[64,16]}
out=runs/exp/ldp-particle-context.kitchen
[ "$centers" = "[64,16]" ] || out="$out-c$(echo "$centers" | tr -dc '0-9,' | tr , -)"
resume=(); { [ -d "$out.train/last" ] || [ -d "$out.train/last.old" ]; } && resume=(--resume)
[ -f "$out/model.safetensors" ] || .venv/bin/clutterbench train ldp-particle --data kitchen-dynamics@1.2.0 --store runs/store --out "$out" \
  --epochs 6 --batch-size 64 --lr 1e-3 --quiet "${resume[@]}" \
  --set "sa_centers=$centers" --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' --set 'global_mlp=[128]' \
  --set 'fp_mlps=[[64],[64],[64]]' --set 'head_hidden=[64]' --set context_points=64
.venv/bin/python bench/compare_dynamics.py "$out" ldp-particle.kitchen --data kitchen-dynamics@1.2.0 --store runs/store --by-movement
date; echo CONTEXT EXP DONE
