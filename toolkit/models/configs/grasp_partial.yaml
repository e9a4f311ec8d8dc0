# The grasp network on rendered single-view clouds only; otherwise as grasp.yaml.
base: grasp
name: grasp_partial
data: {observation: partial}
train: {time_budget_min: 7, stage1_fraction: 0.0, functional_grasps: "", stable_grasps: ""}
