"""Named queries of the run queue and the worker's bulk reads and writes."""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import psycopg
from psycopg import sql
from psycopg.rows import dict_row

from collar import terrain_cache
from collar.db.borders import fetch_loops
from collar.db.bulk import attach_partition, copy_in, copy_out, copy_out_ranges, new_partition
from collar.db.connect import scalar
from collar.db.geometry import pointz_ewkb, trianglez_ewkb
from collar.db.layers import RunStats, create_run_layers
from collar.db.terrain import terrain_key
from collar.errors import InputError
from collar.integrate import MeshArrays
from collar.mesh import TriMesh
from collar.terrain_cache import TerrainArrays, TerrainKey

log = logging.getLogger(__name__)

CHANNEL = "collar_runs"

#: the oldest claimable queued run, or the given one (sql/queue.sql: apply runs one per terrain)
CLAIM = "SELECT * FROM model.claim_run(%(worker)s, %(run_id)s)"

#: step 1 under the claim (sql/build_transition.sql); its counts land on the run row
STEP_ONE = "SELECT model.run_step_one(%s)"

HEARTBEAT = """
UPDATE model.runs SET heartbeat_at = now(), progress = %(progress)s, step = %(step)s
 WHERE run_id = %(run_id)s AND worker = %(worker)s AND status = 'running'
RETURNING status
"""

FAIL = """
UPDATE model.runs SET status = 'failed', error = %(error)s, error_code = %(code)s, finished_at = now(), step = %(step)s
 WHERE run_id = %(run_id)s AND status = 'running' AND worker = %(worker)s
"""

# a worker that lost its connection mid-run gives the run back at once on reconnecting (rather
# than leaving it for the stale check), if it is still its own
RELEASE = """
UPDATE model.runs SET status = 'queued', worker = NULL, step = 'requeued: worker lost its database connection'
 WHERE run_id = %(run_id)s AND worker = %(worker)s AND status = 'running'
RETURNING run_id
"""

LOCK_FOR_FINISH = "SELECT status, worker, apply FROM model.runs WHERE run_id = %s FOR UPDATE"

RESULTS_WRITTEN = "INSERT INTO model.run_results (run_id, worker) VALUES (%(run_id)s, %(worker)s)"

FINISH = """
UPDATE model.runs SET status = 'done', progress = 1, step = 'done', finished_at = now(),
       counts = counts || %(counts)s, timings = timings || %(timings)s, report = %(report)s,
       warnings = %(warnings)s
 WHERE run_id = %(run_id)s
"""

# a broken invariant: the rows stay under the run id for inspection, no view is published
FINISH_INVALID = """
UPDATE model.runs SET status = 'failed', progress = 1, step = 'failed in check', finished_at = now(),
       counts = counts || %(counts)s, timings = timings || %(timings)s, report = %(report)s,
       warnings = %(warnings)s, error = %(error)s
 WHERE run_id = %(run_id)s
"""


@dataclass
class Run:
    run_id: int
    hr_model_id: int
    lr_model_id: int
    border_set: str
    srid: int
    params: dict[str, Any]
    status: str
    counts: dict[str, Any]
    timings: dict[str, Any]
    apply: bool = False
    lr_version: int | None = None

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> Run:
        return cls(**{k: row[k] for k in cls.__dataclass_fields__ if k in row})


def listen(conn: psycopg.Connection) -> None:
    """Subscribe an autocommit connection to the queue's notifications (sent when a run is queued)."""
    conn.execute(sql.SQL("LISTEN {}").format(sql.Identifier(CHANNEL)))


def unlisten(conn: psycopg.Connection) -> None:
    """End the subscription :func:`listen` started."""
    conn.execute(sql.SQL("UNLISTEN {}").format(sql.Identifier(CHANNEL)))


def heartbeat(conn: psycopg.Connection, run_id: int, worker: str, *, progress: float, step: str) -> bool:
    """Record that ``worker`` still works ``run_id``; False when the run is no longer its own
    (cancelled, requeued to another worker, or deleted)."""
    row = conn.execute(HEARTBEAT, {"progress": progress, "step": step, "run_id": run_id, "worker": worker}).fetchone()
    return row is not None


def fail(conn: psycopg.Connection, run_id: int, worker: str, *, error: str, step: str, code: str | None = None) -> None:
    """Mark a running run failed with its one-line reason and, for bad input, its SQLSTATE
    (no-op if the run is no longer ``worker``'s)."""
    conn.execute(FAIL, {"error": error, "code": code, "run_id": run_id, "worker": worker, "step": step})


def cancel_run(conn: psycopg.Connection, run_id: int) -> None:
    """``model.cancel_run`` and commit; a :class:`CollarError` (CL040) when the run cannot be cancelled."""
    from collar.db.connect import translate

    try:
        conn.execute("SELECT model.cancel_run(%s)", (run_id,))
        conn.commit()
    except psycopg.Error as exc:
        conn.rollback()
        raise translate(exc) from exc


def build_transition(conn: psycopg.Connection, hr_model: str, lr_model: str, *, border_set: str = "default",
                     weight: str = "spline", eps_strategy: str = "none", eps_max: float | None = None,
                     sigma_h: float | None = None, density_floor: bool = False, apply: bool = False) -> int:
    """Call ``model.build_transition`` (validation + queue; step 1 runs at claim) and commit; returns the run id."""
    from collar.db.connect import translate

    try:
        run_id = scalar(
            conn,
            "SELECT model.build_transition(hr_model => %s, lr_model => %s, border_set => %s, weight => %s, "
            "eps_strategy => %s, eps_max => %s, sigma_h => %s, density_floor => %s, apply => %s)",
            (hr_model, lr_model, border_set, weight, eps_strategy, eps_max, sigma_h, density_floor, apply))
        conn.commit()
    except psycopg.Error as exc:
        conn.rollback()
        raise translate(exc) from exc
    return int(run_id)


def claim(conn: psycopg.Connection, worker: str, run_id: int | None = None) -> Run | None:
    if not conn.autocommit:
        conn.commit()  # so the claim below is its own transaction, visible to other sessions at once
    with conn.transaction():
        row = conn.cursor(row_factory=dict_row).execute(CLAIM, {"worker": worker, "run_id": run_id}).fetchone()
    return Run.from_row(row) if row else None


#: the NOTICE of sql/build_transition.sql (model._step_progress) saying the fraction of step 1 done
STEP_ONE_PROGRESS = re.compile(r"^collar step 1: ([0-9.]+)$")


def step_one(conn: psycopg.Connection, run: Run, *, progress: Callable[[float], None] | None = None) -> Run:
    """Step 1 of a claimed run in the database, in its own transaction; returns the updated run.

    ``progress`` gets the fraction of step 1 done while it runs: the SQL reports it as notices
    (an UPDATE of the run row from inside the transaction would stay invisible until commit),
    which arrive here as the server sends them; the worker's heartbeat connection writes them
    to ``model.runs.progress``. An exception in ``progress`` is logged, not raised (it would
    run inside psycopg's notice dispatch).

    Raises the translated :class:`CollarError` (with ``sqlstate``) on bad input; nothing of the
    selection is left then.
    """
    from collar.db.connect import translate

    def relay(diag: psycopg.errors.Diagnostic) -> None:
        m = STEP_ONE_PROGRESS.match(diag.message_primary or "")
        if m and progress is not None:
            try:
                progress(min(max(float(m.group(1)), 0.0), 1.0))
            except Exception:
                log.exception("step 1 progress callback failed")

    conn.add_notice_handler(relay)
    try:
        with conn.transaction():
            conn.execute(STEP_ONE, (run.run_id,))
            row = conn.cursor(row_factory=dict_row).execute("SELECT * FROM model.runs WHERE run_id = %s",
                                                           (run.run_id,)).fetchone()
    except psycopg.Error as exc:
        raise translate(exc) from exc
    finally:
        conn.remove_notice_handler(relay)
    if row is None:
        raise InputError(f"run {run.run_id} was deleted during step 1")
    return Run.from_row(row)


def requeue_stale(conn: psycopg.Connection, stale_after_s: float) -> int:
    """Requeue runs without a heartbeat for ``stale_after_s``; wakes idle workers when any were.

    ``conn`` must be in autocommit (the worker's listener and heartbeat connections are)."""
    n = scalar(conn, "SELECT model.requeue_stale_runs(make_interval(secs => %s))", (stale_after_s,))
    if n:
        conn.execute("SELECT pg_notify(%s, 'requeued')", (CHANNEL,))
    return int(n)


def release(conn: psycopg.Connection, run_id: int, worker: str) -> bool:
    """Put a run this worker could not finish back in the queue (True if it was still ours)."""
    row = conn.execute(RELEASE, {"run_id": run_id, "worker": worker}).fetchone()
    if row:
        conn.execute("SELECT pg_notify(%s, %s)", (CHANNEL, str(run_id)))
    return row is not None


@dataclass
class StepOneData:
    """What step 1 left for the worker, as arrays indexed like the model tables' ids."""

    hr_vertex_id: np.ndarray  # (n,) int64, sorted
    hr_xyz: np.ndarray  # (n, 3) float64
    hr_z_low: np.ndarray  # (n,) float64
    lr_vertex_id: np.ndarray  # (m,) int64, sorted
    lr_xyz: np.ndarray  # (m, 3) float64
    lr_z_high: np.ndarray  # (m,) float64, NaN outside zone C
    lr_faces: np.ndarray  # (k, 3) int64 indices into lr arrays
    lr_face_id: np.ndarray  # (k,) int64
    inner_loops: list[np.ndarray]  # indices into hr arrays
    outer_loop: np.ndarray


def fetch_step_one(conn: psycopg.Connection, run: Run, *, progress: Callable[[float], None] | None = None,
                   hr_xyz: np.ndarray | None = None) -> StepOneData:
    """What step 1 left for the worker (``progress``: fraction of the four reads done).

    ``hr_xyz``: the run's HR model's (n, 3) vertices as loaded (vertex ids are their indices),
    when the caller holds them (``collar run``): the collar's coordinates are then taken from
    them and only ids and z_low cross the wire. Without it they are joined from
    ``hr_model.points`` on the server, the join being most of what the fetch costs beyond a bare
    COPY of the rows (2.1–2.6x at 873 k collar vertices).
    """
    say = progress or (lambda f: None)
    hr = copy_out(conn, "SELECT h.vertex_id, h.z_low FROM model.run_hr_points h WHERE h.run_id = %s ORDER BY h.vertex_id",
                  [("id", "int4"), ("z_low", "float8")], (run.run_id,), key="id")
    hr_ids = hr["id"].astype(np.int64)
    if hr_xyz is None:
        collar_xyz = _collar_coordinates(conn, run, hr_ids)
    else:
        if len(hr_ids) and (hr_ids[0] < 0 or hr_ids[-1] >= len(hr_xyz)):
            raise InputError(f"run {run.run_id}'s collar names HR vertex ids beyond the {len(hr_xyz)} vertices given",
                             hint="pass the HR model the run was built from (hr_mesh), or none to read it")
        collar_xyz = hr_xyz[hr_ids]
    say(0.6)  # the HR collar is most of the rows
    lr = copy_out(conn, """
        SELECT l.vertex_id, p.x, p.y, p.z, coalesce(l.z_high, 'NaN') FROM model.run_lr_points l
          JOIN lr_model.points p ON p.model_id = %s AND p.vertex_id = l.vertex_id
         WHERE l.run_id = %s ORDER BY l.vertex_id""",
        [("id", "int4"), ("x", "float8"), ("y", "float8"), ("z", "float8"), ("z_high", "float8")],
        (run.lr_model_id, run.run_id), key="id")
    say(0.8)
    lf = copy_out(conn, """
        SELECT f.face_id, f.v1, f.v2, f.v3 FROM model.run_lr_faces s
          JOIN lr_model.faces f ON f.model_id = %s AND f.face_id = s.face_id
         WHERE s.run_id = %s AND s.zone = 'C' ORDER BY s.face_id""",
        [("id", "int4"), ("v1", "int4"), ("v2", "int4"), ("v3", "int4")], (run.lr_model_id, run.run_id), key="id")
    if not len(hr) or not len(lf):
        raise InputError(
            f"step 1 of run {run.run_id} left {len(hr)} HR collar vertices and {len(lf)} LR faces",
            hint="the run's selection was changed or deleted after build_transition; build the run again",
        )
    lr_ids = lr["id"].astype(np.int64)
    say(0.9)
    loops = fetch_loops(conn, run.hr_model_id, run.border_set)
    say(1.0)
    def to_hr(ids: np.ndarray) -> np.ndarray:
        return np.searchsorted(hr_ids, ids)  # ids are sorted, all present
    faces = np.searchsorted(lr_ids, np.column_stack([lf["v1"], lf["v2"], lf["v3"]]).astype(np.int64))
    return StepOneData(
        hr_vertex_id=hr_ids, hr_xyz=collar_xyz, hr_z_low=hr["z_low"].astype(np.float64),
        lr_vertex_id=lr_ids, lr_xyz=np.column_stack([lr["x"], lr["y"], lr["z"]]), lr_z_high=lr["z_high"].astype(np.float64),
        lr_faces=faces, lr_face_id=lf["id"].astype(np.int64),
        inner_loops=[to_hr(lp) for lp in loops.inner], outer_loop=to_hr(loops.outer),
    )


#: a collar holding at least this share of its HR model's vertices gets its coordinates from one
#: ordered read of the whole model, picked out here; a smaller one from a join on the server
WHOLE_MODEL_SHARE = 0.25


def _collar_coordinates(conn: psycopg.Connection, run: Run, ids: np.ndarray) -> np.ndarray:
    """(n, 3) coordinates of the HR vertices ``ids`` (sorted) of the run's HR model.

    The join of the collar with ``hr_model.points`` on the server was planned as one index probe
    per collar vertex (the run's fresh partition has no statistics, so the planner takes the
    join for 200 times as many rows and a nested loop for cheaper): 2.80 s at 873 k collar
    vertices against 0.66 s for a bare COPY of the rows, growing 20x from 100 k to 1 M. When the
    collar is a large share of the model (the usual scan: the object is a small part of it) the
    model's coordinates are read in vertex order through its key and gathered by index here;
    otherwise (a huge object with a thin collar) the join reads less."""
    n_model = int(scalar(conn, "SELECT n_points FROM hr_model.models WHERE model_id = %s", (run.hr_model_id,)) or 0)
    if len(ids) == 0 or n_model == 0 or len(ids) < WHOLE_MODEL_SHARE * n_model:
        got = copy_out(conn, """
            SELECT h.vertex_id, p.x, p.y, p.z FROM model.run_hr_points h
              JOIN hr_model.points p ON p.model_id = %s AND p.vertex_id = h.vertex_id
             WHERE h.run_id = %s ORDER BY h.vertex_id""",
            [("id", "int4"), ("x", "float8"), ("y", "float8"), ("z", "float8")], (run.hr_model_id, run.run_id), key="id")
        if len(got) != len(ids):
            raise InputError(f"run {run.run_id}'s collar names HR vertices its HR model does not have",
                             hint="the HR model was changed after build_transition; build the run again")
        return np.column_stack([got["x"], got["y"], got["z"]])
    pts = copy_out(conn, "SELECT vertex_id, x, y, z FROM hr_model.points WHERE model_id = %s ORDER BY vertex_id",
                   [("id", "int4"), ("x", "float8"), ("y", "float8"), ("z", "float8")], (run.hr_model_id,), key="id")
    at = np.searchsorted(pts["id"], ids)
    if len(ids) and (at[-1] >= len(pts) or (pts["id"][np.minimum(at, len(pts) - 1)] != ids).any()):
        raise InputError(f"run {run.run_id}'s collar names HR vertices its HR model does not have",
                         hint="the HR model was changed after build_transition; build the run again")
    return np.column_stack([pts["x"][at], pts["y"][at], pts["z"][at]])


def fetch_face_ids(conn: psycopg.Connection, run_id: int, table: str, zone: str | None = None) -> np.ndarray:
    """Face ids of ``model.run_hr_faces`` (with zone) or ``model.run_lr_faces``, in no order
    (callers make masks of them; sorting 2 M ids on the server cost a second)."""
    where = sql.SQL(" AND zone = {}").format(sql.Literal(zone)) if zone else sql.SQL("")
    q = sql.SQL("SELECT face_id FROM model.{} WHERE run_id = {}{}").format(
        sql.Identifier(table), sql.Literal(run_id), where)
    return copy_out(conn, q, [("id", "int4")])["id"].astype(np.int64)


@dataclass(frozen=True)
class RunZones:
    """Step 1's zones of a run as face ids, in no order: the HR object (zone A), the HR collar
    (zone C) and the LR faces it imported (zone B is the LR's others). The checks read them;
    ``collar run`` hands the same arrays to its export, which then reads nothing of them again
    (the three reads were 1.2 s of the export at 1 M collar vertices, load 5)."""

    hr_a: np.ndarray
    hr_c: np.ndarray
    lr_imported: np.ndarray


def fetch_zones(conn: psycopg.Connection, run_id: int) -> RunZones:
    """The :class:`RunZones` of a run (step 1 wrote them; they do not change after)."""
    return RunZones(fetch_face_ids(conn, run_id, "run_hr_faces", "A"), fetch_face_ids(conn, run_id, "run_hr_faces", "C"),
                    fetch_face_ids(conn, run_id, "run_lr_faces"))


def fetch_lr_mesh(conn: psycopg.Connection, run: Run, *, local: bool) -> tuple[TriMesh, np.ndarray, np.ndarray]:
    """The run's LR model as a compacted mesh, with its vertex ids and face ids (both sorted).

    ``local``: only the LR faces within one imported-face size of the faces step 1 imported (enough
    to check the seam); otherwise the whole LR model (for the integrated PLY: see
    :func:`fetch_lr_arrays`, which keeps its indices int32).
    """
    mesh, vids, fids = fetch_lr_arrays(conn, run, local=local)
    return TriMesh(mesh.vertices, mesh.faces), vids.astype(np.int64), fids.astype(np.int64)


def _terrain_params(conn: psycopg.Connection, run: Run) -> dict:
    """The query parameters of a run's terrain version: its model, the run, and the version (the
    run's, else the newest), fixed once rather than per row of a 10 M-face terrain."""
    version = scalar(conn, "SELECT coalesce(%s, model._newest_version(%s))", (run.lr_version, run.lr_model_id))
    return {"lr": run.lr_model_id, "run": run.run_id, "v": version}


def fetch_lr_arrays(conn: psycopg.Connection, run: Run, *, local: bool) -> tuple[MeshArrays, np.ndarray, np.ndarray]:
    """:func:`fetch_lr_mesh` with int32 faces, vertex ids and face ids, as the tables hold them: a
    10 M-face terrain is 120 MB of face indices instead of 240 MB, and half the bytes on the wire.

    The whole terrain comes in id ranges (:func:`_fetch_by_ranges`): fetched in one piece, its
    packed faces and their parse were the peak of ``collar run --lr-model`` (1.38 GB at 1 M).
    """
    params = _terrain_params(conn, run)
    if local:
        faces, ids = _fetch_local_faces(conn, params)
        vids = np.unique(faces)
        pts = copy_out(conn, "SELECT p.vertex_id, x, y, z FROM lr_model.points p WHERE model_id = %(lr)s "
                             "AND vertex_id = ANY(%(ids)s) ORDER BY p.vertex_id", _POINT_COLS,
                       {"lr": run.lr_model_id, "ids": vids.astype(np.int32).tolist()}, key="id")
        xyz = np.column_stack([pts["x"], pts["y"], pts["z"]])
        del pts
    else:  # the vertices of the run's terrain version only (later versions add points)
        faces, ids = _fetch_by_ranges(conn, "faces", "face_id", _WHOLE_FACES, _FACE_COLS, params, np.int32)
        xyz, vids = _fetch_by_ranges(conn, "points", "vertex_id", _WHOLE_POINTS, _POINT_COLS, params, np.float64)
    return _indexed(xyz, faces, vids), vids, ids


def _indexed(xyz: np.ndarray, faces: np.ndarray, vids: np.ndarray) -> MeshArrays:
    """The mesh with faces indexing ``xyz``: renumbered in place where the vertex ids (sorted) are
    not 0..n-1 already (a terrain whose later versions added points)."""
    if not (len(vids) == 0 or (int(vids[0]) == 0 and int(vids[-1]) == len(vids) - 1)):
        for k in range(3):
            faces[:, k] = np.searchsorted(vids, faces[:, k])
    return MeshArrays(xyz, faces)


class Aside:
    """One database call on a connection and thread of its own, so it runs while the caller does
    something else; :meth:`result` waits for it. ``collar run --lr-model`` reads the whole
    terrain this way while the worker writes (the second half of a write is the server building
    indexes while the client waits; the read is 10 M faces and 5 M points at 1 M collar
    vertices, ~12 s of the export), and builds the run's layer indexes while it exports.
    """

    def __init__(self, dsn: str, name: str) -> None:
        self._dsn, self._name = dsn, name
        self._thread: threading.Thread | None = None
        self._got: Any = None
        self._error: BaseException | None = None
        self.seconds = 0.0  # how long the call took, once it ended

    def start(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Begin ``fn(conn, *args, **kwargs)`` on a new autocommit connection (once; later calls do nothing)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._call, args=(fn, args, kwargs), name=self._name, daemon=True)
            self._thread.start()

    def _call(self, fn: Callable[..., Any], args: tuple, kwargs: dict) -> None:
        t = time.perf_counter()
        try:
            with psycopg.connect(self._dsn, autocommit=True) as conn:
                self._got = fn(conn, *args, **kwargs)
        except BaseException as exc:  # handed to the caller of result()
            self._error = exc
        self.seconds = time.perf_counter() - t

    @property
    def started(self) -> bool:
        return self._thread is not None

    def result(self) -> Any:
        """What the call returned (None when never started); raises what it raised."""
        if self._thread is None:
            return None
        self._thread.join()
        if self._error is not None:
            raise self._error
        got, self._got = self._got, None  # handed over: this object keeps no reference
        return got

    def discard(self) -> None:
        """Wait for a started call to end and drop what it returned or raised."""
        if self._thread is not None:
            self._thread.join()
        self._got = self._error = None


class TerrainRead:
    """The whole terrain of a run (:func:`fetch_lr_arrays`, ``local=False``) read on two connections
    of its own: the faces from :meth:`start` (as the worker begins writing), the points from
    :meth:`start_points` (once the write is done), so the two scans overlap each other and the
    write without the points' arrays filling beside the write's buffers.

    Why two: the read is the server's scan of the faces' heap (10 M rows of ~280 B with their
    geometry and corners: 2.8 GB; the id and corner columns alone took 5.1–6.2 s to COPY to
    /dev/null at load 6, the points 3.0 s), so a second server process on the second core
    hides the points' scan. The version is the one the faces' connection found, for both.

    Before any of that, the faces' connection looks the version up in the client's terrain
    cache (:mod:`collar.terrain_cache`, keyed by :func:`collar.db.terrain.terrain_key`): when
    it holds the version no faces are read, and the points' turn (after the write) maps the
    entry instead of scanning (mapped during the write, its 300 MB at 1 M came on top of the
    write's buffers: peak RSS 1.38 GB against 1.20 GB, same run); an entry found damaged
    then reads both from the database there. :attr:`source` says which it was. After a miss
    :meth:`result` stores what it read in the cache, in a thread (:meth:`wait_cached` joins
    it), so the next run on this version hits."""

    def __init__(self, dsn: str) -> None:
        self._faces, self._points = Aside(dsn, "terrain-faces"), Aside(dsn, "terrain-points")
        self._params: dict | None = None
        self._known = threading.Event()
        self._key: TerrainKey | None = None
        self._cached = False  # the cache holds the version (its key.json matched)
        self._hit: TerrainArrays | None = None
        self._late_faces: tuple[np.ndarray, np.ndarray] | None = None  # read after a damaged entry
        self._writer: threading.Thread | None = None
        self.source = ""  # "cache" or "database", once result() returned

    @property
    def started(self) -> bool:
        return self._faces.started

    def start(self, run: Run) -> None:
        """Begin reading the faces (the version fixed now: one published meanwhile changes nothing read)."""
        self._faces.start(self._read_faces, run)

    def start_points(self) -> None:
        """Begin reading the points (after :meth:`start`; :meth:`result` does it if nobody did)."""
        if self._faces.started:
            self._points.start(self._read_points)

    def _read_faces(self, conn: psycopg.Connection, run: Run) -> tuple[np.ndarray, np.ndarray] | None:
        try:
            params = _terrain_params(conn, run)
            if terrain_cache.cache_root() is not None:
                self._key = terrain_key(conn, run.lr_model_id, params["v"])
                self._cached = self._key is not None and terrain_cache.holds(self._key)
            self._params = params
        finally:
            self._known.set()
        if self._cached:
            return None
        return _fetch_by_ranges(conn, "faces", "face_id", _WHOLE_FACES, _FACE_COLS, self._params, np.int32)

    def _read_points(self, conn: psycopg.Connection) -> tuple[np.ndarray, np.ndarray] | None:
        self._known.wait()
        if self._params is None:  # the faces' read failed first: its error is the one to raise
            return None
        if self._cached and self._key is not None:
            self._hit = terrain_cache.read(self._key)
            if self._hit is not None:
                return None
            self._late_faces = _fetch_by_ranges(conn, "faces", "face_id", _WHOLE_FACES, _FACE_COLS, self._params,
                                                np.int32)
        return _fetch_by_ranges(conn, "points", "vertex_id", _WHOLE_POINTS, _POINT_COLS, self._params, np.float64)

    def result(self) -> tuple[MeshArrays, np.ndarray, np.ndarray] | None:
        """What :func:`fetch_lr_arrays` returns for the run (None when never started); raises what a read raised."""
        if not self._faces.started:
            return None
        self.start_points()
        try:
            read = self._faces.result()
        except BaseException:
            self._known.set()  # (the faces' connection may have failed before their read began)
            self._points.discard()
            raise
        got = self._points.result()
        hit, self._hit = self._hit, None
        if hit is not None:
            self.source = "cache"
            return MeshArrays(hit.points, hit.faces), hit.vertex_ids, hit.face_ids
        faces_read = read if read is not None else self._late_faces
        self._late_faces = None
        assert faces_read is not None and got is not None  # (no hit: both were read from the database)
        (faces, ids), (xyz, vids) = faces_read, got
        mesh = _indexed(xyz, faces, vids)
        self.source = "database"
        if self._key is not None:
            arrays = TerrainArrays(points=mesh.vertices, faces=mesh.faces, vertex_ids=vids, face_ids=ids)
            self._writer = threading.Thread(target=terrain_cache.write, args=(self._key, arrays),
                                            name="terrain-cache-write")
            self._writer.start()
        return mesh, vids, ids

    def wait_cached(self) -> None:
        """Wait for the cache write a miss started (it reads the arrays the export also reads)."""
        if self._writer is not None:
            self._writer.join()
            self._writer = None

    def discard(self) -> None:
        """Wait for started reads to end and drop what they returned or raised."""
        self._faces.discard()
        self._known.set()  # a points read waiting for the version must not wait forever
        self._points.discard()
        self._hit = self._late_faces = None
        self.wait_cached()


def read_terrain_aside(dsn: str) -> tuple[TerrainRead, Callable[[Run], None]]:
    """A :class:`TerrainRead` for the whole terrain of a run and the function that starts it for a
    run (its terrain version fixed: a version published meanwhile by ``apply`` changes nothing read)."""
    reader = TerrainRead(dsn)
    return reader, reader.start


def index_run_layers(conn: psycopg.Connection, run_id: int) -> None:
    """The GiST indexes of a finished run's layers (sql/layers.sql: ``model.index_run_layers``)."""
    conn.execute("SELECT model.index_run_layers(%s)", (run_id,))


_FACE_COLS = [("id", "int4"), ("v1", "int4"), ("v2", "int4"), ("v3", "int4")]
_POINT_COLS = [("id", "int4"), ("x", "float8"), ("y", "float8"), ("z", "float8")]
#: the terrain version's faces and points of one id range (:func:`collar.db.bulk.copy_out_ranges`);
#: the order is restored from the id, no index walk
_WHOLE_FACES = ("SELECT f.face_id, f.v1, f.v2, f.v3 FROM lr_model.faces f WHERE f.model_id = %(lr)s "
                "AND f.face_id >= %(range_lo)s AND f.face_id < %(range_hi)s AND model._alive(f.born, f.died, %(v)s)")
_WHOLE_POINTS = ("SELECT p.vertex_id, x, y, z FROM lr_model.points p WHERE model_id = %(lr)s "
                 "AND p.vertex_id >= %(range_lo)s AND p.vertex_id < %(range_hi)s AND born <= %(v)s")


def _fetch_local_faces(conn: psycopg.Connection, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3) int32 faces and (m,) int32 ids of the LR faces near the faces step 1 imported."""
    fc = copy_out(conn, """SELECT f.face_id, f.v1, f.v2, f.v3 FROM lr_model.faces f WHERE f.model_id = %(lr)s
        AND f.geom && (SELECT ST_Expand(ST_Extent(g.geom)::geometry,
                                 greatest(max(ST_XMax(g.geom) - ST_XMin(g.geom)), max(ST_YMax(g.geom) - ST_YMin(g.geom))))
                         FROM model.run_lr_faces s JOIN lr_model.faces g ON g.model_id = %(lr)s AND g.face_id = s.face_id
                        WHERE s.run_id = %(run)s)
        AND model._alive(f.born, f.died, %(v)s)""", _FACE_COLS, params, key="id")
    # the faces and their ids out of the fetched rows (the rows' fields are views: kept, they
    # would hold all 16 bytes per face for as long as the ids live)
    faces = np.column_stack([fc["v1"], fc["v2"], fc["v3"]])
    ids = fc["id"].copy()
    return faces, ids


def _fetch_by_ranges(conn: psycopg.Connection, table: str, key: str, query: str, cols: list[tuple[str, str]],
                     params: dict, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) values (the columns after the id) and (n,) int32 ids of ``query``, range by range.

    The arrays are allocated once for the id span and filled as each range arrives, so only one
    range's packed rows (~2 M, 32–56 MB) exist beside them. Dead rows in the span leave the tail
    unwritten: ``np.empty`` pages never touched take no memory, and the slice returned keeps them
    so (a copy would hold the arrays twice).
    """
    span = conn.execute(sql.SQL("SELECT min({k}), max({k}) FROM lr_model.{t} WHERE model_id = %s").format(
        k=sql.Identifier(key), t=sql.Identifier(table)), (params["lr"],)).fetchone()
    lo, hi = (0, -1) if span is None or span[0] is None else (int(span[0]), int(span[1]))
    values: np.ndarray = np.empty((hi - lo + 1, len(cols) - 1), dtype=dtype)
    ids = np.empty(hi - lo + 1, dtype=np.int32)
    n = 0
    for part in copy_out_ranges(conn, query, cols, params, key="id", lo=lo, hi=hi):
        k = len(part)
        ids[n:n + k] = part["id"]
        for j, (name, _) in enumerate(cols[1:]):
            values[n:n + k, j] = part[name]
        n += k
    return values[:n], ids[:n]


def write_results(conn: psycopg.Connection, run: Run, worker: str, *, vertices: dict[str, np.ndarray],
                  faces: np.ndarray, counts: dict, timings: dict, report: dict, warnings: int = 0,
                  invalid: str | None = None, progress: Callable[[float], None] | None = None,
                  layer_indexes: bool = True) -> bool:
    """Write the transition surface and set the run done, in one transaction.

    Returns False (writing nothing) when the run was cancelled or taken over meanwhile.
    ``vertices`` holds (N,) arrays x, y, z, z_low, z_high, dz, d_n, lambda, eps, origin, source_vertex_id.
    ``progress``: fraction written (rows sent, then the indexes and layers).
    ``warnings``: failed quality indicators (``model.runs.warnings``). ``invalid``: the message of a
    broken invariant — the rows are written for inspection, the run ends ``failed`` with it as
    ``error`` and no integrated view is created.
    ``layer_indexes``: build the GiST indexes of the results and their layers right after the
    commit (False: the caller does, e.g. with :class:`Aside` while it exports). They are not in
    the transaction: three GiST builds over the fresh rows were ~1/3 of a 100 k write (1.9 of
    4.7 s); the tables and layers answer without them meanwhile, by sequential scans.
    """
    m = sql.Identifier("model")
    rid = run.run_id
    t0 = time.perf_counter()
    with conn.transaction():
        row = conn.execute(LOCK_FOR_FINISH, (rid,)).fetchone()
        if row is None or row[0] != "running" or row[1] != worker:  # cancelled, taken over or deleted
            return False
        # one result set per run, enforced by the primary key of model.run_results (a second
        # writer for the same run id fails here with 23505, whatever the status said)
        conn.execute(RESULTS_WRITTEN, {"run_id": rid, "worker": worker})
        n = len(vertices["x"])
        xyz = np.column_stack([vertices["x"], vertices["y"], vertices["z"]])
        pts = new_partition(conn, m, "transition_points", f"r{rid}", "run_id", rid)
        cols = [("run_id", "int8", np.full(n, rid)), ("vertex_id", "int4", np.arange(n))]
        # NaN marks "undefined" in the arrays; the tables say NULL. A column undefined everywhere
        # (eps without simplification) is not sent, so it is NULL; the others are set NULL where
        # NaN afterwards, only where needed (the UPDATE of every row rewrote the whole table)
        undefined = {k for k in ("z_high", "dz", "eps") if np.isnan(vertices[k]).all()}
        cols += [(k, "float8", vertices[k]) for k in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")
                 if k not in undefined]
        cols += [("origin", "int2", vertices["origin"]), ("source_vertex_id", "int4", vertices["source_vertex_id"]),
                 ("geom", "bytes", pointz_ewkb(xyz, run.srid))]
        say = progress or (lambda f: None)
        copy_in(conn, pts, cols, progress=lambda f: say(0.3 * f))
        _nulls_for_undefined(conn, pts, vertices, undefined)
        fcs = new_partition(conn, m, "transition_faces", f"r{rid}", "run_id", rid)
        # the EWKB triangles per COPY chunk (1.75 M of them are 0.2 GB, their corners 0.13 GB more)
        copy_in(conn, fcs, [("run_id", "int8", np.full(len(faces), rid)), ("face_id", "int4", np.arange(len(faces))),
                            ("v1", "int4", faces[:, 0]), ("v2", "int4", faces[:, 1]), ("v3", "int4", faces[:, 2]),
                            ("geom", "bytes", lambda a, b: trianglez_ewkb(xyz.take(faces[a:b], axis=0), run.srid))],
                progress=lambda f: say(0.3 + 0.4 * f))
        for table, key in ((pts, "vertex_id"), (fcs, "face_id")):
            conn.execute(sql.SQL("ALTER TABLE {} ADD PRIMARY KEY (run_id, {})").format(table, sql.Identifier(key)))
        say(0.9)  # the GiST indexes come after the commit (index_run_layers)
        attach_partition(conn, m, "transition_points", pts, rid)
        attach_partition(conn, m, "transition_faces", fcs, rid)
        if invalid is None:  # a broken invariant: the rows stay for inspection, no layer is published
            create_run_layers(conn, rid, eps_max=(report.get("epsilon") or {}).get("value"),
                              stats=RunStats.of(vertices, len(faces)), indexes=False)
        # apply, read from the row (collar apply may set it while the run computes): the next
        # terrain version, in the transaction that says done, so a failed run publishes nothing
        if row[2] and invalid is None:
            from collar.db.connect import translate

            try:
                with conn.transaction():
                    counts = {**counts, "applied_version": scalar(conn, "SELECT model._apply_run(%s)", (rid,))}
            except psycopg.Error as exc:
                raise translate(exc) from exc
        timings = {**timings, "write_s": time.perf_counter() - t0}
        report = {**report, "timings": {**report.get("timings", {}), "write_s": timings["write_s"]}}
        conn.execute(FINISH if invalid is None else FINISH_INVALID,
                     {"run_id": rid, "counts": json.dumps(counts), "timings": json.dumps(timings),
                      "report": json.dumps(report, default=_json_default), "warnings": int(warnings),
                      "error": invalid})
    if layer_indexes or invalid is not None:  # (a failed run's rows are indexed for inspection here)
        index_run_layers(conn, rid)
    return True


def _nulls_for_undefined(conn: psycopg.Connection, pts: sql.Composable, vertices: dict[str, np.ndarray],
                         undefined: set[str]) -> None:
    """Set NULL where the written columns hold NaN (``source_vertex_id``: -1), in the rows that do."""
    sets: list[sql.Composable] = []
    where: list[sql.Composable] = []
    for k in ("z_high", "dz", "eps"):
        if k not in undefined and np.isnan(vertices[k]).any():
            sets.append(sql.SQL("{0} = CASE WHEN {0} = 'NaN' THEN NULL ELSE {0} END").format(sql.Identifier(k)))
            where.append(sql.SQL("{} = 'NaN'").format(sql.Identifier(k)))
    if (np.asarray(vertices["source_vertex_id"]) == -1).any():
        sets.append(sql.SQL("source_vertex_id = NULLIF(source_vertex_id, -1)"))
        where.append(sql.SQL("source_vertex_id = -1"))
    if sets:
        conn.execute(sql.SQL("UPDATE {} SET {} WHERE {}").format(pts, sql.SQL(", ").join(sets), sql.SQL(" OR ").join(where)))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))
