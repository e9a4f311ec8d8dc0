"""touchgrasp.models: the semantic grasp network, the functional-area segmentation network, their
training, evaluation and shipped weights.

    from touchgrasp.models import load_config, evaluate_grasp, predict_grasps
    from touchgrasp.models.train import train
    cfg = load_config("grasp")                 # bundled name or a YAML path (configs/grasp.yaml)
    run = train(cfg, "runs/grasp", seed=0)     # checkpoint.pt + metrics.csv in the run folder
    report = evaluate_grasp("runs/grasp", "test")       # Table 1 + functional metrics (dict)
    gs = predict_grasps(annotation, "hold", 8)          # GraspSet, shipped weights, CPU or GPU

Modules: backbones (KPConv with rigid kernel points and PointNet++ in plain torch), grasp_net
(points + normals + 16 touch bits -> K x (22 joints, 6D rotation, translation)), seg_net (area
class + 20-bit code per point), rotation (6D), data (full and rendered single-view clouds with
codes), losses (semantic losses through touchgrasp.hand and touchgrasp.kernels), train (loop,
checkpoints, resume, DDP), evaluate, refine (test-time refinement on the losses), predict (the
``network`` planner), weights (safetensors), config (YAML configs, bundled in configs/). Cloud
bundles (data.export_bundle / ``python -m touchgrasp.models.data``) carry meshes, areas and
rendered views to machines without USD or open3d. docs/models.md has the details and the figures.
"""
from __future__ import annotations

from touchgrasp.models.config import ConfigError, bundled_names, load_config


def __getattr__(name: str):
    # torch-heavy modules load on first use, so `import touchgrasp.models` stays cheap
    lazy = {
        "TrainResult": ("touchgrasp.models.train", "TrainResult"),
        "model_from_checkpoint": ("touchgrasp.models.train", "model_from_checkpoint"),
        "evaluate_grasp": ("touchgrasp.models.evaluate", "evaluate_grasp"),
        "evaluate_seg": ("touchgrasp.models.evaluate", "evaluate_seg"),
        "predict_grasps": ("touchgrasp.models.predict", "predict_grasps"),
        "GraspNet": ("touchgrasp.models.grasp_net", "GraspNet"),
        "SegNet": ("touchgrasp.models.seg_net", "SegNet"),
        "KPConvBackbone": ("touchgrasp.models.backbones", "KPConvBackbone"),
        "PointNet2Backbone": ("touchgrasp.models.backbones", "PointNet2Backbone"),
    }
    if name in lazy:
        import importlib

        mod, attr = lazy[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'touchgrasp.models' has no attribute {name!r}")


__all__ = ["ConfigError", "bundled_names", "load_config", "TrainResult", "model_from_checkpoint",
           "evaluate_grasp", "evaluate_seg", "predict_grasps", "GraspNet", "SegNet", "KPConvBackbone",
           "PointNet2Backbone"]
