"""Per-area distances: from each hand part's keypoint to the faces it must touch and avoid.

A task of an object is a list of functional areas (face subsets), each with a touch mask: a 0/1
row over the hand parts (bit j = part j must touch this area; for the Shadow Hand the 16 parts
of touchgrasp.codes.PARTS, e.g. `touch_bits_matrix(task.codes)`). For keypoint j:

- attraction region o_j: the union of the areas whose bit j is set;
- repulsion region õ_j: the union of the functional areas whose bit j is 0.

Each functional area is one Warp BVH over its own faces (the task's vertex buffer is shared), so
distances are exact point-to-triangle minima over the region, and grasps of different objects
and tasks (of different sizes) mix freely in one launch.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from . import _runtime
from ._geometry import mesh_arrays
from .sdf import _NODE_OFFSET, check_node_grid, node_axes, node_resolution

# The node grid of a task covers its mesh's box grown by this much (metres) on every side:
# keypoints hover around the object, and outside the grid the nearest node still gives valid,
# if looser, bounds.
_NODE_MARGIN = 0.02


@dataclass
class TaskAreas:
    """The geometry of one (object, task): mesh, areas as face-index arrays, touch masks [A,P].

    functional: [A] bool, which areas count for repulsion (default: areas with any touch bit;
    pass `[not c.is_empty for c in task.codes]` to count intention-only codes as functional).
    """

    vertices: object
    faces: object
    area_faces: Sequence[object]
    touch_masks: object
    functional: object = None


@dataclass
class AreaNodeGrid:
    """Distances of each task's grid nodes to each of its functional areas (one device)."""

    resolution: int
    offset: tuple[float, float, float]
    lo: torch.Tensor  # [T,3] per task
    step: torch.Tensor  # [T,3]
    base: torch.Tensor  # [A] int32 per area: first node in distance, -1 for areas never queried
    distance: torch.Tensor  # [sum over functional areas of n^3] float32, unsigned


@dataclass
class AreaDistances:
    """Per (grasp, part) distances to the attraction and repulsion regions, [B,P] each.

    attraction / repulsion: distance (metres), differentiable w.r.t. the keypoints; where the
        region is empty or nothing lies within max_dist the value is max_dist, without gradient,
        and *_valid is False.
    *_closest: [B,P,3] the closest point of the region (the keypoint itself where not valid).
    *_area: [B,P] int64 index (into the task's area list) of the area holding that point, -1.
    *_valid: [B,P] bool.
    """

    attraction: torch.Tensor
    attraction_closest: torch.Tensor
    attraction_area: torch.Tensor
    attraction_valid: torch.Tensor
    repulsion: torch.Tensor
    repulsion_closest: torch.Tensor
    repulsion_area: torch.Tensor
    repulsion_valid: torch.Tensor


class _AreaQueryFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, keypoints, task_index, areas, rep_max_dist):
        out = areas._launch(keypoints, task_index, rep_max_dist)
        att_d, att_c, att_a, rep_d, rep_c, rep_a, att_g, rep_g = out
        ctx.save_for_backward(att_g, rep_g)
        ctx.mark_non_differentiable(att_c, att_a, rep_c, rep_a)
        return att_d, att_c, att_a, rep_d, rep_c, rep_a

    @staticmethod
    @once_differentiable
    def backward(ctx, g_att, _c1, _a1, g_rep, _c2, _a2):
        att_g, rep_g = ctx.saved_tensors
        grad = g_att.unsqueeze(-1) * att_g + g_rep.unsqueeze(-1) * rep_g
        return grad, None, None, None


def _task_arrays(i: int, task) -> tuple:
    if isinstance(task, TaskAreas):
        v, f, area_faces, masks, functional = (task.vertices, task.faces, task.area_faces,
                                               task.touch_masks, task.functional)
    else:
        task = tuple(task)
        if len(task) not in (4, 5):
            raise ValueError(
                f"task {i}: expected (vertices, faces, area_faces, touch_masks[, functional])"
            )
        v, f, area_faces, masks = task[:4]
        functional = task[4] if len(task) == 5 else None
    v, f = mesh_arrays(v, f, f"task {i}")
    masks = masks.detach().cpu().numpy() if isinstance(masks, torch.Tensor) else np.asarray(masks)
    area_faces = list(area_faces)
    if masks.ndim != 2 or masks.shape[0] != len(area_faces):
        raise ValueError(
            f"task {i}: touch_masks must be [A,P] with A = {len(area_faces)} areas, "
            f"got shape {masks.shape}"
        )
    if not np.all((masks == 0) | (masks == 1)):
        raise ValueError(f"task {i}: touch_masks must hold 0/1 (pass the bit matrix, not codes)")
    masks = masks.astype(np.int32)
    if functional is None:
        functional = masks.any(axis=1)
    functional = np.asarray(functional, dtype=bool).reshape(-1)
    if functional.shape[0] != len(area_faces):
        raise ValueError(f"task {i}: functional must have one flag per area ({len(area_faces)})")
    faces_of = []
    for a, fa in enumerate(area_faces):
        fa = fa.detach().cpu().numpy() if isinstance(fa, torch.Tensor) else np.asarray(fa)
        fa = fa.reshape(-1)
        if fa.size == 0:
            raise ValueError(f"task {i}: area {a} has no faces")
        if not np.issubdtype(fa.dtype, np.integer):
            raise ValueError(f"task {i}: area {a}: face indices must be integers, got {fa.dtype}")
        if fa.min() < 0 or fa.max() >= f.shape[0]:
            raise ValueError(
                f"task {i}: area {a}: face indices must lie in [0, {f.shape[0] - 1}], "
                f"found {fa.min()}..{fa.max()}"
            )
        faces_of.append(np.ascontiguousarray(f[fa], dtype=np.int32))
    return v, faces_of, masks, functional


class BatchedAreaSet:
    """Functional areas of many (object, task) entries; each grasp names its entry.

    Args:
        tasks: sequence of TaskAreas or tuples (vertices [V,3], faces [F,3], area_faces (list of
            [K_a] face-index arrays), touch_masks [A,P] 0/1[, functional [A] bool]).
            All entries share the number of parts P. An empty area raises ValueError naming
            the task and area index.
        device: where the BVHs are first built; queries on another device get their own copy.
        max_dist: bound of the queries (metres); larger regions distances come back invalid.
        node_grid: nodes per axis of each task's grid of the distances to its areas (`nodes()`),
            with which the query skips an area that cannot beat the best distance so far by one
            read and searches the others within a bound; results are those without it. None:
            NODE_GRID by device (16 on CPU, 32 on CUDA); 0 turns it off.
    """

    def __init__(self, tasks: Sequence, device=None, max_dist: float = 10.0,
                 node_grid: int | None = None) -> None:
        tasks = list(tasks)
        if not tasks:
            raise ValueError("BatchedAreaSet needs at least one task")
        if not max_dist > 0:
            raise ValueError(f"max_dist must be positive, got {max_dist}")
        self.node_grid = check_node_grid(node_grid)
        self._nodes: dict[torch.device, AreaNodeGrid] = {}
        self._tasks = [_task_arrays(i, t) for i, t in enumerate(tasks)]
        parts = {t[2].shape[1] for t in self._tasks}
        if len(parts) != 1:
            raise ValueError(f"all tasks must have the same number of parts, found {sorted(parts)}")
        self.num_parts = parts.pop()
        self.max_dist = float(max_dist)
        counts = [len(t[1]) for t in self._tasks]
        self._first = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self._touch = np.ascontiguousarray(np.concatenate([t[2] for t in self._tasks]), np.int32)
        self._functional = np.concatenate([t[3] for t in self._tasks]).astype(np.int32)
        self.device = _runtime.torch_device(device)
        self._per_device: dict[torch.device, dict] = {}
        self._ensure(self.device)

    @property
    def num_tasks(self) -> int:
        return len(self._tasks)

    def num_areas(self, task: int) -> int:
        return int(self._first[task + 1] - self._first[task])

    def touch_masks(self, task: int) -> np.ndarray:
        """[A,P] int32 touch masks of one task as stored."""
        return self._touch[self._first[task]:self._first[task + 1]]

    def functional(self, task: int) -> np.ndarray:
        return self._functional[self._first[task]:self._first[task + 1]].astype(bool)

    def _ensure(self, device: torch.device) -> dict:
        entry = self._per_device.get(device)
        if entry is None:
            wp = _runtime.warp()
            wdev = _runtime.wp_device(device)
            keep, ids = [], []
            for t, (v, faces_of, _masks, functional) in enumerate(self._tasks):
                pts = wp.array(v, dtype=wp.vec3, device=wdev)
                keep.append(pts)
                for a, f in enumerate(faces_of):
                    if not functional[a]:
                        ids.append(0)  # never queried: the kernel skips non-functional areas
                        continue
                    idx = wp.array(f.reshape(-1), dtype=wp.int32, device=wdev)
                    mesh = wp.Mesh(points=pts, indices=idx)
                    keep += [idx, mesh]
                    ids.append(mesh.id)
            entry = {
                "keep": keep,
                "meshes": wp.array(np.array(ids, dtype=np.uint64), dtype=wp.uint64, device=wdev),
                "first": wp.array(self._first, dtype=wp.int32, device=wdev),
                "touch": wp.array(self._touch, dtype=wp.int32, device=wdev),
                "functional": wp.array(self._functional, dtype=wp.int32, device=wdev),
            }
            # the build ran on Warp's stream and queries run on torch's: finish it first
            wp.synchronize_device(wdev)
            self._per_device[device] = entry
        return entry

    def nodes(self, device: "str | torch.device | None" = None) -> "AreaNodeGrid | None":
        """The node grid on `device` (built once, cached), None when its resolution is 0.

        Per task, n^3 nodes at lo + ((i, j, k) + offset) * step over its mesh's box grown by
        2 cm; per functional area, the exact unsigned distance of each of its task's nodes to
        the area's faces (from base[area]; base -1 for areas never queried).
        """
        device = _runtime.torch_device(device if device is not None else self.device)
        n = node_resolution(self.node_grid, device)
        if n == 0:
            return None
        cached = self._nodes.get(device)
        if cached is not None:
            return cached
        e = self._ensure(device)
        wp = _runtime.warp()
        a_ = _runtime.as_wp
        los, steps, base = [], [], []
        count = sum(int(f.sum()) for *_, f in self._tasks) * n ** 3
        dist = torch.zeros(max(count, 1), dtype=torch.float32, device=device)
        # one launch per functional area over its task's nodes: the transient buffers stay
        # one task's size (n^3 points), however many areas the set holds
        m = n ** 3
        scratch = [torch.empty(m, 3, dtype=torch.float32, device=device) for _ in range(3)]
        ints = [torch.empty(m, dtype=torch.int32, device=device) for _ in range(2)]
        start = 0
        for t, (v, _faces_of, _masks, functional) in enumerate(self._tasks):
            lo = torch.as_tensor(v.min(0), dtype=torch.float64) - _NODE_MARGIN
            step = (torch.as_tensor(v.max(0), dtype=torch.float64) + _NODE_MARGIN - lo) / n
            los.append(lo)
            steps.append(step)
            pts = node_axes(lo, step, n).to(device=device, dtype=torch.float32).contiguous()
            for a in range(len(functional)):
                if not functional[a]:
                    base.append(-1)
                    continue
                base.append(start)
                idx = torch.full((m,), int(self._first[t]) + a, dtype=torch.int32, device=device)
                _runtime.launch(
                    _runtime.wp_kernels().query_unsigned, m,
                    [e["meshes"], a_(idx, wp.int32), a_(pts, wp.vec3), self.max_dist,
                     a_(dist[start:start + m]), a_(scratch[0], wp.vec3), a_(scratch[1], wp.vec3),
                     a_(ints[0], wp.int32), a_(ints[1], wp.int32), a_(scratch[2], wp.vec3)],
                    device)
                start += m
        cached = AreaNodeGrid(
            resolution=n,
            offset=tuple(float(x) for x in _NODE_OFFSET),
            lo=torch.stack(los).to(device=device, dtype=torch.float32).contiguous(),
            step=torch.stack(steps).to(device=device, dtype=torch.float32).contiguous(),
            base=torch.tensor(base, dtype=torch.int32, device=device),
            distance=dist,
        )
        self._nodes[device] = cached
        return cached

    def query(self, keypoints: torch.Tensor, task_index: "torch.Tensor | int", *,
              repulsion_max_dist: float | None = None) -> AreaDistances:
        """Distances of keypoints [B,P,3] to the regions of their task (task_index [B] or int).

        repulsion_max_dist: a smaller bound for the repulsion search only (the repulsion loss
        is zero beyond its β, so it passes that): farther regions come back at this distance
        with repulsion_valid False. Task indices are checked on CPU and trusted on CUDA
        (checking would synchronise).
        Float64 keypoints are accepted; results and gradients come back in the input dtype.
        """
        if not isinstance(keypoints, torch.Tensor) or keypoints.ndim != 3 or \
                keypoints.shape[1:] != (self.num_parts, 3):
            shape = tuple(keypoints.shape) if isinstance(keypoints, torch.Tensor) else None
            raise ValueError(f"keypoints must be a [B,{self.num_parts},3] tensor, got {shape}")
        if not keypoints.is_floating_point():
            raise ValueError(f"keypoints must be floating point, got {keypoints.dtype}")
        dtype = keypoints.dtype
        k = keypoints.to(torch.float32).contiguous()
        device = _runtime.torch_device(k.device)
        b = k.shape[0]
        if isinstance(task_index, (int, np.integer)):
            if not 0 <= int(task_index) < self.num_tasks:
                raise ValueError(f"task index {int(task_index)} out of range [0, {self.num_tasks})")
            idx = torch.full((b,), int(task_index), dtype=torch.int32, device=device)
        else:
            if not isinstance(task_index, torch.Tensor) or task_index.shape != (b,) or \
                    task_index.is_floating_point():
                raise ValueError(f"task_index must be an int or a [{b}] integer tensor")
            idx = task_index.to(device=device, dtype=torch.int32).contiguous()
            if device.type == "cpu" and b and (int(idx.min()) < 0 or int(idx.max()) >= self.num_tasks):
                raise ValueError(
                    f"task_index must lie in [0, {self.num_tasks}), found "
                    f"{int(idx.min())}..{int(idx.max())}"
                )
        rep_bound = self.max_dist if repulsion_max_dist is None else min(self.max_dist, float(repulsion_max_dist))
        if not rep_bound > 0:
            raise ValueError(f"repulsion_max_dist must be positive, got {repulsion_max_dist}")
        att_d, att_c, att_a, rep_d, rep_c, rep_a = _AreaQueryFn.apply(k, idx, self, rep_bound)
        return AreaDistances(
            attraction=att_d.to(dtype),
            attraction_closest=att_c.to(dtype),
            attraction_area=att_a.to(torch.int64),
            attraction_valid=att_a >= 0,
            repulsion=rep_d.to(dtype),
            repulsion_closest=rep_c.to(dtype),
            repulsion_area=rep_a.to(torch.int64),
            repulsion_valid=rep_a >= 0,
        )

    def _launch(self, keypoints, task_index, rep_max_dist):
        device = _runtime.torch_device(keypoints.device)
        e = self._ensure(device)
        b, p = keypoints.shape[:2]
        f32 = dict(dtype=torch.float32, device=device)
        i32 = dict(dtype=torch.int32, device=device)
        att_d, rep_d = torch.empty(b, p, **f32), torch.empty(b, p, **f32)
        att_c, rep_c = torch.empty(b, p, 3, **f32), torch.empty(b, p, 3, **f32)
        att_a, rep_a = torch.empty(b, p, **i32), torch.empty(b, p, **i32)
        att_g, rep_g = torch.empty(b, p, 3, **f32), torch.empty(b, p, 3, **f32)
        if b:
            wp = _runtime.warp()
            a = _runtime.as_wp
            g = self.nodes(device)
            if g is None:
                one = torch.zeros(1, 3, **f32)
                grid = [0, wp.vec3(0.0, 0.0, 0.0), a(one, wp.vec3), a(one, wp.vec3),
                        a(torch.zeros(1, **i32), wp.int32), a(torch.zeros(1, **f32))]
            else:
                grid = [g.resolution, wp.vec3(*g.offset), a(g.lo, wp.vec3), a(g.step, wp.vec3),
                        a(g.base, wp.int32), a(g.distance)]
            _runtime.launch(
                _runtime.wp_kernels().query_areas,
                (b, p),
                [e["meshes"], e["first"], e["touch"], e["functional"], a(task_index, wp.int32),
                 a(keypoints, wp.vec3), self.max_dist, float(rep_max_dist)] + grid +
                [a(att_d), a(att_c, wp.vec3), a(att_a, wp.int32), a(att_g, wp.vec3),
                 a(rep_d), a(rep_c, wp.vec3), a(rep_a, wp.int32), a(rep_g, wp.vec3)],
                device,
            )
        return att_d, att_c, att_a, rep_d, rep_c, rep_a, att_g, rep_g


class AreaSet:
    """The functional areas of one (object, task): `AreaSet(vertices, faces, area_faces,
    touch_masks)`; `query(keypoints [B,P,3])` -> AreaDistances (see BatchedAreaSet)."""

    def __init__(self, vertices, faces, area_faces, touch_masks, functional=None, device=None,
                 max_dist: float = 10.0, node_grid: int | None = None) -> None:
        self._batch = BatchedAreaSet(
            [TaskAreas(vertices, faces, area_faces, touch_masks, functional)],
            device=device, max_dist=max_dist, node_grid=node_grid,
        )

    @property
    def batched(self) -> BatchedAreaSet:
        return self._batch

    @property
    def num_parts(self) -> int:
        return self._batch.num_parts

    def query(self, keypoints: torch.Tensor, *, repulsion_max_dist: float | None = None) -> AreaDistances:
        return self._batch.query(keypoints, 0, repulsion_max_dist=repulsion_max_dist)
