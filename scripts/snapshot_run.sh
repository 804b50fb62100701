#!/usr/bin/env bash
# Copy the finished episode records of an interrupted evaluation run into the repository, so that a
# fresh machine resumes it where it stopped (`clutterbench eval` skips every episode whose record is
# there with the same inputs); and back. Recordings (.rrd) stay behind: restored episodes have none.
#   scripts/snapshot_run.sh save    RUN NAME     # RUN/*/{config.json,episodes/} -> resume/NAME/
#   scripts/snapshot_run.sh restore RUN NAME     # resume/NAME/ -> RUN/
set -euo pipefail
mode=${1:?save or restore}; run=${2:?run folder}; name=${3:?snapshot name}; snap="resume/$name"
case "$mode" in
  save)
    ls "$run"/*/config.json > /dev/null 2>&1 || { echo "no evaluation run at $run"; exit 1; }
    rm -rf "$snap.tmp"; mkdir -p "$snap.tmp"
    for cfg in "$run"/*/config.json; do
      part=$(basename "$(dirname "$cfg")"); mkdir -p "$snap.tmp/$part"
      cp "$cfg" "$snap.tmp/$part/"
      [ -d "$run/$part/episodes" ] && cp -r "$run/$part/episodes" "$snap.tmp/$part/"
    done
    rm -rf "$snap"; mv "$snap.tmp" "$snap"; echo "$(find "$snap" -path '*/episodes/*.json' | wc -l) episode records in $snap";;
  restore)
    [ -d "$snap" ] || { echo "no snapshot at $snap"; exit 1; }
    mkdir -p "$run"; cp -rn "$snap"/. "$run"/; echo "restored $snap into $run";;
  *) echo "mode must be save or restore, got $mode"; exit 2;;
esac
