#!/usr/bin/env bash
# The 1.0 evaluation releases: clutters (80 training clutters, as in 0.x, and TEST held-out ones),
# directions over the test split, certificates. Resumable: rerun the same command after a kill.
#   scripts/release_1_0.sh SCENARIO TEST [STORE] [VERSION] [CERT_VERSION]
# The certificates are versioned apart: 1.1.0 certifies episodes that start at the recorded poses
# (1.0.0, of episodes that settled 60 steps first, is superseded; README.md, "Certificates 1.1.0").
set -euo pipefail
scenario=${1:?scenario}; test=${2:?number of test clutters}; store=${3:-runs/store}; version=${4:-1.0.0}; cert_version=${5:-1.1.0}
cb=.venv/bin/clutterbench
$cb datagen clutters --scenario "$scenario" --clutters 80 --test-clutters "$test" --version "$version" --store "$store" --workers 2 --quiet
# the 1.0 releases run the retrieval step desk, food and sundries 1.0.0 ran (PhysX's own contact offset
# of 1 cm, hold 60 and settle 60 steps); newer datasets default to a faster one (README.md, "Cheaper
# labels"); certificates follow their directions
$cb datagen directions --from "$scenario-clutters@$version" --split test --version "$version" --store "$store" --workers 2 --quiet \
  --contact-offset 0.01 --pull-hold 60 --pull-settle 60
$cb datagen certify --from "$scenario-clutters@$version" --split test --version "$cert_version" --store "$store" --workers 2 --quiet
