"""The run queue and the worker on real PostGIS: claims, stale runs, cancellation, failure,
LISTEN/NOTIFY, and results + ``done`` landing in one transaction."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import psycopg
import pytest

from collar import worker
from collar.db import bulk, runs
from collar.db.results import fetch_transition, run_row
from collar.worker import process_run, run_worker
from collar_testing import synthetic
from collar_testing.pipeline import load_annulus

SRID = 25832


@pytest.fixture
def case_db(db: psycopg.Connection) -> psycopg.Connection:
    """The test database with a small annulus case loaded (models case_hr / case_lr, SRID 25832)."""
    load_annulus(db, srid=SRID)
    return db


def queue(db: psycopg.Connection, n: int = 1, **params: object) -> list[int]:
    return [runs.build_transition(db, "case_hr", "case_lr", **params) for _ in range(n)]  # type: ignore[arg-type]


def status(db: psycopg.Connection, run_id: int) -> dict:
    db.commit()  # a fresh snapshot
    row = run_row(db, run_id)
    db.commit()
    return row


def n_results(db: psycopg.Connection, run_id: int) -> tuple[int, int]:
    pts = db.execute("SELECT count(*) FROM model.transition_points WHERE run_id = %s", (run_id,)).fetchone()[0]
    fcs = db.execute("SELECT count(*) FROM model.transition_faces WHERE run_id = %s", (run_id,)).fetchone()[0]
    return pts, fcs


def assert_no_results(db: psycopg.Connection, run_id: int) -> None:
    db.commit()
    assert n_results(db, run_id) == (0, 0)
    tables = db.execute("SELECT to_regclass(%s), to_regclass(%s), to_regclass(%s)",
                        (f"model.transition_points_r{run_id}", f"model.transition_faces_r{run_id}",
                         f"model.run_{run_id}_integrated")).fetchone()
    assert tables == (None, None, None)


def sql_error(db: psycopg.Connection, query: str, params: tuple = ()) -> psycopg.Error:
    with pytest.raises(psycopg.Error) as info:
        db.execute(query, params)
    db.rollback()
    return info.value


# -- claims ------------------------------------------------------------------------------
def test_claim_skips_a_run_locked_by_another_session(case_db: psycopg.Connection, dsn: str) -> None:
    r1, r2 = queue(case_db, 2)
    with psycopg.connect(dsn) as a, psycopg.connect(dsn) as b:
        # session a claims in an open transaction: it holds r1's row lock, uncommitted
        row = a.execute(runs.CLAIM, {"worker": "a", "run_id": None}).fetchone()
        assert row[0] == r1
        # session b does not wait for a and does not get r1: SKIP LOCKED gives it the next run
        t = time.monotonic()
        got = runs.claim(b, "b")
        assert time.monotonic() - t < 2.0
        assert got is not None and got.run_id == r2 and got.status == "running"
        assert runs.claim(b, "b") is None  # r1 still locked, r2 taken
        a.commit()
    rows = case_db.execute("SELECT run_id, status, worker, attempts FROM model.runs ORDER BY run_id").fetchall()
    assert rows == [(r1, "running", "a", 1), (r2, "running", "b", 1)]


def test_claim_of_a_given_run_waits_for_nothing_and_takes_only_that_run(case_db: psycopg.Connection) -> None:
    r1, r2 = queue(case_db, 2)
    got = runs.claim(case_db, "w", r2)
    assert got is not None and got.run_id == r2
    assert runs.claim(case_db, "w", r2) is None  # no longer queued
    assert status(case_db, r1)["status"] == "queued"


def test_concurrent_workers_never_claim_the_same_run(case_db: psycopg.Connection, dsn: str) -> None:
    ids = queue(case_db, 6)
    claimed: dict[str, list[int]] = {}
    start = threading.Barrier(3)

    def claimer(name: str) -> None:
        with psycopg.connect(dsn) as conn:
            start.wait()
            mine = claimed.setdefault(name, [])
            while (run := runs.claim(conn, name)) is not None:
                mine.append(run.run_id)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    everything = sorted(r for got in claimed.values() for r in got)
    assert everything == ids  # each run exactly once
    owners = dict(case_db.execute("SELECT run_id, worker FROM model.runs").fetchall())
    for name, got in claimed.items():
        assert all(owners[r] == name for r in got)


# -- stale runs --------------------------------------------------------------------------
def test_requeue_stale_runs_puts_silent_runs_back(case_db: psycopg.Connection, dsn: str) -> None:
    stale, alive = queue(case_db, 2)
    runs.claim(case_db, "dead-worker", stale)
    runs.claim(case_db, "live-worker", alive)
    case_db.execute("UPDATE model.runs SET heartbeat_at = now() - interval '10 minutes' WHERE run_id = %s", (stale,))
    case_db.commit()
    assert case_db.execute("SELECT model.requeue_stale_runs()").fetchone()[0] == 1
    case_db.commit()
    row = status(case_db, stale)
    assert (row["status"], row["worker"]) == ("queued", None)
    assert "requeued" in row["step"]
    assert status(case_db, alive)["status"] == "running"
    # the dead worker's late heartbeat finds its run gone (so it would stop)
    beat = case_db.execute(runs.HEARTBEAT, {"progress": 0.5, "step": "blend", "run_id": stale, "worker": "dead-worker"}).fetchone()
    case_db.commit()
    assert beat is None
    # nothing else is stale now
    assert case_db.execute("SELECT model.requeue_stale_runs('2 minutes')").fetchone()[0] == 0
    case_db.commit()
    # a worker takes it again and finishes it (second attempt)
    assert run_worker(dsn, once=True) == 1
    row = status(case_db, stale)
    assert (row["status"], row["attempts"]) == ("done", 2)
    assert status(case_db, alive)["status"] == "running"


def test_a_run_that_outlived_max_attempts_workers_fails(case_db: psycopg.Connection) -> None:
    (r,) = queue(case_db)
    runs.claim(case_db, "third-dead-worker", r)
    case_db.execute("UPDATE model.runs SET attempts = 3, heartbeat_at = now() - interval '10 minutes' WHERE run_id = %s", (r,))
    case_db.commit()
    assert case_db.execute("SELECT model.requeue_stale_runs()").fetchone()[0] == 1
    case_db.commit()
    row = status(case_db, r)
    assert (row["status"], row["worker"]) == ("failed", None)
    assert "3 workers" in row["error"] and row["finished_at"] is not None
    assert runs.claim(case_db, "w", r) is None


def test_late_results_of_a_requeued_run_are_refused(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    run = runs.claim(case_db, "slow-worker", r)
    case_db.execute("UPDATE model.runs SET heartbeat_at = now() - interval '10 minutes' WHERE run_id = %s", (r,))
    case_db.execute("SELECT model.requeue_stale_runs()")
    case_db.commit()
    runs.claim(case_db, "new-worker", r)
    # the slow worker comes back and finishes: its results must not land
    assert process_run(dsn, run, "slow-worker") is False
    row = status(case_db, r)
    assert (row["status"], row["worker"]) == ("running", "new-worker")
    assert_no_results(case_db, r)


# -- cancellation ------------------------------------------------------------------------
def test_cancelled_queued_run_is_not_worked(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    assert case_db.execute("SELECT model.cancel_run(%s)", (r,)).fetchone()[0] == "cancelled"
    case_db.commit()
    assert run_worker(dsn, once=True) == 0
    row = status(case_db, r)
    assert (row["status"], row["step"], row["worker"], row["attempts"]) == ("cancelled", "cancelled by user", None, 0)
    assert row["finished_at"] is not None
    assert_no_results(case_db, r)
    err = sql_error(case_db, "SELECT model.cancel_run(%s)", (r,))
    assert err.diag.sqlstate == "CL040" and "already cancelled" in err.diag.message_primary


def test_cancel_between_claim_and_write_discards_the_results(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    case_db.execute("SELECT model.cancel_run(%s)", (r,))
    case_db.commit()
    assert process_run(dsn, run, "w") is False  # it computed, but write_results refused
    row = status(case_db, r)
    assert (row["status"], row["step"]) == ("cancelled", "cancelled by user")
    assert row["report"] is None and row["error"] is None
    assert_no_results(case_db, r)


def test_write_results_refuses_a_cancelled_run(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    case_db.execute("SELECT model.cancel_run(%s)", (r,))
    case_db.commit()
    v = {k: np.zeros(3) for k in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")}
    v["x"] = np.array([0.0, 1.0, 0.0])
    v["y"] = np.array([0.0, 0.0, 1.0])
    v["origin"] = np.zeros(3, np.uint8)
    v["source_vertex_id"] = np.arange(3)
    with psycopg.connect(dsn, autocommit=True) as conn:
        assert runs.write_results(conn, run, "w", vertices=v, faces=np.array([[0, 1, 2]]), counts={}, timings={},
                                  report={}) is False
        # and a worker that does not own the run is refused too
        (r2,) = queue(case_db)
        run2 = runs.claim(case_db, "owner", r2)
        assert runs.write_results(conn, run2, "intruder", vertices=v, faces=np.array([[0, 1, 2]]), counts={},
                                  timings={}, report={}) is False
    assert_no_results(case_db, r)
    assert_no_results(case_db, r2)
    assert status(case_db, r2)["status"] == "running"


def test_cancel_while_running_stops_at_the_next_heartbeat(case_db: psycopg.Connection, dsn: str,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(worker, "HEARTBEAT_S", 0.05)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    steps: list[str] = []

    def progress(step: str, frac: float) -> None:
        steps.append(step)
        if step == "triangulate" and steps.count("triangulate") == 1:
            with psycopg.connect(dsn, autocommit=True) as other:
                other.execute("SELECT model.cancel_run(%s)", (r,))
            time.sleep(0.5)  # several heartbeats: the worker notices

    assert process_run(dsn, run, "w", progress=progress) is False
    assert "write" not in steps and "check" not in steps, steps
    time.sleep(0.2)  # let the heartbeat thread end
    row = status(case_db, r)
    assert row["status"] == "cancelled"
    assert row["error"] is None
    # the run row keeps saying why it stopped (the heartbeat must not overwrite a cancelled run)
    assert row["step"] == "cancelled by user"
    assert_no_results(case_db, r)


def test_heartbeat_reports_progress_on_the_run_row(case_db: psycopg.Connection, dsn: str,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(worker, "HEARTBEAT_S", 0.05)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    claimed_beat = status(case_db, r)["heartbeat_at"]
    seen: list[tuple] = []

    def progress(step: str, frac: float) -> None:
        if step == "blend" and not seen:
            time.sleep(0.3)
            with psycopg.connect(dsn, autocommit=True) as other:
                seen.append(other.execute("SELECT * FROM model.run_status(%s)", (r,)).fetchone())

    assert process_run(dsn, run, "w", progress=progress) is True
    st, prog, step, error, who, beat = seen[0]
    assert (st, step, error, who) == ("running", "blend", None, "w")
    assert 0.35 <= prog <= 0.5
    assert beat > claimed_beat


# -- failure -----------------------------------------------------------------------------
# step 1 runs under the claim: input that turned bad after queueing fails the run with the
# step-1 error and its SQLSTATE (the CLI maps it onto docs/errors.md)
@pytest.mark.parametrize("corrupt, message, code", [
    ("DELETE FROM hr_model.borders", "has no outer border", "CL020"),
    ("DELETE FROM hr_model.borders WHERE role = 'inner'", "has no inner border", "CL020"),
    ("DELETE FROM lr_model.faces", "HR collar vertices have no LR face below them", "CL030"),
])
def test_a_failing_run_ends_failed_with_the_reason(case_db: psycopg.Connection, dsn: str, corrupt: str, message: str,
                                                   code: str) -> None:
    (r,) = queue(case_db)
    case_db.execute(corrupt, {"r": r})
    case_db.commit()
    assert run_worker(dsn, once=True) == 1
    row = status(case_db, r)
    assert row["status"] == "failed"
    assert row["error"] and message in row["error"], row["error"]
    assert row["error_code"] == code
    assert "\n" not in row["error"]
    assert row["step"].startswith("failed in ")
    assert row["finished_at"] is not None and row["report"] is None
    assert_no_results(case_db, r)
    # a failed run cannot be cancelled, but it can be deleted
    assert sql_error(case_db, "SELECT model.cancel_run(%s)", (r,)).diag.sqlstate == "CL040"
    case_db.execute("SELECT model.delete_run(%s)", (r,))
    case_db.commit()
    assert run_row(case_db, r) is None


def test_results_and_done_are_one_transaction(case_db: psycopg.Connection, dsn: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """If setting 'done' fails after the results were written, the results roll back with it."""
    monkeypatch.setattr(runs, "FINISH", "UPDATE model.runs SET status = 'finished' WHERE run_id = %(run_id)s")
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert process_run(dsn, run, "w") is False
    row = status(case_db, r)
    assert row["status"] == "failed" and "CheckViolation" in row["error"]
    assert_no_results(case_db, r)


def test_deleting_a_run_while_it_is_worked_discards_the_results(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    case_db.execute("SELECT model.delete_run(%s)", (r,))
    case_db.commit()
    assert process_run(dsn, run, "w") is False
    assert run_row(case_db, r) is None
    assert_no_results(case_db, r)


def test_deleting_a_run_just_before_its_results_are_written(case_db: psycopg.Connection, dsn: str,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    """delete_run accepts a running run; the worker must then discard its results quietly (not
    crash in write_results and log a traceback as if the run had a bug)."""
    import logging

    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)

    def progress(step: str, frac: float) -> None:
        if step == "write":
            with psycopg.connect(dsn, autocommit=True) as other:
                other.execute("SELECT model.delete_run(%s)", (r,))

    with caplog.at_level(logging.INFO, logger="collar.worker"):
        assert process_run(dsn, run, "w", progress=progress) is False
    assert run_row(case_db, r) is None
    assert_no_results(case_db, r)
    crashes = [rec.getMessage() for rec in caplog.records if rec.exc_info]
    assert crashes == []


def _slow_first_partition(monkeypatch: pytest.MonkeyPatch, seconds: float, then=None) -> None:
    """Make write_results take ``seconds`` longer after it locked the run row, as the COPY and the
    index builds of a big run do (``then`` is called when the slow part starts)."""
    original = runs.new_partition
    calls: list[int] = []

    def slow(*args, **kwargs):
        if not calls:
            calls.append(1)
            if then:
                then()
            time.sleep(seconds)
        return original(*args, **kwargs)

    monkeypatch.setattr(runs, "new_partition", slow)


def test_a_heartbeat_during_a_long_write_does_not_deadlock_it(case_db: psycopg.Connection, dsn: str,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """write_results locks the run row, then ATTACH PARTITION takes SHARE ROW EXCLUSIVE on
    model.runs (the partitions' foreign key); a heartbeat UPDATE waiting for the row in between
    holds ROW EXCLUSIVE on model.runs: a deadlock that PostgreSQL breaks by killing one side."""
    monkeypatch.setattr(worker, "HEARTBEAT_S", 0.05)
    _slow_first_partition(monkeypatch, 1.5)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert process_run(dsn, run, "w") is True
    row = status(case_db, r)
    assert (row["status"], row["error"]) == ("done", None)
    assert n_results(case_db, r)[1] == row["counts"]["transition_faces"]


def test_requeue_during_a_long_write_neither_waits_nor_deadlocks(case_db: psycopg.Connection, dsn: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Another worker's requeue_stale_runs while a write outlasts stale_after (a national-scale
    write can outlast 2 minutes): the run is being finished, so it must be skipped, not waited on."""
    outcome: list[object] = []

    def requeue() -> None:
        with psycopg.connect(dsn, autocommit=True) as other:
            try:
                outcome.append(other.execute("SELECT model.requeue_stale_runs(make_interval(secs => 0.2))").fetchone()[0])
            except psycopg.Error as exc:
                outcome.append(exc)

    timers: list[threading.Timer] = []

    def start_requeue() -> None:
        timers.append(threading.Timer(0.3, requeue))
        timers[0].start()

    _slow_first_partition(monkeypatch, 1.5, then=start_requeue)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    ok = process_run(dsn, run, "w")
    timers[0].join(10)
    assert outcome == [0]
    assert ok is True
    assert status(case_db, r)["status"] == "done"


# -- the worker loop and NOTIFY ----------------------------------------------------------
def test_run_worker_once_works_every_queued_run(case_db: psycopg.Connection, dsn: str) -> None:
    ids = queue(case_db, 2) + queue(case_db, 1, weight="linear")
    assert run_worker(dsn, once=True) == 3
    for r in ids:
        row = status(case_db, r)
        assert row["status"] == "done", row["error"]
        assert n_results(case_db, r)[1] == row["counts"]["transition_faces"] > 0
    assert run_worker(dsn, once=True) == 0


def test_build_transition_notifies_on_commit(case_db: psycopg.Connection, dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as listener:
        listener.execute(f"LISTEN {runs.CHANNEL}")
        r = case_db.execute("SELECT model.build_transition('case_hr', 'case_lr')").fetchone()[0]
        assert list(listener.notifies(timeout=0.3)) == []  # not before commit
        case_db.commit()
        got = list(listener.notifies(timeout=5.0, stop_after=1))
        assert [(n.channel, n.payload) for n in got] == [(runs.CHANNEL, str(r))]
        # a rolled-back build sends nothing
        case_db.execute("SELECT model.build_transition('case_hr', 'case_lr')")
        case_db.rollback()
        assert list(listener.notifies(timeout=0.3)) == []
        # cancellation is announced on the same channel
        case_db.execute("SELECT model.cancel_run(%s)", (r,))
        case_db.commit()
        got = list(listener.notifies(timeout=5.0, stop_after=1))
        assert [n.payload for n in got] == [f"cancel:{r}"]


def test_notify_wakes_a_sleeping_worker(case_db: psycopg.Connection, dsn: str) -> None:
    next_id = case_db.execute("SELECT coalesce(max(run_id), 0) + 1 FROM model.runs").fetchone()[0]
    case_db.commit()
    worked: list[int] = []
    t = threading.Thread(target=lambda: worked.append(run_worker(dsn, run_id=next_id, poll_s=60.0)), daemon=True)
    t.start()
    time.sleep(0.5)  # the worker found nothing and sleeps on LISTEN (60 s poll)
    (r,) = queue(case_db)
    assert r == next_id
    t0 = time.monotonic()
    t.join(30)
    assert not t.is_alive() and worked == [1]
    assert time.monotonic() - t0 < 30
    assert status(case_db, r)["status"] == "done"


# -- a finished run ----------------------------------------------------------------------
def test_done_run_has_results_report_and_integrated_view(case_db: psycopg.Connection, dsn: str) -> None:
    (r,) = queue(case_db)
    assert run_worker(dsn, once=True) == 1
    row = status(case_db, r)
    assert (row["status"], row["step"], row["progress"], row["error"]) == ("done", "done", 1.0, None)
    assert row["finished_at"] >= row["started_at"]
    counts = row["counts"]
    assert n_results(case_db, r) == (counts["transition_vertices"], counts["transition_faces"])
    assert row["report"]["run_id"] == r and row["report"]["checks"]
    v, faces = fetch_transition(case_db, r)
    assert len(faces) == counts["transition_faces"] and faces.max() < len(v["x"])
    # status via the SQL API
    st = case_db.execute("SELECT status, progress, step, error, worker FROM model.run_status(%s)", (r,)).fetchone()
    assert st == ("done", 1.0, "done", None, worker.worker_name())
    # the per-run view: zone B + transition + HR object, one SRID, unique ogc_fid
    view = f"model.run_{r}_integrated"
    parts = dict(case_db.execute(f"SELECT part, count(*) FROM {view} GROUP BY part").fetchall())
    assert set(parts) == {"lr", "transition", "hr"}
    assert parts["transition"] == counts["transition_faces"]
    assert parts["hr"] == counts["hr_object_faces"]
    n_lr = case_db.execute("SELECT n_faces FROM lr_model.models WHERE name = 'case_lr'").fetchone()[0]
    n_imported = case_db.execute("SELECT count(*) FROM model.run_lr_faces WHERE run_id = %s", (r,)).fetchone()[0]
    assert parts["lr"] == n_lr - n_imported
    assert case_db.execute(f"SELECT array_agg(DISTINCT ST_SRID(geom)) FROM {view}").fetchone()[0] == [SRID]
    assert case_db.execute(f"SELECT count(*) = count(DISTINCT ogc_fid) FROM {view}").fetchone()[0]
    gc = case_db.execute("SELECT srid, type, coord_dimension FROM geometry_columns "
                         "WHERE f_table_schema = 'model' AND f_table_name = %s", (f"run_{r}_integrated",)).fetchone()
    assert gc == (SRID, "POLYGON", 3)
    srids = case_db.execute("SELECT array_agg(DISTINCT ST_SRID(geom)) FROM model.transition_faces WHERE run_id = %s",
                            (r,)).fetchone()[0]
    assert srids == [SRID]
    # a done run cannot be cancelled
    err = sql_error(case_db, "SELECT model.cancel_run(%s)", (r,))
    assert err.diag.sqlstate == "CL040" and "already done" in err.diag.message_primary
    # ... and its hint must name the function that removes a run with its tables and view (a
    # plain DELETE FROM model.runs leaves model.run_<id>_integrated and the partitions behind)
    assert "model.delete_run" in err.diag.message_hint, err.diag.message_hint


def test_delete_run_removes_the_run_its_rows_tables_and_view(case_db: psycopg.Connection, dsn: str) -> None:
    keep, r = queue(case_db, 2)
    assert run_worker(dsn, once=True) == 2
    case_db.execute("SELECT model.delete_run(%s)", (r,))
    case_db.commit()
    assert run_row(case_db, r) is None
    for t in ("run_hr_faces", "run_hr_points", "run_lr_faces", "run_lr_points", "transition_points", "transition_faces"):
        assert case_db.execute(f"SELECT count(*) FROM model.{t} WHERE run_id = %s", (r,)).fetchone()[0] == 0, t
    assert_no_results(case_db, r)
    # the other run is untouched
    assert status(case_db, keep)["status"] == "done"
    assert n_results(case_db, keep)[1] > 0
    assert case_db.execute(f"SELECT count(*) FROM model.run_{keep}_integrated").fetchone()[0] > 0


@pytest.mark.parametrize("fn", ["cancel_run", "delete_run"])
def test_unknown_run_is_cl040(db: psycopg.Connection, fn: str) -> None:
    err = sql_error(db, f"SELECT model.{fn}(%s)", (424242,))
    assert err.diag.sqlstate == "CL040"
    assert "424242 does not exist" in err.diag.message_primary
    assert err.diag.message_detail and err.diag.message_hint


def test_run_status_of_unknown_run_is_cl040_like_cancel(db: psycopg.Connection) -> None:
    with pytest.raises(psycopg.Error) as exc:
        db.execute("SELECT * FROM model.run_status(424242)")
    assert exc.value.diag.sqlstate == "CL040" and exc.value.diag.message_hint


def test_whole_terrain_fetched_in_id_ranges_is_the_loaded_terrain(case_db: psycopg.Connection,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The integrated export reads the terrain range by range (ranges of 5 rows here, so many
    ranges and a short last one): the same int32 faces, float64 points and ids as loaded."""
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert run is not None
    whole, vids, fids = runs.fetch_lr_arrays(case_db, run, local=False)
    monkeypatch.setattr(bulk, "RANGE_ROWS", 5)
    ranged, rvids, rfids = runs.fetch_lr_arrays(case_db, run, local=False)
    assert len(case.lr_faces) > 5 * 3 and ranged.faces.dtype == np.int32 and ranged.vertices.dtype == np.float64
    assert np.array_equal(ranged.vertices, case.lr_xyz) and np.array_equal(ranged.faces, case.lr_faces)
    assert np.array_equal(rvids, np.arange(len(case.lr_xyz))) and np.array_equal(rfids, np.arange(len(case.lr_faces)))
    assert np.array_equal(whole.vertices, ranged.vertices) and np.array_equal(whole.faces, ranged.faces)
    assert np.array_equal(vids, rvids) and np.array_equal(fids, rfids)


def _indexes(db: psycopg.Connection, table: str) -> set[str]:
    db.commit()
    got = {r[0] for r in db.execute("SELECT indexname FROM pg_indexes WHERE schemaname = 'model' AND tablename = %s",
                                    (table,)).fetchall()}
    db.commit()
    return got


def _work_one_run(case_db: psycopg.Connection, dsn: str) -> tuple[int, runs.Run, Any, runs.RunZones]:
    """Queue, claim and work one run: its id, its claimed row, and the result and zones handed over."""
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert run is not None
    case_db.commit()
    written: list = []
    assert process_run(dsn, run, "w", on_written=lambda res, zones: written.append((res, zones)))
    res, zones = written[0]
    return r, run, res, zones


def test_results_are_indexed_after_the_commit_and_styled_from_the_arrays(case_db: psycopg.Connection, dsn: str) -> None:
    """The worker builds the GiST indexes of the results and layers right after its commit (no
    partitioned geom index on the parent any more), and the styles' figures it took from its
    arrays are those of the rows it wrote; the zones it hands over are the run's rows."""
    from collar.db.layers import RunStats

    r, _, res, zones = _work_one_run(case_db, dsn)
    assert _indexes(case_db, f"transition_faces_r{r}") == {
        f"transition_faces_r{r}_pkey", f"transition_faces_r{r}_geom_idx", f"transition_faces_r{r}_layer_geom_idx"}
    assert _indexes(case_db, f"transition_points_r{r}") == {
        f"transition_points_r{r}_pkey", f"transition_points_r{r}_layer_geom_idx"}
    assert _indexes(case_db, "transition_faces") == {"transition_faces_pkey"}
    assert RunStats.of(res.vertices, len(res.faces)) == RunStats.stored(case_db, r)
    # the zones handed to the caller (collar run's export reuses them) are the run's rows
    stored = runs.fetch_zones(case_db, r)
    for got, want in ((zones.hr_a, stored.hr_a), (zones.hr_c, stored.hr_c), (zones.lr_imported, stored.lr_imported)):
        assert len(want) and np.array_equal(np.sort(got), np.sort(want))
    case_db.commit()


def test_the_export_from_handed_zones_writes_what_one_reading_them_writes(case_db: psycopg.Connection, dsn: str,
                                                                          tmp_path) -> None:
    """collar run exports integrated.ply from the zones the checks read; a run worked by another
    worker is exported from zones read back: the two PLYs are the same bytes, the whole terrain."""
    from collar.ply import read_ply

    r, run, res, zones = _work_one_run(case_db, dsn)
    done = runs.Run.from_row(run_row(case_db, r))
    for name, given in (("handed.ply", zones), ("read.ply", None)):
        plan, *_ = worker.plan_integrated(case_db, done, res.vertices, res.faces, lr_scope="all", zones=given)
        plan.write_ply(tmp_path / name)
    assert (tmp_path / "handed.ply").read_bytes() == (tmp_path / "read.ply").read_bytes()
    lr_faces = case_db.execute("SELECT count(*) FROM lr_model.faces WHERE model_id = %s", (done.lr_model_id,)).fetchone()
    assert read_ply(tmp_path / "read.ply").n_faces == lr_faces[0] - len(zones.lr_imported) + len(res.faces) + len(zones.hr_a)
    case_db.commit()


def test_layer_indexes_left_to_the_caller_are_built_once(case_db: psycopg.Connection, dsn: str) -> None:
    """``layer_indexes=False`` (collar run builds them while it exports): the run is done with
    its keys only; model.index_run_layers then builds the three, and again is a no-op."""
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert run is not None
    case_db.commit()
    assert process_run(dsn, run, "w", layer_indexes=False)
    assert status(case_db, r)["status"] == "done"
    assert _indexes(case_db, f"transition_faces_r{r}") == {f"transition_faces_r{r}_pkey"}
    assert _indexes(case_db, f"transition_points_r{r}") == {f"transition_points_r{r}_pkey"}
    aside = runs.Aside(dsn, "test-indexes")
    aside.start(runs.index_run_layers, r)
    aside.result()
    runs.index_run_layers(case_db, r)
    assert len(_indexes(case_db, f"transition_faces_r{r}")) == 3
    assert len(_indexes(case_db, f"transition_points_r{r}")) == 2


def test_fetch_with_the_hr_mesh_is_the_joined_fetch(case_db: psycopg.Connection, monkeypatch: pytest.MonkeyPatch) -> None:
    """collar run's fetch (the collar's coordinates from the HR mesh it holds) reads exactly what
    the worker's fetch reads, by either of its paths (the HR model read whole and the collar
    picked out, or the collar joined on the server); an HR mesh too small for the collar is refused."""
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert run is not None
    case_db.commit()
    run = runs.step_one(case_db, run)
    monkeypatch.setattr(runs, "WHOLE_MODEL_SHARE", 0.0)
    whole = runs.fetch_step_one(case_db, run)
    monkeypatch.setattr(runs, "WHOLE_MODEL_SHARE", 2.0)
    joined = runs.fetch_step_one(case_db, run)
    held = runs.fetch_step_one(case_db, run, hr_xyz=case.hr_xyz)
    assert len(joined.hr_vertex_id) > 10
    assert len(joined.hr_vertex_id) < len(case.hr_xyz)  # the gather picks a subset, not the model in order
    for name in ("hr_vertex_id", "hr_xyz", "hr_z_low", "lr_vertex_id", "lr_xyz", "lr_faces", "outer_loop"):
        assert np.array_equal(getattr(joined, name), getattr(held, name)), name
        assert np.array_equal(getattr(whole, name), getattr(held, name)), name
    assert held.hr_xyz.dtype == np.float64 and held.hr_xyz.flags.c_contiguous
    from collar.errors import InputError

    with pytest.raises(InputError, match="beyond"):
        runs.fetch_step_one(case_db, run, hr_xyz=case.hr_xyz[: int(joined.hr_vertex_id[-1])])
    case_db.commit()


def test_terrain_read_aside_is_the_terrain_and_errors_come_back(case_db: psycopg.Connection, dsn: str) -> None:
    """The export's terrain read on its own connection returns what fetch_lr_arrays returns
    here; a call that fails raises its error from result()."""
    (r,) = queue(case_db)
    run = runs.claim(case_db, "w", r)
    assert run is not None
    case_db.commit()
    aside, start = runs.read_terrain_aside(dsn)
    assert aside.result() is None  # not started
    aside.start_points()  # before the faces: nothing to read yet
    assert aside.result() is None
    start(run)
    got, vids, fids = aside.result()  # the points' read started by result() itself
    want, wvids, wfids = runs.fetch_lr_arrays(case_db, run, local=False)
    assert np.array_equal(got.vertices, want.vertices) and np.array_equal(got.faces, want.faces)
    assert np.array_equal(vids, wvids) and np.array_equal(fids, wfids)
    again, start_again = runs.read_terrain_aside(dsn)
    start_again(run)
    again.start_points()
    again.discard()  # both reads end (the points waited for the version the faces fixed)
    broken, start_broken = runs.read_terrain_aside("postgresql://nobody@/nodb?host=/nonexistent-collar-socket")
    start_broken(run)
    broken.start_points()
    with pytest.raises(psycopg.OperationalError):  # the faces' connection failed: raised, no wait for a version
        broken.result()
    failing = runs.Aside(dsn, "test-fail")
    failing.start(lambda conn: conn.execute("SELECT 1/0"))
    with pytest.raises(psycopg.errors.DivisionByZero):
        failing.result()
    case_db.commit()
