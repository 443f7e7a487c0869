"""Pictures for the run report: plan view of the integrated model, d_n map, density versus d_n.

matplotlib with the Agg backend (no screen needed). Coordinates are shifted to a local origin
before plotting so georeferenced values do not swamp the axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from collar.mesh import TriMesh


def _figure(title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    ax.set_title(title)
    return plt, fig, ax


def plot_plan(integrated: TriMesh, path: str | Path, *, window: tuple[float, float, float, float] | None = None) -> None:
    """Plan view of the integrated model, faces in the paper's colours (LR green, transition blue, HR yellow).

    ``window`` (xmin, ymin, xmax, ymax) crops to a region (default: the transition and HR parts plus a margin).
    """
    from matplotlib.collections import PolyCollection

    plt, fig, ax = _figure("integrated model (plan view)")
    part = integrated.face_data["part"]
    rgb = np.column_stack([integrated.face_data[c] for c in ("red", "green", "blue")]) / 255.0
    centre = integrated.vertices[:, :2].mean(axis=0)
    tris = integrated.vertices[integrated.faces][:, :, :2] - centre
    if window is None:
        near = tris[part != 0].reshape(-1, 2)
        lo, hi = near.min(axis=0), near.max(axis=0)
        pad = 0.25 * (hi - lo).max()
        lo, hi = lo - pad, hi + pad
    else:
        lo, hi = np.array(window[:2]) - centre, np.array(window[2:]) - centre
    ax.add_collection(PolyCollection(tris, facecolors=rgb, edgecolors="k", linewidths=0.1))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x − {centre[0]:.0f}")
    ax.set_ylabel(f"y − {centre[1]:.0f}")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_d_n(xyz: np.ndarray, faces: np.ndarray, d_n: np.ndarray, path: str | Path) -> None:
    """The normalised distance d_n (eq. 4) on the transition surface."""
    plt, fig, ax = _figure("normalised distance d_n (1 inner border, 0 outer)")
    centre = xyz[:, :2].mean(axis=0)
    loc = xyz[:, :2] - centre
    m = ax.tripcolor(loc[:, 0], loc[:, 1], faces, d_n, shading="gouraud", cmap="viridis", vmin=0, vmax=1)
    ax.triplot(loc[:, 0], loc[:, 1], faces, color="w", linewidth=0.1, alpha=0.5)
    fig.colorbar(m, ax=ax, label="d_n")
    ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_density(xyz: np.ndarray, faces: np.ndarray, d_n: np.ndarray, path: str | Path, bins: int = 10) -> list[float]:
    """Mean plan area of transition triangles per d_n bin (it should fall towards the object)."""
    a, b, c = (xyz[faces[:, i], :2] for i in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    face_dn = d_n[faces].mean(axis=1)
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(face_dn, edges) - 1, 0, bins - 1)
    means = [float(area[which == k].mean()) if (which == k).any() else float("nan") for k in range(bins)]
    plt, fig, ax = _figure("triangle size across the collar")
    ax.bar(0.5 * (edges[1:] + edges[:-1]), means, width=0.9 / bins, color="#2857dc")
    ax.set_xlabel("d_n (0 = outer border, 1 = inner border)")
    ax.set_ylabel("mean triangle area")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return means


#: where nothing is drawn in the relief view: a crack or a height step shows in this colour
RELIEF_GAP_RGB = (255, 0, 255)


def relief_image(integrated: TriMesh, *, width: int = 900, elevation_deg: float = 45.0, exaggeration: float = 1.5,
                 window: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Shaded-relief oblique view of the integrated model in the paper's colours, (H, W, 3) uint8.

    Seen from the south at ``elevation_deg`` with heights exaggerated: a gap in plan (a crack)
    and a height step between neighbouring faces both leave a line of background, magenta
    (:data:`RELIEF_GAP_RGB`), where a seamless model shows none. Faces are shaded by a light from
    the north-west (hillshade), drawn far to near without antialiasing, so shared edges leave no
    seam of their own. ``window`` (plan xmin, ymin, xmax, ymax) defaults to the transition and HR
    parts plus a quarter margin.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    part = np.asarray(integrated.face_data["part"])
    rgb = np.column_stack([integrated.face_data[c] for c in ("red", "green", "blue")]).astype(np.float64) / 255.0
    v = integrated.vertices - integrated.vertices.mean(axis=0)
    tri = v[integrated.faces]  # (F, 3, 3)
    if window is None:
        near = tri[part != 0][:, :, :2].reshape(-1, 2)
        lo, hi = near.min(axis=0), near.max(axis=0)
        pad = 0.25 * (hi - lo).max()
        lo, hi = lo - pad, hi + pad
    else:
        centre = integrated.vertices[:, :2].mean(axis=0)
        lo, hi = np.array(window[:2]) - centre, np.array(window[2:]) - centre
    centroid = tri[:, :, :2].mean(axis=1)
    keep = np.all((centroid >= lo) & (centroid <= hi), axis=1)
    tri, rgb = tri[keep], rgb[keep]
    tri = tri * np.array([1.0, 1.0, exaggeration])
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-300
    az, alt = np.radians(315.0), np.radians(45.0)
    light = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    shade = np.clip(np.abs(normal @ light), 0.0, 1.0)
    colour = rgb * (0.3 + 0.7 * shade)[:, None]
    e = np.radians(elevation_deg)
    screen = np.stack([tri[:, :, 0], tri[:, :, 1] * np.sin(e) + tri[:, :, 2] * np.cos(e)], axis=2)
    order = np.argsort(-centroid[keep][:, 1], kind="stable")  # far (north) first
    span = screen.reshape(-1, 2)
    (u0, w0), (u1, w1) = span.min(axis=0), span.max(axis=0)
    height = max(int(width * (w1 - w0) / max(u1 - u0, 1e-12)), 1)
    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_facecolor(np.array(RELIEF_GAP_RGB) / 255.0)
    fig.patch.set_facecolor(np.array(RELIEF_GAP_RGB) / 255.0)
    ax.add_collection(PolyCollection(screen[order], facecolors=colour[order], edgecolors="none", antialiased=False))
    ax.set_xlim(u0, u1)
    ax.set_ylim(w0, w1)
    ax.axis("off")
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    plt.close(fig)
    return img


def plot_relief(integrated: TriMesh, path: str | Path, **kw: object) -> None:
    """:func:`relief_image` saved as PNG."""
    import matplotlib.image

    matplotlib.image.imsave(path, relief_image(integrated, **kw))  # type: ignore[arg-type]
