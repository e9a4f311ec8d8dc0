# The grasp network meant for one GPU: KPConv, K = 8 hypotheses, N = 2,048 points, trained on
# both observation modes (full clouds as the seed, and rendered single views as a robot sees
# them; each item one or the other) and evaluated on each. Stage 1 (the first half of the
# epochs) pre-trains on grasp banks synthesised by the optimiser: each task's functional grasps
# (`python -m touchgrasp.models.stable_bank runs/functional --mode functional`), the object's
# stable grasps where a task has none (`... runs/stable`); then the seed's losses alone. The
# functional bank is touchgrasp's extension of the seed's recipe (no human grasp labels either).
# The time budget keeps the run within ~6 min of training on one GPU (the schedule is re-planned
# after every epoch); < 8 GB of memory. grasp_stable.yaml pre-trains on stable grasps only (as the
# seed), grasp_nopretrain.yaml not at all (the seed's "without pre-training" row).
name: grasp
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
  observation: mixed
  partial_views: 6
  samples_per_epoch: 2048
  workers: 4
train:
  epochs: 60
  batch_size: 32
  lr: 1.0e-3
  warmup_epochs: 1
  time_budget_min: 6.0
  stage1_fraction: 0.5
  functional_grasps: runs/functional
  stable_grasps: runs/stable
loss:
  contact: 1.0  # measured on the CPU recipe (docs/benchmarks.md); not yet in a GPU run
