#!/usr/bin/env bash
# Zoo 1.0 (issue 14), step 1: the per-scenario training labels, label rule 2 and dynamics format 2,
# from each 1.0.0 release's clutters: its 80 training clutters and the first 80 of its test
# clutters (held out, for the models' test metrics), at version 1.1.0. Resumable: rerun after a kill.
#   scripts/zoo_1_0.sh SCENARIO [STORE] [VERSION] [FIRST]
#   e.g. scripts/zoo_1_0.sh food;   smoke run: scripts/zoo_1_0.sh food /tmp/store 9.9.9 2
# Makes <scenario>-directions@VERSION, <scenario>-dynamics@VERSION and <scenario>-grasps@VERSION.
set -euo pipefail
s=${1:?scenario}; store=${2:-runs/store}; version=${3:-1.1.0}; first=${4:-80}
cb=.venv/bin/clutterbench
run="--store $store --workers 2 --quiet"
$cb datagen directions --from "$s-clutters@1.0.0" --first "$first" --version "$version" $run
$cb datagen dynamics --from "$s-directions@$version" --version "$version" $run
# the zoo 1.1.0 grasps are gripper 2's (desk-grasps@1.1.0); GRIPPER=3 for the hand that is the default now
$cb datagen grasps --from "$s-clutters@1.0.0" --first "$first" --version "$version" --gripper "${GRIPPER:-2}" $run
# (the whole info, not piped into head: under pipefail a closed pipe would fail the finished run)
for kind in directions dynamics grasps; do $cb data info "$s-$kind@$version" --store "$store"; done
