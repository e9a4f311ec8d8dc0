# The grasp network for a machine without a GPU (2 CPU cores, ~60 min): the recipe of grasp.yaml
# (canonical frame, score head, contact term, K = 8, both observation modes, stage 1 = first half
# of the epochs on the functional + stable grasp banks) on a small KPConv (32-64-128) and 768 points, the size
# the CPU recipe comparison of docs/benchmarks.md measured. Train it with the cloud bundle, which
# holds the rendered views: `touchgrasp train --config grasp_cpu --data runs/clouds.npz`.
name: grasp_cpu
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
  lr: 2.0e-3
  warmup_epochs: 1
  time_budget_min: 60.0
  stage1_fraction: 0.5
  functional_grasps: runs/functional
  stable_grasps: runs/stable
loss:
  contact: 1.0
