#!/usr/bin/env bash
# Rebuild the shipped checkpoints and the numbers of docs/results.md from nothing:
# datasets -> training (version 3) -> fine-tuning on fresh data + calibration (version 4)
# -> model repository -> clutter-removal benchmark -> diversity.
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

# 3. Version 3 (best epoch by validation accuracy), the start of version 4.
for m in vgiga giga vgiga-cvae; do
  vgiga export "$RUNS/$m" --repo models --name "$m" --version 3
done

# 4. Version 4: fresh data (seeds 9 and 10), the three models fine-tuned from version 3 on
#    it with the same settings (lr 2e-4; epoch 0 of each run is version 3 on the new
#    validation split), then vgiga-cvae's quality calibrated on that split.
vgiga generate --scene pile   --grasps 48000 --seed 9  --workers 2 --out "$DATA/pile9"
vgiga generate --scene packed --grasps 48000 --seed 9  --workers 2 --out "$DATA/packed9"
vgiga generate --scene pile   --grasps 18000 --seed 10 --workers 2 --out "$DATA/pile10"
vgiga generate --scene packed --grasps 18000 --seed 10 --workers 2 --out "$DATA/packed10"
for d in pile9 packed9 pile10 packed10; do vgiga balance "$DATA/$d"; done
python scripts/merge_datasets.py --out "$DATA/mixed9" pile9="$DATA/pile9" \
    packed9="$DATA/packed9" pile10="$DATA/pile10" packed10="$DATA/packed10"
for m in vgiga giga vgiga-cvae; do
  vgiga train --dataset "$DATA/mixed9" --selection balanced --model "$m" --init "models/$m/3" \
      --out "$RUNS/ft/$m" --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 2e-4 \
      --augment --seed 0
done
# versions are written once: rebuilding version 4 removes the shipped one first
rm -rf models/vgiga/4 models/giga/4 models/vgiga-cvae/4
for m in vgiga giga; do
  vgiga export "$RUNS/ft/$m" --repo models --name "$m" --version 4
done
vgiga calibrate "$RUNS/ft/vgiga-cvae/best" --dataset "$DATA/mixed9" --out models/vgiga-cvae/4
rm -rf models/vgiga/3 models/giga/3 models/vgiga-cvae/3  # the shipped repository: version 4
echo vgiga-cvae > models/default
# the benchmark also runs the uncalibrated vgiga-cvae (same weights), from a copy
EVAL_REPO="$RUNS/eval-repo"
rm -rf "$EVAL_REPO" && cp -r models "$EVAL_REPO"
vgiga export "$RUNS/ft/vgiga-cvae" --repo "$EVAL_REPO" --name vgiga-cvae-uncal --version 4

# 5. Clutter-removal benchmark, all models on identical scenes (test object sets).
vgiga serve --models "$EVAL_REPO" --host 127.0.0.1 --http-port 8765 --grpc-port 8766 &
SERVER=$!
trap 'kill $SERVER' EXIT
sleep 20
for kind in pile packed; do
  vgiga evaluate --server http://127.0.0.1:8765 --scene "$kind" --objects blocks --rounds "$ROUNDS" \
      --seeds 0 1 2 3 4 --model vgiga --model giga --model vgiga-cvae \
      --model vgiga-cvae-uncal --workers 2 --out "$RUNS/eval-$kind"
done
vgiga evaluate --out "$RUNS/eval-pile" --report-only --merge "$RUNS/eval-packed"
for kind in pile packed; do  # uncalibrated vgiga-cvae at min quality 0.25 (docs/results.md)
  vgiga evaluate --server http://127.0.0.1:8765 --scene "$kind" --objects blocks --rounds "$ROUNDS" \
      --seeds 0 1 2 3 4 --model vgiga-cvae-uncal --min-quality 0.25 --workers 2 \
      --out "$RUNS/eval-$kind-cvae025"
done
python scripts/grasp_failures.py "$RUNS/eval-packed" "$RUNS/eval-pile"

# 6. Diversity on fixed test scenes (dense simulated ground truth, cached in gt/).
for kind in pile packed; do
  vgiga diversity --server http://127.0.0.1:8765 --scene "$kind" --objects blocks --model vgiga --model giga \
      --model vgiga-cvae --model vgiga-cvae-uncal --scenes 4 --out "$RUNS/div-$kind"
  mkdir -p "$RUNS/div-$kind-cvae025"  # same scenes: reuse their simulated ground truth
  cp -r "$RUNS/div-$kind/gt" "$RUNS/div-$kind-cvae025/"
  vgiga diversity --server http://127.0.0.1:8765 --scene "$kind" --objects blocks --model vgiga-cvae-uncal \
      --min-quality 0.25 --temperatures --scenes 4 --out "$RUNS/div-$kind-cvae025"
done

# 7. vgiga-cvae-fast version 1, the fast shapes (docs/model_core.md, "Fast shapes"): a
#    narrower U-Net (16 start filters), 16-d latent, 3 decoder blocks with z entering the
#    last; trained from scratch on the first 290 pile and 313 packed scenes of seed 9 (the
#    generation of pile9/packed9 was stopped there for time: the same scenes as the first
#    ones of the full run, scenes are seeded by index), calibrated on its own validation
#    split. The run with the encoder distilled from version 4 (--teacher) is the ablation
#    of docs/results.md; the plain run is shipped (better calibrated validation figures).
vgiga generate --scene pile   --grasps 34800 --seed 9 --workers 2 --out "$DATA/pile9s"
vgiga generate --scene packed --grasps 37560 --seed 9 --workers 2 --out "$DATA/packed9s"
for d in pile9s packed9s; do vgiga balance "$DATA/$d"; done
python scripts/merge_datasets.py --out "$DATA/mixed9s" pile9="$DATA/pile9s" packed9="$DATA/packed9s"
FAST="--set unet_start_filters=16 --set latent_dim=16 --set n_blocks=3 --set latent_block=2"
for run in plain distil; do
  extra=""; [ "$run" = distil ] && extra="--teacher models/vgiga-cvae/4"
  # shellcheck disable=SC2086
  vgiga train --dataset "$DATA/mixed9s" --selection balanced --model vgiga-cvae \
      --out "$RUNS/fast-$run" --epochs 10 --batch-size 2 --grasps-per-item 32 --lr 5e-4 \
      --augment --seed 0 $FAST $extra
done
rm -rf models/vgiga-cvae-fast/1
vgiga calibrate "$RUNS/fast-plain/best" --dataset "$DATA/mixed9s" --out models/vgiga-cvae-fast/1

# Serve a repository on PORT (gRPC on PORT + 1) and run the benchmark of step 5 on both
# scene kinds for the given models: serve_and_evaluate REPO PORT OUT_PREFIX MODEL...
# (EVAL_ARGS: more `vgiga evaluate` options, e.g. "--min-quality 0.25")
serve_and_evaluate() {
  local repo=$1 port=$2 out=$3 models=() pid kind m
  shift 3
  for m in "$@"; do models+=(--model "$m"); done
  vgiga serve --models "$repo" --host 127.0.0.1 --http-port "$port" \
      --grpc-port $((port + 1)) &
  pid=$!
  sleep 20
  for kind in packed pile; do
    # shellcheck disable=SC2086
    vgiga evaluate --server "http://127.0.0.1:$port" --scene "$kind" --objects blocks --rounds "$ROUNDS" \
        --seeds 0 1 2 3 4 "${models[@]}" --workers 2 --out "$out-$kind" ${EVAL_ARGS:-}
  done
  kill "$pid"
}

# Version 4's two stages for a candidate NAME, one thread (candidates run side by side):
# stage 1 on mixed6 (lr 5e-4) into RUNS/NAME6-s0; stage 2 on mixed9 (lr 2e-4) from stage
# 1's best, kept as docs/results/checkpoints/NAME6-s0, into RUNS/NAME69-s0. Seed 0; the
# arguments after NAME join the command.
stage1() {
  local c=$1
  shift
  OMP_NUM_THREADS=1 vgiga train --dataset "$DATA/mixed6" --selection balanced \
      --model vgiga-cvae --out "$RUNS/${c}6-s0" --epochs "$EPOCHS" --batch-size 2 \
      --grasps-per-item 32 --lr 5e-4 --augment --seed 0 "$@"
}
stage2() {
  local c=$1
  shift
  rm -rf "docs/results/checkpoints/${c}6-s0"
  cp -r "$RUNS/${c}6-s0/best" "docs/results/checkpoints/${c}6-s0"
  OMP_NUM_THREADS=1 vgiga train --dataset "$DATA/mixed9" --selection balanced \
      --model vgiga-cvae --init "docs/results/checkpoints/${c}6-s0" --out "$RUNS/${c}69-s0" \
      --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 2e-4 --augment --seed 0 "$@"
}

# Calibrate the stage-2 runs RUNS/RUN/best (on mixed9) into a copy EVAL of models/, as
# vgiga-cvae-RUN/1, and keep each calibrated checkpoint in docs/results/checkpoints/RUN.
calibrate_and_keep() {
  local eval=$1 r
  shift
  rm -rf "$eval" && cp -r models "$eval"
  for r in "$@"; do
    vgiga calibrate "$RUNS/$r/best" --dataset "$DATA/mixed9" --out "$eval/vgiga-cvae-$r/1"
    rm -rf "docs/results/checkpoints/$r"
    cp -r "$eval/vgiga-cvae-$r/1" "docs/results/checkpoints/$r"
  done
}

# 8. A second fast run (not shipped; docs/results.md, "A second fast run on more data"):
#    the shapes and recipe of step 7, from scratch on all of seed 9 (pile9 / packed9 of
#    step 4, 400 scenes each: 1.31x version 1's balanced points). One run, two threads.
python scripts/merge_datasets.py --out "$DATA/mixed9f" pile9="$DATA/pile9" \
    packed9="$DATA/packed9"
# shellcheck disable=SC2086
vgiga train --dataset "$DATA/mixed9f" --selection balanced --model vgiga-cvae \
    --out "$RUNS/fast2" --epochs 10 --batch-size 2 --grasps-per-item 32 --lr 5e-4 \
    --augment --seed 0 $FAST
rm -rf "$RUNS/eval-repo2" && cp -r models "$RUNS/eval-repo2"
vgiga calibrate "$RUNS/fast2/best" --dataset "$DATA/mixed9f" \
    --out "$RUNS/eval-repo2/vgiga-cvae-fast/2"
serve_and_evaluate "$RUNS/eval-repo2" 8775 "$RUNS/eval2" vgiga-cvae-fast:2 vgiga-cvae-fast:1

# 9. Shapes ablation (not shipped; docs/results.md): version 4's shapes, the data and
#    recipe of step 8.
vgiga train --dataset "$DATA/mixed9f" --selection balanced --model vgiga-cvae \
    --out "$RUNS/gshape" --epochs 10 --batch-size 2 --grasps-per-item 32 --lr 5e-4 \
    --augment --seed 0
rm -rf "$RUNS/eval-repo3" && mkdir -p "$RUNS/eval-repo3"
echo vgiga-cvae-g9f > "$RUNS/eval-repo3/default"
vgiga calibrate "$RUNS/gshape/best" --dataset "$DATA/mixed9f" \
    --out "$RUNS/eval-repo3/vgiga-cvae-g9f/1"
serve_and_evaluate "$RUNS/eval-repo3" 8785 "$RUNS/eval3" vgiga-cvae-g9f:1

# 10. The fast shapes trained the way version 4 was (docs/results.md, the section of that
#     name), stage 1: from scratch on mixed6 (step 1: version 3's data and
#     recipe), training seeds 0 and 1 side by side with one thread each. The best epochs
#     are committed (docs/results/checkpoints/fast6-s*, <1 MB each), so that stage 2 can
#     start on a machine that no longer has mixed6. Benchmarked beside version 3 (git
#     history), all three uncalibrated at min quality 0.25, the operating point version 3
#     was benchmarked at (its calibration needs its own mixed6 split, and a regenerated
#     mixed6 differs in a few trials of seed 1: docs/results.md), then the two runs
#     calibrated on their own mixed6 validation splits at the default 0.5.
for seed in 0 1; do
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=1 vgiga train --dataset "$DATA/mixed6" --selection balanced \
      --model vgiga-cvae --out "$RUNS/fast6-s$seed" --epochs "$EPOCHS" --batch-size 2 \
      --grasps-per-item 32 --lr 5e-4 --augment --seed "$seed" $FAST &
done
wait
EVAL4="$RUNS/eval-repo4"
rm -rf "$EVAL4" && mkdir -p "$EVAL4/vgiga-cvae/3" && echo vgiga-cvae > "$EVAL4/default"
for f in config.json model.safetensors model_card.json model_card.md; do
  git show "09fb852:models/vgiga-cvae/3/$f" > "$EVAL4/vgiga-cvae/3/$f"
done
for seed in 0 1; do
  vgiga export "$RUNS/fast6-s$seed" --repo "$EVAL4" --name "vgiga-cvae-fast6-s$seed" --version 1
  vgiga calibrate "$RUNS/fast6-s$seed/best" --dataset "$DATA/mixed6" \
      --out "$EVAL4/vgiga-cvae-fast6-s$seed/2"
  rm -rf "docs/results/checkpoints/fast6-s$seed" && mkdir -p docs/results/checkpoints
  cp -r "$RUNS/fast6-s$seed/best" "docs/results/checkpoints/fast6-s$seed"
done
EVAL_ARGS="--min-quality 0.25" serve_and_evaluate "$EVAL4" 8795 "$RUNS/eval4q" \
    vgiga-cvae:3 vgiga-cvae-fast6-s0:1 vgiga-cvae-fast6-s1:1
serve_and_evaluate "$EVAL4" 8795 "$RUNS/eval4c" vgiga-cvae-fast6-s0:2 vgiga-cvae-fast6-s1:2

# 11. Stage 2 of step 10: the two runs fine-tuned on mixed9 (step 4) from their committed
#     stage-1 checkpoints with version 4's settings (lr 2e-4), calibrated on mixed9's
#     validation split, and benchmarked beside version 4 in the same run.
EVAL5="$RUNS/eval-repo5"
rm -rf "$EVAL5" && cp -r models "$EVAL5"
for seed in 0 1; do
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=1 vgiga train --dataset "$DATA/mixed9" --selection balanced \
      --model vgiga-cvae --init "docs/results/checkpoints/fast6-s$seed" \
      --out "$RUNS/fast69-s$seed" --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 \
      --lr 2e-4 --augment --seed "$seed" $FAST &
done
wait
for seed in 0 1; do
  vgiga calibrate "$RUNS/fast69-s$seed/best" --dataset "$DATA/mixed9" \
      --out "$EVAL5/vgiga-cvae-fast69-s$seed/1"
done
serve_and_evaluate "$EVAL5" 8805 "$RUNS/eval5" vgiga-cvae:4 vgiga-cvae-fast69-s0:1 \
    vgiga-cvae-fast69-s1:1

# 12. The "mid" shapes (docs/results.md, the section of that name): GIGA's U-Net (32 start
#     filters) with the fast decoder (latent 16, 3 blocks, z before the last), trained the
#     way version 4 was (stage 1 on mixed6, stage 2 on mixed9), seed 0, two threads;
#     calibrated on mixed9 and benchmarked (version 4 ran on the same scenes in step 11).
MID="--set latent_dim=16 --set n_blocks=3 --set latent_block=2"
# shellcheck disable=SC2086
vgiga train --dataset "$DATA/mixed6" --selection balanced --model vgiga-cvae \
    --out "$RUNS/mid6-s0" --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 5e-4 \
    --augment --seed 0 $MID
rm -rf docs/results/checkpoints/mid6-s0 && cp -r "$RUNS/mid6-s0/best" docs/results/checkpoints/mid6-s0
# shellcheck disable=SC2086
vgiga train --dataset "$DATA/mixed9" --selection balanced --model vgiga-cvae \
    --init docs/results/checkpoints/mid6-s0 --out "$RUNS/mid69-s0" --epochs "$EPOCHS" --batch-size 2 \
    --grasps-per-item 32 --lr 2e-4 --augment --seed 0 $MID
EVAL6="$RUNS/eval-repo6"
rm -rf "$EVAL6" && cp -r models "$EVAL6"
vgiga calibrate "$RUNS/mid69-s0/best" --dataset "$DATA/mixed9" \
    --out "$EVAL6/vgiga-cvae-mid69-s0/1"
rm -rf docs/results/checkpoints/mid69-s0 && cp -r "$EVAL6/vgiga-cvae-mid69-s0/1" docs/results/checkpoints/mid69-s0
serve_and_evaluate "$EVAL6" 8815 "$RUNS/eval6" vgiga-cvae-mid69-s0:1

# 13. Two decoder candidates (docs/results.md, "Two decoder candidates"), trained the way
#     version 4 was, seed 0, side by side with OMP_NUM_THREADS=1 (35 minutes for both stage
#     1s, on the idle machine), calibrated on mixed9 and benchmarked (version 4 ran on the
#     same scenes in step 11). l16: version 4's shapes with latent 16; b4: latent 16, 4
#     blocks, z before block 2. Speed of the shapes: python benchmarks/bench_shapes.py.
L16=(--set latent_dim=16)
B4=(--set latent_dim=16 --set n_blocks=4 --set latent_block=1)
stage1 l16 "${L16[@]}" & stage1 b4 "${B4[@]}" & wait
stage2 l16 "${L16[@]}" & stage2 b4 "${B4[@]}" & wait
EVAL7="$RUNS/eval-repo7"
calibrate_and_keep "$EVAL7" l1669-s0 b469-s0
serve_and_evaluate "$EVAL7" 8825 "$RUNS/eval7" vgiga-cvae-l1669-s0:1 vgiga-cvae-b469-s0:1

# 14. Control for steps 10-13 (docs/results.md, "Two decoder candidates"): version 4's own
#     shapes retrained the same way with this code and step 1's regenerated data, seed 0,
#     two threads; calibrated on mixed9 and benchmarked.
vgiga train --dataset "$DATA/mixed6" --selection balanced --model vgiga-cvae \
    --out "$RUNS/v4ctl6-s0" --epochs "$EPOCHS" --batch-size 2 --grasps-per-item 32 --lr 5e-4 \
    --augment --seed 0
vgiga train --dataset "$DATA/mixed9" --selection balanced --model vgiga-cvae \
    --init "$RUNS/v4ctl6-s0/best" --out "$RUNS/v4ctl69-s0" --epochs "$EPOCHS" --batch-size 2 \
    --grasps-per-item 32 --lr 2e-4 --augment --seed 0
EVAL8="$RUNS/eval-repo8"
rm -rf "$EVAL8" && cp -r models "$EVAL8"
vgiga calibrate "$RUNS/v4ctl69-s0/best" --dataset "$DATA/mixed9" \
    --out "$EVAL8/vgiga-cvae-v4ctl69-s0/1"
rm -rf docs/results/checkpoints/v4ctl69-s0
cp -r "$EVAL8/vgiga-cvae-v4ctl69-s0/1" docs/results/checkpoints/v4ctl69-s0
serve_and_evaluate "$EVAL8" 8835 "$RUNS/eval8" vgiga-cvae-v4ctl69-s0:1

# 15. Stage 2 alone from the committed version 3 (git e0be2d3) with this code, calibrated
#     and benchmarked on packed: reproduces version 4 (docs/results.md, "Two decoder
#     candidates"), so the control's gap is in stage 1.
mkdir -p "$RUNS/v3" && for f in config.json model.safetensors model_card.json model_card.md; do
  git show "e0be2d3:models/vgiga-cvae/3/$f" > "$RUNS/v3/$f"; done
vgiga train --dataset "$DATA/mixed9" --selection balanced --model vgiga-cvae \
    --init "$RUNS/v3" --out "$RUNS/v3s2-s0" --epochs "$EPOCHS" --batch-size 2 \
    --grasps-per-item 32 --lr 2e-4 --augment --seed 0
EVAL9="$RUNS/eval-repo9"
rm -rf "$EVAL9" && cp -r models "$EVAL9"
vgiga calibrate "$RUNS/v3s2-s0/best" --dataset "$DATA/mixed9" --out "$EVAL9/vgiga-cvae-v3s2-s0/1"
serve_and_evaluate "$EVAL9" 8845 "$RUNS/eval9" vgiga-cvae-v3s2-s0:1

# 16. Stage 1's code against version 3's (git e0be2d3, checked out in a worktree): 30
#     steps of step 14's run with each, on the same data, one thread each. Every training
#     and validation loss agrees to the last digit; only val_acc differs (e0be2d3 also
#     scored a group's filler rows). So today's stage 1 is version 3's, and the control's
#     gap (step 14) is the run's draw: step 1's regenerated mixed6 differs from version 3's
#     by one positive, and a different float summation order diverges the same way.
data_abs=$(cd "$DATA" && pwd) runs_abs=$(cd "$RUNS" && pwd)  # each side runs in its own tree
rm -rf "$runs_abs/code-e0be2d3" && git worktree add -f "$runs_abs/code-e0be2d3" e0be2d3
for side in today e0be2d3; do
  rm -rf "$runs_abs/codecheck-$side"
  root=$PWD; [ "$side" = today ] || root="$runs_abs/code-e0be2d3"
  (cd "$root" && OMP_NUM_THREADS=1 PYTHONPATH="$root:$root/proto" python -m vgiga.cli train \
      --dataset "$data_abs/mixed6" --selection balanced --model vgiga-cvae \
      --out "$runs_abs/codecheck-$side" --epochs 1 --batch-size 2 --grasps-per-item 32 \
      --lr 5e-4 --augment --seed 0 --max-steps-per-epoch 30) &
done
wait
python - "$RUNS/codecheck-today/metrics.csv" "$RUNS/codecheck-e0be2d3/metrics.csv" <<'PY'
import csv, sys
a, b = (next(csv.DictReader(open(p))) for p in sys.argv[1:])
keys = [k for k in a if "loss" in k and k in b]
print("losses equal:", all(a[k] == b[k] for k in keys), f"({len(keys)} terms)")
print("val_acc:", a["val_acc"], "(today)", b["val_acc"], "(e0be2d3)")
PY
git worktree remove --force "$RUNS/code-e0be2d3"

# 17. Decoders on version 4's frozen encoder (docs/results.md, "Decoders on version 4's
#     encoder"): `--init-encoder models/vgiga-cvae/4 --freeze-encoder`, version 4's recipe
#     otherwise (stage 1 mixed6 lr 5e-4, stage 2 mixed9 lr 2e-4, seed 0), side by side with
#     OMP_NUM_THREADS=1 (~10 minutes a stage: the encoder's backward pass is gone). fzmid:
#     the mid shapes (latent 16, 3 blocks, z before block 3); fzv4: version 4's own shapes
#     (the control). Calibrated on mixed9 and benchmarked on step 11's scenes.
V4ENC=(--init-encoder models/vgiga-cvae/4 --freeze-encoder)
stage1 fzmid "${V4ENC[@]}" --set latent_dim=16 --set n_blocks=3 --set latent_block=2 &
stage1 fzv4 "${V4ENC[@]}" &
wait
stage2 fzmid --freeze-encoder & stage2 fzv4 --freeze-encoder & wait
EVAL10="$RUNS/eval-repo10"
calibrate_and_keep "$EVAL10" fzmid69-s0 fzv469-s0
serve_and_evaluate "$EVAL10" 8855 "$RUNS/eval10" vgiga-cvae-fzmid69-s0:1 vgiga-cvae-fzv469-s0:1

# 18. Two blocks after z on version 4's frozen encoder (docs/results.md, "Decoders on
#     version 4's encoder"), as step 17: fz23 (latent 16, 3 blocks, z before block 2) and
#     fz24 (latent 16, 4 blocks, z before block 3).
stage1 fz23 "${V4ENC[@]}" --set latent_dim=16 --set n_blocks=3 --set latent_block=1 &
stage1 fz24 "${V4ENC[@]}" --set latent_dim=16 --set n_blocks=4 --set latent_block=2 &
wait
stage2 fz23 --freeze-encoder & stage2 fz24 --freeze-encoder & wait
EVAL11="$RUNS/eval-repo11"
calibrate_and_keep "$EVAL11" fz2369-s0 fz2469-s0
serve_and_evaluate "$EVAL11" 8865 "$RUNS/eval11" vgiga-cvae-fz2369-s0:1 vgiga-cvae-fz2469-s0:1
# Version 5, the default (the latest vgiga-cvae version): fz24, calibrated the same way
# (docs/results.md, "Decoders on version 4's encoder"; speed: docs/model_core.md,
# "2026-12-21", python benchmarks/bench_detect_phases.py --model models/vgiga-cvae/5
# --model models/vgiga-cvae/4 --minutes 16).
rm -rf models/vgiga-cvae/5
vgiga calibrate "$RUNS/fz2469-s0/best" --dataset "$DATA/mixed9" --out models/vgiga-cvae/5

# 19. Diversity of version 5 beside version 4 (docs/results.md, "Decoders on version 4's
#     encoder"), step 6's scenes; fz23 on the same cached ground truth.
rm -rf "$EVAL11/vgiga-cvae/5" && cp -r models/vgiga-cvae/5 "$EVAL11/vgiga-cvae/5"
vgiga serve --models "$EVAL11" --host 127.0.0.1 --http-port 8885 --grpc-port 8886 &
pid=$!
sleep 20
for kind in packed pile; do
  rm -rf "$RUNS/div5-$kind" && mkdir -p "$RUNS/div5-$kind"
  [ -d "$RUNS/div-$kind/gt" ] && cp -r "$RUNS/div-$kind/gt" "$RUNS/div5-$kind/"
  vgiga diversity --server http://127.0.0.1:8885 --scene "$kind" --objects blocks --model giga \
      --model vgiga-cvae:4 --model vgiga-cvae:5 --scenes 4 --out "$RUNS/div5-$kind"
  mkdir -p "$RUNS/div23-$kind" && cp -r "$RUNS/div5-$kind/gt" "$RUNS/div23-$kind/"
  vgiga diversity --server http://127.0.0.1:8885 --scene "$kind" --objects blocks --model giga \
      --model vgiga-cvae-fz2369-s0:1 --scenes 4 --out "$RUNS/div23-$kind"
done
kill "$pid"
