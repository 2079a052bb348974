#!/usr/bin/env bash
# Household training data (docs/objects.md): pile and packed scenes of the household train
# objects, side-view TSDFs, grown in alternating chunks with --resume so that both kinds have
# data whenever the job stops, and a stopped job continues where it was.
#   scripts/generate_household.sh DATA_ROOT [CHUNKS]   (env: STEP grasp points per chunk,
#   VGIGA the vgiga command, WORKERS)
# A dataset is a function of its seed and final size only: `vgiga generate` with the
# command its manifest records rebuilds it in one go.
set -euo pipefail
root=${1:?usage: generate_household.sh DATA_ROOT [CHUNKS]}
chunks=${2:-100}
step=${STEP:-6000}
vgiga=${VGIGA:-vgiga}
# grasp points a dataset was last asked for (a stopped chunk's size): a restart goes on
# from there, since --resume may grow a dataset but not shrink it
asked() {
  python3 - "$1/manifest.json" <<'PY' 2>/dev/null || echo 0
import json, sys
m = json.load(open(sys.argv[1]))
print(m["scenes_requested"] * m["grasps_per_scene"])
PY
}
for i in $(seq 1 "$chunks"); do
  for kind in pile packed; do
    if [ "$kind" = pile ]; then seed=260; else seed=261; fi
    [ $((step * i)) -lt "$(asked "$root/household-$kind")" ] && continue
    "$vgiga" generate --scene "$kind" --objects household/train --grasps $((step * i)) \
      --seed "$seed" --workers "${WORKERS:-1}" --resume --quiet --out "$root/household-$kind"
  done
done
