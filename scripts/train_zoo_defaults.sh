#!/bin/bash
# How the zoo's embedded defaults are made: each architecture trained on this CPU on a committed
# dataset, then published into zoo/weights (<= 5 MB each) with its card.
#   scripts/train_zoo_defaults.sh [STORE]      (STORE holds the datasets; default runs/store)
set -e
cd "$(dirname "$0")/.."
STORE=${1:-runs/store}
CB=.venv/bin/clutterbench
train() {  # arch tag data epochs [extra args]
  local arch=$1 tag=$2 data=$3 epochs=$4; shift 4
  $CB train "$arch" --data "$data" --store "$STORE" --out "runs/zoo/$arch.$tag" --epochs "$epochs" --force --quiet "$@"
  $CB zoo push "$arch.$tag" --checkpoint "runs/zoo/$arch.$tag" --to zoo/weights
}
train ldp-object demo demo-dynamics@0.1.0 20 --lr 3e-3
train rd-gnn demo demo-directions@0.1.0 30 --batch-size 4 --lr 1e-3
train safepicking demo demo-directions@0.1.0 30 --batch-size 4 --lr 1e-3
train direction-cvae demo demo-directions@0.1.0 5 --batch-size 16 --lr 1e-3
train allpairs demo demo-dynamics@0.1.0 3 --batch-size 32 --lr 1e-3
train affordance food food-grasps@0.1.0 3 --batch-size 8 --lr 1e-3
