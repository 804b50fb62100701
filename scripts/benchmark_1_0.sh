#!/usr/bin/env bash
# The 1.0 benchmark tables of README.md: every paper method on the standard track, the mutual-support
# fallback on the hard track, then the reports. Resumable: rerun the same command after a kill.
#   scripts/benchmark_1_0.sh SCENARIOS [STORE] [OUT] [EPISODES]
#   e.g. scripts/benchmark_1_0.sh desk;  scripts/benchmark_1_0.sh food runs/store runs/bench-1.1/food 110
# The certificates are the newest made for these episodes (1.1.0: episodes start at the recorded poses).
# EPISODES: only the first N standard episodes (default: all); the hard track is always whole.
# DIRECTION=REF pins the methods' direction predictor (e.g. direction-cvae.demo, which the runs begun
# before direction-corridor existed used: their resume needs the same).
set -euo pipefail
scenarios=${1:?comma-separated scenarios}; store=${2:-runs/store}; out=${3:-runs/bench-1.1}; episodes=${4:-}
cb=.venv/bin/clutterbench
pin=${DIRECTION:+--checkpoint direction-cvae=$DIRECTION}
$cb eval --scenarios "$scenarios" --version 1.0.0 --store "$store" --track standard --relation-sources 2 --workers 2 \
  ${episodes:+--episodes "$episodes"} $pin --quiet --out "$out/standard"
$cb report "$out/standard" --paper --failures > /dev/null
$cb eval --scenarios "$scenarios" --version 1.0.0 --store "$store" --track hard --methods ours,ours-ms,oracle,oracle-ms \
  --relation-sources 2 --workers 2 $pin --quiet --out "$out/hard"
$cb report "$out/hard" --failures > /dev/null
