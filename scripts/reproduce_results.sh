#!/usr/bin/env bash
# Rebuild what models/ ships, from nothing, and the numbers of docs/results.md:
# datasets -> the shipped versions (experiments/{giga-4,vgiga-4,vgiga-cvae-4,
# vgiga-cvae-5,hh1-vgiga-cvae}.toml, run by scripts/run_experiment.py) -> clutter-removal
# benchmark -> grasp failures -> diversity -> occupancy head -> household objects and any
# view on the reserved test seeds -> speed.
# DATA, RUNS and REPO (the rebuilt model repository, to compare with models/) default to
# folders outside the repository; nothing tracked is changed. Every step is seeded, and
# a rerun continues where an interrupted one stopped. Times are for 2-core CPU machines:
# about 3 hours of data generation, 2 of training, 1 of benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-../vgiga-data}
RUNS=${RUNS:-../vgiga-runs}
REPO=${REPO:-$RUNS/models}
ROUNDS=${ROUNDS:-20}
PORT=${PORT:-8765}
mkdir -p "$DATA" "$RUNS" "$REPO"

# generate KIND GRASPS SEED NAME: one dataset (train object sets, every yaw labelled),
# then GIGA's cleaning and balancing as selections; continues an interrupted generation.
generate() {
  local resume=()
  [ -d "$DATA/$4" ] && resume=(--resume)
  vgiga generate --scene "$1" --grasps "$2" --seed "$3" --workers 2 --out "$DATA/$4" \
      "${resume[@]}"
  vgiga balance "$DATA/$4"
}

# 1. mixed6 (stage 1 of version 4) and mixed9 (stage 2), docs/results.md "Data".
generate pile 12000 1 pile
generate packed 12000 1 packed
generate pile 2880 2 pile2
for s in 3 4 5; do
  generate pile 9600 "$s" "pile$s"
  generate packed 9600 "$s" "packed$s"
done
generate pile 36000 6 pile6
generate packed 36000 6 packed6
generate pile 48000 9 pile9
generate packed 48000 9 packed9
generate pile 18000 10 pile10
generate packed 18000 10 packed10
[ -d "$DATA/mixed6" ] || python scripts/merge_datasets.py --out "$DATA/mixed6" \
    pile="$DATA/pile" pile2="$DATA/pile2" packed="$DATA/packed" pile3="$DATA/pile3" \
    packed3="$DATA/packed3" pile4="$DATA/pile4" packed4="$DATA/packed4" \
    pile5="$DATA/pile5" packed5="$DATA/packed5" pile6="$DATA/pile6" packed6="$DATA/packed6"
[ -d "$DATA/mixed9" ] || python scripts/merge_datasets.py --out "$DATA/mixed9" \
    pile9="$DATA/pile9" packed9="$DATA/packed9" pile10="$DATA/pile10" packed10="$DATA/packed10"

# 2. The shipped versions, in order (version 5 starts from version 4's encoder):
#    docs/results.md "Training" and "Quality calibration".
echo vgiga-cvae > "$REPO/default"
python scripts/run_experiment.py --data "$DATA" --runs "$RUNS" --models "$REPO" \
    experiments/giga-4.toml experiments/vgiga-4.toml experiments/vgiga-cvae-4.toml \
    experiments/vgiga-cvae-5.toml

# 3. Clutter-removal benchmark and diversity, all shipped versions behind one server on
#    identical scenes (test object sets): docs/results.md "Clutter removal", "Diversity".
vgiga serve --models "$REPO" --host 127.0.0.1 --http-port "$PORT" --grpc-port $((PORT + 1)) &
SERVER=$!
trap 'kill $SERVER' EXIT
python -c "from vgiga_client import Client; Client('http://127.0.0.1:$PORT').wait_ready(300)"
MODELS=(--model giga --model vgiga --model vgiga-cvae:4 --model vgiga-cvae:5)
for kind in pile packed; do
  vgiga evaluate --server "http://127.0.0.1:$PORT" --scene "$kind" --objects blocks \
      --rounds "$ROUNDS" \
      --seeds 0 1 2 3 4 "${MODELS[@]}" --workers 2 --out "$RUNS/eval-$kind"
done
vgiga evaluate --out "$RUNS/eval-pile" --report-only --merge "$RUNS/eval-packed"
python scripts/grasp_failures.py "$RUNS/eval-packed" "$RUNS/eval-pile"
for kind in pile packed; do
  vgiga diversity --server "http://127.0.0.1:$PORT" --scene "$kind" --objects blocks \
      "${MODELS[@]}" \
      --scenes 4 --out "$RUNS/div-$kind"
done
kill "$SERVER" && trap - EXIT

# 4. The occupancy head on fresh scenes: docs/results.md "Occupancy head".
generate pile 600 11 occ11
generate packed 600 11 occ11p
for d in occ11 occ11p; do
  python scripts/occupancy_check.py "$DATA/$d" --model "$REPO/giga/4" --model "$REPO/vgiga/4" \
      --model "$REPO/vgiga-cvae/4"
done

# 5. Version 6 and the two runs beside it (household objects, side and random views) and
#    the benchmark on the reserved test seeds: docs/results.md "Household objects and any
#    view". hhgen KIND GRASPS SEED VIEW NAME [OBJECTS]: a household dataset.
hhgen() {
  local resume=()
  [ -d "$DATA/$5" ] && resume=(--resume)
  vgiga generate --scene "$1" --objects "${6:-household/train}" --grasps "$2" --seed "$3" \
      --view "$4" --workers 2 --out "$DATA/$5" "${resume[@]}" \
      $([ -n "${6:-}" ] && echo --grasps-per-scene 24)
}
hhgen pile 19080 260 side household-pile
hhgen packed 18000 261 side household-packed
hhgen pile 18000 262 random household-pile-random
hhgen packed 18000 263 random household-packed-random
for s in 270:pile-val 271:packed-val 272:pile-val2 273:packed-val2; do
  hhgen "${s#*:}" 480 "${s%%:*}" side "household-${s#*:}" household/validation
done
if [ ! -d "$DATA/household1" ]; then
  python scripts/merge_datasets.py --out "$DATA/household1" pile="$DATA/household-pile" \
      packed="$DATA/household-packed" pile-random="$DATA/household-pile-random" \
      packed-random="$DATA/household-packed-random"
  vgiga balance "$DATA/household1"
fi
python scripts/run_experiment.py --data "$DATA" --runs "$RUNS" --models "$REPO" \
    experiments/hh1-vgiga-cvae.toml experiments/hh1-giga.toml experiments/hh1-vgiga.toml
vgiga serve --models "$REPO" --host 127.0.0.1 --http-port "$PORT" --grpc-port $((PORT + 1)) &
SERVER=$!
trap 'kill $SERVER' EXIT
python -c "from vgiga_client import Client; Client('http://127.0.0.1:$PORT').wait_ready(300)"
for view in side random; do
  for kind in pile packed; do
    vgiga evaluate --server "http://127.0.0.1:$PORT" --split test --scene "$kind" \
        --view "$view" --rounds 4 --model vgiga-cvae:6 --model vgiga-cvae:5 --model giga:4 \
        --workers 2 --out "$RUNS/test-household-$view-$kind"
    vgiga evaluate --server "http://127.0.0.1:$PORT" --split test --objects blocks \
        --scene "$kind" --view "$view" --rounds 4 --model vgiga-cvae:6 --model vgiga-cvae:5 \
        --workers 2 --out "$RUNS/test-blocks-$view-$kind"
  done
done
kill "$SERVER" && trap - EXIT
for d in household-pile-val2 household-packed-val2; do
  python scripts/occupancy_check.py "$DATA/$d" --model "$REPO/vgiga-cvae/6" \
      --model "$REPO/vgiga-cvae/5" --model "$REPO/giga/4"
  python benchmarks/bench_mesh.py "$DATA/$d" --model "$REPO/vgiga-cvae/6" \
      --model "$REPO/vgiga-cvae/5" --scenes 10 --repeats 3 --threads 1
done

# 6. Speed of the default against version 4, side by side for 16 minutes:
#    docs/model_core.md "Speed".
python benchmarks/bench_detect_phases.py --model "$REPO/vgiga-cvae/5" \
    --model "$REPO/vgiga-cvae/4" --minutes 16 --every 120 --log "$RUNS/bench_phases.jsonl"
