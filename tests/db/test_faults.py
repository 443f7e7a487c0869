"""Soak and fault tests, bounded in time: kill -9 of workers in each step (step 1 in the database
under the claim, the compute child, the checks, the result write), a PostgreSQL restart
under two workers, two workers draining twenty runs. Real worker processes, real signals.

Recovery figures are printed (``-s`` shows them); the bounds asserted are the design's (stale
after 30 s, checked every 5 s), not speed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psycopg
import pytest

from collar import worker as worker_module
from collar.db import runs
from collar.db.cluster import Cluster
from collar.db.migrate import migrate
from collar.mesh import TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson

SRID = 25832

# A worker that works one given run and stalls (forever) on reaching STEP, after writing a marker.
_VICTIM = r"""
import sys, time
from pathlib import Path
import collar.worker as w
import collar.db.runs as q
dsn, run_id, step, marker = sys.argv[1], int(sys.argv[2]), sys.argv[3], Path(sys.argv[4])

def stall():
    marker.write_text(step)
    time.sleep(3600)

if step == "select":  # inside step 1's transaction in the database (under the claim), before its commit
    def held(conn, run, **kwargs):  # runs.step_one(conn, run, progress=...)
        with conn.transaction():
            conn.execute(q.STEP_ONE, (run.run_id,))
            stall()
    q.step_one = held
elif step == "compute":  # inside the forked compute child
    def slow(*args, progress, **kwargs):
        progress("triangulate", 0.5)
        stall()
    w.build_transition_surface = slow
elif step == "check":
    w.check_result = lambda *a, **k: stall()
elif step == "write":  # inside the result transaction, the run row locked
    q.copy_in = lambda *a, **k: stall()
w.run_worker(dsn, run_id=run_id)
"""


def _case_db(conn: psycopg.Connection) -> None:
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    load_case(conn, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy), srid=SRID)


def _descendants(pid: int) -> set[int]:
    """Live (non-zombie) descendants of ``pid``, from /proc."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(d.name)] = int(fields[1])
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out.update(kids)
        todo += kids
    return out


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(p)
    return alive


def _wait(pred, timeout: float, what: str, step: float = 0.2):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _worker_proc(dsn: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "collar.cli", "worker", "--dsn", dsn, "--poll", "5"],
                            stdout=subprocess.DEVNULL, stderr=log.open("w"))


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def _exactly_once(conn: psycopg.Connection, run_ids: list[int]) -> None:
    conn.commit()
    rows = conn.execute("""SELECT r.run_id, r.status, (SELECT count(*) FROM model.run_results x WHERE x.run_id = r.run_id),
                                  (SELECT count(DISTINCT face_id) = count(*) FROM model.transition_faces t WHERE t.run_id = r.run_id),
                                  (SELECT count(*) FROM model.transition_faces t WHERE t.run_id = r.run_id)
                             FROM model.runs r WHERE r.run_id = ANY(%s) ORDER BY r.run_id""", (run_ids,)).fetchall()
    conn.commit()
    assert [r[0] for r in rows] == sorted(run_ids)
    for run_id, status, written, unique, n_faces in rows:
        assert status == "done" and written == 1 and unique and n_faces > 0, (run_id, status, written, n_faces)


def test_kill_9_in_each_step_one_result_set_no_orphan_recovery_within_40s(db: psycopg.Connection, dsn: str,
                                                                        tmp_path: Path) -> None:
    _case_db(db)
    steps = ["select", "compute", "check", "write"]
    run_ids = [runs.build_transition(db, "case_hr", "case_lr") for _ in steps]
    victims: dict[str, subprocess.Popen] = {}
    for step, run_id in zip(steps, run_ids):
        victims[step] = subprocess.Popen([sys.executable, "-c", _VICTIM, dsn, str(run_id), step, str(tmp_path / step)],
                                         stdout=subprocess.DEVNULL, stderr=(tmp_path / f"{step}.log").open("w"))
    helpers: list[subprocess.Popen] = []
    family: dict[str, set[int]] = {}
    try:
        _wait(lambda: all((tmp_path / s).exists() for s in steps), 120, "the victims to reach their steps")
        time.sleep(worker_module.HEARTBEAT_S + 0.5)  # a heartbeat or two on the row: the stale clock runs from it
        family = {s: _descendants(p.pid) for s, p in victims.items()}
        assert family["compute"], "the compute step runs in a forked child"
        killed_at = time.monotonic()
        for p in victims.values():
            p.send_signal(signal.SIGKILL)
        for p in victims.values():
            p.wait(10)
        # the compute child (and anything it started) dies with its worker
        _wait(lambda: not any(_alive(f) for f in family.values()), 5.0, "the killed workers' children to die",
              step=0.1)
        helpers = [_worker_proc(dsn, tmp_path / f"helper{i}.log") for i in range(2)]
        reclaimed: dict[int, float] = {}

        def all_reclaimed() -> bool:
            db.commit()
            for run_id, attempts, status in db.execute(
                    "SELECT run_id, attempts, status FROM model.runs WHERE run_id = ANY(%s)", (run_ids,)):
                if run_id not in reclaimed and (attempts >= 2 or status == "done"):
                    reclaimed[run_id] = time.monotonic() - killed_at
            db.commit()
            return len(reclaimed) == len(run_ids)

        _wait(all_reclaimed, 90, "the killed runs to be claimed again", step=0.25)
        _wait(lambda: db.execute("SELECT bool_and(status = 'done') FROM model.runs WHERE run_id = ANY(%s)",
                                 (run_ids,)).fetchone()[0] and (db.commit() or True), 120, "the runs to finish")
        print("\nkill -9 recovery (kill -> claimed again), s: "
              + ", ".join(f"{s} {reclaimed[r]:.1f}" for s, r in zip(steps, run_ids)))
        assert max(reclaimed.values()) <= 40.0, reclaimed
        _exactly_once(db, run_ids)
        assert all(p.poll() is None for p in helpers)
    finally:
        _stop(list(victims.values()) + helpers)
        for pid in _alive(set().union(*family.values())):  # only if the test failed: leave no orphan behind
            os.kill(pid, signal.SIGKILL)


@pytest.fixture
def own_cluster():
    """A cluster of its own: this test restarts PostgreSQL under its workers."""
    folder = Path(tempfile.mkdtemp(prefix="collar-restart-"))
    os.chmod(folder, 0o755)
    cluster = Cluster(folder / "c", port=5496)
    cluster.up()
    with psycopg.connect(cluster.url()) as conn:
        migrate(conn)
        conn.commit()
    yield cluster
    cluster.down()
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


def test_postgres_restart_under_two_workers_both_keep_serving_20_runs_done_once(own_cluster: Cluster,
                                                                                 tmp_path: Path) -> None:
    dsn = own_cluster.url()
    conn = psycopg.connect(dsn)
    _case_db(conn)
    run_ids = [runs.build_transition(conn, "case_hr", "case_lr") for _ in range(10)]
    workers = [_worker_proc(dsn, tmp_path / f"w{i}.log") for i in range(2)]
    try:
        def some_done() -> bool:
            n = conn.execute("SELECT count(*) FROM model.runs WHERE status = 'done'").fetchone()[0]
            conn.commit()
            return n >= 2

        _wait(some_done, 120, "the first runs to finish")
        conn.close()
        own_cluster._run(["pg_ctl", "restart", "-D", str(own_cluster.pgdata), "-m", "fast", "-w",
                          "-l", str(own_cluster.log_file)])
        restarted_at = time.monotonic()
        conn = psycopg.connect(dsn)
        run_ids += [runs.build_transition(conn, "case_hr", "case_lr") for _ in range(10)]

        def first_claim_after_restart() -> float | None:
            n = conn.execute("SELECT count(*) FROM model.runs WHERE started_at > now() - make_interval(secs => %s)",
                             (time.monotonic() - restarted_at,)).fetchone()[0]
            conn.commit()
            return (time.monotonic() - restarted_at) if n else None

        serving_again = _wait(first_claim_after_restart, 60, "a claim after the restart", step=0.1)

        def all_done() -> bool:
            n = conn.execute("SELECT count(*) FROM model.runs WHERE status IN ('done', 'failed')").fetchone()[0]
            conn.commit()
            return n == len(run_ids)

        _wait(all_done, 240, "all 20 runs to finish")
        print(f"\nPostgreSQL restart: first claim {serving_again:.1f} s after the restart")
        assert all(w.poll() is None for w in workers), "a worker died on the restart"
        _exactly_once(conn, run_ids)
        after = {r[0] for r in conn.execute("SELECT DISTINCT worker FROM model.run_results WHERE written_at > "
                                            "(SELECT min(created_at) FROM model.runs WHERE run_id = %s)", (run_ids[10],))}
        assert len(after) == 2, f"both workers should serve after the restart, got {after}"
        logs = "".join((tmp_path / f"w{i}.log").read_text() for i in range(2))
        assert "Traceback" not in logs, logs[-3000:]
    finally:
        _stop(workers)
        conn.close()
