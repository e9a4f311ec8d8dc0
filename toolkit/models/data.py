"""Training data for the networks: point clouds with per-point codes, full or as a camera sees them.

Per object, banks are built once (seeded): a dense surface sample (full observation) and
``partial_views`` single-view clouds rendered with open3d's ``RaycastingScene`` from random
viewpoints around the object, normals estimated with open3d and oriented to the camera (partial
observation). Each item then draws ``num_points`` points from a bank, rotates the cloud by a
random angle about gravity (Z) and adds jitter. An item is a deterministic function of
(seed, epoch, index), so a resumed run sees the same batches as an uninterrupted one.

When an epoch holds another number of samples than there are items (``samples_per_epoch``), the
epochs walk on through the items, each pass over all of them in its own seeded order
(``CloudDataset.item_of``): every item is drawn equally often across epochs. (Indices taken
modulo the item count instead would draw only the first ``samples_per_epoch`` items, ever.)

Every item also carries what maps it back to the annotation (``item_index``, ``object_index``,
``rotation_z``, ``centre``): the losses measure distances on the exact mesh of the whole object,
so a partial observation is still trained against the object, not against what the camera saw.
"""
from __future__ import annotations

import functools

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from touchgrasp.codes import NUM_BITS, touch_bits_matrix
from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.dataset.categories import CATEGORIES
from touchgrasp.errors import TouchgraspError

# Surface samples kept per object for the full observation, drawn from for every item.
_BANK_FACTOR = 4


class DataError(TouchgraspError, ValueError):
    """Training data that cannot be built (no objects, no coded areas, missing split)."""


def code_bits(codes: np.ndarray) -> np.ndarray:
    """[...] 20-bit integer codes -> [..., 20] uint8 bits in text order (touch then intention)."""
    codes = np.asarray(codes, dtype=np.int64)
    shifts = NUM_BITS - 1 - np.arange(NUM_BITS, dtype=np.int64)
    return ((codes[..., None] >> shifts) & 1).astype(np.uint8)


def sample_surface(ann: ObjectAnnotation, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n area-weighted surface samples: points [n,3], normals [n,3] (face normals), face ids [n]."""
    v, f = ann.vertices, ann.faces
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if area.sum() <= 0:
        raise DataError(f"object {ann.name!r}: mesh has zero surface area")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    pts = (tri[face] * w[:, :, None]).sum(1)
    nrm = cross[face] / np.maximum(np.linalg.norm(cross[face], axis=1, keepdims=True), 1e-20)
    return pts, nrm, face


def render_partial(ann: ObjectAnnotation, centre: np.ndarray, seed: int, resolution: int = 160):
    """One depth-camera view from a random viewpoint: points [M,3], normals [M,3], face ids [M].

    The camera looks at the object centre from 2.5 object radii, elevation -20°..70°; normals
    are estimated from the points alone (as a robot would) and oriented towards the camera.
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    radius = float(np.linalg.norm(ann.vertices - centre, axis=1).max())
    az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(-20, 70))
    eye = centre + 2.5 * radius * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(ann.vertices.astype(np.float32)), o3d.core.Tensor(ann.faces.astype(np.uint32))
    )
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        fov_deg=50.0, center=centre.tolist(), eye=eye.tolist(), up=[0.0, 0.0, 1.0],
        width_px=resolution, height_px=resolution,
    )
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().reshape(-1)
    ok = np.isfinite(t)
    r = rays.numpy().reshape(-1, 6)[ok]
    pts = r[:, :3] + r[:, 3:] * t[ok, None]
    face = hit["primitive_ids"].numpy().reshape(-1)[ok].astype(np.int64)
    if len(pts) < 16:
        raise DataError(f"object {ann.name!r}: a rendered view saw only {len(pts)} points")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1 * radius, max_nn=30))
    pcd.orient_normals_towards_camera_location(eye)
    return pts, np.asarray(pcd.normals), face


@dataclass
class ObjectBank:
    name: str
    annotation: ObjectAnnotation
    category: int
    centre: np.ndarray  # [3] subtracted from every cloud: object-centred, scale kept
    full: tuple  # (points, normals, face ids)
    views: list  # [(points, normals, face ids)] partial observations
    task_codes: dict  # task -> [F] int64 face codes
    task_areas: dict  # task -> [F] int64 area-class ids (vocabulary of the dataset)


def _usable_tasks(ann: ObjectAnnotation) -> list[str]:
    return [t for t, task in ann.tasks.items() if any(not a.code.is_empty for a in task.areas)]


class CloudDataset(Dataset):
    """(object, task) items; see the module docstring. ``observation``: full | partial | mixed."""

    def __init__(
        self,
        annotations: list[ObjectAnnotation],
        num_points: int = 2048,
        observation: str = "full",
        partial_views: int = 8,
        rotate_z: bool = True,
        jitter: float = 0.002,
        seed: int = 0,
        samples_per_epoch: int = 0,
        area_vocab: list[str] | None = None,
        views: dict | None = None,
    ):
        if not annotations:
            raise DataError("no objects to train or evaluate on")
        if observation not in ("full", "partial", "mixed"):
            raise DataError(f"observation must be full, partial or mixed, found {observation!r}")
        self.num_points, self.observation = int(num_points), observation
        self.rotate_z, self.jitter, self.seed = bool(rotate_z), float(jitter), int(seed)
        self.epoch = 0
        names = sorted({a.name for ann in annotations for t in ann.tasks.values() for a in t.areas if not a.code.is_empty})
        self.area_vocab = list(area_vocab) if area_vocab is not None else ["none", *names]
        vocab_index = {n: i for i, n in enumerate(self.area_vocab)}
        self.banks: list[ObjectBank] = []
        self.items: list[tuple[int, str]] = []
        for oi, ann in enumerate(annotations):
            tasks = _usable_tasks(ann)
            if not tasks:
                continue
            centre = 0.5 * (ann.vertices.min(0) + ann.vertices.max(0))
            oseed = self.seed * 1_000_003 + oi
            full = sample_surface(ann, _BANK_FACTOR * self.num_points, oseed)
            obj_views = []
            if observation != "full":
                if views is not None and ann.name in views:
                    # pre-rendered (a cloud bundle): the machine need not have open3d
                    obj_views = list(views[ann.name])[: int(partial_views)]
                else:
                    obj_views = [render_partial(ann, centre, oseed * 97 + v) for v in range(int(partial_views))]
            codes, areas = {}, {}
            for t in tasks:
                task = ann.tasks[t]
                codes[t] = ann.face_codes(t)
                ids = np.array(
                    [0 if a.code.is_empty else vocab_index.get(a.name, 0) for a in task.areas], dtype=np.int64
                )
                areas[t] = ids[task.face_area(ann.num_faces)]
            cat = CATEGORIES.index(ann.category) if ann.category in CATEGORIES else 0
            self.banks.append(ObjectBank(ann.name, ann, cat, centre, full, obj_views, codes, areas))
            bi = len(self.banks) - 1
            self.items.extend((bi, t) for t in tasks)
        if not self.items:
            raise DataError("none of the objects has a task with a coded (functional) area")
        self.samples_per_epoch = int(samples_per_epoch) or len(self.items)
        self._order: tuple[int, np.ndarray | None] = (-1, None)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.samples_per_epoch

    def item_of(self, i: int) -> int:
        """The item that sample ``i`` of the current epoch draws. With one sample per item an epoch
        (evaluation; the sampler shuffles) it is item ``i``. Otherwise sample ``i`` of epoch ``e``
        is step ``e * samples_per_epoch + i`` of a walk through passes over all items, each pass
        in an order seeded by (seed, pass)."""
        n = len(self.items)
        if self.samples_per_epoch == n:
            return int(i) % n
        step = self.epoch * self.samples_per_epoch + int(i) % self.samples_per_epoch
        return int(self._pass_order(step // n)[step % n])

    def _pass_order(self, p: int) -> np.ndarray:
        if self._order[0] != p:  # the latest pass kept; another is a permutation of n away (microseconds)
            self._order = (p, np.random.default_rng([self.seed, p, 0x1A5]).permutation(len(self.items)))
        return self._order[1]

    def _draw(self, bank_cloud, n, rng):
        pts, nrm, face = bank_cloud
        idx = rng.choice(len(pts), size=n, replace=len(pts) < n)
        return pts[idx], nrm[idx], face[idx]

    def __getitem__(self, i: int) -> dict:
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        item = self.item_of(i)
        bi, task = self.items[item]
        bank = self.banks[bi]
        use_partial = self.observation == "partial" or (self.observation == "mixed" and rng.random() < 0.5)
        src = bank.views[rng.integers(len(bank.views))] if use_partial else bank.full
        pts, nrm, face = self._draw(src, self.num_points, rng)
        angle = rng.uniform(0, 2 * math.pi) if self.rotate_z else 0.0
        c, s = math.cos(angle), math.sin(angle)
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        pts = (pts - bank.centre) @ Rz.T
        nrm = nrm @ Rz.T
        if self.jitter > 0:
            pts = pts + rng.normal(scale=self.jitter, size=pts.shape)
        codes = bank.task_codes[task][face]
        task_code = int(np.bitwise_or.reduce(np.unique(bank.task_codes[task])))
        return {
            "points": torch.from_numpy(pts.astype(np.float32)),
            "normals": torch.from_numpy(nrm.astype(np.float32)),
            "touch": torch.from_numpy(touch_bits_matrix(codes).astype(np.float32)),
            "codes": torch.from_numpy(code_bits(codes).astype(np.float32)),
            "area": torch.from_numpy(bank.task_areas[task][face]),
            "task_code": torch.tensor(task_code, dtype=torch.int64),
            "category": torch.tensor(bank.category, dtype=torch.int64),
            "object_index": torch.tensor(bi, dtype=torch.int64),
            "item_index": torch.tensor(item, dtype=torch.int64),
            "rotation_z": torch.from_numpy(Rz.astype(np.float32)),
            "centre": torch.from_numpy(bank.centre.astype(np.float32)),
        }

    def describe(self, i: int) -> tuple[str, str]:
        bi, task = self.items[self.item_of(i)]
        return self.banks[bi].name, task


# ---------------------------------------------------------------------------------------------
# where the objects come from


def _bundled_root() -> Path:
    import touchgrasp.annotations as pkg

    return Path(pkg.__file__).resolve().parent


def annotation_file(source, name: str) -> str:
    """The annotation file (absolute path) of object ``name`` in a data source: ``bundled``, a
    folder of annotation USD files, or a cloud bundle (.npz), which names the source it was
    built from. "" when none is found (a grasp set then needs ``touchgrasp evaluate --objects``).
    Files are matched by stem, as load_objects names them."""
    return _annotation_files(str(source)).get(name, "")


@functools.lru_cache(maxsize=8)
def _annotation_files(src: str) -> dict[str, str]:
    if src.endswith(".npz"):
        try:
            with np.load(src, allow_pickle=False) as z:
                src = str(z["source"])
        except Exception:  # no such bundle, or not ours: nothing to point at
            return {}
    root = _bundled_root() if src == "bundled" else Path(src)
    if not root.is_dir():
        return {}
    from touchgrasp import dataset

    return {p.stem: str(p.resolve()) for p in dataset.find_annotations(root)}


def _split_file(root: Path) -> Path | None:
    for cand in (root / "split.json", root / "data" / "split.json"):
        if cand.is_file():
            return cand
    return None


def load_objects(source: str = "bundled", split: str = "train", max_objects: int = 0) -> list[ObjectAnnotation]:
    """Annotations of one split: ``source`` is ``bundled`` or a folder of annotation USD files.

    The folder's ``split.json`` (touchgrasp.dataset.split format) chooses the objects; split
    ``all`` takes every file. A folder without a split file only has ``all`` (and ``train``,
    which then means every object).
    """
    from touchgrasp import dataset

    root = _bundled_root() if source == "bundled" else Path(source)
    if not root.is_dir():
        raise DataError(f"{root}: no such folder of annotations")
    files = dataset.find_annotations(root)
    if not files:
        raise DataError(f"{root}: no annotation USD files found")
    split_path = _split_file(root) if split != "all" else None
    if split_path is not None:
        sp = dataset.load_split(split_path)
        if split not in ("train", "test"):
            raise DataError(f"{split_path}: no split {split!r}; splits: train, test")
        names = list(sp.train if split == "train" else sp.test)
        by_stem = {p.stem: p for p in files}
        missing = [n for n in names if n not in by_stem]
        if missing:
            raise DataError(f"{root}: split {split!r} names objects with no file: {missing[:5]}")
        files = [by_stem[n] for n in names]
    elif split not in ("all", "train"):
        raise DataError(f"{root}: no split.json, so there is no {split!r} split (use split 'all')")
    if max_objects:
        files = files[: int(max_objects)]
    return [dataset.load(p) for p in files]


# ---------------------------------------------------------------------------------------------
# cloud bundles: a split's meshes, areas and rendered views in one .npz, for machines without
# USD or open3d (a GPU node)

BUNDLE_FORMAT = "touchgrasp-cloud-bundle/1"


def export_bundle(
    path,
    source: str = "bundled",
    splits: tuple[str, ...] = ("train", "test"),
    partial_views: int = 8,
    view_points: int = 2048,
    seed: int = 0,
    overwrite: bool = False,
    quiet: bool = True,
) -> Path:
    """Write the objects of ``splits`` (meshes, tasks, areas, codes) and ``partial_views``
    rendered views per object (at most ``view_points`` points each, float16 points relative to
    the object centre, int8 normals, face ids) to one compressed .npz."""
    from tqdm import tqdm

    from touchgrasp.io import atomic_path

    arrays: dict[str, np.ndarray] = {"format": np.array(BUNDLE_FORMAT), "source": np.array(str(source))}
    seen: dict[str, ObjectAnnotation] = {}
    for split in splits:
        anns = load_objects(source, split)
        arrays[f"split/{split}"] = np.array([a.name for a in anns])
        for a in anns:
            seen.setdefault(a.name, a)
    rng = np.random.default_rng(seed)
    for oi, (name, ann) in enumerate(tqdm(sorted(seen.items()), desc="bundle", disable=quiet)):
        p = f"obj/{name}/"
        arrays[p + "vertices"] = ann.vertices.astype(np.float64)
        arrays[p + "faces"] = ann.faces.astype(np.int32)
        arrays[p + "meta"] = np.array([ann.category, ann.source, ann.license])
        arrays[p + "tasks"] = np.array(list(ann.tasks))
        for tname, t in ann.tasks.items():
            arrays[p + f"task/{tname}/names"] = np.array([a.name for a in t.areas])
            arrays[p + f"task/{tname}/codes"] = np.array([int(a.code) for a in t.areas], dtype=np.int64)
            arrays[p + f"task/{tname}/face_area"] = t.face_area(ann.num_faces).astype(np.int16)
        centre = 0.5 * (ann.vertices.min(0) + ann.vertices.max(0))
        for v in range(int(partial_views)):
            pts, nrm, face = render_partial(ann, centre, seed * 1_000_003 + oi * 97 + v)
            if len(pts) > view_points:
                keep = np.sort(rng.choice(len(pts), view_points, replace=False))
                pts, nrm, face = pts[keep], nrm[keep], face[keep]
            arrays[p + f"view{v}/points"] = (pts - centre).astype(np.float16)
            arrays[p + f"view{v}/normals"] = np.round(nrm * 127).astype(np.int8)
            arrays[p + f"view{v}/faces"] = face.astype(np.int32)
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return path


def load_bundle(path, split: str, max_objects: int = 0) -> tuple[list[ObjectAnnotation], dict]:
    """(annotations of ``split``, {object name: [(points, normals, faces) per view]})."""
    from touchgrasp.codes import SemanticCode
    from touchgrasp.dataset.annotation import Area

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such cloud bundle")
    try:
        z = np.load(path, allow_pickle=False)
        fmt = str(z["format"])
    except Exception as e:  # not an npz, or not ours
        raise DataError(f"{path}: not a readable cloud bundle ({e})") from None
    if fmt != BUNDLE_FORMAT:
        raise DataError(f"{path}: format {fmt!r}, expected {BUNDLE_FORMAT}")
    if split == "all":
        names = sorted({str(n) for k in z.files if k.startswith("split/") for n in z[k]})
    elif f"split/{split}" in z.files:
        names = [str(n) for n in z[f"split/{split}"]]
    else:
        raise DataError(f"{path}: no split {split!r}; splits: {[k[6:] for k in z.files if k.startswith('split/')]}")
    if max_objects:
        names = names[: int(max_objects)]
    anns, views = [], {}
    for name in names:
        p = f"obj/{name}/"
        cat, source, lic = (str(x) for x in z[p + "meta"])
        ann = ObjectAnnotation(name, cat, z[p + "vertices"], z[p + "faces"].astype(np.int64), source=source, license=lic)
        for tname in z[p + "tasks"]:
            q = p + f"task/{tname}/"
            fa = z[q + "face_area"].astype(np.int64)
            ann.add_task(str(tname), [Area(str(n), SemanticCode(int(c)), np.flatnonzero(fa == i))
                                      for i, (n, c) in enumerate(zip(z[q + "names"], z[q + "codes"]))])
        centre = 0.5 * (ann.vertices.min(0) + ann.vertices.max(0))
        vs, v = [], 0
        while p + f"view{v}/points" in z.files:
            nrm = z[p + f"view{v}/normals"].astype(np.float64)
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
            vs.append((z[p + f"view{v}/points"].astype(np.float64) + centre, nrm, z[p + f"view{v}/faces"].astype(np.int64)))
            v += 1
        anns.append(ann)
        views[name] = vs
    return anns, views


def collate(items: list[dict]) -> dict:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def main(argv: list[str] | None = None) -> None:
    """``python -m touchgrasp.models.data OUT.npz [--views 8] [--points 2048] [--splits train,test]``:
    a cloud bundle."""
    import argparse

    ap = argparse.ArgumentParser(description="Write a cloud bundle (meshes, areas, rendered views) of the dataset.")
    ap.add_argument("out")
    ap.add_argument("--source", default="bundled", help="bundled or a folder of annotation files with split.json")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--points", type=int, default=2048, help="points kept per rendered view")
    ap.add_argument("--splits", default="train,test", help="comma-separated splits to include")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    splits = tuple(x.strip() for x in a.splits.split(",") if x.strip())
    bad = [x for x in splits if x not in ("train", "test")]
    if bad or not splits:
        ap.error(f"--splits {a.splits!r}: expected train, test or train,test")
    try:
        path = export_bundle(a.out, a.source, splits=splits, partial_views=a.views, view_points=a.points,
                             seed=a.seed, overwrite=a.force, quiet=False)
    except TouchgraspError as e:
        raise SystemExit(f"error: {e}") from None
    print(f"{path}: {path.stat().st_size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
