#!/usr/bin/env bash
# The stage-1 grasp banks of configs/grasp.yaml built on one GPU: the optimiser runs one object
# (or task) at a time, which leaves most of the card idle, so P shard processes share it.
#   bash bench/gpu_banks.sh [BUNDLE] [P]     # default runs/clouds.npz, 6 processes per bank
# Writes runs/functional/<object>__<task>.npz (24 grasps per task, 150 steps, kept: code
# satisfaction >= 0.9, QM > 0, penetration <= 2 mm) and runs/stable/<object>.npz (32 grasps per
# object, 150 steps, kept: QM > 0, penetration <= 2 mm), with logs beside them. Both banks run
# at once (2 x P processes, one CPU thread each). Existing files are kept (a rerun resumes).
# Needs the package importable (`source bench/uninstalled.sh`, warp on PYTHONPATH).
set -u
bundle=${1:-runs/clouds.npz}
P=${2:-6}
mkdir -p runs/functional runs/stable
start=$(date +%s)
# compile every kernel once before the shards start, so they do not all build the same modules
python - "$bundle" <<'EOF'
import sys
from touchgrasp.models.data import load_bundle
from touchgrasp.synthesis import synthesize
ann = load_bundle(sys.argv[1], "train")[0][0]
for mode in ("functional", "stable"):
    synthesize(ann, None, num=2, steps=2, mode=mode, device="cuda")
EOF
echo "kernels ready after $(( $(date +%s) - start )) s"
pids=()
for i in $(seq 0 $((P - 1))); do
  python -m touchgrasp.models.stable_bank runs/functional --source "$bundle" --mode functional --num 24 \
    --steps 150 --device cuda --shard "$i/$P" --threads 1 > "runs/functional/shard$i.log" 2>&1 & pids+=($!)
  python -m touchgrasp.models.stable_bank runs/stable --source "$bundle" --num 32 \
    --steps 150 --device cuda --shard "$i/$P" --threads 1 > "runs/stable/shard$i.log" 2>&1 & pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
echo "banks built in $(( $(date +%s) - start )) s (rc $rc)"
for b in functional stable; do
  n=$(ls runs/$b/*.npz 2>/dev/null | wc -l)
  kept=$(cat runs/$b/shard*.log | awk -F'[ /]' '/kept$/ {s += $(NF-2)} END {print s + 0}')
  echo "$b: $n files, $kept grasps kept"
done
exit $rc
