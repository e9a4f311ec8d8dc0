# Tiny segmentation network on a few objects, CPU in seconds (tests).
name: seg_quick
model:
  kind: seg
  backbone: kpconv
  backbone_args: {widths: [16, 32, 64], first_dl: 0.012, max_neighbors: 12}
  hidden: 32
data:
  max_objects: 4
  num_points: 384
  samples_per_epoch: 16
train:
  epochs: 4
  batch_size: 4
  lr: 3.0e-3
  warmup_epochs: 0
