"""Signed distance to triangle meshes: `MeshSDF` (one mesh) and `BatchedMeshSDF` (many meshes).

Each mesh is one Warp BVH (`wp.Mesh`), built lazily per device the first time a query arrives on
that device and kept for the life of the object. Queries are exact closest-point queries on the
triangles (no sampling), differentiable w.r.t. the query points through a torch autograd Function
whose backward is a single multiply by the direction saved in the forward kernel.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from . import _runtime
from ._geometry import feature_normals, mesh_arrays, query_points

SIGN_METHODS = ("normal", "winding", "none", "warp_normal")


@dataclass
class SDFQuery:
    """Result of a mesh query for N points (all on the device of the query points).

    distance: [N] signed distance (negative inside; unsigned for sign="none"), differentiable
        w.r.t. the points; `max_dist` where `far`.
    closest: [N,3] closest point on the surface (the query point itself where `far`).
    normal: [N,3] unit normal of the closest face (zero where `far`; zero for degenerate faces).
    face: [N] int64 index of the closest face in the mesh's face array (-1 where `far`).
    far: [N] bool, True where no face lies within `max_dist` (the sign is then unknown and the
        distance carries no gradient).
    """

    distance: torch.Tensor
    closest: torch.Tensor
    normal: torch.Tensor
    face: torch.Tensor
    far: torch.Tensor


class _MeshQueryFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points, mesh_index, field, max_dist, sign):
        distance, closest, normal, face, far, direction = field._launch(
            points, mesh_index, max_dist, sign
        )
        ctx.save_for_backward(direction)
        ctx.mark_non_differentiable(closest, normal, face, far)
        return distance, closest, normal, face, far

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_distance, *unused):
        (direction,) = ctx.saved_tensors
        return grad_distance.unsqueeze(-1) * direction, None, None, None, None


class _DepthFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points, mesh_index, field, max_dist):
        depth, direction = field._launch_depth(points, mesh_index, max_dist)
        ctx.save_for_backward(direction)
        return depth

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_depth):
        (direction,) = ctx.saved_tensors
        return grad_depth.unsqueeze(-1) * direction, None, None, None


# nodes per axis of the grid that bounds each mesh's interior depth (BatchedMeshSDF.inner_bound)
_INNER_GRID = 24


class BatchedMeshSDF:
    """Signed distance fields of several meshes; each query point names its mesh.

    Args:
        meshes: sequence of (vertices [V,3], faces [F,3]) pairs (numpy arrays or torch tensors;
            metres). Meshes may have different sizes.
        device: where the BVHs are first built ("cpu", "cuda", "cuda:1", torch.device). Queries
            on another device build (once) and use a copy there: the device follows the input.
        max_dist: faces farther than this (metres) are ignored; such points come back `far`.
        sign: "normal" (angle-weighted pseudo-normal of the closest vertex, edge or face: fast,
            exact for watertight meshes), "winding" (generalised winding number: robust for
            open or non-manifold meshes, slower), "none" (unsigned distance) or "warp_normal"
            (Warp's own mesh_query_point_sign_normal, which sums the normals of all faces at
            nearly the minimum distance and so can flip the sign at points equidistant from
            opposite walls; kept for comparison).
        epsilon: tolerance of the "warp_normal" sign, a fraction of the mean edge length.
        winding_accuracy, winding_threshold: fast-winding-number accuracy (2.0 = Warp's default)
            and the winding number above which a point counts as inside.
    """

    def __init__(
        self,
        meshes: Sequence[tuple[object, object]],
        device: "str | torch.device | None" = None,
        max_dist: float = 1.0,
        sign: str = "normal",
        *,
        epsilon: float = 1e-3,
        winding_accuracy: float = 2.0,
        winding_threshold: float = 0.5,
    ) -> None:
        if sign not in SIGN_METHODS:
            raise ValueError(f"sign must be one of {SIGN_METHODS}, got {sign!r}")
        if not max_dist > 0:
            raise ValueError(f"max_dist must be positive, got {max_dist}")
        meshes = list(meshes)
        if not meshes:
            raise ValueError("BatchedMeshSDF needs at least one mesh")
        self._arrays = [mesh_arrays(v, f, f"mesh {i}") for i, (v, f) in enumerate(meshes)]
        self._normals = ([feature_normals(v, f) for v, f in self._arrays] if sign == "normal"
                         else None)
        self.sign = sign
        self.max_dist = float(max_dist)
        self.epsilon = float(epsilon)
        self.winding_accuracy = float(winding_accuracy)
        self.winding_threshold = float(winding_threshold)
        self.device = _runtime.torch_device(device)
        self._per_device: dict[torch.device, tuple] = {}
        self._inner: dict[torch.device, torch.Tensor] = {}
        self._box: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}
        self._ensure(self.device)

    # geometry ------------------------------------------------------------------------------
    @property
    def num_meshes(self) -> int:
        return len(self._arrays)

    def mesh(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices float32 [V,3], faces int32 [F,3]) of mesh i as stored."""
        return self._arrays[i]

    def _ensure(self, device: torch.device):
        entry = self._per_device.get(device)
        if entry is None:
            wp = _runtime.warp()
            wdev = _runtime.wp_device(device)
            built = []
            for v, f in self._arrays:
                pts = wp.array(v, dtype=wp.vec3, device=wdev)
                idx = wp.array(f.reshape(-1), dtype=wp.int32, device=wdev)
                built.append(wp.Mesh(points=pts, indices=idx,
                                     support_winding_number=self.sign == "winding"))
            ids = wp.array(np.array([m.id for m in built], dtype=np.uint64), dtype=wp.uint64,
                           device=wdev)
            extra = None
            if self._normals is not None:
                vbase = np.cumsum([0] + [len(v) for v, _ in self._arrays[:-1]]).astype(np.int32)
                fbase = np.cumsum([0] + [len(f) for _, f in self._arrays[:-1]]).astype(np.int32)
                extra = [
                    wp.array(vbase, dtype=wp.int32, device=wdev),
                    wp.array(fbase, dtype=wp.int32, device=wdev),
                    wp.array(np.concatenate([vn for vn, _ in self._normals]), dtype=wp.vec3,
                             device=wdev),
                    wp.array(np.concatenate([en.reshape(-1, 3) for _, en in self._normals]),
                             dtype=wp.vec3, device=wdev),
                ]
            # the build ran on Warp's stream and queries run on torch's: finish it first
            wp.synchronize_device(wdev)
            entry = (built, ids, extra)
            self._per_device[device] = entry
        return entry

    # queries -------------------------------------------------------------------------------
    def query(
        self,
        points: torch.Tensor,
        mesh_index: "torch.Tensor | int",
        *,
        max_dist: float | None = None,
        signed: bool = True,
    ) -> SDFQuery:
        """Closest point, signed distance, normal and face for points [N,3].

        mesh_index: [N] integer tensor (which mesh each point queries) or one int for all.
        Indices are checked on CPU; on CUDA they are trusted (checking would synchronise).
        max_dist: overrides the constructor's bound for this call. signed=False gives the
        unsigned distance (cheaper), whatever the sign method.
        Float64 points are accepted: the kernels run in float32, distances and gradients come
        back in the input dtype.
        """
        dtype = points.dtype if isinstance(points, torch.Tensor) else None
        p = query_points(points, "BatchedMeshSDF.query")
        device = _runtime.torch_device(p.device)
        n = p.shape[0]
        idx = self._mesh_index(mesh_index, n, device)
        bound = self.max_dist if max_dist is None else float(max_dist)
        if not bound > 0:
            raise ValueError(f"max_dist must be positive, got {bound}")
        sign = self.sign if signed else "none"
        distance, closest, normal, face, far = _MeshQueryFn.apply(p, idx, self, bound, sign)
        return SDFQuery(
            distance=distance.to(dtype),
            closest=closest.to(dtype),
            normal=normal.to(dtype),
            face=face.to(torch.int64),
            far=far.to(torch.bool),
        )

    def penetration_depth(
        self,
        points: torch.Tensor,
        mesh_index: "torch.Tensor | int",
        *,
        max_dist: float | None = None,
    ) -> torch.Tensor:
        """Depth below the surface, max(-sdf, 0), of points [B,S,3]; mesh_index [B] or int.

        The lean form of `query` for the penetration loss: [B,S] depth, differentiable, zero
        outside and for points with no face within max_dist. The search radius is also capped
        at each mesh's `inner_bound`, which changes no result (no interior point is deeper)
        and prunes the query for points far outside. Needs a signed method.
        """
        if self.sign == "none":
            raise ValueError("penetration_depth needs a signed BatchedMeshSDF (sign 'normal' or "
                             "'winding'), this one has sign='none'")
        if not isinstance(points, torch.Tensor) or points.ndim != 3 or points.shape[-1] != 3 \
                or not points.is_floating_point():
            shape = tuple(points.shape) if isinstance(points, torch.Tensor) else None
            raise ValueError(f"penetration_depth: points must be a float [B,S,3] tensor, got {shape}")
        dtype = points.dtype
        p = points.to(torch.float32).contiguous()
        idx = self._mesh_index(mesh_index, p.shape[0], _runtime.torch_device(p.device))
        bound = self.max_dist if max_dist is None else float(max_dist)
        if not bound > 0:
            raise ValueError(f"max_dist must be positive, got {bound}")
        return _DepthFn.apply(p, idx, self, bound).to(dtype)

    def _boxes(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """[M,3] lower and upper corners of each mesh's bounding box on `device` (cached)."""
        boxes = self._box.get(device)
        if boxes is None:
            lo = np.stack([v.min(0) for v, _ in self._arrays]).astype(np.float32)
            hi = np.stack([v.max(0) for v, _ in self._arrays]).astype(np.float32)
            boxes = (torch.as_tensor(lo, device=device), torch.as_tensor(hi, device=device))
            self._box[device] = boxes
        return boxes

    def inner_bound(self, device: "str | torch.device | None" = None) -> torch.Tensor:
        """[M] float32: per mesh, an upper bound on the depth of its deepest interior point.

        Signed distance is 1-Lipschitz, so a point inside lies at most half a cell diagonal h
        deeper than the nearest node of a grid over the mesh's box: max over nodes of the
        depth, plus h, bounds every interior depth. `penetration_depth` searches no farther
        (no inside point is missed; points farther outside are pruned at once, which is most
        of a hand's samples). Computed once per device with this field's own sign method.
        """
        device = _runtime.torch_device(device if device is not None else self.device)
        cached = self._inner.get(device)
        if cached is not None:
            return cached
        n = _INNER_GRID
        pts, idx, half_diag = [], [], []
        for m, (v, _) in enumerate(self._arrays):
            lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
            axes = [np.linspace(lo[k], hi[k], n) for k in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            pts.append(grid)
            idx.append(np.full(len(grid), m, dtype=np.int32))
            half_diag.append(0.5 * np.linalg.norm((hi - lo) / (n - 1)))
        p = torch.as_tensor(np.concatenate(pts), dtype=torch.float32, device=device)
        i = torch.as_tensor(np.concatenate(idx), device=device)
        reach = max(float(np.linalg.norm(v.max(0) - v.min(0))) for v, _ in self._arrays) + 1e-3
        with torch.no_grad():
            d = self.query(p, i, max_dist=reach, signed=self.sign != "none").distance
        deepest = torch.zeros(self.num_meshes, dtype=torch.float32, device=device)
        deepest = deepest.scatter_reduce(0, i.long(), (-d).clamp(min=0), reduce="amax")
        # + 1 % and 0.1 mm: float32 rounding of the grid and the query must not cut the bound
        bound = deepest + torch.as_tensor(half_diag, dtype=torch.float32, device=device) * 1.01 + 1e-4
        self._inner[device] = bound
        return bound

    def _mesh_index(self, mesh_index, n: int, device: torch.device) -> torch.Tensor:
        if isinstance(mesh_index, (int, np.integer)):
            if not 0 <= int(mesh_index) < self.num_meshes:
                raise ValueError(f"mesh index {int(mesh_index)} out of range [0, {self.num_meshes})")
            return torch.full((n,), int(mesh_index), dtype=torch.int32, device=device)
        if not isinstance(mesh_index, torch.Tensor) or mesh_index.shape != (n,) or \
                mesh_index.is_floating_point():
            raise ValueError(f"mesh_index must be an int or a [{n}] integer tensor")
        idx = mesh_index.to(device=device, dtype=torch.int32).contiguous()
        if device.type == "cpu" and n and (int(idx.min()) < 0 or int(idx.max()) >= self.num_meshes):
            raise ValueError(
                f"mesh_index must lie in [0, {self.num_meshes}), found "
                f"{int(idx.min())}..{int(idx.max())}"
            )
        return idx

    def _launch_depth(self, points, mesh_index, max_dist):
        device = _runtime.torch_device(points.device)
        _, ids, extra = self._ensure(device)
        b, s = points.shape[:2]
        depth = torch.empty(b, s, dtype=torch.float32, device=device)
        direction = torch.empty(b, s, 3, dtype=torch.float32, device=device)
        if b * s == 0:
            return depth, direction
        wp = _runtime.warp()
        k = _runtime.wp_kernels()
        a = _runtime.as_wp
        bounds = torch.clamp(self.inner_bound(device), max=float(max_dist)).contiguous()
        head = [ids, a(mesh_index, wp.int32), a(points, wp.vec3), a(bounds)]
        tail = [a(depth), a(direction, wp.vec3)]
        if self.sign == "normal":
            lo, hi = self._boxes(device)
            _runtime.launch(k.depth_sign_feature, (b, s), head + [a(lo, wp.vec3), a(hi, wp.vec3)] + extra + tail,
                            device)
        elif self.sign == "winding":
            _runtime.launch(k.depth_sign_winding, (b, s),
                            head + [self.winding_accuracy, self.winding_threshold] + tail, device)
        else:
            _runtime.launch(k.depth_sign_normal, (b, s), head + [self.epsilon] + tail, device)
        return depth, direction

    def _launch(self, points, mesh_index, max_dist, sign):
        device = _runtime.torch_device(points.device)
        _, ids, extra = self._ensure(device)
        n = points.shape[0]
        distance = torch.empty(n, dtype=torch.float32, device=device)
        closest = torch.empty(n, 3, dtype=torch.float32, device=device)
        normal = torch.empty(n, 3, dtype=torch.float32, device=device)
        face = torch.empty(n, dtype=torch.int32, device=device)
        far = torch.empty(n, dtype=torch.int32, device=device)
        direction = torch.empty(n, 3, dtype=torch.float32, device=device)
        if n == 0:
            return distance, closest, normal, face, far, direction
        wp = _runtime.warp()
        k = _runtime.wp_kernels()
        a = _runtime.as_wp
        head = [ids, a(mesh_index, wp.int32), a(points, wp.vec3), float(max_dist)]
        tail = [a(distance), a(closest, wp.vec3), a(normal, wp.vec3), a(face, wp.int32),
                a(far, wp.int32), a(direction, wp.vec3)]
        if sign == "normal":
            _runtime.launch(k.query_sign_feature, n, head + extra + tail, device)
        elif sign == "warp_normal":
            _runtime.launch(k.query_sign_normal, n, head + [self.epsilon] + tail, device)
        elif sign == "winding":
            _runtime.launch(k.query_sign_winding, n,
                            head + [self.winding_accuracy, self.winding_threshold] + tail, device)
        else:
            _runtime.launch(k.query_unsigned, n, head + tail, device)
        return distance, closest, normal, face, far, direction


class MeshSDF:
    """Signed distance field of one triangle mesh (exact BVH queries, differentiable).

    `MeshSDF(vertices, faces, device="cuda", max_dist=0.05, sign="normal")`;
    `sdf.query(points)` -> SDFQuery (see BatchedMeshSDF for the arguments).
    `sdf.grid(resolution)` -> a dense SDFGrid sampled trilinearly (faster, approximate).
    """

    def __init__(
        self,
        vertices,
        faces,
        device: "str | torch.device | None" = None,
        max_dist: float = 1.0,
        sign: str = "normal",
        **options,
    ) -> None:
        self._batch = BatchedMeshSDF([(vertices, faces)], device=device, max_dist=max_dist,
                                     sign=sign, **options)

    @property
    def vertices(self) -> np.ndarray:
        return self._batch.mesh(0)[0]

    @property
    def faces(self) -> np.ndarray:
        return self._batch.mesh(0)[1]

    @property
    def max_dist(self) -> float:
        return self._batch.max_dist

    @property
    def sign(self) -> str:
        return self._batch.sign

    @property
    def device(self) -> torch.device:
        return self._batch.device

    @property
    def batched(self) -> BatchedMeshSDF:
        """This mesh as a one-mesh BatchedMeshSDF (mesh index 0), for APIs that take batches."""
        return self._batch

    def query(self, points: torch.Tensor, *, max_dist: float | None = None,
              signed: bool = True) -> SDFQuery:
        return self._batch.query(points, 0, max_dist=max_dist, signed=signed)

    def penetration_depth(self, points: torch.Tensor, *, max_dist: float | None = None):
        """max(-sdf, 0) of points [B,S,3] -> [B,S] (see BatchedMeshSDF.penetration_depth)."""
        return self._batch.penetration_depth(points, 0, max_dist=max_dist)

    def grid(self, resolution: int = 64, padding: float = 0.01, device=None):
        """Dense signed-distance grid over the bounding box grown by `padding` (metres).

        Built with this mesh's exact query (max_dist = the box diagonal, so no node is far),
        signed by the winding number.
        """
        from .grid import SDFGrid

        return SDFGrid.from_sdf(self, resolution=resolution, padding=padding, device=device)
