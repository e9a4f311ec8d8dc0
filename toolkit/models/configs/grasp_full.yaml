# The grasp network on full clouds only (as the seed); otherwise as grasp.yaml.
name: grasp_full
model:
  kind: grasp
  backbone: kpconv
  backbone_args: {widths: [64, 128, 256, 512], first_dl: 0.008, max_neighbors: 20, blocks_per_level: 1}
  canonical_z: true
  score_head: true
  hypotheses: 8
  hidden: 512
data:
  num_points: 2048
  observation: full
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
