#!/usr/bin/env bash
# One 10-minute GPU call for the grasp network: the 8,192-grasp synthesis row (peak memory) beside
# two runs at once under a time budget (bench/gpu_train.sh), each evaluated on the test split:
#   - `grasp` from scratch (the full recipe, stage 1 on the banks);
#   - one more distillation round from the shipped weights (`grasp_cpu_distil3` with batch 32,
#     1,024 samples per epoch and the score head towards attraction, as rounds 8-11): a
#     `--mode network` bank of the shipped weights built on the card first (4 shard processes,
#     100 optimiser steps per task, penetration <= 1 mm as rounds 4-11), then the fine-tune
#     towards it.
#   BUDGET=4 bash bench/gpu_train_call.sh [BUNDLE]    # default runs/clouds3.npz (the bank: up to 2 min first)
# Carry .whl (../shared/tools/device-wheels.sh pyyaml tqdm click trimesh), the bundle (3 views:
# `python -m touchgrasp.models.data runs/clouds3.npz --views 3`, 7.9 MiB, so that the call fits
# the 64 MiB of a transfer), runs/bottle.npz, runs/functional and runs/stable (docs/models.md).
# Writes to $OUT: distil.pt and grasp.pt (the models without optimiser state) and logs.tgz
# (training logs, metrics.csv of both runs, the Table 1 reports and grasp sets, the synthesis row).
set -u
bundle=${1:-runs/clouds3.npz}
source .whl/activate.sh && source "$(dirname "$0")/uninstalled.sh" || exit 1
export PYTHONUNBUFFERED=1 BUDGET=${BUDGET:-4}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
W=${TMPDIR:-/tmp}/touchgrasp-train; rm -rf "$W"; mkdir -p "$W"
cat > "$W/distil.yaml" <<CFG
base: grasp_cpu_distil3
data: {samples_per_epoch: 1024}
train: {batch_size: 32, init: toolkit/models/weights/grasp.safetensors, functional_grasps: $W/bank}
loss: {score_target: attraction}  # as rounds 8-11
CFG
start=$(date +%s)
pids=()
for k in 0 1 2 3; do
  timeout 120 python -m touchgrasp.models.stable_bank "$W/bank" --mode network --num 8 --steps 100 --source "$bundle" \
    --max-penetration-mm 1.0 --device cuda --shard $k/4 > "$W/bank.$k.log" 2>&1 & pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done  # on the PIDs: a bare wait can hang
echo "[$(( $(date +%s) - start )) s] bank: $(ls "$W/bank" | wc -l) tasks, $(cat "$W"/bank.*.log | grep -c kept) logged"
timeout 240 python bench/synthesize.py --device cuda --data runs/bottle.npz --object bottle_000 --batches 8192 \
  --steps 200 --eval-max 256 > "$W/synth.txt" 2>&1 & s=$!
bash "$(dirname "$0")/gpu_train.sh" "$bundle" "$W" "$W/distil.yaml" grasp
wait $s  # on the PID: a bare wait can hang
grep -v -i warn "$W/synth.txt"
for r in distil grasp; do
  cp "$W/$r.pt" "$OUT/$r.pt"; cp "$W/$r/metrics.csv" "$W/$r.metrics.csv"
  timeout 90 python -m touchgrasp.models.evaluate --grasp "$W/$r.pt" --splits test --observations full,partial \
    --device cuda --grasps-out "$W/g_$r" -o "$W/$r.test" 2>&1 | grep -v -i warn | tail -n 8
  echo "[$(( $(date +%s) - start )) s]"
done
tar -czf "$OUT/logs.tgz" -C "$W" --exclude=distil --exclude=grasp --exclude='*.pt' .
