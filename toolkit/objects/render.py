"""Offscreen pictures of annotated objects: faces coloured by functional area (matplotlib, Agg).

Used for docs/objects.md; needs the ``viz`` extra (matplotlib).
"""
from __future__ import annotations

import os

import numpy as np

from touchgrasp.dataset.annotation import ObjectAnnotation
from touchgrasp.io import atomic_path

# One colour per area index; the code-0 area ``rest`` is always grey.
AREA_COLOURS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")
REST_COLOUR = "#b8b8b8"


def area_colours(ann: ObjectAnnotation, task: str | None = None) -> tuple[np.ndarray, dict[str, str]]:
    """[F] hex colour per face for a task, and the legend (area name -> colour)."""
    t = ann.task(task)
    legend: dict[str, str] = {}
    k = 0
    for a in t.areas:
        if a.code.is_empty:
            legend[a.name] = REST_COLOUR
        else:
            legend[a.name] = AREA_COLOURS[k % len(AREA_COLOURS)]
            k += 1
    per_area = np.array([legend[a.name] for a in t.areas])
    return per_area[t.face_area(ann.num_faces)], legend


def render_png(
    ann: ObjectAnnotation,
    path: str | os.PathLike,
    tasks: list[str] | None = None,
    overwrite: bool = False,
    size_px: int = 360,
) -> None:
    """One panel per task (default: all), an oblique view with flat Lambert shading."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    tasks = tasks or ann.task_names
    tri = ann.vertices[ann.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    light = np.array([0.4, -0.5, 0.8]) / np.linalg.norm([0.4, -0.5, 0.8])
    shade = 0.45 + 0.55 * np.clip(normals @ light, 0.0, 1.0)
    lo, hi = ann.vertices.min(axis=0), ann.vertices.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())

    dpi = 100
    fig = plt.figure(figsize=(size_px * len(tasks) / dpi, size_px / dpi), dpi=dpi)
    for i, task in enumerate(tasks):
        colours, legend = area_colours(ann, task)
        rgb = np.array([to_rgb(c) for c in colours]) * shade[:, None]
        ax = fig.add_subplot(1, len(tasks), i + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(tri, facecolors=rgb, edgecolors="none"))
        for axis, set_lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            set_lim(centre[axis] - half, centre[axis] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=25, azim=-60)
        ax.set_axis_off()
        names = [n for n in legend]
        handles = [plt.Rectangle((0, 0), 1, 1, color=legend[n]) for n in names]
        ax.legend(handles, names, loc="lower left", fontsize=7, frameon=False)
        ax.set_title(f"{ann.category}: {task}", fontsize=9)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.93, wspace=0)
    with atomic_path(path, overwrite) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)


def _short(code) -> str:
    if code.is_empty:
        return "none (non-functional)"
    return code.explain().split(": ", 1)[1]


def catalogue_markdown(image_dir: str = "img/objects", seed: int = 0) -> str:
    """The per-category part of docs/objects.md: picture, pose, ranges, tasks and codes."""
    from touchgrasp.objects import CATEGORIES, REST

    out: list[str] = []
    for name, spec in CATEGORIES.items():
        out += [f"### {name}", "", f"![{name}, seed {seed}]({image_dir}/{name}.png)", ""]
        out += [f"{spec.summary}. Pose: {spec.pose}. Largest side {spec.extent[0]:g}-{spec.extent[1]:g} m.", ""]
        out += [f"Ranges from: {spec.sources}.", "", "| dimension | range | meaning |", "|---|---|---|"]
        for d in spec.dimensions:
            unit = "(fraction)" if d.unit == "1" else d.unit
            out.append(f"| `{d.name}` | {d.low:g} - {d.high:g} {unit} | {d.doc} |")
        out += ["", f"Parts: {', '.join(f'`{p}`' for p in spec.parts)}.", ""]
        out += ["| task | area | parts | code | meaning |", "|---|---|---|---|---|"]
        for t in spec.tasks:
            used = {p for a in t.areas for p in a.parts}
            for a in t.areas:
                out.append(f"| `{t.name}` | `{a.name}` | {', '.join(a.parts)} | `{a.code}` | {_short(a.code)} |")
            rest = [p for p in spec.parts if p not in used]
            if rest:
                out.append(f"| `{t.name}` | `{REST}` | {', '.join(rest)} | `000,000,000,000,000,0|0000` | none (non-functional) |")
        out += [""] + [f"- `{t.name}`: {t.doc}." for t in spec.tasks] + [""]
    return "\n".join(out).replace("|0", "\\|0").replace("|1", "\\|1")
