#!/usr/bin/env bash
# Certify a 1.0 release again on a real Ray cluster (a head and a worker node started with `ray start`
# on 127.0.0.1) and check that its bytes equal the release's certificates in STORE.
#   scripts/certify_on_ray_cluster.sh SCENARIO [STORE] [VERSION] [CPUS_PER_NODE] [CERT_VERSION] [FIRST]
# VERSION: the clutters and directions; CERT_VERSION: the certificates (default 1.1.0); FIRST: only the
# first N test clutters, compared record by record with the release's (default: all, compared shard by shard).
set -euo pipefail
scenario=${1:?scenario}; store=$(realpath "${2:-runs/store}"); version=${3:-1.0.0}; cpus=${4:-1}; cert_version=${5:-1.1.0}; first=${6:-0}
bin=$(realpath .venv/bin)
work=$(mktemp -d /tmp/cbray.XXXX)   # short: Ray's socket paths must fit 107 characters
port=$(( 20000 + RANDOM % 20000 ))
stop() { "$bin/ray" stop --force > /dev/null 2>&1 || true; rm -rf "$work"; }
trap stop EXIT
mkdir -p "$work/store"
for kind in clutters directions; do  # the parents, shared read-only with the release
  mkdir -p "$work/store/$scenario-$kind" && ln -s "$store/$scenario-$kind/$version" "$work/store/$scenario-$kind/$version"
done
"$bin/ray" start --head --node-ip-address=127.0.0.1 --port=$port --num-cpus=$cpus --include-dashboard=false \
  --disable-usage-stats --temp-dir="$work/ray" > /dev/null
"$bin/ray" start --address=127.0.0.1:$port --node-ip-address=127.0.0.1 --num-cpus=$cpus --disable-usage-stats > /dev/null
t0=$(date +%s)
RAY_ADDRESS=127.0.0.1:$port "$bin/clutterbench" datagen certify --from "$scenario-clutters@$version" --split test \
  --version "$cert_version" --store "$work/store" --executor ray --workers $((2 * cpus)) --first "$first" --quiet
echo "certified on a 2-node Ray cluster in $(( $(date +%s) - t0 )) s"
"$bin/python" - "$store/$scenario-certificates/$cert_version" "$work/store/$scenario-certificates/$cert_version" "$first" <<'PY'
import json, sys
from pathlib import Path
from clutterbench.datasets.reader import iter_raw
release, ray, first = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
a, b = (json.load(open(d / "manifest.json")) for d in (release, ray))
if not first:
    same = [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    print(("same" if same else "DIFFERENT") + f" certificate shards as the release ({len(a['shards'])} shard(s), "
          + ", ".join(s["sha256"][:16] for s in a["shards"]) + ")")
    sys.exit(0 if same else 1)
def records(d, m):  # key -> the record's raw bytes
    return {key: raw for s in m["shards"] for key, raw in iter_raw(d / s["file"])}
mine, theirs = records(ray, b), records(release, a)
same = [k for k in mine if mine[k] == theirs.get(k)]
print(f"{len(same)} of {len(mine)} certificate records byte-identical to the release's ({len(theirs)} records)")
sys.exit(0 if len(same) == len(mine) > 0 else 1)
PY