# The shipped grasp network's second stage on a machine without a GPU: the grasp_cpu network
# (train that first, into runs/grasp_cpu) trained 60 more minutes from its weights, with a fresh
# cosine schedule at half its peak learning rate and no stage 1 (the weights had one). Same data
# and losses: `touchgrasp train --config grasp_cpu_ft --data runs/clouds.npz`.
base: grasp_cpu
name: grasp_cpu_ft
train: {lr: 1.0e-3, init: runs/grasp_cpu, stage1_fraction: 0.0, functional_grasps: "", stable_grasps: ""}
