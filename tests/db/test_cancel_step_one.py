"""Cancelling a run while step 1's SQL runs: the worker stops the statement, not after it.

Step 1 is one statement (``model.run_step_one``) in one transaction. A cancel used to be acted on
only when that statement returned (at 1 M collar vertices: tens of seconds later). The worker's
heartbeat now sends a cancel request for the statement as soon as it sees the run is no longer
its own; the transaction rolls back, so nothing of the selection is left.

To catch step 1 *inside* its statement every time (not by racing a timer against a fast case),
another session holds a lock that step 1's first write waits for: the statement is then running
for as long as the test wants. The worker must come back while that lock is still held.
"""

from __future__ import annotations

import threading
import time

import psycopg
import pytest

from collar import worker
from collar.db import runs
from collar.db.results import run_row
from collar.worker import process_run
from collar_testing.pipeline import load_annulus

SRID = 25832
SELECTION_TABLES = ("run_hr_faces", "run_hr_points", "run_lr_faces", "run_lr_points")


@pytest.fixture
def case_db(db: psycopg.Connection) -> psycopg.Connection:
    load_annulus(db, srid=SRID)
    return db


def _step_one_waiting(conn: psycopg.Connection, timeout_s: float = 20.0) -> bool:
    """True once a session is inside ``model.run_step_one`` waiting for a lock."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        n = conn.execute("SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = 'Lock' "
                         "AND query LIKE '%%run_step_one%%' AND pid <> pg_backend_pid()").fetchone()[0]
        if n:
            return True
        time.sleep(0.05)
    return False


def test_cancel_during_step_one_stops_its_statement_and_leaves_no_selection(
        case_db: psycopg.Connection, dsn: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(worker, "HEARTBEAT_S", 0.1)
    run_id = runs.build_transition(case_db, "case_hr", "case_lr")
    run = runs.claim(case_db, "w", run_id)
    assert run is not None
    steps: list[tuple[str, float]] = []
    outcome: dict[str, object] = {}

    def work() -> None:
        outcome["result"] = process_run(dsn, run, "w", progress=lambda s, f: steps.append((s, f)))
        outcome["at"] = time.monotonic()

    with psycopg.connect(dsn, autocommit=True) as watcher, psycopg.connect(dsn) as blocker:
        # step 1 deletes (then inserts) the run's selection rows first: it waits here
        blocker.execute("LOCK TABLE model.run_hr_faces IN EXCLUSIVE MODE")
        thread = threading.Thread(target=work, daemon=True)
        thread.start()
        assert _step_one_waiting(watcher), "step 1 never got to its statement"
        # the cancel itself must not queue behind step 1 (it holds a key-share lock on the run row)
        with psycopg.connect(dsn, autocommit=True) as canceller:
            canceller.execute("SET statement_timeout = '5s'")
            assert canceller.execute("SELECT model.cancel_run(%s)", (run_id,)).fetchone()[0] == "cancelled"
        thread.join(timeout=15.0)
        released_at = time.monotonic()
        assert not thread.is_alive(), "the worker did not stop step 1's statement"
        assert outcome["result"] is False
        assert outcome["at"] < released_at  # it came back while the lock was still held
        assert not _step_one_waiting(watcher, timeout_s=0.0)
        blocker.rollback()
    assert [s for s, _ in steps if s != "select"] == []  # nothing after step 1 was started
    case_db.commit()
    row = run_row(case_db, run_id)
    assert (row["status"], row["step"], row["error"]) == ("cancelled", "cancelled by user", None)
    for table in SELECTION_TABLES:
        n = case_db.execute(f"SELECT count(*) FROM model.{table} WHERE run_id = %s", (run_id,)).fetchone()[0]
        assert n == 0, f"{table} kept {n} rows of the cancelled run"
    n = case_db.execute("SELECT count(*) FROM model.transition_faces WHERE run_id = %s", (run_id,)).fetchone()[0]
    assert n == 0


def test_a_run_whose_step_one_was_not_cancelled_still_completes(case_db: psycopg.Connection, dsn: str,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """The heartbeat's cancel request is sent only for a run that is no longer the worker's: with
    heartbeats far quicker than step 1, a run left alone goes on to ``done``."""
    monkeypatch.setattr(worker, "HEARTBEAT_S", 0.02)
    run_id = runs.build_transition(case_db, "case_hr", "case_lr")
    run = runs.claim(case_db, "w", run_id)
    assert run is not None
    assert process_run(dsn, run, "w") is True
    case_db.commit()
    assert run_row(case_db, run_id)["status"] == "done"
