#!/usr/bin/env bash
# Rebuild the shipped checkpoints and the numbers of docs/results.md from nothing:
# datasets -> training -> model repository -> clutter-removal benchmark.
# DATA and RUNS default to folders outside the repository (datasets are not committed).
# Times are for this project's 2-core CPU machines; everything is seeded.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-../vgiga-data}
RUNS=${RUNS:-../vgiga-runs}
EPOCHS=${EPOCHS:-12}
ROUNDS=${ROUNDS:-20}
mkdir -p "$DATA" "$RUNS"

# 1. Datasets (train object sets; every yaw labelled), then GIGA's cleaning + balancing.
vgiga generate --scene pile   --grasps 12000 --seed 1 --workers 2 --out "$DATA/pile"
vgiga generate --scene packed --grasps 12000 --seed 1 --workers 2 --out "$DATA/packed"
vgiga generate --scene pile   --grasps 2880  --seed 2 --workers 2 --out "$DATA/pile2"
for s in 3 4; do
  vgiga generate --scene pile   --grasps 9600 --seed $s --workers 2 --out "$DATA/pile$s"
  vgiga generate --scene packed --grasps 9600 --seed $s --workers 2 --out "$DATA/packed$s"
done
for d in pile packed pile2 pile3 packed3 pile4 packed4; do vgiga balance "$DATA/$d"; done
python scripts/merge_datasets.py --out "$DATA/mixed3" \
    pile="$DATA/pile" pile2="$DATA/pile2" packed="$DATA/packed" pile3="$DATA/pile3" \
    packed3="$DATA/packed3" pile4="$DATA/pile4" packed4="$DATA/packed4"

# 2. The three models on the same data and settings (one encoder pass per 32 grasp
#    points of a scene, 2 scenes per step; 90-degree-turn + z-shift augmentation).
for m in vgiga giga vgiga-cvae; do
  vgiga train --dataset "$DATA/mixed3" --selection balanced --model "$m" --out "$RUNS/$m" \
      --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 5e-4 --augment --seed 0
done

# 3. Model repository (best epoch by validation accuracy).
for m in vgiga giga vgiga-cvae; do
  vgiga export "$RUNS/$m" --repo models --name "$m" --version 2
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

# 5. Diversity on fixed pile test scenes (dense simulated ground truth).
vgiga diversity --server http://127.0.0.1:8765 --scene pile --model vgiga --model giga \
    --model vgiga-cvae --scenes 4 --out "$RUNS/div-pile"
