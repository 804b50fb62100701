#!/bin/bash
# How the zoo's embedded defaults are made: each architecture trained on this CPU on a committed
# dataset, then published into zoo/weights (<= 5 MB each) with its card.
#   scripts/train_zoo_defaults.sh [STORE [ARCH...]]   (STORE holds the datasets; default runs/store;
#                                                       ARCH limits the run to those architectures)
set -e
cd "$(dirname "$0")/.."
STORE=${1:-runs/store}
shift || true
ONLY=" $* "
CB=.venv/bin/clutterbench
train() {  # arch tag data epochs [extra args]
  local arch=$1 tag=$2 data=$3 epochs=$4; shift 4
  if [ "$ONLY" != "  " ] && [[ "$ONLY" != *" $arch "* ]]; then return 0; fi
  echo "== $arch.$tag on $data ($(date +%T))"
  $CB train "$arch" --data "$data" --store "$STORE" --out "runs/zoo/$arch.$tag" --epochs "$epochs" --force --quiet "$@"
  $CB zoo push "$arch.$tag" --checkpoint "runs/zoo/$arch.$tag" --to zoo/weights --replace
}
# ldp-particle.demo is the compact PointNet++ that `clutterbench demo` trains (clutterbench/demo.py)
train ldp-particle demo demo-dynamics@0.1.0 7 --batch-size 32 --lr 3e-3 --set 'sa_centers=[64,16]' \
  --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' --set 'global_mlp=[128]' \
  --set 'fp_mlps=[[64],[64],[64]]' --set 'head_hidden=[64]'
train ldp-object demo demo-dynamics@0.1.0 20 --lr 3e-3
train rd-gnn demo demo-directions@0.1.0 30 --batch-size 4 --lr 1e-3
train safepicking demo demo-directions@0.1.0 30 --batch-size 4 --lr 1e-3
train direction-cvae demo demo-directions@0.1.0 5 --batch-size 16 --lr 1e-3
train allpairs demo demo-dynamics@0.1.0 3 --batch-size 32 --lr 1e-3
train affordance food food-grasps@0.1.0 3 --batch-size 8 --lr 1e-3
