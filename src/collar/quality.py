"""The correctness checks of DESIGN §5, each a small JSON-ready dict for the run report.

Every check returns ``{"name", "passed", "value", "limit", ...}`` with plain Python numbers
(``passed`` is ``None`` for a check that could not run, with the reason in ``"note"``).
:func:`run_checks` runs them all and returns the list that ``report.json`` stores.

Checks
------
- ``edges_manifold``: every edge of the integrated model is shared by at most two faces.
- ``orientation_consistent``: each interior edge is used once in each direction.
- ``seams_watertight``: the only boundary edges are LR's own outer boundary and the HR object's own
  open edges; any other boundary edge is a crack (``value`` = number of cracks).
- ``zone_b_unchanged`` / ``zone_a_unchanged``: the LR / HR parts equal the input faces bit for bit.
- ``transition_on_lr``: outside the outer border the (unsimplified) transition lies on the LR surface.
- ``height_field_ccw``, ``height_field_no_overlap``, ``no_slivers``, ``euler_characteristic``.
- ``follows_hr_near_inner``, ``slope_follows_hr_near_inner``, ``follows_lr_near_outer``.
- ``density_grows_outward``: mean triangle area in ten d_n bins grows from inner to outer.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from collar.integrate import PART_HR, PART_LR
from collar.mesh import TriMesh, edges_of, signed_area_2d
from collar.tolerance import DEFAULT, Tolerance

__all__ = [
    "PlanLocator",
    "check_edges_manifold",
    "check_orientation",
    "check_seams",
    "check_zone_b_unchanged",
    "check_zone_a_unchanged",
    "check_transition_on_lr",
    "check_ccw",
    "check_no_overlap",
    "check_slivers",
    "check_euler",
    "check_follows_hr",
    "check_slope_follows_hr",
    "check_follows_lr",
    "check_density",
    "run_checks",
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
    out = {"name": name, "passed": None if passed is None else bool(passed), "value": _num(value), "limit": _num(limit)}
    for k, v in extra.items():
        out[k] = v if isinstance(v, str) else _num(v)
    return out


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _edge_table(faces: np.ndarray) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Half-edges (3m, 2), the undirected edge id of each (3m,), and use count per edge id."""
    he = edges_of(np.asarray(faces, dtype=np.int64))
    key = np.sort(he, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return he, inv.ravel(), counts


def _boundary_halfedge_mask(faces: np.ndarray) -> NDArray[np.bool_]:
    """(3m,) bool: half-edges whose undirected edge is used by exactly one face."""
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    _, inv, counts = _edge_table(faces)
    return counts[inv] == 1


def _coord_edge_set(vertices: np.ndarray, edges: np.ndarray) -> set[tuple[float, ...]]:
    """Undirected edges as sorted pairs of exact (x, y, z) coordinates."""
    a = vertices[edges[:, 0]].tolist()
    b = vertices[edges[:, 1]].tolist()
    return {tuple(p + q) if p <= q else tuple(q + p) for p, q in zip(a, b)}


def _parts(integrated: TriMesh) -> NDArray[np.uint8]:
    if "part" not in integrated.face_data:
        raise ValueError("the integrated mesh has no face_data['part']")
    return np.asarray(integrated.face_data["part"])


class PlanLocator:
    """Point location and linear height interpolation on a 2.5D triangle mesh in plan.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int
        Faces forming a valid plan triangulation (no overlaps, no repeated xy among used vertices).

    Works in a local origin (the mean of the used vertices) so that georeferenced coordinates keep
    their precision.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import matplotlib.tri as mtri

        faces = np.asarray(faces, dtype=np.int64)
        used = np.zeros(len(vertices), dtype=bool)
        used[faces.ravel()] = True
        remap = np.cumsum(used) - 1
        self.v = np.asarray(vertices, dtype=np.float64)[used]
        self.f = remap[faces]
        self.origin = self.v[:, :2].mean(axis=0) if len(self.v) else np.zeros(2)
        loc = self.v[:, :2] - self.origin
        self._tri = mtri.Triangulation(loc[:, 0], loc[:, 1], self.f)
        self._finder = self._tri.get_trifinder()

    def find(self, xy: np.ndarray) -> NDArray[np.int64]:
        """Face index (k,) int64 under each point of ``xy`` (k, 2); −1 where none."""
        p = np.asarray(xy, dtype=np.float64) - self.origin
        return np.asarray(self._finder(p[:, 0], p[:, 1]), dtype=np.int64)

    def z(self, xy: np.ndarray) -> NDArray[np.float64]:
        """Height (k,) float64 of the mesh at ``xy`` (k, 2) by barycentric interpolation; NaN outside."""
        xy = np.asarray(xy, dtype=np.float64)
        fi = self.find(xy)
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
        out[ok] = _face_gradient(self.v, self.f[fi[ok]])
        return out


def _face_gradient(vertices: np.ndarray, faces: np.ndarray) -> NDArray[np.float64]:
    """(m, 2) plane gradient of each face; NaN for faces degenerate in plan."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([-n[:, 0] / n[:, 2], -n[:, 1] / n[:, 2]], axis=1)


# --------------------------------------------------------------------------------------------
# watertight seams
# --------------------------------------------------------------------------------------------


def check_edges_manifold(mesh: TriMesh) -> dict[str, Any]:
    """Every edge shared by at most two faces (``value`` = number of edges with more)."""
    _, _, counts = _edge_table(mesh.faces)
    bad = int((counts > 2).sum())
    return _result("edges_manifold", bad == 0, bad, 0, edges=len(counts), max_faces_per_edge=int(counts.max(initial=0)))


def check_orientation(mesh: TriMesh) -> dict[str, Any]:
    """Consistent orientation: no directed edge is used twice (``value`` = edges used twice one way)."""
    he = edges_of(mesh.faces)
    _, c = np.unique(he, axis=0, return_counts=True)
    bad = int((c > 1).sum())
    return _result("orientation_consistent", bad == 0, bad, 0)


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
) -> dict[str, Any]:
    """Boundary edges are only LR's own outer boundary and the HR object's own open edges.

    A boundary edge of ``integrated`` is allowed if its two end points (exact coordinates) are the
    ends of a boundary edge of the LR mesh or of a boundary edge of the HR mesh that belongs to an
    object face, or if both lie on one LR boundary edge within ``tol.on_segment`` (the transition
    may reach LR's own outer boundary and split an edge there at a crossing). Every other boundary
    edge is counted as a crack; ``first_crack_at`` gives the coordinates of one end of one.
    """
    bmask = _boundary_halfedge_mask(integrated.faces)
    bedges = edges_of(integrated.faces)[bmask]
    allowed: set[tuple[float, ...]] = set()
    lr_b = edges_of(lr.faces)[_boundary_halfedge_mask(lr.faces)]
    allowed |= _coord_edge_set(lr.vertices, lr_b)
    m = _boundary_halfedge_mask(hr.faces) & np.repeat(np.asarray(hr_object_face, dtype=bool), 3)
    allowed |= _coord_edge_set(hr.vertices, edges_of(hr.faces)[m])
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
    return _result(name, not diff.any(), int(diff.sum()), 0, faces=len(got))


def check_zone_b_unchanged(integrated: TriMesh, lr: TriMesh, lr_keep_face: np.ndarray) -> dict[str, Any]:
    """LR part of ``integrated`` equals the zone B faces of ``lr`` corner by corner, bit for bit."""
    return _zone_unchanged("zone_b_unchanged", integrated, PART_LR, lr, lr_keep_face)


def check_zone_a_unchanged(integrated: TriMesh, hr: TriMesh, hr_object_face: np.ndarray) -> dict[str, Any]:
    """HR part of ``integrated`` equals the object faces of ``hr`` corner by corner, bit for bit."""
    return _zone_unchanged("zone_a_unchanged", integrated, PART_HR, hr, hr_object_face)


# --------------------------------------------------------------------------------------------
# transition on LR outside the outer border
# --------------------------------------------------------------------------------------------


def check_transition_on_lr(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    lr: TriMesh,
    outer_border_xy: np.ndarray,
    tol: Tolerance = DEFAULT,
    lr_locator: PlanLocator | None = None,
) -> dict[str, Any]:
    """Outside (or on) the outer border the transition lies on the LR surface.

    Tested at every transition vertex and face centroid not strictly inside the outer border
    polygon ``outer_border_xy`` (k, 2): ``value`` = max |z − z_LR(x, y)|, ``limit`` =
    ``tol.height``. A test point with no LR face under it fails the check.
    """
    import shapely

    txyz = np.asarray(transition_xyz, dtype=np.float64)
    tf = np.asarray(transition_faces, dtype=np.int64)
    ring = np.asarray(outer_border_xy, dtype=np.float64)[:, :2]
    poly = shapely.Polygon(ring)
    pts = np.concatenate([txyz, txyz[tf].mean(axis=1)])
    outside = ~shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    p = pts[outside]
    if len(p) == 0:
        return _result("transition_on_lr", True, 0.0, tol.height, points=0)
    loc = lr_locator or PlanLocator(lr.vertices, lr.faces)
    zl = loc.z(p[:, :2])
    uncovered = int(np.isnan(zl).sum())
    dev = np.abs(p[:, 2] - zl)
    worst = float(np.nanmax(dev)) if uncovered < len(p) else math.inf
    return _result(
        "transition_on_lr", uncovered == 0 and worst <= tol.height, worst, tol.height, points=len(p), uncovered=uncovered
    )


# --------------------------------------------------------------------------------------------
# height field
# --------------------------------------------------------------------------------------------


def check_ccw(transition_xyz: np.ndarray, transition_faces: np.ndarray, tol: Tolerance = DEFAULT) -> dict[str, Any]:
    """All transition faces counter-clockwise in plan (``value`` = faces with area ≤ 0: fold-overs)."""
    area = signed_area_2d(np.asarray(transition_xyz), np.asarray(transition_faces, dtype=np.int64))
    bad = int((area <= 0).sum())
    return _result("height_field_ccw", bad == 0, bad, 0, min_signed_area=area.min(initial=np.inf))


def check_no_overlap(transition_xyz: np.ndarray, transition_faces: np.ndarray, rel_limit: float = 1e-9) -> dict[str, Any]:
    """No plan overlaps: the sum of the faces' plan areas equals the area of their union.

    ``value`` = (Σ|area| − area(union)) / area(union); computed with shapely in a local origin.
    Cost: ~4 s for 2·10⁵ triangles.
    """
    import shapely

    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    if len(f) == 0:
        return _result("height_field_no_overlap", True, 0.0, rel_limit)
    xy = v[:, :2] - v[np.unique(f), :2].mean(axis=0)
    tris = xy[f]
    total = float(np.abs(signed_area_2d(np.c_[xy, np.zeros(len(xy))], f)).sum())
    polys = shapely.polygons(np.concatenate([tris, tris[:, :1]], axis=1))
    polys = polys[shapely.area(polys) > 0]
    union = float(shapely.area(shapely.union_all(polys))) if len(polys) else 0.0
    rel = (total - union) / union if union > 0 else math.inf
    return _result("height_field_no_overlap", rel <= rel_limit, rel, rel_limit, sum_area=total, union_area=union)


def check_slivers(transition_xyz: np.ndarray, transition_faces: np.ndarray, tol: Tolerance = DEFAULT) -> dict[str, Any]:
    """Smallest interior plan angle of the transition faces ≥ ``tol.sliver_angle_deg``.

    ``value`` = the smallest angle in degrees; ``below`` = number of faces under the limit;
    ``min_angle_3d_deg`` is given for information.
    """
    v = np.asarray(transition_xyz, dtype=np.float64)
    f = np.asarray(transition_faces, dtype=np.int64)
    if len(f) == 0:
        return _result("no_slivers", True, 180.0, tol.sliver_angle_deg)

    def min_angles(p: np.ndarray) -> np.ndarray:
        out = np.full(len(f), np.inf)
        for i in range(3):
            a, b, c = p[f[:, i]], p[f[:, (i + 1) % 3]], p[f[:, (i + 2) % 3]]
            u, w = b - a, c - a
            if p.shape[1] == 2:
                cr = np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
            else:
                cr = np.linalg.norm(np.cross(u, w), axis=1)
            out = np.minimum(out, np.degrees(np.arctan2(cr, (u * w).sum(axis=1))))
        return out

    origin = v[f[0, 0]]
    ang2 = min_angles(v[:, :2] - origin[:2])
    ang3 = min_angles(v - origin)
    below = int((ang2 < tol.sliver_angle_deg).sum())
    return _result("no_slivers", below == 0, ang2.min(), tol.sliver_angle_deg, below=below, min_angle_3d_deg=ang3.min())


def check_euler(transition_faces: np.ndarray, n_inner_borders: int) -> dict[str, Any]:
    """Euler characteristic V − E + F of the transition surface equals 1 − (number of inner borders)."""
    f = np.asarray(transition_faces, dtype=np.int64)
    V = len(np.unique(f))
    E = len(np.unique(np.sort(edges_of(f), axis=1), axis=0)) if len(f) else 0
    chi = V - E + len(f)
    return _result("euler_characteristic", chi == 1 - n_inner_borders, chi, 1 - n_inner_borders, V=V, E=E, F=len(f))


# --------------------------------------------------------------------------------------------
# blend: near the borders, and density
# --------------------------------------------------------------------------------------------


def _collar_locator(hr: TriMesh, hr_object_face: np.ndarray) -> PlanLocator:
    return PlanLocator(hr.vertices, hr.faces[~np.asarray(hr_object_face, dtype=bool)])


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
    hl = hr_locator or _collar_locator(hr, hr_object_face)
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
    hl = hr_locator or _collar_locator(hr, hr_object_face)
    fs = f[sel]
    used, local = np.unique(fs, return_inverse=True)
    vh = v[used].copy()
    vh[:, 2] = hl.z(vh[:, :2])
    fl = local.reshape(-1, 3)
    g_t = _face_gradient(v, fs)
    g_h = _face_gradient(vh, fl)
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
    hl = hr_locator or _collar_locator(hr, hr_object_face)
    ll = lr_locator or PlanLocator(lr.vertices, lr.faces)
    p = v[sel]
    zh, zl = hl.z(p[:, :2]), ll.z(p[:, :2])
    rel = _rel_departure(p[:, 2], zl, zh, tol)
    worst = float(np.nanmax(rel)) if np.isfinite(rel).any() else math.nan
    return _result("follows_lr_near_outer", bool(np.isfinite(worst) and worst <= rel_limit), worst, rel_limit,
                   band=band, vertices=int(sel.sum()))


def check_density(
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    d_n: np.ndarray,
    *,
    bins: int = 10,
    min_tau: float = 0.6,
    include_outside: bool = False,
) -> dict[str, Any]:
    """Triangle size grows with distance from the object (after simplification).

    Mean plan area of the transition faces in ``bins`` bins of their mean d_n (bin 0: d_n in
    [0, 0.1), ..., bin 9: [0.9, 1]). Passes if, over the non-empty bins read from the inner
    border outward, Kendall's τ between position and mean area is ≥ ``min_tau`` (a clear upward
    trend; a single noisy bin does not fail it) and the outermost mean exceeds the innermost.
    ``value`` = the list of means (bin 0 first, ``None`` for empty bins), ``limit`` = ``min_tau``,
    ``tau`` = the measured τ. An unsimplified surface of uniform HR triangles fails, as it should.

    Faces outside the outer border (all three vertices at d_n = 0) are pieces of LR faces cut by
    the border, fixed by constraints rather than by the simplification; they are left out unless
    ``include_outside``.
    """
    from scipy.stats import kendalltau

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
    seq = np.array([m for m in means[::-1] if np.isfinite(m)])  # inner -> outer
    if len(seq) < 3:
        return _result("density_grows_outward", None, means, min_tau, counts=cnt, note="fewer than 3 non-empty d_n bins")
    tau = float(kendalltau(np.arange(len(seq)), seq).statistic)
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
    tol: Tolerance = DEFAULT,
    band: float = 0.1,
    rel_limit: float = 0.25,
    slope_limit_deg: float = 5.0,
    overlap: bool = True,
) -> list[dict[str, Any]]:
    """Run every check of DESIGN §5 and return the list of result dicts (for ``report.json``).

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
        Normalised distance per transition vertex; without it the blend and density checks are
        reported as not run.
    unsimplified : ((N0, 3), (F0, 3)), optional
        The transition before simplification, for ``transition_on_lr`` (default: the given one).
    tol : Tolerance
    band, rel_limit, slope_limit_deg
        Parameters of the near-border checks.
    overlap : bool
        Run the (shapely union, slower) plan overlap check.
    """
    txyz = np.asarray(transition_xyz, dtype=np.float64)
    tf = np.asarray(transition_faces, dtype=np.int64)
    out = [
        check_edges_manifold(integrated),
        check_orientation(integrated),
        check_seams(integrated, lr, lr_keep_face, hr, hr_object_face, tol),
        check_zone_b_unchanged(integrated, lr, lr_keep_face),
        check_zone_a_unchanged(integrated, hr, hr_object_face),
    ]
    lr_loc = PlanLocator(lr.vertices, lr.faces)
    if outer_border_xy is not None:
        u_xyz, u_f = unsimplified if unsimplified is not None else (txyz, tf)
        out.append(check_transition_on_lr(u_xyz, u_f, lr, outer_border_xy, tol, lr_locator=lr_loc))
    else:
        out.append(_result("transition_on_lr", None, None, tol.height, note="no outer border given"))
    out += [check_ccw(txyz, tf, tol)]
    if overlap:
        out.append(check_no_overlap(txyz, tf))
    out += [check_slivers(txyz, tf, tol), check_euler(tf, n_inner_borders)]
    if d_n is not None:
        hr_loc = _collar_locator(hr, hr_object_face)
        kw = dict(band=band, rel_limit=rel_limit, tol=tol, hr_locator=hr_loc, lr_locator=lr_loc)
        out += [
            check_follows_hr(txyz, d_n, hr, hr_object_face, lr, **kw),
            check_slope_follows_hr(txyz, tf, d_n, hr, hr_object_face, band=band, limit_deg=slope_limit_deg, hr_locator=hr_loc),
            check_follows_lr(txyz, d_n, hr, hr_object_face, lr, **kw),
            check_density(txyz, tf, d_n),
        ]
    else:
        for name in ("follows_hr_near_inner", "slope_follows_hr_near_inner", "follows_lr_near_outer", "density_grows_outward"):
            out.append(_result(name, None, None, None, note="no d_n given"))
    return out
