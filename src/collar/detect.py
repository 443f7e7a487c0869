"""Automatic borders: find the object in the HR patch from the data and trace its outline.

Pure geometry (arrays in, loops out); :mod:`collar.db.borders` stores the result as the border
set ``auto``. The recipe, each threshold stated in :class:`Detection.thresholds`:

1. **Residual Δz.** Every HR vertex gets ``Δz = z_HR − z_LR`` (the LR TIN under it). The
   co-registration error between the two models (an offset and a tilt, 0.3 m and 0.15° in the
   generated cases) is removed by a least-squares plane fitted to Δz on the HR boundary loop —
   the far edge of the collar, which is terrain by definition of a collar — refitted once on the
   boundary vertices within three spreads. The spread is σ_H when given, else 1.4826·MAD of the
   residual over the patch, re-estimated on the vertices within five spreads (so an object
   covering more than half the patch does not inflate it).
2. **Object faces** are HR faces that (a) lie farther than ``k_spread`` spreads (default 5) from
   the LR surface (mean residual of their vertices), or (b) are steeper than the LR under them by
   more than a slope threshold (median + ``k_spread`` robust spreads of the slope excess over the
   patch, at least 45°), or (c) are not 2.5D (vertical or facing down in plan: walls, the
   underside of an eave). Floor of the Δz threshold: a tenth of the median HR edge ``h``, so that
   exactly planar synthetic data does not make every face an object.
3. **Cleaning over the face adjacency** (faces sharing an edge; rings grown over shared
   vertices, one ring ≈ one HR edge): closing by ``close_edges`` rings (gaps narrower than about
   twice that many edges are bridged), specks smaller than ``min_object_area`` (default 16 h²,
   4 × 4 edges) dropped, pinholes (terrain not connected to the HR boundary) filled, then the
   object grown by ``grow_edges`` rings (default 1): faces at the object's foot that differ from
   the terrain by less than the threshold still belong to the object and must not be blended.
4. **Tracing** along HR edges: the directed edges of object faces whose twin is a terrain face,
   chained into counter-clockwise loops, one per connected object. Overhangs (eaves over the
   collar) stay with the object because the loop is the topological one at the wall's foot.
5. **Outer border**: the HR boundary peeled by ``outer_margin`` (default 2 h: the ragged last
   faces of a scan go to the LR side), never within ``min_ring`` (default 4 h) of an object.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely
import shapely.ops
from numpy.typing import NDArray
from scipy import sparse

from collar.borders import auto_outer_loop
from collar.errors import BorderError, CoverageError
from collar.locate import PlanLocator
from collar.mesh import signed_area_2d

#: 1.4826 · MAD estimates σ for normally distributed data
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class DetectParams:
    """What the user may set; ``None`` = derived from the data (see the module docstring)."""

    sigma_h: float | None = None
    k_spread: float = 5.0
    min_dz: float | None = None
    slope_deg: float | None = None
    close_edges: int = 2
    grow_edges: int = 1
    min_object_area: float | None = None
    outer_margin: float | None = None
    min_ring: float | None = None


@dataclass
class Detection:
    """Detected borders.

    Attributes
    ----------
    inner : list of (k,) int64
        One CCW loop of HR vertex ids per object.
    outer : (k,) int64
        CCW outer loop.
    object_face : (m,) bool
        HR faces enclosed by the inner loops (zone A).
    thresholds : dict
        Every number the detection used (given or derived), JSON-serialisable.
    objects : list of dict
        Per object: ``faces``, ``plan_area`` (m², inside the loop), ``centroid``.
    """

    inner: list[NDArray[np.int64]]
    outer: NDArray[np.int64]
    object_face: NDArray[np.bool_]
    thresholds: dict[str, Any] = field(default_factory=dict)
    objects: list[dict[str, Any]] = field(default_factory=list)


# ---------------------------------------------------------------------------------------
# mesh topology
# ---------------------------------------------------------------------------------------
class FaceTopology:
    """Half-edge twins, face adjacency and face–vertex incidence of a triangle mesh."""

    def __init__(self, faces: NDArray[np.int64], n_vertices: int) -> None:
        self.faces = np.asarray(faces, np.int64)
        m = len(self.faces)
        self.m, self.n = m, int(n_vertices)
        a = self.faces.ravel()
        b = np.roll(self.faces, -1, axis=1).ravel()
        self.he = np.stack([a, b], axis=1)  # half-edge h belongs to face h // 3
        n = np.int64(max(self.n, 1))
        key = a * n + b
        order = np.argsort(key, kind="stable")
        skey = key[order]
        rkey = b * n + a
        pos = np.minimum(np.searchsorted(skey, rkey), len(skey) - 1)
        self.twin = np.where(skey[pos] == rkey, order[pos], -1)
        h = np.flatnonzero(self.twin >= 0)
        fa, fb = h // 3, self.twin[h] // 3
        self.adj = sparse.coo_matrix((np.ones(len(h), np.int8), (fa, fb)), shape=(m, m)).tocsr()
        rows = np.repeat(np.arange(m), 3)
        self.inc = sparse.coo_matrix((np.ones(3 * m, np.int8), (rows, a)), shape=(m, self.n)).tocsr()
        #: vertices on the HR mesh's outer boundary (holes inside the mesh do not count)
        self.boundary_vertex = np.zeros(self.n, bool)

    def set_outer_boundary(self, loop: NDArray[np.int64]) -> None:
        self.boundary_vertex[:] = False
        self.boundary_vertex[loop] = True

    def grow(self, mask: NDArray[np.bool_], rings: int = 1) -> NDArray[np.bool_]:
        """Faces sharing a vertex with ``mask``, ``rings`` times."""
        out = mask.copy()
        for _ in range(rings):
            v = (self.inc.T @ out.astype(np.int32)) > 0
            out = (self.inc @ v.astype(np.int32)) > 0
        return out

    def shrink(self, mask: NDArray[np.bool_], rings: int = 1) -> NDArray[np.bool_]:
        return ~self.grow(~mask, rings)

    def components(self, mask: NDArray[np.bool_]) -> tuple[int, NDArray[np.int64]]:
        """Edge-connected components of the faces in ``mask``; label −1 outside it."""
        idx = np.flatnonzero(mask)
        sub = self.adj[idx][:, idx]
        k, lab = sparse.csgraph.connected_components(sub, directed=False)
        out = np.full(self.m, -1, np.int64)
        out[idx] = lab
        return int(k), out

    def region_edges(self, mask: NDArray[np.bool_], *, open_boundary: bool) -> NDArray[np.int64]:
        """Directed half-edges (k, 2) of ``mask`` faces whose twin is a face outside ``mask``
        (and, with ``open_boundary``, half-edges with no twin: the mesh boundary)."""
        h = np.flatnonzero(np.repeat(mask, 3))
        t = self.twin[h]
        keep = np.where(t >= 0, ~mask[np.maximum(t, 0) // 3], open_boundary)
        return self.he[h[keep]]


def chain_loops(edges: NDArray[np.int64], xy: NDArray[np.float64], what: str) -> list[NDArray[np.int64]]:
    """Chain directed edges into closed loops; a vertex starting two edges is a pinch."""
    if len(edges) == 0:
        return []
    starts, counts = np.unique(edges[:, 0], return_counts=True)
    if (counts > 1).any():
        v = int(starts[counts > 1][0])
        raise BorderError(
            f"the {what} touches itself or another object at one HR vertex ({int((counts > 1).sum())} such vertices; "
            f"first: vertex {v} at {xy[v, 0]:.3f}, {xy[v, 1]:.3f}): several touching objects, no simple loop",
            hint="raise --close-gap (merges objects closer than that many HR edges) or draw the inner borders",
        )
    nxt = dict(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    loops, seen = [], set()
    for s in sorted(nxt):
        if s in seen:
            continue
        loop, v = [s], nxt[s]
        seen.add(s)
        while v != s:
            if v not in nxt or v in seen:
                raise BorderError(f"the {what} is not a closed chain of HR edges at vertex {v}")
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.asarray(loop, np.int64))
    return loops


def _loop_area(loop: NDArray[np.int64], xy: NDArray[np.float64]) -> float:
    p = xy[loop] - xy[loop[0]]
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


# ---------------------------------------------------------------------------------------
# step 1-2: which faces are not terrain
# ---------------------------------------------------------------------------------------
def _wmedian(x: NDArray[np.float64], w: NDArray[np.float64]) -> float:
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][min(int(np.searchsorted(cw, 0.5 * cw[-1])), len(x) - 1)])


def _robust_spread(r: NDArray[np.float64], w: NDArray[np.float64] | None = None) -> tuple[float, float]:
    """(centre, spread): weighted median and 1.4826·weighted MAD, re-estimated twice on the
    values within five spreads. Weights are plan areas, so a finely meshed object (the scan case:
    86 k object vertices against 9 k collar vertices) does not outvote the terrain."""
    w = np.ones(len(r)) if w is None else np.maximum(w, 0) + 1e-300
    keep = np.ones(len(r), bool)
    med = _wmedian(r, w)
    s = MAD_TO_SIGMA * _wmedian(np.abs(r - med), w)
    for _ in range(2):
        if s > 0:
            keep = np.abs(r - med) <= 5 * s
        med = _wmedian(r[keep], w[keep])
        s = MAD_TO_SIGMA * _wmedian(np.abs(r[keep] - med), w[keep])
    return med, s


def _plane_fit(xy: NDArray[np.float64], d: NDArray[np.float64], spread: float | None = None) -> NDArray[np.float64]:
    """Least-squares plane d ≈ c0 + c1·x + c2·y (x, y relative to the first point)."""
    A = np.column_stack([np.ones(len(xy)), xy[:, 0], xy[:, 1]])
    c, *_ = np.linalg.lstsq(A, d, rcond=None)
    r = d - A @ c
    s = MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r)))) if spread is None else spread
    keep = np.abs(r) <= 3 * max(s, 1e-12)
    if 3 <= keep.sum() < len(d):
        c, *_ = np.linalg.lstsq(A[keep], d[keep], rcond=None)
    return np.asarray(c, np.float64)


def lr_heights(hr_xyz: NDArray[np.float64], lr_xyz: NDArray[np.float64],
               lr_faces: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """z of the LR TIN under every HR vertex and the LR slope |∇z| there (one point location
    per vertex: it is most of the detection's time, 18 of 53 s at 1 M vertices with two);
    CoverageError where there is no LR face."""
    loc = PlanLocator(lr_xyz, lr_faces, near=hr_xyz[:, :2])
    fi = loc.find(hr_xyz[:, :2])
    bad = np.flatnonzero(fi < 0)
    if len(bad):
        v = int(bad[0])
        raise CoverageError(
            f"{len(bad)} HR vertices have no LR face under them (first: vertex {v} at "
            f"{hr_xyz[v, 0]:.3f}, {hr_xyz[v, 1]:.3f}): the object cannot be told from the terrain there",
            hint="use an LR model that covers the whole HR patch (same SRID)",
        )
    return loc.z(hr_xyz[:, :2], fi), np.hypot(*loc.gradient(fi).T)


def object_candidates(hr_xyz: NDArray[np.float64], hr_faces: NDArray[np.int64], lr_xyz: NDArray[np.float64],
                      lr_faces: NDArray[np.int64], p: DetectParams, h: float,
                      outer_boundary: NDArray[np.int64]) -> tuple[NDArray[np.bool_], dict[str, Any]]:
    """HR faces that are not terrain (step 2 of the module docstring) and the thresholds used."""
    origin = hr_xyz[outer_boundary[0], :2]
    xy = hr_xyz[:, :2] - origin
    z_low, g_v = lr_heights(hr_xyz, lr_xyz, lr_faces)
    dz = hr_xyz[:, 2] - z_low
    c = _plane_fit(xy[outer_boundary], dz[outer_boundary], p.sigma_h)
    r = dz - (c[0] + c[1] * xy[:, 0] + c[2] * xy[:, 1])
    area = signed_area_2d(hr_xyz, f := hr_faces)
    v_area = np.asarray(np.bincount(f.ravel(), weights=np.repeat(np.abs(area) / 3, 3), minlength=len(r)), np.float64)
    spread = float(p.sigma_h) if p.sigma_h is not None else _robust_spread(r, v_area)[1]
    min_dz = 0.1 * h if p.min_dz is None else float(p.min_dz)
    t_dz = max(p.k_spread * spread, min_dz)
    far = np.abs(r[f].mean(axis=1)) > t_dz
    # steepness: slope excess of each face over the LR under its centroid
    flat = area > 1e-6 * h * h
    v0, v1, v2 = hr_xyz[f[:, 0]], hr_xyz[f[:, 1]], hr_xyz[f[:, 2]]
    nrm = np.cross(v1 - v0, v2 - v0)
    grad = np.hypot(nrm[:, 0], nrm[:, 1]) / np.where(flat, nrm[:, 2], 1.0)
    # the LR slope under a face: the steepest LR face under one of its vertices
    g_lr = g_v[f].max(axis=1)
    excess = np.where(flat, grad - np.nan_to_num(g_lr), np.inf)
    if p.slope_deg is not None:
        t_grad = math.tan(math.radians(p.slope_deg))
    elif flat.any():
        med, s_g = _robust_spread(excess[flat], area[flat])
        t_grad = max(med + p.k_spread * s_g, 1.0)
    else:
        t_grad = 1.0
    steep = flat & (excess > t_grad)
    cand = far | steep | ~flat
    info = {
        "co_registration_plane": {"dz0": float(c[0]), "dz_dx": float(c[1]), "dz_dy": float(c[2]),
                                  "about": [float(origin[0]), float(origin[1])]},
        "dz_spread": spread, "dz_spread_source": "sigma_h" if p.sigma_h is not None else "1.4826*MAD",
        "dz_threshold": t_dz, "slope_threshold_deg": math.degrees(math.atan(t_grad)),
        "faces_far": int(far.sum()), "faces_steep": int(steep.sum()), "faces_not_2_5d": int((~flat).sum()),
    }
    return cand, info


# ---------------------------------------------------------------------------------------
# step 3-4: clean and trace
# ---------------------------------------------------------------------------------------
def fill_holes(topo: FaceTopology, obj: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Add the terrain pieces that are not connected to the HR boundary (pinholes, courtyards)."""
    k, lab = topo.components(~obj)
    if k == 0:
        return obj
    on_bnd = np.zeros(k, bool)
    touches = (topo.inc @ topo.boundary_vertex.astype(np.int32)) > 0
    on_bnd[np.unique(lab[(lab >= 0) & touches])] = True
    return obj | ((lab >= 0) & ~on_bnd[np.maximum(lab, 0)])


def clean_objects(topo: FaceTopology, cand: NDArray[np.bool_], face_area: NDArray[np.float64], p: DetectParams,
                  h: float) -> tuple[NDArray[np.bool_], dict[str, Any]]:
    """Closing, specks dropped, holes filled, safety rings grown (step 3)."""
    closed = topo.shrink(topo.grow(cand, p.close_edges), p.close_edges) | cand if p.close_edges > 0 else cand
    min_area = 16 * h * h if p.min_object_area is None else float(p.min_object_area)
    k, lab = topo.components(closed)
    comp_area = np.bincount(lab[lab >= 0], weights=face_area[lab >= 0], minlength=max(k, 1))
    keep = (lab >= 0) & (comp_area[np.maximum(lab, 0)] >= min_area)
    obj = fill_holes(topo, keep)
    if p.grow_edges > 0:
        obj = fill_holes(topo, topo.grow(obj, p.grow_edges))
    obj, pinches = resolve_pinches(topo, absorb_mesh_holes(topo, obj))
    return obj, {"pinches_merged": pinches, "close_gap_edges": p.close_edges, "min_object_area": min_area,
                 "specks_dropped": int(((comp_area > 0) & (comp_area < min_area)).sum()),
                 "grow_edges": p.grow_edges}


def pinch_vertices(topo: FaceTopology, obj: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Vertices where the outline of ``obj`` passes twice (two objects, or two arms of one,
    touching at a vertex only)."""
    e = topo.region_edges(obj, open_boundary=False)
    starts, counts = np.unique(e[:, 0], return_counts=True)
    return starts[counts > 1]


def absorb_mesh_holes(topo: FaceTopology, obj: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Faces around a hole of the HR mesh that the object touches join the object: an outline
    cannot run across a hole (a scan's unseen patches are holes of the object, zone A)."""
    he = topo.he[(topo.twin < 0) & ~topo.boundary_vertex[topo.he[:, 0]]]
    if len(he) == 0:
        return obj
    g = sparse.coo_matrix((np.ones(len(he)), (he[:, 0], he[:, 1])), shape=(topo.n, topo.n))
    _, vlab = sparse.csgraph.connected_components(g, directed=False)
    on_hole = np.zeros(topo.n, bool)
    on_hole[he.ravel()] = True
    fv = topo.faces
    touched = np.unique(vlab[fv[obj][on_hole[fv[obj]]]])
    if len(touched) == 0:
        return obj
    hit = np.isin(vlab, touched) & on_hole
    return fill_holes(topo, obj | hit[fv].any(axis=1))


def resolve_pinches(topo: FaceTopology, obj: NDArray[np.bool_], rounds: int = 5) -> tuple[NDArray[np.bool_], int]:
    """Add the faces around each pinch vertex to the object (merging what touches there), up to
    ``rounds`` times; returns the object and how many pinches were resolved. The scan of
    ``scan_face000.ply`` set onto the Minnesota DEM has one such vertex at its foot."""
    done = 0
    for _ in range(rounds):
        pv = pinch_vertices(topo, obj)
        if len(pv) == 0:
            break
        done += len(pv)
        mark = np.zeros(topo.n, np.int32)
        mark[pv] = 1
        obj = fill_holes(topo, obj | ((topo.inc @ mark) > 0))
    return obj, done


def trace_inner(topo: FaceTopology, obj: NDArray[np.bool_], xy: NDArray[np.float64]) -> list[NDArray[np.int64]]:
    """One CCW loop of HR edges per object (step 4)."""
    touch = np.flatnonzero(obj & ((topo.inc @ topo.boundary_vertex.astype(np.int32)) > 0))
    if len(touch):
        f = int(touch[0])
        x, y = xy[topo.faces[f]].mean(axis=0)
        raise BorderError(
            f"the object reaches the HR boundary ({len(touch)} object faces touch it; first: face {f} near "
            f"{x:.3f}, {y:.3f}): there is no collar of terrain around it",
            hint="use a scan with terrain all around the object, lower --grow, or draw the inner border",
        )
    loops = chain_loops(topo.region_edges(obj, open_boundary=False), xy, "object outline")
    return [lp if _loop_area(lp, xy) > 0 else lp[::-1].copy() for lp in loops]


def trace_outer(topo: FaceTopology, obj: NDArray[np.bool_], xy: NDArray[np.float64], rings: int) -> NDArray[np.int64]:
    """The HR boundary peeled by ``rings`` face rings, never into the objects (step 5)."""
    keep = np.ones(topo.m, bool)
    for _ in range(rings):
        bnd = np.zeros(topo.n, bool)
        bnd[topo.region_edges(keep, open_boundary=True).ravel()] = True
        keep &= ~((topo.inc @ bnd.astype(np.int32)) > 0) | obj
    _, lab = topo.components(keep)
    main = np.unique(lab[obj & keep]) if obj.any() else np.array([np.argmax(np.bincount(lab[lab >= 0]))])
    region = np.isin(lab, main) & (lab >= 0)
    loops = chain_loops(topo.region_edges(region, open_boundary=True), xy, "peeled outer border")
    loops = [lp for lp in loops if _loop_area(lp, xy) > 0]
    if not loops:
        raise BorderError("the outer margin leaves no collar", hint="lower --outer-margin")
    return max(loops, key=lambda lp: _loop_area(lp, xy))


def terrain_edge(hr_xyz: NDArray[np.float64], boundary: NDArray[np.int64]) -> float:
    """Median edge length ``h`` of the HR boundary loop: the terrain's own resolution (a scan
    patched into a coarser collar has much shorter edges on the object, which must not set the
    collar's margins)."""
    return float(np.median(np.linalg.norm(hr_xyz[boundary] - hr_xyz[np.roll(boundary, -1)], axis=1)))


@dataclass
class _Patch:
    """What detection and footprint mapping share: topology, resolution, object faces."""

    xyz: NDArray[np.float64]
    topo: FaceTopology
    h: float
    obj: NDArray[np.bool_]
    info: dict[str, Any]


def _patch(hr_xyz: NDArray[np.float64], hr_faces: NDArray[np.int64], lr_xyz: NDArray[np.float64],
           lr_faces: NDArray[np.int64], p: DetectParams) -> _Patch:
    hr_xyz = np.asarray(hr_xyz, np.float64)
    hr_faces = np.asarray(hr_faces, np.int64)
    topo = FaceTopology(hr_faces, len(hr_xyz))
    boundary = auto_outer_loop(hr_faces, hr_xyz)
    topo.set_outer_boundary(boundary)
    h = terrain_edge(hr_xyz, boundary)
    cand, info = object_candidates(hr_xyz, hr_faces, np.asarray(lr_xyz, np.float64), np.asarray(lr_faces, np.int64),
                                   p, h, boundary)
    v0, v1, v2 = (hr_xyz[hr_faces[:, i]] for i in range(3))
    face_area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    obj, clean = clean_objects(topo, cand, face_area, p, h)
    info.update(clean, hr_edge_median=h, candidate_faces=int(cand.sum()))
    return _Patch(hr_xyz, topo, h, obj, info)


def _finish(pt: _Patch, obj: NDArray[np.bool_], inner: list[NDArray[np.int64]], p: DetectParams,
            labels: list[str]) -> Detection:
    """Outer border, ring widths, per-object figures."""
    xy = pt.xyz[:, :2]
    margin = 2 * pt.h if p.outer_margin is None else float(p.outer_margin)
    min_ring = 4 * pt.h if p.min_ring is None else float(p.min_ring)
    outer = trace_outer(pt.topo, obj, xy, math.ceil(margin / pt.h - 1e-9) if margin > 0 else 0)
    outer_poly = shapely.Polygon(xy[outer])
    polys = [shapely.Polygon(xy[lp]) for lp in inner]
    widths = [float(shapely.distance(outer_poly.exterior, pg)) for pg in polys]
    for lab, pg, w in zip(labels, polys, widths):
        if w < min_ring:
            _, b = shapely.ops.nearest_points(outer_poly.exterior, pg.exterior)
            raise BorderError(
                f"the collar ring around {lab} is {w:.3f} wide near {b.x:.3f}, {b.y:.3f}, less than the "
                f"minimum {min_ring:.3f} (outer margin {margin:.3f})",
                hint="lower --outer-margin or --min-ring, or use a scan reaching farther beyond the object",
            )
    info = dict(pt.info, outer_margin=margin, min_ring=min_ring, ring_width=min(widths), objects=len(inner))
    objects = [{"label": lab, "vertices": len(lp), "plan_area": float(pg.area),
                "centroid": [float(pg.centroid.x), float(pg.centroid.y)]}
               for lab, lp, pg in zip(labels, inner, polys)]
    return Detection(inner=inner, outer=outer, object_face=obj, thresholds={"params": asdict(p), **info},
                     objects=objects)


def detect_borders(hr_xyz: NDArray[np.float64], hr_faces: NDArray[np.int64], lr_xyz: NDArray[np.float64],
                   lr_faces: NDArray[np.int64], params: DetectParams | None = None) -> Detection:
    """Find the objects of an HR patch and their inner borders, and an outer border.

    Parameters
    ----------
    hr_xyz : (n, 3) float64, hr_faces : (m, 3) int64
        The HR patch (faces CCW seen from above where 2.5D).
    lr_xyz : (k, 3) float64, lr_faces : (l, 3) int64
        The terrain TIN, same CRS, covering the HR patch.
    params : DetectParams

    Returns
    -------
    Detection

    Raises
    ------
    BorderError
        No object found, an object reaching the HR boundary, objects touching at a vertex, a
        collar ring thinner than ``min_ring``; the message gives the numbers and what to change.
    CoverageError
        The LR model does not cover every HR vertex.
    """
    p = params or DetectParams()
    pt = _patch(hr_xyz, hr_faces, lr_xyz, lr_faces, p)
    info = pt.info
    if not pt.obj.any():
        what = (f"{info['candidate_faces']} HR faces differ from the terrain, but none forms a piece of at least "
                f"{info['min_object_area']:.3f} (area units)" if info["candidate_faces"] else "no HR face differs from the terrain")
        raise BorderError(
            f"no object found: {what} (thresholds: |Δz| > {info['dz_threshold']:.3f} after removing the "
            f"co-registration plane, slope {info['slope_threshold_deg']:.1f}° above the LR's, or not 2.5D)",
            hint="if the object is low, give --sigma-h (the Δz threshold is 5 σ_H) or a smaller --min-area; "
                 "a scan of bare terrain has no object to keep",
        )
    inner = trace_inner(pt.topo, pt.obj, pt.xyz[:, :2])
    return _finish(pt, pt.obj, inner, p, [f"object {i}" for i in range(len(inner))])


def footprint_borders(hr_xyz: NDArray[np.float64], hr_faces: NDArray[np.int64], lr_xyz: NDArray[np.float64],
                      lr_faces: NDArray[np.int64], footprints: list[tuple[str, NDArray[np.float64]]],
                      params: DetectParams | None = None) -> Detection:
    """Inner borders from footprint polygons (cadastre, excavation outlines) that do not lie on HR
    vertices: each outline becomes the closed loop of HR edges around the faces whose plan
    centroid it contains, widened to every detected object piece it covers (so the object is
    kept whole even where the footprint is drawn too tight).

    Parameters
    ----------
    footprints : list of (label, (k, 2) float64)
        Exterior rings in the HR model's CRS; the label names the row in messages.

    Raises
    ------
    BorderError
        A footprint covering no HR face, or falling apart into pieces, two footprints touching,
        an object reaching the HR boundary, a ring thinner than ``min_ring``.
    """
    p = params or DetectParams()
    pt = _patch(hr_xyz, hr_faces, lr_xyz, lr_faces, p)
    topo, xy = pt.topo, pt.xyz[:, :2]
    cen = pt.xyz[topo.faces].mean(axis=1)[:, :2]
    _, plab = topo.components(pt.obj)
    taken = np.full(topo.m, -1, np.int64)
    inner: list[NDArray[np.int64]] = []
    labels: list[str] = []
    names: list[str] = []
    for j, (label, ring) in enumerate(footprints):
        poly = shapely.Polygon(np.asarray(ring, np.float64)[:, :2])
        sel = shapely.contains_xy(poly, cen[:, 0], cen[:, 1])
        if not sel.any():
            raise BorderError(f"footprint {label} covers no HR face (area {poly.area:.3f}, bounds "
                              f"{', '.join(f'{b:.3f}' for b in poly.bounds)})",
                              hint="check the footprint's SRID and position against the HR model")
        pieces = np.unique(plab[sel & pt.obj])
        sel |= np.isin(plab, pieces) & (plab >= 0)
        sel, _ = resolve_pinches(topo, absorb_mesh_holes(topo, fill_holes(topo, sel)))
        k, _ = topo.components(sel)
        if k > 1:
            raise BorderError(f"footprint {label} covers {k} separate pieces of the HR mesh",
                              hint="split it into one footprint per object")
        other = np.unique(taken[topo.grow(sel) & (taken >= 0)])
        if len(other):
            raise BorderError(f"footprints {names[int(other[0])]} and {label} touch or overlap on the HR mesh",
                              hint="merge them into one footprint, or pass only one of them with --id")
        taken[sel] = j
        inner += trace_inner(topo, sel, xy)
        labels.append(f"footprint {label}")
        names.append(label)
    return _finish(pt, taken >= 0, inner, p, labels)
