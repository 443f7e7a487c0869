"""Reading a finished run back: the transition surface, the integrated model, the report."""

from __future__ import annotations

from typing import Any

import numpy as np
import psycopg
from psycopg.rows import dict_row

from collar.db.bulk import copy_out
from collar.mesh import TriMesh

_FLOAT_COLUMNS = ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")


def run_row(conn: psycopg.Connection, run_id: int) -> dict[str, Any] | None:
    """The run's row of ``model.runs`` (None when there is no such run)."""
    return conn.cursor(row_factory=dict_row).execute("SELECT * FROM model.runs WHERE run_id = %s", (run_id,)).fetchone()


def fetch_transition(conn: psycopg.Connection, run_id: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Vertex columns (N,) and faces (F, 3) int64 of a finished run (NULLs come back as NaN / -1)."""
    cols = [(c, "float8") for c in _FLOAT_COLUMNS] + [("origin", "int2"), ("source_vertex_id", "int8")]
    select = ", ".join([f"coalesce({c}, 'NaN')" if c in ("z_high", "dz", "eps") else c for c in _FLOAT_COLUMNS]
                       + ["origin", "coalesce(source_vertex_id, -1)::int8"])
    pts = copy_out(conn, f"SELECT {select} FROM model.transition_points WHERE run_id = %s ORDER BY vertex_id",
                   cols, (run_id,))
    fcs = copy_out(conn, "SELECT v1, v2, v3 FROM model.transition_faces WHERE run_id = %s ORDER BY face_id",
                   [("v1", "int4"), ("v2", "int4"), ("v3", "int4")], (run_id,))
    vertices = {c: pts[c].astype(np.float64) for c in _FLOAT_COLUMNS}
    vertices["origin"] = pts["origin"].astype(np.uint8)
    vertices["source_vertex_id"] = pts["source_vertex_id"].astype(np.int64)
    faces = np.column_stack([fcs["v1"], fcs["v2"], fcs["v3"]]).astype(np.int64)
    return vertices, faces


def transition_mesh(vertices: dict[str, np.ndarray], faces: np.ndarray) -> TriMesh:
    """The transition surface as a PLY-ready mesh: x, y, z plus per-vertex attributes."""
    extra = {k: vertices[k] for k in ("z_low", "z_high", "dz", "d_n", "lambda")}
    if np.isfinite(vertices["eps"]).any():
        extra["eps"] = vertices["eps"]
    extra["origin"] = vertices["origin"].astype(np.uint8)
    return TriMesh(np.column_stack([vertices["x"], vertices["y"], vertices["z"]]), faces, extra)
