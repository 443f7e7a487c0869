"""The correctness checks of docs/design.md §5, each a small JSON-ready dict for the run report.

Every check returns ``{"name", "kind", "status", "passed", "value", "limit", ...}`` with plain
Python numbers. ``kind`` is ``"invariant"`` or ``"indicator"``; ``status`` is ``"passed"``,
``"failed"`` or ``"not applicable"`` (``passed`` is then ``None`` and ``"note"`` says why).
:func:`run_checks` runs them all and returns the list that ``report.json`` stores.

Invariants (:data:`INVARIANTS`) are correctness: a failed one fails the run (the worker writes
the rows for inspection, publishes no integrated view and names the check, its value and its
location, ``at``, in ``model.runs.error``):

- ``edges_manifold``: every edge of the integrated model is shared by at most two faces.
- ``orientation_consistent``: each interior edge is used once in each direction.
- ``seams_watertight``: the only boundary edges are LR's own outer boundary and the HR object's own
  open edges; any other boundary edge is a crack (``value`` = number of cracks).
- ``zone_b_unchanged`` / ``zone_a_unchanged``: the LR / HR parts equal the input faces bit for bit.
- ``transition_on_lr``: outside the outer border the (unsimplified) transition is the LR surface,
  to 1e-9 × (plan extent + height range), at every point (exact overlay).
- ``height_field_ccw``, ``height_field_no_overlap``, ``euler_characteristic``.
- ``eps_bound``: the simplified surface departs from the unsimplified one by at most ε (the
  simplifier's exact overlay measure); not applicable without simplification.

Indicators (:data:`INDICATORS`) measure quality; a failed one is a warning in the report
(``report.warnings``, ``model.runs.warnings``), not a failure:

- ``no_slivers`` (with the smallest angle and its cause), ``follows_hr_near_inner``,
  ``slope_follows_hr_near_inner``, ``follows_lr_near_outer``, ``density_grows_outward``
  (not applicable without simplification: an unsimplified surface has HR-sized triangles).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from collar.integrate import PART_HR, PART_LR
from collar.jit import njit
from collar.locate import PlanLocator, face_gradient
from collar.mesh import TriMesh, edges_of, signed_area_2d
from collar.tolerance import DEFAULT, Tolerance

INVARIANTS: tuple[str, ...] = (
    "edges_manifold", "orientation_consistent", "seams_watertight", "zone_a_unchanged", "zone_b_unchanged",
    "transition_on_lr", "height_field_ccw", "height_field_no_overlap", "euler_characteristic", "eps_bound",
)
INDICATORS: tuple[str, ...] = (
    "no_slivers", "follows_hr_near_inner", "slope_follows_hr_near_inner", "follows_lr_near_outer",
    "density_grows_outward",
)

__all__ = [
    "INVARIANTS",
    "INDICATORS",
    "failed_invariants",
    "warnings_of",
    "check_eps_bound",
    "check_edges_manifold",
    "check_orientation",
    "check_seams",
    "check_zone_b_unchanged",
    "check_zone_a_unchanged",
    "check_transition_on_lr",
    "transition_outside_deviation",
    "check_ccw",
    "check_no_overlap",
    "check_slivers",
    "check_euler",
    "check_follows_hr",
    "check_slope_follows_hr",
    "check_follows_lr",
    "check_density",
    "run_checks",
    "surface_checks",
    "collar_locator",
    "faces_near",
    "compile_kernels",
    "TerrainObject",
    "check_terrain",
]


def _num(x: Any) -> Any:
    """Plain JSON number (NaN/inf -> None)."""
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_num(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _result(name: str, passed: bool | None, value: Any, limit: Any, **extra: Any) -> dict[str, Any]:
    status = "not applicable" if passed is None else ("passed" if passed else "failed")
    out = {"name": name, "kind": "invariant" if name in INVARIANTS else "indicator", "status": status,
           "passed": None if passed is None else bool(passed), "value": _num(value), "limit": _num(limit)}
    for k, v in extra.items():
        out[k] = v if isinstance(v, str) else _num(v)
    return out


def failed_invariants(checks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The invariants among ``checks`` that failed (any fails the run)."""
    return [c for c in checks if c["name"] in INVARIANTS and c.get("passed") is False]


def warnings_of(checks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The failed indicators, as report warnings: name, value, limit and what it means."""
    return [{"check": c["name"], "value": c.get("value"), "limit": c.get("limit"),
             "explanation": c.get("explanation") or _EXPLAIN.get(c["name"], "")}
            for c in checks if c["name"] in INDICATORS and c.get("passed") is False]


_EXPLAIN = {
    "no_slivers": "a transition triangle is thinner than tol.sliver_angle_deg; see 'cause'",
    "follows_hr_near_inner": "near the inner border the surface departs from the HR collar by more than the share allowed",
    "slope_follows_hr_near_inner": "near the inner border the surface's slope departs from the HR collar's",
    "follows_lr_near_outer": "near the outer border the surface departs from the LR by more than the share allowed",
    "density_grows_outward": "triangle size does not grow clearly from the object outward",
}


def _face_at(vertices: np.ndarray, faces: np.ndarray, i: int) -> list[float]:
    """Plan centroid of face i (a location for an error message)."""
    return np.asarray(vertices, dtype=np.float64)[np.asarray(faces)[i], :2].mean(axis=0).tolist()


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


class _EdgeTable:
    """Half-edges of a face array grouped into undirected edges, in linear time.

    A compiled counting sort buckets the half-edges by their smaller vertex, and each bucket (a
    vertex's few edges) is ordered by the larger one, so undirected edges come out in ascending
    (smaller, larger) order, as ``np.unique`` on sorted pairs would give them. It replaces one
    argsort of 3F int64 keys (1.2 s for the 5 M half-edges of a 1 M-vertex collar under load,
    where this takes ~0.1 s).

    Attributes
    ----------
    he : (3m, 2) int64
        Directed half-edges in face order (:func:`collar.mesh.edges_of`).
    inv : (3m,) int64
        Undirected edge id of each half-edge (ids in ascending (smaller, larger) order).
    counts : (E,) int64
        Half-edges per undirected edge.
    forward : (E,) int64
        Of those, how many run from the smaller to the larger index (``a < b``).
    """

    def __init__(self, faces: np.ndarray) -> None:
        f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64).reshape(-1, 3))
        self.he = _half_edges(f)
        if len(f) == 0:
            self.inv = np.zeros(0, dtype=np.int64)
            self.counts = np.zeros(0, dtype=np.int64)
            self.forward = np.zeros(0, dtype=np.int64)
            return
        self.inv, self.counts, self.forward = _group_edges(self.he, int(f.max()) + 1)

    def boundary_mask(self) -> NDArray[np.bool_]:
        """(3m,) bool: half-edges whose undirected edge is used by exactly one face."""
        return self.counts[self.inv] == 1


def _half_edges(f: np.ndarray) -> NDArray[np.int64]:
    """:func:`collar.mesh.edges_of` by three strided copies (np.stack + roll: ~3x slower)."""
    he = np.empty((len(f), 3, 2), dtype=np.int64)
    he[:, :, 0] = f
    he[:, :2, 1] = f[:, 1:]
    he[:, 2, 1] = f[:, 0]
    return he.reshape(-1, 2)


@njit(cache=True)
def _group_edges(he, n):  # pragma: no cover - compiled
    """(inv, counts, forward) of :class:`_EdgeTable` for half-edges ``he`` over ``n`` vertices."""
    nh = he.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for h in range(nh):
        ptr[min(he[h, 0], he[h, 1]) + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    slot = np.empty(nh, dtype=np.int64)
    fill = ptr[:-1].copy()
    for h in range(nh):
        lo = min(he[h, 0], he[h, 1])
        slot[fill[lo]] = h
        fill[lo] += 1
    inv = np.empty(nh, dtype=np.int64)
    counts = np.empty(nh, dtype=np.int64)
    forward = np.empty(nh, dtype=np.int64)
    e = 0
    for v in range(n):
        s, t = ptr[v], ptr[v + 1]
        for i in range(s + 1, t):  # insertion sort of the bucket by the larger vertex
            h = slot[i]
            key = max(he[h, 0], he[h, 1])
            j = i - 1
            while j >= s and max(he[slot[j], 0], he[slot[j], 1]) > key:
                slot[j + 1] = slot[j]
                j -= 1
            slot[j + 1] = h
        i = s
        while i < t:
            hi = max(he[slot[i], 0], he[slot[i], 1])
            c = 0
            fw = 0
            while i < t and max(he[slot[i], 0], he[slot[i], 1]) == hi:
                h = slot[i]
                inv[h] = e
                c += 1
                if he[h, 0] < he[h, 1]:
                    fw += 1
                i += 1
            counts[e] = c
            forward[e] = fw
            e += 1
    return inv, counts[:e].copy(), forward[:e].copy()


def _boundary_halfedge_mask(faces: np.ndarray) -> NDArray[np.bool_]:
    """(3m,) bool: half-edges whose undirected edge is used by exactly one face."""
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    return _EdgeTable(faces).boundary_mask()


def _coord_edge_set(vertices: np.ndarray, edges: np.ndarray) -> set[tuple[float, ...]]:
    """Undirected edges as sorted pairs of exact (x, y, z) coordinates."""
    a = vertices[edges[:, 0]].tolist()
    b = vertices[edges[:, 1]].tolist()
    return {tuple(p + q) if p <= q else tuple(q + p) for p, q in zip(a, b)}


def _parts(integrated: TriMesh) -> NDArray[np.uint8]:
    if "part" not in integrated.face_data:
        raise ValueError("the integrated mesh has no face_data['part']")
    return np.asarray(integrated.face_data["part"])


# --------------------------------------------------------------------------------------------
# watertight seams
# --------------------------------------------------------------------------------------------


def check_edges_manifold(mesh: TriMesh, *, edges: _EdgeTable | None = None) -> dict[str, Any]:
    """Every edge shared by at most two faces (``value`` = number of edges with more).

    ``edges``: the mesh's :class:`_EdgeTable`, if already built (``run_checks`` shares one).
    """
    t = edges or _EdgeTable(mesh.faces)
    counts = t.counts
    bad = int((counts > 2).sum())
    return _result("edges_manifold", bad == 0, bad, 0, edges=len(counts), max_faces_per_edge=int(counts.max(initial=0)),
                   at=_edge_at(mesh, t, counts > 2))


def check_orientation(mesh: TriMesh, *, edges: _EdgeTable | None = None) -> dict[str, Any]:
    """Consistent orientation: no directed edge is used twice (``value`` = edges used twice one way).

    Counted from the undirected edge table: an edge used ``forward`` times from its smaller to its
    larger vertex index and ``counts − forward`` times the other way contributes one directed
    edge used twice for each of the two numbers above 1 (the same count as ``np.unique`` on the
    directed pairs, without a second sort).
    """
    t = edges or _EdgeTable(mesh.faces)
    twice = (t.forward > 1) | ((t.counts - t.forward) > 1)
    bad = int((t.forward > 1).sum() + ((t.counts - t.forward) > 1).sum())
    return _result("orientation_consistent", bad == 0, bad, 0, at=_edge_at(mesh, t, twice))


def _edge_at(mesh: TriMesh, t: _EdgeTable, bad_edge: np.ndarray) -> list[float] | None:
    """Plan midpoint of the first flagged undirected edge, or None."""
    if len(t.inv) == 0 or not bad_edge.any():
        return None
    h = int(np.flatnonzero(bad_edge[t.inv])[0])
    a, b = t.he[h]
    return ((mesh.vertices[a, :2] + mesh.vertices[b, :2]) / 2).tolist()


def _on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float) -> NDArray[np.bool_]:
    """(k, s) bool: 3-D point p[k] within ``tol`` of segment (a[s], b[s]) (plan and height)."""
    ab = b - a  # (s, 3)
    ap = p[:, None, :] - a[None]  # (k, s, 3)
    den = np.maximum((ab * ab).sum(-1), 1e-300)
    t = np.clip((ap * ab[None]).sum(-1) / den, 0.0, 1.0)
    d = np.linalg.norm(ap - t[..., None] * ab[None], axis=-1)
    return d <= tol


def check_seams(
    integrated: TriMesh,
    lr: TriMesh,
    lr_keep_face: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    tol: Tolerance = DEFAULT,
    *,
    edges: _EdgeTable | None = None,
) -> dict[str, Any]:
    """Boundary edges are only LR's own outer boundary and the HR object's own open edges.

    A boundary edge of ``integrated`` is allowed if its two end points (exact coordinates) are the
    ends of a boundary edge of the LR mesh or of a boundary edge of the HR mesh that belongs to an
    object face, or if both lie on one LR boundary edge within ``tol.on_segment`` (the transition
    may reach LR's own outer boundary and split an edge there at a crossing). Every other boundary
    edge is counted as a crack; ``first_crack_at`` gives the coordinates of one end of one.

    The HR boundary edges of object faces are found among the HR faces that touch an object
    vertex only (every face holding an edge of an object face is among them, so the use counts of
    those edges are exact) rather than over the whole HR model. ``edges``: the integrated mesh's
    :class:`_EdgeTable`, if already built.
    """
    et = edges or _EdgeTable(integrated.faces)
    bedges = et.he[et.boundary_mask()]
    allowed: set[tuple[float, ...]] = set()
    lr_b = edges_of(lr.faces)[_boundary_halfedge_mask(lr.faces)]
    allowed |= _coord_edge_set(lr.vertices, lr_b)
    obj = np.asarray(hr_object_face, dtype=bool)
    hf = np.asarray(hr.faces, dtype=np.int64)
    if obj.any():
        on_obj = np.zeros(hr.n_vertices, dtype=bool)
        on_obj[hf[obj].ravel()] = True
        near = on_obj[hf].any(axis=1)
        sub = hf[near]
        m = _boundary_halfedge_mask(sub) & np.repeat(obj[near], 3)
        allowed |= _coord_edge_set(hr.vertices, edges_of(sub)[m])
    got = _coord_edge_set(integrated.vertices, bedges)
    cand = sorted(got - allowed)
    cracks = cand
    if cand and len(lr_b):
        e = np.array(cand, dtype=np.float64)
        a, b = lr.vertices[lr_b[:, 0]], lr.vertices[lr_b[:, 1]]
        origin = a.mean(axis=0)
        split = np.zeros(len(e), dtype=bool)
        step = max(1, 2_000_000 // len(lr_b))  # bound the (k, s, 3) temporaries
        for i in range(0, len(e), step):
            on_p = _on_segments(e[i : i + step, :3] - origin, a - origin, b - origin, tol.on_segment)
            on_q = _on_segments(e[i : i + step, 3:] - origin, a - origin, b - origin, tol.on_segment)
            split[i : i + step] = (on_p & on_q).any(axis=1)
        cracks = [c for c, sp in zip(cand, split) if not sp]
    first = list(cracks[0][:3]) if cracks else None
    return _result("seams_watertight", not cracks, len(cracks), 0, boundary_edges=len(got), first_crack_at=first)


# --------------------------------------------------------------------------------------------
# zones unchanged
# --------------------------------------------------------------------------------------------


def _zone_unchanged(name: str, integrated: TriMesh, part_code: int, mesh: TriMesh, keep: np.ndarray) -> dict[str, Any]:
    part = _parts(integrated)
    got = integrated.vertices[integrated.faces[part == part_code]]  # (k, 3, 3) corners in order
    want = mesh.vertices[mesh.faces[np.asarray(keep, dtype=bool)]]
    if got.shape != want.shape:
        return _result(name, False, abs(len(got) - len(want)), 0, note=f"{len(got)} faces, expected {len(want)}")
    # bit for bit: compare the float64 bit patterns (so -0.0 vs 0.0 and NaN are caught too)
    diff = (got.view(np.int64) != want.view(np.int64)).any(axis=(1, 2))
    at = want[int(np.flatnonzero(diff)[0]), :, :2].mean(axis=0).tolist() if diff.any() else None
    return _result(name, not diff.any(), int(diff.sum()), 0, faces=len(got), at=at)


def check_zone_b_unchanged(integrated: TriMesh, lr: TriMesh, lr_keep_face: np.ndarray) -> dict[str, Any]:
    """LR part of ``integrated`` equals the zone B faces of ``lr`` corner by corner, bit for bit."""
    return _zone_unchanged("zone_b_unchanged", integrated, PART_LR, lr, lr_keep_face)


def check_zone_a_unchanged(integrated: TriMesh, hr: TriMesh, hr_object_face: np.ndarray) -> dict[str, Any]:
    """HR part of ``integrated`` equals the object faces of ``hr`` corner by corner, bit for bit."""
    return _zone_unchanged("zone_a_unchanged", integrated, PART_HR, hr, hr_object_face)


# --------------------------------------------------------------------------------------------
# transition on LR outside the outer border
# --------------------------------------------------------------------------------------------


def _bary(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (P, K, 3) of points p (P, K, 2) in triangles tri (P, 3, 2)."""
    a, b, c = (tri[:, None, i, :] for i in range(3))
    det = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = ((p[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (p[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])) / det
        l2 = ((b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (p[..., 0] - a[..., 0])) / det
    return np.stack([1.0 - l1 - l2, l1, l2], axis=-1)


def _overlay_points(t: np.ndarray, lt: np.ndarray) -> np.ndarray:
    """Candidate vertices (P, 15, 2) of the overlay of triangle pairs: both triangles' corners
    and the 9 crossings of their edges (NaN where two edges do not cross)."""
    pts = [t, lt]
    for i in range(3):
        a, b = t[:, i], t[:, (i + 1) % 3]
        for j in range(3):
            c, d = lt[:, j], lt[:, (j + 1) % 3]
            r, q = b - a, d - c
            den = r[:, 0] * q[:, 1] - r[:, 1] * q[:, 0]
            w = c - a
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (w[:, 0] * q[:, 1] - w[:, 1] * q[:, 0]) / den
                u = (w[:, 0] * r[:, 1] - w[:, 1] * r[:, 0]) / den
                ok = (den != 0) & (s >= 0) & (s <= 1) & (u >= 0) & (u <= 1)
                x = np.where(ok[:, None], a + s[:, None] * r, np.nan)
            pts.append(x[:, None, :])
    return np.concatenate(pts, axis=1)


def transition_outside_deviation(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    lr: TriMesh,
    outer_border_xy: np.ndarray,
    tol: Tolerance = DEFAULT,
) -> dict[str, Any]:
    """Largest vertical distance, at any point, between the transition faces outside the outer
    border and the LR surface under them (an exact overlay, not a sampling).

    A face is outside when its centroid is not inside the polygon ``outer_border_xy`` (the
    border is a constraint of step 2, so a face is on one side of it). The difference of a face's
    plane and the piecewise-linear LR surface is linear on each piece of their overlay, so its
    maximum is reached at a vertex of the overlay: a corner of the face, an LR vertex inside it,
    or a crossing of an LR edge with the face's edges. Those points are found per (face, LR face)
    pair whose boxes meet (shapely STRtree) and the difference is evaluated there by
    barycentric interpolation in a local origin (georeferenced data keeps its precision).
    ``limit`` = :meth:`Tolerance.exact_height` of the transition vertices (plan extent of R +
    height range). ``at`` = plan position of the worst point; ``uncovered`` = face corners with no
    LR face under them (any fails the check).
    """
    import shapely

    txyz = np.asarray(transition_xyz, dtype=np.float64)
    tf = np.asarray(transition_faces, dtype=np.int64)
    used = np.zeros(len(txyz), dtype=bool)
    used[tf.ravel()] = True  # (np.unique of 5e6 indices takes seconds)
    limit = tol.exact_height(txyz[used] if len(tf) else txyz)
    ring = np.asarray(outer_border_xy, dtype=np.float64)[:, :2]
    # centroids and polygon in a local origin: a sliver under a crossing rounded 1e-10 off the
    # border line must not change sides by the rounding of world coordinates (1e-9 at 5e6 m)
    origin = np.round(ring.mean(axis=0)) if len(ring) else np.zeros(2)
    poly = shapely.Polygon(ring - origin)
    shapely.prepare(poly)  # 1.7e6 centroids against a 10^4-vertex ring: ~20x faster prepared
    cen = (txyz[tf, :2] - origin).mean(axis=1) if len(tf) else np.zeros((0, 2))
    out_f = tf[~shapely.contains_xy(poly, cen[:, 0], cen[:, 1])] if len(tf) else tf
    base = {"faces": int(len(out_f)), "uncovered": 0, "at": None}
    if len(out_f) == 0:
        return {"value": 0.0, "limit": limit, **base}
    lv = lr.vertices[:, :2] - origin
    tv = txyz[:, :2] - origin
    ltri = lv[lr.faces]
    tree = shapely.STRtree(shapely.polygons(ltri))
    la, lb_, lc = ltri[:, 0], ltri[:, 1], ltri[:, 2]
    lr_ccw = (lb_[:, 0] - la[:, 0]) * (lc[:, 1] - la[:, 1]) - (lb_[:, 1] - la[:, 1]) * (lc[:, 0] - la[:, 0]) > 0
    lo, hi = tv[out_f].min(axis=1), tv[out_f].max(axis=1)
    ti, li = tree.query(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))
    ti, li = ti[lr_ccw[li]], li[lr_ccw[li]]  # the LR surface seen from above (no walls, no undersides)
    # every face corner must be over an LR face
    corner_cov = np.zeros((len(out_f), 3), dtype=bool)
    worst, at = 0.0, None
    step = 200_000
    for k in range(0, len(ti), step):
        a, b = ti[k : k + step], li[k : k + step]
        t, lt = tv[out_f[a]], ltri[b]
        tz, lz = txyz[out_f[a], 2], lr.vertices[lr.faces[b], 2]
        p = _overlay_points(t, lt)
        bt, bl = _bary(p, t), _bary(p, lt)
        eps = 1e-9
        both = np.asarray((bt >= -eps).all(axis=-1) & (bl >= -eps).all(axis=-1))
        np.logical_or.at(corner_cov, a, both[:, :3])
        d = np.abs((bt * tz[:, None, :]).sum(-1) - (bl * lz[:, None, :]).sum(-1))
        d = np.where(both, d, -1.0)
        i = int(np.argmax(d))
        if d.flat[i] > worst:
            worst = float(d.flat[i])
            at = (p.reshape(-1, 2)[i] + origin).tolist()
    base["uncovered"] = int((~corner_cov).sum())
    base["at"] = at
    return {"value": worst if base["uncovered"] == 0 else math.inf, "limit": limit, **base}


def check_transition_on_lr(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    lr: TriMesh,
    outer_border_xy: np.ndarray,
    tol: Tolerance = DEFAULT,
) -> dict[str, Any]:
    """Outside the outer border the (unsimplified) transition is the LR surface cut by the border:
    max vertical deviation at any point ≤ 1e-9 × (plan extent of R + its height range), see
    :func:`transition_outside_deviation`."""
    r = transition_outside_deviation(transition_xyz, transition_faces, lr, outer_border_xy, tol)
    return _result("transition_on_lr", r["value"] <= r["limit"], r["value"], r["limit"], faces=r["faces"],
                   uncovered=r["uncovered"], at=r["at"])


# --------------------------------------------------------------------------------------------
# height field
# --------------------------------------------------------------------------------------------


def check_ccw(transition_xyz: np.ndarray, transition_faces: np.ndarray, tol: Tolerance = DEFAULT) -> dict[str, Any]:
    """All transition faces counter-clockwise in plan (``value`` = faces with area ≤ 0: fold-overs)."""
    area = _plan_area(np.asarray(transition_xyz, dtype=np.float64), np.asarray(transition_faces, dtype=np.int64), 0.0, 0.0)
    bad = int((area <= 0).sum())
    at = _face_at(transition_xyz, transition_faces, int(np.argmin(area))) if bad else None
    return _result("height_field_ccw", bad == 0, bad, 0, min_signed_area=area.min(initial=np.inf), at=at)


@njit(cache=True)
def _plan_area(v, f, ox, oy):  # pragma: no cover - compiled
    """Signed plan area (m,) of faces ``f`` with coordinates shifted by (ox, oy) first: the
    arithmetic of :func:`collar.mesh.signed_area_2d` without its six (m, 2) gathers."""
    out = np.empty(f.shape[0])
    for i in range(f.shape[0]):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        ax, ay = v[a, 0] - ox, v[a, 1] - oy
        bx, by = v[b, 0] - ox, v[b, 1] - oy
        cx, cy = v[c, 0] - ox, v[c, 1] - oy
        out[i] = 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))
    return out


def _boundary_chain(faces: np.ndarray, edges: _EdgeTable | None = None) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The boundary 1-chain Σ ∂f of a face set: directed edges (k, 2) with multiplicities (k,).

    Half-edges on the same undirected edge cancel in opposite pairs; what is left is kept as
    (smaller, larger index) with multiplicity ``forward − backward`` (≠ 0). For a consistently
    oriented manifold this is its boundary, one multiplicity ±1 per boundary edge.
    """
    t = edges if edges is not None else _EdgeTable(faces)
    net = 2 * t.forward - t.counts
    keep = np.flatnonzero(net != 0)
    if len(keep) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    first = np.full(len(t.counts), -1, dtype=np.int64)
    first[t.inv[::-1]] = np.arange(len(t.inv))[::-1]  # a half-edge of each edge
    e = np.sort(t.he[first[keep]], axis=1)
    return e, net[keep]


def _winding(p: np.ndarray, a: np.ndarray, b: np.ndarray, mult: np.ndarray) -> NDArray[np.int64]:
    """(k,) winding number about each point p (k, 2) of the chain Σ mult·(a → b) (e, 2) (Sunday's rule)."""
    out = np.zeros(len(p), dtype=np.int64)
    step = max(1, 4_000_000 // max(len(a), 1))
    for i in range(0, len(p), step):
        px, py = p[i : i + step, 0:1], p[i : i + step, 1:2]
        side = (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])
        up = (a[:, 1] <= py) & (b[:, 1] > py) & (side > 0)
        down = (b[:, 1] <= py) & (a[:, 1] > py) & (side < 0)
        out[i : i + step] = ((up.astype(np.int64) - down) * mult).sum(axis=1)
    return out


def check_no_overlap(
    transition_xyz: np.ndarray, transition_faces: np.ndarray, rel_limit: float = 1e-9, *, edges: _EdgeTable | None = None
) -> dict[str, Any]:
    """No plan overlaps: the sum of the faces' plan areas equals the area of their union.

    ``value`` = (Σ|area| − area(union)) / area(union) in a local origin, as ever; faces of zero
    plan area are left out. The union is no longer built from the faces (shapely ``union_all``
    took ~40 s for 1.8·10⁶ faces) but found exactly from the boundary chain:

    For faces that are all counter-clockwise in plan, the number of faces over a point p (off
    the edges) is the winding number W(p) about p of the chain Σ ∂f (interior edges used once in
    each direction cancel; this holds for any face soup, manifold or not). So the union is
    {W ≥ 1}, and W is constant on each face of the plane arrangement of the chain's edges. The
    chain is noded with shapely (``union_all`` on its segments) and polygonised; W is evaluated
    at a point inside each arrangement face; area(union) = Σ area of the arrangement faces with
    W ≥ 1. Clockwise faces are counted by the chain of the clockwise faces reversed, W⁻, and
    a point is covered where W⁺ + W⁻ ≥ 1. The result equals the old union area up to rounding
    (both ~1e-16 relative on a good surface). An interior fold (a branch vertex with angle sum
    4π), a face laid twice, or a separate piece over the surface all give W = 2 somewhere and
    fail; a good surface passes.

    Cost: one 1-D sort of the 3F half-edge keys (``edges``: the transition's
    :class:`_EdgeTable`, if already built) plus shapely work on the chain only (the outer and
    inner boundaries of a good surface): ~1 s for 1.8·10⁶ faces.
    """
    import shapely

    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    if len(f) == 0:
        return _result("height_field_no_overlap", True, 0.0, rel_limit)
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True  # (np.unique of 5e6 indices hashes for ~1 s)
    o = v[used, :2].mean(axis=0)
    xy = v[:, :2] - o
    area = _plan_area(v, f, float(o[0]), float(o[1]))
    total = float(np.abs(area).sum())
    pos, neg = area > 0, area < 0
    chains = []
    if pos.all():
        chains.append(_boundary_chain(f, edges))
    else:
        chains.append(_boundary_chain(f[pos]))
        chains.append(_boundary_chain(f[neg][:, ::-1]))
    segs = np.concatenate([c[0] for c in chains])
    union = 0.0
    if len(segs):
        lines = shapely.linestrings(xy[segs])
        noded = shapely.union_all(lines)
        cells = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
        cells = cells[shapely.area(cells) > 0]
        if len(cells):
            rep = shapely.get_coordinates(shapely.point_on_surface(cells))
            w = np.zeros(len(cells), dtype=np.int64)
            for e, mult in chains:
                w += _winding(rep, xy[e[:, 0]], xy[e[:, 1]], mult)
            union = float(shapely.area(cells[w >= 1]).sum())
    rel = (total - union) / union if union > 0 else math.inf
    return _result("height_field_no_overlap", rel <= rel_limit, rel, rel_limit, sum_area=total, union_area=union,
                   chain_edges=len(segs))


def check_slivers(transition_xyz: np.ndarray, transition_faces: np.ndarray, tol: Tolerance = DEFAULT, *,
                  origin: np.ndarray | None = None, on_border: np.ndarray | None = None) -> dict[str, Any]:
    """Smallest interior plan angle of the transition faces ≥ ``tol.sliver_angle_deg``.

    ``value`` = the smallest angle in degrees; ``below`` = number of faces under the limit;
    ``min_angle_3d_deg`` is given for information; ``at`` and ``cause`` describe the worst face
    (:func:`sliver_cause`; ``origin`` (N,) 0 HR / 1 LR / 2 crossing and ``on_border`` (N,) bool
    name the points).
    """
    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    if len(f) == 0:
        return _result("no_slivers", True, 180.0, tol.sliver_angle_deg)

    o = v[f[0, 0]]
    ang2, ang3 = _smallest_angles(np.ascontiguousarray(v - o), np.ascontiguousarray(f))
    below = int((ang2 < tol.sliver_angle_deg).sum())
    worst = int(np.argmin(ang2))
    ang = _corner_angles(v[f[worst], :2] - o[:2])
    cause = sliver_cause(v[:, :2] - o[:2], f[worst], ang, origin, on_border, tol)
    return _result("no_slivers", below == 0, ang2.min(), tol.sliver_angle_deg, below=below, min_angle_3d_deg=ang3.min(),
                   at=(v[f[worst], :2].mean(axis=0)).tolist(), cause=cause)


@njit(cache=True)
def _smallest_angles(v, f):  # pragma: no cover - compiled
    """Smallest angle (degrees) of each face in plan and in 3-D: the one opposite the shortest
    edge, with sin θ = 2·area·l_min / (l0·l1·l2) (θ ≤ 60°), one arcsin per face. Compiled: the
    vectorised form made ~20 temporaries of F elements (2.3 s for 1.75 M faces under load)."""
    m = f.shape[0]
    out2 = np.empty(m)
    out3 = np.empty(m)
    for i in range(m):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        xx, xy, xz = v[c, 0] - v[b, 0], v[c, 1] - v[b, 1], v[c, 2] - v[b, 2]
        for k in range(2):
            if k == 0:
                l0, l1, l2 = ux * ux + uy * uy, wx * wx + wy * wy, xx * xx + xy * xy
                twice = abs(ux * wy - uy * wx)
            else:
                l0, l1, l2 = l0 + uz * uz, l1 + wz * wz, l2 + xz * xz
                cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
                twice = math.sqrt(cx * cx + cy * cy + cz * cz)
            prod = l0 * l1 * l2
            s = twice * math.sqrt(min(l0, l1, l2) / prod) if prod > 0.0 else 0.0
            if not math.isfinite(s):
                s = 0.0
            ang = math.degrees(math.asin(min(max(s, 0.0), 1.0)))
            if k == 0:
                out2[i] = ang
            else:
                out3[i] = ang
    return out2, out3


def _corner_angles(t: np.ndarray) -> np.ndarray:
    """The three interior angles (degrees) of one triangle t (3, 2)."""
    out = np.empty(3)
    for i in range(3):
        u, w = t[(i + 1) % 3] - t[i], t[(i + 2) % 3] - t[i]
        out[i] = math.degrees(math.atan2(abs(u[0] * w[1] - u[1] * w[0]), float(u @ w)))
    return out


_KIND = {0: "HR point", 1: "LR vertex", 2: "crossing"}


def sliver_cause(xy: np.ndarray, face: np.ndarray, angles: np.ndarray, origin: np.ndarray | None,
                 on_border: np.ndarray | None, tol: Tolerance = DEFAULT) -> str:
    """Why one face is thin, from its points' kinds and the distances that make it so.

    A needle (one short edge) is two points close together; a cap (one angle near 180°) is a point
    close to the opposite edge. Step 2 adds no Steiner points, so such a pair of input points
    forces a thin face; the text says which pair and how close (see the rule in
    :mod:`collar.triangulate`).
    """
    def name(i: int) -> str:
        k = _KIND.get(int(origin[i]), "point") if origin is not None else "point"
        return k + (" on a border" if on_border is not None and on_border[i] else "")

    k_max = int(np.argmax(angles))
    if angles[k_max] > 150.0:  # a cap: the point at the obtuse corner lies near the opposite edge
        a, b, c = face[k_max], face[(k_max + 1) % 3], face[(k_max + 2) % 3]
        ab = xy[c] - xy[b]
        ap = xy[a] - xy[b]
        h = abs(float(ab[0] * ap[1] - ab[1] * ap[0])) / max(float(np.hypot(*ab)), 1e-300)
        return f"cap: {name(a)} {h:.3g} from the edge between a {name(b)} and a {name(c)}"
    k_min = int(np.argmin(angles))
    u, w = face[(k_min + 1) % 3], face[(k_min + 2) % 3]
    d = float(np.hypot(*(xy[u] - xy[w])))
    why = ""
    if origin is not None:
        kinds = {int(origin[u]), int(origin[w])}
        if 2 in kinds:
            why = ": an LR edge crosses the outer border that close to a border point; made exactly on the LR edge"
        elif kinds == {0, 1} and d <= tol.merge:
            why = ": kept apart, merging would bend the LR surface outside the outer border"
        elif kinds == {0}:
            why = ": the HR collar's own spacing"
        elif kinds == {1}:
            why = ": the LR TIN's own spacing"
    return f"needle: a {name(u)} and a {name(w)} {d:.3g} apart{why}"


def check_eps_bound(simplify_stats: dict[str, Any] | None, eps_max: float | None) -> dict[str, Any]:
    """The simplified transition departs from the unsimplified one by at most the tolerance field
    ε(d_n) everywhere (eq. 5), as the simplifier measured it exactly on the overlay of the two
    surfaces for every removal it accepted: ``value`` = max(|dz| − ε) over them, ``limit`` = the
    simplifier's float slack. Not applicable without simplification."""
    st = simplify_stats or {}
    if not st or "max_excess" not in st:
        return _result("eps_bound", None, None, None, note="no simplification")
    excess = float(st["max_excess"]) if st.get("max_excess") is not None else -math.inf
    slack = float(st.get("slack") or 0.0)
    return _result("eps_bound", excess <= slack, excess, slack, max_abs_dz=st.get("max_abs_dz"), eps_max=eps_max)


def check_euler(transition_faces: np.ndarray, n_inner_borders: int, *, edges: _EdgeTable | None = None) -> dict[str, Any]:
    """Euler characteristic V − E + F of the transition surface equals 1 − (number of inner borders).

    ``edges``: the faces' :class:`_EdgeTable`, if already built (E = its number of edges).
    """
    f = np.asarray(transition_faces, dtype=np.int64)
    if len(f):
        seen = np.zeros(int(f.max()) + 1, dtype=bool)
        seen[f.ravel()] = True
        V = int(seen.sum())
    else:
        V = 0
    E = len((edges or _EdgeTable(f)).counts) if len(f) else 0
    chi = V - E + len(f)
    return _result("euler_characteristic", chi == 1 - n_inner_borders, chi, 1 - n_inner_borders, V=V, E=E, F=len(f))


# --------------------------------------------------------------------------------------------
# blend: near the borders, and density
# --------------------------------------------------------------------------------------------


def collar_locator(hr: TriMesh, hr_object_face: np.ndarray, near: np.ndarray | None = None) -> PlanLocator:
    """The HR collar's locator; with ``near``, built from the collar faces whose plan box meets a
    grid cell holding a point of ``near`` only (a superset of the faces under those points, so
    the answers for them are unchanged): 2 M collar faces are ~10 s of locator set-up under
    load, the faces near the two border bands a fraction of it."""
    faces = hr.faces[~np.asarray(hr_object_face, dtype=bool)]
    if near is not None and len(near) and len(faces):
        faces = faces[faces_near(hr.vertices, faces, np.asarray(near, dtype=np.float64).reshape(-1, 2))]
    return PlanLocator(hr.vertices, faces, near=near)


def faces_near(vertices: np.ndarray, faces: np.ndarray, pts: np.ndarray, cells: int = 1024) -> NDArray[np.bool_]:
    """(m,) bool: faces whose plan box meets a cell (of a ``cells``-wide grid over ``pts``) holding a point."""
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return np.zeros(len(faces), dtype=bool)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    h = max(float((hi - lo).max()) / cells, 1e-300)
    nx, ny = int((hi[0] - lo[0]) // h) + 1, int((hi[1] - lo[1]) // h) + 1
    occ = np.zeros((ny, nx), dtype=np.int64)
    occ[((pts[:, 1] - lo[1]) // h).astype(np.int64).clip(0, ny - 1), ((pts[:, 0] - lo[0]) // h).astype(np.int64).clip(0, nx - 1)] = 1
    sat = np.zeros((ny + 1, nx + 1), dtype=np.int64)
    sat[1:, 1:] = occ.cumsum(0).cumsum(1)
    return _boxes_meet_cells(np.ascontiguousarray(vertices[:, 0]), np.ascontiguousarray(vertices[:, 1]),
                             np.ascontiguousarray(faces, dtype=np.int64), float(lo[0]), float(lo[1]), h, sat)


@njit(cache=True)
def _boxes_meet_cells(vx, vy, faces, x0, y0, h, sat):  # pragma: no cover - compiled
    ny, nx = sat.shape[0] - 1, sat.shape[1] - 1
    out = np.zeros(faces.shape[0], dtype=np.bool_)
    for i in range(faces.shape[0]):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        i0 = math.floor((min(vx[a], vx[b], vx[c]) - x0) / h)
        i1 = math.floor((max(vx[a], vx[b], vx[c]) - x0) / h)
        j0 = math.floor((min(vy[a], vy[b], vy[c]) - y0) / h)
        j1 = math.floor((max(vy[a], vy[b], vy[c]) - y0) / h)
        if i1 < 0 or j1 < 0 or i0 >= nx or j0 >= ny:
            continue
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, nx - 1), min(j1, ny - 1)
        if sat[j1 + 1, i1 + 1] - sat[j0, i1 + 1] - sat[j1 + 1, i0] + sat[j0, i0] > 0:
            out[i] = True
    return out


def _rel_departure(z: np.ndarray, target: np.ndarray, other: np.ndarray, tol: Tolerance) -> np.ndarray:
    """|z − target| / max(|target − other|, tol.height), NaN where a surface is missing."""
    return np.abs(z - target) / np.maximum(np.abs(target - other), tol.height)


def check_follows_hr(
    transition_xyz: np.ndarray,
    d_n: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    lr: TriMesh,
    *,
    band: float = 0.1,
    rel_limit: float = 0.25,
    tol: Tolerance = DEFAULT,
    hr_locator: PlanLocator | None = None,
    lr_locator: PlanLocator | None = None,
) -> dict[str, Any]:
    """Near the inner border (d_n ≥ 1 − band) the transition height follows the HR collar.

    ``value`` = max over those vertices of |z − z_HR| / |z_HR − z_LR| (the share of the HR/LR gap
    the surface has departed from HR; λ = 1 keeps 0). Vertices at d_n = 1 must keep HR z within
    ``tol.height`` (``at_border_max``).
    """
    v = np.asarray(transition_xyz, dtype=np.float64)
    d = np.asarray(d_n, dtype=np.float64)
    sel = d >= 1 - band
    if not sel.any():
        return _result("follows_hr_near_inner", None, None, rel_limit, note="no vertex with d_n >= 1 - band")
    hl = hr_locator or collar_locator(hr, hr_object_face)
    ll = lr_locator or PlanLocator(lr.vertices, lr.faces)
    p = v[sel]
    zh, zl = hl.z(p[:, :2]), ll.z(p[:, :2])
    rel = _rel_departure(p[:, 2], zh, zl, tol)
    at = np.abs(p[:, 2] - zh)[d[sel] >= 1.0]
    at_max = float(np.nanmax(at)) if at.size and np.isfinite(at).any() else 0.0
    worst = float(np.nanmax(rel)) if np.isfinite(rel).any() else math.nan
    ok = bool(np.isfinite(worst) and worst <= rel_limit and at_max <= tol.height)
    return _result(
        "follows_hr_near_inner", ok, worst, rel_limit, band=band, vertices=int(sel.sum()),
        at_border_max=at_max, at_border_limit=tol.height, not_over_hr=int(np.isnan(zh).sum()),
    )


def check_slope_follows_hr(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    d_n: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    *,
    band: float = 0.1,
    limit_deg: float = 5.0,
    hr_locator: PlanLocator | None = None,
) -> dict[str, Any]:
    """Near the inner border the transition's slope follows the HR collar's.

    For transition faces whose three vertices have d_n ≥ 1 − band: the angle between the face's
    normal and the normal of the plane through the HR collar heights at the same three corners
    (so that a different diagonal choice of the two triangulations does not count). ``value`` =
    95th percentile in degrees (``max_deg`` given too); passes if it is ≤ ``limit_deg``.
    """
    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    d = np.asarray(d_n, dtype=np.float64)
    sel = (d[f] >= 1 - band).all(axis=1)
    if not sel.any():
        return _result("slope_follows_hr_near_inner", None, None, limit_deg, note="no face with d_n >= 1 - band")
    hl = hr_locator or collar_locator(hr, hr_object_face)
    fs = f[sel]
    used, local = np.unique(fs, return_inverse=True)
    vh = v[used].copy()
    vh[:, 2] = hl.z(vh[:, :2])
    fl = local.reshape(-1, 3)
    g_t = face_gradient(v, fs)
    g_h = face_gradient(vh, fl)
    n_t = np.c_[-g_t, np.ones(len(g_t))]
    n_h = np.c_[-g_h, np.ones(len(g_h))]
    cosang = (n_t * n_h).sum(1) / (np.linalg.norm(n_t, axis=1) * np.linalg.norm(n_h, axis=1))
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    ang = ang[np.isfinite(ang)]
    if ang.size == 0:
        return _result("slope_follows_hr_near_inner", None, None, limit_deg, note="no face over the HR collar")
    p95 = float(np.percentile(ang, 95))
    return _result("slope_follows_hr_near_inner", p95 <= limit_deg, p95, limit_deg, max_deg=ang.max(), faces=len(ang), band=band)


def check_follows_lr(
    transition_xyz: np.ndarray,
    d_n: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    lr: TriMesh,
    *,
    band: float = 0.1,
    rel_limit: float = 0.25,
    tol: Tolerance = DEFAULT,
    hr_locator: PlanLocator | None = None,
    lr_locator: PlanLocator | None = None,
) -> dict[str, Any]:
    """Near the outer border (0 < d_n ≤ band, over the HR collar) the transition follows LR.

    ``value`` = max |z − z_LR| / |z_HR − z_LR| over those vertices; vertices with d_n = 0 are the
    subject of :func:`check_transition_on_lr`.
    """
    v = np.asarray(transition_xyz, dtype=np.float64)
    d = np.asarray(d_n, dtype=np.float64)
    sel = (d > 0) & (d <= band)
    if not sel.any():
        return _result("follows_lr_near_outer", None, None, rel_limit, note="no vertex with 0 < d_n <= band")
    hl = hr_locator or collar_locator(hr, hr_object_face)
    ll = lr_locator or PlanLocator(lr.vertices, lr.faces)
    p = v[sel]
    zh, zl = hl.z(p[:, :2]), ll.z(p[:, :2])
    rel = _rel_departure(p[:, 2], zl, zh, tol)
    worst = float(np.nanmax(rel)) if np.isfinite(rel).any() else math.nan
    return _result("follows_lr_near_outer", bool(np.isfinite(worst) and worst <= rel_limit), worst, rel_limit,
                   band=band, vertices=int(sel.sum()))


def kendall_tau_b_vs_rank(seq: np.ndarray) -> float:
    """Kendall's τ-b between positions 0..n−1 and ``seq`` (n small), as ``scipy.stats.kendalltau``.

    The same expression scipy evaluates, ``(P − Q) / sqrt(n0 − x_ties) / sqrt(n0 − y_ties)``, with
    no ties in the positions; NaN when ``seq`` is constant. Spares the ~1 s import of scipy.stats.
    """
    y = np.asarray(seq, dtype=np.float64)
    n = len(y)
    i, j = np.triu_indices(n, 1)
    sgn = np.sign(y[j] - y[i])
    con_minus_dis = int(sgn.sum())
    tot = n * (n - 1) // 2
    ytie = int((sgn == 0).sum())
    if tot - ytie == 0:
        return math.nan
    return min(1.0, max(-1.0, con_minus_dis / np.sqrt(tot) / np.sqrt(tot - ytie)))


def check_density(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    d_n: np.ndarray,
    *,
    bins: int = 10,
    min_tau: float = 0.6,
    include_outside: bool = False,
    simplified: bool = True,
) -> dict[str, Any]:
    """Triangle size grows with distance from the object (after simplification; not applicable
    to an unsimplified surface, ``simplified=False``, whose triangles are the HR collar's).

    Mean plan area of the transition faces in ``bins`` bins of their mean d_n (bin 0: d_n in
    [0, 0.1), ..., bin 9: [0.9, 1]). Passes if, over the non-empty bins read from the inner
    border outward, Kendall's τ between position and mean area is ≥ ``min_tau`` (a clear upward
    trend; a single noisy bin does not fail it) and the outermost mean exceeds the innermost.
    ``value`` = the list of means (bin 0 first, ``None`` for empty bins), ``limit`` = ``min_tau``,
    ``tau`` = the measured τ. An unsimplified surface of uniform HR triangles fails, as it should.

    Faces outside the outer border (all three vertices at d_n = 0) are pieces of LR faces cut by
    the border, fixed by constraints rather than by the simplification; they are left out unless
    ``include_outside``. So is, from the trend (not from ``value``), the outermost bin: the band
    along the outer border, whose vertices step 4 keeps (issue 14: the HR ones and the LR-edge
    crossings), so its faces' size is set by that frozen ring -- the input's spacing -- rather
    than by the simplification this check judges. Measured: with the ring frozen, that band was
    the smallest on a graded annulus with an HR-dense ring (1.3 against 22 m² next to it) and
    the largest on the Autzen LiDAR case (3.2 against 4.3 and 2.8: long triangles fanning in
    from the ring), either way one bin that says nothing about the grading. The check still
    fails on a real inversion (tests: the graded annulus reversed, with and without the dense
    ring; uniform triangles).
    """
    if not simplified:
        return _result("density_grows_outward", None, None, min_tau, note="no simplification")
    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    dv = np.asarray(d_n, dtype=np.float64)[f]
    if not include_outside:
        inside = (dv > 0).any(axis=1)
        f, dv = f[inside], dv[inside]
    dm = dv.mean(axis=1)
    area = np.abs(signed_area_2d(v - v[f[0, 0]] if len(f) else v, f))
    b = np.clip((dm * bins).astype(np.int64), 0, bins - 1)
    cnt = np.bincount(b, minlength=bins)
    sums = np.bincount(b, weights=area, minlength=bins)
    means = np.where(cnt > 0, sums / np.maximum(cnt, 1), np.nan)
    judged = means if include_outside else means[1:]  # without the band along the frozen ring
    seq = np.array([m for m in judged[::-1] if np.isfinite(m)])  # inner -> outer
    if len(seq) < 3:
        return _result("density_grows_outward", None, means, min_tau, counts=cnt, note="fewer than 3 non-empty d_n bins")
    tau = kendall_tau_b_vs_rank(seq)
    tau = tau if math.isfinite(tau) else 0.0
    ok = tau >= min_tau and seq[-1] > seq[0]
    return _result("density_grows_outward", ok, means, min_tau, tau=tau, counts=cnt)


# --------------------------------------------------------------------------------------------
# all of them
# --------------------------------------------------------------------------------------------


def run_checks(
    integrated: TriMesh,
    *,
    lr: TriMesh,
    lr_keep_face: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    n_inner_borders: int,
    outer_border_xy: np.ndarray | None = None,
    d_n: np.ndarray | None = None,
    unsimplified: tuple[np.ndarray, np.ndarray] | None = None,
    simplify_stats: dict[str, Any] | None = None,
    eps_max: float | None = None,
    origin: np.ndarray | None = None,
    on_border: np.ndarray | None = None,
    tol: Tolerance = DEFAULT,
    band: float = 0.1,
    rel_limit: float = 0.25,
    slope_limit_deg: float = 5.0,
    overlap: bool = True,
    progress: Callable[[float], None] | None = None,
    surface: list[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Run every check of docs/design.md §5 and return the list of result dicts (for ``report.json``).

    Parameters
    ----------
    integrated : TriMesh
        Output of :func:`collar.integrate.integrate` (needs ``face_data['part']``).
    lr, lr_keep_face, hr, hr_object_face
        The inputs and the zone B / zone A masks, (ml,) and (mh,) bool.
    transition_xyz : (N, 3) float64
        The transition surface as integrated (possibly simplified).
    transition_faces : (F, 3) int
    n_inner_borders : int
        Number of inner border loops (for the Euler characteristic).
    outer_border_xy : (k, 2) float64, optional
        The outer border polygon; without it ``transition_on_lr`` is reported as not run.
    d_n : (N,) float64, optional
        Normalised distance per transition vertex; without it the blend and density checks are not run.
    unsimplified : ((N0, 3), (F0, 3)), optional
        The transition before simplification, for ``transition_on_lr`` (default: the given one).
    simplify_stats, eps_max
        The simplifier's measure (:attr:`collar.simplify.SimplifyResult.stats`) for ``eps_bound``
        and ``density_grows_outward``; None: not simplified, both not applicable.
    origin, on_border : (N,), optional
        Kind (0 HR, 1 LR, 2 crossing) and border flag of each transition vertex, to name the
        cause of the smallest angle.
    tol : Tolerance
    band, rel_limit, slope_limit_deg
        Parameters of the near-border checks.
    overlap : bool
        Run the plan overlap check (cheap now; kept for callers that turn it off).
    progress : callable, optional
        Gets the fraction of the checks done (by their share of the cost) after each group.
    surface : list of dict, optional
        :func:`surface_checks` of this transition, if the caller ran them (the worker does, beside its reads).

    Cost (bench ``perobject``, with the assembly around the collar): 4.2 s at 873 k HR collar
    vertices (1.75·10⁶ faces) at load 2–5 on 2 cores, 9.9–16.7 s at load 7; 1.6–2.1 s at 88 k.
    One edge table of the integrated mesh serves the manifold, orientation and seam checks, one of
    the transition the overlap and Euler checks; the HR collar locator lists only the faces near
    the vertices it is asked about (d_n ≥ 1 − band or 0 < d_n ≤ band).
    """
    txyz = np.asarray(transition_xyz, dtype=np.float64)
    tf = np.asarray(transition_faces, dtype=np.int64)
    say = progress or (lambda f: None)
    out = _integrated_checks(integrated, lr, lr_keep_face, hr, hr_object_face, tol)
    say(0.35)
    out.append(_outside_check(txyz, tf, lr, outer_border_xy, unsimplified, tol))
    say(0.45)
    out += surface if surface is not None else surface_checks(txyz, tf, n_inner_borders=n_inner_borders, tol=tol,
        simplify_stats=simplify_stats, eps_max=eps_max, origin=origin, on_border=on_border, overlap=overlap)
    say(0.7)
    out += _blend_checks(txyz, tf, d_n, hr, hr_object_face, lr, tol=tol, band=band, rel_limit=rel_limit,
                         slope_limit_deg=slope_limit_deg, simplified=bool(simplify_stats))
    say(1.0)
    return out


def surface_checks(transition_xyz: np.ndarray, transition_faces: np.ndarray, *, n_inner_borders: int,
                   simplify_stats: dict[str, Any] | None = None, eps_max: float | None = None,
                   origin: np.ndarray | None = None, on_border: np.ndarray | None = None, tol: Tolerance = DEFAULT,
                   overlap: bool = True) -> list[dict[str, Any]]:
    """The checks that need the transition surface alone, no input model: counter-clockwise, no
    overlap, Euler characteristic, ε bound, slivers (in :func:`run_checks`' order). Parameters as
    :func:`run_checks`; pass the result to it as ``surface``."""
    txyz = np.asarray(transition_xyz, dtype=np.float64)
    tf = np.asarray(transition_faces, dtype=np.int64)
    out = _height_field_checks(txyz, tf, n_inner_borders, tol, overlap=overlap)
    return out + [check_eps_bound(simplify_stats, eps_max), check_slivers(txyz, tf, tol, origin=origin, on_border=on_border)]


def _integrated_checks(integrated: TriMesh, lr: TriMesh, lr_keep_face: np.ndarray, hr: TriMesh,
                       hr_object_face: np.ndarray, tol: Tolerance) -> list[dict[str, Any]]:
    """Manifold, orientation and seams on one edge table of the integrated model; zones unchanged."""
    integrated_edges = _EdgeTable(integrated.faces)
    return [
        check_edges_manifold(integrated, edges=integrated_edges),
        check_orientation(integrated, edges=integrated_edges),
        check_seams(integrated, lr, lr_keep_face, hr, hr_object_face, tol, edges=integrated_edges),
        check_zone_b_unchanged(integrated, lr, lr_keep_face),
        check_zone_a_unchanged(integrated, hr, hr_object_face),
    ]


def _height_field_checks(txyz: np.ndarray, tf: np.ndarray, n_inner_borders: int, tol: Tolerance, *,
                         overlap: bool) -> list[dict[str, Any]]:
    """Counter-clockwise, no overlap and the Euler characteristic, on one edge table of the transition."""
    out = [check_ccw(txyz, tf, tol)]
    t_edges = _EdgeTable(tf)
    if overlap:
        out.append(check_no_overlap(txyz, tf, edges=t_edges))
    out.append(check_euler(tf, n_inner_borders, edges=t_edges))
    return out


def _outside_check(txyz: np.ndarray, tf: np.ndarray, lr: TriMesh, outer_border_xy: np.ndarray | None,
                   unsimplified: tuple[np.ndarray, np.ndarray] | None, tol: Tolerance) -> dict[str, Any]:
    """``transition_on_lr`` on the unsimplified surface (not run without an outer border)."""
    if outer_border_xy is None:
        return _result("transition_on_lr", None, None, tol.height, note="no outer border given")
    u_xyz, u_f = unsimplified if unsimplified is not None else (txyz, tf)
    return check_transition_on_lr(u_xyz, u_f, lr, outer_border_xy, tol)


def _blend_checks(txyz: np.ndarray, tf: np.ndarray, d_n: np.ndarray | None, hr: TriMesh, hr_object_face: np.ndarray,
                  lr: TriMesh, *, tol: Tolerance, band: float, rel_limit: float, slope_limit_deg: float,
                  simplified: bool) -> list[dict[str, Any]]:
    """The surface near the borders follows HR / LR; density grows outward (not run without d_n)."""
    if d_n is None:
        return [_result(name, None, None, None, note="no d_n given") for name in
                ("follows_hr_near_inner", "slope_follows_hr_near_inner", "follows_lr_near_outer", "density_grows_outward")]
    d = np.asarray(d_n, dtype=np.float64)
    # the HR collar is only ever asked for near the borders: locate in the faces there
    queried = txyz[(d >= 1 - band) | ((d > 0) & (d <= band)), :2]
    hr_loc = collar_locator(hr, hr_object_face, near=queried)
    lr_loc = PlanLocator(lr.vertices, lr.faces)
    kw: dict[str, Any] = dict(band=band, rel_limit=rel_limit, tol=tol, hr_locator=hr_loc, lr_locator=lr_loc)
    return [
        check_follows_hr(txyz, d, hr, hr_object_face, lr, **kw),
        check_slope_follows_hr(txyz, tf, d, hr, hr_object_face, band=band, limit_deg=slope_limit_deg, hr_locator=hr_loc),
        check_follows_lr(txyz, d, hr, hr_object_face, lr, **kw),
        check_density(txyz, tf, d, simplified=simplified),
    ]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the check kernels on a tiny mesh, with a run's
    argument types (``python -m collar.jit`` calls it, so a first run pays no compile)."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.5]])
    f = np.array([[0, 1, 2], [1, 3, 2]], dtype=np.int64)
    _EdgeTable(f)
    _smallest_angles(v, f)
    _plan_area(v, f, 0.0, 0.0)
    faces_near(v, f, v[:, :2])
    PlanLocator(v, f).z(v[:, :2])  # collar.locate's point location (the blend checks')
# --------------------------------------------------------------------------------------------
# a whole terrain (many objects integrated one after another)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainObject:
    """One object integrated into a terrain, as :func:`check_terrain` needs it.

    Attributes
    ----------
    hr : TriMesh
        The full HR scan (object and collar).
    object_face : (mh,) bool
        Its object faces (zone A): they must be in the terrain bit for bit.
    outer_border_xy : (k, 2) float64
        The outer border polygon: terrain faces meeting it may have been replaced.
    n_inner_borders : int
        Inner border loops of the object (holes it cut into the ground surface).
    """

    hr: TriMesh
    object_face: np.ndarray
    outer_border_xy: np.ndarray
    n_inner_borders: int = 1


def check_terrain(terrain: TriMesh, base: TriMesh, objects: Sequence[TerrainObject] = (), *,
                  tol: Tolerance = DEFAULT) -> list[dict[str, Any]]:
    """The invariants that hold for a terrain with objects integrated one run after another.

    :func:`run_checks` needs one run's context (its zones, its transition); a terrain version
    (``collar export lr dtm@N``) has none left, only its faces' ``part`` (0 LR, 1 transition,
    2 HR object; none at all for the load). So the checks are stated against the loaded terrain
    ``base`` (version 1) and the objects integrated so far, under the invariant names of
    :data:`INVARIANTS` (so :func:`failed_invariants` applies):

    - ``edges_manifold``, ``orientation_consistent`` on the whole terrain;
    - ``seams_watertight``: the only boundary edges are ``base``'s outer boundary (or pieces of
      it) and the HR scans' own open edges of object faces: no crack at any seam;
    - ``zone_b_unchanged``: every LR face (part 0) is a face of ``base`` bit for bit, and every
      face of ``base`` away from all outer borders (by more than ``tol.merge + tol.on_segment``,
      the import buffer of step 1) is still there: far terrain untouched;
    - ``zone_a_unchanged``: the object faces (part 2) are exactly the objects' faces, bit for bit;
    - ``height_field_ccw``, ``height_field_no_overlap``: the ground (parts 0 and 1; an object
      need not be a height field) is counter-clockwise in plan and covers no point twice;
    - ``euler_characteristic`` of the ground: that of ``base`` less one per inner border.

    Cost is that of the same checks in :func:`run_checks` on a mesh of the terrain's size plus
    one sort of the LR faces' corner bytes.
    """
    part = np.asarray(terrain.face_data.get("part", np.zeros(terrain.n_faces, dtype=np.uint8)))
    hr_all, obj_all = _merged_objects(objects)
    edges = _EdgeTable(terrain.faces)
    out = [
        check_edges_manifold(terrain, edges=edges),
        check_orientation(terrain, edges=edges),
        check_seams(terrain, base, np.ones(base.n_faces, dtype=bool), hr_all, obj_all, tol, edges=edges),
    ]
    del edges
    out.append(_terrain_lr_unchanged(terrain, part, base, objects, tol))
    out.append(_terrain_objects_unchanged(terrain, part, hr_all, obj_all))
    ground = np.asarray(terrain.faces, dtype=np.int64)[part != PART_HR]
    ground_edges = _EdgeTable(ground)
    holes = sum(o.n_inner_borders for o in objects)
    base_chi = check_euler(base.faces, 0)["value"]
    out += [check_ccw(terrain.vertices, ground, tol), check_no_overlap(terrain.vertices, ground, edges=ground_edges),
            check_euler(ground, holes + 1 - base_chi, edges=ground_edges)]
    return out


def _merged_objects(objects: Sequence[TerrainObject]) -> tuple[TriMesh, NDArray[np.bool_]]:
    """All HR scans as one mesh (vertex indices offset) and the object-face mask over it."""
    verts, faces, masks, n = [np.zeros((0, 3))], [np.zeros((0, 3), dtype=np.int64)], [np.zeros(0, dtype=bool)], 0
    for o in objects:
        verts.append(np.asarray(o.hr.vertices, dtype=np.float64))
        faces.append(np.asarray(o.hr.faces, dtype=np.int64) + n)
        masks.append(np.asarray(o.object_face, dtype=bool))
        n += o.hr.n_vertices
    return TriMesh(np.vstack(verts), np.vstack(faces)), np.concatenate(masks)


def _corner_rows(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) opaque rows of each face's 9 float64 corner coordinates, in corner order (bit patterns)."""
    c = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)].reshape(-1, 9))
    return c.view(np.dtype((np.void, 72))).ravel()


def _terrain_lr_unchanged(terrain: TriMesh, part: np.ndarray, base: TriMesh, objects: Sequence[TerrainObject],
                          tol: Tolerance) -> dict[str, Any]:
    """``zone_b_unchanged`` of :func:`check_terrain`: LR faces are load faces, far load faces are kept."""
    import shapely

    lr_faces = np.asarray(terrain.faces)[part == PART_LR]
    base_rows = _corner_rows(base.vertices, base.faces)
    got = _corner_rows(terrain.vertices, lr_faces)
    altered = ~np.isin(got, base_rows)
    near = np.zeros(base.n_faces, dtype=bool)
    corners = np.asarray(base.vertices, dtype=np.float64)[np.asarray(base.faces)][:, :, :2]
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    for o in objects:  # shapely only for the faces in the border's box (a national TIN has 10⁷)
        zone = shapely.Polygon(np.asarray(o.outer_border_xy, dtype=np.float64)).buffer(tol.merge + tol.on_segment)
        x0, y0, x1, y1 = zone.bounds
        cand = np.flatnonzero((hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1))
        near[cand[shapely.intersects(shapely.polygons(corners[cand]), zone)]] = True
    lost = ~near & ~np.isin(base_rows, got)
    at = None
    if altered.any():
        at = _face_at(terrain.vertices, lr_faces, int(np.flatnonzero(altered)[0]))
    elif lost.any():
        at = _face_at(base.vertices, base.faces, int(np.flatnonzero(lost)[0]))
    return _result("zone_b_unchanged", not (altered.any() or lost.any()), int(altered.sum() + lost.sum()), 0,
                   faces=len(lr_faces), altered=int(altered.sum()), far_faces=int((~near).sum()),
                   far_faces_missing=int(lost.sum()), at=at)


def _terrain_objects_unchanged(terrain: TriMesh, part: np.ndarray, hr_all: TriMesh, obj_all: np.ndarray) -> dict[str, Any]:
    """``zone_a_unchanged`` of :func:`check_terrain`: the object faces are the objects' faces, bit for bit."""
    got = _corner_rows(terrain.vertices, np.asarray(terrain.faces)[part == PART_HR])
    want = _corner_rows(hr_all.vertices, np.asarray(hr_all.faces)[obj_all])
    missing = ~np.isin(want, got)
    extra = ~np.isin(got, want)
    bad = int(missing.sum() + extra.sum()) + abs(len(got) - len(want))
    at = _face_at(hr_all.vertices, hr_all.faces[obj_all], int(np.flatnonzero(missing)[0])) if missing.any() else None
    return _result("zone_a_unchanged", bad == 0, bad, 0, faces=len(got), expected=len(want),
                   missing=int(missing.sum()), at=at)
