"""Pictures for the run report: plan view of the integrated model, d_n map, density versus d_n.

matplotlib with the Agg backend (no screen needed). Coordinates are shifted to a local origin
before plotting so georeferenced values do not swamp the axes.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from collar.integrate import Integration
from collar.jit import njit
from collar.mesh import TriMesh


def _figure(title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    ax.set_title(title)
    return plt, fig, ax


#: above this many faces in view a picture is rasterised instead of drawn polygon by polygon:
#: matplotlib takes ~40 s per million polygons (15 k: ~0.6 s), the binned raster ~0.1 s (and a 770-pixel-wide
#: PNG cannot show more triangles than it has pixels anyway)
MAX_DRAWN_FACES = 15_000
_PIXELS = (640, 560)  # raster size of the plot area, about that of the 7 x 6 inch figure at 110 dpi


def _raster(xy: np.ndarray, values: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
            fill_px: int = 2) -> np.ndarray:
    """Bin points into a (rows, cols, k) image of the mean of ``values`` (k columns) per pixel;
    empty pixels within ``fill_px`` of a filled one take its value, the rest are NaN."""
    w, h = _PIXELS
    span = np.maximum(hi - lo, 1e-12)
    col = np.clip(((xy[:, 0] - lo[0]) / span[0] * w).astype(np.int64), 0, w - 1)
    row = np.clip(((xy[:, 1] - lo[1]) / span[1] * h).astype(np.int64), 0, h - 1)
    inside = (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1])
    cell = row[inside] * w + col[inside]
    count = np.bincount(cell, minlength=w * h).astype(np.float64)
    vals = values.reshape(len(values), -1)[inside]
    sums = np.stack([np.bincount(cell, weights=vals[:, k], minlength=w * h) for k in range(vals.shape[1])], axis=1)
    return _fill_gaps(sums, count, fill_px=fill_px)


def _fill_gaps(sums: np.ndarray, count: np.ndarray, *, fill_px: int) -> np.ndarray:
    """(rows, cols, k) mean per pixel of binned sums; empty pixels within ``fill_px`` of a
    filled one take its value, the rest are NaN (as :func:`_raster`)."""
    from scipy import ndimage

    w, h = _PIXELS
    empty = count == 0
    image = sums.copy()
    image[~empty] /= count[~empty, None]
    image = image.reshape(h, w, -1)
    dist, (ri, ci) = ndimage.distance_transform_edt(empty.reshape(h, w), return_indices=True)
    image = image[ri, ci]
    image[dist > fill_px] = np.nan
    return image


@njit(cache=True)
def _plan_extents(vx, vy, faces):  # pragma: no cover - compiled
    """(m,) larger side of each face's plan box."""
    out = np.empty(faces.shape[0])
    for i in range(faces.shape[0]):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        out[i] = max(max(vx[a], vx[b], vx[c]) - min(vx[a], vx[b], vx[c]),
                     max(vy[a], vy[b], vy[c]) - min(vy[a], vy[b], vy[c]))
    return out


@njit(cache=True)
def _bin_face_samples(vx, vy, faces, colours, x0, y0, x1, y1, w, h, sums, count):  # pragma: no cover - compiled
    """Add each face's colour at four samples (centroid, and a third of the way from it to each
    corner) to the pixel (of a w x h raster over x0..x1, y0..y1, row 0 south) holding it."""
    sx, sy = max(x1 - x0, 1e-12), max(y1 - y0, 1e-12)
    for i in range(faces.shape[0]):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        gx, gy = (vx[a] + vx[b] + vx[c]) / 3.0, (vy[a] + vy[b] + vy[c]) / 3.0
        for k in range(4):
            if k == 0:
                px, py = gx, gy
            else:
                v = faces[i, k - 1]
                px, py = (2.0 * gx + vx[v]) / 3.0, (2.0 * gy + vy[v]) / 3.0
            if px < x0 or px > x1 or py < y0 or py > y1:
                continue
            col = min(max(int((px - x0) / sx * w), 0), w - 1)
            row = min(max(int((py - y0) / sy * h), 0), h - 1)
            cell = row * w + col
            count[cell] += 1.0
            for j in range(3):
                sums[cell, j] += colours[i, j]


def _window(xy: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plan box of ``faces`` plus a quarter of its size on each side."""
    used = np.zeros(len(xy), dtype=bool)
    used[faces.ravel()] = True
    pts = xy[used]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.25 * (hi - lo).max()
    return lo - pad, hi + pad


def plot_plan(integrated: TriMesh, path: str | Path, *, window: tuple[float, float, float, float] | None = None) -> None:
    """Plan view of the integrated model, faces in the paper's colours (LR green, transition blue, HR yellow).

    ``window`` (xmin, ymin, xmax, ymax) crops to a region (default: the transition and HR parts plus a margin).
    Faces smaller than about two pixels are rasterised (mean colour of the face centroids per
    pixel) once more than :data:`MAX_DRAWN_FACES` are in view; larger ones are drawn with edges.
    """
    from matplotlib.collections import PolyCollection

    plt, fig, ax = _figure("integrated model (plan view)")
    part = integrated.face_data["part"]

    def rgb(idx: np.ndarray) -> np.ndarray:
        return np.column_stack([integrated.face_data[c][idx] for c in ("red", "green", "blue")]).astype(np.float32) / 255

    centre = integrated.vertices[:, :2].mean(axis=0)
    xy = integrated.vertices[:, :2] - centre
    faces = integrated.faces
    if window is None:
        lo, hi = _window(xy, faces[part != 0])
    else:
        lo, hi = np.array(window[:2]) - centre, np.array(window[2:]) - centre
    # faces out of view go first, by the vertices' outcodes (Cohen-Sutherland: a face whose
    # three corners share an "outside" bit is out of view): one byte per corner instead of the
    # float gathers of a 10M-face terrain
    code = ((xy[:, 0] < lo[0]) | (xy[:, 0] > hi[0]) << 1 | (xy[:, 1] < lo[1]) << 2 | (xy[:, 1] > hi[1]) << 3).astype(np.uint8)
    fc = code[faces]
    visible = np.flatnonzero((fc[:, 0] & fc[:, 1] & fc[:, 2]) == 0)
    del fc
    vx, vy = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    drawn = visible
    if len(visible) > MAX_DRAWN_FACES:
        # the largest MAX_DRAWN_FACES faces (and any over 2 pixels) stay polygons; the rest are
        # binned by four samples each (centroid and three points towards the corners), in one
        # compiled pass (no (k, 3, 2) corner arrays of 4 M faces)
        pixel = float(((hi - lo) / np.array(_PIXELS)).max())
        extent = _plan_extents(vx, vy, np.ascontiguousarray(faces[visible]))
        cut = max(2 * pixel, float(np.partition(extent, len(extent) - MAX_DRAWN_FACES)[len(extent) - MAX_DRAWN_FACES]))
        small = extent < cut
        drawn = visible[~small]
        binned = visible[small]
        colours = np.column_stack([integrated.face_data[c][binned] for c in ("red", "green", "blue")]).astype(np.float64)
        sums = np.zeros((_PIXELS[1] * _PIXELS[0], 3))
        count = np.zeros(_PIXELS[1] * _PIXELS[0])
        _bin_face_samples(vx, vy, np.ascontiguousarray(faces[binned]), colours, float(lo[0]), float(lo[1]),
                          float(hi[0]), float(hi[1]), _PIXELS[0], _PIXELS[1], sums, count)
        image = _fill_gaps(sums, count, fill_px=int(np.ceil(cut / pixel / 2))) / 255
        alpha = np.isfinite(image[..., :1]).astype(float)
        ax.imshow(np.nan_to_num(np.concatenate([image, alpha], axis=2)), origin="lower",
                  extent=(lo[0], hi[0], lo[1], hi[1]), interpolation="nearest", zorder=2)
    ax.add_collection(PolyCollection(xy[faces[drawn]], facecolors=rgb(drawn), edgecolors="k", linewidths=0.1, zorder=1))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x − {centre[0]:.0f}")
    ax.set_ylabel(f"y − {centre[1]:.0f}")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_d_n(xyz: np.ndarray, faces: np.ndarray, d_n: np.ndarray, path: str | Path) -> None:
    """The normalised distance d_n (eq. 4) on the transition surface (rasterised from the vertices
    beyond :data:`MAX_DRAWN_FACES` faces: gouraud shading of 2M faces took ~60 s)."""
    plt, fig, ax = _figure("normalised distance d_n (1 inner border, 0 outer)")
    centre = xyz[:, :2].mean(axis=0)
    loc = xyz[:, :2] - centre
    if len(faces) <= MAX_DRAWN_FACES:
        m = ax.tripcolor(loc[:, 0], loc[:, 1], faces, d_n, shading="gouraud", cmap="viridis", vmin=0, vmax=1)
        ax.triplot(loc[:, 0], loc[:, 1], faces, color="w", linewidth=0.1, alpha=0.5)
    else:
        lo, hi = loc.min(axis=0), loc.max(axis=0)
        image = _raster(loc, d_n, lo, hi)[..., 0]
        m = ax.imshow(np.ma.masked_invalid(image), origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]),
                      cmap="viridis", vmin=0, vmax=1, interpolation="nearest")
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


#: where no face covers the ground in the relief view (a gap in plan shows in this colour)
RELIEF_GAP_RGB = (255, 0, 255)


def relief_image(integrated: TriMesh, *, width: int = 900, exaggeration: float = 3.0,
                 window: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """Shaded relief of the integrated model in the paper's colours, plan view, (H, W, 3) uint8.

    The TIN is sampled on a pixel grid (the face under each pixel centre, its plane's height),
    then hill-shaded from the grid's own gradient (light from the north-west at 45°, heights
    exaggerated, slopes steeper than ~75° darkened): a height step between neighbouring faces is a
    one-pixel cliff and shows as a dark line whatever its direction, a gap in plan leaves magenta
    (:data:`RELIEF_GAP_RGB`) pixels; a seamless model shows neither. ``window`` (plan xmin, ymin,
    xmax, ymax) defaults to the transition and HR parts plus a quarter margin.
    """
    part = np.asarray(integrated.face_data["part"])
    centre = integrated.vertices.mean(axis=0)
    v = integrated.vertices - centre
    faces = integrated.faces
    if window is None:
        seen = np.zeros(len(v), dtype=bool)
        seen[faces[part != 0].ravel()] = True
        near = v[seen, :2] if seen.any() else v[:, :2]
        lo, hi = near.min(axis=0), near.max(axis=0)
        pad = 0.25 * (hi - lo).max()
        lo, hi = lo - pad, hi + pad
    else:
        lo, hi = np.array(window[:2]) - centre[:2], np.array(window[2:]) - centre[:2]
    # faces with a corner in the window, from one flag per vertex (no (m, 3, 3) gather of all faces)
    in_window = ((v[:, :2] >= lo) & (v[:, :2] <= hi)).all(axis=1)
    kept = np.flatnonzero(in_window[faces].any(axis=1))
    if len(kept) == 0:  # nothing in view: all gap
        h = max(int(round((hi[1] - lo[1]) / ((hi[0] - lo[0]) / width))), 1)
        return np.broadcast_to(np.array(RELIEF_GAP_RGB, np.uint8), (h, width, 3)).copy()
    pixel = (hi[0] - lo[0]) / width
    height = max(int(round((hi[1] - lo[1]) / pixel)), 1)
    xs = lo[0] + (np.arange(width) + 0.5) * pixel
    ys = hi[1] - (np.arange(height) + 0.5) * pixel  # row 0 at the top (north)
    gx, gy = np.meshgrid(xs, ys)
    found = _face_under_pixels(v[:, :2], faces[kept], (lo[0], lo[1], hi[0], lo[1] + height * pixel), width, height)
    hit = found >= 0
    f = np.where(hit, found, 0)
    # the plane of each pixel's face, z = a x + b y + c (only the faces seen: no (m, 3, 3) gather of all)
    t = v[faces[kept[f]]]
    e1, e2 = t[..., 1, :] - t[..., 0, :], t[..., 2, :] - t[..., 0, :]
    nx = e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1]
    ny = e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2]
    nz = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    nz = np.where(np.abs(nz) > 1e-300, nz, 1.0)
    a, b = -nx / nz, -ny / nz
    c = t[..., 0, 2] - a * t[..., 0, 0] - b * t[..., 0, 1]
    z = np.where(hit, a * gx + b * gy + c, np.nan)
    zf = np.where(hit, z, np.nanmean(z) if hit.any() else 0.0) * exaggeration
    dzdy, dzdx = np.gradient(zf, pixel)
    dzdy = -dzdy  # rows run north to south
    az, alt = np.radians(315.0), np.radians(45.0)
    lx, ly, lz = np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)
    grad = np.sqrt(1 + dzdx ** 2 + dzdy ** 2)
    shade = np.clip((-dzdx * lx - dzdy * ly + lz) / grad, 0.0, 1.0)
    # cliffs dark whichever way they face: a step lit by the sun would otherwise be a faint line
    shade *= 1.0 - 0.7 * np.clip((grad - 1.0) / 3.0, 0.0, 1.0)
    rgb = np.stack([np.asarray(integrated.face_data[k])[kept[f]] for k in ("red", "green", "blue")], axis=-1).astype(np.float64)
    img = np.clip(rgb * (0.25 + 0.75 * shade)[:, :, None], 0, 255)  # flat ground: 0.78 of its colour
    img[~hit] = RELIEF_GAP_RGB
    return img.astype(np.uint8)


def _face_under_pixels(xy: np.ndarray, faces: np.ndarray, window: tuple[float, float, float, float], width: int,
                       height: int) -> np.ndarray:
    """Index of the face covering each pixel centre (-1: none), (height, width) int64, row 0 north.

    A scanline fill of each face's pixel centres in face order (a later face overdraws an
    earlier one, as a painter would), edges inclusive so that two faces sharing an edge leave no
    pixel between them. Like Agg filling each face with its index as a colour, and unlike a point
    locator, it takes a broken mesh (duplicate seam vertices, overlaps), which is what this picture
    must show; unlike Agg it costs O(faces + covered pixels) in compiled code: ~0.1 s for 4 M
    faces where Agg took ~40 s per million polygons.
    """
    out = np.full((height, width), -1, dtype=np.int64)
    pixel = (window[2] - window[0]) / width
    _fill_faces(np.ascontiguousarray(xy[:, 0], dtype=np.float64), np.ascontiguousarray(xy[:, 1], dtype=np.float64),
                np.ascontiguousarray(faces, dtype=np.int64), float(window[0]), float(window[3]), float(pixel), out)
    return out


@njit(cache=True)
def _fill_faces(vx, vy, faces, x0, y_top, pixel, out):  # pragma: no cover - compiled
    h, w = out.shape
    for f in range(faces.shape[0]):
        ax, ay = vx[faces[f, 0]], vy[faces[f, 0]]
        bx, by = vx[faces[f, 1]], vy[faces[f, 1]]
        cx, cy = vx[faces[f, 2]], vy[faces[f, 2]]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0.0:
            continue
        if area < 0.0:  # clockwise: swap two corners, the edge tests below want CCW
            bx, by, cx, cy = cx, cy, bx, by
        # columns / rows whose pixel centre may lie inside: centre x = x0 + (c + 0.5) * pixel
        c0 = max(int(math.ceil((min(ax, bx, cx) - x0) / pixel - 0.5)), 0)
        c1 = min(int(math.floor((max(ax, bx, cx) - x0) / pixel - 0.5)), w - 1)
        r0 = max(int(math.ceil((y_top - max(ay, by, cy)) / pixel - 0.5)), 0)
        r1 = min(int(math.floor((y_top - min(ay, by, cy)) / pixel - 0.5)), h - 1)
        for r in range(r0, r1 + 1):
            py = y_top - (r + 0.5) * pixel
            for c in range(c0, c1 + 1):
                px = x0 + (c + 0.5) * pixel
                if ((bx - ax) * (py - ay) - (by - ay) * (px - ax) >= 0.0
                        and (cx - bx) * (py - by) - (cy - by) * (px - bx) >= 0.0
                        and (ax - cx) * (py - cy) - (ay - cy) * (px - cx) >= 0.0):
                    out[r, c] = f


def view_window(plan: Integration) -> tuple[np.ndarray, np.ndarray]:
    """The plan box the views of the integrated model show: the transition and the HR object plus
    a quarter of its size on each side (what :func:`plot_plan` and :func:`relief_image` take
    by default), from the integration plan without assembling the model."""
    xy = np.concatenate([plan.txyz[:, :2], plan.hr.vertices[plan.map_a >= 0, :2]])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = 0.25 * (hi - lo).max()
    return lo - pad, hi + pad


def plot_relief(integrated: TriMesh, path: str | Path, **kw: object) -> None:
    """:func:`relief_image` saved as PNG."""
    import matplotlib.image

    matplotlib.image.imsave(path, relief_image(integrated, **kw))  # type: ignore[arg-type]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the relief rasteriser (see ``python -m collar.jit``)."""
    xy, f = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]], dtype=np.int64)
    _face_under_pixels(xy, f, (0.0, 0.0, 1.0, 1.0), 4, 4)
    vx, vy = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    _plan_extents(vx, vy, f)
    _bin_face_samples(vx, vy, f, np.zeros((1, 3)), 0.0, 0.0, 1.0, 1.0, 2, 2, np.zeros((4, 3)), np.zeros(4))
