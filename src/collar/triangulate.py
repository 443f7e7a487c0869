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

Tolerance policy (one :class:`~collar.tolerance.Tolerance`, HR wins, LR exact outside):

Outside the outer border the transition *is* the LR surface cut by the border: at every point
of every face there, within ``tol.exact_height`` = 1e-9 × (plan extent of R + height range), as
``quality.check_transition_on_lr`` measures on the exact overlay. That holds only if every LR
vertex outside the border is a point at its own position and every LR edge keeps its trace,
from where it meets the border. So merges are allowed only where they cost no height:

* an LR vertex within ``tol.merge`` of an HR vertex is merged into it (its LR edges are
  re-attached to the HR vertex) when it lies inside the outer border — its LR edges are cut at
  the border where they really are, so nothing outside moves — and outside (or on) it only
  where the LR faces around it are so nearly coplanar that moving it by d changes no height by
  more than a quarter of that limit (2·d·spread of their gradients); otherwise it is kept apart;
* an LR vertex inside an inner polygon, or within ``tol.on_segment`` of an inner border, is
  dropped (zone A; splitting an inner-border edge would break the seam with the HR object);
* an LR vertex within ``tol.on_segment`` of the interior of an outer border segment is kept and
  the outer border is split at it (it becomes an outer-border vertex, like a crossing);
* every LR edge, at its original position, is cut where it crosses the outer border (the
  crossing lies on the LR edge, z from it). A border vertex stands in for the crossing (or splits
  the edge) only when the edge passes within ``min(limit/bend, limit)`` of it (bend: the gradient
  jump across the edge; the length cap keeps a rerouted edge from crossing its neighbours);
* the boundary of R is the seam with zone B and is never merged, split or moved. If the outer
  border comes within ``tol.merge + tol.on_segment`` of it, the import missed LR faces:
  :class:`~collar.errors.CoverageError` (step 1 should select the LR faces meeting zone C
  buffered by that distance).

Small angles (the rule, measured per case in the report's ``min_angle``): step 2 adds no
Steiner points, so a thin triangle comes from two input points close together (a needle) or a
point close to a constraint edge (a cap). The policy removes those it can without bending the
LR outside the border: near-duplicates inside the border are merged, LR vertices a hair off a
border segment go onto the border, crossings a hair from a border vertex use the vertex where
the LR is flat there. What is left is forced by the input and reported with its cause: an LR
edge crossing the border micrometres from an HR border vertex where the LR bends (on the range
scan: 8e-5°, a crossing 0.18 µm from a border vertex), an LR vertex kept beside an HR vertex,
or the HR collar's own spacing.

Faces on the border (all three points on it) are assigned to zone C by topology (a chain edge
in the chain's direction), not by a point-in-polygon test: a crossing rounded 1e-10 off the
border line makes slivers whose centroid test would be decided by rounding.

Near-duplicates are found without a k-d tree over all HR points in the common case: LR points
are checked against the border vertices only, and a short HR–LR edge (not one kept apart on
purpose, or a point Triangle drops as a duplicate) in the result triggers one redo with a full tree.

Triangle (``triangle`` package) is called with ``p`` only: no quality (``q``) or area (``a``)
switch, so it adds no Steiner points; the output vertex count is checked against the input.
All geometry is done in a local frame (``centre`` = rounded mean of the HR plan coordinates is
subtracted); the output carries the *original* input coordinates, copied by index.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
import triangle as _triangle
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from collar.errors import CoverageError, InputError, TriangulationError
from collar.locate import face_gradient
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
    kept_near_hr : (N,) bool, optional
        LR points within ``tol.merge`` of an HR point kept apart on purpose (merging them would
        bend the LR surface outside the outer border).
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
    kept_near_hr: NDArray[np.bool_] | None = None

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


def triangulate_transition(inp: CollarInput, tol: Tolerance = DEFAULT, *,
                           progress: Callable[[float], None] | None = None) -> TransitionMesh:
    """Constrained Delaunay triangulation of region R (step 2).

    Parameters
    ----------
    inp : CollarInput
        HR collar vertices, imported LR vertices / faces, borders.
    tol : Tolerance
        ``merge`` and ``on_segment`` decide near-duplicates and points on segments,
        ``exact_rel`` which of those merges leave the LR surface unbent outside the outer border.
    progress : callable, optional
        Gets the fraction done after each stage, by the stage's share of the work
        (:data:`TRIANGULATE_SHARES`). Triangle itself is one call and cannot report from
        inside, so the bar steps over it; a redo with the k-d tree reports within what is left.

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
    # Fast path without a k-d tree over the (many) HR points: an LR point within tol.merge of an
    # HR point is a Delaunay neighbour of it, so a too-short HR-LR edge in the result reveals it;
    # only then is the triangulation redone with the tree (rare).
    say = progress or (lambda f: None)
    mesh = _triangulate(inp, tol, use_tree=False, say=say)
    if mesh is None or _has_near_duplicates(mesh, len(inp.hr_xyz), tol):
        # the redo is reported in the last share (the bar must not run backwards)
        last = TRIANGULATE_SHARES["attributes"]
        mesh = _triangulate(inp, tol, use_tree=True, say=lambda f: say(last + (1.0 - last) * f))
    assert mesh is not None  # with the tree, duplicates are left out, never a redo
    say(1.0)
    return mesh


#: cumulative share of :func:`triangulate_transition`'s work done after each stage, measured on
#: the bench's 1M case (873 k HR collar vertices, 1.75 M faces; 2.9 and 4.2 s in all at load 7,
#: shares within 3 points of each other): the input (frame, LR edges, merges, border crossings,
#: segments) ~10 %, Triangle ~70 %, the point attributes and zone flags ~15 %, the duplicate check ~5 %
TRIANGULATE_SHARES = {"input": 0.10, "triangle": 0.80, "attributes": 0.95}


def _has_near_duplicates(mesh: TransitionMesh, n_hr: int, tol: Tolerance) -> bool:
    """A short HR–LR edge whose LR end could have been merged (not one kept on purpose)."""
    f = mesh.faces
    sel = f[(f[:, 0] >= n_hr) | (f[:, 1] >= n_hr) | (f[:, 2] >= n_hr)]  # faces touching an LR point or crossing (few)
    if len(sel) == 0:
        return False
    a = sel.ravel()
    b = np.roll(sel, -1, axis=1).ravel()
    mixed = (a < n_hr) != (b < n_hr)
    a, b = a[mixed], b[mixed]
    lr_end = np.where(a >= n_hr, a, b)
    a, b = a[mesh.origin[lr_end] == ORIGIN_LR], b[mesh.origin[lr_end] == ORIGIN_LR]
    lr_end = np.where(a >= n_hr, a, b)
    xy = mesh.xyz[:, :2] - mesh.centre
    d = np.hypot(*(xy[a] - xy[b]).T)
    kept = mesh.kept_near_hr if mesh.kept_near_hr is not None else np.zeros(mesh.n_vertices, bool)
    return bool(((d <= tol.merge) & ~kept[lr_end]).any())


# --------------------------------------------------------------------------------------------
# the phases of step 2, in order
# --------------------------------------------------------------------------------------------


@dataclass
class _Frame:
    """The collar in the local frame: plan coordinates and border polygons."""

    centre: NDArray[np.float64]
    hxy: NDArray[np.float64]
    lxy: NDArray[np.float64]
    outer: NDArray[np.int64]
    p_out: shapely.Polygon
    p_ins: list[shapely.Polygon]
    zone_c: shapely.Polygon
    free: float  # height change that counts as none outside the outer border (see _bend_limits)

    @property
    def n(self) -> int:
        return len(self.hxy)


@dataclass
class _LrEdges:
    """Undirected edges of the imported LR faces, with what the tolerance policy needs."""

    edges: NDArray[np.int64]  # (E, 2) LR vertex indices
    on_rb: NDArray[np.bool_]  # (E,) used by one imported face: boundary of R
    rb_vertex: NDArray[np.bool_]  # (m,) LR vertex on the boundary of R
    bend: NDArray[np.float64]  # (E,) |grad T1 - grad T2| of its two faces (inf on R's boundary)
    spread: NDArray[np.float64]  # (m,) largest |grad Ti - grad Tj| among faces around an LR vertex


@dataclass
class _LrVertices:
    """What the tolerance policy made of each imported LR vertex."""

    merged: NDArray[np.bool_]
    keep: NDArray[np.bool_]
    dropped: NDArray[np.bool_]
    kept_near_hr: NDArray[np.bool_]  # (m,) within tol.merge of an HR vertex, kept for exactness
    moved: NDArray[np.bool_]  # (m,) merged outside the outer border (its edges move with it)
    pidx: NDArray[np.int64]  # (m,) point index (-1 dropped)
    on_ring: NDArray[np.bool_]
    ring_seg: NDArray[np.int64]  # per on-ring vertex (in index order): ring segment and parameter
    ring_s: NDArray[np.float64]

    @property
    def n_keep(self) -> int:
        return int(self.keep.sum())


@dataclass
class _Splits:
    """Points on LR edges (edge, parameter, point) and on the outer ring (segment, parameter, point)."""

    e_seg: list[np.ndarray]
    e_t: list[np.ndarray]
    e_p: list[np.ndarray]
    r_seg: list[np.ndarray]
    r_s: list[np.ndarray]
    r_p: list[np.ndarray]
    cross_xyz: NDArray[np.float64]  # (nc, 3) original coordinates
    cross_zh: NDArray[np.float64]


def _triangulate(inp: CollarInput, tol: Tolerance, use_tree: bool,
                 say: Callable[[float], None]) -> TransitionMesh | None:
    """Worker of :func:`triangulate_transition`; ``use_tree``: find HR near-duplicates up front;
    ``say``: fraction done (:data:`TRIANGULATE_SHARES`).

    Returns None (redo with the tree) when, without it, Triangle dropped an LR point or crossing
    as an exact duplicate.
    """
    _require_z_low(inp)
    fr = _local_frame(inp, tol)
    le = _lr_edges(inp, fr)
    _refuse_border_near_r_boundary(fr, le, tol)
    lv = _merge_drop_or_keep_lr_vertices(inp, fr, le, tol, use_tree)
    sp = _split_lr_edges_at_outer_border(inp, fr, le, lv, tol)
    n_keep, nc = lv.n_keep, len(sp.cross_xyz)
    pts = np.vstack([fr.hxy, fr.lxy[lv.keep], sp.cross_xyz[:, :2] - fr.centre])
    chain = _outer_chain(sp)
    pieces, es, ep = _lr_pieces_outside(fr, le, lv, sp, chain, pts)
    segs = [np.stack([chain, np.roll(chain, -1)], axis=1), pieces]
    segs += [np.stack([lp, np.roll(lp, -1)], axis=1) for lp in inp.inner_loops]
    seg_all = np.unique(np.sort(np.concatenate(segs), axis=1), axis=0)
    seg_all = seg_all[seg_all[:, 0] != seg_all[:, 1]]
    say(TRIANGULATE_SHARES["input"])
    faces = _run_triangle(pts, seg_all, _hole_points(inp, fr), fr.centre)
    say(TRIANGULATE_SHARES["triangle"])
    mesh = _point_attributes(inp, fr, lv, sp, chain, faces, pts)
    on_rb = np.zeros(len(pts), bool)
    rb_recs = le.on_rb[es] & (ep >= 0)
    on_rb[ep[rb_recs]] = True
    mesh.on_r_boundary = on_rb & ~mesh.on_inner_border
    mesh.stats = {
        "hr_points": fr.n,
        "lr_points": n_keep,
        "crossings": nc,
        "lr_merged": int(lv.merged.sum()),
        "lr_dropped": int(lv.dropped.sum()),
        "lr_kept_near_hr": int(lv.kept_near_hr.sum()),
        "lr_on_outer_border": int(lv.on_ring.sum()),
        "segments": int(len(seg_all)),
    }
    say(TRIANGULATE_SHARES["attributes"])
    return _leave_out_duplicates(mesh, tol, use_tree)


def _require_z_low(inp: CollarInput) -> None:
    bad = ~np.isfinite(inp.hr_z_low)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CoverageError(
            f"{int(bad.sum())} HR collar vertices have no LR face under them (first: id {int(inp.hr_id[i])} "
            f"at {inp.hr_xyz[i, 0]:.3f}, {inp.hr_xyz[i, 1]:.3f})",
            hint="the imported LR model must cover the whole collar",
        )


def _local_frame(inp: CollarInput, tol: Tolerance) -> _Frame:
    # an integer-valued centre, so x - centre is exact (Sterbenz) for nearby x
    centre = np.round(inp.hr_xyz[:, :2].mean(axis=0))
    hxy = inp.hr_xyz[:, :2] - centre
    lxy = inp.lr_xyz[:, :2] - centre
    outer = inp.outer_loop
    p_out = shapely.Polygon(hxy[outer])
    p_ins = [shapely.Polygon(hxy[lp]) for lp in inp.inner_loops]
    zone_c = shapely.Polygon(hxy[outer], [hxy[lp] for lp in inp.inner_loops])
    for g in [p_out, zone_c]:
        shapely.prepare(g)
    used = np.unique(inp.lr_faces)
    # a quarter of the checked limit (quality.check_transition_on_lr), leaving room for rounding
    free = 0.25 * tol.exact_height(np.vstack([inp.lr_xyz[used], inp.hr_xyz]))
    return _Frame(centre, hxy, lxy, outer, p_out, p_ins, zone_c, free)


def _lr_edges(inp: CollarInput, fr: _Frame) -> _LrEdges:
    """Edges of the imported LR faces, the boundary of R, and how much the LR surface bends
    across each edge and around each vertex (plane gradients of the faces, local frame)."""
    m = len(fr.lxy)
    f = inp.lr_faces
    he = np.sort(np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    edges, inv, counts = np.unique(he, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    on_rb = counts == 1
    rb_vertex = np.zeros(m, bool)
    rb_vertex[edges[on_rb].ravel()] = True
    g = face_gradient(np.c_[fr.lxy, inp.lr_xyz[:, 2]], f) if len(f) else np.zeros((0, 2))
    g = np.where(np.isfinite(g), g, np.inf)
    face_of = np.repeat(np.arange(len(f)), 3)
    gmin = np.full((len(edges), 2), np.inf)
    gmax = np.full((len(edges), 2), -np.inf)
    np.minimum.at(gmin, inv, g[face_of])
    np.maximum.at(gmax, inv, g[face_of])
    with np.errstate(invalid="ignore"):
        bend = np.hypot(*(gmax - gmin).T)
    bend = np.where(on_rb | ~np.isfinite(bend), np.inf, bend)
    vmin = np.full((m, 2), np.inf)
    vmax = np.full((m, 2), -np.inf)
    np.minimum.at(vmin, f.ravel(), np.repeat(g, 3, axis=0))
    np.maximum.at(vmax, f.ravel(), np.repeat(g, 3, axis=0))
    with np.errstate(invalid="ignore"):
        spread = np.hypot(*(vmax - vmin).T)
    spread = np.where(np.isfinite(spread), spread, np.inf)
    return _LrEdges(edges, on_rb, rb_vertex, bend, spread)


def _refuse_border_near_r_boundary(fr: _Frame, le: _LrEdges, tol: Tolerance) -> None:
    """The boundary of R is the seam with zone B, never merged, split or moved: the outer border
    must keep clear of it by more than the distances the policy may merge or split across."""
    e = le.edges[le.on_rb]
    rb_lines = shapely.linestrings(np.stack([fr.lxy[e[:, 0]], fr.lxy[e[:, 1]]], axis=1))
    ring = shapely.linestrings(np.stack([fr.hxy[fr.outer], fr.hxy[np.roll(fr.outer, -1)]], axis=1))
    gap = tol.merge + tol.on_segment
    ri, _ = shapely.STRtree(rb_lines).query(ring, predicate="dwithin", distance=gap)
    if len(ri):
        p0 = fr.hxy[fr.outer[ri[0]]] + fr.centre
        raise CoverageError(
            f"the outer border comes within {gap:g} of the boundary of the imported LR faces "
            f"(near {p0[0]:.3f}, {p0[1]:.3f}): the LR faces beyond it are missing",
            hint=f"import the LR faces that intersect zone C buffered by {gap:g} (tol.merge + tol.on_segment)",
        )


def _merge_drop_or_keep_lr_vertices(inp: CollarInput, fr: _Frame, le: _LrEdges, tol: Tolerance,
                                    use_tree: bool) -> _LrVertices:
    """Merge an LR vertex into an HR vertex within ``tol.merge`` — inside the outer border always,
    outside (or on) it only where the LR surface is flat enough around it that the move bends it
    by no more than ``fr.free``; drop those in zone A; find those on the outer border."""
    n, m = fr.n, len(fr.lxy)
    used = np.zeros(m, bool)
    used[inp.lr_faces.ravel()] = True
    dist, nn = _near_hr(inp, fr, tol, use_tree)(fr.lxy)
    near = used & (dist <= tol.merge) & ~le.rb_vertex
    lr_pts = shapely.points(fr.lxy)
    inside = shapely.contains_xy(fr.p_out, fr.lxy[:, 0], fr.lxy[:, 1])
    # moving L by d to H changes the LR heights there by at most 2·d·spread (planes through L)
    with np.errstate(invalid="ignore"):
        flat_enough = 2.0 * dist * le.spread <= fr.free
    merged = near & (inside | flat_enough)
    kept_near_hr = near & ~merged
    drop = ~used | merged
    in_zone_a = np.zeros(m, bool)
    for pin in fr.p_ins:
        in_zone_a |= shapely.dwithin(lr_pts, pin, tol.on_segment)  # inside or a hair from the border
    drop |= in_zone_a & ~merged
    keep = ~drop
    pidx = np.full(m, -1, np.int64)
    pidx[merged] = nn[merged]
    pidx[keep] = n + np.arange(int(keep.sum()))
    on_ring, seg, s = _lr_vertices_on_outer_border(fr, np.flatnonzero(keep), lr_pts, tol)
    return _LrVertices(merged, keep, used & ~merged & ~keep, kept_near_hr & keep, merged & ~inside, pidx, on_ring, seg, s)


def _near_hr(inp: CollarInput, fr: _Frame, tol: Tolerance, use_tree: bool):
    """Nearest HR point within tol.merge: (distance, index; n where none) for query points.

    Border vertices are always searched (small tree): an LR point on top of one would carry
    constraint segments through it, which Triangle does not survive. Other HR points only with
    ``use_tree`` (see :func:`triangulate_transition`)."""
    n = fr.n
    if use_tree:
        tree_idx = None
        hr_tree = cKDTree(fr.hxy, leafsize=64, balanced_tree=False, compact_nodes=False)
    else:
        tree_idx = np.unique(np.concatenate([fr.outer, *inp.inner_loops]))
        hr_tree = cKDTree(fr.hxy[tree_idx])

    def near_hr(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, i = hr_tree.query(q, distance_upper_bound=tol.merge)
        if tree_idx is not None:
            i = np.where(i < len(tree_idx), tree_idx[np.minimum(i, len(tree_idx) - 1)], n)
        return d, i

    return near_hr


def _lr_vertices_on_outer_border(fr: _Frame, kidx: np.ndarray, lr_pts: np.ndarray,
                                 tol: Tolerance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept LR vertices within tol.on_segment of the outer ring (nearest ring segment wins): they
    become outer-border vertices. Returns (mask (m,), ring segment, parameter) per such vertex."""
    m = len(fr.lxy)
    on_ring = np.zeros(m, bool)
    outer = fr.outer
    ring_a, ring_b = fr.hxy[outer], fr.hxy[np.roll(outer, -1)]
    tree = shapely.STRtree(shapely.linestrings(np.stack([ring_a, ring_b], axis=1)))
    empty = (on_ring, np.zeros(0, np.int64), np.zeros(0))
    if len(kidx) == 0:
        return empty
    pi, sj = tree.query(lr_pts[kidx], predicate="dwithin", distance=tol.on_segment)
    if len(pi) == 0:
        return empty
    d, s = _seg_point_dist(fr.lxy[kidx[pi]], ring_a[sj], ring_b[sj])
    order = np.lexsort((d, pi))
    pi, sj, s = pi[order], sj[order], s[order]
    first = np.r_[True, pi[1:] != pi[:-1]]
    pi, sj, s = pi[first], sj[first], s[first]
    inner = (s > 0) & (s < 1)  # nearest to a ring vertex: beside the border, not on it
    pi, sj, s = pi[inner], sj[inner], s[inner]
    on_ring[kidx[pi]] = True
    order = np.argsort(kidx[pi])  # records in LR index order, like the mask
    return on_ring, sj[order], s[order]


def _ring_with_lr_vertices(fr: _Frame, lv: _LrVertices) -> tuple[list, list, list, np.ndarray, np.ndarray, np.ndarray]:
    """The outer ring with the LR vertices on it: (segment, parameter, point) record lists, and
    the points in ring order with their ring segment and parameter."""
    L = len(fr.outer)
    r_seg = [np.arange(L), lv.ring_seg]
    r_s = [np.zeros(L), lv.ring_s]
    r_p = [fr.outer.copy(), lv.pidx[np.flatnonzero(lv.on_ring)]]
    order = np.lexsort((np.concatenate(r_s), np.concatenate(r_seg)))
    return r_seg, r_s, r_p, np.concatenate(r_p)[order], np.concatenate(r_seg)[order], np.concatenate(r_s)[order]


def _split_lr_edges_at_outer_border(inp: CollarInput, fr: _Frame, le: _LrEdges, lv: _LrVertices,
                                    tol: Tolerance) -> _Splits:
    """Where every LR edge, at its original position, meets the outer border.

    The border here is the ring of HR border vertices with the LR vertices on it inserted (the
    final chain minus crossings). A chain vertex within ``tol.on_segment`` of an LR edge splits it
    (no crossing is made) and a crossing within ``tol.merge`` of a chain vertex is that vertex —
    both only where the LR surface bends across the edge by so little that routing the edge
    through the vertex changes no height by more than ``fr.free``. Otherwise the crossing is
    made, exactly on the LR edge, however close to a border vertex: the LR surface outside the
    border keeps every edge's trace (the cost is a short border edge, see the module docstring).
    """
    r_seg, r_s, r_p, pre, pre_seg, pre_s = _ring_with_lr_vertices(fr, lv)
    m = len(le.edges)
    ends = [lv.pidx[le.edges[:, 0]], lv.pidx[le.edges[:, 1]]]
    out = _Splits([np.arange(m), np.arange(m)], [np.zeros(m), np.ones(m)], ends, r_seg, r_s, r_p,
                  np.zeros((0, 3)), np.zeros(0))
    pairs = _lr_edges_beside_chain(fr, le, lv, pre, tol)
    if pairs is None:
        return out
    _route_through_chain_vertices(out, pairs, pre)
    cr = _proper_crossings(pairs)
    if cr is None:
        return out
    cr = _snap_crossings_to_chain_vertices(out, pairs, cr, pre, tol)
    _make_crossings(out, inp, fr, le, lv, cr, pre_seg, pre_s)
    return out


@dataclass
class _EdgeChainPairs:
    """LR edges beside segments of the outer chain (within ``tol.on_segment``), one row per pair:
    edge ``ei`` from ``a`` to ``b``, chain segment ``kj`` from ``p`` to ``q``, how far a chain
    vertex may stand in for a crossing on that edge (``reach``), each chain end's distance to the
    edge and parameter along it, and whether it lies on the edge's interior within reach."""

    ei: NDArray[np.int64]
    kj: NDArray[np.int64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    p: NDArray[np.float64]
    q: NDArray[np.float64]
    reach: NDArray[np.float64]
    dp: NDArray[np.float64]
    tp: NDArray[np.float64]
    dq: NDArray[np.float64]
    tq: NDArray[np.float64]
    on_p: NDArray[np.bool_]
    on_q: NDArray[np.bool_]


def _lr_edges_beside_chain(fr: _Frame, le: _LrEdges, lv: _LrVertices, pre: np.ndarray,
                           tol: Tolerance) -> _EdgeChainPairs | None:
    """Pairs of LR edges and chain segments (chain segment k: ``pre[k] -> pre[k+1]``) that come
    within ``tol.on_segment`` of each other; None if there are none."""
    pre_xy = np.vstack([fr.hxy, fr.lxy[lv.keep]])[pre]
    ca, cb = pre_xy, np.roll(pre_xy, -1, axis=0)
    edges = le.edges
    # edges at their original position, but those of a vertex merged outside (where the LR is flat)
    # move with it: the constraint pieces are drawn from there
    lxy = np.where(lv.moved[:, None], fr.hxy[np.clip(lv.pidx, 0, fr.n - 1)], fr.lxy)
    ea, eb = lxy[edges[:, 0]], lxy[edges[:, 1]]
    # a chain vertex may stand in for a crossing only this close to the edge: the height that
    # counts as none (as a length, ~1e-9 of the site) — a larger move could cross a neighbouring
    # edge of the same LR vertex, and on bent LR it changes heights (fr.free / bend)
    with np.errstate(divide="ignore"):
        reach = np.minimum(fr.free / le.bend, fr.free)
    tree = shapely.STRtree(shapely.linestrings(np.stack([ca, cb], axis=1)))
    ei, kj = tree.query(shapely.linestrings(np.stack([ea, eb], axis=1)), predicate="dwithin", distance=tol.on_segment)
    if len(ei) == 0:
        return None
    a, b, p, q = ea[ei], eb[ei], ca[kj], cb[kj]
    rch = reach[ei]
    dp, tp = _seg_point_dist(p, a, b)
    dq, tq = _seg_point_dist(q, a, b)
    on_p = (dp <= rch) & (tp > 0) & (tp < 1)
    on_q = (dq <= rch) & (tq > 0) & (tq < 1)
    return _EdgeChainPairs(ei, kj, a, b, p, q, rch, dp, tp, dq, tq, on_p, on_q)


def _route_through_chain_vertices(out: _Splits, pairs: _EdgeChainPairs, pre: np.ndarray) -> None:
    """Chain vertices lying on an edge's interior, where routing the edge through them is free,
    split that edge."""
    kn = (pairs.kj + 1) % len(pre)
    for hit, tv, vid in [(pairs.on_p, pairs.tp, pre[pairs.kj]), (pairs.on_q, pairs.tq, pre[kn])]:
        out.e_seg.append(pairs.ei[hit])
        out.e_t.append(tv[hit])
        out.e_p.append(vid[hit])


@dataclass
class _Crossings:
    """Proper crossings of LR edges with chain segments: the pair rows they come from
    (``sel``, a mask or index into the pairs), the edge, the chain segment, the parameters along
    the edge (``t``) and along the chain segment (``s``), and the point."""

    sel: np.ndarray
    edge: NDArray[np.int64]
    seg: NDArray[np.int64]
    t: NDArray[np.float64]
    s: NDArray[np.float64]
    xy: NDArray[np.float64]


def _proper_crossings(pairs: _EdgeChainPairs) -> _Crossings | None:
    """The pairs that cross properly (strict signs: an edge ending on the chain or through a vertex
    has none, nor one already routed through a chain vertex of the pair); None if none do."""
    a, b, p, q = pairs.a, pairs.b, pairs.p, pairs.q
    c1, c2 = _cross(a, b, p), _cross(a, b, q)
    c3, c4 = _cross(p, q, a), _cross(p, q, b)
    proper = (np.sign(c1) * np.sign(c2) < 0) & (np.sign(c3) * np.sign(c4) < 0)
    proper &= ~(pairs.on_p | pairs.on_q)
    if not proper.any():
        return None
    t = c3[proper] / (c3[proper] - c4[proper])
    s = c1[proper] / (c1[proper] - c2[proper])
    xy = a[proper] + t[:, None] * (b[proper] - a[proper])
    return _Crossings(proper, pairs.ei[proper], pairs.kj[proper], t, s, xy)


def _snap_crossings_to_chain_vertices(out: _Splits, pairs: _EdgeChainPairs, cr: _Crossings, pre: np.ndarray,
                                      tol: Tolerance) -> _Crossings:
    """A crossing a hair (``tol.merge``) from a chain vertex is that vertex, where the LR surface
    allows it (within reach); an edge already routed through a chain vertex crosses nowhere else
    within ``tol.merge`` of it. Splits the edges at the snapped ones; returns the crossings left."""
    sel, ci, ck, xy = cr.sel, cr.edge, cr.seg, cr.xy
    p, q, rch = pairs.p[sel], pairs.q[sel], pairs.reach[sel]
    near_p = (np.hypot(*(xy - p).T) <= tol.merge) & (pairs.dp[sel] <= rch)
    near_q = (np.hypot(*(xy - q).T) <= tol.merge) & (pairs.dq[sel] <= rch) & ~near_p
    touched = {(int(e), int(v)) for e, v in zip(np.concatenate(out.e_seg[2:]), np.concatenate(out.e_p[2:]))}
    vp, vq = pre[ck], pre[(ck + 1) % len(pre)]
    dup = np.array([((int(e), int(u)) in touched and dpp <= tol.merge) or ((int(e), int(w)) in touched and dqq <= tol.merge)
                    for e, u, w, dpp, dqq in zip(ci, vp, vq, np.hypot(*(xy - p).T), np.hypot(*(xy - q).T))],
                   dtype=bool) if touched else np.zeros(len(ci), bool)
    snap = near_p | near_q
    out.e_seg.append(ci[snap & ~dup])
    out.e_t.append(cr.t[snap & ~dup])
    out.e_p.append(np.where(near_p, vp, vq)[snap & ~dup])
    new = ~snap & ~dup
    return _Crossings(np.flatnonzero(sel)[new], ci[new], ck[new], cr.t[new], cr.s[new], xy[new])


def _make_crossings(out: _Splits, inp: CollarInput, fr: _Frame, le: _LrEdges, lv: _LrVertices, cr: _Crossings,
                    pre_seg: np.ndarray, pre_s: np.ndarray) -> None:
    """New points where LR edges cross the outer border: exactly on the LR edge in original
    coordinates (LR height), numbered after the HR and kept LR points, placed on the ring by
    segment and parameter, with the HR border edge's height there as their ``z_high``."""
    ci, ck, t, s = cr.edge, cr.seg, cr.t, cr.s
    la, lb = le.edges[ci, 0], le.edges[ci, 1]
    oa, ob = inp.lr_xyz[la].copy(), inp.lr_xyz[lb].copy()
    for o, li in ((oa, la), (ob, lb)):  # a moved end: at its HR vertex, with the LR height there
        mv = lv.moved[li]
        o[mv, :2] = inp.hr_xyz[lv.pidx[li[mv]], :2]
        o[mv, 2] = inp.hr_z_low[lv.pidx[li[mv]]]
    cxyz = oa + t[:, None] * (ob - oa)  # original coordinates, on the LR edge
    cid = fr.n + lv.n_keep + np.arange(len(ci))
    # the ring parameter of a crossing: on ring segment pre_seg[k], between pre_s[k] and the next
    n_pre, L = len(pre_seg), len(fr.outer)
    s0 = pre_s[ck]
    s1 = np.where(pre_seg[(ck + 1) % n_pre] == pre_seg[ck], pre_s[(ck + 1) % n_pre], 1.0)
    rs = s0 + s * (s1 - s0)
    seg = pre_seg[ck]
    ha, hb = inp.hr_xyz[fr.outer[seg], 2], inp.hr_xyz[fr.outer[(seg + 1) % L], 2]
    out.e_seg.append(ci)
    out.e_t.append(t)
    out.e_p.append(cid)
    out.r_seg.append(seg)
    out.r_s.append(rs)
    out.r_p.append(cid)
    out.cross_xyz, out.cross_zh = cxyz, ha + rs * (hb - ha)


def _outer_chain(sp: _Splits) -> NDArray[np.int64]:
    """The outer border in point indices: ring vertices, LR vertices on it and crossings in ring order."""
    _, _, rp = _chain(np.concatenate(sp.r_seg), np.concatenate(sp.r_s), np.concatenate(sp.r_p))
    chain = rp[np.r_[True, rp[1:] != rp[:-1]]]
    if len(chain) > 1 and chain[0] == chain[-1]:
        chain = chain[:-1]
    return chain


def _lr_pieces_outside(fr: _Frame, le: _LrEdges, lv: _LrVertices, sp: _Splits, chain: np.ndarray,
                       pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pieces of LR edges between consecutive split points that lie outside the outer chain:
    constraint segments. Returns (pieces (k, 2), sorted edge ids, sorted point ids)."""
    es, et, ep = _chain(np.concatenate(sp.e_seg), np.concatenate(sp.e_t), np.concatenate(sp.e_p))
    same = es[1:] == es[:-1]
    pa, pb = ep[:-1][same], ep[1:][same]
    pe, tm = es[:-1][same], 0.5 * (et[:-1] + et[1:])[same]
    ok = pa != pb
    pa, pb, pe, tm = pa[ok], pb[ok], pe[ok], tm[ok]
    valid = (pa >= 0) & (pb >= 0)
    # inside/outside by the piece's midpoint on its LR edge (also defined for dropped ends)
    lxy = np.where(lv.moved[:, None], fr.hxy[np.clip(lv.pidx, 0, fr.n - 1)], fr.lxy)
    ea, eb = lxy[le.edges[pe, 0]], lxy[le.edges[pe, 1]]
    mid = ea + tm[:, None] * (eb - ea)
    chain_poly = shapely.Polygon(pts[chain])
    outside = ~shapely.contains_xy(chain_poly, mid[:, 0], mid[:, 1])
    if (outside & ~valid).any():
        raise TriangulationError(
            "an LR edge outside the outer border ends in a dropped LR vertex",
            hint="an inner border touches the outer border or the LR faces are inconsistent",
        )
    return np.stack([pa, pb], axis=1)[outside & valid], es, ep


def _hole_points(inp: CollarInput, fr: _Frame) -> list[np.ndarray]:
    """A point inside each inner polygon and each hole of R (Triangle eats the faces there)."""
    holes = [np.asarray(pin.representative_point().coords[0]) for pin in fr.p_ins]
    region_r = _region_r(fr.lxy, inp.lr_faces)
    for hole in getattr(region_r, "interiors", []):
        rp_ = shapely.Polygon(hole).representative_point()
        if not any(pin.contains(rp_) for pin in fr.p_ins):
            holes.append(np.asarray(rp_.coords[0]))
    return holes


def _run_triangle(pts: np.ndarray, segments: np.ndarray, holes: list[np.ndarray], centre: np.ndarray) -> NDArray[np.int64]:
    """Triangle's CDT (switch ``p`` only: no Steiner points, checked)."""
    tri_in: dict = {"vertices": pts, "segments": segments}
    if holes:
        tri_in["holes"] = np.asarray(holes)
    try:
        out = _triangle.triangulate(tri_in, "pQ")
    except Exception as exc:  # Triangle reports failures as RuntimeError / ValueError
        raise TriangulationError(f"Triangle failed: {exc}") from exc
    ov = out["vertices"]
    N = len(pts)
    if len(ov) != N:
        extra = ov[N] + centre if len(ov) > N else None
        raise TriangulationError(
            f"Triangle added {len(ov) - N} Steiner points (first at {extra}); "
            "segments cross or a vertex lies on a segment",
            hint="check the borders for self-touching or a vertex a hair off a border edge",
        )
    return np.asarray(out.get("triangles", np.empty((0, 3))), dtype=np.int64)


def _point_attributes(inp: CollarInput, fr: _Frame, lv: _LrVertices, sp: _Splits, chain: np.ndarray,
                      faces: np.ndarray, pts: np.ndarray) -> TransitionMesh:
    """Heights, origins and zone flags per point, zone C per face."""
    n, keep, nc = fr.n, lv.keep, len(sp.cross_xyz)
    N = n + lv.n_keep + nc
    xyz = np.vstack([inp.hr_xyz, inp.lr_xyz[keep], sp.cross_xyz])
    origin = np.concatenate([np.full(n, ORIGIN_HR, np.uint8), np.full(lv.n_keep, ORIGIN_LR, np.uint8),
                             np.full(nc, ORIGIN_CROSSING, np.uint8)])
    source_id = np.concatenate([inp.hr_id, inp.lr_id[keep], np.full(nc, -1, np.int64)])
    z_low = np.concatenate([inp.hr_z_low, inp.lr_xyz[keep, 2], sp.cross_xyz[:, 2]])
    on_outer = np.zeros(N, bool)
    on_outer[chain] = True
    on_inner = np.zeros(N, bool)
    for lp in inp.inner_loops:
        on_inner[lp] = True
    kl = fr.lxy[keep]
    lr_in_c = shapely.intersects_xy(fr.zone_c, kl[:, 0], kl[:, 1]) | lv.on_ring[keep]
    # LR vertex on the outer border without z_high from the DB: take the HR border edge
    outer, L = fr.outer, len(fr.outer)
    ha, hb = inp.hr_xyz[outer[lv.ring_seg], 2], inp.hr_xyz[outer[(lv.ring_seg + 1) % L], 2]
    lr_ring_zh = np.full(len(fr.lxy), np.nan)
    lr_ring_zh[lv.on_ring] = ha + lv.ring_s * (hb - ha)
    lzh = inp.lr_z_high[keep].copy()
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
    z_high = np.concatenate([inp.hr_xyz[:, 2], lzh, sp.cross_zh])
    in_zone_c = np.concatenate([np.ones(n, bool), lr_in_c, np.ones(nc, bool)])
    face_zc = _faces_in_zone_c(fr, faces, pts, in_zone_c, chain, on_outer)
    return TransitionMesh(
        xyz=xyz, faces=faces, origin=origin, source_id=source_id, z_low=z_low, z_high=z_high,
        on_inner_border=on_inner, on_outer_border=on_outer, on_r_boundary=np.zeros(N, bool), in_zone_c=in_zone_c,
        face_in_zone_c=face_zc, outer_chain=chain, inner_loops=[lp.copy() for lp in inp.inner_loops],
        centre=fr.centre, kept_near_hr=np.concatenate([np.zeros(n, bool), lv.kept_near_hr[keep], np.zeros(nc, bool)]),
    )


def _faces_in_zone_c(fr: _Frame, faces: np.ndarray, pts: np.ndarray, in_zone_c: np.ndarray, chain: np.ndarray,
                     on_outer: np.ndarray) -> NDArray[np.bool_]:
    """The outer border is a constraint, so a face is on one side of it. A face with a vertex
    outside zone C is outside; one with a vertex strictly inside zone C (in zone C, not on the
    outer border) is inside. A face with all three vertices on the outer border is inside when it
    holds a chain edge in the chain's (counter-clockwise) direction, outside when it holds one
    reversed — topology, not a point-in-polygon test, because such a face can be a sliver under
    a crossing rounded 1e-10 off the border line; only the rest (few) are tested by centroid."""
    strict_in = in_zone_c & ~on_outer
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    face_zc = strict_in[f0] | strict_in[f1] | strict_in[f2]
    out_c = ~in_zone_c
    face_out = out_c[f0] | out_c[f1] | out_c[f2]
    undecided = np.flatnonzero(~face_zc & ~face_out)
    if len(undecided):
        n = len(pts)
        fwd = np.sort(chain * n + np.roll(chain, -1))
        rev = np.sort(np.roll(chain, -1) * n + chain)
        if not shapely.is_ccw(shapely.linearrings(pts[chain])):
            fwd, rev = rev, fwd
        fu = faces[undecided]
        keys = np.stack([fu[:, 0] * n + fu[:, 1], fu[:, 1] * n + fu[:, 2], fu[:, 2] * n + fu[:, 0]], axis=1)
        has_fwd = np.isin(keys, fwd).any(axis=1)
        has_rev = np.isin(keys, rev).any(axis=1)
        chain_poly = shapely.Polygon(pts[chain])
        cen = pts[fu].mean(axis=1)
        by_centroid = shapely.contains_xy(chain_poly, cen[:, 0], cen[:, 1])
        face_zc[undecided] = np.where(has_fwd, True, np.where(has_rev, False, by_centroid))
    if (face_zc & face_out).any():
        raise TriangulationError("a triangle straddles the outer border (internal error)")
    return face_zc


def _leave_out_duplicates(mesh: TransitionMesh, tol: Tolerance, use_tree: bool) -> TransitionMesh | None:
    """Points Triangle did not use (exact duplicates): None without the tree (redo), else removed."""
    N = mesh.n_vertices
    cnt = np.bincount(mesh.faces.ravel(), minlength=N)
    unused = cnt == 0
    mesh.stats["duplicates_left_out"] = int(unused.sum())
    if not unused.any():
        return mesh
    if not use_tree:
        return None
    on_border = mesh.on_inner_border | mesh.on_outer_border
    if (unused & on_border).any():
        raise TriangulationError(
            f"{int((unused & on_border).sum())} border vertices are not in the triangulation "
            "(duplicate points on a border?)"
        )
    _warn_or_raise(tol, f"{int(unused.sum())} duplicate points were left out of the triangulation")
    new = np.cumsum(~unused) - 1
    sel = ~unused
    for name in ("xyz", "origin", "source_id", "z_low", "z_high", "on_inner_border", "on_outer_border",
                 "on_r_boundary", "in_zone_c", "kept_near_hr"):
        setattr(mesh, name, getattr(mesh, name)[sel])
    mesh.faces = new[mesh.faces]
    mesh.outer_chain = new[mesh.outer_chain]
    mesh.inner_loops = [new[lp] for lp in mesh.inner_loops]
    return mesh


def _region_r(lxy: np.ndarray, lr_faces: np.ndarray) -> shapely.Geometry:
    """Plan union (shapely) of the imported LR faces, in the local frame."""
    if len(lr_faces) == 0:
        return shapely.Polygon()
    tris = shapely.polygons(lxy[lr_faces])
    try:
        return shapely.coverage_union_all(tris)  # fast path: a TIN is a valid coverage
    except Exception:  # pragma: no cover - shapely raises on invalid coverages in some versions
        return shapely.union_all(tris)
