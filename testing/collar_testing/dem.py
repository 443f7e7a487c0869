"""DEM grids of the shared data and what the case builders read from them.

The shared data (``../shared/data``) hold DEMs as ``.npz`` grids. A :class:`Dem` keeps the grid
with its real georeference (a false origin is added to DEMs with small coordinates, so cases look
georeferenced); :func:`sample_dem` upsamples it for HR, :func:`lr_grid` thins it into an LR TIN.
Everything here is deterministic: the same arguments give the same bytes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from collar.errors import InputError
from collar.mesh import TriMesh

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


def hash_unit(i: np.ndarray, j: np.ndarray, seed: int) -> NDArray[np.float64]:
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


def grid_faces(nx: int, ny: int) -> NDArray[np.int64]:
    """CCW faces (2·nx·ny, 3) of a (ny+1) × (nx+1) node grid, node = j·(nx+1) + i, y up.

    Cell (i, j) gives faces 2·(j·nx + i) and 2·(j·nx + i) + 1.
    """
    i, j = np.meshgrid(np.arange(nx, dtype=np.int64), np.arange(ny, dtype=np.int64))
    a = (j * (nx + 1) + i).ravel()
    b, c, d = a + 1, a + nx + 2, a + nx + 1
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], axis=1).reshape(-1, 3)


def choose_centre(dem: Dem, half_w: float, half_h: float) -> tuple[float, float]:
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


def window_valid(dem: Dem, xmin: float, xmax: float, ymin: float, ymax: float) -> bool:
    """True when every DEM cell under the window (plus one cell around it) has data."""
    rn, cw = dem.rowcol(np.array([xmin]), np.array([ymax]))
    rs, ce = dem.rowcol(np.array([xmax]), np.array([ymin]))
    r0, c0 = int(np.floor(rn[0])) - 1, int(np.floor(cw[0])) - 1
    r1, c1 = int(np.ceil(rs[0])) + 1, int(np.ceil(ce[0])) + 1
    rows, cols = dem.shape
    if r0 < 0 or c0 < 0 or r1 >= rows or c1 >= cols:
        return False
    return bool(np.isfinite(dem.z[r0 : r1 + 1, c0 : c1 + 1]).all())


def sample_dem(dem: Dem, x: np.ndarray, y: np.ndarray, order: int) -> NDArray[np.float64]:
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


def lr_grid(dem: Dem, step: int, window: tuple[float, float, float, float] | None) -> tuple[TriMesh, int]:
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
    # grid nodes ordered south to north so that grid_faces (y up) is CCW
    r_idx = r_idx[::-1]
    R, C = np.meshgrid(r_idx, c_idx, indexing="ij")
    x, y = dem.cell_xy(R.ravel(), C.ravel())
    z = dem.z[R.ravel(), C.ravel()]
    nqx, nqy = len(c_idx) - 1, len(r_idx) - 1
    faces = grid_faces(nqx, nqy)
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
