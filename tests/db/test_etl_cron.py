"""Scheduled ETL: model.queue_pending queues every loaded scan not yet in the terrain, and pg_cron
calls it every minute while a worker applies the runs (the test cluster preloads pg_cron)."""

from __future__ import annotations

import threading
import time

import psycopg
import pytest

from collar.db.borders import load_borders_file
from collar.db.meshes import export_mesh
from collar.worker import run_worker
from collar_testing.pipeline import rings_geojson
from collar_testing.town import assert_valid_tin, boundary_edges, hr_object, terrain

QUEUE = "SELECT run_id, hr_model FROM model.queue_pending(lr_model => 'dtm')"


def test_queue_pending_queues_each_scan_once(town: psycopg.Connection) -> None:
    db = town
    first = db.execute(QUEUE).fetchall()
    db.commit()
    assert [h for _, h in first] == ["a", "b"] and first[0][0] < first[1][0]  # load order
    assert db.execute("SELECT bool_and(apply) FROM model.runs").fetchone()[0]
    assert db.execute(QUEUE).fetchall() == []  # idempotent while queued
    # a failed run is not retried every minute, only once its borders (or the scan) are loaded again
    db.execute("UPDATE model.runs SET status = 'failed', finished_at = now() WHERE run_id = %s", (first[0][0],))
    db.commit()
    assert db.execute(QUEUE).fetchall() == []
    case = hr_object((0.0, 0.0))
    load_borders_file(db, "a", rings_geojson(case.outer_xy, case.inner_xy), replace=True)
    again = db.execute(QUEUE).fetchall()
    db.commit()
    assert [h for _, h in again] == ["a"]
    # a scan whose borders are incomplete is skipped with a warning, not an error for the others
    db.execute("DELETE FROM hr_model.borders WHERE role = 'inner' AND model_id = "
               "(SELECT model_id FROM hr_model.models WHERE name = 'b')")
    db.execute("DELETE FROM model.runs WHERE hr_model_id = (SELECT model_id FROM hr_model.models WHERE name = 'b')")
    db.commit()
    assert db.execute(QUEUE).fetchall() == []
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT * FROM model.queue_pending(lr_model => 'dtm@1')")
    db.rollback()
    assert info.value.diag.sqlstate == "CL050"


def test_pg_cron_queues_and_a_worker_applies_both_scans_in_order(town: psycopg.Connection, dsn: str,
                                                                   maintenance_dsn: str) -> None:
    db = town
    dbname = db.info.dbname
    stop = threading.Event()

    def worker() -> None:
        while not stop.is_set():
            if not run_worker(dsn, once=True):
                stop.wait(1.0)

    with psycopg.connect(maintenance_dsn, autocommit=True) as m:
        m.execute("CREATE EXTENSION IF NOT EXISTS pg_cron")
        job = m.execute("SELECT cron.schedule_in_database(%s, '* * * * *', %s, %s)",
                        (f"collar-etl-{dbname}", QUEUE, dbname)).fetchone()[0]
    thread = threading.Thread(target=worker)
    thread.start()
    try:
        deadline = time.monotonic() + 180  # cron fires within 60 s; two small runs then take seconds
        done: list[tuple] = []
        while time.monotonic() < deadline:
            db.commit()
            done = db.execute("SELECT h.name, r.status, (r.counts->>'applied_version')::int FROM model.runs r "
                              "JOIN hr_model.models h ON h.model_id = r.hr_model_id ORDER BY r.run_id").fetchall()
            if len(done) == 2 and all(s in ("done", "failed") for _, s, _ in done):
                break
            time.sleep(1.0)
        assert done == [("a", "done", 2), ("b", "done", 3)], done
        with psycopg.connect(maintenance_dsn) as m:
            ok = m.execute("SELECT count(*) FROM cron.job_run_details WHERE jobid = %s AND status = 'succeeded'",
                           (job,)).fetchone()[0]
        assert ok >= 1
        assert_valid_tin(export_mesh(db, "lr", "dtm"), boundary_edges(terrain()))
        db.commit()
        assert db.execute(QUEUE).fetchall() == []  # the next tick queues nothing
        db.rollback()
    finally:
        stop.set()
        thread.join(timeout=60)
        with psycopg.connect(maintenance_dsn, autocommit=True) as m:
            m.execute("SELECT cron.unschedule(%s)", (job,))
