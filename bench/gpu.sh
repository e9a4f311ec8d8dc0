#!/usr/bin/env bash
# Every GPU benchmark of docs/benchmarks.md in one go, for a bare GPU node (torch, numpy, scipy
# installed; the rest from wheels), each step under its own time limit and printing as it goes:
#   bash bench/gpu.sh [WHEEL_DIR] [BUNDLE] [FIRST] [TRAIN_BUNDLE] [LAST]
#   # default .whl, runs/bottle.npz, 1, runs/clouds2b.npz, every step
# WHEEL_DIR: ../shared/tools/device-wheels.sh output (warp-slim.tar.xz + pyyaml tqdm click
# trimesh wheels). BUNDLE: a cloud bundle with bottle_000 (`python -m touchgrasp.models.data
# runs/bottle.npz --source DIR --views 1`, DIR holding bottle_000.usdc and a split.json).
# FIRST, LAST: the numbers of the first and last steps to run, so that calls of 10 minutes can
# share the list (step 1, the grasp network's, takes ~4 minutes).
# TRAIN_BUNDLE: training objects for the grasp network's bench (`python -m touchgrasp.models.data
# runs/clouds2b.npz --views 2 --splits train`, 4.8 MiB: it fits one call beside the wheels).
set -u
# on the device machine the reply keeps only the output's tail: the whole log goes to $OUT too
if [ -n "${OUT:-}" ] && [ -d "$OUT" ]; then exec > >(tee "$OUT/gpu.log") 2>&1; fi
wheels=${1:-.whl}
bundle=${2:-runs/bottle.npz}
first=${3:-1}
train_bundle=${4:-runs/clouds2b.npz}
last=${5:-99}
site=${TMPDIR:-/tmp}/touchgrasp-site
mkdir -p "$site"
if [ -f "$wheels/warp-slim.tar.xz" ] && [ ! -d "$site/warp" ]; then tar -xJf "$wheels/warp-slim.tar.xz" -C "$site"; fi
if ls "$wheels"/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" "$wheels"/*.whl
fi
export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
source "$(dirname "$0")/uninstalled.sh"
quiet() { grep -v -i "warning\|DeprecationWarning\|^ *warn\|Warp CUDA error"; }
start=$(date +%s)
n=0
# step NAME: prints the header and succeeds when this step is to run (FIRST <= number <= LAST)
step() { n=$((n + 1)); [ "$n" -ge "$first" ] && [ "$n" -le "$last" ] || return 1; echo; echo "=== [$(( $(date +%s) - start )) s] $n. $1"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
# most wanted first: the time limits add up to ~20 min, more than one 10-minute call (FIRST)
step "grasp network: training and inference" && for c in grasp grasp_cpu_distil3; do
  [ -f "$train_bundle" ] || { echo "no $train_bundle: skipped"; break; }
  timeout 120 python bench/train.py --device cuda --config $c --data "$train_bundle" --objects 16 2>&1 | quiet; done
step "synthesis" &&        timeout 200 python bench/synthesize.py --device cuda --data "$bundle" --object bottle_000 --batches 64,256,1024,4096,8192 --steps 200 --eval-max 256 2>&1 | quiet
step "kernels, hand workload, deep samples from the grid" && timeout 150 python bench/kernels.py --device cuda --hand --faces 5000,10000,50000 --approximate-beyond 0.005 2>&1 | quiet | grep -E "term:|losses|breakdown|faces warp|target|near-surface|speed"
step "kernels, hand workload" && timeout 150 python bench/kernels.py --device cuda --hand --faces 5000,10000,50000 2>&1 | quiet | grep -E "term:|losses|breakdown|faces warp|target|near-surface|speed"
step "penetration, node grids" && timeout 150 python bench/penetration.py --device cuda --faces 5000,10000,50000 --node-grids 0,32,64 --approximate-beyond 0.005,0.01 2>&1 | quiet
step "hand kinematics" &&  timeout 120 python bench/fk.py --device cuda --batch-sizes 1,1024,65536 --min-time 0.3 2>&1 | quiet
step "hand as a solid (object-in-hand depth), CUDA against CPU" && timeout 150 python bench/hand_solid.py --device cuda --batches 256,4096,16384 --points 512 2>&1 | quiet
step "kernels, coherent" && timeout 60 python bench/kernels.py --device cuda --coherent --faces 10000 2>&1 | quiet | tail -6
# the end, whatever steps ran (a LAST below the final step still says the call finished)
echo; echo "=== [$(( $(date +%s) - start )) s] done (steps $first-$(( last < n ? last : n )) of $n)"
