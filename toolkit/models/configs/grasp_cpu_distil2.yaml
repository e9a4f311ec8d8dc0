# Distillation of the optimiser into the shipped CPU network, round 2: the grasp_cpu_distil network
# (train that first, into runs/grasp_cpu_distil) trained 40 more minutes with the regression term
# kept in stage 2 (loss.regression_stage2) towards its own grasps after 100 optimiser steps,
# filtered as the functional bank (QM > 0, penetration <= 2 mm, code satisfaction >= 0.9):
#   python -m touchgrasp.models.stable_bank runs/distil2 --mode network --weights runs/grasp_cpu_distil \
#       --num 8 --steps 100 --source runs/clouds.npz
#   touchgrasp train --config grasp_cpu_distil2 --data runs/clouds.npz --out runs/grasp_cpu_distil2
# (the bank rebuilt from round 1, so the targets follow the network)
base: grasp_cpu_distil
name: grasp_cpu_distil2
train: {time_budget_min: 40.0, init: runs/grasp_cpu_distil, functional_grasps: runs/distil2}
