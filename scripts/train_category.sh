#!/usr/bin/env bash
# Train a bundled `cpu`-preset model for one procedural family, from nothing to models/weights/FAMILY:
#   prepare N_TRAIN training shapes (default 1200, seeds from 0) and N_HOLDOUT held-out ones (default 200,
#   seeds from 100000) at 64³, J=2;
#   the generator with its encoder, warm-started from the bundled table model (GEN_INIT), ε-MSE weighted toward
#   large t; the detail predictor from scratch (or DETAIL_INIT); export (EMA or raw weights, whichever has
#   the lower held-out loss, float16).
# Every stage resumes where it stopped (prepare skips finished chunks, training takes --resume), so the
# script can be run again after an interruption.
#
#   scripts/train_category.sh airplane            # GEN_STEPS=4000 DETAIL_STEPS=1500 by default
#   GEN_STEPS=6000 RUNS=/work/runs scripts/train_category.sh lamp
#   GEN_STEPS=1200 DETAIL_STEPS=600 LR_SCHEDULE=cosine DETAIL_INIT=models/weights/table \
#       scripts/train_category.sh cabinet    # a short run: the rate decays to 0, detail warm-started too
#   GEN_INIT=models/weights/cabinet DETAIL_INIT=models/weights/cabinet GEN_LR=2e-4 DETAIL_LR=4e-4 \
#       LR_SCHEDULE=cosine RUNS=runs/v2 VERSION=2 scripts/train_category.sh cabinet   # continue a bundled model
set -euo pipefail
family=${1:?usage: scripts/train_category.sh FAMILY}
cd "$(dirname "$0")/.."
wd=${WAVEDIFF:-.venv/bin/wavediff}
data=${DATA:-data}
runs=${RUNS:-runs}
gen_steps=${GEN_STEPS:-4000}
detail_steps=${DETAIL_STEPS:-1500}
precision=${PRECISION:-auto}
version=${VERSION:-1}
n_train=${N_TRAIN:-1200}
n_holdout=${N_HOLDOUT:-200}
lr_schedule=${LR_SCHEDULE:-constant}
gen_init=${GEN_INIT:-models/weights/table}
detail_init=${DETAIL_INIT:-}
gen_lr=${GEN_LR:-3e-4}
detail_lr=${DETAIL_LR:-5e-4}

"$wd" prepare "synth:$family:$n_train:0" "$data/${family}64_train" --resolution 64 --levels 2 --workers 2 --chunk-size 100
"$wd" prepare "synth:$family:$n_holdout:100000" "$data/${family}64_holdout" --resolution 64 --levels 2 --workers 2 \
    --chunk-size 100

# Each network resumes its own run where one exists, else starts from its init (the detail predictor's is optional).
gen_start=(--init-from="$gen_init")
[ -d "$runs/${family}_gen/latest" ] && gen_start=(--resume)
detail_start=()
if [ -d "$runs/${family}_detail/latest" ]; then detail_start=(--resume)
elif [ -n "$detail_init" ]; then detail_start=(--init-from="$detail_init"); fi
"$wd" train generator --data "$data/${family}64_train" --val-data "$data/${family}64_holdout" --preset cpu \
    --encoder --out "$runs/${family}_gen" --batch-size 8 --lr "$gen_lr" --ckpt-every 100 --ema-decay 0.995 \
    --threads 2 --steps "$gen_steps" --high-t-weight 20 --precision "$precision" --lr-schedule "$lr_schedule" \
    "${gen_start[@]}"
"$wd" train detail --data "$data/${family}64_train" --val-data "$data/${family}64_holdout" --preset cpu \
    --out "$runs/${family}_detail" --batch-size 8 --lr "$detail_lr" --ckpt-every 100 --ema-decay 0.995 --threads 2 \
    --steps "$detail_steps" --precision "$precision" --lr-schedule "$lr_schedule" "${detail_start[@]}"
"$wd" train export --generator "$runs/${family}_gen" --detail "$runs/${family}_detail" \
    --out "models/weights/$family" --category "$family" --version "$version"
