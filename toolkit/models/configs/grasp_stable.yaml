# grasp.yaml with the seed's pre-training: stage 1 = 5 epochs on the stable grasp bank only
# (`python -m touchgrasp.models.stable_bank runs/stable`), then the losses alone.
base: grasp
name: grasp_stable
train: {stage1_fraction: 0.0, stage1_epochs: 5, functional_grasps: ""}
