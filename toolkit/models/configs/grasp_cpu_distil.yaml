# Distillation of the optimiser into the shipped CPU network, round 1: the grasp_cpu_ft network
# (train that first, into runs/grasp_cpu_ft) trained 45 more minutes with the regression term
# kept in stage 2 (loss.regression_stage2) towards its own grasps after 100 optimiser steps,
# filtered as the functional bank (QM > 0, penetration <= 2 mm, code satisfaction >= 0.9):
#   python -m touchgrasp.models.stable_bank runs/distil --mode network --weights runs/grasp_cpu_ft \
#       --num 8 --steps 100 --source runs/clouds.npz
#   touchgrasp train --config grasp_cpu_distil --data runs/clouds.npz --out runs/grasp_cpu_distil
# Round 2 (grasp_cpu_distil2) repeats it from this run's weights.
base: grasp_cpu
name: grasp_cpu_distil
train:
  lr: 1.0e-3
  time_budget_min: 45.0
  stage1_fraction: 0.0
  init: runs/grasp_cpu_ft
  functional_grasps: runs/distil
  stable_grasps: ""
loss:
  regression_stage2: 1.0
