# One distillation round of the shipped network on one GPU: the grasp_cpu_distil3 recipe from the
# shipped weights, batch 32 and 1,024 samples an epoch, the score head towards attraction (as
# rounds 8-11), 5 minutes, towards the network bank of grasp_gpu_mid.yaml (runs/netbank).
base: grasp_cpu_distil3
name: grasp_gpu_distil
data: {samples_per_epoch: 1024}
train: {batch_size: 32, time_budget_min: 5.0, init: toolkit/models/weights/grasp.safetensors, functional_grasps: runs/netbank}
loss: {score_target: attraction}
