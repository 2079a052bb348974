#!/usr/bin/env bash
# Household training data (docs/objects.md): pile and packed scenes of the household train
# objects, grown in alternating chunks with --resume so that every kind and view has data
# whenever the job stops, and a stopped job continues where it was.
#   scripts/generate_household.sh DATA_ROOT [CHUNKS]   (env: STEP grasp points per chunk,
#   VIEWS the stored observations, "side random" by default, VGIGA the vgiga command,
#   WORKERS)
# Side-view sets are DATA_ROOT/household-KIND (seeds 260 pile, 261 packed), random-view
# sets DATA_ROOT/household-KIND-random (seeds 262, 263).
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
  for view in ${VIEWS:-side random}; do
    for kind in pile packed; do
      case "$view/$kind" in
        side/pile) seed=260 out="$root/household-pile" ;;
        side/packed) seed=261 out="$root/household-packed" ;;
        random/pile) seed=262 out="$root/household-pile-random" ;;
        random/packed) seed=263 out="$root/household-packed-random" ;;
        *) echo "unknown view $view" >&2; exit 2 ;;
      esac
      [ $((step * i)) -lt "$(asked "$out")" ] && continue
      "$vgiga" generate --scene "$kind" --objects household/train --grasps $((step * i)) \
        --view "$view" --seed "$seed" --workers "${WORKERS:-1}" --resume --quiet --out "$out"
    done
  done
done
