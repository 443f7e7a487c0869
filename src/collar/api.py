"""A Python API for ETL code: load, build, wait, apply, and read results as SQLAlchemy tables.

Every function takes an SQLAlchemy ``Engine`` or ``Connection`` (dialect ``postgresql+psycopg``)
or a psycopg 3 connection, so it fits an Airflow/Prefect task that already holds one. Work is
committed before a function returns (as the CLI does): a task can be retried from the top.
Results are plain SQLAlchemy tables with GeoAlchemy2 geometry columns, so ``select(...)`` and
``geoalchemy2.shape.to_shape`` work on them. The CLI's ``versions``, ``revert``, ``apply`` and
``run`` commands go through these functions.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import psycopg
import sqlalchemy as sa
from geoalchemy2 import Geometry

from collar.db import runs as q
from collar.db import versions as db_versions
from collar.errors import CollarError, InputError, RunFailedError

Bind = sa.Engine | sa.Connection | psycopg.Connection

__all__ = ["Bind", "metadata", "runs", "transition_points", "transition_faces", "lr_faces", "lr_versions",
           "load_model", "load_borders", "build", "wait", "run_error", "apply_run", "versions", "check_versions", "revert",
           "integrated_view"]

metadata = sa.MetaData()

#: model.runs: one row per transition run (status, progress, counts, report, lr_version, apply)
runs = sa.Table(
    "runs", metadata,
    sa.Column("run_id", sa.BigInteger, primary_key=True), sa.Column("hr_model_id", sa.BigInteger),
    sa.Column("lr_model_id", sa.BigInteger), sa.Column("border_set", sa.Text), sa.Column("srid", sa.Integer),
    sa.Column("params", sa.JSON), sa.Column("status", sa.Text), sa.Column("progress", sa.Float),
    sa.Column("step", sa.Text), sa.Column("error", sa.Text), sa.Column("error_code", sa.Text),
    sa.Column("counts", sa.JSON), sa.Column("timings", sa.JSON), sa.Column("report", sa.JSON),
    sa.Column("worker", sa.Text), sa.Column("attempts", sa.Integer), sa.Column("apply", sa.Boolean),
    sa.Column("lr_version", sa.Integer), sa.Column("created_at", sa.DateTime(timezone=True)),
    sa.Column("started_at", sa.DateTime(timezone=True)), sa.Column("finished_at", sa.DateTime(timezone=True)),
    schema="model",
)

#: model.transition_points: the transition surface's vertices with every step's attributes
transition_points = sa.Table(
    "transition_points", metadata,
    sa.Column("run_id", sa.BigInteger, primary_key=True), sa.Column("vertex_id", sa.Integer, primary_key=True),
    *[sa.Column(c, sa.Float) for c in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")],
    sa.Column("origin", sa.SmallInteger), sa.Column("source_vertex_id", sa.Integer),
    sa.Column("geom", Geometry("POINTZ", srid=-1, spatial_index=False)),
    schema="model",
)

#: model.transition_faces: the transition surface's triangles (POLYGON Z)
transition_faces = sa.Table(
    "transition_faces", metadata,
    sa.Column("run_id", sa.BigInteger, primary_key=True), sa.Column("face_id", sa.Integer, primary_key=True),
    sa.Column("v1", sa.Integer), sa.Column("v2", sa.Integer), sa.Column("v3", sa.Integer),
    sa.Column("geom", Geometry("POLYGONZ", srid=-1, spatial_index=False)),
    schema="model",
)

#: lr_model.faces: every face of every version of the LR terrains (version v: born <= v < died)
lr_faces = sa.Table(
    "faces", metadata,
    sa.Column("model_id", sa.BigInteger, primary_key=True), sa.Column("face_id", sa.Integer, primary_key=True),
    sa.Column("v1", sa.Integer), sa.Column("v2", sa.Integer), sa.Column("v3", sa.Integer),
    sa.Column("born", sa.Integer), sa.Column("died", sa.Integer), sa.Column("part", sa.SmallInteger),
    sa.Column("run_id", sa.BigInteger),
    sa.Column("geom", Geometry("POLYGONZ", srid=-1, spatial_index=False)),
    schema="lr_model",
)

#: lr_model.versions: one row per terrain version
lr_versions = sa.Table(
    "versions", metadata,
    sa.Column("model_id", sa.BigInteger, primary_key=True), sa.Column("version", sa.Integer, primary_key=True),
    sa.Column("kind", sa.Text), sa.Column("run_id", sa.BigInteger), sa.Column("hr_model", sa.Text),
    sa.Column("reverted_to", sa.Integer),
    sa.Column("faces_added", sa.BigInteger), sa.Column("faces_removed", sa.BigInteger),
    sa.Column("points_added", sa.BigInteger), sa.Column("n_faces", sa.BigInteger), sa.Column("seconds", sa.Float),
    sa.Column("created_at", sa.DateTime(timezone=True)),
    schema="lr_model",
)


@contextmanager
def _psycopg(bind: Bind) -> Iterator[psycopg.Connection]:
    """The psycopg connection under ``bind``; commits what the caller did when it returns."""
    if isinstance(bind, psycopg.Connection):
        yield bind
        if not bind.autocommit:
            bind.commit()
        return
    if isinstance(bind, sa.Engine):
        with bind.connect() as conn, _psycopg(conn) as pg:
            yield pg
        return
    raw = bind.connection.driver_connection
    if not isinstance(raw, psycopg.Connection):
        raise CollarError("collar.api needs the psycopg 3 driver",
                          hint="create the engine with a postgresql+psycopg:// URL")
    bind.commit()  # end SQLAlchemy's own transaction: the work below commits on its own
    yield raw
    if not raw.autocommit:
        raw.commit()


def load_model(bind: Bind, kind: str, path: str | Path, name: str, *, srid: int = 0, replace: bool = False,
               drop_degenerate: bool = False) -> int:
    """Load a PLY as HR or LR model ``name`` (published in one transaction, see
    ``collar.db.meshes.load_mesh``); returns its model id."""
    from collar.db.meshes import load_mesh
    from collar.ply import read_ply

    mesh = read_ply(Path(path), drop_degenerate=drop_degenerate)
    with _psycopg(bind) as conn:
        return load_mesh(conn, kind, mesh, name, srid=srid, source_file=str(path), replace=replace).model_id


def load_borders(bind: Bind, hr_model: str, path: str | Path, *, border_set: str = "default", replace: bool = True) -> None:
    """Load a GeoJSON border file onto HR model ``hr_model`` (snapped to its vertices)."""
    from collar.db.borders import load_borders_file

    with _psycopg(bind) as conn:
        load_borders_file(conn, hr_model, Path(path), border_set=border_set, replace=replace)


def build(bind: Bind, hr_model: str, lr_model: str, *, apply: bool = False, **params: Any) -> int:
    """Queue a transition run (``model.build_transition``); returns its id at once (step 1 runs at claim)."""
    with _psycopg(bind) as conn:
        return q.build_transition(conn, hr_model, lr_model, apply=apply, **params)


def wait(bind: Bind, run_id: int, *, timeout: float = 3600.0, poll: float = 2.0) -> dict[str, Any]:
    """Block until run ``run_id`` is done (returns its row) or raise.

    Woken by the workers' NOTIFY, polling every ``poll`` seconds besides. A run that failed on bad
    input raises :class:`~collar.errors.InputError` (exit 2 in the CLI), any other failure or a
    cancellation :class:`~collar.errors.RunFailedError`, and a timeout ``RunFailedError`` too.
    """
    from collar.db.results import run_row

    with _psycopg(bind) as conn:
        was = conn.autocommit
        conn.autocommit = True
        try:
            q.listen(conn)
            deadline = time.monotonic() + timeout
            while True:
                row = run_row(conn, run_id)
                if row is None:
                    raise CollarError(f"run {run_id} does not exist")
                if row["status"] == "done":
                    return row
                if row["status"] in ("failed", "cancelled"):
                    raise run_error(row)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RunFailedError(f"run {run_id} did not finish within {timeout:.0f} s (it is {row['status']})",
                                         hint="is a worker running? start one with: collar worker")
                for _ in conn.notifies(timeout=min(poll, left), stop_after=1):
                    pass
        finally:
            q.unlisten(conn)
            conn.autocommit = was


def run_error(row: dict) -> CollarError:
    """The error a failed or cancelled run stands for: bad input found by step 1 at claim keeps its
    input-error class (exit 2, as when build_transition itself refused); anything else is a failed run."""
    text = f"run {row['run_id']} {row['status']}: {row['error'] or row['step']}"
    code = row.get("error_code") or ""
    if row["status"] == "failed" and code.startswith(("CL", "22")):
        err: CollarError = InputError(text)
        err.sqlstate = code
        return err
    return RunFailedError(text)


def apply_run(bind: Bind, run_id: int) -> int | None:
    """Publish finished run ``run_id`` as the next terrain version (returned), or mark a queued or
    running run to publish when it succeeds (returns None)."""
    with _psycopg(bind) as conn:
        return db_versions.apply_run(conn, run_id)


def versions(bind: Bind, lr_model: str) -> list[dict[str, Any]]:
    """The versions of LR terrain ``lr_model`` (``model.versions``), oldest first."""
    with _psycopg(bind) as conn:
        return db_versions.list_versions(conn, lr_model)


def check_versions(bind: Bind, lr_model: str) -> list[dict[str, Any]]:
    """Every version of ``lr_model`` checked as stored (``model.check_versions``): ``ok``, the faces
    whose points are not at their corners, the open seam edges, and a repair ``hint`` when not ok."""
    with _psycopg(bind) as conn:
        return db_versions.check_versions(conn, lr_model)


def revert(bind: Bind, lr_model: str, version: int) -> int:
    """Make version ``version`` of ``lr_model`` the newest again (as a new version, returned)."""
    with _psycopg(bind) as conn:
        return db_versions.revert_model(conn, lr_model, version)


def integrated_view(run_id: int) -> sa.Table:
    """The view ``model.run_<id>_integrated`` of a finished run (zone B + transition + HR object)."""
    name = f"run_{int(run_id)}_integrated"
    if (key := f"model.{name}") in metadata.tables:
        return metadata.tables[key]
    return sa.Table(name, metadata, sa.Column("ogc_fid", sa.BigInteger, primary_key=True), sa.Column("part", sa.Text),
                    sa.Column("part_code", sa.SmallInteger), sa.Column("face_id", sa.Integer), sa.Column("geom", Geometry("POLYGONZ", srid=-1, spatial_index=False)),
                    schema="model")
