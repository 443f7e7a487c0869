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
