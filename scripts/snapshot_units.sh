#!/usr/bin/env bash
# Copy the finished work units of an interrupted generator stage out of a store into the repository, so
# that a fresh machine resumes the stage where it stopped; and back.
#   scripts/snapshot_units.sh save    STORE NAME VERSION      # -> resume/NAME-VERSION/
#   scripts/snapshot_units.sh restore STORE NAME VERSION      # resume/NAME-VERSION/ -> STORE/NAME/VERSION.partial/
# A unit is finished when its marker <key>.json exists (written last); temporary files are left behind.
set -euo pipefail
mode=${1:?save or restore}; store=${2:?store}; name=${3:?dataset name}; version=${4:?version}
work="$store/$name/$version.partial"; snap="resume/$name-$version"
case "$mode" in
  save)
    [ -f "$work/identity.json" ] || { echo "no interrupted run at $work"; exit 1; }
    rm -rf "$snap.tmp"; mkdir -p "$snap.tmp"; cp "$work/identity.json" "$snap.tmp/"
    for marker in "$work"/units/*/*.json; do
      split=$(basename "$(dirname "$marker")"); key=$(basename "$marker" .json)
      mkdir -p "$snap.tmp/units/$split"
      cp "$work/units/$split/$key".*.tar "$snap.tmp/units/$split/" 2>/dev/null || true
      cp "$marker" "$snap.tmp/units/$split/"
    done
    rm -rf "$snap"; mv "$snap.tmp" "$snap"; echo "$(ls "$snap"/units/*/*.json | wc -l) finished units in $snap";;
  restore)
    [ -f "$snap/identity.json" ] || { echo "no snapshot at $snap"; exit 1; }
    mkdir -p "$work"; cp -rn "$snap"/. "$work"/; echo "restored $snap into $work";;
  *) echo "mode must be save or restore, got $mode"; exit 2;;
esac
