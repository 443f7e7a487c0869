"""Point location and linear height interpolation on a 2.5D triangle mesh in plan.

A spatial index over a :class:`~collar.mesh.TriMesh`'s faces, used by the checks (heights of
LR / HR under transition points), by test builders and by benchmarks.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from collar.jit import njit

__all__ = ["PlanLocator", "face_gradient"]


class PlanLocator:
    """Point location and linear height interpolation on a 2.5D triangle mesh in plan.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int
        Faces forming a valid plan triangulation (no overlaps, no repeated xy among used vertices).

    Works in a local origin (the mean of the used vertices) so that georeferenced coordinates keep
    their precision.

    Point location uses a uniform grid of buckets (cell ≈ the median face extent): each face is
    listed in every cell its bounding box meets, and a query point tests the faces of its cell.
    Building is one argsort over ~2–4 (face, cell) pairs per face, O(m log m) in numpy (~1 s for
    2·10⁶ faces, where matplotlib's trapezoid map took 30 s); queries run in one compiled loop
    (:func:`_find_in_cells`). A face
    contains a point when all three barycentric coordinates are ≥ −1e-10 (so a point on a shared
    edge, or rounded off it by an ulp, is never lost between two faces); of several faces the one
    with the largest smallest coordinate wins. Points outside every face give −1, like
    matplotlib's ``TrapezoidMapTriFinder``.

    ``near`` (k, 2), optional: the only points that will be asked for. Faces are then listed in
    the grid cells holding one of them only, so building costs little more than the faces near
    those points; results for points in those cells are the same as without ``near``, any other
    point gives −1. Face indices always refer to ``faces`` as given.
    """

    _BARY_TOL = 1e-10

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, near: np.ndarray | None = None) -> None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        used = np.zeros(len(vertices), dtype=bool)
        used[faces.ravel()] = True
        remap = np.cumsum(used) - 1
        self.v = np.asarray(vertices, dtype=np.float64)[used]
        self.f = remap[faces]
        self.origin = self.v[:, :2].mean(axis=0) if len(self.v) else np.zeros(2)
        loc = self.v[:, :2] - self.origin
        m = len(self.f)
        self._nx = self._ny = 0
        if m == 0:
            return
        tri = loc[self.f]  # (m, 3, 2)
        self._tri = np.ascontiguousarray(tri.reshape(m, 6))
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        self._det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        x0, y0 = lo.min(axis=0)
        x1, y1 = hi.max(axis=0)
        ext = np.maximum(hi - lo, 0.0).max(axis=1)
        h = float(np.median(ext))
        span = max(x1 - x0, y1 - y0, 1e-300)
        # no more cells than ~2 per face, and at most 4096 a side
        h = max(h, math.sqrt(max(x1 - x0, 1e-300) * max(y1 - y0, 1e-300) / (2.0 * m)), span / 4096.0, 1e-300)
        nx = int(min((x1 - x0) // h, 4095)) + 1
        ny = int(min((y1 - y0) // h, 4095)) + 1
        self._x0, self._y0, self._h, self._nx, self._ny = float(x0), float(y0), h, nx, ny
        i0, j0 = self._cell_ij(lo)
        i1, j1 = self._cell_ij(hi)
        wi, wj = i1 - i0 + 1, j1 - j0 + 1
        cnt = wi * wj
        if near is not None:
            # cells holding a point of `near`; a face is listed only in those (summed-area table
            # of the occupied cells tells in O(1) whether its box meets one)
            q = np.asarray(near, dtype=np.float64).reshape(-1, 2) - self.origin
            q = q[np.isfinite(q).all(axis=1)]
            qi, qj = self._cell_ij(q)
            occ = np.zeros((ny, nx), dtype=bool)
            occ[qj, qi] = True
            sat = np.zeros((ny + 1, nx + 1), dtype=np.int64)
            sat[1:, 1:] = occ.cumsum(0).cumsum(1)
            hits = sat[j1 + 1, i1 + 1] - sat[j0, i1 + 1] - sat[j1 + 1, i0] + sat[j0, i0]
            cnt = np.where(hits > 0, cnt, 0)
        tid = np.repeat(np.arange(m, dtype=np.int64), cnt)
        k = np.arange(len(tid), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = wi[tid]
        cell = (j0[tid] + k // w) * nx + i0[tid] + k % w
        if near is not None:
            inside = occ.ravel()[cell]
            tid, cell = tid[inside], cell[inside]
        order = np.argsort(cell)
        self._cell_face = tid[order]
        self._cell_ptr = np.zeros(nx * ny + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell, minlength=nx * ny), out=self._cell_ptr[1:])

    def _cell_ij(self, p: np.ndarray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        i = np.clip(np.floor((p[:, 0] - self._x0) / self._h), 0, self._nx - 1).astype(np.int64)
        j = np.clip(np.floor((p[:, 1] - self._y0) / self._h), 0, self._ny - 1).astype(np.int64)
        return i, j

    def find(self, xy: np.ndarray) -> NDArray[np.int64]:
        """Face index (k,) int64 under each point of ``xy`` (k, 2); −1 where none."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - self.origin
        out = np.full(len(p), -1, dtype=np.int64)
        if self._nx == 0 or len(p) == 0:
            return out
        ok = np.asarray(np.isfinite(p).all(axis=1))
        i, j = self._cell_ij(np.where(ok[:, None], p, 0.0))
        cell = j * self._nx + i
        _find_in_cells(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), ok, cell, self._cell_ptr,
                       self._cell_face, self._tri, self._det, self._BARY_TOL, out)
        return out

    def z(self, xy: np.ndarray, face_index: np.ndarray | None = None) -> NDArray[np.float64]:
        """Height (k,) float64 of the mesh at ``xy`` (k, 2) by barycentric interpolation; NaN outside.
        ``face_index``: the result of :meth:`find` for ``xy`` when the caller has it already."""
        xy = np.asarray(xy, dtype=np.float64)
        fi = self.find(xy) if face_index is None else np.asarray(face_index, dtype=np.int64)
        out = np.full(len(xy), np.nan)
        ok = fi >= 0
        if ok.any():
            tri = self.v[self.f[fi[ok]]]  # (k, 3, 3)
            p = xy[ok] - self.origin
            a, b, c = (tri[:, i, :2] - self.origin for i in range(3))
            det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
            l1 = ((p[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (p[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / det
            l2 = ((b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[:, 0] - a[:, 0])) / det
            out[ok] = (1 - l1 - l2) * tri[:, 0, 2] + l1 * tri[:, 1, 2] + l2 * tri[:, 2, 2]
        return out

    def gradient(self, face_index: np.ndarray) -> NDArray[np.float64]:
        """Plane gradient (k, 2) float64 (dz/dx, dz/dy) of the given faces (−1 gives NaN)."""
        fi = np.asarray(face_index, dtype=np.int64)
        out = np.full((len(fi), 2), np.nan)
        ok = fi >= 0
        out[ok] = face_gradient(self.v, self.f[fi[ok]])
        return out


@njit(cache=True, error_model="numpy")  # x/0 gives inf/NaN as in numpy (a degenerate face never hits)
def _find_in_cells(px, py, ok, cell, cell_ptr, cell_face, tri, det, tol, out):  # pragma: no cover - compiled
    """:meth:`PlanLocator.find` per point: the faces listed in its cell, the one it is deepest in.

    The same arithmetic, in the same order, as the vectorised form it replaces (so the same
    faces), and ties go to the later face in the cell's list as its scatter gave them. Compiled:
    the numpy chain made ~15 temporaries per (point, face) candidate pair, 1.2 s for the ~10^6
    points the blend checks ask at 1 M collar vertices, where this takes ~0.1 s."""
    for k in range(px.shape[0]):
        if not ok[k]:
            continue
        x, y = px[k], py[k]
        best = -np.inf
        found = -1
        for s in range(cell_ptr[cell[k]], cell_ptr[cell[k] + 1]):
            fi = cell_face[s]
            ax, ay, bx, by, cx, cy = tri[fi, 0], tri[fi, 1], tri[fi, 2], tri[fi, 3], tri[fi, 4], tri[fi, 5]
            l0 = (cx - bx) * (y - by) - (cy - by) * (x - bx)
            l1 = (ax - cx) * (y - cy) - (ay - cy) * (x - cx)
            l2 = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
            score = min(min(l0, l1), l2) / det[fi]
            if score >= -tol and score >= best:  # False for NaN (degenerate faces)
                best = score
                found = fi
        out[k] = found


def face_gradient(vertices: np.ndarray, faces: np.ndarray) -> NDArray[np.float64]:
    """(m, 2) plane gradient (dz/dx, dz/dy) of each face; NaN for faces degenerate in plan."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([-n[:, 0] / n[:, 2], -n[:, 1] / n[:, 2]], axis=1)
