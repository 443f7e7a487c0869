"""Inner and outer borders: reading drawn borders, snapping them onto HR mesh edges.

A border is a closed loop of HR mesh edges. Users draw them (GeoJSON from QGIS, a PostGIS
table) roughly along the mesh; :func:`snap_borders` turns drawn polylines into loops of HR
vertex indices, or explains why it cannot. ``outer = auto`` means the HR mesh's own outer
boundary (:func:`auto_outer_loop`).

GeoJSON conventions read by :func:`read_geojson`

* a ``FeatureCollection``; each feature has ``properties.role`` = ``"inner"`` (one or more) or
  ``"outer"`` (at most one);
* geometry ``LineString`` (must be closed: last vertex = first within ``tol.snap``) or
  ``Polygon`` (its exterior ring), 2D or with Z (Z is ignored: borders are snapped in plan);
* the outer border is automatic (the HR boundary) when no ``outer`` feature is given, when the
  FeatureCollection has a top-level member ``"outer": "auto"``, or when an ``outer`` feature has
  ``geometry: null`` or a property ``"auto": true`` / ``"outer": "auto"``.

Path-filling rule of :func:`snap_borders`: two consecutive snapped vertices that are not joined
by an HR edge are joined by the shortest path along HR edges among the HR vertices whose plan
distance to the drawn segment is at most ``tol.snap + h`` (``h`` = median HR edge length, since a
chain of mesh edges following a straight line wanders up to about one edge length off it). If
there is no such path, the border "leaves the HR edges".
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from collar.errors import BorderError
from collar.tolerance import DEFAULT, Tolerance


@dataclass
class DrawnBorder:
    """A border as drawn by the user.

    Attributes
    ----------
    role : str
        ``"inner"`` or ``"outer"``.
    coords : (k, 2) or (k, 3) float64
        Vertices of the closed polyline (last may repeat first); empty (0, 2) when ``auto``.
    source : str
        Where it came from (file + feature number), for messages.
    auto : bool
        Outer border = the HR mesh's outer boundary.
    """

    role: str
    coords: NDArray[np.float64]
    source: str = ""
    auto: bool = False


@dataclass
class BorderLoops:
    """Borders as closed loops of HR vertex indices (first != last), CCW in plan.

    Attributes
    ----------
    inner : list of (k_i,) int64
    outer : (k_o,) int64
    """

    inner: list[NDArray[np.int64]]
    outer: NDArray[np.int64]


# ---------------------------------------------------------------------------------------
# GeoJSON
# ---------------------------------------------------------------------------------------
def _is_auto(v: Any) -> bool:
    return isinstance(v, str) and v.strip().lower() == "auto" or v is True


def read_geojson(source: str | Path | dict, tol: Tolerance = DEFAULT, *, srid: int | None = None) -> list[DrawnBorder]:
    """Read drawn borders from a GeoJSON FeatureCollection.

    Parameters
    ----------
    source : str, Path or dict
        A file path, a JSON text (a string starting with ``{``) or the parsed object.
    tol : Tolerance
        ``tol.snap`` decides whether an open LineString counts as closed.
    srid : int, optional
        The HR model's SRID: a (pre-RFC 7946) ``crs`` member naming another one is refused.

    Returns
    -------
    list of DrawnBorder
        Inner borders in file order, then the outer one (``auto=True`` when automatic).

    Raises
    ------
    BorderError
        Not GeoJSON, a feature without a role, two outer borders, no inner border, a geometry
        other than LineString / Polygon, an open LineString.
    """
    obj, label = _load_json(source)
    if not isinstance(obj, dict) or obj.get("type") != "FeatureCollection" or not isinstance(obj.get("features"), list):
        raise BorderError(
            f"{label} is not a GeoJSON FeatureCollection",
            hint="save the border layer from QGIS as GeoJSON with a 'role' attribute (inner/outer)",
        )
    _check_crs(label, obj.get("crs"), srid)
    inners: list[DrawnBorder] = []
    outers: list[DrawnBorder] = []
    for i, feat in enumerate(obj["features"]):
        role, drawn = _feature_borders(feat, f"{label} feature {i}", label, tol)
        (inners if role == "inner" else outers).extend(drawn)
    return inners + [_the_outer_border(outers, bool(inners), label, auto=_is_auto(obj.get("outer")))]


def _load_json(source: str | Path | dict) -> tuple[Any, str]:
    """The parsed GeoJSON and the label messages call it by (its file, its name, or "GeoJSON")."""
    if isinstance(source, dict):
        return source, str(source.get("name") or "GeoJSON")
    label = "GeoJSON"
    text = str(source)
    if isinstance(source, str) and text.lstrip().startswith("{"):
        raw = text
    else:
        label = str(source)
        try:
            raw = Path(source).read_text(encoding="utf-8")
        except OSError as exc:
            raise BorderError(f"cannot read border file {label}: {exc.strerror or exc}") from None
    try:
        return json.loads(raw), label
    except json.JSONDecodeError as exc:
        raise BorderError(f"{label} is not GeoJSON (JSON error: {exc.msg} at line {exc.lineno})") from None


def _feature_borders(feat: Any, where: str, label: str, tol: Tolerance) -> tuple[str, list[DrawnBorder]]:
    """The role of one feature and the drawn borders it holds (one per part; an automatic outer
    border when it says so or has no geometry)."""
    if not isinstance(feat, dict) or feat.get("type") != "Feature":
        raise BorderError(f"{where} is not a GeoJSON Feature")
    if feat.get("id") is not None:  # e.g. a layer's primary key (collar.db.borders.read_layer)
        where = f"{label} feature {feat['id']}"
    props = feat.get("properties") or {}
    if not isinstance(props, dict):
        raise BorderError(f"{where}: 'properties' is not an object")
    role = props.get("role")
    if not isinstance(role, str) or role.strip().lower() not in ("inner", "outer"):
        raise BorderError(
            f"{where} has no valid 'role' property (got {role!r})",
            hint="give every border feature role = 'inner' or 'outer'",
        )
    role = role.strip().lower()
    geom = feat.get("geometry")
    if role == "outer" and (geom is None or _is_auto(props.get("auto")) or _is_auto(props.get("outer"))):
        return role, [DrawnBorder("outer", np.empty((0, 2)), where, auto=True)]
    if not isinstance(geom, dict):
        raise BorderError(f"{where} ({role}) has no geometry")
    return role, [_drawn(role, coords, part, tol) for part, coords in _parts(geom, where, role)]


def _the_outer_border(outers: list[DrawnBorder], has_inner: bool, label: str, *, auto: bool) -> DrawnBorder:
    """The one outer border of a collection (automatic when none is drawn), once it is known to
    have an inner border and at most one outer one."""
    if len(outers) > 1:
        raise BorderError(f"{label} has {len(outers)} outer borders; at most one is allowed")
    if not has_inner:
        raise BorderError(f"{label} has no inner border", hint="add a feature with role = 'inner'")
    if not outers:
        return DrawnBorder("outer", np.empty((0, 2)), f"{label} (auto)", auto=True)
    if auto and not outers[0].auto:
        raise BorderError(f"{label} says outer = auto but also has an outer feature")
    return outers[0]


def _parts(geom: dict, where: str, role: str) -> list[tuple[str, np.ndarray]]:
    """(label, coordinates) of each part: a LineString, a Polygon's exterior ring, or every part
    of a MultiLineString / MultiPolygon (GIS layers are often multi-part). A polygon with holes
    is refused (the holes were silently ignored)."""
    gtype = geom.get("type")
    try:
        if gtype == "LineString":
            parts = [geom["coordinates"]]
        elif gtype == "Polygon":
            _no_holes(geom["coordinates"], where, role)
            parts = [geom["coordinates"][0]]
        elif gtype == "MultiLineString":
            parts = list(geom["coordinates"])
        elif gtype == "MultiPolygon":
            for p in geom["coordinates"]:
                _no_holes(p, where, role)
            parts = [p[0] for p in geom["coordinates"]]
        else:
            raise BorderError(
                f"{where}: unsupported geometry type {gtype!r}",
                hint="borders must be (Multi)LineString (closed) or (Multi)Polygon features",
            )
        out = [np.asarray(c, dtype=np.float64) for c in parts]
    except (KeyError, IndexError, TypeError, ValueError):
        raise BorderError(f"{where}: malformed {gtype} coordinates") from None
    if len(out) == 1:
        return [(where, out[0])]
    return [(f"{where} part {k + 1}", c) for k, c in enumerate(out)]


def _no_holes(rings: Any, where: str, role: str) -> None:
    if isinstance(rings, list) and len(rings) > 1:
        raise BorderError(
            f"{where}: the {role} Polygon has {len(rings) - 1} hole(s)",
            hint="a border is one ring: draw each hole's outline as an inner border feature of its own",
        )


def _drawn(role: str, coords: np.ndarray, where: str, tol: Tolerance) -> DrawnBorder:
    if coords.ndim != 2 or coords.shape[1] not in (2, 3) or len(coords) < 3:
        raise BorderError(f"{where}: a border needs at least 3 vertices with 2 or 3 coordinates")
    if not np.isfinite(coords).all():
        raise BorderError(f"{where}: coordinates contain NaN or infinity")
    gap = float(np.hypot(*(coords[0, :2] - coords[-1, :2])))
    if gap > tol.snap:
        raise BorderError(
            f"{where}: the {role} LineString is not closed (ends {gap:.3f} from its start)",
            hint="a border must be a closed loop: end the line on its first vertex or use a Polygon",
        )
    return DrawnBorder(role, coords, where)


# ---------------------------------------------------------------------------------------
# loops
# ---------------------------------------------------------------------------------------
def _check_crs(label: str, crs: Any, srid: int | None) -> None:
    """Refuse a ``crs`` member that names a CRS other than the model's (it was ignored before)."""
    if crs is None:
        return
    name = crs.get("properties", {}).get("name") if isinstance(crs, dict) and isinstance(crs.get("properties"), dict) else None
    epsg = None
    if isinstance(name, str):
        tail = name.replace("::", ":").rsplit(":", 1)[-1]
        if "EPSG" in name.upper() and tail.isdigit():
            epsg = int(tail)
        elif name.upper().endswith("CRS84"):
            epsg = 4326
    if epsg is None:
        raise BorderError(f"{label}: unreadable 'crs' member {crs!r}",
                          hint="drop the crs member (RFC 7946) and give coordinates in the HR model's SRID")
    if srid is not None and srid != 0 and epsg != srid:
        raise BorderError(f"{label} is in EPSG:{epsg} but the HR model is in EPSG:{srid}",
                          hint=f"reproject the borders to EPSG:{srid} (QGIS: Export > Save Features As, CRS)")


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _ccw_loop(loop: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return loop if _signed_area(xy[loop]) > 0 else loop[::-1].copy()


def _unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (e, 2) int64 (sorted pairs) and how many faces use each (e,)."""
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    n = np.int64(int(faces.max()) + 1 if faces.size else 1)
    # one int64 key per undirected edge, one 1-D sort: unique(axis=0) and a row-wise sort of the
    # (3m, 2) pairs cost 5.7 s at 2M faces (load 5), the keys alone 0.8 s
    key = np.minimum(a, b) * n + np.maximum(a, b)
    key.sort()
    first = np.r_[True, key[1:] != key[:-1]]
    starts = np.flatnonzero(first)
    counts = np.diff(np.r_[starts, len(key)])
    u = key[starts]
    return np.stack([u // n, u % n], axis=1), counts


def auto_outer_loop(hr_faces: NDArray[np.int64], hr_vertices: NDArray[np.float64]) -> NDArray[np.int64]:
    """The HR mesh's outer boundary loop.

    Parameters
    ----------
    hr_faces : (m, 3) int64
    hr_vertices : (n, 3) float64

    Returns
    -------
    (k,) int64
        Vertex indices of the boundary loop with the largest plan area, CCW, first != last.

    Raises
    ------
    BorderError
        The mesh has no boundary, or its boundary is not manifold (a vertex with other than two
        boundary edges, or an edge shared by more than two faces).
    """
    faces = np.asarray(hr_faces, np.int64)
    xy = np.asarray(hr_vertices, np.float64)[:, :2]
    edges, counts = _unique_edges(faces)
    if (counts > 2).any():
        e = edges[np.flatnonzero(counts > 2)[0]]
        raise BorderError(
            f"the HR mesh is not manifold: {int((counts > 2).sum())} edges have more than two faces "
            f"(first: vertices {int(e[0])}-{int(e[1])})",
            hint="repair the mesh or draw the outer border explicitly",
        )
    be = edges[counts == 1]
    if len(be) == 0:
        raise BorderError("the HR mesh has no boundary: outer = auto is impossible", hint="draw the outer border")
    n = len(xy)
    deg = np.bincount(be.ravel(), minlength=n)
    bad = np.flatnonzero((deg != 0) & (deg != 2))
    if len(bad):
        v = int(bad[0])
        raise BorderError(
            f"the HR boundary is not manifold at {len(bad)} vertices (first: vertex {v} at "
            f"{xy[v, 0]:.3f}, {xy[v, 1]:.3f} has {int(deg[v])} boundary edges)",
            hint="two boundary loops touch there; repair the mesh or draw the outer border",
        )
    # two neighbours per boundary vertex
    half = np.concatenate([be, be[:, ::-1]])
    half = half[np.argsort(half[:, 0], kind="stable")]
    nb = np.full((n, 2), -1, np.int64)
    nb[half[0::2, 0]] = np.stack([half[0::2, 1], half[1::2, 1]], axis=1)
    g = coo_matrix((np.ones(len(be)), (be[:, 0], be[:, 1])), shape=(n, n))
    ncomp, lab = connected_components(g, directed=False)
    verts = np.flatnonzero(deg == 2)
    comps, first = np.unique(lab[verts], return_index=True)
    # walk all loops in parallel (one numpy step per loop vertex of the longest loop)
    start = verts[first]
    sizes = np.bincount(lab[verts], minlength=ncomp)[comps]
    kmax = int(sizes.max())
    order = np.full((len(start), kmax), -1, np.int64)
    prev, cur = start.copy(), nb[start, 0].copy()
    order[:, 0] = start
    for k in range(1, kmax):
        alive = k < sizes
        order[alive, k] = cur[alive]
        nxt = np.where(nb[cur, 0] == prev, nb[cur, 1], nb[cur, 0])
        prev, cur = cur, nxt
    areas = []
    for i in range(len(start)):
        loop = order[i, : sizes[i]]
        areas.append(abs(_signed_area(xy[loop])))
    best = int(np.argmax(areas))
    return _ccw_loop(order[best, : sizes[best]].copy(), xy)


def loop_polygon(loop: NDArray[np.int64], hr_vertices: NDArray[np.float64]) -> shapely.Polygon:
    """Plan polygon (shapely) of a loop of HR vertex indices."""
    return shapely.Polygon(np.asarray(hr_vertices)[np.asarray(loop), :2])


def zone_c_polygon(loops: BorderLoops, hr_vertices: NDArray[np.float64]) -> shapely.Polygon:
    """Zone C in plan: the outer polygon minus the inner polygons."""
    xy = np.asarray(hr_vertices)[:, :2]
    return shapely.Polygon(xy[loops.outer], [xy[lp] for lp in loops.inner])


def _nearest_ground(c: np.ndarray, drawn_z: np.ndarray | None, tree: cKDTree, z: np.ndarray,
                    tol: Tolerance, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Nearest HR vertex in plan; among vertices stacked within ``tol.merge`` of it (a vertical
    wall's foot and top), the one nearest the drawn z if given, else the lowest (the ground)."""
    dist, idx = tree.query(c, k=min(k, tree.n))
    dist, idx = dist.reshape(len(c), -1), idx.reshape(len(c), -1)
    stacked = dist <= dist[:, :1] + tol.merge
    zc = np.where(stacked, z[np.minimum(idx, len(z) - 1)], np.inf)
    if drawn_z is not None and np.isfinite(drawn_z).all():
        zc = np.where(stacked, np.abs(zc - drawn_z[:, None]), np.inf)
    pick = np.argmin(zc, axis=1)
    rows = np.arange(len(c))
    return dist[rows, pick], idx[rows, pick]


class _EdgeGraph:
    """The HR mesh's undirected edges, as sorted int64 keys (is a drawn segment an HR edge?) and,
    built only when some drawn segment is not one, as a graph weighted by 3D edge length (a path
    filled in along HR edges keeps to the ground and never climbs a wall). Membership of all of
    a border's segments is one ``searchsorted``; a scipy element lookup per segment was ~0.2 ms
    (1.1 s for the 5,452 segments of the 1 M bench case), building the graph eagerly another ~0.6 s."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray) -> None:
        self.verts = verts
        self.n = np.int64(len(verts))
        e, _ = _unique_edges(faces)
        self.edges = e
        self.keys = e[:, 0] * self.n + e[:, 1]  # sorted: _unique_edges returns them in key order
        self._length = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
        self.median_length = float(np.median(self._length)) if len(e) else 0.0
        self._adj = None

    def are_edges(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        k = np.minimum(a, b) * self.n + np.maximum(a, b)
        at = np.minimum(np.searchsorted(self.keys, k), max(len(self.keys) - 1, 0))
        return self.keys[at] == k if len(self.keys) else np.zeros(len(k), bool)

    @property
    def adjacency(self):
        if self._adj is None:
            e, n = self.edges, int(self.n)
            adj = coo_matrix((self._length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
            self._adj = (adj + adj.T).tocsr()
        return self._adj


def _snap_one(
    drawn: DrawnBorder, xy: np.ndarray, z: np.ndarray, tree: cKDTree, graph: _EdgeGraph, corridor: float, tol: Tolerance
) -> np.ndarray:
    c3 = np.asarray(drawn.coords, np.float64)
    c = c3[:, :2]
    if np.hypot(*(c[0] - c[-1])) <= tol.snap:
        c, c3 = c[:-1], c3[:-1]
    dist, idx = _nearest_ground(c, c3[:, 2] if c3.shape[1] > 2 else None, tree, z, tol)
    far = np.flatnonzero(dist > tol.snap)
    if len(far):
        i = int(far[0])
        raise BorderError(
            f"{drawn.source}: {drawn.role} border vertex {i} at ({c[i, 0]:.3f}, {c[i, 1]:.3f}) is "
            f"{dist[i]:.3f} from the nearest HR vertex (snap tolerance {tol.snap})",
            hint="draw the border on HR mesh vertices (QGIS vertex snapping) or raise the snap tolerance",
        )
    keep = np.r_[True, idx[1:] != idx[:-1]]
    idx, c = idx[keep], c[keep]
    if len(idx) > 1 and idx[0] == idx[-1]:
        idx, c = idx[:-1], c[:-1]
    if len(idx) < 3:
        raise BorderError(f"{drawn.source}: the {drawn.role} border snaps to fewer than 3 HR vertices")
    out: list[int] = []
    k = len(idx)
    on_edge = graph.are_edges(idx, np.roll(idx, -1))
    for j in range(k):  # loop over drawn segments (borders are short; each step is vectorised)
        a, b = int(idx[j]), int(idx[(j + 1) % k])
        out.append(a)
        if on_edge[j]:
            continue
        pa, pb = c[j], c[(j + 1) % k]
        # candidate vertices: within the corridor around the drawn segment
        mid, half = 0.5 * (pa + pb), 0.5 * float(np.hypot(*(pb - pa)))
        cand = np.asarray(tree.query_ball_point(mid, half + corridor), np.int64)
        ab = pb - pa
        L2 = float(ab @ ab) or 1.0
        t = np.clip(((xy[cand] - pa) @ ab) / L2, 0, 1)
        dseg = np.hypot(*(xy[cand] - (pa + t[:, None] * ab)).T)
        cand = np.union1d(cand[dseg <= corridor], [a, b])
        sub = graph.adjacency[cand][:, cand]
        ia, ib = int(np.searchsorted(cand, a)), int(np.searchsorted(cand, b))
        d, pred = dijkstra(sub, directed=False, indices=ia, return_predecessors=True)
        if not np.isfinite(d[ib]):
            raise BorderError(
                f"{drawn.source}: the {drawn.role} border leaves the HR edges between its vertex {j} "
                f"({pa[0]:.3f}, {pa[1]:.3f}) and vertex {(j + 1) % k} ({pb[0]:.3f}, {pb[1]:.3f})",
                hint=f"no chain of HR edges within {corridor:.3f} of that segment; draw it along mesh edges",
            )
        path = []
        v = int(pred[ib])
        while v != ia and v >= 0:
            path.append(int(cand[v]))
            v = int(pred[v])
        out.extend(path[::-1])
    loop = np.asarray(out, np.int64)
    u, cnt = np.unique(loop, return_counts=True)
    if (cnt > 1).any():
        v = int(u[cnt > 1][0])
        raise BorderError(
            f"{drawn.source}: the {drawn.role} border is self-intersecting (passes HR vertex {v} at "
            f"({xy[v, 0]:.3f}, {xy[v, 1]:.3f}) twice)",
        )
    ring = shapely.LinearRing(xy[loop])
    if not ring.is_simple:
        raise BorderError(f"{drawn.source}: the {drawn.role} border is self-intersecting")
    return _ccw_loop(loop, xy)


def snap_borders(
    drawn: list[DrawnBorder],
    hr_vertices: NDArray[np.float64],
    hr_faces: NDArray[np.int64],
    tol: Tolerance = DEFAULT,
) -> BorderLoops:
    """Snap drawn borders onto the HR mesh.

    Parameters
    ----------
    drawn : list of DrawnBorder
        From :func:`read_geojson` (or a PostGIS table); no outer, or an ``auto`` one, means the
        HR outer boundary.
    hr_vertices : (n, 3) float64
    hr_faces : (m, 3) int64
    tol : Tolerance
        ``tol.snap``: maximum plan distance from a drawn vertex to its HR vertex.

    Returns
    -------
    BorderLoops
        CCW loops of HR vertex indices joined by HR edges.

    Raises
    ------
    BorderError
        A vertex too far from the mesh, a border leaving the HR edges (rule in the module
        docstring), a self-intersecting loop, fewer than 3 vertices, an inner loop not inside
        the outer loop, two inner loops that touch or overlap.
    """
    verts = np.asarray(hr_vertices, np.float64)
    faces = np.asarray(hr_faces, np.int64)
    xy = verts[:, :2]
    edges = _EdgeGraph(verts, faces)
    corridor = tol.snap + edges.median_length
    tree = cKDTree(xy)
    inner_d = [d for d in drawn if d.role == "inner"]
    outer_d = [d for d in drawn if d.role == "outer"]
    if not inner_d:
        raise BorderError("no inner border given")
    if len(outer_d) > 1:
        raise BorderError(f"{len(outer_d)} outer borders given; at most one is allowed")
    inner = [_snap_one(d, xy, verts[:, 2], tree, edges, corridor, tol) for d in inner_d]
    if not outer_d or outer_d[0].auto:
        outer = auto_outer_loop(faces, verts)
        osrc = "outer border (auto)"
    else:
        outer = _snap_one(outer_d[0], xy, verts[:, 2], tree, edges, corridor, tol)
        osrc = outer_d[0].source
    p_out = loop_polygon(outer, verts)
    outer_set = set(outer.tolist())
    polys = [loop_polygon(lp, verts) for lp in inner]
    for i, (lp, p) in enumerate(zip(inner, polys)):
        src = inner_d[i].source
        if not p_out.contains(p) or outer_set.intersection(lp.tolist()):
            raise BorderError(
                f"{src}: inner border {i} is not inside the outer border ({osrc})",
                hint="an inner border must lie strictly inside the outer one, without touching it",
            )
    for i in range(len(inner)):
        for j in range(i + 1, len(inner)):
            if polys[i].intersects(polys[j]) or np.intersect1d(inner[i], inner[j]).size:
                raise BorderError(
                    f"inner borders {i} ({inner_d[i].source}) and {j} ({inner_d[j].source}) touch or overlap",
                    hint="merge them into one inner border or move them apart",
                )
    return BorderLoops(inner=inner, outer=outer)
