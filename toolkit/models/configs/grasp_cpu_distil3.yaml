# Distillation of the optimiser into the shipped CPU network, round 3: the grasp_cpu_distil2 network
# (train that first, into runs/grasp_cpu_distil2) trained 30 more minutes with the regression term
# kept in stage 2 (loss.regression_stage2) towards its own grasps after 100 optimiser steps,
# filtered as the functional bank (QM > 0, penetration <= 2 mm, code satisfaction >= 0.9):
#   python -m touchgrasp.models.stable_bank runs/distil3 --mode network --weights runs/grasp_cpu_distil2 \
#       --num 8 --steps 100 --source runs/clouds.npz
#   touchgrasp train --config grasp_cpu_distil3 --data runs/clouds.npz --out runs/grasp_cpu_distil3
# (the bank rebuilt from round 2, so the targets follow the network)
name: grasp_cpu_distil3
model:
  kind: grasp
  backbone: kpconv
  backbone_args: {widths: [32, 64, 128], first_dl: 0.012, max_neighbors: 12}
  canonical_z: true
  score_head: true
  hypotheses: 8
  hidden: 128
data:
  num_points: 768
  observation: mixed
  partial_views: 6
  samples_per_epoch: 128
train:
  epochs: 1000
  batch_size: 16
  lr: 1.0e-3
  warmup_epochs: 1
  time_budget_min: 30.0
  init: runs/grasp_cpu_distil2
  functional_grasps: runs/distil3
loss:
  contact: 1.0
  regression_stage2: 1.0
