"""Step 1 zone C against HR islands: connected components of HR faces apart from the collar.

Zone C is the HR faces inside the outer border in plan and outside the inner borders (the paper's
annular domain A, §3.3 step 1). An island of scan debris outside the outer border is far HR and
never enters a run, also when the outer border is the HR mesh's own boundary (then no face lies on
its outside for step 1 to notice: the island used to be taken as collar, and its faces, turning
against the collar's, failed the run as CL031). An island inside the ring is collar data by plan
position and meets the collar's 2.5D check; one straddling the outer border cannot be cut along
mesh edges and is refused as CL033.
"""

from __future__ import annotations

import numpy as np
import psycopg
import pytest

from collar.mesh import TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson

R_IN, R_OUT = 3.0, 6.0
GEOREF = (5_000_000.0, 5_800_000.0)


def island(mesh: TriMesh, x0: float, y0: float, z: float, *, clockwise: bool = False) -> TriMesh:
    """``mesh`` plus a 2 x 2 grid of 0.5 m cells from (x0, y0), sharing no vertex with it.

    Its faces turn counter-clockwise in plan unless ``clockwise`` (scan debris has no reason to
    face the way the collar does)."""
    xs, ys = np.meshgrid(x0 + np.array([0.0, 0.5, 1.0]), y0 + np.array([0.0, 0.5, 1.0]))
    v = np.column_stack([xs.ravel(), ys.ravel(), np.full(9, z)])
    a = np.array([0, 1, 3, 4])
    f = np.vstack([np.column_stack([a, a + 1, a + 4]), np.column_stack([a, a + 4, a + 3])])
    if clockwise:
        f = f[:, ::-1]
    return TriMesh(np.vstack([mesh.vertices, v]), np.vstack([mesh.faces, f + len(mesh.vertices)]))


def _case(offset: tuple[float, float]) -> synthetic.SyntheticCase:
    # the outer border of the annulus case is the HR mesh's boundary (circle r = 6)
    return synthetic.annulus_case(r_in=R_IN, r_out=R_OUT, h=0.5, lr_spacing=2.0, offset=offset)


def _step_one(db: psycopg.Connection, case: synthetic.SyntheticCase, hr: TriMesh) -> int:
    load_case(db, hr, TriMesh(case.lr_xyz, case.lr_faces), rings_geojson(case.outer_xy, case.inner_xy),
              srid=0, name="case")
    run_id = db.execute("SELECT model.build_transition(hr_model => 'case_hr', lr_model => 'case_lr')").fetchone()[0]
    db.execute("SELECT model.run_step_one(%s)", (run_id,))
    return run_id


def _zones(db: psycopg.Connection, run_id: int) -> dict[str, set[int]]:
    rows = db.execute("SELECT zone, face_id FROM model.run_hr_faces WHERE run_id = %s", (run_id,)).fetchall()
    return {z: {f for zz, f in rows if zz == z} for z in ("A", "C")}


@pytest.mark.parametrize("offset", [(0.0, 0.0), GEOREF], ids=["local", "georeferenced"])
@pytest.mark.parametrize("clockwise", [False, True], ids=["same-turn", "against-turn"])
def test_island_outside_an_outer_border_on_the_hr_boundary_is_far_hr(db: psycopg.Connection,
                                                                     offset: tuple[float, float],
                                                                     clockwise: bool) -> None:
    case = _case(offset)
    clean = TriMesh(case.hr_xyz, case.hr_faces)
    expected = _zones(db, _step_one(db, case, clean))
    db.rollback()
    x0, y0 = offset[0] + 20.0, offset[1]  # 14 m outside the outer border
    hr = island(clean, x0, y0, 101.0, clockwise=clockwise)
    zones = _zones(db, _step_one(db, case, hr))
    assert zones == expected  # the same faces in each zone: none of the island's (ids >= len(clean.faces))
    assert max(zones["C"]) < len(clean.faces)
    db.rollback()


def test_island_inside_the_ring_is_collar_data(db: psycopg.Connection) -> None:
    """Debris floating over the collar, turning against it: in zone C by plan position, so the
    collar is not 2.5D there (CL031, located at the debris)."""
    case = _case((0.0, 0.0))
    hr = island(TriMesh(case.hr_xyz, case.hr_faces), 4.0, 0.0, 150.0, clockwise=True)
    with pytest.raises(psycopg.Error) as info:
        _step_one(db, case, hr)
    db.rollback()
    d = info.value.diag
    assert d.sqlstate == "CL031"
    assert d.message_primary.startswith("the HR collar is not 2.5D: 8 collar faces")
    x, y = (float(c) for c in d.message_detail.split("POINT(")[1].split(")")[0].split())
    assert 4.0 < x < 5.0 and 0.0 < y < 1.0


@pytest.mark.parametrize("offset", [(0.0, 0.0), GEOREF], ids=["local", "georeferenced"])
def test_island_straddling_the_outer_border_is_refused(db: psycopg.Connection, offset: tuple[float, float]) -> None:
    case = _case(offset)
    hr = island(TriMesh(case.hr_xyz, case.hr_faces), offset[0] + 5.5, offset[1] - 0.5, 150.0)
    with pytest.raises(psycopg.Error) as info:
        _step_one(db, case, hr)
    db.rollback()
    d = info.value.diag
    assert d.sqlstate == "CL033", d.message_primary
    assert d.message_primary.startswith("HR faces cross the outer border in plan:")
    assert "POINT(" in d.message_detail and d.message_hint
    x = float(d.message_detail.split("POINT(")[1].split()[0])
    assert abs(x - offset[0] - 6.0) < 1.0
    assert db.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0
