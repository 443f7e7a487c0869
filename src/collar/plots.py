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

#: zlib level of the PNGs: 1 instead of Pillow's 6. The five pictures of a run are small
#: (flat colours, a 900-pixel relief): the 1M relief took 0.09 s to encode at level 1, 0.25 s at 6, for a
#: file 3 % larger (510 against 528 kB; load 5)
PNG_COMPRESS_LEVEL = 1
_PNG = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}}


def _figure(title: str):
    """A figure on its own Agg canvas, without pyplot: pyplot's import (its backend machinery and
    state) was ~0.25 s more than the Figure's (``-X importtime`` at load 5) and its figure manager is
    not needed to write a file."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6), dpi=110)
    FigureCanvasAgg(fig)
    # fixed margins that fit the labels these plots have: tight_layout measured every tick
    # label's text to find them (~0.1 s a figure idle, 0.3 s at load 7)
    fig.subplots_adjust(left=0.13, right=0.96, bottom=0.09, top=0.93)
    ax = fig.add_subplot()
    ax.set_title(title)
    return fig, ax


#: above this many faces in view a picture is rasterised instead of drawn polygon by polygon:
#: matplotlib takes ~40 s per million polygons (15 k: ~0.6 s), the binned raster ~0.1 s (and a 770-pixel-wide
#: PNG cannot show more triangles than it has pixels anyway)
MAX_DRAWN_FACES = 15_000
#: raster size (columns, rows) of a rasterised view's plot area, about that of the 7 x 6 inch figure at 110 dpi
RASTER_PIXELS = (640, 560)


def _raster(xy: np.ndarray, values: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
            fill_px: int = 2) -> np.ndarray:
    """Bin points into a (rows, cols, k) image of the mean of ``values`` (k columns) per pixel;
    empty pixels within ``fill_px`` of a filled one take its value, the rest are NaN."""
    w, h = RASTER_PIXELS
    span = np.maximum(hi - lo, 1e-12)
    col = np.clip(((xy[:, 0] - lo[0]) / span[0] * w).astype(np.int64), 0, w - 1)
    row = np.clip(((xy[:, 1] - lo[1]) / span[1] * h).astype(np.int64), 0, h - 1)
    inside = (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1])
    cell = row[inside] * w + col[inside]
    count = np.bincount(cell, minlength=w * h).astype(np.float64)
    vals = values.reshape(len(values), -1)[inside]
    sums = np.stack([np.bincount(cell, weights=vals[:, k], minlength=w * h) for k in range(vals.shape[1])], axis=1)
    return fill_gaps(sums, count, fill_px=fill_px)


def fill_gaps(sums: np.ndarray, count: np.ndarray, *, fill_px: int) -> np.ndarray:
    """(rows, cols, k) mean per pixel of binned sums; empty pixels within ``fill_px`` of a
    filled one take the value of the nearest (Euclidean, in pixels), the rest are NaN (as
    :func:`_raster`). Compiled (:func:`_nearest_fill`): scipy.ndimage's exact distance transform
    did the same but its import alone was 0.3–0.6 s (``-X importtime`` at load 5)."""
    w, h = RASTER_PIXELS
    k = sums.shape[1]
    image = np.full((h, w, k), np.nan)
    _nearest_fill(np.ascontiguousarray(sums, dtype=np.float64).reshape(h, w, k),
                  np.ascontiguousarray(count, dtype=np.float64).reshape(h, w), int(fill_px), image)
    return image


@njit(cache=True)
def _nearest_fill(sums, count, r, out):  # pragma: no cover - compiled
    """out[y, x] = mean of the filled pixel nearest to (y, x) within distance r (itself if filled).
    Searched ring by ring (Chebyshev distance 1, 2, ...), stopping once no pixel of a further ring
    can be nearer than the best found: O(empty pixels × r²) at worst, r is a few pixels here."""
    h, w, k = sums.shape
    r2 = r * r
    for y in range(h):
        for x in range(w):
            if count[y, x] > 0:
                for j in range(k):
                    out[y, x, j] = sums[y, x, j] / count[y, x]
                continue
            best, by, bx = r2 + 1, -1, -1
            for ring in range(1, r + 1):
                if ring * ring > best:
                    break
                for yy in range(max(y - ring, 0), min(y + ring, h - 1) + 1):
                    dy = yy - y
                    edge = dy == -ring or dy == ring
                    step = 1 if edge else 2 * ring
                    for xx in range(x - ring, x + ring + 1, step):
                        if xx < 0 or xx >= w or count[yy, xx] <= 0:
                            continue
                        d = dy * dy + (xx - x) * (xx - x)
                        if d < best:
                            best, by, bx = d, yy, xx
            if by >= 0:
                for j in range(k):
                    out[y, x, j] = sums[by, bx, j] / count[by, bx]


@njit(cache=True)
def _plan_extents(vx, vy, faces):  # pragma: no cover - compiled
    """(m,) larger side of each face's plan box."""
    out = np.empty(faces.shape[0])
    for i in range(faces.shape[0]):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        out[i] = max(max(vx[a], vx[b], vx[c]) - min(vx[a], vx[b], vx[c]),
                     max(vy[a], vy[b], vy[c]) - min(vy[a], vy[b], vy[c]))
    return out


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
    Once more than :data:`MAX_DRAWN_FACES` faces are in view, the view is a raster of the face
    under each pixel centre (:func:`_face_under_pixels`, the relief's scanline fill: a gap in plan
    stays blank) and only the largest faces (at most MAX_DRAWN_FACES, none under two pixels)
    are drawn over it as polygons with their edges.

    Cost at 1M (2.0·10⁶ faces in view): the fill ~0.1 s; the four-sample binning it replaced
    needed the extents, a partition and two 2 M-face gathers first (~1.9 s at load 5); the whole plan
    view took 6–16 s before, 2.1–3.1 s after (old and new alternating in one process, load 10).
    """
    from matplotlib.collections import PolyCollection

    fig, ax = _figure("integrated model (plan view)")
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
    drawn = visible
    if len(visible) > MAX_DRAWN_FACES:
        vx, vy = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
        in_view = faces if len(visible) == len(faces) else np.ascontiguousarray(faces[visible])
        width = RASTER_PIXELS[0]
        pixel = float(hi[0] - lo[0]) / width
        height = max(int(np.ceil((hi[1] - lo[1]) / pixel)), 1)
        top = float(lo[1]) + height * pixel
        found = _face_under_pixels(xy, in_view, (float(lo[0]), float(lo[1]), float(hi[0]), top), width, height)
        hit = found >= 0
        face = visible[np.where(hit, found, 0)]
        image = np.zeros((height, width, 4), dtype=np.float32)
        image[..., :3] = np.stack([integrated.face_data[c][face] for c in ("red", "green", "blue")], axis=-1) / 255.0
        image[..., 3] = hit
        ax.imshow(image, origin="upper", extent=(lo[0], hi[0], lo[1], top), interpolation="nearest", zorder=2)
        extent = _plan_extents(vx, vy, in_view)
        k = min(MAX_DRAWN_FACES, len(extent))
        cut = max(2 * pixel, float(np.partition(extent, len(extent) - k)[len(extent) - k]))
        drawn = visible[extent >= cut]
    ax.add_collection(PolyCollection(xy[faces[drawn]], facecolors=rgb(drawn), edgecolors="k", linewidths=0.1, zorder=3))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"x − {centre[0]:.0f}")
    ax.set_ylabel(f"y − {centre[1]:.0f}")
    fig.savefig(path, **_PNG)


def plot_d_n(xyz: np.ndarray, faces: np.ndarray, d_n: np.ndarray, path: str | Path) -> None:
    """The normalised distance d_n (eq. 4) on the transition surface (rasterised from the vertices
    beyond :data:`MAX_DRAWN_FACES` faces: gouraud shading of 2M faces took ~60 s)."""
    fig, ax = _figure("normalised distance d_n (1 inner border, 0 outer)")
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
    fig.savefig(path, **_PNG)


def plot_density(xyz: np.ndarray, faces: np.ndarray, d_n: np.ndarray, path: str | Path, bins: int = 10) -> list[float]:
    """Mean plan area of transition triangles per d_n bin (it should fall towards the object)."""
    area, face_dn = _area_and_mean(np.ascontiguousarray(xyz, dtype=np.float64), np.ascontiguousarray(d_n, dtype=np.float64),
                                   np.ascontiguousarray(faces, dtype=np.int64))
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(face_dn, edges) - 1, 0, bins - 1)
    n = np.bincount(which, minlength=bins)
    sums = np.bincount(which, weights=area, minlength=bins)
    means = [float(sums[k] / n[k]) if n[k] else float("nan") for k in range(bins)]
    fig, ax = _figure("triangle size across the collar")
    ax.bar(0.5 * (edges[1:] + edges[:-1]), means, width=0.9 / bins, color="#2857dc")
    ax.set_xlabel("d_n (0 = outer border, 1 = inner border)")
    ax.set_ylabel("mean triangle area")
    fig.savefig(path, **_PNG)
    return means


@njit(cache=True)
def _area_and_mean(xyz, d_n, faces):  # pragma: no cover - compiled
    """Plan area and mean d_n of each face, in one pass (the numpy form gathered six (F, 2)
    corner arrays and d_n[faces] first: ~0.4 s for 1.75 M faces at load 7)."""
    m = faces.shape[0]
    area = np.empty(m)
    mean = np.empty(m)
    for i in range(m):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        area[i] = 0.5 * abs((xyz[b, 0] - xyz[a, 0]) * (xyz[c, 1] - xyz[a, 1])
                            - (xyz[b, 1] - xyz[a, 1]) * (xyz[c, 0] - xyz[a, 0]))
        mean[i] = (d_n[a] + d_n[b] + d_n[c]) / 3.0
    return area, mean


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
    pixel = (hi[0] - lo[0]) / width
    height = max(int(round((hi[1] - lo[1]) / pixel)), 1)
    # every face goes to the fill, which skips those out of view by their pixel box (a filter
    # first cost two gathers of the 2 M faces around a 1 M collar, ~0.3 s, for no fewer faces)
    top = lo[1] + height * pixel  # the grid's north edge (hi rounded to whole pixels)
    found = _face_under_pixels(v[:, :2], faces, (lo[0], lo[1], hi[0], top), width, height)
    hit = found >= 0
    if not hit.any():  # nothing in view: all gap
        return np.broadcast_to(np.array(RELIEF_GAP_RGB, np.uint8), (height, width, 3)).copy()
    f = np.where(hit, found, 0)
    # the plane of each pixel's face at the pixel centre, in one compiled pass (the numpy form
    # made ~15 temporaries of (H, W) or (H, W, 3, 3); the relief took 1.3–3.5 s at load 7 before, 0.6–1.3 s after)
    z = _pixel_heights(np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), found,
                       float(lo[0]), float(top), float(pixel))
    zf = np.where(hit, z, np.nanmean(z) if hit.any() else 0.0) * exaggeration
    dzdy, dzdx = np.gradient(zf, pixel)
    dzdy = -dzdy  # rows run north to south
    az, alt = np.radians(315.0), np.radians(45.0)
    lx, ly, lz = np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)
    grad = np.sqrt(1 + dzdx ** 2 + dzdy ** 2)
    shade = np.clip((-dzdx * lx - dzdy * ly + lz) / grad, 0.0, 1.0)
    # cliffs dark whichever way they face: a step lit by the sun would otherwise be a faint line
    shade *= 1.0 - 0.7 * np.clip((grad - 1.0) / 3.0, 0.0, 1.0)
    rgb = np.stack([np.asarray(integrated.face_data[k])[f] for k in ("red", "green", "blue")], axis=-1).astype(np.float64)
    img = np.clip(rgb * (0.25 + 0.75 * shade)[:, :, None], 0, 255)  # flat ground: 0.78 of its colour
    img[~hit] = RELIEF_GAP_RGB
    return img.astype(np.uint8)


@njit(cache=True)
def _pixel_heights(v, faces, found, x0, y_top, pixel):  # pragma: no cover - compiled
    """(H, W) height at each pixel centre on the plane of its face (``found``; NaN where -1)."""
    h, w = found.shape
    out = np.full((h, w), np.nan)
    for r in range(h):
        py = y_top - (r + 0.5) * pixel
        for c in range(w):
            f = found[r, c]
            if f < 0:
                continue
            a, b, d = faces[f, 0], faces[f, 1], faces[f, 2]
            e1x, e1y, e1z = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
            e2x, e2y, e2z = v[d, 0] - v[a, 0], v[d, 1] - v[a, 1], v[d, 2] - v[a, 2]
            nx = e1y * e2z - e1z * e2y
            ny = e1z * e2x - e1x * e2z
            nz = e1x * e2y - e1y * e2x
            if abs(nz) <= 1e-300:
                nz = 1.0
            px = x0 + (c + 0.5) * pixel
            out[r, c] = v[a, 2] - (nx * (px - v[a, 0]) + ny * (py - v[a, 1])) / nz
    return out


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

    matplotlib.image.imsave(path, relief_image(integrated, **kw), **_PNG)  # type: ignore[arg-type]


def warm_up() -> None:
    """Pay the pictures' first-use costs on a tiny figure: the kernels loaded from numba's cache,
    matplotlib's Figure/Agg imports, its font cache and glyphs, the colour map, a colour bar and
    a PNG encode. ``collar run`` calls it in a thread while the export waits for the terrain read,
    so the pictures then cost only their drawing: at 10 k collar vertices these fixed costs were
    most of the 3.3 s of the pictures (a tiny surface drawn twice in one process at load 3.6:
    5.1 s the first time, 2.1 s the second).
    """
    import io

    from matplotlib.collections import PolyCollection

    compile_kernels()
    fig, ax = _figure("warm-up")
    m = ax.imshow(np.zeros((2, 2)), cmap="viridis", vmin=0, vmax=1)
    fig.colorbar(m, ax=ax, label="d_n")
    ax.add_collection(PolyCollection([np.zeros((3, 2))], facecolors=[(0.0, 0.0, 1.0)], edgecolors="k", linewidths=0.1))
    ax.bar([0.5], [1.0], width=0.1)
    ax.set_xlabel("x − 0")
    ax.set_aspect("equal")
    fig.savefig(io.BytesIO(), format="png", **_PNG)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the pictures' kernels (see ``python -m collar.jit``)."""
    xy, f = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.array([[0, 1, 2]], dtype=np.int64)
    _face_under_pixels(xy, f, (0.0, 0.0, 1.0, 1.0), 4, 4)
    vx, vy = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    _plan_extents(vx, vy, f)
    _nearest_fill(np.zeros((2, 2, 1)), np.array([[1.0, 0.0], [0.0, 0.0]]), 1, np.zeros((2, 2, 1)))
    _area_and_mean(np.zeros((3, 3)), np.zeros(3), f)
    _pixel_heights(np.zeros((3, 3)), f, np.zeros((2, 2), dtype=np.int64), 0.0, 1.0, 0.5)
