#!/usr/bin/env bash
# Re-run a standard-track (or, with TRACK=hard, a hard-track) table with the zoo's current
# checkpoints (issue 12 item 7: "re-run the tables when the zoo improves"). The episodes of the methods that load no checkpoint (oracle,
# naive) are copied from the earlier run: their inputs are the same, so the runner reads them back
# instead of rerunning them, and the learned methods run again on the same episodes (oracle-ms, the
# oracle with the mutual-support fallback, loads none either). Resumable:
# rerun the same command after a kill; a later call with more METHODS adds them to the same table.
#   scripts/benchmark_rerun.sh SCENARIO FROM TO [EPISODES] [METHODS]
#   e.g. scripts/benchmark_rerun.sh kitchen runs/bench-1.1/kitchen/standard runs/bench-1.2/kitchen/standard 100 ours,wo-dp,wo-ga,oracle,naive
#        REUSE=ours,wo-dp CHECKPOINTS="allpairs=allpairs.kitchen ..." scripts/benchmark_rerun.sh kitchen ... (wo-rb alone runs)
#        TRACK=hard scripts/benchmark_rerun.sh kitchen runs/bench-1.1/kitchen/hard runs/bench-1.2/kitchen/hard 94
# REUSE=METHOD,... reads those methods' episodes back from FROM too (a method none of whose checkpoints
# changed: the runner checks every record it reads against the method's inputs and refuses one made
# from others), so that only the methods whose checkpoints changed run again.
# CHECKPOINTS="ARCH=REF ..." pins checkpoints (a resume must load the same ones: pin what the first
# call chose when the zoo may gain a better-rated one meanwhile); WORKERS (default 2), STORE.
set -euo pipefail
s=${1:?scenario}; from=${2:?earlier run folder}; to=${3:?new run folder}; episodes=${4:-100}
track=${TRACK:-standard}
case "$track" in
  standard) default_methods=ours,wo-dp,wo-pr,wo-rb,wo-ga,rd-gnn,safepicking,oracle,naive;;
  hard) default_methods=ours,ours-ms,oracle,oracle-ms;;
  *) echo "benchmark_rerun.sh: TRACK=$track: expected standard or hard" >&2; exit 2;;
esac
methods=${5:-$default_methods}
store=${STORE:-runs/store}
cb=.venv/bin/clutterbench
[ -d "$from/$s/episodes" ] || { echo "benchmark_rerun.sh: $from holds no $s episodes ($from/$s/episodes is missing)" >&2; exit 2; }
reuse=${REUSE:-}
for m in oracle oracle-ms naive ${reuse//,/ }; do
  for part in episodes recordings; do
    if [ -d "$from/$s/$part/$m" ]; then mkdir -p "$to/$s/$part" && cp -rn "$from/$s/$part/$m" "$to/$s/$part/"; fi
  done
done
$cb eval --scenarios "$s" --version 1.0.0 --store "$store" --track "$track" --episodes "$episodes" --methods "$methods" \
  --relation-sources 2 --workers "${WORKERS:-2}" --quiet --out "$to" \
  $(for c in ${CHECKPOINTS:-}; do printf -- '--checkpoint %s ' "$c"; done)
$cb report "$to" --paper --failures > /dev/null
