#!/usr/bin/env bash
# Rebuild the shipped checkpoints and the numbers of docs/results.md from nothing:
# datasets -> training -> model repository -> clutter-removal benchmark.
# DATA and RUNS default to folders outside the repository (datasets are not committed).
# Times are for this project's 2-core CPU machines; everything is seeded.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-../vgiga-data}
RUNS=${RUNS:-../vgiga-runs}
EPOCHS=${EPOCHS:-8}
ROUNDS=${ROUNDS:-20}
mkdir -p "$DATA" "$RUNS"

# 1. Datasets (train object sets; every yaw labelled), then GIGA's cleaning + balancing.
vgiga generate --scene pile   --grasps 12000 --seed 1 --workers 2 --out "$DATA/pile"
vgiga generate --scene packed --grasps 12000 --seed 1 --workers 2 --out "$DATA/packed"
vgiga generate --scene pile   --grasps 2880  --seed 2 --workers 2 --out "$DATA/pile2"
for s in 3 4 5; do
  vgiga generate --scene pile   --grasps 9600 --seed $s --workers 2 --out "$DATA/pile$s"
  vgiga generate --scene packed --grasps 9600 --seed $s --workers 2 --out "$DATA/packed$s"
done
vgiga generate --scene pile   --grasps 36000 --seed 6 --workers 2 --out "$DATA/pile6"
vgiga generate --scene packed --grasps 36000 --seed 6 --workers 2 --out "$DATA/packed6"
for d in pile packed pile2 pile3 packed3 pile4 packed4 pile5 packed5 pile6 packed6; do
  vgiga balance "$DATA/$d"
done
python scripts/merge_datasets.py --out "$DATA/mixed6" \
    pile="$DATA/pile" pile2="$DATA/pile2" packed="$DATA/packed" pile3="$DATA/pile3" \
    packed3="$DATA/packed3" pile4="$DATA/pile4" packed4="$DATA/packed4" \
    pile5="$DATA/pile5" packed5="$DATA/packed5" pile6="$DATA/pile6" packed6="$DATA/packed6"

# 2. The three models on the same data and settings (one encoder pass per 32 grasp
#    points of a scene, 2 scenes per step; 90-degree-turn + z-shift augmentation). The
#    shipped runs trained the three side by side with OMP_NUM_THREADS=1 (~230 s per epoch
#    each on 2 cores); other thread counts change float summation order, not the recipe.
for m in vgiga giga vgiga-cvae; do
  vgiga train --dataset "$DATA/mixed6" --selection balanced --model "$m" --out "$RUNS/$m" \
      --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 5e-4 --augment --seed 0
done

# 3. Model repository (best epoch by validation accuracy).
for m in vgiga giga vgiga-cvae; do
  vgiga export "$RUNS/$m" --repo models --name "$m" --version 3
done
echo vgiga > models/default

# 4. Clutter-removal benchmark, all models on identical scenes (test object sets).
vgiga serve --models models --host 127.0.0.1 --http-port 8765 --grpc-port 8766 &
SERVER=$!
trap 'kill $SERVER' EXIT
for kind in pile packed; do
  vgiga evaluate --server http://127.0.0.1:8765 --scene "$kind" --rounds "$ROUNDS" \
      --seeds 0 1 2 3 4 --model vgiga --model giga --model vgiga-cvae --workers 2 \
      --out "$RUNS/eval-$kind"
done
vgiga evaluate --out "$RUNS/eval-pile" --report-only --merge "$RUNS/eval-packed"
for kind in pile packed; do  # vgiga-cvae at min quality 0.25 (docs/results.md)
  vgiga evaluate --server http://127.0.0.1:8765 --scene "$kind" --rounds "$ROUNDS" \
      --seeds 0 1 2 3 4 --model vgiga-cvae --min-quality 0.25 --workers 2 \
      --out "$RUNS/eval-$kind-cvae025"
done
python scripts/grasp_failures.py "$RUNS/eval-packed" "$RUNS/eval-pile"

# 5. Diversity on fixed test scenes (dense simulated ground truth).
for kind in pile packed; do
  vgiga diversity --server http://127.0.0.1:8765 --scene "$kind" --model vgiga --model giga \
      --model vgiga-cvae --scenes 4 --out "$RUNS/div-$kind"
done
