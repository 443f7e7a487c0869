"""Nothing destroyed by accident: replacing or dropping a model with runs needs cascade, never
while a run on it is queued or running; concurrent loads neither deadlock nor clobber."""

from __future__ import annotations

import threading

import numpy as np
import psycopg
import pytest

from collar.db import runs
from collar.db.meshes import load_mesh
from collar.errors import ModelBusyError, ModelExistsError
from collar.mesh import TriMesh
from collar.worker import run_worker
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson

SRID = 25832


def _case() -> tuple[TriMesh, TriMesh, dict]:
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    return (TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
            rings_geojson(case.outer_xy, case.inner_xy))


def _grid(n: int, offset: float = 0.0) -> TriMesh:
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.column_stack([xs.ravel() + offset, ys.ravel(), np.zeros(n * n)])
    f = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            f += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return TriMesh(v, np.array(f))


def _counts(db: psycopg.Connection) -> tuple[int, ...]:
    db.commit()
    row = db.execute("""SELECT (SELECT count(*) FROM model.runs), (SELECT count(*) FROM hr_model.models),
                               (SELECT count(*) FROM lr_model.models), (SELECT count(*) FROM hr_model.borders),
                               (SELECT count(*) FROM model.transition_faces)""").fetchone()
    db.commit()
    return tuple(row)


@pytest.fixture
def done_run(db: psycopg.Connection, dsn: str) -> int:
    hr, lr, borders = _case()
    load_case(db, hr, lr, borders, srid=SRID)
    run_id = runs.build_transition(db, "case_hr", "case_lr")
    assert run_worker(dsn, once=True) == 1
    return run_id


def test_replace_of_a_model_with_runs_is_refused_with_the_run_ids(db: psycopg.Connection, done_run: int) -> None:
    before = _counts(db)
    hr, lr, _ = _case()
    for kind, mesh in (("hr", hr), ("lr", lr)):
        with pytest.raises(ModelBusyError) as info:
            load_mesh(db, kind, mesh, f"case_{kind}", srid=SRID, replace=True)
        db.rollback()
        assert info.value.sqlstate == "CL012"  # type: ignore[attr-defined]
        assert f"run(s) with results: {done_run}" in info.value.message and "--cascade" in (info.value.hint or "")
    assert _counts(db) == before


def test_a_refused_replace_is_refused_before_any_row_is_copied(db: psycopg.Connection, done_run: int,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The load's copy comes after its checks: CL012 (and CL013) are raised before the COPY, not
    after minutes of it at the publication."""
    from collar.db import meshes

    def copied(*args: object, **kwargs: object) -> None:
        raise AssertionError("rows copied for a load that is refused")

    monkeypatch.setattr(meshes, "_copy_points", copied)
    hr, _, _ = _case()
    with pytest.raises(ModelBusyError) as info:
        load_mesh(db, "hr", hr, "case_hr", srid=SRID, replace=True)
    assert info.value.sqlstate == "CL012"  # type: ignore[attr-defined]


def test_drop_model_sql_refuses_then_cascades(db: psycopg.Connection, done_run: int) -> None:
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.drop_model('lr', 'case_lr')")
    assert info.value.diag.sqlstate == "CL012" and str(done_run) in info.value.diag.message_primary
    db.rollback()
    with pytest.raises(psycopg.Error) as info:  # and not around drop_model either: the foreign key says no
        db.execute("DELETE FROM lr_model.models WHERE name = 'case_lr'")
    assert info.value.diag.sqlstate == "23503"
    db.rollback()
    db.execute("SELECT model.drop_model('lr', 'case_lr', cascade => true)")
    db.commit()
    assert db.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0
    assert db.execute("SELECT to_regclass(%s)", (f"model.run_{done_run}_integrated",)).fetchone()[0] is None
    assert db.execute("SELECT count(*) FROM model.run_results").fetchone()[0] == 0


def test_replace_cascade_deletes_the_runs_and_loads_the_new_model(db: psycopg.Connection, done_run: int) -> None:
    hr, _, _ = _case()
    info = load_mesh(db, "hr", hr, "case_hr", srid=SRID, replace=True, cascade=True)
    assert info.n_faces == hr.n_faces
    assert db.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0
    assert db.execute("SELECT count(*) FROM model.transition_faces").fetchone()[0] == 0


@pytest.mark.parametrize("status", ["queued", "running"])
def test_never_while_a_run_is_queued_or_running_even_with_cascade(db: psycopg.Connection, status: str) -> None:
    hr, lr, borders = _case()
    load_case(db, hr, lr, borders, srid=SRID)
    run_id = runs.build_transition(db, "case_hr", "case_lr")
    if status == "running":
        assert runs.claim(db, "w") is not None
        db.commit()
    before = _counts(db)
    for cascade in (False, True):
        with pytest.raises(ModelBusyError) as info:
            load_mesh(db, "hr", hr, "case_hr", srid=SRID, replace=True, cascade=cascade)
        db.rollback()
        assert info.value.sqlstate == "CL013"  # type: ignore[attr-defined]
        assert str(run_id) in info.value.message and "cancel_run" in (info.value.hint or "")
    assert _counts(db) == before
    assert db.execute("SELECT status FROM model.runs WHERE run_id = %s", (run_id,)).fetchone()[0] == status


def test_four_loads_of_different_models_at_once_all_succeed(db: psycopg.Connection, dsn: str) -> None:
    errors: list[BaseException] = []
    barrier = threading.Barrier(4)

    def load(i: int) -> None:
        try:
            with psycopg.connect(dsn) as conn:
                barrier.wait()
                load_mesh(conn, "hr", _grid(30, offset=100.0 * i), f"par_test_{i}", srid=SRID)
                load_mesh(conn, "lr", _grid(12, offset=100.0 * i), f"par_lr_{i}", srid=SRID)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=load, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert errors == []
    db.commit()
    names = [r[0] for r in db.execute("SELECT name FROM hr_model.models ORDER BY name")]
    assert names == [f"par_test_{i}" for i in range(4)]
    assert db.execute("SELECT count(*) FROM hr_model.points").fetchone()[0] == 4 * 900
    assert db.execute("SELECT count(*) FROM lr_model.faces").fetchone()[0] == 4 * 2 * 11 * 11


@pytest.mark.parametrize("replace", [False, True])
def test_concurrent_loads_of_one_name_one_wins_the_others_are_told(db: psycopg.Connection, dsn: str, replace: bool) -> None:
    if replace:
        load_mesh(db, "hr", _grid(5), "same", srid=SRID)
    outcomes: list[object] = []
    barrier = threading.Barrier(4)

    def load() -> None:
        try:
            with psycopg.connect(dsn) as conn:
                barrier.wait()
                load_mesh(conn, "hr", _grid(40), "same", srid=SRID, replace=replace)
                outcomes.append("ok")
        except (ModelBusyError, ModelExistsError) as exc:
            outcomes.append(exc)
        except BaseException as exc:
            outcomes.append(("unexpected", exc))

    threads = [threading.Thread(target=load) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not [o for o in outcomes if isinstance(o, tuple)], outcomes
    assert outcomes.count("ok") >= 1
    for exc in outcomes:
        if exc != "ok":
            text = exc.one_line()  # type: ignore[union-attr]
            assert "being loaded by another session" in text or (not replace and "already loaded" in text), text
    db.commit()
    assert db.execute("SELECT count(*) FROM hr_model.models WHERE name = 'same'").fetchone()[0] == 1
    assert db.execute("SELECT n_points FROM hr_model.models WHERE name = 'same'").fetchone()[0] == 1600
    assert db.execute("SELECT count(*) FROM pg_tables WHERE schemaname = 'hr_model' AND tablename LIKE 'points_m%'").fetchone()[0] == 1
