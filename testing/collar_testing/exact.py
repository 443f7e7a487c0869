"""Real-data cases for the exactness of the transition outside the outer border (issue 8).

Two cases nobody tuned the tolerance policy for, built at test time from ../shared/data:

* :func:`make_relief_case` — the MeshLab range scan (GPL-3: read from the shared folder, never
  written into the repository) as the HR model. Its own jagged outer boundary is the outer
  border, a loop of HR edges around its middle the inner border. The LR TIN is a coarse
  Delaunay TIN of every k-th scan vertex, of a share of the outer-border vertices and of a
  ring of points beyond the scan, all exported with millimetre precision (rounded), so
  many LR vertices sit within the 1 mm merge distance of HR border vertices.
* :func:`make_cone_case` — the Autzen airborne LiDAR cloud (feet, Oregon Lambert): the HR TIN
  is the Delaunay TIN of every point within a disc, the LR TIN a Delaunay TIN of one point
  in six over a larger disc; both borders are loops of HR edges (jagged by construction).

:func:`collar_input` turns a case into step 2's :class:`~collar.triangulate.CollarInput`
without the database (z_low / z_high interpolated like step 1 does), so the construction can
be tested quickly; :func:`outside_deviation` measures the exact vertical deviation of the
transition from the LR surface outside the outer border.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile
import shapely
from scipy import sparse
from scipy.spatial import Delaunay, cKDTree

from collar.locate import PlanLocator
from collar.mesh import TriMesh, boundary_edges, edges_of
from collar.quality import transition_outside_deviation
from collar.samples import Case, faces_inside_loops
from collar.triangulate import CollarInput, TransitionMesh
from collar_testing.cases import borders_geojson, loops_from_edges


def _ccw(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = (points[tri[:, i], :2] for i in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri = tri.copy()
    tri[area < 0] = tri[area < 0][:, [0, 2, 1]]
    return tri[area != 0]


def _tin(points: np.ndarray) -> TriMesh:
    """Delaunay TIN (CCW faces) of (n, 3) points with distinct plan positions."""
    local = points[:, :2] - np.round(points[:, :2].mean(axis=0))
    return TriMesh(points, _ccw(points, Delaunay(local).simplices.astype(np.int64)))


def _simple_patch(faces: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Largest edge-connected part of ``faces[keep]`` with pinched boundary vertices peeled
    off and holes filled; returns (face mask over ``faces``, its outer boundary loop, CCW)."""
    sel = keep.copy()
    for _ in range(100):
        idx = np.flatnonzero(sel)
        f = faces[idx]
        he = np.sort(edges_of(f), axis=1)
        _, inv = np.unique(he, axis=0, return_inverse=True)
        inv = inv.ravel()
        fid = np.repeat(np.arange(len(f)), 3)
        order = np.argsort(inv, kind="stable")
        same = inv[order][1:] == inv[order][:-1]
        a, b = fid[order][:-1][same], fid[order][1:][same]
        g = sparse.coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(len(f), len(f)))
        _, lab = sparse.csgraph.connected_components(g, directed=False)
        big = lab == np.argmax(np.bincount(lab))
        sel[:] = False
        sel[idx[big]] = True
        f = f[big]
        be = boundary_edges(f)
        starts, cnt = np.unique(be[:, 0], return_counts=True)
        if (cnt == 1).all():
            loops = loops_from_edges(be)
            # the outer loop has the largest plan area; fill the holes (everything inside it)
            return sel, loops
        pinched = starts[cnt > 1]
        sel[np.flatnonzero(sel)[np.isin(f, pinched).any(axis=1)]] = False
    raise RuntimeError("could not peel the patch into simple loops")


def _outer_of(vertices: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    def area(lp: np.ndarray) -> float:
        x, y = vertices[lp, 0] - vertices[lp[0], 0], vertices[lp, 1] - vertices[lp[0], 1]
        return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    return max(loops, key=area)


def _fill_holes(vertices: np.ndarray, faces: np.ndarray, loops: list[np.ndarray], outer: np.ndarray) -> np.ndarray:
    """Faces with every hole of the scan closed by a constrained triangulation of its loop (the
    scan's holes lie in the collar; an HR collar has no holes, step 1 refuses one)."""
    import triangle

    extra = [faces]
    for lp in loops:
        if lp is outer:
            continue
        xy = vertices[lp, :2] - vertices[lp, :2].mean(axis=0)
        k = len(lp)
        seg = np.c_[np.arange(k), np.roll(np.arange(k), -1)]
        t = triangle.triangulate({"vertices": xy, "segments": seg}, "pQ")
        if len(t["vertices"]) != k:
            raise RuntimeError("a scan hole needed Steiner points to close")
        extra.append(_ccw(vertices, lp[t["triangles"].astype(np.int64)]))
    return np.concatenate(extra)


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], remap


def _case(name: str, hr: TriMesh, lr: TriMesh, inner: np.ndarray, outer: np.ndarray, crs: str, meta: dict) -> Case:
    obj = faces_inside_loops(hr.faces, [inner])
    borders = borders_geojson(hr, [inner], outer, crs=crs, name=name)
    return Case(name, hr, lr, obj, [inner], outer, borders, crs, meta)


def make_relief_case(scan_path: Path, *, width: float = 8.0, lr_every: int = 60, border_share: float = 0.35,
                     window: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0), seed: int = 8) -> Case:
    """The range scan as HR with its jagged boundary as outer border (see the module docstring).

    ``window`` (x0, x1, y0, y1), fractions of the scan's plan bounding box: only the faces
    whose centroid lies in it are used (a corner of the scan keeps part of its jagged edge and
    runs 5x faster through the whole pipeline); ``width`` is that of the full scan.
    """
    ply = plyfile.PlyData.read(str(scan_path), known_list_len={"face": {"vertex_indices": 3}})
    v = np.stack([np.asarray(ply["vertex"].data[k], dtype=np.float64) for k in "xyz"], axis=1)
    f = np.asarray(ply["face"].data["vertex_indices"], dtype=np.int64).reshape(-1, 3)
    f = _ccw(v, f)
    lo0, hi0 = v[:, :2].min(0), v[:, :2].max(0)
    s = width / float(hi0[0] - lo0[0])  # the full scan's scale, also for a window of it
    c = v[f].mean(axis=1)
    u = (c[:, :2] - lo0) / (hi0 - lo0)
    in_win = (u[:, 0] >= window[0]) & (u[:, 0] <= window[1]) & (u[:, 1] >= window[2]) & (u[:, 1] <= window[3])
    sel, patch_loops = _simple_patch(f, in_win)
    v, f, remap = _compact(v, f[sel])
    loops = [remap[lp] for lp in patch_loops]
    outer_scan = _outer_of(v, loops)
    f = _fill_holes(v, f, loops, outer_scan)
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    pw = float(min(hi - lo)) * s  # the patch's smaller plan side, scaled
    v = (v - np.r_[(lo + hi) / 2, np.median(v[outer_scan, 2])]) * s + [500_000.0, 5_000_000.0, 200.0]
    # inner border: a loop of HR edges around the middle
    cen = v[f].mean(axis=1)
    mid = shapely.Polygon(v[outer_scan, :2]).centroid.coords[0]
    r = np.hypot(*(cen[:, :2] - mid).T)
    inner_sel, inner_loops = _simple_patch(f, r < 0.2 * pw)
    inner = _outer_of(v, inner_loops)
    hr = TriMesh(v, f)
    # LR: sparse scan samples, a share of the outer-border vertices, a ring beyond; mm precision
    rng = np.random.default_rng(seed)
    pick = np.zeros(len(v), bool)
    pick[::lr_every] = True
    pick[outer_scan[rng.random(len(outer_scan)) < border_share]] = True
    outline = shapely.Polygon(v[outer_scan, :2])
    inside = shapely.contains_xy(outline.buffer(-0.05 * pw), v[:, 0], v[:, 1])
    pick &= inside | np.isin(np.arange(len(v)), outer_scan)
    ring_h = 0.4
    bx0, by0 = v[:, :2].min(0) - 3.0
    bx1, by1 = v[:, :2].max(0) + 3.0
    mx, my = np.meshgrid(np.arange(bx0, bx1 + ring_h, ring_h), np.arange(by0, by1 + ring_h, ring_h))
    gx, gy = mx.ravel(), my.ravel()
    far = shapely.distance(outline, shapely.points(gx, gy)) > 0.3
    far &= ~shapely.contains_xy(outline, gx, gy)
    gx, gy = gx[far], gy[far]
    _, nb = cKDTree(v[outer_scan, :2]).query(np.c_[gx, gy])
    gz = v[outer_scan[nb], 2]
    pts = np.concatenate([v[pick], np.c_[gx, gy, gz]])
    pts[:, :2] = np.round(pts[:, :2], 3)
    pts[:, 2] += 0.01  # a co-registration offset between the two models
    pts = pts[np.unique(pts[:, :2], axis=0, return_index=True)[1]]
    lr = _tin(pts)
    meta = {"name": "relief_jagged", "licence": "HR: GPL-3 MeshLab sample (not committed)", "scale": s,
            "lr_every": lr_every, "border_share": border_share, "outer": "scan boundary"}
    return _case("relief_jagged", hr, lr, inner, outer_scan, "", meta)


def make_cone_case(npz_path: Path, *, r_inner: float = 35.0, r_outer: float = 80.0, r_lr: float = 200.0,
                   lr_every: int = 6, seed: int = 8) -> Case:
    """The Autzen LiDAR points as an HR TIN around the highest ground, LR a thinned TIN."""
    d = np.load(npz_path)
    x, y, z = (np.asarray(d[k], dtype=np.float64) for k in "xyz")
    keep = np.unique(np.c_[np.round(x, 2), np.round(y, 2)], axis=0, return_index=True)[1]
    x, y, z = x[keep], y[keep], z[keep]
    ground = np.asarray(d["classification"])[keep] == 2
    # centre: the highest ground point away from the cloud's edge (a rise: the "cone")
    ext_lo, ext_hi = np.r_[x.min(), y.min()] + r_lr, np.r_[x.max(), y.max()] - r_lr
    ok = ground & (x > ext_lo[0]) & (x < ext_hi[0]) & (y > ext_lo[1]) & (y < ext_hi[1])
    c = np.array([x[ok][np.argmax(z[ok])], y[ok][np.argmax(z[ok])]])
    dist = np.hypot(x - c[0], y - c[1])
    near = dist < r_outer + 10.0
    hr_all = _tin(np.c_[x[near], y[near], z[near]])
    cen = hr_all.vertices[hr_all.faces].mean(axis=1)
    rc = np.hypot(*(cen[:, :2] - c).T)
    sel, cone_loops = _simple_patch(hr_all.faces, rc < r_outer)
    hv, hf, remap = _compact(hr_all.vertices, hr_all.faces[sel])
    outer = _outer_of(hv, [remap[lp] for lp in cone_loops])
    cen = hv[hf].mean(axis=1)
    _, inner_loops = _simple_patch(hf, np.hypot(*(cen[:, :2] - c).T) < r_inner)
    inner = _outer_of(hv, inner_loops)
    hr = TriMesh(hv, hf)
    hr.vertices[:, 2] += 0.3  # a co-registration offset (feet)
    rng = np.random.default_rng(seed)
    lr_pick = (dist < r_lr) & (rng.random(len(x)) < 1.0 / lr_every)
    lr = _tin(np.c_[x[lr_pick], y[lr_pick], z[lr_pick]])
    meta = {"name": "autzen_cone", "licence": "PDAL test data autzen_trim.las, BSD", "centre": c.tolist(),
            "r_inner": r_inner, "r_outer": r_outer, "lr_every": lr_every, "units": "US survey feet"}
    return _case("autzen_cone", hr, lr, inner, outer, "", meta)


def collar_input(case: Case, buffer: float = 0.01) -> CollarInput:
    """Step 2's input from a case without the database, as step 1 computes it.

    HR collar vertices = vertices of the non-object HR faces; z_low by linear interpolation on
    the LR TIN; imported LR faces = those meeting zone C buffered by ``buffer``; z_high of LR
    vertices inside zone C from the HR collar.
    """
    hr, lr = case.hr, case.lr
    collar_f = hr.faces[~case.hr_object_face]
    ids = np.unique(collar_f)
    pos = np.full(hr.n_vertices, -1)
    pos[ids] = np.arange(len(ids))
    hxy = hr.vertices[ids]
    zone_c = shapely.Polygon(hr.vertices[case.outer_loop, :2], [hr.vertices[lp, :2] for lp in case.inner_loops])
    tris = shapely.polygons(lr.vertices[lr.faces][:, :, :2])
    imported = shapely.intersects(tris, zone_c.buffer(buffer))
    lf = lr.faces[imported]
    lids = np.unique(lf)
    lpos = np.full(lr.n_vertices, -1)
    lpos[lids] = np.arange(len(lids))
    lxyz = lr.vertices[lids]
    z_low = PlanLocator(lr.vertices, lr.faces).z(hxy[:, :2])
    in_c = shapely.intersects_xy(zone_c, lxyz[:, 0], lxyz[:, 1])
    z_high = np.full(len(lids), np.nan)
    z_high[in_c] = PlanLocator(hr.vertices, collar_f).z(lxyz[in_c, :2])
    return CollarInput(hr_xyz=hxy, hr_id=ids, hr_z_low=z_low, lr_xyz=lxyz, lr_id=lids, lr_z_high=z_high,
                       lr_faces=lpos[lf], inner_loops=[pos[lp] for lp in case.inner_loops],
                       outer_loop=pos[case.outer_loop])


def outside_deviation(mesh: TransitionMesh, case: Case) -> tuple[float, float]:
    """(max vertical deviation from LR outside the outer border, limit) of an unblended mesh
    (its z_low is the height the transition takes there)."""
    xyz = np.c_[mesh.xyz[:, :2], mesh.z_low]
    res = transition_outside_deviation(xyz, mesh.faces, case.lr, mesh.xyz[mesh.outer_chain, :2])
    return res["value"], res["limit"]
