# Ablation: the grasp network with a PointNet++ backbone; otherwise as grasp.yaml.
name: grasp_pointnet2
model:
  kind: grasp
  backbone: pointnet2
  backbone_args: {widths: [64, 128, 256, 512], npoints: [512, 128, 32], radii: [0.02, 0.05, 0.12], nsample: 32}
  canonical_z: true
  score_head: true
  hypotheses: 8
  hidden: 512
data:
  num_points: 2048
  observation: mixed
  partial_views: 6
  samples_per_epoch: 2048
  workers: 4
train:
  epochs: 60
  batch_size: 32
  lr: 1.0e-3
  warmup_epochs: 1
  time_budget_min: 7
loss:
  contact: 1.0  # as grasp.yaml
