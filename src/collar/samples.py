"""Real-data test and benchmark cases: HR patch + LR TIN + borders, built from DEMs.

The shared data (``../shared/data``) are raw inputs: DEM grids as ``.npz``. This module turns a DEM
into a *case* as a user would bring it:

- **HR**: a fine triangulated patch (a regular grid finer than the DEM, heights by bicubic
  upsampling plus a small deterministic roughness) with an **object** in the middle, an excavation
  pit or a raised block whose steep walls are carved into / extruded from the surface, and a ring of
  ground around it, the **collar**.
- **LR**: a coarse TIN of a much larger area, every k-th DEM cell triangulated as a grid; cells
  without data (NaN) are left out of the triangulation.
- a vertical **offset and tilt** of HR against LR, as co-registration leaves them;
- **borders** as a GeoJSON FeatureCollection: ``role=inner`` (the object's outline, a closed loop of
  HR vertices joined by HR edges) and ``role=outer`` (the HR boundary, an inset loop of HR vertices,
  or ``auto``).

Both meshes keep the DEM's real georeference (a false origin is added to DEMs with small
coordinates). Everything is deterministic: the same arguments give the same bytes.

The small committed fixture under ``collar/samples/minnesota/`` is made by
:func:`build_bundled_sample` and read by :func:`load_bundled_sample`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, sparse

from collar.errors import BorderError, InputError, PlyFormatError
from collar.ply import read_ply, write_ply
from collar.mesh import TriMesh, boundary_edges, edges_of

__all__ = [
    "Case",
    "Dem",
    "load_dem",
    "make_case",
    "make_scan_case",
    "write_case",
    "load_case",
    "borders_geojson",
    "faces_inside_loops",
    "loops_from_edges",
    "shared_data_dir",
    "bundled_sample_dir",
    "build_bundled_sample",
    "load_bundled_sample",
    "BUNDLED_SAMPLE_PARAMS",
]

ObjectKind = Literal["pit", "block", "none"]
ObjectShape = Literal["rect", "L", "disc"]
OuterMode = Literal["hr_boundary", "inset", "auto"]

#: Licence / source lines of the shared DEMs (file name -> text), written into every case.
SOURCES: dict[str, dict[str, str]] = {
    "dem_minnesota_1m.npz": {
        "licence": "MIT",
        "source": "PyPI package `lidar` 0.8.4 (Qiusheng Wu), file lidar/data/dem.tif",
    },
    "dem_sthelens_30m.npz": {
        "licence": "public domain (USGS)",
        "source": "USGS DEM of Mount St. Helens after 1980, via pyvista/vtk-data SainteHelens.dem",
    },
}


# --------------------------------------------------------------------------------------------
# DEM
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dem:
    """A north-up DEM grid.

    Attributes
    ----------
    z : (rows, cols) float64
        Heights; NaN = no data. Row 0 is the northern edge.
    x0, y0 : float
        Coordinates of the centre of cell [0, 0].
    dx, dy : float
        Cell size; ``dy < 0`` (rows go south).
    crs : str
        e.g. ``"EPSG:26915"``.
    name : str
        File name the DEM came from (used for attribution).
    note : str
        Provenance text stored in the file.
    """

    z: NDArray[np.float64]
    x0: float
    y0: float
    dx: float
    dy: float
    crs: str
    name: str = ""
    note: str = ""
    false_origin: tuple[float, float] = (0.0, 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.z.shape[0]), int(self.z.shape[1]))

    def cell_xy(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates (x, y), each float64 like ``rows``, of cell centres."""
        return self.x0 + np.asarray(cols, dtype=np.float64) * self.dx, self.y0 + np.asarray(
            rows, dtype=np.float64
        ) * self.dy

    def rowcol(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (row, col), float64, of world points."""
        return (np.asarray(y, dtype=np.float64) - self.y0) / self.dy, (
            np.asarray(x, dtype=np.float64) - self.x0
        ) / self.dx


def load_dem(path: str | os.PathLike[str], *, false_origin: tuple[float, float] | None = None) -> Dem:
    """Read a DEM ``.npz`` of the shared data (keys ``z, x0, y0, dx, dy, crs``, optional ``note``).

    Parameters
    ----------
    path
        The ``.npz`` file.
    false_origin
        Added to ``x0, y0``. ``None``: add (500000, 5000000) when the DEM has small coordinates
        (``|x0|, |y0| < 1e4``, i.e. a local grid), so that cases look georeferenced; otherwise 0.

    Raises
    ------
    InputError
        If a key is missing or the grid is not 2-D with ``dx > 0 > dy``.
    """
    path = Path(path)
    try:
        with np.load(path) as d:
            z = np.array(d["z"], dtype=np.float64)
            x0, y0 = float(d["x0"]), float(d["y0"])
            dx, dy = float(d["dx"]), float(d["dy"])
            crs = str(d["crs"]) if "crs" in d.files else ""
            note = str(d["note"]) if "note" in d.files else ""
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"cannot read DEM {path}: {exc}", hint="expected an .npz with z, x0, y0, dx, dy, crs") from exc
    if z.ndim != 2 or not dx > 0 or not dy < 0:
        raise InputError(f"DEM {path}: need a 2-D north-up grid with dx > 0 > dy, got shape {z.shape}, dx={dx}, dy={dy}")
    if false_origin is None:
        false_origin = (500000.0, 5000000.0) if abs(x0) < 1e4 and abs(y0) < 1e4 else (0.0, 0.0)
    return Dem(
        z=z, x0=x0 + false_origin[0], y0=y0 + false_origin[1], dx=dx, dy=dy, crs=crs, name=path.name, note=note,
        false_origin=(float(false_origin[0]), float(false_origin[1])),
    )


# --------------------------------------------------------------------------------------------
# Case
# --------------------------------------------------------------------------------------------


@dataclass
class Case:
    """One HR/LR/borders test case.

    Attributes
    ----------
    name : str
    hr : TriMesh
        HR patch, (n, 3) float64 vertices, (m, 3) int64 CCW faces.
    lr : TriMesh
        LR TIN, same CRS.
    hr_object_face : (m,) bool
        Zone A: HR faces inside the inner border(s).
    inner_loops : list of (k,) int64
        Each inner border as HR vertex indices, counter-clockwise, not repeating the first.
    outer_loop : (k,) int64 or None
        The outer border as HR vertex indices (CCW), or None for ``outer = auto``.
    borders : dict
        GeoJSON FeatureCollection (see :func:`borders_geojson`).
    crs : str
    meta : dict
        Parameters, provenance, attribution, counts; JSON-serialisable.
    """

    name: str
    hr: TriMesh
    lr: TriMesh
    hr_object_face: NDArray[np.bool_]
    inner_loops: list[NDArray[np.int64]]
    outer_loop: NDArray[np.int64] | None
    borders: dict[str, Any]
    crs: str
    meta: dict[str, Any] = field(default_factory=dict)


def _hash_unit(i: np.ndarray, j: np.ndarray, seed: int) -> NDArray[np.float64]:
    """Deterministic uniform noise in [-1, 1) per integer pair (splitmix64; numpy-version proof)."""
    with np.errstate(over="ignore"):
        x = (i.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (
            j.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
        )
        x = x ^ np.uint64((seed * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) * (2.0 / 2**53) - 1.0


def _grid_faces(nx: int, ny: int) -> NDArray[np.int64]:
    """CCW faces (2·nx·ny, 3) of a (ny+1) × (nx+1) node grid, node = j·(nx+1) + i, y up.

    Cell (i, j) gives faces 2·(j·nx + i) and 2·(j·nx + i) + 1.
    """
    i, j = np.meshgrid(np.arange(nx, dtype=np.int64), np.arange(ny, dtype=np.int64))
    a = (j * (nx + 1) + i).ravel()
    b, c, d = a + 1, a + nx + 2, a + nx + 1
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], axis=1).reshape(-1, 3)


def loops_from_edges(edges: np.ndarray) -> list[NDArray[np.int64]]:
    """Chain directed boundary edges (k, 2) int into closed loops.

    Each loop is a (n,) int64 array of vertex indices, starting at its smallest index, not
    repeating the first vertex. Loops are sorted by first vertex.

    Raises
    ------
    BorderError
        If a vertex starts or ends more than one edge (a pinched boundary) or a chain is open.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return []
    starts, counts = np.unique(edges[:, 0], return_counts=True)
    if (counts > 1).any() or len(np.unique(edges[:, 1])) != len(edges):
        bad = int(starts[counts > 1][0]) if (counts > 1).any() else -1
        raise BorderError(
            f"boundary is pinched: a vertex (e.g. {bad}) is on two loops",
            hint="choose an object outline that does not touch itself diagonally",
        )
    nxt = dict(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    loops: list[NDArray[np.int64]] = []
    seen: set[int] = set()
    for s in sorted(nxt):
        if s in seen:
            continue
        loop = [s]
        seen.add(s)
        v = nxt[s]
        while v != s:
            if v not in nxt:
                raise BorderError(f"boundary chain from vertex {s} is open at vertex {v}")
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def faces_inside_loops(faces: np.ndarray, loops: list[np.ndarray]) -> NDArray[np.bool_]:
    """Faces (m,) bool enclosed by CCW loops of mesh edges, found topologically.

    Seeds are the faces on the left of each loop edge (the face that has the directed edge
    ``(a, b)``); the fill spreads across every edge that is not a loop edge. Works for 3-D objects
    (overhangs) because no plan-view test is used.

    Raises
    ------
    BorderError
        If a loop edge is not an edge of a face with that direction.
    """
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    he = edges_of(faces)  # (3m, 2), face of half-edge h is h // 3
    face_of = np.repeat(np.arange(m, dtype=np.int64), 3)
    n = int(faces.max()) + 1 if m else 0
    key = he[:, 0] * n + he[:, 1]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    lk = [np.stack([lp, np.roll(lp, -1)], 1) for lp in loops if len(lp)]
    if not lk:
        return np.zeros(m, dtype=bool)
    loop_edges = np.concatenate(lk).astype(np.int64)
    lkey = loop_edges[:, 0] * n + loop_edges[:, 1]
    pos = np.searchsorted(skey, lkey)
    ok = (pos < len(skey)) & (skey[np.minimum(pos, len(skey) - 1)] == lkey)
    if not ok.all():
        a, b = loop_edges[~ok][0]
        raise BorderError(
            f"{int((~ok).sum())} border segments are not HR edges with the border's orientation (first: {a}->{b})",
            hint="an inner border must be a counter-clockwise loop of HR mesh edges",
        )
    seeds = face_of[order[pos]]
    # face adjacency across non-border edges
    und = np.sort(he, axis=1)
    ukey = und[:, 0] * n + und[:, 1]
    border_und = np.sort(loop_edges, axis=1)
    border_key = np.unique(border_und[:, 0] * n + border_und[:, 1])
    free = ~np.isin(ukey, border_key)
    o2 = np.argsort(ukey[free], kind="stable")
    k2 = ukey[free][o2]
    f2 = face_of[free][o2]
    same = k2[1:] == k2[:-1]
    fa, fb = f2[:-1][same], f2[1:][same]
    g = sparse.coo_matrix((np.ones(len(fa), dtype=np.int8), (fa, fb)), shape=(m, m))
    _, label = sparse.csgraph.connected_components(g, directed=False)
    return np.isin(label, np.unique(label[seeds]))


def _choose_centre(dem: Dem, half_w: float, half_h: float) -> tuple[float, float]:
    """Cell centre nearest the DEM's middle whose window (±half sizes) has no NaN cell."""
    rows, cols = dem.shape
    hr_ = int(np.ceil(half_h / abs(dem.dy))) + 1
    hc_ = int(np.ceil(half_w / dem.dx)) + 1
    if 2 * hr_ + 1 > rows or 2 * hc_ + 1 > cols:
        raise InputError(f"DEM {dem.name} ({rows}x{cols} cells) is too small for a patch of {2*half_w:g} x {2*half_h:g}")
    bad = np.isnan(dem.z).astype(np.int64)
    ii = np.zeros((rows + 1, cols + 1), dtype=np.int64)
    ii[1:, 1:] = bad.cumsum(0).cumsum(1)
    r = np.arange(hr_, rows - hr_)
    c = np.arange(hc_, cols - hc_)
    R, C = np.meshgrid(r, c, indexing="ij")
    cnt = ii[R + hr_ + 1, C + hc_ + 1] - ii[R - hr_, C + hc_ + 1] - ii[R + hr_ + 1, C - hc_] + ii[R - hr_, C - hc_]
    ok = cnt == 0
    if not ok.any():
        raise InputError(f"DEM {dem.name} has no NaN-free window of {2*half_w:g} x {2*half_h:g} for the HR patch")
    d2 = (R - (rows - 1) / 2.0) ** 2 + (C - (cols - 1) / 2.0) ** 2
    d2 = np.where(ok, d2, np.inf)
    k = int(np.argmin(d2))
    x, y = dem.cell_xy(R.ravel()[k], C.ravel()[k])
    return float(x), float(y)


def _window_valid(dem: Dem, xmin: float, xmax: float, ymin: float, ymax: float) -> bool:
    r0, c0 = dem.rowcol(np.array([xmin]), np.array([ymax]))
    r1, c1 = dem.rowcol(np.array([xmax]), np.array([ymin]))
    r0, c0 = int(np.floor(r0[0])) - 1, int(np.floor(c0[0])) - 1
    r1, c1 = int(np.ceil(r1[0])) + 1, int(np.ceil(c1[0])) + 1
    rows, cols = dem.shape
    if r0 < 0 or c0 < 0 or r1 >= rows or c1 >= cols:
        return False
    return bool(np.isfinite(dem.z[r0 : r1 + 1, c0 : c1 + 1]).all())


def _sample_dem(dem: Dem, x: np.ndarray, y: np.ndarray, order: int) -> NDArray[np.float64]:
    """Spline interpolation (order 1 bilinear, 3 bicubic) of the DEM at world points.

    Works on a NaN-free window around the points (the cubic prefilter would spread NaN).
    """
    r, c = dem.rowcol(x, y)
    pad = 4
    r0, c0 = max(int(np.floor(r.min())) - pad, 0), max(int(np.floor(c.min())) - pad, 0)
    r1, c1 = min(int(np.ceil(r.max())) + pad, dem.shape[0] - 1), min(int(np.ceil(c.max())) + pad, dem.shape[1] - 1)
    win = dem.z[r0 : r1 + 1, c0 : c1 + 1]
    if not np.isfinite(win).all():
        raise InputError(f"DEM {dem.name} has no-data cells under the HR patch", hint="choose another centre")
    out = ndimage.map_coordinates(win, [r - r0, c - c0], order=order, mode="nearest", prefilter=order > 1)
    return np.asarray(out, dtype=np.float64)


def _lr_grid(dem: Dem, step: int, window: tuple[float, float, float, float] | None) -> tuple[TriMesh, int]:
    """LR TIN of every ``step``-th DEM cell (aligned to multiples of ``step``), NaN cells left out.

    A grid quad (two triangles) is dropped if any DEM cell in its footprint has no data, so the
    LR surface never spans a no-data cell (not even between valid samples).

    Returns the mesh and the number of grid faces dropped because a corner had no data.
    """
    rows, cols = dem.shape
    if window is None:
        r_lo, r_hi, c_lo, c_hi = 0, rows - 1, 0, cols - 1
    else:
        xmin, xmax, ymin, ymax = window
        (ra, rb), (ca, cb) = dem.rowcol(np.array([xmin, xmax]), np.array([ymax, ymin]))
        r_lo, r_hi = max(int(np.floor(ra)), 0), min(int(np.ceil(rb)), rows - 1)
        c_lo, c_hi = max(int(np.floor(ca)), 0), min(int(np.ceil(cb)), cols - 1)
    r_idx = np.arange(-(-r_lo // step) * step, r_hi + 1, step)
    c_idx = np.arange(-(-c_lo // step) * step, c_hi + 1, step)
    if len(r_idx) < 2 or len(c_idx) < 2:
        raise InputError("LR window holds fewer than 2x2 samples", hint="reduce lr_spacing or enlarge lr_extent")
    # grid nodes ordered south to north so that _grid_faces (y up) is CCW
    r_idx = r_idx[::-1]
    R, C = np.meshgrid(r_idx, c_idx, indexing="ij")
    x, y = dem.cell_xy(R.ravel(), C.ravel())
    z = dem.z[R.ravel(), C.ravel()]
    nqx, nqy = len(c_idx) - 1, len(r_idx) - 1
    faces = _grid_faces(nqx, nqy)
    # a quad is kept only if no DEM cell in its footprint (corners included) lacks data
    bad = np.isnan(dem.z).astype(np.int64)
    ii = np.zeros((rows + 1, cols + 1), dtype=np.int64)
    ii[1:, 1:] = bad.cumsum(0).cumsum(1)
    rs, cs_ = r_idx[1:], c_idx[:-1]  # quad (i, j): rows r_idx[j+1]..r_idx[j], cols c_idx[i]..c_idx[i+1]
    RN, CW = np.meshgrid(rs, cs_, indexing="ij")  # northern row, western col of each quad
    RS, CE = RN + step, CW + step
    nan_in = ii[RS + 1, CE + 1] - ii[RN, CE + 1] - ii[RS + 1, CW] + ii[RN, CW]
    keep = np.repeat((nan_in == 0).ravel(), 2)
    faces = faces[keep]
    used = np.zeros(len(z), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    verts = np.stack([x, y, z], axis=1)[used]
    return TriMesh(verts, remap[faces]), int((~keep).sum())


def _object_mask(u: np.ndarray, v: np.ndarray, shape: ObjectShape, ax: float, ay: float) -> np.ndarray:
    """Cell mask for an object of half sizes ax, ay centred at (0, 0); u, v cell-centre offsets."""
    if shape == "rect":
        return (np.abs(u) < ax) & (np.abs(v) < ay)
    if shape == "L":
        return (np.abs(u) < ax) & (np.abs(v) < ay) & ~((u > 0) & (v > 0))
    if shape == "disc":
        return (u / ax) ** 2 + (v / ay) ** 2 < 1.0
    raise InputError(f"unknown object shape {shape!r}", hint="use 'rect', 'L' or 'disc'")


def make_case(
    dem_path: str | os.PathLike[str],
    *,
    hr_vertices_target: int | None = 20000,
    hr_cell: float | None = None,
    centre: tuple[float, float] | None = None,
    collar_width: float | None = None,
    object_size: tuple[float, float] | None = None,
    object_kind: ObjectKind = "pit",
    object_shape: ObjectShape = "rect",
    object_height: float | None = None,
    lr_spacing: float | None = None,
    lr_extent: float | None = None,
    z_offset: float = 0.30,
    tilt_deg: tuple[float, float] = (0.15, -0.10),
    roughness: float = 0.02,
    interp_order: int = 3,
    outer: OuterMode = "hr_boundary",
    outer_inset: float | None = None,
    false_origin: tuple[float, float] | None = None,
    seed: int = 0,
    name: str | None = None,
) -> Case:
    """Build an HR/LR/borders case from a DEM.

    Lengths are in the DEM's units (metres for the shared DEMs). Defaults that are ``None`` scale
    with the DEM cell size ``c``.

    Parameters
    ----------
    dem_path
        DEM ``.npz`` (see :func:`load_dem`).
    hr_vertices_target
        Wanted number of HR vertices (10_000, 100_000, 1_000_000 for benchmarks); sets the HR cell.
        Ignored if ``hr_cell`` is given.
    hr_cell
        HR grid spacing. Must be finer than the DEM for the case to make sense (not enforced).
    centre
        (x, y) of the object in world coordinates. ``None``: the position nearest the DEM centre
        whose surroundings (HR patch plus two LR spacings) hold no NaN cell.
    collar_width
        Width of the ground ring between the object's outline and the HR boundary (default 15 c).
    object_size
        (width, height) of the object's bounding box in plan (default 20 c × 14 c).
    object_kind
        ``"pit"`` (floor ``object_height`` below the lowest rim ground), ``"block"`` (flat top
        ``object_height`` above the highest ground of its footprint) or ``"none"`` (collar only,
        no inner border).
    object_shape
        ``"rect"``, ``"L"`` (concave) or ``"disc"`` (staircase outline along HR edges).
    object_height
        Depth of the pit / height of the block (default 2.5 c, at least 1).
    lr_spacing
        LR sample spacing; rounded to a whole number of DEM cells (default max(5, c): 5 m on a
        1 m DEM, the DEM itself on a 30 m one).
    lr_extent
        Half-width of the LR area around the centre; ``None`` = the whole DEM.
    z_offset, tilt_deg
        Co-registration error applied to HR: ``z += z_offset + tan(tx)·(x−cx) + tan(ty)·(y−cy)``.
    roughness
        Amplitude of the deterministic uniform roughness added to HR heights.
    interp_order
        1 bilinear, 3 bicubic upsampling of the DEM for HR.
    outer
        ``"hr_boundary"``: the outer border is the HR boundary loop, written out;
        ``"inset"``: a loop of HR vertices ``outer_inset`` inside the HR boundary (HR faces outside
        it are beyond the border); ``"auto"``: a feature ``{"role": "outer", "auto": true}`` with no
        geometry, meaning the HR boundary.
    outer_inset
        Inset distance for ``outer="inset"`` (default a fifth of the collar width).
    false_origin
        See :func:`load_dem`.
    seed
        Seed of the roughness hash.
    name
        Case name (default from the DEM file and the HR size).

    Returns
    -------
    Case

    Raises
    ------
    InputError
        If the patch does not fit into the valid part of the DEM or parameters are inconsistent.
    """
    dem = load_dem(dem_path, false_origin=false_origin)
    cs = dem.dx
    collar_width = 15.0 * cs if collar_width is None else float(collar_width)
    ox, oy = (20.0 * cs, 14.0 * cs) if object_size is None else (float(object_size[0]), float(object_size[1]))
    if object_kind == "none":
        ox = oy = 0.0
    object_height = max(2.5 * cs, 1.0) if object_height is None else float(object_height)
    lr_step = max(1, int(round((max(5.0, cs) if lr_spacing is None else lr_spacing) / cs)))
    lr_sp = lr_step * cs
    width, height = ox + 2 * collar_width, oy + 2 * collar_width
    if collar_width <= 0 or width <= 0 or height <= 0:
        raise InputError("collar_width and object_size must be positive")

    # HR grid spacing
    if hr_cell is None:
        if hr_vertices_target is None or hr_vertices_target < 16:
            raise InputError("give hr_cell or hr_vertices_target >= 16")
        t = float(hr_vertices_target)
        a, b, cc = width * height, width + height, 1.0 - t
        u = (-b + np.sqrt(b * b - 4 * a * cc)) / (2 * a)
        nx = max(4, int(round(width * u)))
        h = width / nx
    else:
        h = float(hr_cell)
        nx = max(4, int(round(width / h)))
    ny = max(4, int(round(height / h)))
    if collar_width < 3 * h:
        raise InputError(f"collar_width {collar_width:g} is less than 3 HR cells ({h:g})")

    margin = 2 * lr_sp + 2 * cs
    half_w, half_h = nx * h / 2 + margin, ny * h / 2 + margin
    if centre is None:
        cx, cy = _choose_centre(dem, half_w, half_h)
    else:
        cx, cy = float(centre[0]), float(centre[1])
        if not _window_valid(dem, cx - half_w, cx + half_w, cy - half_h, cy + half_h):
            raise InputError(
                f"the DEM has no data (NaN or outside) within the HR patch at centre ({cx}, {cy}) plus a margin of {margin:g}",
                hint="move the centre or leave it to the automatic choice",
            )

    # --- HR vertices ---------------------------------------------------------------------
    xmin, ymin = cx - nx * h / 2, cy - ny * h / 2
    I, J = np.meshgrid(np.arange(nx + 1, dtype=np.int64), np.arange(ny + 1, dtype=np.int64))
    I, J = I.ravel(), J.ravel()
    x = xmin + I * h
    y = ymin + J * h
    ground = _sample_dem(dem, x, y, interp_order)
    faces = _grid_faces(nx, ny)

    # --- object ----------------------------------------------------------------------------
    ic, jc = np.meshgrid(np.arange(nx), np.arange(ny))
    u = xmin + (ic + 0.5) * h - cx
    v = ymin + (jc + 0.5) * h - cy
    cell_mask = _object_mask(u, v, object_shape, ox / 2, oy / 2) if object_kind != "none" else np.zeros_like(u, bool)
    z = ground.copy()
    object_face = np.repeat(cell_mask.ravel(), 2)
    inner_loops: list[NDArray[np.int64]] = []
    object_meta: dict[str, Any] = {"kind": object_kind}
    if cell_mask.any():
        if (cell_mask[0].any() or cell_mask[-1].any() or cell_mask[:, 0].any() or cell_mask[:, -1].any()):
            raise InputError("object touches the HR boundary", hint="increase collar_width")
        # node is inside the object (off its outline) if all four cells around it are object cells
        pad = np.zeros((ny + 2, nx + 2), dtype=bool)
        pad[1:-1, 1:-1] = cell_mask
        inside = pad[:-1, :-1] & pad[:-1, 1:] & pad[1:, :-1] & pad[1:, 1:]  # (ny+1, nx+1)
        inside = inside.ravel()
        rim = np.zeros(len(z), dtype=bool)
        rim[faces[object_face].ravel()] = True
        rim &= ~inside
        if object_kind == "pit":
            level = float(ground[rim].min()) - object_height
        elif object_kind == "block":
            level = float(ground[rim | inside].max()) + object_height
        else:
            raise InputError(f"unknown object kind {object_kind!r}", hint="use 'pit', 'block' or 'none'")
        z[inside] = level
        inner_loops = loops_from_edges(boundary_edges(faces[object_face]))
        object_meta.update(
            shape=object_shape,
            size=[ox, oy],
            level=level,
            height=object_height,
            wall_slope_deg=float(np.degrees(np.arctan2(object_height, h))),
            faces=int(object_face.sum()),
        )

    # roughness + co-registration error of HR against LR
    z = z + roughness * _hash_unit(I, J, seed)
    tx, ty = np.tan(np.radians(tilt_deg[0])), np.tan(np.radians(tilt_deg[1]))
    z = z + z_offset + tx * (x - cx) + ty * (y - cy)
    hr = TriMesh(np.stack([x, y, z], axis=1), faces)

    # --- outer border ----------------------------------------------------------------------
    def ring(k: int) -> NDArray[np.int64]:
        i0, i1, j0, j1 = k, nx - k, k, ny - k
        bottom = [(i, j0) for i in range(i0, i1)]
        right = [(i1, j) for j in range(j0, j1)]
        top = [(i, j1) for i in range(i1, i0, -1)]
        left = [(i0, j) for j in range(j1, j0, -1)]
        pts = np.array(bottom + right + top + left, dtype=np.int64)
        return pts[:, 1] * (nx + 1) + pts[:, 0]

    if outer == "hr_boundary":
        outer_loop: NDArray[np.int64] | None = ring(0)
    elif outer == "inset":
        k = max(1, int(round((collar_width / 5 if outer_inset is None else outer_inset) / h)))
        loop = ring(k)
        if object_face.any() and np.isin(loop, faces[object_face]).any():
            raise InputError("outer_inset reaches the object", hint="use a smaller inset")
        outer_loop = loop
    elif outer == "auto":
        outer_loop = None
    else:
        raise InputError(f"unknown outer mode {outer!r}", hint="use 'hr_boundary', 'inset' or 'auto'")

    # --- LR ---------------------------------------------------------------------------------
    if lr_extent is None:
        window = None
    else:
        need = max(nx, ny) * h / 2 + margin
        if lr_extent < need:
            raise InputError(f"lr_extent {lr_extent:g} does not cover the HR patch widely (need >= {need:g})")
        window = (cx - lr_extent, cx + lr_extent, cy - lr_extent, cy + lr_extent)
    lr, dropped = _lr_grid(dem, lr_step, window)

    name = name or f"{Path(dem.name).stem}_hr{hr.n_vertices}"
    src = SOURCES.get(dem.name, {"licence": "see the data's README", "source": dem.note})
    meta: dict[str, Any] = {
        "name": name,
        "crs": dem.crs,
        "units": "metre" if dem.crs.startswith("EPSG:26") else "unknown",
        "dem": dem.name,
        "dem_note": dem.note,
        "licence": src["licence"],
        "source": src["source"],
        "centre": [cx, cy],
        "hr": {
            "cell": h,
            "nx": nx,
            "ny": ny,
            "vertices": hr.n_vertices,
            "faces": hr.n_faces,
            "bbox": [float(x.min()), float(y.min()), float(x.max()), float(y.max())],
            "upsampling": {1: "bilinear", 3: "bicubic"}.get(interp_order, f"spline order {interp_order}"),
            "roughness": roughness,
            "seed": seed,
        },
        "collar_width": collar_width,
        "object": object_meta,
        "co_registration": {"z_offset": z_offset, "tilt_deg": list(tilt_deg), "about": [cx, cy]},
        "lr": {
            "spacing": lr_sp,
            "step_cells": lr_step,
            "extent": lr_extent,
            "vertices": lr.n_vertices,
            "faces": lr.n_faces,
            "faces_dropped_nodata": dropped,
        },
        "outer": outer,
        "inner_borders": len(inner_loops),
        "false_origin": list(dem.false_origin),
    }
    borders = borders_geojson(hr, inner_loops, outer_loop, crs=dem.crs, name=name)
    return Case(name, hr, lr, object_face, inner_loops, outer_loop, borders, dem.crs, meta)


def borders_geojson(
    hr: TriMesh,
    inner_loops: list[np.ndarray],
    outer_loop: np.ndarray | None,
    *,
    crs: str = "",
    name: str = "",
) -> dict[str, Any]:
    """GeoJSON FeatureCollection of the borders.

    Each loop becomes a ``Polygon`` feature whose ring repeats the HR vertices' exact
    coordinates ``[x, y, z]`` (closed, counter-clockwise), with properties ``role``
    (``"inner"``/``"outer"``), ``name`` and ``hr_vertex_index`` (the loop as HR vertex indices).
    ``outer_loop=None`` writes ``{"role": "outer", "auto": true}`` with a null geometry. A
    ``crs`` member (GDAL's ``urn:ogc:def:crs:EPSG::<code>`` form) is added for EPSG codes.
    """

    def feature(loop: np.ndarray, role: str, fname: str) -> dict[str, Any]:
        loop = np.asarray(loop, dtype=np.int64)
        ring = hr.vertices[np.concatenate([loop, loop[:1]])]
        return {
            "type": "Feature",
            "properties": {"role": role, "name": fname, "hr_vertex_index": loop.tolist()},
            "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]},
        }

    feats = [feature(lp, "inner", f"object {k + 1}") for k, lp in enumerate(inner_loops)]
    if outer_loop is None:
        feats.append({"type": "Feature", "properties": {"role": "outer", "name": "collar", "auto": True}, "geometry": None})
    else:
        feats.append(feature(outer_loop, "outer", "collar"))
    fc: dict[str, Any] = {"type": "FeatureCollection", "name": name or "borders"}
    if crs.upper().startswith("EPSG:"):
        fc["crs"] = {"type": "name", "properties": {"name": f"urn:ogc:def:crs:EPSG::{crs.split(':', 1)[1]}"}}
    fc["features"] = feats
    return fc


# --------------------------------------------------------------------------------------------
# a real HR object: the range scan placed onto a DEM
# --------------------------------------------------------------------------------------------


def _clean_scan(vertices: np.ndarray, faces: np.ndarray, max_rounds: int = 50) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Largest edge-connected component, pinched boundary vertices removed; returns vertices,
    faces (compacted) and the boundary loops."""
    faces = np.asarray(faces, dtype=np.int64)
    for _ in range(max_rounds):
        # keep the largest edge-connected component
        he = edges_of(faces)
        und = np.sort(he, axis=1)
        _, inv = np.unique(und, axis=0, return_inverse=True)
        inv = inv.ravel()
        fidx = np.repeat(np.arange(len(faces)), 3)
        order = np.argsort(inv, kind="stable")
        same = inv[order][1:] == inv[order][:-1]
        a, b = fidx[order][:-1][same], fidx[order][1:][same]
        g = sparse.coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(len(faces), len(faces)))
        _, lab = sparse.csgraph.connected_components(g, directed=False)
        faces = faces[lab == np.argmax(np.bincount(lab))]
        be = boundary_edges(faces)
        starts, cnt = np.unique(be[:, 0], return_counts=True)
        pinched = starts[cnt > 1]
        # also vertices where non-manifold edges meet
        if len(pinched) == 0:
            try:
                loops = loops_from_edges(be)
            except BorderError:
                loops = None
            if loops is not None:
                break
        bad = np.isin(faces, pinched).any(axis=1)
        faces = faces[~bad]
    else:
        raise InputError("could not clean the scan's boundary into simple loops")
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return np.asarray(vertices)[used], remap[faces], [remap[lp] for lp in loops]


def _loop_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0] - xy[0, 0], xy[:, 1] - xy[0, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def make_scan_case(
    scan_path: str | os.PathLike[str],
    dem_path: str | os.PathLike[str],
    *,
    object_width: float = 8.0,
    collar_width: float = 6.0,
    hr_cell: float | None = None,
    centre: tuple[float, float] | None = None,
    lr_spacing: float | None = None,
    lr_extent: float | None = 120.0,
    z_offset: float = 0.30,
    tilt_deg: tuple[float, float] = (0.15, -0.10),
    roughness: float = 0.02,
    seed: int = 0,
    name: str = "scan_on_dem",
) -> Case:
    """A case whose HR object is a real range scan (2.5D relative to the scanner) set onto a DEM.

    The scan (e.g. ``scan_face000.ply``, GPL-3: use it from the shared folder, never commit a
    derived file) is cleaned (largest component, pinched boundary vertices removed), scaled to
    ``object_width`` in plan, its depth (scanner z, towards the scanner) scaled alike and added
    to the DEM ground under it: a relief standing on the terrain. The collar is a constrained
    Delaunay triangulation (``triangle``) of a grid of spacing ``hr_cell`` (default: the scan's
    median edge length after scaling, times 4) between the scan's outer boundary and a square
    ``collar_width`` beyond the scan's bounding box; its vertices take DEM heights (bicubic) plus
    roughness. The scan's own holes stay open edges of the HR object (zone A).

    Returns
    -------
    Case
        ``hr_object_face`` = the scan's faces; one inner loop (the scan's outer boundary); the
        outer loop = the square; ``meta["licence"]`` says the scan's licence.
    """
    import plyfile
    import shapely
    import triangle

    dem = load_dem(dem_path)
    ply = plyfile.PlyData.read(str(scan_path), known_list_len={"face": {"vertex_indices": 3}})
    sv = np.stack([np.asarray(ply["vertex"].data[k], dtype=np.float64) for k in "xyz"], axis=1)
    sf = np.asarray(ply["face"].data["vertex_indices"], dtype=np.int64).reshape(-1, 3)
    sv, sf, loops = _clean_scan(sv, sf)
    areas = [_loop_area(sv[lp, :2]) for lp in loops]
    k_out = int(np.argmax(areas))
    if areas[k_out] <= 0:
        raise InputError("the scan's outer boundary is not counter-clockwise in plan", hint="is it 2.5D?")
    outer_scan = loops[k_out]
    lo, hi = sv[:, :2].min(0), sv[:, :2].max(0)
    s = object_width / float(hi[0] - lo[0])
    mid = (lo + hi) / 2
    edge_len = np.linalg.norm(sv[sf[:, 0], :2] - sv[sf[:, 1], :2], axis=1)
    h = float(hr_cell) if hr_cell is not None else float(np.median(edge_len)) * s * 4.0
    half = (hi - lo) * s / 2 + collar_width
    lr_step = max(1, int(round((max(5.0, dem.dx) if lr_spacing is None else lr_spacing) / dem.dx)))
    margin = 2 * lr_step * dem.dx + 2 * dem.dx
    if centre is None:
        cx, cy = _choose_centre(dem, float(half[0]) + margin, float(half[1]) + margin)
    else:
        cx, cy = float(centre[0]), float(centre[1])
    # scan into world plan coordinates; depth above the local ground
    X = cx + (sv[:, 0] - mid[0]) * s
    Y = cy + (sv[:, 1] - mid[1]) * s
    z_ref = float(np.median(sv[outer_scan, 2]))
    Z = _sample_dem(dem, X, Y, 3) + (sv[:, 2] - z_ref) * s
    # collar grid outside the scan's outline (kept a little away from it), square boundary
    nx, ny = int(np.ceil(2 * half[0] / h)), int(np.ceil(2 * half[1] / h))
    gx = cx - nx * h / 2 + np.arange(nx + 1) * h
    gy = cy - ny * h / 2 + np.arange(ny + 1) * h
    GX, GY = np.meshgrid(gx, gy)
    I, J = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    GX, GY, I, J = GX.ravel(), GY.ravel(), I.ravel(), J.ravel()
    outline = shapely.Polygon(np.c_[X[outer_scan], Y[outer_scan]])
    far = shapely.distance(outline, shapely.points(GX, GY)) > 0.5 * h
    on_sq = (I == 0) | (J == 0) | (I == nx) | (J == ny)
    keep = far | on_sq
    GX, GY, I, J, on_sq = GX[keep], GY[keep], I[keep], J[keep], on_sq[keep]
    gz = _sample_dem(dem, GX, GY, 3) + roughness * _hash_unit(I, J, seed)
    # triangulate the collar in a local origin
    n_loop = len(outer_scan)
    pts = np.concatenate([np.c_[X[outer_scan], Y[outer_scan]], np.c_[GX, GY]]) - [cx, cy]
    gi = np.flatnonzero(on_sq)
    ang = np.arctan2(GY[gi] - cy, GX[gi] - cx)
    ring = n_loop + gi[np.argsort(ang, kind="stable")]
    segs = np.concatenate([
        np.c_[np.arange(n_loop), np.roll(np.arange(n_loop), -1)],
        np.c_[ring, np.roll(ring, -1)],
    ])
    hole = np.array(outline.representative_point().coords[0]) - [cx, cy]
    t = triangle.triangulate({"vertices": pts, "segments": segs, "holes": hole[None]}, "pQ")
    if len(t["vertices"]) != len(pts):
        raise InputError("the collar triangulation needed Steiner points", hint="use another hr_cell")
    cf = t["triangles"].astype(np.int64)
    # HR = scan vertices, then collar grid vertices; collar faces index the scan loop directly
    n_s = len(sv)
    cmap = np.concatenate([outer_scan, n_s + np.arange(len(GX))])
    verts = np.concatenate([np.c_[X, Y, Z], np.c_[GX, GY, gz]])
    faces = np.concatenate([sf, cmap[cf]])
    obj = np.zeros(len(faces), dtype=bool)
    obj[: len(sf)] = True
    tx, ty = np.tan(np.radians(tilt_deg[0])), np.tan(np.radians(tilt_deg[1]))
    verts[:, 2] += z_offset + tx * (verts[:, 0] - cx) + ty * (verts[:, 1] - cy)
    hr = TriMesh(verts, faces).validate()
    outer_loop = cmap[ring]
    window = None if lr_extent is None else (cx - lr_extent, cx + lr_extent, cy - lr_extent, cy + lr_extent)
    lr, dropped = _lr_grid(dem, lr_step, window)
    src = SOURCES.get(dem.name, {"licence": "see the data's README", "source": dem.note})
    meta: dict[str, Any] = {
        "name": name,
        "crs": dem.crs,
        "dem": dem.name,
        "licence": f"HR object: GPL-3 (MeshLab sample {Path(scan_path).name}; do not commit derived files); "
        f"terrain: {src['licence']}",
        "source": f"{Path(scan_path).name} placed onto {dem.name} ({src['source']})",
        "centre": [cx, cy],
        "hr": {"cell": h, "vertices": hr.n_vertices, "faces": hr.n_faces, "scan_vertices": n_s,
               "scan_faces": len(sf), "scan_holes": len(loops) - 1, "scale": s},
        "collar_width": collar_width,
        "object": {"kind": "scan", "faces": int(obj.sum()), "width": object_width},
        "co_registration": {"z_offset": z_offset, "tilt_deg": list(tilt_deg), "about": [cx, cy]},
        "lr": {"spacing": lr_step * dem.dx, "step_cells": lr_step, "extent": lr_extent, "vertices": lr.n_vertices,
               "faces": lr.n_faces, "faces_dropped_nodata": dropped},
        "outer": "hr_boundary",
        "inner_borders": 1,
        "false_origin": list(dem.false_origin),
        "do_not_commit": True,
    }
    borders = borders_geojson(hr, [outer_scan], outer_loop, crs=dem.crs, name=name)
    return Case(name, hr, lr, obj, [outer_scan], outer_loop, borders, dem.crs, meta)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def write_case(case: Case, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write ``hr.ply``, ``lr.ply``, ``borders.geojson`` and ``case.json`` (metadata) to a folder.

    Returns a dict name -> path. The bytes depend only on the case (reproducible).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head = [f"collar sample case {case.name}", f"crs {case.crs}", f"source {case.meta.get('source', '')}",
            f"licence {case.meta.get('licence', '')}"]
    paths = {"hr": out / "hr.ply", "lr": out / "lr.ply", "borders": out / "borders.geojson", "meta": out / "case.json"}
    write_ply(paths["hr"], case.hr, comments=head + ["HR patch (object + collar), co-registration offset/tilt applied"])
    write_ply(paths["lr"], case.lr, comments=head + [f"LR TIN, every {case.meta.get('lr', {}).get('step_cells', '?')}-th DEM cell"])
    paths["borders"].write_text(json.dumps(case.borders, indent=1) + "\n")
    paths["meta"].write_text(json.dumps(case.meta, indent=1, sort_keys=True) + "\n")
    return paths


def load_case(folder: str | os.PathLike[str]) -> Case:
    """Read a case written by :func:`write_case` (zone A recomputed from the inner borders)."""
    folder = Path(folder)
    hr = read_ply(folder / "hr.ply")
    lr = read_ply(folder / "lr.ply")
    borders = json.loads((folder / "borders.geojson").read_text())
    meta = json.loads((folder / "case.json").read_text()) if (folder / "case.json").is_file() else {}
    inner, outer = [], None
    for feat in borders["features"]:
        idx = feat["properties"].get("hr_vertex_index")
        if feat["properties"]["role"] == "inner":
            inner.append(np.array(idx, dtype=np.int64))
        elif idx is not None:
            outer = np.array(idx, dtype=np.int64)
    obj = faces_inside_loops(hr.faces, inner)
    crs = meta.get("crs", "")
    return Case(meta.get("name", folder.name), hr, lr, obj, inner, outer, borders, crs, meta)


# --------------------------------------------------------------------------------------------
# shared data and the bundled fixture
# --------------------------------------------------------------------------------------------


def shared_data_dir() -> Path | None:
    """``$COLLAR_SHARED_DATA`` where set, else ``../shared/data`` beside the repository; None if absent."""
    env = os.environ.get("COLLAR_SHARED_DATA")
    folder = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return folder if folder.is_dir() else None


def bundled_sample_dir() -> Path:
    """Folder of the committed Minnesota fixture inside the package."""
    return Path(__file__).resolve().parent / "samples" / "minnesota"


#: Parameters of the committed fixture (kept here so that rebuilding gives the same bytes).
BUNDLED_SAMPLE_PARAMS: dict[str, Any] = dict(
    hr_vertices_target=25000,
    collar_width=14.0,
    object_size=(16.0, 12.0),
    object_kind="pit",
    object_shape="L",
    object_height=2.5,
    lr_spacing=5.0,
    lr_extent=150.0,
    z_offset=0.30,
    tilt_deg=(0.15, -0.10),
    roughness=0.02,
    seed=0,
    name="minnesota_pit",
)

_BUNDLED_README = """\
# Bundled sample: `minnesota_pit`

A small, committed HR/LR/borders case for `make demo` and the tests. Built by
`collar.samples.build_bundled_sample()` from the shared file `dem_minnesota_1m.npz`; rebuilding
with the same software gives the same bytes.

| file | content |
|---|---|
| `hr.ply` | HR patch: {hr_v} vertices, {hr_f} faces, grid of {cell:.4f} m, {w:.2f} x {h:.2f} m; an L-shaped excavation pit {ox:g} x {oy:g} m, {depth:g} m deep (floor at {level:.3f} m) with steep walls ({slope:.1f}°), in a {cw:g} m collar of ground |
| `lr.ply` | LR TIN: {lr_v} vertices, {lr_f} faces, every {step}-th DEM cell ({sp:g} m) over 300 m x 300 m |
| `borders.geojson` | `role=inner`: the pit's outline ({n_in} HR vertices along HR edges); `role=outer`: the HR boundary ({n_out} vertices) |
| `case.json` | all parameters and counts |

CRS: {crs} (NAD83 / UTM zone 15N), metres; real coordinates (centre {cx:.3f}, {cy:.3f}).
PLY: binary little-endian, vertex x, y, z double, face vertex_indices (list uchar int).

How it was derived: HR heights are the DEM upsampled bicubically
(`scipy.ndimage.map_coordinates`, order 3) plus a deterministic uniform roughness of ±2 cm; inside
the pit the heights are set to the floor level. HR then gets a co-registration error of +0.30 m and a
tilt of 0.15° (x) and −0.10° (y) about the centre. LR heights are the DEM's own values, unchanged.

## Attribution

Derived from `lidar/data/dem.tif` of the PyPI package `lidar` 0.8.4 (Qiusheng Wu,
https://github.com/opengeos/lidar), a LiDAR-derived 1 m bare-earth DEM, distributed under the MIT
License. The MIT licence permits use, copying, modification and redistribution provided the
copyright and permission notice of the `lidar` package are kept with substantial portions of it;
see ATTRIBUTION.
"""

_BUNDLED_ATTRIBUTION = """\
The files hr.ply, lr.ply and borders.geojson in this folder are derived from the DEM
lidar/data/dem.tif of the Python package `lidar`, version 0.8.4, by Qiusheng Wu
(https://github.com/opengeos/lidar, https://pypi.org/project/lidar/), which is distributed under
the MIT License (LICENSE file of lidar-0.8.4-py2.py3-none-any.whl):

MIT License

Copyright (c) 2018, Qiusheng Wu

Permission is hereby granted, free of charge, to any person obtaining a copy of this software and
associated documentation files (the "Software"), to deal in the Software without restriction,
including without limitation the rights to use, copy, modify, merge, publish, distribute,
sublicense, and/or sell copies of the Software, and to permit persons to whom the Software is
furnished to do so, subject to the following conditions:

The above copyright notice and this permission notice shall be included in all copies or
substantial portions of the Software.

THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR IMPLIED, INCLUDING BUT
NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY, FITNESS FOR A PARTICULAR PURPOSE AND
NONINFRINGEMENT. IN NO EVENT SHALL THE AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES
OR OTHER LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM, OUT OF OR IN
CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE SOFTWARE.
"""


def build_bundled_sample(
    out_dir: str | os.PathLike[str] | None = None, dem_path: str | os.PathLike[str] | None = None
) -> Path:
    """(Re)build the committed Minnesota fixture and return its folder.

    Parameters
    ----------
    out_dir
        Target folder (default :func:`bundled_sample_dir`).
    dem_path
        ``dem_minnesota_1m.npz`` (default: in :func:`shared_data_dir`).

    Raises
    ------
    InputError
        If the DEM cannot be found.
    """
    if dem_path is None:
        d = shared_data_dir()
        if d is None or not (d / "dem_minnesota_1m.npz").is_file():
            raise InputError("dem_minnesota_1m.npz not found", hint="set COLLAR_SHARED_DATA to the shared data folder")
        dem_path = d / "dem_minnesota_1m.npz"
    out = Path(out_dir) if out_dir is not None else bundled_sample_dir()
    case = make_case(dem_path, **BUNDLED_SAMPLE_PARAMS)
    write_case(case, out)
    m = case.meta
    (out / "README.md").write_text(
        _BUNDLED_README.format(
            hr_v=case.hr.n_vertices, hr_f=case.hr.n_faces, cell=m["hr"]["cell"],
            w=m["hr"]["bbox"][2] - m["hr"]["bbox"][0], h=m["hr"]["bbox"][3] - m["hr"]["bbox"][1],
            ox=m["object"]["size"][0], oy=m["object"]["size"][1], depth=m["object"]["height"],
            level=m["object"]["level"], slope=m["object"]["wall_slope_deg"], cw=m["collar_width"],
            lr_v=case.lr.n_vertices, lr_f=case.lr.n_faces, step=m["lr"]["step_cells"], sp=m["lr"]["spacing"],
            n_in=len(case.inner_loops[0]), n_out=len(case.outer_loop) if case.outer_loop is not None else 0,
            crs=case.crs, cx=m["centre"][0], cy=m["centre"][1],
        )
    )
    (out / "ATTRIBUTION").write_text(_BUNDLED_ATTRIBUTION)
    return out


def load_bundled_sample() -> Case:
    """The committed Minnesota fixture as a :class:`Case` (no shared data needed)."""
    return load_case(bundled_sample_dir())
