#!/bin/bash
# Issue 5's quality runs on one scenario: the paper's predictors trained on this CPU on the
# scenario's committed datasets, then published to the zoo as ARCH.<scenario> with their cards.
#   scripts/quality_runs.sh SCENARIO [STORE]     (STORE holds <scenario>-{directions,dynamics}@0.1.0)
# ldp-particle uses the compact PointNet++ of the demo (4x faster than the default on a CPU); the
# direction cVAE a compact scene encoder without the object encoder, the swept scorer trained with
# the listwise loss, and the 17 probe directions among its candidates (models/direction.py).
# ONLY="rd-gnn safepicking" (say) limits the run to those architectures.
set -e
cd "$(dirname "$0")/.."
S=${1:?usage: scripts/quality_runs.sh SCENARIO [STORE]}
STORE=${2:-runs/store}
CB=.venv/bin/clutterbench
COMPACT=(--set 'sa_centers=[64,16]' --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]'
         --set 'global_mlp=[128]' --set 'fp_mlps=[[64],[64],[64]]' --set 'head_hidden=[64]')
run() {  # arch data epochs [extra]
  local arch=$1 data=$2 epochs=$3; shift 3
  if [ -n "$ONLY" ] && [[ " $ONLY " != *" $arch "* ]]; then return 0; fi
  echo "== $arch.$S on $data, $epochs epochs ($(date +%T))"
  $CB train "$arch" --data "$data" --store "$STORE" --out "runs/zoo/$arch.$S" --epochs "$epochs" --force --quiet "$@"
  $CB zoo push "$arch.$S" --checkpoint "runs/zoo/$arch.$S" --to zoo/weights --replace
}
run ldp-object "$S-dynamics@0.1.0" ${LDP_OBJECT_EPOCHS:-10} --lr 3e-3
run ldp-particle "$S-dynamics@0.1.0" ${LDP_EPOCHS:-2} --batch-size 64 --lr 3e-3 "${COMPACT[@]}"
DP=(--set score_loss=listwise --set grid_candidates=17 --set scorer=swept --set 'sa_centers=[64,16]'
    --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' --set 'global_mlp=[128]' --set object_points=0)
run direction-cvae "$S-directions@0.1.0" ${DP_EPOCHS:-8} --batch-size 16 --lr 1e-3 "${DP[@]}"
run rd-gnn "$S-directions@0.1.0" 30 --batch-size 4 --lr 1e-3
run safepicking "$S-directions@0.1.0" 30 --batch-size 4 --lr 1e-3
echo "== done ($(date +%T))"
