"""Borders in ``hr_model.borders``: snapped loops of HR vertex ids, with a geometry for QGIS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import psycopg
from psycopg import sql

from collar.borders import BorderLoops, read_geojson, snap_borders
from collar.db.connect import translate
from collar.db.meshes import export_mesh, model_info
from collar.errors import InputError
from collar.names import check_name
from collar.tolerance import DEFAULT, Tolerance


def store_borders(conn: psycopg.Connection, hr_name: str, loops: BorderLoops, hr_vertices: np.ndarray, *,
                  border_set: str = "default", source: str | None = None, replace: bool = False) -> int:
    """Write ``loops`` (indices = HR vertex ids) as border set ``border_set``; returns rows written."""
    info = model_info(conn, "hr", hr_name)
    try:
        with conn.transaction():
            exists = conn.execute("SELECT count(*) FROM hr_model.borders WHERE model_id = %s AND border_set = %s",
                                  (info.model_id, border_set)).fetchone()[0]
            if exists and not replace:
                raise InputError(f"HR model {hr_name!r} already has a border set {border_set!r}",
                                 hint="pass --replace to overwrite it, or --set to name another set")
            conn.execute("DELETE FROM hr_model.borders WHERE model_id = %s AND border_set = %s", (info.model_id, border_set))
            rows = [("outer", 0, loops.outer)] + [("inner", i, lp) for i, lp in enumerate(loops.inner)]
            for role, ordinal, loop in rows:
                xyz = hr_vertices[np.append(loop, loop[0])]
                conn.execute(
                    "INSERT INTO hr_model.borders (model_id, border_set, role, ordinal, vertex_ids, geom, source) "
                    "VALUES (%s, %s, %s, %s, %s, ST_SetSRID(ST_MakeLine(ARRAY(SELECT ST_MakePoint(x, y, z) "
                    "FROM unnest(%s::float8[], %s::float8[], %s::float8[]) WITH ORDINALITY AS p(x, y, z, i) ORDER BY i)), %s), %s)",
                    (info.model_id, border_set, role, ordinal, [int(v) for v in loop],
                     xyz[:, 0].tolist(), xyz[:, 1].tolist(), xyz[:, 2].tolist(), info.srid, source),
                )
    except psycopg.Error as exc:
        raise translate(exc) from exc
    if not conn.autocommit:
        conn.commit()
    return len(rows)


def load_borders_file(conn: psycopg.Connection, hr_name: str, path: str | Path | dict, *, border_set: str = "default",
                      replace: bool = False, tol: Tolerance = DEFAULT) -> BorderLoops:
    """Read GeoJSON borders, snap them to the HR model's vertices and edges, and store them."""
    check_name("border set", border_set)
    info = model_info(conn, "hr", hr_name)
    drawn = read_geojson(path, tol, srid=info.srid)
    if info.n_faces == 0:
        raise InputError(f"HR model {hr_name!r} has no faces: borders cannot follow its edges",
                         hint=f"reload it from a triangle mesh: collar load hr FILE.ply --name {hr_name} --replace")
    hr = export_mesh(conn, "hr", hr_name)
    loops = snap_borders(drawn, hr.vertices, hr.faces, tol)
    store_borders(conn, hr_name, loops, hr.vertices, border_set=border_set,
                  source=str(path) if not isinstance(path, dict) else "GeoJSON object", replace=replace)
    return loops


def drawn_layer_geojson(conn: psycopg.Connection, table: str) -> dict:
    """Borders drawn in QGIS into a PostGIS table (columns ``role`` and a line/polygon ``geom``)
    as a GeoJSON FeatureCollection, for :func:`load_borders_file`."""
    schema_name, _, name = table.rpartition(".")
    ident = sql.SQL("{}.{}").format(sql.Identifier(schema_name or "public"), sql.Identifier(name))
    try:
        rows = conn.execute(sql.SQL("SELECT role, ST_AsGeoJSON(geom)::json FROM {} ORDER BY role").format(ident)).fetchall()
    except psycopg.Error as exc:
        conn.rollback()
        raise InputError(f"cannot read borders from table {table}: {str(exc).strip().splitlines()[0]}",
                         hint="the table needs a text column role ('inner'/'outer') and a geometry column geom") from None
    return {"type": "FeatureCollection",
            "features": [{"type": "Feature", "properties": {"role": r}, "geometry": g} for r, g in rows]}


def fetch_loops(conn: psycopg.Connection, hr_model_id: int, border_set: str) -> BorderLoops:
    rows = conn.execute(
        sql.SQL("SELECT role, vertex_ids FROM hr_model.borders WHERE model_id = %s AND border_set = %s ORDER BY role, ordinal"),
        (hr_model_id, border_set)).fetchall()
    outer = [np.array(v, np.int64) for r, v in rows if r == "outer"]
    inner = [np.array(v, np.int64) for r, v in rows if r == "inner"]
    if len(outer) != 1 or not inner:
        raise InputError(f"border set {border_set!r} needs one outer and at least one inner border")
    return BorderLoops(inner=inner, outer=outer[0])
