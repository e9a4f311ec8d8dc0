"""A still picture of a grasp (PNG), rendered offscreen with matplotlib's Agg backend.

The object's faces carry their area colours (the store's palette), the hand is drawn in a skin
tone from its collision geometry, contacts as red dots drawn over both; two views side by side.
No display and no GPU are needed, so the demo can draw it on any machine.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from touchgrasp.io import atomic_path

HAND_RGB = (0.93, 0.78, 0.65)


def _shade(rgb: np.ndarray, normals: np.ndarray, light: np.ndarray) -> np.ndarray:
    lam = np.clip(np.abs(normals @ light), 0.0, 1.0)[:, None]
    return np.clip(rgb * (0.45 + 0.55 * lam), 0, 1)


def _face_normals(tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def profile_views(palm_pose: np.ndarray, elevation: float = 20.0) -> tuple[tuple[float, float], ...]:
    """Two views from either side of the palm's plane, so the fingers wrapping the object show
    in profile rather than hidden behind the back of the hand (palmar side = the palm's -y)."""
    n = -np.asarray(palm_pose, dtype=np.float64)[:3, 1]
    side = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(side[:2]) < 1e-6:  # palm facing straight up or down: any side will do
        side = np.array([1.0, 0.0, 0.0])
    az = float(np.degrees(np.arctan2(side[1], side[0])))
    return ((elevation, az), (elevation, az + 180.0))


def render_grasp(
    path: str | os.PathLike,
    annotation,
    task: str | None = None,
    hand_mesh: tuple[np.ndarray, np.ndarray] | None = None,
    contacts: np.ndarray | None = None,
    title: str = "",
    *,
    size_px: tuple[int, int] = (1200, 600),
    views: tuple[tuple[float, float], ...] = ((20, -60), (15, 30)),
    overwrite: bool = False,
) -> Path:
    """Write a PNG of ``annotation`` (areas of ``task`` coloured) and the posed ``hand_mesh``
    ((V, F) in the object frame), one panel per ``(elevation, azimuth)`` view in degrees."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from touchgrasp.dataset.store import area_colors

    t = annotation.task(task)
    obj_tri = annotation.vertices[annotation.faces]
    obj_rgb = area_colors(t.areas)[t.face_area(annotation.num_faces)]
    tris = [obj_tri]
    rgbs = [obj_rgb]
    if hand_mesh is not None:
        V, F = (np.asarray(a) for a in hand_mesh)
        tris.append(V[F])
        rgbs.append(np.tile(HAND_RGB, (len(F), 1)))
    tri = np.concatenate(tris)
    rgb = np.concatenate(rgbs)
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())

    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    normals = _face_normals(tri)
    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        view = np.array([np.cos(np.radians(elev)) * np.cos(np.radians(azim)),
                         np.cos(np.radians(elev)) * np.sin(np.radians(azim)), np.sin(np.radians(elev))])
        coll = Poly3DCollection(tri, facecolors=_shade(rgb, normals, view), edgecolors="none", linewidths=0)
        ax.add_collection3d(coll)
        if contacts is not None and len(contacts):
            # Drawn over the meshes on purpose: contacts sit between hand and object, hidden otherwise.
            ax.computed_zorder = False
            coll.set_zorder(1)
            c = np.asarray(contacts).reshape(-1, 3)
            ax.scatter(c[:, 0], c[:, 1], c[:, 2], c="red", s=14, depthshade=False, zorder=5,
                       edgecolors="white", linewidths=0.5)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.92 if title else 1, wspace=0)
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path
