#!/usr/bin/env bash
# Issue 14 item 6: one scenario's zoo checkpoints, trained on its directions, dynamics and grasps datasets
# (scripts/zoo_1_0.sh makes them) with the recipes the desk and sundries checkpoints used, then
# published into zoo/weights with their cards. Each training resumes exactly after a kill (--resume);
# a published one is skipped, so rerun the same command.
#   scripts/zoo_scenario.sh SCENARIO VERSION [STORE] [ARCH...]
#   e.g. scripts/zoo_scenario.sh kitchen 1.2.0                 (all of them)
#        scripts/zoo_scenario.sh kitchen 1.2.0 runs/store ldp-particle
# SCENARIO `all` trains the cross-scenario `<arch>.all` on the union of several scenarios' data
# (`train --data A,B,...`); VERSION then lists SCENARIO@VERSION parts:
#        scripts/zoo_scenario.sh all "desk@1.1.0 sundries@1.1.0 kitchen@1.2.0 food@1.2.0" runs/store ldp-object
# Runs one training at a time with one thread; start two with disjoint ARCH lists to use two cores.
set -euo pipefail
s=${1:?scenario}; v=${2:?version}; store=${3:-runs/store}
shift $(( $# < 3 ? $# : 3 ))
only=" $* "
cb=.venv/bin/clutterbench
data() {  # kind -> the dataset ref(s) to train on
  if [ "$s" != all ]; then echo "$s-$1@$v"; return; fi
  local refs=() p
  for p in $v; do refs+=("${p%@*}-$1@${p#*@}"); done
  (IFS=,; echo "${refs[*]}")
}
if [ "$s" = all ]; then
  for p in $v; do
    [[ "$p" == ?*@?* ]] || { echo "zoo_scenario.sh: '$p' in VERSION: expected SCENARIO@VERSION parts for scenario all" >&2; exit 2; }
  done
fi
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
compact=(--set 'sa_centers=[64,16]' --set 'sa_neighbors=[16,16]' --set 'sa_mlps=[[32,64],[64,128]]' --set 'global_mlp=[128]')
train() {  # arch data epochs [train args]
  local arch=$1 data=$2 epochs=$3; shift 3
  if [ "$only" != "  " ] && [[ "$only" != *" $arch "* ]]; then return 0; fi
  if [ -f "zoo/weights/$arch.$s/metrics.json" ] && grep -q "$data" "zoo/weights/$arch.$s/card.md"; then
    echo "== $arch.$s: published, trained on $data"; return 0
  fi
  local out="runs/zoo/$arch.$s" resume=()
  if [ -f "$out/config.json" ] && ! grep -q "\"data\": \"$data\"" "$out/config.json"; then
    echo "zoo_scenario.sh: $out holds a checkpoint trained on $(grep -o '"data": "[^"]*"' "$out/config.json" | cut -d'"' -f4), not $data: move $out and $out.train aside first" >&2
    exit 2
  fi
  echo "== $arch.$s on $data ($(date +%T))"
  if [ ! -f "$out/model.safetensors" ]; then  # the checkpoint folder is written whole at the end
    [ -d "$out.train/last" ] || [ -d "$out.train/last.old" ] && resume=(--resume)
    $cb train "$arch" --data "$data" --store "$store" --out "$out" --epochs "$epochs" --quiet "${resume[@]}" "$@"
  fi
  $cb zoo push "$arch.$s" --checkpoint "$out" --to zoo/weights --replace
}
train direction-corridor "$(data directions)" 15 --batch-size 16 --lr 3e-3 --val-fraction 0.2
train rd-gnn "$(data directions)" 30 --batch-size 4 --lr 1e-3
train safepicking "$(data directions)" 30 --batch-size 4 --lr 1e-3
train ldp-object "$(data dynamics)" 10 --lr 3e-3
train ldp-particle "$(data dynamics)" 6 --batch-size 64 --lr 1e-3 "${compact[@]}" \
  --set 'fp_mlps=[[64],[64],[64]]' --set 'head_hidden=[64]'
train direction-cvae "$(data directions)" 8 --batch-size 16 --lr 1e-3 --val-fraction 0.2 "${compact[@]}" \
  --set score_loss=listwise --set grid_candidates=17 --set scorer=swept --set object_points=0
train allpairs "$(data dynamics)" 3 --batch-size 32 --lr 1e-3
# the affordance predictor trains on the grasps datasets (VERSION names the grasps release: 1.1.0 is
# gripper 2's, 1.2.0 gripper 3's); at lr 1e-3 it stayed at the class prior (README.md, "Gripper")
train affordance "$(data grasps)" 8 --batch-size 8 --lr 3e-4 --val-fraction 0.15
