#!/usr/bin/env bash
# The GPU distillation run of docs/benchmarks.md ("On an H200: distillation on the card") in two
# 10-minute calls on one warm node (the node keeps runs/ between them):
#   bash bench/gpu_distil.sh 1 [BUNDLE]          # carry .whl and BUNDLE (default runs/clouds3.npz)
#   bash bench/gpu_distil.sh 2 [BUNDLE] [VAL]    # carry VAL (a held-out cloud bundle; default
#                                                 runs/val976/clouds.npz, docs/benchmarks.md)
# Leg 1: the wheels; the network bank of the shipped weights on the card (6 shard processes, 8
# hypotheses per task after 100 optimiser steps, penetration <= 1 mm) in runs/netbank; then
# grasp_gpu_mid (12 minutes, stopped at the call's end: its checkpoints are per epoch) and
# grasp_gpu_distil (5 minutes) at once. Leg 2: grasp_gpu_mid resumed to the end of its budget,
# then the shipped network and both runs evaluated (own top-1 and all K, full clouds) on VAL
# (--draws 2) and on BUNDLE's test split (--draws 4). Writes to $OUT: the runs' models without
# optimiser state (leg 1), metrics.csv and the reports in reports.tgz (leg 2).
set -u
leg=${1:?leg 1 or 2}
bundle=${2:-runs/clouds3.npz}
val=${3:-runs/val976/clouds.npz}
case "$leg" in 1|2) ;; *) echo "leg must be 1 or 2, found $leg" >&2; exit 2 ;; esac
t0=$(date +%s); el() { echo "[$(( $(date +%s) - t0 )) s] $*"; }
left() { echo $(( ${1:-575} - ($(date +%s) - t0) )); }  # seconds left of this call's ~10 minutes
site=runs/gpu_distil/site  # under runs/: what the node keeps between the two calls
mkdir -p "$site"
if [ "$leg" = 2 ] && [ ! -d "$site/warp" ]; then
  echo "$site: no wheels here; run leg 1 on this node first (a fresh node keeps nothing)" >&2; exit 2
fi
if [ "$leg" = 1 ]; then
  [ -d "$site/warp" ] || tar -xJf .whl/warp-slim.tar.xz -C "$site"
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" .whl/*.whl
fi
export PYTHONPATH="$PWD/$site${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
source "$(dirname "$0")/uninstalled.sh"
W=runs/gpu_distil; mkdir -p "$W"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
T="python -m touchgrasp.models.train --data $bundle --device cuda --quiet"
strip() {  # the model without its optimiser state, small enough to carry back
  python - "$1" "$2" <<'PY'
import sys, torch
ck = torch.load(sys.argv[1], map_location="cpu", weights_only=True)
for k in ("optimizer", "scheduler"):
    ck.pop(k, None)
torch.save(ck, sys.argv[2])
print(sys.argv[2], "epochs", ck["epoch"] + 1, "elapsed", round(ck["history"][-1]["elapsed_s"], 1), "s")
PY
}
if [ "$leg" = 1 ]; then
  pids=()
  for k in 0 1 2 3 4 5; do
    timeout 150 python -m touchgrasp.models.stable_bank runs/netbank --mode network --num 8 --steps 100 \
      --source "$bundle" --max-penetration-mm 1.0 --device cuda --shard $k/6 --threads 1 > "$W/bank.$k.log" 2>&1 & pids+=($!)
  done
  rc=0
  for p in "${pids[@]}"; do wait "$p" || rc=1; done  # on the PIDs: a bare wait can hang
  el "bank: $(ls runs/netbank/*.npz | wc -l) sets"
  [ $rc = 0 ] || { echo "a bank shard failed or ran out of time: see $W/bank.*.log" >&2; exit 1; }
  left=$(left)
  [ "$left" -gt 60 ] || { echo "only $left s left for training" >&2; exit 1; }
  timeout $left $T --force --config grasp_gpu_mid --out $W/mid > $W/mid.log 2>&1 & pm=$!
  timeout $left $T --force --config grasp_gpu_distil --out $W/distil > $W/distil.log 2>&1 & pd=$!
  wait $pd; el "distil rc $?"
  wait $pm; el "mid stopped (rc 124: at the call's end, as planned) rc $?"
  for r in mid distil; do strip $W/$r/checkpoint.pt "$OUT/$r.pt"; done
  exit 0
fi
timeout 330 $T --resume --config grasp_gpu_mid --out $W/mid > $W/mid2.log 2>&1
el "mid rc $?"; tail -n 1 $W/mid2.log
strip $W/mid/checkpoint.pt "$OUT/mid.pt"  # first: the evaluations may run out of the call's time
cp $W/mid/metrics.csv "$OUT/mid.metrics.csv"; cp $W/distil/metrics.csv "$OUT/distil.metrics.csv"
E="python -m touchgrasp.models.evaluate --device cuda --observations full --force"
mkdir -p $W/reports; pids=()
left=$(left 590)
[ "$left" -gt 30 ] || { echo "no time left to evaluate" >&2; exit 1; }
for r in shipped distil mid; do
  g=toolkit/models/weights/grasp.safetensors; [ $r != shipped ] && g=$W/$r/checkpoint.pt
  timeout $left $E --grasp $g --splits test --data "$val" --draws 2 -o $W/reports/val_$r > $W/reports/val_$r.log 2>&1 & pids+=($!)
  timeout $left $E --grasp $g --splits test --data "$bundle" --draws 4 -o $W/reports/test_$r > $W/reports/test_$r.log 2>&1 & pids+=($!)
done
for p in "${pids[@]}"; do wait "$p" || echo "an evaluation failed (rc $?)"; done
el evaluated
tar -czf "$OUT/reports.tgz" -C $W reports
