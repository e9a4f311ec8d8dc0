"""HandModel: batched, differentiable forward kinematics of the Shadow Hand and everything that
rides on its links (part keypoints, contact candidates, surface samples, self-collision spheres).

Conventions
-----------
- ``q`` is [B, 22] (FINGER_JOINT_NAMES, wrist held at 0) or [B, 24] (JOINT_NAMES); radians.
- ``R`` [B, 3, 3] or 6D [B, 6] (first two columns, see touchgrasp.hand.rotations) and ``T``
  [B, 3] (metres) are the palm's pose in the object frame. With 24 joints, R, T are the pose of
  the palm *with both wrist joints at 0* (the frame fixed to the forearm that coincides with the
  palm at zero wrist), so a 24-vector with zero wrist gives exactly the 22-joint result.
- Every output is in the object frame, differentiable w.r.t. q, R and T, in the model's dtype
  and device (float32/float64, CPU/CUDA).
- Link order is ``model.link_names`` (breadth-first from the root link, so each tree level is
  one contiguous block: FK runs level by level, no Python loop over the batch).
- Coupled (reduced) joint vectors drop FFJ1, MFJ1, RFJ1, LFJ1 (each follows its J2):
  ``model.reduced_joint_names``; ``expand_coupled`` maps them to the full vector.
"""
from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from touchgrasp.codes import PARTS
from touchgrasp.errors import TouchgraspError
from touchgrasp.hand import geometry as geo
from touchgrasp.hand.description import (
    BASE_LINK,
    COUPLED_JOINTS,
    FINGER_JOINT_NAMES,
    JOINT_NAMES,
    SHADOW_HAND,
    HandDescription,
)
from touchgrasp.hand.poses import NAMED_POSES, POSE_NAMES
from touchgrasp.hand.rotations import as_matrix


class HandModelError(TouchgraspError, ValueError):
    """A hand description or joint vector that does not fit the model."""


DEFAULT_SURFACE_POINTS = 1024
# Forward kinematics: "torch" (level-by-level sweep with a hand-written backward), "warp" (one
# Warp kernel per pass, float32), "auto" (Warp in float32, torch in float64).
FK_BACKENDS = ("auto", "torch", "warp")
_POINTS_CACHE: dict = {}
NO_SELF_COLLISION_LINKS = ("forearm", "wrist")
"""Links without self-collision spheres and without default surface samples: the fingers cannot
reach them and they would take most samples (the forearm's area is ~4x the hand's)."""


@dataclass(frozen=True)
class _Chain:
    link_names: tuple[str, ...]
    parent: np.ndarray  # [L] parent link index, -1 for the root
    joint: np.ndarray  # [L] index in JOINT_NAMES of the joint driving the link, -1: fixed/root
    origin: np.ndarray  # [L, 4, 4] parent frame -> joint frame
    axis: np.ndarray  # [L, 3]
    levels: tuple[tuple[int, int], ...]  # [start, end) of each tree depth in link order
    base_at_zero: np.ndarray  # [4, 4] pose of the base link in the root frame at q = 0
    lower: np.ndarray  # [24]
    upper: np.ndarray  # [24]
    has_wrist: bool


def _build_chain(desc: HandDescription, source: str) -> _Chain:
    joints = {j.child: j for j in desc.joints}
    names = [link.name for link in desc.links]
    if len(set(names)) != len(names):
        raise HandModelError(f"{source}: duplicate link names")
    roots = [n for n in names if n not in joints]
    if len(roots) != 1:
        raise HandModelError(f"{source}: expected one root link, found {roots}")
    children: dict[str, list[str]] = {n: [] for n in names}
    for j in desc.joints:
        if j.parent not in children or j.child not in children:
            raise HandModelError(f"{source}: joint {j.name} links unknown links {j.parent} -> {j.child}")
        children[j.parent].append(j.child)
    # breadth-first: each depth is one contiguous block
    order, depth = [], {roots[0]: 0}
    queue = deque([roots[0]])
    while queue:
        n = queue.popleft()
        order.append(n)
        for c in children[n]:
            depth[c] = depth[n] + 1
            queue.append(c)
    if len(order) != len(names):
        raise HandModelError(f"{source}: links not connected to the root {roots[0]}")
    index = {n: i for i, n in enumerate(order)}
    L = len(order)
    parent = np.full(L, -1, dtype=np.int64)
    joint = np.full(L, -1, dtype=np.int64)
    origin = np.tile(np.eye(4), (L, 1, 1))
    axis = np.zeros((L, 3))
    lower, upper = np.zeros(24), np.zeros(24)
    seen = set()
    for n in order[1:]:
        j = joints[n]
        i = index[n]
        parent[i] = index[j.parent]
        origin[i] = geo.origin_matrix(j.xyz, j.rpy)
        if not j.fixed:
            if j.name not in JOINT_NAMES:
                raise HandModelError(
                    f"{source}: movable joint {j.name!r} is not a Shadow Hand joint ({', '.join(JOINT_NAMES)})"
                )
            a = np.asarray(j.axis, dtype=np.float64)
            axis[i] = a / np.linalg.norm(a)
            k = JOINT_NAMES.index(j.name)
            joint[i] = k
            lower[k], upper[k] = j.lower, j.upper
            seen.add(j.name)
    missing = [n for n in FINGER_JOINT_NAMES if n not in seen]
    if missing:
        raise HandModelError(f"{source}: missing finger joints {', '.join(missing)}")
    if BASE_LINK not in index:
        raise HandModelError(f"{source}: no link named {BASE_LINK!r}")
    levels = []
    d = [depth[n] for n in order]
    start = 0
    for i in range(1, L + 1):
        if i == L or d[i] != d[start]:
            levels.append((start, i))
            start = i
    base = np.eye(4)
    i = index[BASE_LINK]
    while parent[i] >= 0:
        base = origin[i] @ base
        i = parent[i]
    return _Chain(
        tuple(order), parent, joint, origin, axis, tuple(levels), base, lower, upper,
        has_wrist=all(n in seen for n in JOINT_NAMES[:2]),
    )  # fmt: skip


class _LinkPoints:
    """Points (and normals) fixed to links, grouped in equal-size chunks that each sit on one
    link, so moving them is one batched matrix product with no per-point gather of rotations."""

    def __init__(self, link: np.ndarray, pts: np.ndarray, nrm: np.ndarray | None, chunk: int):
        link = np.asarray(link, dtype=np.int64)
        self.num = len(link)
        chunk_link, chunk_pts, chunk_nrm, valid = [], [], [], []
        # chunks are cut from runs of consecutive points on the same link; output order = input
        cuts = np.flatnonzero(np.diff(link)) + 1
        for run in np.split(np.arange(self.num), cuts):
            lk = link[run[0]]
            for s in range(0, len(run), chunk):
                part = run[s : s + chunk]
                pad = chunk - len(part)
                chunk_pts.append(np.concatenate((pts[part], np.zeros((pad, 3)))))
                if nrm is not None:
                    chunk_nrm.append(np.concatenate((nrm[part], np.zeros((pad, 3)))))
                chunk_link.append(lk)
                base = len(chunk_link) - 1
                valid.extend(base * chunk + np.arange(len(part)))
        self.chunk_link = torch.as_tensor(np.asarray(chunk_link, dtype=np.int64))
        pts_h = np.concatenate((np.asarray(chunk_pts).reshape(-1, chunk, 3), np.ones((len(chunk_link), chunk, 1))), 2)
        self.pts = torch.as_tensor(pts_h.transpose(0, 2, 1).copy())  # [C, 4, P] homogeneous
        self.nrm = (
            torch.as_tensor(np.asarray(chunk_nrm).reshape(-1, chunk, 3).transpose(0, 2, 1).copy())
            if nrm is not None
            else None
        )
        valid = np.asarray(valid, dtype=np.int64)
        self.valid = None if len(valid) == len(chunk_link) * chunk else torch.as_tensor(valid)
        self.chunk = chunk

    def to(self, device, dtype) -> "_LinkPoints":
        new = object.__new__(_LinkPoints)
        new.__dict__.update(self.__dict__)
        new.chunk_link = self.chunk_link.to(device)
        new.pts = self.pts.to(device=device, dtype=dtype)
        new.nrm = None if self.nrm is None else self.nrm.to(device=device, dtype=dtype)
        new.valid = None if self.valid is None else self.valid.to(device)
        return new

    def _apply(self, m: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
        # One GEMM per chunk with the batch folded into its rows: [C, B*3, k] @ [C, k, P], k = 4
        # for points ([R | t] times homogeneous points, so the translation costs no extra pass)
        # and 3 for normals. The chunk-major result is then copied once into [B, N, 3]; no
        # per-point rotation gather, no expanded copy of the points.
        B, k = m.shape[0], m.shape[-1]
        C, _, P = local.shape
        # gathering along the leading dim of the link-major view yields [C, B, 3, k] contiguous
        r = m.transpose(0, 1).index_select(0, self.chunk_link).reshape(C, B * 3, k)
        out = torch.bmm(r, local).view(C, B, 3, P).permute(1, 0, 3, 2).reshape(B, C * P, 3)
        if self.valid is not None:
            out = out.index_select(1, self.valid)
        return out

    def points(self, rot, pos):
        """[B, N, 3] from link rotations [B, L, 3, 3] and positions [B, L, 3]."""
        return self._apply(torch.cat((rot, pos[..., None]), dim=-1), self.pts)

    def normals(self, rot):
        return self._apply(rot, self.nrm)


class HandState:
    """The hand posed by ``HandModel.forward``. Link transforms are computed at once; every
    other field on first access (then cached), all differentiable w.r.t. q, R, T."""

    def __init__(self, model: "HandModel", q_full: torch.Tensor, link_rot: torch.Tensor, link_pos: torch.Tensor):
        self.model = model
        self.q = q_full  # [B, 24]
        self.link_rot = link_rot  # [B, L, 3, 3]
        self.link_pos = link_pos  # [B, L, 3]

    @property
    def batch_size(self) -> int:
        return int(self.link_rot.shape[0])

    @functools.cached_property
    def link_poses(self) -> torch.Tensor:
        """[B, L, 4, 4] link frames in the object frame, order ``model.link_names``."""
        B, L = self.link_rot.shape[:2]
        top = torch.cat((self.link_rot, self.link_pos[..., None]), dim=-1)
        bottom = torch.zeros(B, L, 1, 4, dtype=top.dtype, device=top.device)
        bottom[..., 3] = 1
        return torch.cat((top, bottom), dim=-2)

    def link_pose(self, name: str) -> torch.Tensor:
        """[B, 4, 4] pose of one link."""
        return self.link_poses[:, self.model.link_index(name)]

    @functools.cached_property
    def keypoints(self) -> torch.Tensor:
        """[B, 16, 3] palmar keypoint of each part, PARTS order."""
        return self.model._keypoints.points(self.link_rot, self.link_pos)

    @functools.cached_property
    def keypoint_normals(self) -> torch.Tensor:
        """[B, 16, 3] outward palmar unit normal at each keypoint."""
        return self.model._keypoints.normals(self.link_rot)

    @functools.cached_property
    def contact_points(self) -> torch.Tensor:
        """[B, C, 3] candidate contact points; part of each: ``model.contact_part``."""
        return self.model._contacts.points(self.link_rot, self.link_pos)

    @functools.cached_property
    def contact_normals(self) -> torch.Tensor:
        """[B, C, 3] outward unit normals at the contact candidates."""
        return self.model._contacts.normals(self.link_rot)

    @functools.cached_property
    def surface_points(self) -> torch.Tensor:
        """[B, S, 3] samples of the collision surface (``model.surface_link``/``surface_part``)."""
        return self.model._surface.points(self.link_rot, self.link_pos)

    @functools.cached_property
    def surface_normals(self) -> torch.Tensor:
        """[B, S, 3] outward unit normals at the surface samples."""
        return self.model._surface.normals(self.link_rot)

    @functools.cached_property
    def sphere_centers(self) -> torch.Tensor:
        """[B, K, 3] self-collision sphere centres (radii ``model.sphere_radii``)."""
        return self.model._spheres.points(self.link_rot, self.link_pos)

    def self_penetration(self) -> torch.Tensor:
        """[B] sum over ``model.self_collision_pairs`` of sphere overlap depth (metres)."""
        c = self.sphere_centers
        i, j = self.model.self_collision_pairs[:, 0], self.model.self_collision_pairs[:, 1]
        d = (c[:, i] - c[:, j]).norm(dim=-1)
        r = self.model.sphere_radii
        return torch.relu(r[i] + r[j] - d).sum(-1)


class HandModel:
    """The right Shadow Hand as a batched differentiable function ``(q, R, T) -> HandState``.

    Build it with :meth:`shadow` (the shipped description) or :meth:`from_urdf` (any
    Shadow-Hand-like URDF: kinematics from the file; parts, keypoints, surface samples and
    spheres from touchgrasp's own geometry on the links of the same names).
    """

    def __init__(
        self,
        description: HandDescription,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        wrist: bool = False,
        num_surface_points: int = DEFAULT_SURFACE_POINTS,
        contacts_per_part: int = 12,
        contacts_palm: int = 32,
        seed: int = 0,
        geometry: HandDescription | None = None,
        source: str = "hand description",
        visual_meshes: list[dict] | None = None,
        fk: str = "auto",
    ) -> None:
        if fk not in FK_BACKENDS:
            raise HandModelError(f"fk must be one of {', '.join(FK_BACKENDS)}, got {fk!r}")
        self.fk = fk
        self.description = description
        self.source = source
        self.chain = _build_chain(description, source)
        if wrist and not self.chain.has_wrist:
            raise HandModelError(f"{source}: wrist=True but the file has no joints WRJ2/WRJ1")
        self.wrist = bool(wrist)
        self.device = torch.device(device)
        self.dtype = dtype
        self.seed = int(seed)
        self.visual_meshes = list(visual_meshes or [])
        geom = geometry if geometry is not None else description
        self._primitives = [p for p in geo.link_primitives(geom) if p.link in self.chain.link_names]
        self._link_index = {n: i for i, n in enumerate(self.chain.link_names)}
        self.part_links = {
            part: tuple(lk for lk in links if lk in self._link_index) for part, links in geom.part_links.items()
        }
        self._build_points(geom, num_surface_points, contacts_per_part, contacts_palm)
        self._build_tensors()

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def shadow(cls, device="cpu", dtype=torch.float32, *, wrist: bool = False, **kw) -> "HandModel":
        """The shipped right Shadow Hand (touchgrasp's own description)."""
        return cls(SHADOW_HAND, device=device, dtype=dtype, wrist=wrist, source="touchgrasp Shadow Hand", **kw)

    @classmethod
    def from_urdf(cls, path, device="cpu", dtype=torch.float32, *, wrist: bool = False, **kw) -> "HandModel":
        """A model from any Shadow-Hand-like URDF (joint and link names as the real hand,
        optionally with a common prefix such as ``rh_``). Its mesh visuals are kept in
        ``model.visual_meshes`` for viewers."""
        from touchgrasp.hand.urdf import read_urdf

        desc, visuals = read_urdf(path)
        return cls(desc, device=device, dtype=dtype, wrist=wrist, geometry=SHADOW_HAND, source=str(path),
                   visual_meshes=visuals, **kw)  # fmt: skip

    def to(self, device=None, dtype=None) -> "HandModel":
        """A copy on another device/dtype (geometry is not recomputed)."""
        new = object.__new__(HandModel)
        new.__dict__.update(self.__dict__)
        new.device = torch.device(device) if device is not None else self.device
        new.dtype = dtype or self.dtype
        new._build_tensors()
        return new

    def _build_points(self, geom, num_surface, per_part, palm_count) -> None:
        # sampling takes ~1 s; models of the same description and settings share the result
        key = (id(geom), self.chain.link_names, self.chain.parent.tobytes(), self.chain.origin.tobytes(),
               num_surface, per_part, palm_count, self.seed)  # fmt: skip
        cached = _POINTS_CACHE.get(key)
        if cached is not None and cached[0] is geom:
            self.__dict__.update(cached[1])
            return
        before = set(self.__dict__)
        self._build_points_uncached(geom, num_surface, per_part, palm_count)
        _POINTS_CACHE[key] = (geom, {k: v for k, v in self.__dict__.items() if k not in before})

    def _build_points_uncached(self, geom, num_surface, per_part, palm_count) -> None:
        rng = np.random.default_rng(self.seed)
        L = len(self.chain.link_names)
        part_of_link = np.full(L, -1, dtype=np.int64)
        for k, part in enumerate(PARTS):
            for lk in self.part_links.get(part, ()):
                part_of_link[self._link_index[lk]] = k
        self._part_of_link = part_of_link
        prims_by_link: dict[int, list] = {}
        for p in self._primitives:
            prims_by_link.setdefault(self._link_index[p.link], []).append(p)
        self._prims_by_link = prims_by_link

        # keypoints, PARTS order
        kp = {k.part: k for k in geom.keypoints}
        missing = [p for p in PARTS if p not in kp or kp[p].link not in self._link_index]
        if missing:
            raise HandModelError(f"{self.source}: no keypoint link for parts {', '.join(missing)}")
        kl = np.array([self._link_index[kp[p].link] for p in PARTS])
        self.keypoint_link_np = kl
        kpts = np.array([kp[p].xyz for p in PARTS], dtype=np.float64)
        knrm = np.array([kp[p].normal for p in PARTS], dtype=np.float64)
        self._keypoints_np = _LinkPoints(kl, kpts, knrm, 1)

        # surface samples: area-proportional over links, counts in multiples of a chunk
        surf_links = [i for i in sorted(prims_by_link) if self.chain.link_names[i] not in NO_SELF_COLLISION_LINKS]
        areas = np.array([sum(geo.primitive_area(p.kind, p.size) for p in prims_by_link[i]) for i in surf_links])
        chunk = next((c for c in (16, 8, 4, 2) if num_surface % c == 0 and num_surface // c >= len(surf_links)), 1)
        counts = _apportion(num_surface // chunk, areas) * chunk
        links, pts, nrms = [], [], []
        for i, c in zip(surf_links, counts):
            p, n = geo.sample_link_surface(prims_by_link[i], int(c), rng)
            links.append(np.full(len(p), i))
            pts.append(p)
            nrms.append(n)
        self.surface_link_np = np.concatenate(links)
        self._surface_np = _LinkPoints(self.surface_link_np, np.concatenate(pts), np.concatenate(nrms), chunk)

        # contact candidates: evenly spread over the palmar-facing surface of each part
        clinks, cpts, cnrms, cpart = [], [], [], []
        for k, part in enumerate(PARTS):
            lks = [self._link_index[lk] for lk in self.part_links[part] if self._link_index[lk] in prims_by_link]
            cand_p, cand_n, cand_l = [], [], []
            for i in lks:
                p, n = geo.sample_link_surface(prims_by_link[i], 400, rng, oversample=8)
                distal = part.endswith("_distal")
                palmar = (-n[:, 1] >= 0.25) | (distal & (n[:, 2] >= 0.7))
                cand_p.append(p[palmar])
                cand_n.append(n[palmar])
                cand_l.append(np.full(int(palmar.sum()), i))
            p, n, lk = np.concatenate(cand_p), np.concatenate(cand_n), np.concatenate(cand_l)
            want = palm_count if part == "palm" else per_part
            # start from the sample nearest the keypoint so the keypoint's area is covered first
            kpi = PARTS.index(part)
            start = int(np.argmin(np.linalg.norm(p - kpts[kpi], axis=1) + 1e3 * (lk != kl[kpi])))
            idx = geo.farthest_point_indices(p, want, start)
            idx = idx[np.argsort(lk[idx], kind="stable")]
            clinks.append(lk[idx])
            cpts.append(p[idx])
            cnrms.append(n[idx])
            cpart.append(np.full(len(idx), k))
        # part by part (PARTS order), sorted by link inside a part
        cl, cp, cn, cpa = map(np.concatenate, (clinks, cpts, cnrms, cpart))
        self.contact_link_np = cl
        self.contact_part_np = cpa
        self._contacts_np = _LinkPoints(cl, cp, cn, 4)

        # self-collision spheres
        slinks, scent, srad = [], [], []
        for i in sorted(prims_by_link):
            if self.chain.link_names[i] in NO_SELF_COLLISION_LINKS:
                continue
            for p in prims_by_link[i]:
                c, r = geo.primitive_spheres(p)
                slinks.append(np.full(len(c), i))
                scent.append(c)
                srad.append(r)
        self.sphere_link_np = np.concatenate(slinks)
        self._sphere_centres_np = np.concatenate(scent)
        self.sphere_radii_np = np.concatenate(srad)
        self._spheres_np = _LinkPoints(self.sphere_link_np, self._sphere_centres_np, None, 1)
        self.self_collision_pairs_np = self._collision_pairs(geom)

    def _collision_pairs(self, geom: HandDescription) -> np.ndarray:
        """Sphere pairs on links that may touch each other: not the pairs of
        geometry.excluded_link_pairs (neighbours, and links built touching), nor link pairs
        whose spheres already overlap at q = 0."""
        excluded = {
            (self._link_index[a], self._link_index[b])
            for a, b in geo.excluded_link_pairs(geom)
            if a in self._link_index and b in self._link_index
        }
        excluded |= {(b, a) for a, b in excluded}
        link = self.sphere_link_np
        ii, jj = np.triu_indices(len(link), k=1)
        li, lj = link[ii], link[jj]
        keep = (li != lj) & np.array([(a, b) not in excluded for a, b in zip(li, lj)])
        # at q = 0, exclude link pairs whose spheres already overlap (they are built that way)
        rot, pos = self._forward_np_zero()
        c = np.einsum("kij,kj->ki", rot[link], self._sphere_centres_np) + pos[link]
        d = np.linalg.norm(c[ii] - c[jj], axis=1)
        touching = d < self.sphere_radii_np[ii] + self.sphere_radii_np[jj]
        bad = {(a, b) for a, b in zip(li[keep & touching], lj[keep & touching])}
        keep &= np.array([(a, b) not in bad for a, b in zip(li, lj)])
        return np.stack((ii[keep], jj[keep]), 1).astype(np.int64)

    def _forward_np_zero(self):
        L = len(self.chain.link_names)
        poses = np.zeros((L, 4, 4))
        poses[0] = np.linalg.inv(self.chain.base_at_zero)
        for i in range(1, L):
            poses[i] = poses[self.chain.parent[i]] @ self.chain.origin[i]
        return poses[:, :3, :3], poses[:, :3, 3]

    def _build_tensors(self) -> None:
        dev, dt = self.device, self.dtype
        ch = self.chain
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt, device=dev)  # noqa: E731
        # local rotation of link l at angle a: A + sin(a) Bm + (1 - cos(a)) Cm, where
        # A = origin rotation and Bm, Cm = A K, A K^2 (Rodrigues with K = [axis]x)
        A = ch.origin[:, :3, :3]
        K = np.zeros((len(A), 3, 3))
        ax = ch.axis
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -ax[:, 2], ax[:, 1], -ax[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = ax[:, 2], -ax[:, 1], ax[:, 0]
        self._A, self._Bm, self._Cm = t(A[1:]), t((A @ K)[1:]), t((A @ K @ K)[1:])
        self._origin_t = t(ch.origin[1:, :3, 3])
        # fixed joints read a constant zero column appended to q
        self._joint_col = torch.as_tensor(np.where(ch.joint[1:] >= 0, ch.joint[1:], 24), device=dev)
        # per tree level: (start, end) of its links and their parents' offsets in the level above
        self._levels = [
            (s1, e1, torch.as_tensor(ch.parent[s1:e1] - s0, device=dev), torch.as_tensor(ch.parent[s1:e1], device=dev))
            for (s0, _), (s1, e1) in zip(ch.levels[:-1], ch.levels[1:])
        ]
        root = np.linalg.inv(ch.base_at_zero)
        self._root_R, self._root_t = t(root[:3, :3]), t(root[:3, 3])
        # Leading tree levels without finger joints (forearm, wrist, palm): with the wrist at 0
        # their poses are constants in the base frame, so a 22-joint call starts below them.
        n_pre = 1
        while n_pre < len(ch.levels) and all(
            JOINT_NAMES[k] in JOINT_NAMES[:2] for k in ch.joint[slice(*ch.levels[n_pre])] if k >= 0
        ):
            n_pre += 1
        self._n_prefix_levels = n_pre
        self._prefix_end = ch.levels[n_pre - 1][1]
        zero_rot, zero_pos = self._forward_np_zero()
        self._prefix_R, self._prefix_t = t(zero_rot[: self._prefix_end]), t(zero_pos[: self._prefix_end])
        self._full_lower, self._full_upper = t(ch.lower), t(ch.upper)
        cols = list(range(24)) if self.wrist else list(range(2, 24))
        self._cols = torch.as_tensor(cols, device=dev)
        self.lower, self.upper = self._full_lower[self._cols], self._full_upper[self._cols]
        self._keypoints = self._keypoints_np.to(dev, dt)
        self._surface = self._surface_np.to(dev, dt)
        self._contacts = self._contacts_np.to(dev, dt)
        self._spheres = self._spheres_np.to(dev, dt)
        self.surface_link = torch.as_tensor(self.surface_link_np, device=dev)
        self.surface_part = torch.as_tensor(self._part_of_link[self.surface_link_np], device=dev)
        self.contact_part = torch.as_tensor(self.contact_part_np, device=dev)
        self.contact_link = torch.as_tensor(self.contact_link_np, device=dev)
        self.keypoint_link = torch.as_tensor(self.keypoint_link_np, device=dev)
        self.sphere_link = torch.as_tensor(self.sphere_link_np, device=dev)
        self.sphere_radii = t(self.sphere_radii_np)
        self.self_collision_pairs = torch.as_tensor(self.self_collision_pairs_np, device=dev)

    # -- names and sizes -------------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        """The model's joint vector: 22 finger joints, or all 24 when built with wrist=True."""
        return list(JOINT_NAMES if self.wrist else FINGER_JOINT_NAMES)

    @property
    def num_joints(self) -> int:
        return 24 if self.wrist else 22

    @property
    def link_names(self) -> list[str]:
        return list(self.chain.link_names)

    @property
    def num_links(self) -> int:
        return len(self.chain.link_names)

    def link_index(self, name: str) -> int:
        try:
            return self._link_index[name]
        except KeyError:
            raise HandModelError(f"{self.source}: no link {name!r}; links: {', '.join(self.link_names)}") from None

    @property
    def parts(self) -> tuple[str, ...]:
        return PARTS

    @property
    def num_surface_points(self) -> int:
        return int(self.surface_link.shape[0])

    @property
    def num_contacts(self) -> int:
        return int(self.contact_part.shape[0])

    def part_candidate_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """([16, M] int64 contact-candidate indices per part in code order, padded by repeating
        the part's first one so that a minimum over a row is unchanged; [16] bool, whether the
        part has any candidate), on the model's device: ``contact_points[:, table]`` gathers
        [B, 16, M] points, one row per part."""
        part = self.contact_part.cpu().numpy()
        per = [np.flatnonzero(part == j) for j in range(len(PARTS))]
        table = np.zeros((len(PARTS), max(1, max(len(x) for x in per))), dtype=np.int64)
        for j, x in enumerate(per):
            if len(x):
                table[j] = np.concatenate([x, np.full(table.shape[1] - len(x), x[0])])
        dev = self.contact_part.device
        return torch.as_tensor(table, device=dev), torch.tensor([len(x) > 0 for x in per], device=dev)

    @property
    def num_spheres(self) -> int:
        return int(self.sphere_radii.shape[0])

    @property
    def reduced_joint_names(self) -> list[str]:
        """Joint order of the coupled (reduced) vector: the model's joints without FFJ1, MFJ1,
        RFJ1, LFJ1 (18 or 20 entries)."""
        followers = {f for f, _ in COUPLED_JOINTS}
        return [n for n in self.joint_names if n not in followers]

    # -- joint vectors ---------------------------------------------------------------------------
    def to_full(self, q: torch.Tensor) -> torch.Tensor:
        """[B, 22] or [B, 24] -> [B, 24] (wrist 0 where not given)."""
        q = self._as_batch(q)
        if q.shape[-1] == 24:
            return q
        if q.shape[-1] == 22:
            return torch.cat((q.new_zeros(q.shape[:-1] + (2,)), q), dim=-1)
        raise HandModelError(f"a joint vector has 22 or 24 columns ({', '.join(JOINT_NAMES)}), found {tuple(q.shape)}")

    def expand_coupled(self, q_reduced: torch.Tensor) -> torch.Tensor:
        """Reduced [B, 18 or 20] (``reduced_joint_names`` of a 22/24 model) -> [B, 22 or 24]
        in the order of FINGER_JOINT_NAMES / JOINT_NAMES, with each J1 = its J2."""
        q_reduced = self._as_batch(q_reduced)
        n = q_reduced.shape[-1]
        if n not in (18, 20):
            raise HandModelError(f"a coupled joint vector has 18 or 20 columns, found {tuple(q_reduced.shape)}")
        names = list(JOINT_NAMES if n == 20 else FINGER_JOINT_NAMES)
        followers = dict(COUPLED_JOINTS)
        reduced = [m for m in names if m not in followers]
        cols = [reduced.index(followers.get(m, m)) for m in names]
        return q_reduced[..., torch.as_tensor(cols, device=q_reduced.device)]

    def reduce_coupled(self, q: torch.Tensor) -> torch.Tensor:
        """[B, 22 or 24] -> [B, 18 or 20]: drop the J1 columns (J2 is kept)."""
        q = self._as_batch(q)
        names = list(JOINT_NAMES if q.shape[-1] == 24 else FINGER_JOINT_NAMES)
        if q.shape[-1] not in (22, 24):
            raise HandModelError(f"a joint vector has 22 or 24 columns, found {tuple(q.shape)}")
        followers = {f for f, _ in COUPLED_JOINTS}
        cols = [i for i, m in enumerate(names) if m not in followers]
        return q[..., torch.as_tensor(cols, device=q.device)]

    def limits(self, num_joints: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(lower, upper) for a 22 or 24 joint vector (default: the model's)."""
        n = num_joints or self.num_joints
        if n == 24:
            return self._full_lower, self._full_upper
        if n == 22:
            return self._full_lower[2:], self._full_upper[2:]
        raise HandModelError(f"a joint vector has 22 or 24 columns, found {n}")

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """q clamped into the joint limits (22 or 24 columns; differentiable inside)."""
        lo, hi = self.limits(q.shape[-1])
        return torch.maximum(torch.minimum(q, hi), lo)

    def limit_violation(self, q: torch.Tensor) -> torch.Tensor:
        """[B]: sum over joints of how far (radians) q lies outside its limits."""
        lo, hi = self.limits(q.shape[-1])
        return (torch.relu(lo - q) + torch.relu(q - hi)).sum(-1)

    def named_pose(self, name: str) -> torch.Tensor:
        """A named pose (``touchgrasp.hand.poses.POSE_NAMES``) as q [num_joints]."""
        try:
            table = NAMED_POSES[name]
        except KeyError:
            raise HandModelError(f"unknown hand pose {name!r}; poses: {', '.join(POSE_NAMES)}") from None
        q = torch.tensor([table.get(n, 0.0) for n in self.joint_names], dtype=self.dtype, device=self.device)
        return self.clamp(q)

    @property
    def named_pose_names(self) -> tuple[str, ...]:
        return POSE_NAMES

    def random_q(self, n: int, seed: int = 0) -> torch.Tensor:
        """n joint vectors uniform within the limits [n, num_joints]."""
        g = torch.Generator().manual_seed(seed)
        u = torch.rand(n, self.num_joints, generator=g, dtype=torch.float64)
        lo, hi = self.lower.double().cpu(), self.upper.double().cpu()
        return (lo + u * (hi - lo)).to(self.device, self.dtype)

    # -- kinematics ------------------------------------------------------------------------------
    def forward(self, q: torch.Tensor, R: torch.Tensor | None = None, T: torch.Tensor | None = None) -> HandState:
        """Pose the hand. q [B, 22|24]; R [B, 3, 3] or [B, 6] and T [B, 3] (default: identity,
        zero, i.e. outputs in the palm frame). Batch size 1 in R/T broadcasts."""
        q_full = self.to_full(q).to(self.dtype)
        B = q_full.shape[0]
        if R is None:
            R = torch.eye(3, dtype=self.dtype, device=self.device).expand(B, 3, 3)
        R = as_matrix(self._as_batch(R, 2 if R.shape[-1] == 3 else 1))
        T = torch.zeros(B, 3, dtype=self.dtype, device=self.device) if T is None else self._as_batch(T)
        if T.shape[-1] != 3:
            raise HandModelError(f"T is [B, 3], found {tuple(T.shape)}")
        for name, x in (("R", R), ("T", T)):
            if x.shape[0] not in (1, B):
                raise HandModelError(f"{name} has batch size {x.shape[0]}, q has {B} (give {B} or 1 to broadcast)")
        if R.shape[0] != B:
            R = R.expand(B, 3, 3)
        if T.shape[0] != B:
            T = T.expand(B, 3)
        wrist_zero = q.shape[-1] == 22
        if self._warp_fk_here():
            rot, pos = self._kinematic_tree().forward(q_full, R, T)
        elif torch.is_grad_enabled() and (q_full.requires_grad or R.requires_grad or T.requires_grad):
            rot, pos = _TreeFK.apply(q_full, R, T, self, wrist_zero)
        else:
            rot, pos = _tree_fk(self, q_full, R, T, wrist_zero)[:2]
        return HandState(self, q_full, rot, pos)

    __call__ = forward

    def _warp_fk_here(self) -> bool:
        # "auto": the one-launch Warp FK in float32 (the torch sweep needs several kernels per
        # tree level and pass: 2-6x slower on the CPU in bench/fk.py, launch-bound on GPUs); the
        # torch FK in float64 (the Warp kernel computes in float32).
        if self.fk == "auto":
            return self.dtype == torch.float32
        return self.fk == "warp"

    def _kinematic_tree(self):
        tree = self.__dict__.get("_tree")
        if tree is None:
            from touchgrasp.kernels.fk import KinematicTree

            ch = self.chain
            tree = KinematicTree(ch.parent, ch.joint, ch.origin, ch.axis, np.linalg.inv(ch.base_at_zero))
            self._tree = tree
        return tree

    def _as_batch(self, x: torch.Tensor, event_dims: int = 1) -> torch.Tensor:
        x = torch.as_tensor(x, device=self.device)
        if x.dtype != self.dtype:
            x = x.to(self.dtype)
        return x if x.ndim > event_dims else x.unsqueeze(0)

    # -- geometry for simulators, exporters and viewers -----------------------------------------
    def collision_geometry(self) -> list[geo.LinkPrimitive]:
        """Per-link collision primitives (kind, size, 4x4 transform in the link frame)."""
        return list(self._primitives)

    def link_meshes(self) -> dict[str, "object"]:
        """link name -> trimesh.Trimesh of its collision primitives, in the link frame."""
        import trimesh

        out: dict[str, list] = {}
        for p in self._primitives:
            out.setdefault(p.link, []).append(geo.primitive_trimesh(p))
        return {k: trimesh.util.concatenate(v) for k, v in out.items()}

    def hand_mesh(self, q, R=None, T=None, index: int = 0):
        """One trimesh.Trimesh of the posed hand's collision geometry (batch element ``index``)."""
        import trimesh

        st = self.forward(q, R, T)
        poses = st.link_poses[index].detach().double().cpu().numpy()
        meshes = []
        for name, mesh in self.link_meshes().items():
            m = mesh.copy()
            m.apply_transform(poses[self.link_index(name)])
            meshes.append(m)
        return trimesh.util.concatenate(meshes)

    def __repr__(self) -> str:
        return (
            f"HandModel({self.source!r}, joints={self.num_joints}, links={self.num_links}, "
            f"surface={self.num_surface_points}, contacts={self.num_contacts}, spheres={self.num_spheres}, "
            f"device={self.device}, dtype={self.dtype})"
        )


def _tree_fk(model: HandModel, q_full, R, T, wrist_zero: bool = False):
    """Link rotations [B, L, 3, 3] and positions [B, L, 3], level by level; also what the
    backward pass needs: the joint angle of every non-root link [B, L-1] and the local joint
    rotations [B, L-1, 3, 3]. ``wrist_zero``: the wrist joints are 0, so the leading levels
    are constants in the base frame."""
    B, L = q_full.shape[0], model.num_links
    # fixed joints read a constant zero column appended to q
    ang = torch.cat((q_full, q_full.new_zeros(B, 1)), dim=-1).index_select(1, model._joint_col)
    s, c1 = torch.sin(ang)[..., None, None], (1 - torch.cos(ang))[..., None, None]
    local = model._A + s * model._Bm + c1 * model._Cm
    rot = ang.new_empty(B, L, 3, 3)
    pos = ang.new_empty(B, L, 3)
    for s1, e1, _, par in _levels_below(model, wrist_zero, rot, pos, R, T):
        pR = rot.index_select(1, par)
        rot[:, s1:e1] = _mm(pR, local[:, s1 - 1 : e1 - 1])
        pos[:, s1:e1] = (pR * model._origin_t[s1 - 1 : e1 - 1, None, :]).sum(-1) + pos.index_select(1, par)
    return rot, pos, ang, local


def _levels_below(model: HandModel, wrist_zero: bool, rot, pos, R, T):
    """Fill the poses of the leading levels from (R, T) (the base at zero wrist); return the
    levels still to compute."""
    if wrist_zero:
        n = model._prefix_end
        rot[:, :n] = torch.matmul(R[:, None], model._prefix_R)
        pos[:, :n] = torch.matmul(R[:, None], model._prefix_t[..., None])[..., 0] + T[:, None]
        return model._levels[model._n_prefix_levels - 1 :]
    rot[:, 0] = torch.matmul(R, model._root_R)
    pos[:, 0] = torch.matmul(R, model._root_t) + T
    return model._levels


class _TreeFK(torch.autograd.Function):
    """Tree FK with a hand-written backward: the reverse sweep, level by level from the tips,
    of R_c = R_p A_c(q), t_c = R_p o_c + t_p. Far fewer kernels than autograd's replay of the
    forward (which matters for small batches and for GPU launch counts). First order only."""

    @staticmethod
    def forward(ctx, q_full, R, T, model, wrist_zero):
        with torch.no_grad():
            rot, pos, ang, local = _tree_fk(model, q_full, R, T, wrist_zero)
        ctx.model, ctx.wrist_zero = model, wrist_zero
        ctx.save_for_backward(ang, rot, local)
        return rot, pos

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_rot, g_pos):
        ang, rot, local = ctx.saved_tensors
        model = ctx.model
        g_rot = torch.zeros_like(rot) if g_rot is None else g_rot.clone()
        g_pos = torch.zeros_like(rot[..., 0]) if g_pos is None else g_pos.clone()
        g_local = torch.zeros_like(local)
        levels = model._levels[model._n_prefix_levels - 1 :] if ctx.wrist_zero else model._levels
        for s1, e1, _, par in reversed(levels):
            gR, gt = g_rot[:, s1:e1], g_pos[:, s1:e1].clone()  # gt is added into g_pos below
            pR = rot.index_select(1, par)
            g_local[:, s1 - 1 : e1 - 1] = _mm(pR.transpose(-1, -2), gR)
            o = model._origin_t[s1 - 1 : e1 - 1]
            g_parent = _mm(gR, local[:, s1 - 1 : e1 - 1].transpose(-1, -2)) + gt[..., :, None] * o[:, None, :]
            g_rot.index_add_(1, par, g_parent)
            g_pos.index_add_(1, par, gt)
        g_q = g_R = g_T = None
        if ctx.needs_input_grad[0]:
            s, c = torch.sin(ang)[..., None, None], torch.cos(ang)[..., None, None]
            # d local / d angle = cos(a) AK + sin(a) AK^2
            g_ang = (g_local * (c * model._Bm + s * model._Cm)).sum((-1, -2))
            B = ang.shape[0]
            g_q = ang.new_zeros(B, 25).index_add_(1, model._joint_col, g_ang)[:, :24]
        if ctx.wrist_zero:
            n = model._prefix_end
            # rot_k = R P_k, pos_k = R p_k + T for the leading links k
            g_R = (torch.matmul(g_rot[:, :n], model._prefix_R.transpose(-1, -2))
                   + g_pos[:, :n, :, None] * model._prefix_t[None, :, None, :]).sum(1)  # fmt: skip
            g_T = g_pos[:, :n].sum(1)
        else:
            # root_R = R A0, root_t = R t0 + T
            g_R = torch.matmul(g_rot[:, 0], model._root_R.T) + g_pos[:, 0, :, None] * model._root_t[None, None, :]
            g_T = g_pos[:, 0]
        return g_q, (g_R if ctx.needs_input_grad[1] else None), (g_T if ctx.needs_input_grad[2] else None), None, None


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for stacks of 3x3 matrices. On the GPU as one broadcast multiply and one sum:
    batched GEMM kernels handle hundreds of thousands of 3x3 products poorly there (likely
    most of the FK time measured at B = 65,536 on an H100). On the CPU the batched GEMM is
    2-3x faster."""
    if a.device.type == "cpu":
        return torch.matmul(a, b)
    return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)


def _apportion(total: int, weights: np.ndarray) -> np.ndarray:
    """Split ``total`` into integers >= 1 proportional to weights (largest remainder)."""
    n = len(weights)
    if total < n:
        raise HandModelError(f"need at least {n} surface points (one chunk per link), asked {total}")
    share = weights / weights.sum() * (total - n)
    base = np.floor(share).astype(int)
    rest = total - n - base.sum()
    base[np.argsort(-(share - base))[:rest]] += 1
    return base + 1
