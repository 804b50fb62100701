#!/usr/bin/env bash
# Issue 14 item 3: the learning curves of one scenario on its zoo 1.1.0 data (scripts/zoo_1_0.sh):
# the paper's direction cVAE (compact, as scripts/quality_runs.sh), the corridor scorer, ldp-object and
# the compact ldp-particle, at 10, 20, 40 and all training clutters. Every run resumes exactly; a
# finished one is read back, so rerun the same command after a kill or on the next machine (after
# `mkdir -p runs/curves && cp -r resume/curves/. runs/curves/` for the runs kept in the repository).
#   scripts/curves_1_1.sh SCENARIO [STORE]      e.g. scripts/curves_1_1.sh desk
set -euo pipefail
s=${1:?scenario}; store=${2:-runs/store}
py=.venv/bin/python
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# all: the training clutters left after the validation share (desk: 63 at 0.2, 75 at 0.1)
all20=${ALL20:-63}; all10=${ALL10:-75}
$py scripts/learning_curves.py --archs direction-cvae --data "$s-directions@1.1.0" --store "$store" --clutters 10,20,40,$all20 \
  --val-fraction 0.2 --epochs 8 --batch-size 16 --lr 1e-3 --quiet --out "runs/curves/$s-direction" \
  --set score_loss=listwise --set grid_candidates=17 --set scorer=swept --set 'sa_centers=[64,16]' \
  --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' --set 'global_mlp=[128]' --set object_points=0
$py scripts/learning_curves.py --archs direction-corridor --data "$s-directions@1.1.0" --store "$store" --clutters 10,20,40,$all20 \
  --val-fraction 0.2 --epochs 15 --batch-size 16 --lr 3e-3 --quiet --out "runs/curves/$s-corridor"
$py scripts/learning_curves.py --archs ldp-object --data "$s-dynamics@1.1.0" --store "$store" --clutters 10,20,40,$all10 \
  --epochs 10 --lr 3e-3 --quiet --out "runs/curves/$s-ldp-object"
$py scripts/learning_curves.py --archs ldp-particle --data "$s-dynamics@1.1.0" --store "$store" --clutters 10,20,40,$all10 \
  --epochs 6 --batch-size 64 --lr 1e-3 --quiet --out "runs/curves/$s-ldp-particle" \
  --set 'sa_centers=[64,16]' --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' \
  --set 'global_mlp=[128]' --set 'fp_mlps=[[64],[64],[64]]' --set 'head_hidden=[64]'
