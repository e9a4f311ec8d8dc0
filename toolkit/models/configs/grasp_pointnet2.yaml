# Ablation: the grasp network with a PointNet++ backbone; otherwise as grasp.yaml.
base: grasp
name: grasp_pointnet2
model:
  backbone: pointnet2
  backbone_args: {widths: [64, 128, 256, 512], npoints: [512, 128, 32], radii: [0.02, 0.05, 0.12], nsample: 32}
train: {time_budget_min: 7, stage1_fraction: 0.0, functional_grasps: "", stable_grasps: ""}
