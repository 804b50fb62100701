#!/usr/bin/env bash
# Issue 15, item 2: the gripper-3 grasps datasets, <scenario>-grasps@1.2.0: the first 80 training
# and the first 80 test clutters of each <scenario>-clutters@1.0.0 (the same piles as the 1.1.0
# grasps of gripper 2), then the grasp report of each. Resumable: rerun the same command after a kill.
#   scripts/grasps_1_2.sh [STORE] [SCENARIO...]      e.g. scripts/grasps_1_2.sh runs/store food sundries
#   WORKERS=2 for two processes (the same bytes for any count); GRIPPER=5 VERSION=1.3.0 for gripper 5's
#   release of the same piles, GRIPPER=6 VERSION=1.4.0 for gripper 6's (defaults: gripper 3, 1.2.0)
set -euo pipefail
store=${1:-runs/store}; shift $(( $# < 1 ? $# : 1 ))
scenarios=${*:-food sundries kitchen desk}
cb=.venv/bin/clutterbench
for s in $scenarios; do
  $cb datagen regenerate "$s-clutters@1.0.0" --store "$store" --workers "${WORKERS:-1}"
  $cb datagen grasps --from "$s-clutters@1.0.0" --first 80 --version "${VERSION:-1.2.0}" --gripper "${GRIPPER:-3}" --store "$store" \
    --workers "${WORKERS:-1}" --quiet
  .venv/bin/python scripts/grasp_report.py "$s-grasps@${VERSION:-1.2.0}" --store "$store"
done
