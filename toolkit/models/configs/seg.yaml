# Functional-area segmentation (area class + 20-bit code per point), category not given;
# full and single-view clouds (mixed). ~3.5 min of training on an H100.
name: seg
model:
  kind: seg
  backbone: kpconv
  backbone_args: {widths: [64, 128, 256, 512], first_dl: 0.008, max_neighbors: 20}
  hidden: 128
  category_input: false
data:
  num_points: 2048
  observation: mixed
  partial_views: 6
  samples_per_epoch: 2048
  workers: 4
train:
  epochs: 30
  batch_size: 32
  lr: 1.0e-3
  time_budget_min: 3.5
