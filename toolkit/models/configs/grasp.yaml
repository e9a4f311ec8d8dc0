# The full grasp network (full clouds, as the seed), meant for one GPU: <= 15 min on an H100,
# < 8 GB of GPU memory.
name: grasp
model:
  kind: grasp
  backbone: kpconv
  backbone_args: {widths: [64, 128, 256, 512], first_dl: 0.008, max_neighbors: 20, blocks_per_level: 1}
  hypotheses: 8
  hidden: 512
data:
  num_points: 2048
  observation: full
  samples_per_epoch: 2048
train:
  epochs: 40
  batch_size: 32
  lr: 1.0e-3
  warmup_epochs: 1
