#!/usr/bin/env bash
# The shipped grasp-network run on one GPU: Table 1 recipes trained at once (one run alone
# leaves the card mostly idle), each under its config's time budget.
#   bash bench/gpu_train.sh [BUNDLE] [OUTDIR] [CONFIG ...]
# default runs/clouds.npz, runs, and the configs grasp and grasp_nopretrain (grasp_stable is the
# third recipe); each run goes to OUTDIR/<config> (a config given as a path: its file stem).
# Needs the banks of bench/gpu_banks.sh in runs/functional and runs/stable, and the package
# importable (`source bench/uninstalled.sh`, warp on PYTHONPATH). Writes OUTDIR/<run>/ (the
# checkpoint, metrics.csv) and OUTDIR/<run>.pt: the model without its optimiser state, small
# enough to carry back; `python -m touchgrasp.models.weights OUTDIR/grasp.pt grasp.safetensors`
# exports it. BUDGET=MIN overrides the configs' time budgets.
set -u
bundle=${1:-runs/clouds.npz}
outdir=${2:-runs}
mkdir -p "$outdir"
start=$(date +%s)
T() { python -m touchgrasp.models.train --data "$bundle" --device cuda --quiet --force ${BUDGET:+--time-budget "$BUDGET"} "$@"; }
shift $(( $# < 2 ? $# : 2 ))
configs=("$@")
[ ${#configs[@]} -gt 0 ] || configs=(grasp grasp_nopretrain)
pids=()
runs=()
for name in "${configs[@]}"; do
  run=$(basename "$name" .yaml); runs+=("$run")
  T --config "$name" --out "$outdir/$run" > "$outdir/$run.log" 2>&1 & pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done  # wait on the PIDs: a bare wait can hang
echo "trained in $(( $(date +%s) - start )) s (rc $rc)"
for run in "${runs[@]}"; do
  tail -n 3 "$outdir/$run.log"
  python - "$outdir/$run/checkpoint.pt" "$outdir/$run.pt" <<'EOF' || rc=1
import sys, torch
ck = torch.load(sys.argv[1], map_location="cpu", weights_only=True)
for k in ("optimizer", "scheduler"):
    ck.pop(k, None)
torch.save(ck, sys.argv[2])
h = ck["history"][-1]
print(sys.argv[2], f"epochs {ck['epoch'] + 1}", {k: round(v, 4) for k, v in h.items() if isinstance(v, float)})
EOF
done
exit $rc
