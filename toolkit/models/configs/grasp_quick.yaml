# Tiny grasp network on a few objects: CPU in well under 2 minutes (tests, the demo's fallback).
name: grasp_quick
model:
  kind: grasp
  backbone: kpconv
  backbone_args: {widths: [16, 32, 64], first_dl: 0.012, max_neighbors: 12}
  canonical_z: true
  score_head: true
  hypotheses: 4
  hidden: 64
data:
  max_objects: 4
  num_points: 384
  observation: full
  samples_per_epoch: 16
train:
  epochs: 6
  batch_size: 4
  lr: 3.0e-3
  warmup_epochs: 0
