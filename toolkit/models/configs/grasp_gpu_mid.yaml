# The grasp network at the issue's N = 2,048 points, sized to ship (KPConv 48-96-192-384, hidden
# 256: 1.19 M parameters, 4.5 MiB of float32), trained on one GPU in 12 minutes from a random start:
# stage 1 (30 % of the first plan's epochs; the time budget re-plans the rest, so 31 of 136 in the
# measured run) regresses towards a network bank (the shipped network's grasps
# after 100 optimiser steps, QM > 0, penetration <= 1 mm), stage 2 the seed's losses with that
# regression kept as an anchor (as the distillation rounds), the score head towards attraction.
#   python -m touchgrasp.models.stable_bank runs/netbank --mode network --num 8 --steps 100 \
#       --max-penetration-mm 1.0 --source runs/clouds3.npz --device cuda
#   touchgrasp train --config grasp_gpu_mid --data runs/clouds3.npz --out runs/grasp_gpu_mid
# (bench/gpu_distil.sh runs both in two 10-minute calls; docs/benchmarks.md, "On an H200:
# distillation on the card"). Its bank is the shipped network's, so it is a distillation of that
# network into a larger one, not a training from scratch.
base: grasp
name: grasp_gpu_mid
model:
  backbone_args: {widths: [48, 96, 192, 384], first_dl: 0.008, max_neighbors: 20, blocks_per_level: 1}
  hidden: 256
train:
  epochs: 400
  time_budget_min: 12.0
  stage1_fraction: 0.3
  functional_grasps: runs/netbank
  stable_grasps: ""
loss:
  regression_stage2: 1.0
  score_target: attraction
