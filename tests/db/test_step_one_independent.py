"""Step 1 against an independent classification of the same mesh, computed here in numpy/scipy.

Step 1 flood-fills the object in SQL, classifies the rest by plan position and takes the collar
vertices as the complement of what the other faces hold alone (sql/zone_c.sql, sql/delta_z.sql).
Here the same zones come from scipy's connected components over the face adjacency with the
border edges cut, on a collar with two holes (two objects), debris floating over the ring, a loose
fragment under one object, debris beyond the outer border and a vertex no face uses: the zone C
faces, the object faces, the collar vertex set and every z_low (barycentric on the LR faces, to
the millimetre and far below) must be the same.
"""

from __future__ import annotations

import numpy as np
import psycopg
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Point, Polygon

from collar.mesh import TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson


def _patch(x0: float, y0: float, z: float, base: int) -> tuple[np.ndarray, np.ndarray]:
    """A 2 x 2 grid of 0.5 m cells from (x0, y0) at height z, counter-clockwise, ids from ``base``."""
    xs, ys = np.meshgrid(x0 + np.array([0.0, 0.5, 1.0]), y0 + np.array([0.0, 0.5, 1.0]))
    v = np.column_stack([xs.ravel(), ys.ravel(), np.full(9, z)])
    a = np.array([0, 1, 3, 4])
    f = np.vstack([np.column_stack([a, a + 1, a + 4]), np.column_stack([a, a + 4, a + 3])])
    return v, f + base


def _mesh(case: synthetic.SyntheticCase) -> TriMesh:
    xyz, faces = case.hr_xyz, case.hr_faces
    for x0, y0, z in ((9.0, 4.0, 150.0),   # debris over the ring: collar data by plan position
                      (4.5, 4.5, 50.0),    # a loose fragment under the first object: neither zone
                      (22.0, 5.0, 1.0)):   # debris beyond the outer border: far HR
        v, f = _patch(x0, y0, z, len(xyz))
        xyz, faces = np.vstack([xyz, v]), np.vstack([faces, f])
    xyz = np.vstack([xyz, [[10.3, 8.7, 1.0]]])  # used by no face (inside the ring)
    return TriMesh(xyz, faces)


def _expected_zones(hr: TriMesh, loops: dict[str, list[list[int]]]) -> tuple[np.ndarray, np.ndarray]:
    """(object, collar) face masks: components of the faces across non-border, two-face edges; the
    object is every component holding a face on the inner side of an inner border edge; the
    collar every other face with its centroid inside the outer border and outside the inner ones."""
    f = hr.faces.astype(np.int64)
    n = len(hr.vertices)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    face = np.tile(np.arange(len(f)), 3)
    border = {(min(a, b), max(a, b)): role for role, ls in loops.items() for lp in ls for a, b in zip(lp, lp[1:] + lp[:1])}
    bkeys = np.array([a * n + b for a, b in border], dtype=np.int64)
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    joins = (cnt[inv] == 2) & ~np.isin(key, bkeys)
    order = np.argsort(key[joins], kind="stable")
    k, fc = key[joins][order], face[joins][order]
    same = k[1:] == k[:-1]
    g = coo_matrix((np.ones(int(same.sum())), (fc[:-1][same], fc[1:][same])), shape=(len(f), len(f)))
    _, label = connected_components(g, directed=False)
    xy = hr.vertices[:, :2]
    # seeds: the face left of a counter-clockwise inner border edge u -> v
    seeds = set()
    for lp in loops["inner"]:
        for u, v in zip(lp, lp[1:] + lp[:1]):
            for fi in np.flatnonzero(np.isin(f, [u, v]).sum(axis=1) == 2):
                w = [c for c in f[fi] if c not in (u, v)][0]
                d = xy[v] - xy[u]
                if d[0] * (xy[w, 1] - xy[u, 1]) - d[1] * (xy[w, 0] - xy[u, 0]) >= 0:
                    seeds.add(label[fi])
    obj = np.isin(label, sorted(seeds))
    outer = Polygon(xy[loops["outer"][0]])
    inners = [Polygon(xy[lp]) for lp in loops["inner"]]
    cen = xy[f].mean(axis=1)
    in_ring = np.array([outer.contains(Point(c)) and not any(p.contains(Point(c)) for p in inners) for c in cen])
    return obj, in_ring & ~obj


def _z_low(lr: TriMesh, pts: np.ndarray) -> np.ndarray:
    """The LR surface under each point: barycentric on the first LR face containing it in plan."""
    z = np.full(len(pts), np.nan)
    a, b, c = (lr.vertices[lr.faces[:, i]] for i in range(3))
    for i, (x, y) in enumerate(pts[:, :2]):
        d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
        l1 = ((b[:, 1] - c[:, 1]) * (x - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y - c[:, 1])) / d
        l2 = ((c[:, 1] - a[:, 1]) * (x - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y - c[:, 1])) / d
        inside = np.flatnonzero((l1 >= -1e-9) & (l2 >= -1e-9) & (1 - l1 - l2 >= -1e-9))
        j = inside[0]
        z[i] = l1[j] * a[j, 2] + l2[j] * b[j, 2] + (1 - l1[j] - l2[j]) * c[j, 2]
    return z


def test_step_one_matches_connected_components_on_a_collar_with_holes_and_islands(db: psycopg.Connection) -> None:
    case = synthetic.two_inner_case()
    hr, lr = _mesh(case), TriMesh(case.lr_xyz, case.lr_faces)
    load_case(db, hr, lr, rings_geojson(case.outer_xy, case.inner_xy), srid=0, name="case")
    run_id = db.execute("SELECT model.build_transition(hr_model => 'case_hr', lr_model => 'case_lr')").fetchone()[0]
    counts = db.execute("SELECT model.run_step_one(%s)", (run_id,)).fetchone()[0]
    loops: dict[str, list[list[int]]] = {"inner": [], "outer": []}
    for role, ids in db.execute("SELECT b.role, b.vertex_ids FROM hr_model.borders b JOIN hr_model.models m USING (model_id) "
                                "WHERE m.name = 'case_hr' AND b.border_set = 'default' ORDER BY b.role, b.ordinal").fetchall():
        loops[role].append(list(ids))
    obj, collar = _expected_zones(hr, loops)
    assert obj.sum() > 0 and collar.sum() > 0

    rows = db.execute("SELECT zone, face_id FROM model.run_hr_faces WHERE run_id = %s", (run_id,)).fetchall()
    got = {z: sorted(f for zz, f in rows if zz == z) for z in ("A", "C")}
    assert got["A"] == np.flatnonzero(obj).tolist()
    assert got["C"] == np.flatnonzero(collar).tolist()
    n_f = len(case.hr_faces)
    assert set(range(n_f, n_f + 8)) <= set(got["C"])  # the debris over the ring
    assert not set(range(n_f + 8, n_f + 24)) & set(got["A"] + got["C"])  # the fragment and the far debris

    verts = np.unique(hr.faces[collar])
    assert len(hr.vertices) - 1 not in verts  # the unreferenced vertex
    pts = db.execute("SELECT vertex_id, z_low FROM model.run_hr_points WHERE run_id = %s ORDER BY vertex_id",
                     (run_id,)).fetchall()
    assert [v for v, _ in pts] == verts.tolist()
    assert counts["hr_collar_vertices"] == len(verts) and counts["hr_collar_faces"] == int(collar.sum())
    np.testing.assert_allclose([z for _, z in pts], _z_low(lr, hr.vertices[verts]), rtol=0, atol=1e-9)
