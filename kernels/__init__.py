"""touchgrasp.kernels: Warp kernels for distance fields and the semantic contact losses.

Torch tensors in, torch tensors out, on CPU or CUDA (the device follows the input tensors);
differentiable w.r.t. the query points through torch autograd Functions over zero-copy Warp
views (no host round trip). Kernels run in float32; float64 input is accepted and results and
gradients come back in the input dtype. This package imports nothing else of touchgrasp: the
caller turns annotations and hand outputs into plain arrays. Warp is initialised lazily and
quietly on the first query; kernels compile once and stay in Warp's kernel cache.

Distance fields (`sdf`):
    sdf = MeshSDF(vertices [V,3], faces [F,3], device="cuda", max_dist=1.0, sign="normal")
    r = sdf.query(points [N,3])            # SDFQuery
    r.distance [N] signed (negative inside), r.closest [N,3], r.normal [N,3] (closest face),
    r.face [N] int64, r.far [N] bool (no face within max_dist: distance = max_dist, no grad).
    d distance / d p = sign * (p - closest) / |p - closest|, the face normal on the surface.
    sign: "normal" (pseudo-normal of the closest feature, watertight meshes), "winding"
    (generalised winding number, open meshes), "none" (unsigned), "warp_normal" (Warp's own
    pseudo-normal query, for comparison); `query(..., signed=False)` gives the unsigned distance.
    BatchedMeshSDF([(V, F), ...]).query(points [N,3], mesh_index [N]) over many meshes;
    .penetration_depth(points [B,S,3], mesh_index [B]) -> [B,S] max(-sdf, 0), the lean query.
    sdf.grid(resolution=64) -> SDFGrid: dense grid, `sample(points)` trilinear (approximate).

Per-area distances (`areas`):
    areas = BatchedAreaSet([TaskAreas(V, F, area_faces, touch_masks), ...], device=...)
    d = areas.query(keypoints [B,P,3], task_index [B])   # AreaDistances, [B,P] each
    touch_masks [A,P] 0/1: bit j of area a = part j must touch it (P = 16 for the Shadow Hand,
    in touchgrasp.codes.PARTS order: `touch_bits_matrix(task.codes)`). d.attraction = distance
    from keypoint j to the union of areas whose bit j is set (o_j); d.repulsion = to the
    functional areas whose bit j is 0 (õ_j); *_closest, *_area and *_valid (False where the
    region is empty). AreaSet(V, F, area_faces, touch_masks).query(keypoints) for one task.

Losses (`losses`):
    semantic_losses(keypoints=..., areas=..., task_index=..., sdf=..., object_index=...,
                    surface_points=..., q=..., q_lower=..., q_upper=..., sphere_centers=...,
                    sphere_radii=..., sphere_pairs=..., contact_points=..., config=LossConfig())
      -> {"attraction", "repulsion", "angle", "self_collision", "penetration", "contact",
          "total"}: each a [B] tensor. The single terms are attraction_loss, repulsion_loss,
    angle_loss, self_collision_loss, penetration_loss and contact_loss.

docs/kernels.md holds the equations, defaults, accuracy of the grid and the benchmarks.
"""
from .areas import AreaDistances, AreaSet, BatchedAreaSet, TaskAreas
from .grid import SDFGrid
from .losses import (
    TERMS,
    LossConfig,
    angle_loss,
    attraction_loss,
    contact_loss,
    penetration_loss,
    repulsion_loss,
    self_collision_loss,
    semantic_losses,
)
from .sdf import SIGN_METHODS, BatchedMeshSDF, MeshSDF, SDFQuery

__all__ = [
    "AreaDistances",
    "AreaSet",
    "BatchedAreaSet",
    "BatchedMeshSDF",
    "LossConfig",
    "MeshSDF",
    "SDFGrid",
    "SDFQuery",
    "SIGN_METHODS",
    "TERMS",
    "TaskAreas",
    "angle_loss",
    "attraction_loss",
    "contact_loss",
    "penetration_loss",
    "repulsion_loss",
    "self_collision_loss",
    "semantic_losses",
]
