"""Small synthetic collar cases for unit tests (no database).

Every builder returns a :class:`SyntheticCase`: a full HR mesh (object + collar), a full LR grid
TIN, and the :class:`collar.triangulate.CollarInput` that step 1 would produce from them
(collar vertices, imported LR faces, ``z_low`` / ``z_high`` by vertical projection).

Geometry is generated in a local frame and shifted by ``offset`` (rounded to mm), so the
georeferenced variant has coordinates like 5 000 012.345.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
import triangle
from matplotlib.tri import LinearTriInterpolator, Triangulation

from collar.triangulate import CollarInput

ZFunc = Callable[[np.ndarray, np.ndarray], np.ndarray]


def lr_z_default(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A gently undulating terrain (so 'z on the LR surface' is not trivially a plane)."""
    return 100.0 + 0.05 * x + 0.03 * y + 0.5 * np.sin(x / 4.0) * np.cos(y / 5.0)


def hr_z_default(dz: float = 0.5) -> ZFunc:
    def f(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return lr_z_default(x, y) + dz + 0.05 * np.sin(x * 1.3) * np.sin(y * 1.1)

    return f


@dataclass
class SyntheticCase:
    """A synthetic collar case.

    Attributes
    ----------
    inp : CollarInput
        What step 2 gets.
    hr_xyz : (n_all, 3) float64, hr_faces : (f_all, 3) int64
        The full HR mesh (object + collar), original coordinates.
    hr_collar : (n,) int64
        ``inp.hr_*`` row i is ``hr_xyz[hr_collar[i]]``.
    hr_collar_faces : (fc, 3) int64
        Collar faces, indices into ``inp.hr_*``.
    lr_xyz : (m_all, 3) float64, lr_faces : (k_all, 3) int64
        The full LR TIN; ``lr_imported`` (k_all,) bool marks the faces given to step 2.
    outer_xy : (ko, 2) float64, inner_xy : list of (ki, 2) float64
        Border polygons (original coordinates, CCW, not closed).
    offset : (2,) float64
        The shift applied to the local construction frame.
    """

    inp: CollarInput
    hr_xyz: np.ndarray
    hr_faces: np.ndarray
    hr_collar: np.ndarray
    hr_collar_faces: np.ndarray
    lr_xyz: np.ndarray
    lr_faces: np.ndarray
    lr_imported: np.ndarray
    outer_xy: np.ndarray
    inner_xy: list[np.ndarray]
    offset: np.ndarray
    h: float
    meta: dict = field(default_factory=dict)

    def local(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy, float)[..., :2] - self.offset

    @property
    def outer_polygon(self) -> shapely.Polygon:
        """Outer polygon in the local frame."""
        return shapely.Polygon(self.local(self.outer_xy))

    @property
    def inner_polygons(self) -> list[shapely.Polygon]:
        return [shapely.Polygon(self.local(r)) for r in self.inner_xy]

    @property
    def zone_c(self) -> shapely.Polygon:
        return shapely.Polygon(self.local(self.outer_xy), [self.local(r) for r in self.inner_xy])

    def region_r(self) -> shapely.Geometry:
        """Region R (local frame): imported LR faces minus inner polygons."""
        lf = self.lr_faces[self.lr_imported]
        u = shapely.coverage_union_all(shapely.polygons(self.local(self.lr_xyz)[lf]))
        for p in self.inner_polygons:
            u = u.difference(p)
        return u

    def lr_z(self, xy: np.ndarray) -> np.ndarray:
        """Height of the LR TIN (piecewise linear) at original plan coordinates (k, 2)."""
        loc = self.local(xy)
        lxy = self.local(self.lr_xyz)
        tri = Triangulation(lxy[:, 0], lxy[:, 1], self.lr_faces)
        return np.asarray(LinearTriInterpolator(tri, self.lr_xyz[:, 2])(loc[:, 0], loc[:, 1]).filled(np.nan))


def _densify(ring: np.ndarray, h: float) -> np.ndarray:
    """Resample a closed ring (k, 2) so no edge is longer than h (corners kept)."""
    out = []
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        k = max(1, int(np.ceil(np.hypot(*(b - a)) / h)))
        t = np.arange(k)[:, None] / k
        out.append(a + t * (b - a))
    return np.vstack(out)


def _ccw(ring: np.ndarray) -> np.ndarray:
    x, y = ring[:, 0], ring[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return ring if area > 0 else ring[::-1].copy()


def build_case(
    outer: np.ndarray,
    inners: list[np.ndarray],
    h: float,
    lr_spacing: float,
    *,
    offset: tuple[float, float] = (0.0, 0.0),
    lr_origin: tuple[float, float] | None = None,
    lr_margin: float = 2.0,
    hr_z: ZFunc | None = None,
    lr_z: ZFunc = lr_z_default,
    object_z: float = 3.0,
    jitter: float = 0.25,
    seed: int = 0,
    densify: bool = True,
    import_buffer: float = 2e-3,
) -> SyntheticCase:
    """Build a case from border rings given in the local frame.

    Parameters
    ----------
    outer : (ko, 2) float64
        Outer border ring (local frame, not closed).
    inners : list of (ki, 2) float64
        Inner border rings.
    h : float
        HR point spacing (borders are densified to it, the inside gets a jittered grid).
    lr_spacing : float
        LR grid cell size; the grid covers the outer polygon plus ``lr_margin`` cells.
    offset : (2,) floats
        Added to all coordinates, which are then rounded to mm.
    """
    off = np.asarray(offset, float)
    rings = _border_rings(outer, inners, h, densify)
    zone = shapely.Polygon(rings[0], rings[1:])
    pts, hf, starts = _hr_mesh(rings, zone, h, jitter, np.random.default_rng(seed), off)
    in_obj, hz = _hr_heights(pts, hf, rings, starts, hr_z or hr_z_default(0.5), object_z)
    x0, y0, x1, y1 = shapely.Polygon(rings[0]).bounds
    if lr_origin is None:
        lr_origin = (x0 - lr_margin * lr_spacing - 0.137 * lr_spacing, y0 - lr_margin * lr_spacing - 0.291 * lr_spacing)
    lxy, lf = _lr_grid_tin(lr_origin, (x1, y1), lr_spacing, lr_margin, off)
    lzv = lr_z(lxy[:, 0], lxy[:, 1])
    # step 1: LR faces meeting zone C, buffered by tol.merge + tol.on_segment (2 mm) so the
    # boundary of R keeps clear of the outer border
    imported = shapely.intersects(shapely.polygons(lxy[lf]), zone.buffer(import_buffer))
    p1 = _step_one(pts, hf[~in_obj], hz, lxy, lf, lzv, imported, zone)

    def place(xy: np.ndarray) -> np.ndarray:
        return np.round(xy + off, 3) if off.any() else xy.copy()

    hr_xyz = np.column_stack([place(pts), hz])
    lr_xyz = np.column_stack([place(lxy), lzv])
    cv, used_lr = p1.collar_vertices, p1.used_lr
    loops = [p1.remap[np.arange(s, e)] for s, e in zip(starts[:-1], starts[1:])]
    inp = CollarInput(
        hr_xyz=hr_xyz[cv], hr_id=cv.astype(np.int64) + 1000, hr_z_low=p1.z_low,
        lr_xyz=lr_xyz[used_lr], lr_id=used_lr.astype(np.int64) + 1, lr_z_high=p1.z_high,
        lr_faces=p1.lremap[lf[imported]], inner_loops=loops[1:], outer_loop=loops[0],
    )
    return SyntheticCase(
        inp=inp, hr_xyz=hr_xyz, hr_faces=hf, hr_collar=cv, hr_collar_faces=p1.remap[hf[~in_obj]],
        lr_xyz=lr_xyz, lr_faces=lf, lr_imported=imported,
        outer_xy=hr_xyz[cv[loops[0]], :2], inner_xy=[hr_xyz[cv[lp], :2] for lp in loops[1:]],
        offset=off, h=h,
    )


def _border_rings(outer: np.ndarray, inners: list[np.ndarray], h: float, densify: bool) -> list[np.ndarray]:
    """The outer ring, then the inner ones: CCW, densified to ``h`` unless told not to."""
    rings = [_ccw(np.asarray(outer, float))] + [_ccw(np.asarray(r, float)) for r in inners]
    return [_densify(r, h) for r in rings] if densify else rings


def _hr_heights(pts: np.ndarray, hf: np.ndarray, rings: list[np.ndarray], starts: np.ndarray, hr_z: ZFunc,
                object_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Which HR faces are the object's (centroid inside an inner ring), and the HR heights: the
    ground ``hr_z``, raised by ``object_z`` at the object's interior vertices (border vertices keep
    the collar height)."""
    in_obj = np.zeros(len(hf), bool)
    cen = pts[hf].mean(axis=1)
    for r in rings[1:]:
        in_obj |= shapely.contains_xy(shapely.Polygon(r), cen[:, 0], cen[:, 1])
    interior_obj = np.zeros(len(pts), bool)
    interior_obj[hf[in_obj].ravel()] = True
    interior_obj[: starts[-1]] = False
    hz = hr_z(pts[:, 0], pts[:, 1])
    return in_obj, np.where(interior_obj, hz + object_z, hz)


@dataclass
class _StepOne:
    """What step 1 makes of the synthetic meshes: the collar's HR vertices and the imported LR ones
    (with their re-numberings), and the vertical projections between the two surfaces."""

    collar_vertices: np.ndarray  # HR vertices of the collar faces
    remap: np.ndarray  # HR vertex -> collar vertex index (-1 none)
    z_low: np.ndarray  # LR height under each collar vertex
    used_lr: np.ndarray  # LR vertices of the imported faces
    lremap: np.ndarray  # LR vertex -> imported vertex index (-1 none)
    z_high: np.ndarray  # HR height over each imported LR vertex (NaN outside zone C)


def _step_one(pts: np.ndarray, collar_f: np.ndarray, hz: np.ndarray, lxy: np.ndarray, lf: np.ndarray,
              lzv: np.ndarray, imported: np.ndarray, zone: shapely.Polygon) -> _StepOne:
    """The vertical projections of step 1, in the local frame (no precision games)."""
    cv = np.unique(collar_f.ravel())
    remap = np.full(len(pts), -1, np.int64)
    remap[cv] = np.arange(len(cv))
    z_low = np.asarray(LinearTriInterpolator(Triangulation(lxy[:, 0], lxy[:, 1], lf), lzv)(
        pts[cv, 0], pts[cv, 1]).filled(np.nan))
    used_lr = np.unique(lf[imported].ravel())
    lremap = np.full(len(lxy), -1, np.int64)
    lremap[used_lr] = np.arange(len(used_lr))
    ul = lxy[used_lr]
    z_high = np.asarray(LinearTriInterpolator(Triangulation(pts[:, 0], pts[:, 1], collar_f), hz)(
        ul[:, 0], ul[:, 1]).filled(np.nan))
    z_high = np.where(shapely.covers(zone, shapely.points(ul)), z_high, np.nan)
    return _StepOne(cv, remap, z_low, used_lr, lremap, z_high)


def _hr_mesh(rings: list[np.ndarray], zone: shapely.Polygon, h: float, jitter: float,
             rng: np.random.Generator, off: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HR points (border rings first, then a jittered grid kept 0.4 h off the borders), their CDT
    with the rings as segments, and where each ring starts among the points."""
    x0, y0, x1, y1 = shapely.Polygon(rings[0]).bounds
    gx, gy = np.meshgrid(np.arange(x0 + h / 2, x1, h), np.arange(y0 + h / 2, y1, h))
    g = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-jitter, jitter, (gx.size, 2)) * h
    gp = shapely.points(g)
    inside = shapely.contains(shapely.Polygon(rings[0]), gp)
    bdist = shapely.distance(gp, shapely.boundary(zone))
    g = g[inside & (bdist > 0.4 * h)]
    starts = np.cumsum([0] + [len(r) for r in rings])
    pts = np.vstack([np.vstack(rings), g])
    if off.any():  # georeferenced: coordinates are mm-rounded values; build on exactly those
        pts = np.round(pts + off, 3) - off
    segs = np.vstack([np.stack([np.arange(s, e), np.r_[np.arange(s + 1, e), s]], 1) for s, e in zip(starts[:-1], starts[1:])])
    tr = triangle.triangulate({"vertices": pts, "segments": segs}, "pQ")
    assert len(tr["vertices"]) == len(pts), "synthetic HR mesh got Steiner points"
    return pts, np.asarray(tr["triangles"], np.int64), starts


def _lr_grid_tin(lr_origin: tuple[float, float], top_right: tuple[float, float], lr_spacing: float,
                 lr_margin: float, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LR grid points (mm-rounded when georeferenced) and CCW faces covering up to ``top_right``
    plus ``lr_margin`` cells."""
    nx = int(np.ceil((top_right[0] - lr_origin[0]) / lr_spacing + lr_margin)) + 1
    ny = int(np.ceil((top_right[1] - lr_origin[1]) / lr_spacing + lr_margin)) + 1
    lx, ly = np.meshgrid(lr_origin[0] + lr_spacing * np.arange(nx), lr_origin[1] + lr_spacing * np.arange(ny))
    lxy = np.column_stack([lx.ravel(), ly.ravel()])
    if off.any():
        lxy = np.round(lxy + off, 3) - off
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (cj * nx + ci).ravel()
    lf = np.vstack([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)]).astype(np.int64)
    return lxy, lf


def circle(r: float, h: float, centre: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """CCW regular polygon (k, 2) with edge length ~h approximating a circle."""
    k = max(8, int(np.ceil(2 * np.pi * r / h)))
    t = 2 * np.pi * np.arange(k) / k
    return np.column_stack([centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)])


def annulus_case(r_in: float = 5.0, r_out: float = 10.0, h: float = 0.4, lr_spacing: float = 3.0,
                 dz: float = 0.5, offset: tuple[float, float] = (0.0, 0.0), **kw) -> SyntheticCase:
    """Concentric circles: HR object disc r < r_in, collar r_in..r_out, HR = LR + dz (+ ripple)."""
    case = build_case(circle(r_out, h), [circle(r_in, h)], h, lr_spacing, offset=offset,
                      hr_z=hr_z_default(dz), densify=False, **kw)
    case.meta.update(r_in=r_in, r_out=r_out, dz=dz)
    return case


def georef_annulus_case(**kw) -> SyntheticCase:
    """The annulus at x ~ 5 000 000, y ~ 5 800 000 with mm decimals."""
    return annulus_case(offset=(5_000_000.0, 5_800_000.0), **kw)


U_OUTER = np.array([[0, 0], [10, 0], [10, 10], [7, 10], [7, 3], [3, 3], [3, 10], [0, 10]], float)
U_INNER = np.array([[1, 7], [2, 7], [2, 9], [1, 9]], float)


def u_case(h: float = 0.25, lr_spacing: float = 2.5, **kw) -> SyntheticCase:
    """A U-shaped collar (notch x 3..7, y 3..10) with a small object in the top of the left arm."""
    return build_case(U_OUTER, [U_INNER], h, lr_spacing, **kw)


def two_inner_case(h: float = 0.5, lr_spacing: float = 3.0, **kw) -> SyntheticCase:
    """A 20 x 10 collar with two square objects."""
    outer = np.array([[0, 0], [20, 0], [20, 10], [0, 10]], float)
    inners = [np.array([[3, 3], [7, 3], [7, 7], [3, 7]], float), np.array([[13, 3], [17, 3], [17, 7], [13, 7]], float)]
    return build_case(outer, inners, h, lr_spacing, **kw)
