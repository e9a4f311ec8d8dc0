# The shipped grasp network's second stage on a machine without a GPU: the grasp_cpu network
# (train that first, into runs/grasp_cpu) trained 60 more minutes from its weights, with a fresh
# cosine schedule at half its peak learning rate and no stage 1 (the weights had one). Same data
# and losses: `touchgrasp train --config grasp_cpu_ft --data runs/clouds.npz`.
name: grasp_cpu_ft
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
  time_budget_min: 60.0
  init: runs/grasp_cpu
loss:
  contact: 1.0
