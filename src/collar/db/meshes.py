"""Meshes in and out of ``hr_model`` / ``lr_model``: registry row, points and faces by binary COPY.

A load is published in one transaction (its tables filled and indexed before it): a reader sees
the whole model or none of it, and a failure leaves no half-loaded model behind.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import psycopg
from psycopg import pq, sql

from collar.db.bulk import attach_partition, copy_in, copy_out, new_partition
from collar.db.connect import scalar, translate
from collar.db.geometry import pointz_ewkb, trianglez_ewkb
from collar.db.layers import create_model_layers
from collar.db.parallel import SideConnection
from collar.db.problems import store_mesh_problems
from collar.errors import InputError, MeshError, ModelBusyError, ModelExistsError, ModelNotFoundError
from collar.mesh import ProblemSites, TriMesh, log_mesh_problems, mesh_problem_sites
from collar.names import check_name
from collar.ply import FACE_EXTRAS, VERTEX_EXTRAS

log = logging.getLogger(__name__)

Column = np.ndarray | Callable[[int, int], np.ndarray]

KINDS = ("hr", "lr")
# the extra properties are the PLY reader's; this only says which column type holds each
_PG_KIND = {"u1": "int2", "f4": "float4"}  # PostgreSQL has no unsigned byte
_VERTEX_EXTRA_KIND = {k: _PG_KIND[t] for k, t in VERTEX_EXTRAS.items()}
_FACE_EXTRA_KIND = {k: _PG_KIND[t] for k, t in FACE_EXTRAS.items()}


@dataclass(frozen=True)
class ModelInfo:
    model_id: int
    name: str
    srid: int
    n_points: int
    n_faces: int
    source_file: str | None


def schema(kind: str) -> str:
    if kind not in KINDS:
        raise InputError(f"model kind must be 'hr' or 'lr', got {kind!r}")
    return f"{kind}_model"


#: session settings of a load (per transaction on the caller's connection, for the session on the
#: second one, which is the load's own). The sorted GiST build of gist_geometry_ops_2d and the
#: keys sort in maintenance_work_mem: the GiST sort of a 10M-face LR holds ~560 MB, so at 512 MB
#: it spilled 280 MB to disk (24.5 s against 20.8 s at 1.5 GB, same table, load average 4); 1 GB
#: keeps it in memory, and is only taken while an index sorts (two at once during a load's index
#: phase: ~1.2 GB). Tables and indexes made in the transaction that fills them are not WAL-logged
#: row by row only with wal_level=minimal, a cluster-wide choice (db/cluster.py);
#: synchronous_commit=off spares the fsync wait at each of the load's commits.
LOAD_SETTINGS = {"maintenance_work_mem": "1GB", "synchronous_commit": "off"}

#: faces from which a load builds its indexes on a second connection (below, the second backend
#: and its connection, ~10-20 ms, are more than the builds it would overlap)
PARALLEL_MIN_FACES = 100_000

# shares of a load's time, for the progress callback (measured at 10M LR faces, load average
# 3.8: points' COPY 5.1 s, faces' 27.8 s, keys 7.8 s, the two GiST indexes 18.6 + 11.0 s,
# attach 2.4 s, ANALYZE 1.3 s; the index builds run two at a time, so their phase is shorter)
_LOAD_SHARES = {"points": 0.08, "faces": 0.46, "indexes": 0.38, "publish": 0.08}

Fraction = Callable[[float], None]


def load_mesh(
    conn: psycopg.Connection,
    kind: str,
    mesh: TriMesh,
    name: str,
    *,
    srid: int = 0,
    source_file: str | None = None,
    replace: bool = False,
    cascade: bool = False,
    progress: Fraction | None = None,
) -> ModelInfo:
    """Store ``mesh`` as model ``name`` and return its registry row; readers see all of it or nothing.

    Staged (see docs/performance.md, "collar load"): the points and the faces are copied into
    tables of their own (``points_mN`` / ``faces_mN`` for a model id N reserved up front, not
    attached, readable by their owner only), each committed; their keys and GiST indexes are
    built two at a time, on ``conn`` and on a second connection like it, and the tables analysed;
    then one transaction registers the model (dropping the one it replaces), attaches the tables
    and makes the layers. Until that commit no reader sees the model, or a replaced model change;
    a failure at any step drops the staged tables, and a load killed meanwhile leaves tables that
    the next load of the kind drops (``model.drop_abandoned_loads``).

    ``replace`` drops a model of that name first; one with runs only with ``cascade`` (which
    deletes the runs too), never one with a queued or running run (``model.drop_model``).
    ``progress`` gets the fraction of the load done (rows copied, indexes built). The load
    commits what ``conn`` had open first (its tables are committed before they are indexed).
    """
    check_name(f"{kind.upper()} model", name)
    schema(kind)
    mesh.validate()
    if mesh.n_faces == 0:
        raise MeshError(f"{kind.upper()} model {name!r} has no faces ({mesh.n_vertices} vertices only)",
                        hint="collar needs a triangle mesh; a point cloud must be triangulated first")
    vprops = [k for k in _VERTEX_EXTRA_KIND if k in mesh.vertex_data]
    fprops = [k for k in _FACE_EXTRA_KIND if k in mesh.face_data]
    if not conn.autocommit and conn.info.transaction_status != pq.TransactionStatus.IDLE:
        conn.commit()
    load = _Load(conn, kind, name, srid, progress)
    # the defect scan (sorts of 3 edge keys per face: ~9 s of a 10M-face load at load average 2)
    # runs in a thread while the rows are copied; numpy's sorts release the GIL, and the COPY's
    # cost is mostly the server's parsing of the geometries on another core
    # (a failed load does not wait for it)
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="collar-mesh-problems")
    try:
        load.begin(replace, cascade)
        scan = pool.submit(mesh_problem_sites, mesh)
        side = SideConnection(conn, LOAD_SETTINGS, role=load.role, inline=mesh.n_faces < PARALLEL_MIN_FACES)
        try:
            load.stage(mesh, vprops, fprops, side)
        except psycopg.errors.QueryCanceled:  # by the side connection, on its own failure: say that one
            if side.error is not None:
                raise side.error from None
            raise
        finally:
            side.close()
        sites = scan.result()
        log_mesh_problems(f"{kind.upper()} model {name!r}", sites)
        load.publish(mesh, source_file, vprops + [f"face_{p}" for p in fprops], sites, replace, cascade)
    except psycopg.Error as exc:
        raise translate(exc) from exc
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        load.end()
    return ModelInfo(load.model_id, name, srid, mesh.n_vertices, mesh.n_faces, source_file)


class _Load:
    """One model load's steps on the caller's connection (see :func:`load_mesh`)."""

    def __init__(self, conn: psycopg.Connection, kind: str, name: str, srid: int, progress: Fraction | None) -> None:
        self.conn, self.kind, self.name, self.srid = conn, kind, name, srid
        self.s = sql.Identifier(schema(kind))
        self.model_id = 0
        self.role = ""
        self.published = False
        self._locks: list[tuple[int, str]] = []
        self.report = _phases(progress)
        self.points: sql.Composed = sql.Composed([])
        self.faces: sql.Composed = sql.Composed([])

    def begin(self, replace: bool, cascade: bool) -> None:
        """Refuse at once what the load would be refused at its end; reserve the model id."""
        conn = self.conn
        with conn.transaction():
            self._lock(_LOAD_LOCK_CLASS, f"{self.kind}:{self.name}", busy=True)
            self.role = str(scalar(conn, "SELECT current_user"))
            conn.execute("SELECT model.drop_abandoned_loads(%s)", (self.kind,))
            old = conn.execute(sql.SQL("SELECT model_id FROM {}.models WHERE name = %s").format(self.s), (self.name,)).fetchone()
            if old and not replace:
                raise _exists(self.kind, self.name)
            if old:  # what model.drop_model refuses at the publication, refused before the COPY
                conn.execute("SELECT model._runs_in_the_way(%s, %s, %s, %s)", (self.kind, old[0], self.name, cascade))
            conn.execute("SELECT model._require_srid(%s, %s)", (self.srid, self.name))
            self.model_id = int(scalar(conn, "SELECT nextval(pg_get_serial_sequence(%s, 'model_id'))",
                                       (f"{schema(self.kind)}.models",)))
            self._lock(STAGE_LOCK_CLASS, f"{self.kind}:{self.model_id}")
        self.points, self.faces = (sql.SQL("{}.{}").format(self.s, sql.Identifier(f"{t}_m{self.model_id}"))
                                   for t in ("points", "faces"))

    def stage(self, mesh: TriMesh, vprops: list[str], fprops: list[str], side: SideConnection) -> None:
        """Both tables filled and committed, their indexes built two at a time, analysed."""
        conn, points, faces = self.conn, self.points, self.faces
        steps = index_steps(self.kind, self.model_id, points, faces, self.srid)
        indexed = _Progress(self.report("indexes"), sum(w for *_, w in steps))
        with self._transaction():
            self._new_table("points")
            _copy_points(conn, points, self.model_id, mesh, self.srid, vprops, self.report("points"))
            self._srid_check(points)
        # the points' key on the side while the faces are copied here
        for where, stmt, w in steps:
            if where == "points":
                side.submit(stmt, indexed.add(w))
        with self._transaction():
            self._new_table("faces")
            if self.kind == "lr":
                _changed_faces_index(conn, faces)
            _copy_faces(conn, faces, self.model_id, mesh, self.srid, fprops, self.report("faces"))
            self._srid_check(faces)
        for where, stmt, w in steps:
            if where == "faces":
                side.submit(stmt, indexed.add(w))
        side.drain()
        with self._transaction():
            conn.execute(sql.SQL("ANALYZE {}").format(faces))

    def publish(self, mesh: TriMesh, source_file: str | None, properties: list[str], sites: ProblemSites,
                replace: bool, cascade: bool) -> None:
        """The one transaction readers see: old model dropped, registry row, keys, attach, layers."""
        conn, s, model_id = self.conn, self.s, self.model_id
        with self._transaction():
            conn.execute("SELECT pg_advisory_xact_lock(%s, hashtext(%s))", (_LOAD_LOCK_CLASS, f"{self.kind}:*"))
            old = conn.execute(sql.SQL("SELECT model_id FROM {}.models WHERE name = %s FOR UPDATE").format(s), (self.name,)).fetchone()
            if old and not replace:
                raise _exists(self.kind, self.name)
            if old:
                conn.execute("SELECT model.drop_model(%s, %s, cascade => %s)", (self.kind, self.name, cascade))
            conn.execute(
                sql.SQL("INSERT INTO {}.models (model_id, name, srid, source_file, properties, n_points, n_faces) "
                        "OVERRIDING SYSTEM VALUE VALUES (%s, %s, %s, %s, %s, %s, %s)").format(s),
                (model_id, self.name, self.srid, source_file, properties, mesh.n_vertices, mesh.n_faces))
            for table, part in (("points", self.points), ("faces", self.faces)):
                key = sql.Identifier(f"{table}_m{model_id}_pkey")
                conn.execute(sql.SQL("ALTER TABLE {} ADD CONSTRAINT {} PRIMARY KEY USING INDEX {}").format(part, key, key))
                attach_partition(conn, s, table, part, model_id)
            if self.kind == "hr":  # where they are: a build refuses those in its collar (CL032)
                store_mesh_problems(conn, model_id, self.srid, sites)
            create_model_layers(conn, self.kind, model_id, mesh.n_faces, mesh.n_vertices, mesh.vertices[:, :2])
        self.published = True
        self.report("publish")(1.0)

    def end(self) -> None:
        """Drop the staged tables of a load that did not publish; release the load's locks."""
        conn = self.conn
        if conn.closed:
            return  # the server released the locks; the next load drops the tables
        try:
            if conn.info.transaction_status == pq.TransactionStatus.INERROR or not conn.autocommit:
                conn.rollback()
            if self.model_id and not self.published:
                with conn.transaction():
                    conn.execute(sql.SQL("DROP TABLE IF EXISTS {}, {}").format(self.points, self.faces))
            for cls, key in reversed(self._locks):
                conn.execute("SELECT pg_advisory_unlock(%s, hashtext(%s))", (cls, key))
            if not conn.autocommit:
                conn.commit()
        except psycopg.Error as exc:  # the load's own error is the one to report
            log.warning("could not clean up after the load of %s model %r (%s); the next load does", self.kind, self.name, exc)

    def _lock(self, cls: int, key: str, *, busy: bool = False) -> None:
        """A session lock held until :meth:`end` (the load spans several transactions)."""
        row = self.conn.execute("SELECT pg_try_advisory_lock(%s, hashtext(%s))", (cls, key)).fetchone()
        if not (row and row[0]):
            if busy:
                raise ModelBusyError(
                    f"{self.kind.upper()} model {self.name!r} is being loaded by another session",
                    hint="wait for that load to finish (then --replace if you mean to overwrite it), or choose another --name",
                )
            raise ModelBusyError(f"{self.kind.upper()} model id {self.model_id} is held by another session",
                                 hint="retry the load")
        self._locks.append((cls, key))

    def _srid_check(self, table: sql.Composed) -> None:
        """The SRID check of a filled table, in the transaction that filled it (an ALTER TABLE
        there waited 1.8 s for the other connection's index build on the table, at 1M faces).
        Added NOT VALID: every row of the load was just written with that SRID by
        :func:`pointz_ewkb` / :func:`trianglez_ewkb`, and validating re-read the table (a full scan
        with a detoast of each geometry); rows added later (an apply) are checked all the same."""
        self.conn.execute(sql.SQL("ALTER TABLE {} ADD CHECK (ST_SRID(geom) = {}) NOT VALID").format(table, sql.Literal(self.srid)))

    def _new_table(self, table: str) -> None:
        part = new_partition(self.conn, self.s, table, f"m{self.model_id}", "model_id", self.model_id)
        # the schema's default privileges let readers see every table its owner makes; this one
        # only once it is attached (model.attach_partition grants it then)
        self.conn.execute(sql.SQL("REVOKE ALL ON {} FROM collar_reader").format(part))

    @contextmanager
    def _transaction(self) -> Iterator[None]:
        """A transaction of the load, with its settings (SET LOCAL: they end with it)."""
        with self.conn.transaction():
            for key, value in LOAD_SETTINGS.items():
                self.conn.execute("SELECT set_config(%s, %s, true)", (key, value))
            yield


def _exists(kind: str, name: str) -> ModelExistsError:
    return ModelExistsError(f"{kind.upper()} model {name!r} is already loaded",
                            hint="pass --replace to overwrite it, or choose another --name")


class _Progress:
    """The index phase's fraction, from weights of the builds done on either connection."""

    def __init__(self, report: Fraction, total: float) -> None:
        self._report, self._total, self._done = report, total, 0.0
        self._lock = threading.Lock()

    def add(self, weight: float) -> Callable[[], None]:
        def done() -> None:
            with self._lock:  # the side connection's thread reports too
                self._done += weight
                self._report(self._done / self._total if self._total else 1.0)
        return done


def _changed_faces_index(conn: psycopg.Connection, faces: sql.Composable) -> None:
    """The partial index of the faces a terrain version changed (lr_model_faces_changed_idx of
    migration 0009), made on the empty partition before its COPY, so the attach adopts it.

    Built by the attach instead, it scanned the whole filled partition for an index that holds
    no row of a load (every loaded face has born = 1, died NULL): 1.8 s of a 10M-face load; on
    the empty table each copied row costs one predicate test."""
    conn.execute(sql.SQL("CREATE INDEX ON {} (model_id, born, died) WHERE born > 1 OR died IS NOT NULL").format(faces))


#: first key of collar's two-key advisory locks on loads (any constant; "cl"): (class, "<kind>:<name>")
#: held by a load of that name, (class, "<kind>:*") by the transaction attaching (model.drop_model
#: takes it too). Two loads attaching partitions to the same parents deadlocked (each held the
#: RowExclusive lock of its registry insert while the other's ATTACH asked for ShareRowExclusive
#: on the registry, through the partitions' foreign key): 3 of 4 parallel loads failed. Only the
#: publication attaches, so the COPY and the index builds of loads of other names stay parallel.
_LOAD_LOCK_CLASS = 0x636C
#: (class, "<kind>:<model id>"): held by a load from the reservation of its model id until its
#: tables are attached or dropped; model.drop_abandoned_loads (sql/checks.sql) drops the tables of
#: ids nobody holds ("cm")
STAGE_LOCK_CLASS = 0x636D


def _phases(progress: Fraction | None) -> Callable[[str], Fraction]:
    """Per phase of a load, a callback mapping the phase's own fraction onto the whole load's."""
    starts: dict[str, float] = {}
    acc = 0.0
    for name, share in _LOAD_SHARES.items():
        starts[name], acc = acc, acc + share

    def phase(name: str) -> Fraction:
        lo, share = starts[name], _LOAD_SHARES[name]
        if progress is None:
            return lambda f: None
        report = progress
        return lambda f: report(min(1.0, lo + share * f))
    return phase


def index_steps(kind: str, model_id: int, points: sql.Composable, faces: sql.Composable,
                 srid: int) -> list[tuple[str, sql.Composed, float]]:
    """The keys, GiST indexes and statistics of a staged load: (table, statement, measured
    seconds at 10M LR faces), longest build first. The points' run on the second connection while
    the faces are copied; the faces' on both connections once the faces are committed, each
    taking the next as it comes free (the GiST on ``geom``, 18.6 s, on one; the layer's GiST and
    the faces' key, 11.0 + 4.8 s, on the other, on a quiet machine).

    Each build runs once over the filled table. The GiST indexes use gist_geometry_ops_2d, whose
    sortsupport gives a sorted bottom-up build (the box opclass, without one, took 5x as long per
    face). An LR model also gets the index its QGIS layer filters on (``geom`` cast to the layer's
    type). The keys are built as unique indexes (CREATE INDEX takes a SHARE lock, so builds on one
    table run at once; ADD PRIMARY KEY takes ACCESS EXCLUSIVE) and become the primary keys at
    publication (``USING INDEX``: no scan). The B-tree builds may also use parallel workers
    (``max_parallel_maintenance_workers``, db/cluster.py); the GiST builds cannot.
    """
    steps: list[tuple[str, sql.Composed, float]] = [
        ("points", sql.SQL("CREATE UNIQUE INDEX {} ON {} (model_id, vertex_id)").format(
            sql.Identifier(f"points_m{model_id}_pkey"), points), 2.9),
        ("points", sql.SQL("ANALYZE {}").format(points), 0.4),
        ("faces", sql.SQL("CREATE INDEX ON {} USING gist (geom)").format(faces), 18.6)]
    if kind == "lr":
        steps.append(("faces", sql.SQL("SELECT model._index_faces_layer({}, {}, {})").format(
            sql.Literal(kind), sql.Literal(model_id), sql.Literal(srid)), 11.0))
    steps.append(("faces", sql.SQL("CREATE UNIQUE INDEX {} ON {} (model_id, face_id)").format(
        sql.Identifier(f"faces_m{model_id}_pkey"), faces), 4.8))
    return steps


def _copy_points(conn: psycopg.Connection, table: sql.Composable, model_id: int, mesh: TriMesh, srid: int,
                 props: list[str], progress: Fraction) -> None:
    n = mesh.n_vertices
    v = mesh.vertices
    cols: list[tuple[str, str, Column]] = [
        ("model_id", "int8", np.full(n, model_id)),
        ("vertex_id", "int4", np.arange(n)),
        ("x", "float8", v[:, 0]),
        ("y", "float8", v[:, 1]),
        ("z", "float8", v[:, 2]),
    ]
    cols += [(p, _VERTEX_EXTRA_KIND[p], mesh.vertex_data[p]) for p in props]
    cols.append(("geom", "bytes", lambda a, b: pointz_ewkb(v[a:b], srid)))
    copy_in(conn, table, cols, progress=progress, freeze=True)  # a partition new in this transaction


def _copy_faces(conn: psycopg.Connection, table: sql.Composable, model_id: int, mesh: TriMesh, srid: int,
                props: list[str], progress: Fraction) -> None:
    m = mesh.n_faces
    if not m:
        progress(1.0)
        return
    f, v = mesh.faces, mesh.vertices
    cols: list[tuple[str, str, Column]] = [
        ("model_id", "int8", np.full(m, model_id)),
        ("face_id", "int4", np.arange(m)),
        ("v1", "int4", f[:, 0]),
        ("v2", "int4", f[:, 1]),
        ("v3", "int4", f[:, 2]),
    ]
    cols += [(p, _FACE_EXTRA_KIND[p], mesh.face_data[p]) for p in props]
    # corners and EWKB one chunk at a time (9 float8 + ~100 B of EWKB per face: 1.7 GB at 10M)
    cache: dict[tuple[int, int], np.ndarray] = {}

    def corners(a: int, b: int) -> np.ndarray:
        if (a, b) not in cache:
            cache.clear()
            cache[(a, b)] = v.take(f[a:b], axis=0)  # (k, 3, 3)
        return cache[(a, b)]

    def corner_column(i: int, j: int) -> Callable[[int, int], np.ndarray]:
        return lambda a, b: corners(a, b)[:, i, j]

    cols += [(f"{c}{axis}", "float8", corner_column(i, j)) for i, c in enumerate("abc") for j, axis in enumerate("xyz")]
    cols.append(("geom", "bytes", lambda a, b: trianglez_ewkb(corners(a, b), srid)))
    copy_in(conn, table, cols, progress=progress, freeze=True)  # a partition new in this transaction


def model_info(conn: psycopg.Connection, kind: str, name: str) -> ModelInfo:
    """The registry row of ``name``; for LR, ``dtm@N`` is the row of ``dtm`` (see :func:`lr_version`)."""
    s = sql.Identifier(schema(kind))
    if kind == "lr":
        name = _base_name(conn, name)
    row = conn.execute(
        sql.SQL("SELECT model_id, name, srid, n_points, n_faces, source_file FROM {}.models WHERE name = %s").format(s), (name,)
    ).fetchone()
    if row is None:
        raise ModelNotFoundError(f"{kind.upper()} model {name!r} not found", hint=f"load it first: collar load {kind} FILE.ply --name {name}")
    return ModelInfo(*row)


def list_models(conn: psycopg.Connection, kind: str) -> list[ModelInfo]:
    s = sql.Identifier(schema(kind))
    rows = conn.execute(sql.SQL("SELECT model_id, name, srid, n_points, n_faces, source_file FROM {}.models ORDER BY name").format(s))
    return [ModelInfo(*r) for r in rows]


def _base_name(conn: psycopg.Connection, name: str) -> str:
    """``dtm@3`` -> ``dtm`` (a model literally named ``x@3`` keeps its name)."""
    return str(scalar(conn, "SELECT name FROM model._split_version(%s)", (name,)))


def lr_version(conn: psycopg.Connection, name: str) -> tuple[int, int]:
    """(model id, version) of an LR model name: ``dtm`` is the newest version, ``dtm@N`` version N."""
    try:
        row = conn.execute("SELECT model_id, version FROM model.lr_version(%s)", (name,)).fetchone()
    except psycopg.Error as exc:
        conn.rollback()
        raise translate(exc) from exc
    if row is None:
        raise ModelNotFoundError(f"LR model {name!r} not found", hint=f"load it first: collar load lr FILE.ply --name {name}")
    return int(row[0]), int(row[1])


def export_mesh(conn: psycopg.Connection, kind: str, name: str) -> TriMesh:
    """Read model ``name`` back as a TriMesh (vertices in vertex_id order, faces in face_id order).

    An LR name means a terrain version (``dtm`` the newest, ``dtm@N``): its faces, and only the
    vertices they use, renumbered in vertex_id order, plus a face ``part`` (0 LR, 1 transition,
    2 HR object) once a run was applied to it.
    """
    if kind == "lr":
        return _export_lr_version(conn, name)
    info = model_info(conn, kind, name)
    s = sql.Identifier(schema(kind))
    props = scalar(conn, sql.SQL("SELECT properties FROM {}.models WHERE model_id = %s").format(s), (info.model_id,))
    vprops = [p for p in _VERTEX_EXTRA_KIND if p in props]
    fprops = [p for p in _FACE_EXTRA_KIND if f"face_{p}" in props]
    vcols = [("x", "float8"), ("y", "float8"), ("z", "float8")] + [(p, _VERTEX_EXTRA_KIND[p]) for p in vprops]
    pts = copy_out(conn, sql.SQL("SELECT {} FROM {}.points WHERE model_id = {} ORDER BY vertex_id").format(
        sql.SQL(", ").join(sql.Identifier(c) for c, _ in vcols), s, sql.Literal(info.model_id)), vcols)
    fcols = [("v1", "int4"), ("v2", "int4"), ("v3", "int4")] + [(p, _FACE_EXTRA_KIND[p]) for p in fprops]
    fcs = copy_out(conn, sql.SQL("SELECT {} FROM {}.faces WHERE model_id = {} ORDER BY face_id").format(
        sql.SQL(", ").join(sql.Identifier(c) for c, _ in fcols), s, sql.Literal(info.model_id)), fcols)
    vertices = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(np.float64)
    faces = np.column_stack([fcs["v1"], fcs["v2"], fcs["v3"]]).astype(np.int64) if len(fcs) else np.empty((0, 3), np.int64)
    vdata = {p: pts[p].astype(VERTEX_EXTRAS[p]) for p in vprops}
    fdata = {p: fcs[p].astype(FACE_EXTRAS[p]) for p in fprops}
    return TriMesh(vertices, faces, vdata, fdata)


def _zero_null(column: str, pg_type: str) -> sql.Composed:
    return sql.SQL("coalesce({}, 0)::{}").format(sql.Identifier(column), sql.SQL(pg_type))


def _export_lr_version(conn: psycopg.Connection, name: str) -> TriMesh:
    """One version of an LR terrain. Rows come unordered (a sequential scan; PostgreSQL sorting 10 M
    rows itself cost minutes on a loaded machine) and are put in id order here in O(n)."""
    model_id, version = lr_version(conn, name)
    info = model_info(conn, "lr", name)
    props = scalar(conn, "SELECT properties FROM lr_model.models WHERE model_id = %s", (model_id,))
    vprops = [p for p in _VERTEX_EXTRA_KIND if p in props]
    fprops = [p for p in _FACE_EXTRA_KIND if f"face_{p}" in props]
    fcols = [("id", "int4"), ("v1", "int4"), ("v2", "int4"), ("v3", "int4"), ("part", "int2")]
    fcols += [(p, _FACE_EXTRA_KIND[p]) for p in fprops]
    # NULL extras (faces an apply added) come back as 0: the COPY parser reads fixed-width columns
    fsel = [sql.Identifier("face_id")] + [sql.Identifier(c) for c, _ in fcols[1:5]] + [_zero_null(c, t) for c, t in fcols[5:]]
    fcs = copy_out(conn, sql.SQL("SELECT {} FROM lr_model.faces WHERE model_id = {} AND model._alive(born, died, {})").format(
        sql.SQL(", ").join(fsel), sql.Literal(model_id), sql.Literal(version)), fcols)
    fcs = fcs[np.argsort(fcs["id"], kind="stable")]
    face_vids = np.column_stack([fcs["v1"], fcs["v2"], fcs["v3"]]).astype(np.int64) if len(fcs) else np.empty((0, 3), np.int64)
    vcols = [("id", "int8"), ("x", "float8"), ("y", "float8"), ("z", "float8")] + [(p, _VERTEX_EXTRA_KIND[p]) for p in vprops]
    vsel = [sql.SQL("vertex_id::int8")] + [sql.Identifier(c) for c, _ in vcols[1:4]] + [_zero_null(c, t) for c, t in vcols[4:]]
    pts = copy_out(conn, sql.SQL("SELECT {} FROM lr_model.points WHERE model_id = {} AND born <= {}").format(
        sql.SQL(", ").join(vsel), sql.Literal(model_id), sql.Literal(version)), vcols)
    pts = pts[np.argsort(pts["id"], kind="stable")]
    ids = pts["id"].astype(np.int64)
    keep = np.ones(len(ids), dtype=bool)
    if version > 1:  # a version drops the vertices only its replaced faces used
        used = np.zeros(int(ids.max()) + 1 if len(ids) else 0, dtype=bool)
        used[face_vids.ravel()] = True
        keep = used[ids]
    index_of = np.full(int(ids.max()) + 1 if len(ids) else 0, -1, dtype=np.int64)
    index_of[ids[keep]] = np.arange(int(keep.sum()))
    vertices = np.column_stack([pts["x"], pts["y"], pts["z"]])[keep].astype(np.float64)
    faces = index_of[face_vids]
    vdata = {p: pts[p][keep].astype(VERTEX_EXTRAS[p]) for p in vprops}
    fdata = {p: fcs[p].astype(FACE_EXTRAS[p]) for p in fprops}
    if (fcs["part"] != 0).any():
        fdata["part"] = fcs["part"].astype(np.uint8)
    log.debug("exported %s version %s: %d faces", info.name, version, len(faces))
    return TriMesh(vertices, faces, vdata, fdata)


def export_mesh_by_id(conn: psycopg.Connection, kind: str, model_id: int) -> TriMesh:
    """:func:`export_mesh` of the model with id ``model_id`` (runs refer to models by id)."""
    s = sql.Identifier(schema(kind))
    row = conn.execute(sql.SQL("SELECT name FROM {}.models WHERE model_id = %s").format(s), (model_id,)).fetchone()
    if row is None:
        raise ModelNotFoundError(f"{kind.upper()} model id {model_id} not found", hint="was the model dropped during the run?")
    return export_mesh(conn, kind, row[0])
