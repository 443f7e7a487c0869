"""model.build_transition and step 1 (model.run_step_one) on real PostGIS: the happy path, and
every input error they raise.

build_transition validates and queues; step 1 runs under the worker's claim. Each error test
runs both in one transaction (as a user checking a run by hand would), checks the SQLSTATE, that
DETAIL and HINT are there, and that the failed call left nothing behind (no model.runs row, no
step-1 rows), and the Python wrappers (:func:`collar.db.runs.build_transition`,
:func:`collar.db.runs.step_one`) map the error onto the CollarError hierarchy.
"""

from __future__ import annotations

import numpy as np
import psycopg
import pytest

from collar.db import runs
from collar.errors import CollarError, InputError, ModelNotFoundError
from collar.mesh import TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson

STEP_ONE_TABLES = ("model.runs", "model.run_hr_faces", "model.run_hr_points", "model.run_lr_faces", "model.run_lr_points")

R_IN, R_OUT = 3.0, 6.0


def small_case(**kw: object) -> synthetic.SyntheticCase:
    """A small annulus (object disc r < 3, collar 3..6): step 1 in well under a second."""
    return synthetic.annulus_case(r_in=R_IN, r_out=R_OUT, h=0.5, lr_spacing=2.0, **kw)


def meshes(case: synthetic.SyntheticCase) -> tuple[TriMesh, TriMesh, dict]:
    return (TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
            rings_geojson(case.outer_xy, case.inner_xy))


def load_small(db: psycopg.Connection, *, srid: int = 0, name: str = "case") -> synthetic.SyntheticCase:
    case = small_case()
    load_case(db, *meshes(case), srid=srid, name=name)
    return case


def leftovers(db: psycopg.Connection) -> dict[str, int]:
    return {t: db.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in STEP_ONE_TABLES}


def assert_nothing_left(db: psycopg.Connection) -> None:
    assert leftovers(db) == dict.fromkeys(STEP_ONE_TABLES, 0)


def call_build(db: psycopg.Connection, sql_args: str = "hr_model => 'case_hr', lr_model => 'case_lr'",
               params: tuple = ()) -> int:
    """Queue a run and do its step 1, in the caller's transaction."""
    run_id = db.execute(f"SELECT model.build_transition({sql_args})", params).fetchone()[0]
    db.execute("SELECT model.run_step_one(%s)", (run_id,))
    return run_id


def expect_sql_error(db: psycopg.Connection, sqlstate: str, sql_args: str = "hr_model => 'case_hr', lr_model => 'case_lr'",
                     params: tuple = (), match: str | None = None) -> psycopg.Error:
    """Call build_transition, expect ``sqlstate`` with DETAIL and HINT, roll back, check nothing is left."""
    with pytest.raises(psycopg.Error) as info:
        call_build(db, sql_args, params)
    db.rollback()
    diag = info.value.diag
    assert diag.sqlstate == sqlstate, f"expected {sqlstate}, got {diag.sqlstate}: {diag.message_primary}"
    assert diag.message_detail, f"{sqlstate} without DETAIL: {diag.message_primary}"
    assert diag.message_hint, f"{sqlstate} without HINT: {diag.message_primary}"
    if match:
        assert match in diag.message_primary, diag.message_primary
    assert_nothing_left(db)
    return info.value


def hr_model_id(db: psycopg.Connection, name: str = "case_hr") -> int:
    return db.execute("SELECT model_id FROM hr_model.models WHERE name = %s", (name,)).fetchone()[0]


def border_ids(db: psycopg.Connection, role: str, name: str = "case_hr") -> list[int]:
    return db.execute("SELECT vertex_ids FROM hr_model.borders WHERE model_id = %s AND role = %s AND border_set = 'default'",
                      (hr_model_id(db, name), role)).fetchone()[0]


def insert_border(db: psycopg.Connection, role: str, vertex_ids: list[int], *, name: str = "case_hr",
                  border_set: str = "default", ordinal: int = 0) -> None:
    """A border row written directly (as a QGIS user editing hr_model.borders would)."""
    mid = hr_model_id(db, name)
    db.execute(
        "INSERT INTO hr_model.borders (model_id, border_set, role, ordinal, vertex_ids, geom) "
        "SELECT %(m)s, %(s)s, %(r)s, %(o)s, %(ids)s, ST_MakeLine(array_agg(p.geom ORDER BY o.i)) "
        "  FROM unnest(%(ids)s::int[] || %(first)s) WITH ORDINALITY AS o(vid, i) "
        "  JOIN hr_model.points p ON p.model_id = %(m)s AND p.vertex_id = o.vid",
        {"m": mid, "s": border_set, "r": role, "o": ordinal, "ids": vertex_ids, "first": vertex_ids[0]})
    db.commit()


def replace_border(db: psycopg.Connection, role: str, vertex_ids: list[int]) -> None:
    db.execute("DELETE FROM hr_model.borders WHERE model_id = %s AND role = %s", (hr_model_id(db), role))
    insert_border(db, role, vertex_ids)


# -- the happy path ----------------------------------------------------------------------
def test_build_transition_queues_and_step_one_selects(db: psycopg.Connection) -> None:
    load_small(db, srid=25832)
    run_id = runs.build_transition(db, "case_hr", "case_lr", weight="linear", eps_strategy="value", eps_max=0.05)
    # queueing does no step 1: nothing selected yet
    queued = db.execute("SELECT status, step, counts, progress FROM model.runs WHERE run_id = %s", (run_id,)).fetchone()
    assert queued == ("queued", "queued", {}, 0.0)
    assert leftovers(db)["model.run_hr_faces"] == 0
    claimed = runs.claim(db, "w", run_id)
    assert claimed is not None
    assert runs.step_one(db, claimed).lr_version == 1
    db.commit()
    row = db.execute("SELECT status, step, progress, srid, params, counts, worker, attempts FROM model.runs WHERE run_id = %s",
                     (run_id,)).fetchone()
    status, step, progress, srid, params, counts, worker, attempts = row
    assert (status, step, worker, attempts, srid) == ("running", "selected", "w", 1, 25832)
    assert progress == pytest.approx(0.1)
    assert params == {"weight": "linear", "eps_strategy": "value", "eps_max": 0.05, "sigma_h": None, "density_floor": False}
    # a second step 1 (a requeued run) starts from a clean selection
    again = db.execute("SELECT model.run_step_one(%s)", (run_id,)).fetchone()[0]
    db.commit()
    assert again == {k: counts[k] for k in again}
    for k in ("hr_collar_faces", "hr_object_faces", "hr_collar_vertices", "lr_imported_faces", "lr_imported_vertices",
              "lr_vertices_in_zone_c"):
        assert counts[k] > 0, k
    # the counts say what the step-1 tables hold
    def n(q):
        return db.execute(q, (run_id,)).fetchone()[0]
    assert counts["hr_collar_faces"] == n("SELECT count(*) FROM model.run_hr_faces WHERE run_id = %s AND zone = 'C'")
    assert counts["hr_object_faces"] == n("SELECT count(*) FROM model.run_hr_faces WHERE run_id = %s AND zone = 'A'")
    # every collar vertex got z_low, every LR vertex in zone C got z_high
    assert n("SELECT count(*) FROM model.run_hr_points WHERE run_id = %s AND z_low IS NULL") == 0
    assert n("SELECT count(*) FROM model.run_lr_points WHERE run_id = %s AND in_zone_c AND z_high IS NULL") == 0
    # the outer border is the HR boundary: every HR face is in the collar or in the object
    case = small_case()
    assert counts["hr_collar_faces"] + counts["hr_object_faces"] == len(case.hr_faces)
    assert counts["hr_collar_faces"] == len(case.hr_collar_faces)


def test_zone_c_is_the_annulus_in_the_model_srid(db: psycopg.Connection) -> None:
    load_small(db, srid=25832)
    srid, n_holes, area = db.execute(
        "SELECT ST_SRID(g), ST_NumInteriorRings(g), ST_Area(g) FROM model.zone_c('case_hr') g").fetchone()
    assert (srid, n_holes) == (25832, 1)
    assert area == pytest.approx(np.pi * (R_OUT**2 - R_IN**2), rel=0.03)


def test_each_call_is_a_separate_run(db: psycopg.Connection) -> None:
    load_small(db)
    a = runs.build_transition(db, "case_hr", "case_lr")
    b = runs.build_transition(db, "case_hr", "case_lr")
    assert b > a
    for r in (a, b):
        db.execute("SELECT model.run_step_one(%s)", (r,))
    counts = db.execute("SELECT run_id, count(*) FROM model.run_hr_faces GROUP BY run_id ORDER BY run_id").fetchall()
    assert [r for r, _ in counts] == [a, b] and counts[0][1] == counts[1][1]


# -- CL010 / CL011 -----------------------------------------------------------------------
@pytest.mark.parametrize("args, kind", [("hr_model => 'nope', lr_model => 'case_lr'", "HR"),
                                        ("hr_model => 'case_hr', lr_model => 'nope'", "LR")])
def test_unknown_model_is_cl010(db: psycopg.Connection, args: str, kind: str) -> None:
    load_small(db)
    err = expect_sql_error(db, "CL010", args, match=f'{kind} model "nope" not found')
    assert "collar load" in err.diag.message_hint


def test_different_srids_are_cl011(db: psycopg.Connection) -> None:
    case = small_case()
    hr, lr, borders = meshes(case)
    load_case(db, hr, lr, borders, srid=25832)
    from collar.db.meshes import load_mesh

    load_mesh(db, "lr", lr, "case_lr", srid=25833, replace=True)
    err = expect_sql_error(db, "CL011")
    assert "25832" in err.diag.message_primary and "25833" in err.diag.message_primary


# -- CL020 / CL021: borders --------------------------------------------------------------
def test_no_outer_border_is_cl020(db: psycopg.Connection) -> None:
    load_small(db)
    db.execute("DELETE FROM hr_model.borders WHERE role = 'outer'")
    db.commit()
    expect_sql_error(db, "CL020", match="no outer border")


def test_no_inner_border_is_cl020(db: psycopg.Connection) -> None:
    load_small(db)
    db.execute("DELETE FROM hr_model.borders WHERE role = 'inner'")
    db.commit()
    expect_sql_error(db, "CL020", match="no inner border")


def test_no_borders_at_all_is_cl020(db: psycopg.Connection) -> None:
    """An HR model without any border row: the user forgot `collar borders load`."""
    load_small(db)
    db.execute("DELETE FROM hr_model.borders")
    db.commit()
    expect_sql_error(db, "CL020")


def test_unknown_border_set_is_cl020(db: psycopg.Connection) -> None:
    load_small(db)
    expect_sql_error(db, "CL020", "hr_model => 'case_hr', lr_model => 'case_lr', border_set => 'typo'")


def test_two_outer_borders_are_cl020(db: psycopg.Connection) -> None:
    """hr_model.borders allows a second outer row (ordinal 1); a border set has one outer border
    (docs/design.md §2) and the worker refuses two, so build_transition must refuse them up front."""
    load_small(db)
    ids = border_ids(db, "outer")
    insert_border(db, "outer", ids[::2], ordinal=1)
    expect_sql_error(db, "CL020")


def test_inner_border_with_a_gap_is_cl021(db: psycopg.Connection) -> None:
    """Half of the inner loop only: its closing edge is a chord through the object, not an HR edge,
    so the object and the collar are connected through the missing half."""
    load_small(db)
    ids = border_ids(db, "inner")
    replace_border(db, "inner", ids[: len(ids) // 2])
    err = expect_sql_error(db, "CL021", match="do not separate")
    assert "reachable both" in err.diag.message_detail


def test_clockwise_inner_border_is_cl021(db: psycopg.Connection) -> None:
    load_small(db)
    replace_border(db, "inner", border_ids(db, "inner")[::-1])
    expect_sql_error(db, "CL021")


# -- CL030: coverage ---------------------------------------------------------------------
def _grid_tin(x0: float, x1: float, step: float, z: float = 100.0) -> TriMesh:
    xs = np.arange(x0, x1 + 1e-9, step)
    gx, gy = np.meshgrid(xs, xs)
    n = len(xs)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    v = np.column_stack([gx.ravel(), gy.ravel(), np.full(n * n, z)])
    return TriMesh(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


def test_lr_smaller_than_the_collar_is_cl030(db: psycopg.Connection) -> None:
    case = small_case()
    hr, _, borders = meshes(case)
    load_case(db, hr, _grid_tin(-4.0, 4.0, 1.0), borders)  # the collar reaches r = 6
    err = expect_sql_error(db, "CL030", match="HR collar vertices have no LR face below them")
    assert "first uncovered vertex at" in err.diag.message_detail


def _faces_over(xyz: np.ndarray, faces: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Mask of the faces whose plan triangle contains point p (boundary included)."""
    a, b, c = (xyz[faces[:, i], :2] for i in range(3))
    def cross(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return (v[:, 0] - u[:, 0]) * (w[1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (w[0] - u[:, 0])
    s1, s2, s3 = cross(a, b, p), cross(b, c, p), cross(c, a, p)
    return ((s1 >= -1e-9) & (s2 >= -1e-9) & (s3 >= -1e-9)) | ((s1 <= 1e-9) & (s2 <= 1e-9) & (s3 <= 1e-9))


def test_hole_in_the_hr_collar_over_an_lr_vertex_is_cl030(db: psycopg.Connection) -> None:
    case = small_case()
    r = np.hypot(case.lr_xyz[:, 0], case.lr_xyz[:, 1])
    lr_vertex = case.lr_xyz[np.flatnonzero((r > R_IN + 1) & (r < R_OUT - 1))[0]]
    hole = _faces_over(case.hr_xyz, case.hr_faces, lr_vertex[:2])
    assert 1 <= hole.sum() <= 6
    hr = TriMesh(case.hr_xyz, case.hr_faces[~hole])
    # the outer border is drawn (not auto: the mesh now has two boundary loops)
    load_case(db, hr, TriMesh(case.lr_xyz, case.lr_faces), rings_geojson(case.outer_xy, case.inner_xy))
    err = expect_sql_error(db, "CL030", match="LR vertices inside zone C have no HR collar face above them")
    assert "hole" in err.diag.message_detail
    x, y = lr_vertex[:2]
    assert f"({x}, {y})" in err.diag.message_detail


# -- CL031: the collar is not 2.5D -------------------------------------------------------
def _collar_face_near(case: synthetic.SyntheticCase, radius: float) -> int:
    cen = case.hr_xyz[case.hr_faces].mean(axis=1)
    return int(np.argmin(np.abs(np.hypot(cen[:, 0], cen[:, 1]) - radius)))


def test_flipped_collar_face_is_cl031(db: psycopg.Connection) -> None:
    case = small_case()
    faces = case.hr_faces.copy()
    f = _collar_face_near(case, (R_IN + R_OUT) / 2)
    faces[f] = faces[f, [0, 2, 1]]
    load_case(db, TriMesh(case.hr_xyz, faces), TriMesh(case.lr_xyz, case.lr_faces), rings_geojson(case.outer_xy, case.inner_xy))
    err = expect_sql_error(db, "CL031", match="1 collar faces are folded")
    assert "First near POINT" in err.diag.message_detail


def test_collar_vertex_folded_over_its_neighbour_is_cl031(db: psycopg.Connection) -> None:
    case = small_case()
    xyz = case.hr_xyz.copy()
    n_ring = len(case.outer_xy) + sum(len(r) for r in case.inner_xy)  # ring vertices come first
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    v = n_ring + int(np.argmin(np.abs(r[n_ring:] - (R_IN + R_OUT) / 2)))
    # a neighbour of v that is not on a border; move v to the far side of it
    nbrs = np.unique(case.hr_faces[(case.hr_faces == v).any(axis=1)])
    u = next(int(w) for w in nbrs if w != v and w >= n_ring)
    xyz[v, :2] = 2 * xyz[u, :2] - xyz[v, :2]
    hr = TriMesh(xyz, case.hr_faces)
    a, b, c = (xyz[case.hr_faces[:, i], :2] for i in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    assert (area < 0).any(), "the fold must turn some face over (test set-up)"
    load_case(db, hr, TriMesh(case.lr_xyz, case.lr_faces), rings_geojson(case.outer_xy, case.inner_xy))
    expect_sql_error(db, "CL031", match="not 2.5D")


# -- 22023: parameters -------------------------------------------------------------------
@pytest.mark.parametrize("weight", ["cubic", "power:", "power:-1", "power:abc", "Spline", "power:0", "power:0.0"])
def test_bad_weight_is_22023(db: psycopg.Connection, weight: str) -> None:
    load_small(db)
    expect_sql_error(db, "22023", "hr_model => 'case_hr', lr_model => 'case_lr', weight => %s", (weight,))


@pytest.mark.parametrize("args", [
    "eps_strategy => 'fast'",
    "eps_strategy => 'sigma-h'",
    "eps_strategy => 'value'",
    "eps_strategy => 'value', eps_max => -0.1",
    "eps_strategy => 'sigma-h', sigma_h => -0.15",
    "eps_strategy => 'value', eps_max => 'NaN'",
    "eps_strategy => 'value', eps_max => 'Infinity'",
    "eps_strategy => 'sigma-h', sigma_h => 'NaN'",
])
def test_bad_eps_parameters_are_22023(db: psycopg.Connection, args: str) -> None:
    load_small(db)
    expect_sql_error(db, "22023", f"hr_model => 'case_hr', lr_model => 'case_lr', {args}")


@pytest.mark.parametrize("weight", ["spline", "linear", "power:2", "power:0.5", "power:.5"])
def test_good_weights_are_accepted(db: psycopg.Connection, weight: str) -> None:
    load_small(db)
    assert call_build(db, "hr_model => 'case_hr', lr_model => 'case_lr', weight => %s", (weight,)) > 0


# -- the Python wrapper ------------------------------------------------------------------
def test_python_wrapper_maps_cl010_to_model_not_found_with_hint(db: psycopg.Connection) -> None:
    load_small(db)
    with pytest.raises(ModelNotFoundError) as info:
        runs.build_transition(db, "nope", "case_lr")
    err = info.value
    assert err.sqlstate == "CL010"
    assert 'HR model "nope" not found' in err.message and "No row in hr_model.models" in err.message  # DETAIL kept
    assert err.hint and "collar load hr" in err.hint
    assert "hint:" in err.one_line()
    # the wrapper rolled back: the connection is usable and nothing was left
    assert_nothing_left(db)


@pytest.mark.parametrize("prepare, kwargs, sqlstate", [
    ("srid", {}, "CL011"),
    ("no_outer", {}, "CL020"),
    ("gap", {}, "CL021"),
    (None, {"weight": "cubic"}, "22023"),
    (None, {"eps_strategy": "sigma-h"}, "22023"),
])
def test_python_wrapper_raises_input_errors_with_hint(db: psycopg.Connection, prepare: str | None, kwargs: dict,
                                                      sqlstate: str) -> None:
    case = load_small(db, srid=25832)
    if prepare == "srid":
        from collar.db.meshes import load_mesh

        load_mesh(db, "lr", TriMesh(case.lr_xyz, case.lr_faces), "case_lr", srid=25833, replace=True)
    elif prepare == "no_outer":
        db.execute("DELETE FROM hr_model.borders WHERE role = 'outer'")
        db.commit()
    elif prepare == "gap":
        ids = border_ids(db, "inner")
        replace_border(db, "inner", ids[: len(ids) // 2])
    with pytest.raises(CollarError) as info:
        run_id = runs.build_transition(db, "case_hr", "case_lr", **kwargs)
        # step-1 errors come from the claim (the run then fails with this error and its SQLSTATE)
        run = runs.claim(db, "w", run_id)
        assert run is not None
        runs.step_one(db, run)
    db.rollback()
    db.execute("DELETE FROM model.runs")
    db.commit()
    err = info.value
    assert isinstance(err, InputError), type(err)
    assert err.exit_code == 2
    assert err.sqlstate == sqlstate
    assert err.hint
    assert "\n" not in err.one_line()
    assert_nothing_left(db)


# -- the vertical projections, against numpy ----------------------------------------------
def lr_height_below(lr_xyz: np.ndarray, lr_faces: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The LR surface's height under each point, by brute force over all LR faces (relative to
    each face's third corner, as in model._tri_z; NaN where no face contains the point)."""
    a, b, c = (lr_xyz[lr_faces[:, i]] for i in range(3))
    out = np.full(len(xy), np.nan)
    for k, (x, y) in enumerate(xy):
        d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
        l1 = ((b[:, 1] - c[:, 1]) * (x - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y - c[:, 1])) / d
        l2 = ((c[:, 1] - a[:, 1]) * (x - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y - c[:, 1])) / d
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (1 - l1 - l2 >= -1e-9)
        if inside.any():
            j = np.flatnonzero(inside)[0]
            out[k] = c[j, 2] + l1[j] * (a[j, 2] - c[j, 2]) + l2[j] * (b[j, 2] - c[j, 2])
    return out


def grid_mesh(x0: float, y0: float, n: int, step: float, z: object) -> TriMesh:
    """A square grid of n x n cells, each split along its a-c diagonal (counter-clockwise)."""
    xs = x0 + step * np.arange(n + 1)
    gx, gy = np.meshgrid(xs, y0 + step * np.arange(n + 1))
    xyz = np.column_stack([gx.ravel(), gy.ravel(), z(gx.ravel() - x0, gy.ravel() - y0)])  # type: ignore[operator]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return TriMesh(xyz, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


def square_ring(x0: float, y0: float, side: float, step: float) -> list[tuple[float, float]]:
    """The counter-clockwise ring of grid vertices around a square (every vertex listed)."""
    k = int(round(side / step))
    t = [i * step for i in range(k)]
    return ([(x0 + u, y0) for u in t] + [(x0 + side, y0 + u) for u in t]
            + [(x0 + side - u, y0 + side) for u in t] + [(x0, y0 + side - u) for u in t])


def lr_terrain(ox: float, oy: float, mixed: bool) -> TriMesh:
    """The LR grid of the z_low test; ``mixed``: its right half is two huge triangles instead (a
    TIN with faces of very different sizes; the T-junctions on x = 0 do not matter to a lookup)."""
    def z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return 100.0 + 0.3 * x - 0.2 * y + np.sin(x * y)
    if not mixed:
        return grid_mesh(ox - 8.0, oy - 8.0, 8, 2.0, z)
    left = grid_mesh(ox - 8.0, oy - 8.0, 16, 1.0, z)
    keep = left.vertices[left.faces].max(axis=1)[:, 0] <= ox + 1e-9
    corners = np.array([[ox, oy - 8.0], [ox + 8.0, oy - 8.0], [ox + 8.0, oy + 8.0], [ox, oy + 8.0]])
    big = np.column_stack([corners, z(corners[:, 0] - ox + 8.0, corners[:, 1] - oy + 8.0)])
    n = left.n_vertices
    faces = np.concatenate([left.faces[keep], [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
    return TriMesh(np.concatenate([left.vertices, big]), faces)


@pytest.mark.parametrize("offset, mixed", [((0.0, 0.0), False), ((5_000_000.0, 5_800_000.0), False),
                                           ((5_000_000.0, 5_800_000.0), True)], ids=["local", "x=5e6", "mixed-sizes"])
def test_z_low_is_the_lr_surface_below_each_collar_vertex(db: psycopg.Connection, offset: tuple[float, float],
                                                         mixed: bool) -> None:
    """Step 1's plan-grid lookup gives every collar vertex the LR height under it, to 1e-6 m even at
    x = 5,000,000. The HR grid is aligned with the LR grid, so many collar vertices sit exactly on
    LR vertices, edges and diagonals, and on the lookup's cell lines (the LR spacing is its cell).
    With faces of very different sizes the huge ones stay out of the grid and the vertices under
    them are found through the index."""
    ox, oy = offset
    lr = lr_terrain(ox, oy, mixed)
    hr = grid_mesh(ox - 6.0, oy - 6.0, 24, 0.5, lambda x, y: 101.0 + 0.1 * np.cos(x + 2 * y))
    borders = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": role},
         "geometry": {"type": "LineString", "coordinates": [list(p) for p in ring + ring[:1]]}}
        for role, ring in (("outer", square_ring(ox - 6.0, oy - 6.0, 12.0, 0.5)),
                           ("inner", square_ring(ox - 2.0, oy - 2.0, 4.0, 0.5)))]}
    load_case(db, hr, lr, borders, srid=25832)
    run_id = call_build(db)
    rows = np.array(db.execute("SELECT p.x, p.y, h.z_low FROM model.run_hr_points h JOIN hr_model.points p "
                               "ON p.model_id = %s AND p.vertex_id = h.vertex_id WHERE h.run_id = %s ORDER BY h.vertex_id",
                               (hr_model_id(db), run_id)).fetchall(), dtype=np.float64)
    db.rollback()
    # every vertex but the 7 x 7 - 1 strictly inside the inner square is a collar vertex
    assert len(rows) == 25 * 25 - 7 * 7
    on_lr_lines = np.isin(rows[:, 0], lr.vertices[:, 0]) | np.isin(rows[:, 1], lr.vertices[:, 1])
    assert on_lr_lines.sum() > 100
    expected = lr_height_below(lr.vertices, lr.faces, rows[:, :2])
    assert not np.isnan(expected).any()
    np.testing.assert_allclose(rows[:, 2], expected, rtol=0, atol=1e-6)


def test_step_one_reports_its_progress_while_it_runs(db: psycopg.Connection) -> None:
    """The fractions of step 1 arrive through runs.step_one's callback as the SQL reaches them
    (notices: an UPDATE of the run row inside the step's transaction would be invisible), rising
    from 0 to 1; psql users see them as NOTICE lines."""
    load_small(db)
    run_id = runs.build_transition(db, "case_hr", "case_lr")
    claimed = runs.claim(db, "w", run_id)
    assert claimed is not None
    seen: list[float] = []
    runs.step_one(db, claimed, progress=seen.append)
    db.commit()
    assert seen[0] == 0.0 and seen[-1] == 1.0
    assert len(set(seen)) >= 5, seen
    assert seen == sorted(seen), seen
    # a failing callback does not break step 1
    runs.step_one(db, claimed, progress=lambda f: 1 / 0)
    db.commit()
