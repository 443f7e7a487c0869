"""Step 2: the constrained Delaunay triangulation of the collar (docs/design.md §3.2).

Region ``R`` = union of the imported LR faces minus the inner-border polygons. Its points are

* every HR collar vertex (origin 0),
* every imported LR vertex outside the inner polygons (origin 1),
* the crossings of LR edges with the outer border (origin 2, z on the LR surface).

Its constraint segments are the inner loops, the outer loop (split at crossings and at LR
vertices lying on it), and every piece of an imported LR edge that lies outside the outer
polygon (this includes the boundary of ``R``, the LR edges used by one imported face). With those
constraints each new triangle outside the outer border lies inside one original LR face, so
the LR surface there is kept exactly and the seam with zone B reuses zone B's own edges.

Tolerance policy (one :class:`~collar.tolerance.Tolerance`, HR wins):

* an LR vertex within ``tol.merge`` of an HR vertex is merged into it (dropped, its LR edges
  are re-attached to the HR vertex);
* an LR vertex inside an inner polygon, or within ``tol.on_segment`` of an inner border, is
  dropped (zone A; splitting an inner-border edge would break the seam with the HR object);
* an LR vertex within ``tol.on_segment`` of the outer border is kept and the outer border
  segment is split at it (it becomes an outer-border vertex, like a crossing);
* an outer-border (HR) vertex within ``tol.on_segment`` of an LR edge splits that edge (no new
  crossing is made there); a crossing within ``tol.merge`` of an HR vertex is replaced by it;
* the boundary of R is the seam with zone B and is never merged, split or moved. If the outer
  border comes within ``tol.merge + tol.on_segment`` of it, the import missed LR faces:
  :class:`~collar.errors.CoverageError` (step 1 should select the LR faces meeting zone C
  buffered by that distance).

Near-duplicates are found without a k-d tree over all HR points in the common case: LR points
are checked against the border vertices only, and a short HR–LR edge (or a point Triangle drops
as a duplicate) in the result triggers one redo with a full tree.

Triangle (``triangle`` package) is called with ``p`` only: no quality (``q``) or area (``a``)
switch, so it adds no Steiner points; the output vertex count is checked against the input.
All geometry is done in a local frame (``centre`` = rounded mean of the HR plan coordinates is
subtracted); the output carries the *original* input coordinates, copied by index.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import shapely
import triangle as _triangle
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from collar.errors import CoverageError, InputError, TriangulationError
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR
from collar.tolerance import DEFAULT, Tolerance


@dataclass
class CollarInput:
    """Everything step 2 needs, as arrays (from the database or from a test builder).

    Attributes
    ----------
    hr_xyz : (n, 3) float64
        HR collar vertices (vertices of the HR collar faces, border vertices included).
    hr_id : (n,) int64
        Their ids in the HR model.
    hr_z_low : (n,) float64
        LR height under each HR collar vertex (step 1); must be finite.
    lr_xyz : (m, 3) float64
        Imported LR vertices.
    lr_id : (m,) int64
        Their ids in the LR model.
    lr_z_high : (m,) float64
        HR height above each LR vertex inside zone C, NaN elsewhere.
    lr_faces : (k, 3) int64
        Imported LR faces (indices into the ``lr_*`` arrays): every LR face that intersects
        zone C or a border.
    inner_loops : list of (k_i,) int64
        Inner borders as closed loops (first != last) of indices into the ``hr_*`` arrays.
    outer_loop : (k_o,) int64
        Outer border as a closed loop of indices into the ``hr_*`` arrays.
    """

    hr_xyz: NDArray[np.float64]
    hr_id: NDArray[np.int64]
    hr_z_low: NDArray[np.float64]
    lr_xyz: NDArray[np.float64]
    lr_id: NDArray[np.int64]
    lr_z_high: NDArray[np.float64]
    lr_faces: NDArray[np.int64]
    inner_loops: list[NDArray[np.int64]]
    outer_loop: NDArray[np.int64]

    def __post_init__(self) -> None:
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        i64 = lambda a: np.ascontiguousarray(a, dtype=np.int64)  # noqa: E731
        self.hr_xyz, self.hr_z_low = f64(self.hr_xyz), f64(self.hr_z_low)
        self.lr_xyz, self.lr_z_high = f64(self.lr_xyz), f64(self.lr_z_high)
        self.hr_id, self.lr_id, self.lr_faces = i64(self.hr_id), i64(self.lr_id), i64(self.lr_faces)
        self.outer_loop = i64(self.outer_loop)
        self.inner_loops = [i64(lp) for lp in self.inner_loops]
        n, m = len(self.hr_xyz), len(self.lr_xyz)
        if self.hr_xyz.ndim != 2 or self.hr_xyz.shape[1] != 3 or self.lr_xyz.ndim != 2 or self.lr_xyz.shape[1] != 3:
            raise InputError("hr_xyz and lr_xyz must be (n, 3) arrays")
        if len(self.hr_id) != n or len(self.hr_z_low) != n:
            raise InputError(f"hr_id / hr_z_low must have {n} rows like hr_xyz")
        if len(self.lr_id) != m or len(self.lr_z_high) != m:
            raise InputError(f"lr_id / lr_z_high must have {m} rows like lr_xyz")
        if self.lr_faces.ndim != 2 or self.lr_faces.shape[1] != 3:
            raise InputError(f"lr_faces must be (k, 3), got {self.lr_faces.shape}")
        if self.lr_faces.size and (self.lr_faces.min() < 0 or self.lr_faces.max() >= m):
            raise InputError("lr_faces reference vertices outside the imported LR vertices")
        for name, lp in [("outer_loop", self.outer_loop)] + [(f"inner loop {i}", lp) for i, lp in enumerate(self.inner_loops)]:
            if lp.ndim != 1 or len(lp) < 3:
                raise InputError(f"{name} must be a loop of >= 3 HR vertex indices")
            if lp.min() < 0 or lp.max() >= n:
                raise InputError(f"{name} references HR vertices outside 0..{n - 1}")
        if not np.isfinite(self.hr_xyz).all() or not np.isfinite(self.lr_xyz).all():
            raise InputError("hr_xyz / lr_xyz contain NaN or infinite coordinates")


@dataclass
class TransitionMesh:
    """The unblended transition surface over region R.

    Attributes
    ----------
    xyz : (N, 3) float64
        x, y exactly as input (crossings: computed in original coordinates); z is the
        *unblended* height: HR z for HR points, LR z for LR points and crossings.
    faces : (F, 3) int64
        Counter-clockwise in plan.
    origin : (N,) uint8
        0 HR, 1 LR, 2 outer-border crossing.
    source_id : (N,) int64
        ``hr_id`` / ``lr_id``; -1 for crossings.
    z_low : (N,) float64
        LR height: ``hr_z_low`` for HR points, own z for LR points and crossings.
    z_high : (N,) float64
        HR height: own z for HR points, ``lr_z_high`` for LR points (NaN outside zone C),
        for crossings the HR outer-border edge interpolated at the crossing (the border is an
        HR edge, so this is the HR surface there).
    on_inner_border, on_outer_border, on_r_boundary, in_zone_c : (N,) bool
        ``in_zone_c``: inside or on the outer polygon and not inside an inner polygon.
        ``on_r_boundary``: on an LR edge used by one imported face.
    face_in_zone_c : (F,) bool
        Face lies in zone C (inside the outer polygon); False for faces outside it.
    outer_chain : (K,) int64
        The outer border in output indices, CCW, including crossings and LR vertices on it.
    inner_loops : list of (k_i,) int64
        The inner borders in output indices (CCW, as given).
    centre : (2,) float64
        The local origin used internally.
    stats : dict
        Counts (merged / dropped LR vertices, crossings, ...).
    """

    xyz: NDArray[np.float64]
    faces: NDArray[np.int64]
    origin: NDArray[np.uint8]
    source_id: NDArray[np.int64]
    z_low: NDArray[np.float64]
    z_high: NDArray[np.float64]
    on_inner_border: NDArray[np.bool_]
    on_outer_border: NDArray[np.bool_]
    on_r_boundary: NDArray[np.bool_]
    in_zone_c: NDArray[np.bool_]
    face_in_zone_c: NDArray[np.bool_]
    outer_chain: NDArray[np.int64]
    inner_loops: list[NDArray[np.int64]]
    centre: NDArray[np.float64]
    stats: dict = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return int(len(self.xyz))


def _seg_point_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (k,) from points p (k,2) to segments a-b (k,2) and the clamped parameter (k,)."""
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", p - a, ab) / np.where(L2 > 0, L2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[:, None] * ab
    return np.hypot(*(p - q).T), t


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])


def _chain(seg_id: np.ndarray, param: np.ndarray, pidx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sort split records by (segment, parameter); return sorted (seg_id, param, pidx)."""
    order = np.lexsort((param, seg_id))
    return seg_id[order], param[order], pidx[order]


def _warn_or_raise(tol: Tolerance, msg: str) -> None:
    if tol.strict:
        raise TriangulationError(msg)
    warnings.warn(msg, stacklevel=3)


def triangulate_transition(inp: CollarInput, tol: Tolerance = DEFAULT) -> TransitionMesh:
    """Constrained Delaunay triangulation of region R (step 2).

    Parameters
    ----------
    inp : CollarInput
        HR collar vertices, imported LR vertices / faces, borders.
    tol : Tolerance
        ``merge`` and ``on_segment`` decide near-duplicates and points on segments.

    Returns
    -------
    TransitionMesh
        Unblended transition surface; vertex order: HR points (all, in input order), kept LR
        points, crossings.

    Raises
    ------
    CoverageError
        An HR vertex has no ``z_low``, or an LR vertex inside zone C no ``z_high``.
    TriangulationError
        Triangle failed or added Steiner points.
    """
    # Fast path without a k-d tree over the (many) HR points: an LR point or crossing within
    # tol.merge of an HR point is a Delaunay neighbour of it, so a too-short HR-LR edge in the
    # result reveals it; only then is the triangulation redone with the tree (rare).
    mesh = _triangulate(inp, tol, use_tree=False)
    if mesh is None or _has_near_duplicates(mesh, len(inp.hr_xyz), tol):
        mesh = _triangulate(inp, tol, use_tree=True)
    return mesh


def _has_near_duplicates(mesh: "TransitionMesh", n_hr: int, tol: Tolerance) -> bool:
    f = mesh.faces
    sel = f[(f[:, 0] >= n_hr) | (f[:, 1] >= n_hr) | (f[:, 2] >= n_hr)]  # faces touching an LR point or crossing (few)
    if len(sel) == 0:
        return False
    a = sel.ravel()
    b = np.roll(sel, -1, axis=1).ravel()
    mixed = (a < n_hr) != (b < n_hr)
    xy = mesh.xyz[:, :2] - mesh.centre
    d = np.hypot(*(xy[a[mixed]] - xy[b[mixed]]).T)
    return bool((d <= tol.merge).any())


def _triangulate(inp: CollarInput, tol: Tolerance, use_tree: bool) -> TransitionMesh | None:
    """Worker of :func:`triangulate_transition`; ``use_tree``: find HR near-duplicates up front.

    Returns None (redo with the tree) when, without it, Triangle dropped an LR point or crossing
    as an exact duplicate.
    """
    n = len(inp.hr_xyz)
    bad = ~np.isfinite(inp.hr_z_low)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CoverageError(
            f"{int(bad.sum())} HR collar vertices have no LR face under them (first: id {int(inp.hr_id[i])} "
            f"at {inp.hr_xyz[i, 0]:.3f}, {inp.hr_xyz[i, 1]:.3f})",
            hint="the imported LR model must cover the whole collar",
        )
    # Local frame: an integer-valued centre, so x - centre is exact (Sterbenz) for nearby x.
    centre = np.round(inp.hr_xyz[:, :2].mean(axis=0))
    hxy = inp.hr_xyz[:, :2] - centre
    lxy = inp.lr_xyz[:, :2] - centre
    outer = inp.outer_loop
    p_out = shapely.Polygon(hxy[outer])
    p_ins = [shapely.Polygon(hxy[lp]) for lp in inp.inner_loops]
    zone_c = shapely.Polygon(hxy[outer], [hxy[lp] for lp in inp.inner_loops])
    for g in [p_out, zone_c]:
        shapely.prepare(g)
    ring_a, ring_b = hxy[outer], hxy[np.roll(outer, -1)]
    ring_lines = shapely.linestrings(np.stack([ring_a, ring_b], axis=1))
    ring_tree = shapely.STRtree(ring_lines)
    # Near-duplicates of HR points. Border vertices are always checked (small tree): an LR point
    # on top of one would carry constraint segments through it, which Triangle does not survive.
    # Other HR points only with use_tree (see triangulate_transition).
    if use_tree:
        tree_idx = None
        hr_tree = cKDTree(hxy, leafsize=64, balanced_tree=False, compact_nodes=False)
    else:
        tree_idx = np.unique(np.concatenate([outer, *inp.inner_loops]))
        hr_tree = cKDTree(hxy[tree_idx])

    def near_hr(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, i = hr_tree.query(q, distance_upper_bound=tol.merge)
        if tree_idx is not None:
            i = np.where(i < len(tree_idx), tree_idx[np.minimum(i, len(tree_idx) - 1)], n)
        return d, i

    # ---- boundary of R: the seam with zone B, never merged, split or moved ---------------------
    m = len(lxy)
    he = np.sort(np.stack([inp.lr_faces, np.roll(inp.lr_faces, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    edges, counts = np.unique(he, axis=0, return_counts=True)
    on_rb_edge = counts == 1
    rb_vertex = np.zeros(m, bool)
    rb_vertex[edges[on_rb_edge].ravel()] = True
    rb_lines = shapely.linestrings(np.stack([lxy[edges[on_rb_edge, 0]], lxy[edges[on_rb_edge, 1]]], axis=1))
    gap = tol.merge + tol.on_segment
    ri, _rj = shapely.STRtree(rb_lines).query(ring_lines, predicate="dwithin", distance=gap)
    if len(ri):
        p0 = ring_a[ri[0]] + centre
        raise CoverageError(
            f"the outer border comes within {gap:g} of the boundary of the imported LR faces "
            f"(near {p0[0]:.3f}, {p0[1]:.3f}): the LR faces beyond it are missing",
            hint=f"import the LR faces that intersect zone C buffered by {gap:g} (tol.merge + tol.on_segment)",
        )

    # ---- LR vertices: merge / drop / on outer border -------------------------------------
    used = np.zeros(m, bool)
    used[inp.lr_faces.ravel()] = True
    dist, nn = near_hr(lxy)
    merged = used & (dist <= tol.merge) & ~rb_vertex
    lr_pts = shapely.points(lxy)
    drop = ~used | merged
    for pin in p_ins:
        near = shapely.dwithin(lr_pts, pin, tol.on_segment)  # inside or a hair from the border
        drop |= near & ~merged
    keep = ~drop
    n_keep = int(keep.sum())
    pidx_lr = np.full(m, -1, np.int64)  # LR vertex -> point index (-1 dropped)
    pidx_lr[merged] = nn[merged]
    pidx_lr[keep] = n + np.arange(n_keep)

    # LR vertices on the outer border (kept ones only); nearest ring segment wins.
    on_ring_lr = np.zeros(m, bool)
    ring_zh_lr = np.empty(0)
    recs_seg: list[np.ndarray] = [np.arange(len(outer))]
    recs_s: list[np.ndarray] = [np.zeros(len(outer))]
    recs_p: list[np.ndarray] = [outer.copy()]
    kidx = np.flatnonzero(keep)
    if len(kidx):
        pi, sj = ring_tree.query(lr_pts[kidx], predicate="dwithin", distance=tol.on_segment)
        if len(pi):
            d, s = _seg_point_dist(lxy[kidx[pi]], ring_a[sj], ring_b[sj])
            order = np.lexsort((d, pi))
            pi, sj, s = pi[order], sj[order], s[order]
            first = np.r_[True, pi[1:] != pi[:-1]]
            pi, sj, s = pi[first], sj[first], s[first]
            on_ring_lr[kidx[pi]] = True
            ha, hb = inp.hr_xyz[outer[sj], 2], inp.hr_xyz[outer[(sj + 1) % len(outer)], 2]
            ring_zh_lr = ha + s * (hb - ha)
            recs_seg.append(sj)
            recs_s.append(s)
            recs_p.append(pidx_lr[kidx[pi]])

    # ---- LR edges -------------------------------------------------------------------------
    ea, eb = lxy[edges[:, 0]], lxy[edges[:, 1]]
    epa, epb = pidx_lr[edges[:, 0]], pidx_lr[edges[:, 1]]
    # merged endpoints move onto their HR vertex (<= tol.merge)
    ea = np.where((epa >= 0)[:, None] & (epa < n)[:, None], hxy[np.clip(epa, 0, n - 1)], ea)
    eb = np.where((epb >= 0)[:, None] & (epb < n)[:, None], hxy[np.clip(epb, 0, n - 1)], eb)
    edge_lines = shapely.linestrings(np.stack([ea, eb], axis=1))
    ei, sj = ring_tree.query(edge_lines, predicate="dwithin", distance=tol.on_segment)
    e_seg = [np.arange(len(edges)), np.arange(len(edges))]
    e_t = [np.zeros(len(edges)), np.ones(len(edges))]
    e_p = [epa, epb]
    cross_xy = np.empty((0, 2))
    cross_z = np.empty(0)
    cross_zh = np.empty(0)
    if len(ei):
        a, b, p, q = ea[ei], eb[ei], ring_a[sj], ring_b[sj]
        da, _ = _seg_point_dist(a, p, q)
        db, _ = _seg_point_dist(b, p, q)
        dp, tp = _seg_point_dist(p, a, b)
        dq, tq = _seg_point_dist(q, a, b)
        ends_on = (da <= tol.on_segment) | (db <= tol.on_segment)
        # ring vertex on the LR edge interior: split the edge there
        for dv, tv, idx in [(dp, tp, outer[sj]), (dq, tq, outer[(sj + 1) % len(outer)])]:
            hit = (dv <= tol.on_segment) & (tv > 0) & (tv < 1) & ~ends_on
            e_seg.append(ei[hit]); e_t.append(tv[hit]); e_p.append(idx[hit])
        # proper crossings
        c1, c2 = _cross(a, b, p), _cross(a, b, q)
        c3, c4 = _cross(p, q, a), _cross(p, q, b)
        proper = (np.sign(c1) * np.sign(c2) < 0) & (np.sign(c3) * np.sign(c4) < 0)
        proper &= ~ends_on & (dp > tol.on_segment) & (dq > tol.on_segment)
        if proper.any():
            ci, cj = ei[proper], sj[proper]
            t = c3[proper] / (c3[proper] - c4[proper])  # divide only where the lines do cross
            s = c1[proper] / (c1[proper] - c2[proper])
            la, lb = edges[ci, 0], edges[ci, 1]
            # original coordinates interpolated directly (no centre round trip needed)
            oa, ob = inp.lr_xyz[la], inp.lr_xyz[lb]
            cxyz = oa + t[:, None] * (ob - oa)
            cross_xy = cxyz[:, :2] - centre
            cross_z = cxyz[:, 2]
            ha, hb = inp.hr_xyz[outer[cj], 2], inp.hr_xyz[outer[(cj + 1) % len(outer)], 2]
            cross_zh = ha + s * (hb - ha)
            nc = len(ci)
            cid = n + n_keep + np.arange(nc)
            # a crossing a hair from an HR vertex is that HR vertex (HR wins)
            dd, hn = near_hr(cross_xy)
            near = dd <= tol.merge
            cid = np.where(near, hn, cid)
            e_seg.append(ci); e_t.append(t); e_p.append(cid)
            recs_seg.append(cj); recs_s.append(s); recs_p.append(cid)
            # renumber surviving crossings compactly
            keep_c = ~near
            cross_xy, cross_z, cross_zh = cross_xy[keep_c], cross_z[keep_c], cross_zh[keep_c]
            cross_src = np.flatnonzero(keep_c)
            remap = np.full(nc, -1, np.int64)
            remap[cross_src] = n + n_keep + np.arange(len(cross_src))
            for lst in (e_p, recs_p):
                arr = lst[-1]
                isc = arr >= n + n_keep
                arr[isc] = remap[arr[isc] - (n + n_keep)]
    nc = len(cross_xy)
    N = n + n_keep + nc
    pts = np.vstack([hxy, lxy[keep], cross_xy])

    # ---- outer chain ----------------------------------------------------------------------
    _, _, rp = _chain(np.concatenate(recs_seg), np.concatenate(recs_s), np.concatenate(recs_p))
    chain = rp[np.r_[True, rp[1:] != rp[:-1]]]
    if len(chain) > 1 and chain[0] == chain[-1]:
        chain = chain[:-1]
    segs = [np.stack([chain, np.roll(chain, -1)], axis=1)]
    for lp in inp.inner_loops:
        segs.append(np.stack([lp, np.roll(lp, -1)], axis=1))

    # ---- LR edge pieces outside the outer polygon ------------------------------------------
    es, et, ep = _chain(np.concatenate(e_seg), np.concatenate(e_t), np.concatenate(e_p))
    same = es[1:] == es[:-1]
    pa, pb = ep[:-1][same], ep[1:][same]
    pe, tm = es[:-1][same], 0.5 * (et[:-1] + et[1:])[same]
    ok = pa != pb
    pa, pb, pe, tm = pa[ok], pb[ok], pe[ok], tm[ok]
    valid = (pa >= 0) & (pb >= 0)
    # inside/outside by the piece's midpoint on its LR edge (also defined for dropped ends)
    mid = ea[pe] + tm[:, None] * (eb[pe] - ea[pe])
    outside = ~shapely.contains_xy(p_out, mid[:, 0], mid[:, 1])
    if (outside & ~valid).any():
        raise TriangulationError(
            "an LR edge outside the outer border ends in a dropped LR vertex",
            hint="an inner border touches the outer border or the LR faces are inconsistent",
        )
    pieces = np.stack([pa, pb], axis=1)[outside & valid]
    segs.append(pieces)
    seg_all = np.unique(np.sort(np.concatenate(segs), axis=1), axis=0)
    seg_all = seg_all[seg_all[:, 0] != seg_all[:, 1]]

    # ---- holes (inner polygons, holes of R) and Triangle --------------------------------
    holes = [np.asarray(pin.representative_point().coords[0]) for pin in p_ins]
    region_r = _region_r(lxy, inp.lr_faces)
    for hole in getattr(region_r, "interiors", []):
        hp = shapely.Polygon(hole)
        rp_ = hp.representative_point()
        if not any(pin.contains(rp_) for pin in p_ins):
            holes.append(np.asarray(rp_.coords[0]))
    tri_in: dict = {"vertices": pts, "segments": seg_all}
    if holes:
        tri_in["holes"] = np.asarray(holes)
    try:
        out = _triangle.triangulate(tri_in, "pQ")
    except Exception as exc:  # Triangle reports failures as RuntimeError / ValueError
        raise TriangulationError(f"Triangle failed: {exc}") from exc
    ov = out["vertices"]
    if len(ov) != N:
        extra = ov[N] + centre if len(ov) > N else None
        raise TriangulationError(
            f"Triangle added {len(ov) - N} Steiner points (first at {extra}); "
            "segments cross or a vertex lies on a segment",
            hint="check the borders for self-touching or a vertex a hair off a border edge",
        )
    faces = np.asarray(out.get("triangles", np.empty((0, 3))), dtype=np.int64)

    # ---- per-point attributes ----------------------------------------------------------
    xyz = np.vstack([inp.hr_xyz, inp.lr_xyz[keep], np.column_stack([cross_xy + centre, cross_z])])
    origin = np.concatenate([np.full(n, ORIGIN_HR, np.uint8), np.full(n_keep, ORIGIN_LR, np.uint8),
                             np.full(nc, ORIGIN_CROSSING, np.uint8)])
    source_id = np.concatenate([inp.hr_id, inp.lr_id[keep], np.full(nc, -1, np.int64)])
    z_low = np.concatenate([inp.hr_z_low, inp.lr_xyz[keep, 2], cross_z])
    lzh = inp.lr_z_high[keep].copy()
    on_outer = np.zeros(N, bool)
    on_outer[chain] = True
    on_inner = np.zeros(N, bool)
    for lp in inp.inner_loops:
        on_inner[lp] = True
    kl = lxy[keep]
    lr_in_c = shapely.intersects_xy(zone_c, kl[:, 0], kl[:, 1]) | on_ring_lr[keep]
    # LR vertex on the outer border without z_high from the DB: take the HR border edge
    lr_ring_zh = np.full(m, np.nan)
    lr_ring_zh[on_ring_lr] = ring_zh_lr
    lzh = np.where(np.isnan(lzh), lr_ring_zh[keep], lzh)
    miss = lr_in_c & ~np.isfinite(lzh)
    if miss.any():
        i = int(np.flatnonzero(miss)[0])
        raise CoverageError(
            f"{int(miss.sum())} LR vertices inside zone C have no HR face above them (first: id "
            f"{int(inp.lr_id[keep][i])} at {xyz[n + i, 0]:.3f}, {xyz[n + i, 1]:.3f})",
            hint="the HR collar has a hole there; fill it or move the borders",
        )
    lzh[~lr_in_c] = np.nan
    z_high = np.concatenate([inp.hr_xyz[:, 2], lzh, cross_zh])
    in_zone_c = np.concatenate([np.ones(n, bool), lr_in_c, np.ones(nc, bool)])
    # zone-C faces: the outer border is a constraint, so a face is on one side of it. A face
    # with a vertex outside zone C is outside; one with a vertex strictly inside zone C (in
    # zone C, not on the outer border) is inside; only faces with all three vertices on the
    # outer border need a geometric test (few).
    strict_in = in_zone_c & ~on_outer
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    face_zc = strict_in[f0] | strict_in[f1] | strict_in[f2]
    out_c = ~in_zone_c
    face_out = out_c[f0] | out_c[f1] | out_c[f2]
    undecided = np.flatnonzero(~face_zc & ~face_out)
    if len(undecided):
        cen = pts[faces[undecided]].mean(axis=1)
        face_zc[undecided] = shapely.contains_xy(zone_c, cen[:, 0], cen[:, 1])
    if (face_zc & face_out).any():
        raise TriangulationError("a triangle straddles the outer border (internal error)")
    on_rb = np.zeros(N, bool)
    rb_recs = on_rb_edge[es] & (ep >= 0)
    on_rb[ep[rb_recs]] = True
    on_rb &= ~on_inner

    # ---- points Triangle did not use (exact duplicates) -------------------------------------
    cnt = np.bincount(faces.ravel(), minlength=N)
    unused = cnt == 0
    if not use_tree and unused.any():
        return None
    if unused.any():
        if (unused & (on_inner | on_outer)).any():
            raise TriangulationError(
                f"{int((unused & (on_inner | on_outer)).sum())} border vertices are not in the triangulation "
                "(duplicate points on a border?)"
            )
        _warn_or_raise(tol, f"{int(unused.sum())} duplicate points were left out of the triangulation")
        new = np.cumsum(~unused) - 1
        faces = new[faces]
        sel = ~unused
        chain, inner_out = new[chain], [new[lp] for lp in inp.inner_loops]
        xyz, origin, source_id, z_low, z_high = xyz[sel], origin[sel], source_id[sel], z_low[sel], z_high[sel]
        on_inner, on_outer, on_rb, in_zone_c = on_inner[sel], on_outer[sel], on_rb[sel], in_zone_c[sel]
    else:
        inner_out = [lp.copy() for lp in inp.inner_loops]

    stats = {
        "hr_points": n,
        "lr_points": n_keep,
        "crossings": nc,
        "lr_merged": int(merged.sum()),
        "lr_dropped": int((used & ~merged & ~keep).sum()),
        "lr_on_outer_border": int(on_ring_lr.sum()),
        "segments": int(len(seg_all)),
        "duplicates_left_out": int(unused.sum()),
    }
    return TransitionMesh(
        xyz=xyz, faces=faces, origin=origin, source_id=source_id, z_low=z_low, z_high=z_high,
        on_inner_border=on_inner, on_outer_border=on_outer, on_r_boundary=on_rb, in_zone_c=in_zone_c,
        face_in_zone_c=face_zc, outer_chain=chain, inner_loops=inner_out, centre=centre, stats=stats,
    )


def _region_r(lxy: np.ndarray, lr_faces: np.ndarray) -> shapely.Geometry:
    """Plan union (shapely) of the imported LR faces, in the local frame."""
    if len(lr_faces) == 0:
        return shapely.Polygon()
    tris = shapely.polygons(lxy[lr_faces])
    try:
        return shapely.coverage_union_all(tris)  # fast path: a TIN is a valid coverage
    except Exception:  # pragma: no cover - shapely raises on invalid coverages in some versions
        return shapely.union_all(tris)
