#!/usr/bin/env bash
# Regenerates samples/sessions/ byte for byte (see samples/README.md). Run from the repository root
# with the project installed: bash samples/regenerate.sh
set -euo pipefail
for task in pour shake rotate; do
  transdex sim record --task "$task" --seed 0 --out "samples/sessions/$task-seed0" \
    --rig samples/rig.yaml --camera-rate 5 --bag-compression bz2
done
