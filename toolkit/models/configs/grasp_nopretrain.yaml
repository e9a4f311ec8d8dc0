# grasp.yaml without stage 1 (no pre-training on any grasp bank): the ablation row of Table 1.
base: grasp
name: grasp_nopretrain
train: {stage1_fraction: 0.0, functional_grasps: "", stable_grasps: ""}
