# The grasp network on full clouds only (as the seed); otherwise as grasp.yaml.
base: grasp
name: grasp_full
data: {observation: full}
train: {time_budget_min: 7, stage1_fraction: 0.0, functional_grasps: "", stable_grasps: ""}
