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
from ._geometry import feature_normals, is_closed_outward, mesh_arrays, query_points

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
    def forward(ctx, points, mesh_index, field, max_dist, approximate_beyond):
        depth, direction = field._launch_depth(points, mesh_index, max_dist, approximate_beyond)
        ctx.save_for_backward(direction)
        return depth

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_depth):
        (direction,) = ctx.saved_tensors
        return grad_depth.unsqueeze(-1) * direction, None, None, None, None


# Nodes per axis of each mesh's coarse grid of signed distance (BatchedMeshSDF.nodes), by the
# device it is built on: on a GPU a cell of a few millimetres at hand scale (a sample a
# centimetre off the surface is proved outside by one read) costs nothing to build; on a CPU
# the exact queries of 32^3 nodes for a hundred meshes would take half a minute, 16^3 seconds.
NODE_GRID = {"cpu": 16, "cuda": 32}
# nodes per axis when the grid only bounds the interior depth (node_grid=0 or a sign method
# the culling does not use)
_INNER_GRID = 24
# Where the nodes sit in their cells, a fraction of a step per axis (irrational, near 0.5):
# off the box's corners and mid-planes, where symmetric objects put exact ties between features.
_NODE_OFFSET = (0.4142136, 0.4472136, 0.5527864)


def check_node_grid(node_grid) -> "int | None":
    """The node_grid argument of the mesh classes: None (by device), 0 (off) or an int >= 2."""
    if node_grid is None:
        return None
    if isinstance(node_grid, bool) or not isinstance(node_grid, (int, np.integer)) or \
            node_grid < 0 or node_grid == 1:
        raise ValueError(f"node_grid must be None (by device), 0 (off) or an int >= 2, got "
                         f"{node_grid!r}")
    return int(node_grid)


def node_resolution(node_grid: "int | None", device: torch.device) -> int:
    """Nodes per axis on `device` for a node_grid argument (0: no grid)."""
    return NODE_GRID.get(device.type, NODE_GRID["cuda"]) if node_grid is None else node_grid


def node_axes(lo: torch.Tensor, step: torch.Tensor, n: int) -> torch.Tensor:
    """[n^3,3] positions (float64) of the nodes lo + ((i, j, k) + offset) * step, i slowest."""
    i = torch.arange(n, dtype=torch.float64)
    ijk = torch.stack(torch.meshgrid(i, i, i, indexing="ij"), -1).reshape(-1, 3)
    return lo.double() + (ijk + torch.tensor(_NODE_OFFSET, dtype=torch.float64)) * step.double()


@dataclass
class NodeGrid:
    """Signed distance of each mesh at the nodes of a grid over its bounding box (one device).

    Node (i, j, k) of mesh m lies at lo[m] + ((i, j, k) + offset) * step[m]; its unsigned
    distance is distance[base[m] + (i * n + j) * n + k] and its sign +1 (outside), -1 (inside)
    or 0 where the pseudo-normal sign and the winding number disagree (then it proves nothing).
    reach[m] bounds the distance from any point of the box to its nearest node. The
    penetration query uses the grid only for meshes with closed[m] (closed, outward faces:
    there the signed distance is 1-Lipschitz and the pseudo-normal sign exact).
    """

    resolution: int
    offset: tuple[float, float, float]
    lo: torch.Tensor  # [M,3]
    step: torch.Tensor  # [M,3]
    base: torch.Tensor  # [M] int32
    distance: torch.Tensor  # [M * n^3] float32
    sign: torch.Tensor  # [M * n^3] int32
    reach: torch.Tensor  # [M] float32
    closed: torch.Tensor  # [M] int32: 1 where the mesh is closed and outward (the grid is used)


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
        node_grid: nodes per axis of each mesh's coarse signed-distance grid (`nodes()`), with
            which `penetration_depth` (sign "normal", meshes closed with outward faces) proves
            most samples outside by one read and bounds the search of the rest; results are
            those without it. None: NODE_GRID by device (16 on CPU, 32 on CUDA); 0: off.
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
        node_grid: int | None = None,
    ) -> None:
        if sign not in SIGN_METHODS:
            raise ValueError(f"sign must be one of {SIGN_METHODS}, got {sign!r}")
        if not max_dist > 0:
            raise ValueError(f"max_dist must be positive, got {max_dist}")
        node_grid = check_node_grid(node_grid)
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
        self.node_grid = node_grid
        # open, inverted or non-manifold meshes keep the path without the grid (same results
        # as before it; the pseudo-normal sign is not exact there anyway)
        self._closed = ([is_closed_outward(v, f) for v, f in self._arrays] if sign == "normal"
                        else [False] * len(self._arrays))
        self.device = _runtime.torch_device(device)
        self._per_device: dict[torch.device, tuple] = {}
        self._inner: dict[torch.device, torch.Tensor] = {}
        self._nodes: dict[torch.device, NodeGrid] = {}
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
        approximate_beyond: float | None = None,
    ) -> torch.Tensor:
        """Depth below the surface, max(-sdf, 0), of points [B,S,3]; mesh_index [B] or int.

        The lean form of `query` for the penetration loss: [B,S] depth, differentiable, zero
        outside and for points with no face within max_dist. The search radius is also capped
        at each mesh's `inner_bound`, which changes no result (no interior point is deeper)
        and prunes the query for points far outside; with sign "normal" the node grid
        (`nodes()`) proves most samples outside by one read and bounds the search of the rest
        on closed, outward meshes (again no result changes). Needs a signed method.

        approximate_beyond (metres, default None: every depth exact): where the node grid is
        used, a sample its nearest node proves deeper than this takes the trilinear
        interpolation of the grid's signed distances (and that interpolant's gradient) instead
        of the exact search, which for a deep point visits most faces within its depth. The
        loss of deep samples then carries the grid's interpolation error (docs/kernels.md);
        samples shallower than the bound stay exact.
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
        beyond = 0.0
        if approximate_beyond is not None:
            beyond = float(approximate_beyond)
            if not beyond > 0:
                raise ValueError(f"approximate_beyond must be positive (metres) or None, got {approximate_beyond}")
        return _DepthFn.apply(p, idx, self, bound, beyond).to(dtype)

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

        Signed distance is 1-Lipschitz, so a point inside lies at most `reach` (the farthest a
        point of the box can be from its nearest node) deeper than that node: the deepest node
        plus the reach bounds every interior depth. `penetration_depth` searches no farther.
        With sign "normal", meshes that are not closed with outward faces get no bound (inf).
        """
        device = _runtime.torch_device(device if device is not None else self.device)
        cached = self._inner.get(device)
        if cached is None:
            g = self.nodes(device)
            n3 = g.resolution ** 3
            # a node of unknown sign may be inside: count its distance as depth
            depth = torch.where(g.sign > 0, torch.zeros_like(g.distance), g.distance)
            deepest = depth.reshape(self.num_meshes, n3).amax(1)
            # + 1 % and 0.1 mm: float32 rounding of the nodes and the query must not cut it
            cached = deepest + g.reach * 1.01 + 1e-4
            if self.sign == "normal":
                # an open or inverted mesh has no interior that the pseudo-normal sign and the
                # Lipschitz bound would agree on: no bound there (max_dist alone)
                closed = torch.tensor(self._closed, dtype=torch.bool, device=device)
                cached = torch.where(closed, cached, torch.full_like(cached, float("inf")))
            self._inner[device] = cached
        return cached

    def uses_node_grid(self, device: "str | torch.device | None" = None) -> bool:
        """Whether `penetration_depth` on `device` uses the node grid: sign "normal" and a
        resolution > 0 there (and then only for the meshes that are closed and outward)."""
        device = _runtime.torch_device(device if device is not None else self.device)
        return self.sign == "normal" and node_resolution(self.node_grid, device) > 0

    def nodes(self, device: "str | torch.device | None" = None) -> NodeGrid:
        """The coarse grid of each mesh's signed distance on `device` (built once, cached).

        node_grid nodes per axis over each mesh's bounding box (NODE_GRID by device when
        None, 24 when node_grid is 0), exact distances from this field's query. Each node's
        sign is checked against the winding number for sign "normal" (the culling must not
        trust a sign the two methods dispute: such nodes get sign 0 and prove nothing).
        """
        device = _runtime.torch_device(device if device is not None else self.device)
        cached = self._nodes.get(device)
        if cached is not None:
            return cached
        culls = self.uses_node_grid(device)
        n = node_resolution(self.node_grid, device) if culls else _INNER_GRID
        offset = torch.tensor(_NODE_OFFSET, dtype=torch.float64)
        lo_np = np.stack([v.min(0) for v, _ in self._arrays]).astype(np.float64)
        hi_np = np.stack([v.max(0) for v, _ in self._arrays]).astype(np.float64)
        lo = torch.as_tensor(lo_np)
        step = torch.as_tensor((hi_np - lo_np) / n)
        pts = torch.stack([node_axes(lo[m], step[m], n) for m in range(len(lo))])  # [M, n^3, 3]
        # the farthest a point of the box lies from its nearest node, per axis: half a step
        # inside, `offset` (or 1 - offset) steps at the box's faces
        per_axis = torch.maximum(torch.maximum(offset, 1.0 - offset), torch.tensor(0.5))
        reach = torch.linalg.norm(per_axis * step, dim=1)
        m = self.num_meshes
        index = torch.arange(m, dtype=torch.int32).repeat_interleave(n ** 3).to(device)
        flat = pts.reshape(-1, 3).to(device=device, dtype=torch.float32)
        radius = float(np.linalg.norm(hi_np - lo_np, axis=1).max()) + 1e-3
        with torch.no_grad():
            d = self.query(flat, index, max_dist=radius, signed=self.sign != "none").distance
            sign = torch.where(d < 0, -1, 1).to(torch.int32)
            if culls:
                sign = torch.where(sign == self._winding_sign(flat, index, radius), sign,
                                   torch.zeros_like(sign))
            elif self.sign == "none":
                sign = torch.zeros_like(sign)
        cached = NodeGrid(
            resolution=n, offset=tuple(float(x) for x in offset),
            lo=lo.to(device=device, dtype=torch.float32),
            step=step.to(device=device, dtype=torch.float32),
            base=torch.arange(0, m * n ** 3, n ** 3, dtype=torch.int32, device=device),
            distance=d.abs().contiguous(), sign=sign.contiguous(),
            reach=reach.to(device=device, dtype=torch.float32),
            closed=torch.tensor([int(c and culls) for c in self._closed], dtype=torch.int32,
                                device=device),
        )
        self._nodes[device] = cached
        return cached

    def _winding_sign(self, points: torch.Tensor, index: torch.Tensor, radius: float):
        """+1/-1 by the winding number at points [N,3] of meshes index [N] (a one-off check)."""
        wp = _runtime.warp()
        k = _runtime.wp_kernels()
        a = _runtime.as_wp
        wdev = _runtime.wp_device(points.device)
        built = [wp.Mesh(points=wp.array(v, dtype=wp.vec3, device=wdev),
                         indices=wp.array(f.reshape(-1), dtype=wp.int32, device=wdev),
                         support_winding_number=True) for v, f in self._arrays]
        ids = wp.array(np.array([b.id for b in built], dtype=np.uint64), dtype=wp.uint64,
                       device=wdev)
        wp.synchronize_device(wdev)
        n = points.shape[0]
        out = [torch.empty(n, dtype=torch.float32, device=points.device),
               torch.empty(n, 3, dtype=torch.float32, device=points.device),
               torch.empty(n, 3, dtype=torch.float32, device=points.device),
               torch.empty(n, dtype=torch.int32, device=points.device),
               torch.empty(n, dtype=torch.int32, device=points.device),
               torch.empty(n, 3, dtype=torch.float32, device=points.device)]
        _runtime.launch(k.query_sign_winding, n,
                        [ids, a(index, wp.int32), a(points.contiguous(), wp.vec3), float(radius),
                         self.winding_accuracy, self.winding_threshold]
                        + [a(out[0]), a(out[1], wp.vec3), a(out[2], wp.vec3), a(out[3], wp.int32),
                           a(out[4], wp.int32), a(out[5], wp.vec3)], points.device)
        sign = torch.where(out[0] < 0, -1, 1).to(torch.int32)
        if points.device.type == "cuda":
            torch.cuda.current_stream(points.device).synchronize()  # before `built` is freed
        return sign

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

    def _launch_depth(self, points, mesh_index, max_dist, approximate_beyond: float = 0.0):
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
            # the grid of the interior bound (24^3, unsigned where not culling) is passed too;
            # with resolution 0 or closed 0 the kernel never reads it
            g = self.nodes(device)
            res = g.resolution if self.uses_node_grid(device) else 0
            grid = [res, wp.vec3(*g.offset), a(g.closed, wp.int32), a(g.step, wp.vec3),
                    a(g.base, wp.int32), a(g.distance), a(g.sign, wp.int32), float(approximate_beyond)]
            _runtime.launch(k.depth_sign_feature, (b, s),
                            head + [a(lo, wp.vec3), a(hi, wp.vec3)] + extra + grid + tail, device)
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

    def penetration_depth(self, points: torch.Tensor, *, max_dist: float | None = None,
                          approximate_beyond: float | None = None):
        """max(-sdf, 0) of points [B,S,3] -> [B,S] (see BatchedMeshSDF.penetration_depth)."""
        return self._batch.penetration_depth(points, 0, max_dist=max_dist, approximate_beyond=approximate_beyond)

    def grid(self, resolution: int = 64, padding: float = 0.01, device=None):
        """Dense signed-distance grid over the bounding box grown by `padding` (metres).

        Built with this mesh's exact query (max_dist = the box diagonal, so no node is far),
        signed by the winding number.
        """
        from .grid import SDFGrid

        return SDFGrid.from_sdf(self, resolution=resolution, padding=padding, device=device)
