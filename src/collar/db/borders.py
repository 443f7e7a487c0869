"""Borders in ``hr_model.borders``: snapped loops of HR vertex ids, with a geometry for QGIS."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psycopg
from psycopg import sql
from psycopg.types.json import Jsonb

from collar.borders import BorderLoops, read_geojson, snap_borders
from collar.db.connect import scalar, translate
from collar.db.meshes import export_mesh, model_info
from collar.detect import Detection, DetectParams, detect_borders, footprint_borders
from collar.errors import InputError
from collar.mesh import TriMesh
from collar.names import check_name
from collar.tolerance import DEFAULT, Tolerance

#: the border set of automatic borders (collar borders detect, --borders auto, border_set => 'auto')
AUTO_SET = "auto"
_AUTO_LOCK = 0x6175746F  # advisory-lock class of claim-time detection ("auto")


def store_borders(conn: psycopg.Connection, hr_name: str, loops: BorderLoops, hr_vertices: np.ndarray, *,
                  border_set: str = "default", source: str | None = None, replace: bool = False,
                  params: dict | None = None) -> int:
    """Write ``loops`` (indices = HR vertex ids) as border set ``border_set``; returns rows written."""
    info = model_info(conn, "hr", hr_name)
    try:
        with conn.transaction():
            exists = scalar(conn, "SELECT count(*) FROM hr_model.borders WHERE model_id = %s AND border_set = %s",
                            (info.model_id, border_set))
            if exists and not replace:
                raise InputError(f"HR model {hr_name!r} already has a border set {border_set!r}",
                                 hint="pass --replace to overwrite it, or --set to name another set")
            conn.execute("DELETE FROM hr_model.borders WHERE model_id = %s AND border_set = %s", (info.model_id, border_set))
            rows = [("outer", 0, loops.outer)] + [("inner", i, lp) for i, lp in enumerate(loops.inner)]
            for role, ordinal, loop in rows:
                xyz = hr_vertices[np.append(loop, loop[0])]
                conn.execute(
                    "INSERT INTO hr_model.borders (model_id, border_set, role, ordinal, vertex_ids, geom, source, params) "
                    "VALUES (%s, %s, %s, %s, %s, ST_SetSRID(ST_MakeLine(ARRAY(SELECT ST_MakePoint(x, y, z) "
                    "FROM unnest(%s::float8[], %s::float8[], %s::float8[]) WITH ORDINALITY AS p(x, y, z, i) ORDER BY i)), %s), %s, %s)",
                    (info.model_id, border_set, role, ordinal, [int(v) for v in loop],
                     xyz[:, 0].tolist(), xyz[:, 1].tolist(), xyz[:, 2].tolist(), info.srid, source,
                     Jsonb(params) if params is not None else None),
                )
    except psycopg.Error as exc:
        raise translate(exc) from exc
    if not conn.autocommit:
        conn.commit()
    return len(rows)


def load_borders_file(conn: psycopg.Connection, hr_name: str, path: str | Path | dict, *, border_set: str = "default",
                      replace: bool = False, tol: Tolerance = DEFAULT, hr_mesh: TriMesh | None = None) -> BorderLoops:
    """Read GeoJSON borders, snap them to the HR model's vertices and edges, and store them.

    ``hr_mesh``: the mesh the model was just loaded from, when the caller holds it (``collar
    run``): it is what the model stores, vertex i as vertex_id i, so reading 2 M faces back
    (~1 s) is saved."""
    check_name("border set", border_set)
    info = model_info(conn, "hr", hr_name)
    drawn = read_geojson(path, tol, srid=info.srid)
    if info.n_faces == 0:
        raise InputError(f"HR model {hr_name!r} has no faces: borders cannot follow its edges",
                         hint=f"reload it from a triangle mesh: collar load hr FILE.ply --name {hr_name} --replace")
    hr = hr_mesh if hr_mesh is not None and hr_mesh.n_vertices == info.n_points and hr_mesh.n_faces == info.n_faces \
        else export_mesh(conn, "hr", hr_name)
    loops = snap_borders(drawn, hr.vertices, hr.faces, tol)
    store_borders(conn, hr_name, loops, hr.vertices, border_set=border_set,
                  source=str(path) if not isinstance(path, dict) else "GeoJSON object", replace=replace)
    return loops


@dataclass
class LayerPart:
    """One part of one row of a PostGIS layer, in the HR model's SRID."""

    table: str  # SCHEMA.TABLE
    key: str  # "gid=5" (+ " part 2" for a Multi* part)
    role: str | None
    geometry: dict  # GeoJSON

    @property
    def label(self) -> str:
        return f"{self.table} {self.key}"


def _layer_columns(conn: psycopg.Connection, table: str) -> tuple[str, str, str, int, str | None]:
    """(schema, name, geometry column, layer SRID, primary-key column or None) of a layer."""
    schema_name, _, name = table.rpartition(".")
    schema_name = schema_name or "public"
    found = conn.execute("SELECT to_regclass(%s)", (f'"{schema_name}"."{name}"',)).fetchone()
    if found is None or found[0] is None:
        raise InputError(f"table {schema_name}.{name} does not exist", hint="give the layer as SCHEMA.TABLE")
    cols = conn.execute("SELECT f_geometry_column, srid FROM geometry_columns WHERE f_table_schema = %s "
                        "AND f_table_name = %s ORDER BY f_geometry_column", (schema_name, name)).fetchall()
    if not cols:
        raise InputError(f"table {schema_name}.{name} has no geometry column",
                         hint="borders and footprints need a geometry column (any name, listed in geometry_columns)")
    if len(cols) > 1:
        named = [c for c in cols if c[0] == "geom"]
        if not named:
            raise InputError(f"table {schema_name}.{name} has {len(cols)} geometry columns "
                             f"({', '.join(c[0] for c in cols)})", hint="keep one geometry column, or name the one to use geom")
        cols = named
    pk = conn.execute("SELECT a.attname FROM pg_index i JOIN pg_attribute a ON a.attrelid = i.indrelid "
                      "AND a.attnum = ANY(i.indkey) WHERE i.indrelid = %s::regclass AND i.indisprimary",
                      (f'"{schema_name}"."{name}"',)).fetchall()
    return schema_name, name, cols[0][0], int(cols[0][1]), pk[0][0] if len(pk) == 1 else None


def read_layer(conn: psycopg.Connection, table: str, srid: int | None, *, ids: list[str] | None = None,
               with_role: bool = True) -> list[LayerPart]:
    """Rows of a layer drawn by GIS users: the geometry column found in ``geometry_columns``,
    reprojected from the layer's SRID to ``srid``, Multi* geometries split into parts, each part
    labelled by the row's primary key (``ids`` selects rows by it, compared as text)."""
    try:
        schema_name, name, gcol, layer_srid, pk = _layer_columns(conn, table)
        ident = sql.SQL("{}.{}").format(sql.Identifier(schema_name), sql.Identifier(name))
        key = sql.Identifier(pk) if pk else sql.SQL("ctid")
        srids = {r[0] for r in conn.execute(sql.SQL("SELECT DISTINCT ST_SRID({}) FROM {}").format(
            sql.Identifier(gcol), ident)).fetchall()} if layer_srid == 0 else {layer_srid}
        srid = next(iter(srids)) if srid is None and len(srids) == 1 else srid
        if srid is not None and srids - {srid} and (0 in srids or srid == 0):
            raise InputError(f"table {schema_name}.{name} is in SRID {', '.join(map(str, sorted(srids)))}, the HR model in "
                             f"SRID {srid}: one of them is unknown (0), so the layer cannot be reprojected",
                             hint="set the layer's SRID (UpdateGeometrySRID) or load the model with --srid")
        geom: sql.Composable = sql.Identifier(gcol)
        if srid is not None and srids != {srid}:
            geom = sql.SQL("ST_Transform({}, {})").format(geom, sql.Literal(srid))
        role = sql.SQL("role::text") if with_role else sql.SQL("NULL::text")
        where = sql.SQL("WHERE {}::text = ANY(%s)").format(key) if ids else sql.SQL("")
        q = sql.SQL("SELECT k, r, (d).path[1], ST_AsGeoJSON((d).geom)::json FROM (SELECT {key}::text AS k, {role} AS r, "
                    "ST_Dump({geom}) AS d FROM {t} {where}) s ORDER BY k, (d).path[1]").format(
            key=key, role=role, geom=geom, t=ident, where=where)
        rows = conn.execute(q, (list(ids),) if ids else None).fetchall()
    except psycopg.Error as exc:
        conn.rollback()
        msg = str(exc).strip().splitlines()[0]
        raise InputError(f"cannot read {table}: {msg}",
                         hint="drawn borders need a text column role ('inner'/'outer') and a geometry column"
                         if with_role else "footprints need a polygon geometry column") from None
    if ids:
        missing = sorted(set(ids) - {r[0] for r in rows})
        if missing:
            raise InputError(f"table {table} has no row with {pk or 'ctid'} = {', '.join(missing)}",
                             hint=f"--id takes values of the table's primary key ({pk or 'none: ctid'})")
    counts: dict[str, int] = {}
    for k, *_ in rows:
        counts[k] = counts.get(k, 0) + 1
    return [LayerPart(f"{schema_name}.{name}", f"{pk or 'ctid'}={k}" + (f" part {part}" if counts[k] > 1 else ""), r, g)
            for k, r, part, g in rows]


def drawn_layer_geojson(conn: psycopg.Connection, table: str, srid: int | None = None) -> dict:
    """Borders drawn in QGIS into a PostGIS table (a text column ``role`` and any one line or
    polygon geometry column, any SRID, Multi* allowed) as a GeoJSON FeatureCollection for
    :func:`load_borders_file`; every feature's ``id`` names its row by primary key. ``srid``: the
    HR model's (see :func:`model_srid`); None keeps the layer's own."""
    return {"type": "FeatureCollection", "name": f"table {table}",
            "features": [{"type": "Feature", "id": p.key, "properties": {"role": p.role}, "geometry": p.geometry}
                         for p in read_layer(conn, table, srid)]}


def model_srid(conn: psycopg.Connection, hr_name: str) -> int:
    return model_info(conn, "hr", hr_name).srid


def _lr_near(conn: psycopg.Connection, lr_name: str, hr: TriMesh, srid: int, version: int | None = None) -> TriMesh:
    """LR faces of terrain ``version`` (default the newest) whose box meets the HR patch's box
    (a national TIN is not read whole)."""
    info = model_info(conn, "lr", lr_name)
    if info.srid != srid:
        raise InputError(f"the LR model {lr_name!r} is in SRID {info.srid}, the HR model in SRID {srid}",
                         hint="load both models with the same --srid")
    lo, hi = hr.vertices[:, :2].min(axis=0), hr.vertices[:, :2].max(axis=0)
    f = conn.execute("SELECT v1, v2, v3 FROM lr_model.faces WHERE model_id = %s AND geom && "
                     "ST_MakeEnvelope(%s, %s, %s, %s, %s) "
                     "AND model._alive(born, died, coalesce(%s, model._newest_version(model_id)))",
                     (info.model_id, float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]), srid, version)).fetchall()
    faces = np.asarray(f, np.int64).reshape(-1, 3)
    ids = np.unique(faces)
    pts = conn.execute("SELECT vertex_id, x, y, z FROM lr_model.points WHERE model_id = %s AND vertex_id = ANY(%s) "
                       "ORDER BY vertex_id", (info.model_id, ids.tolist())).fetchall()
    xyz = np.asarray([r[1:] for r in pts], np.float64).reshape(-1, 3)
    return TriMesh(xyz, np.searchsorted(ids, faces))


def ensure_auto_borders(conn: psycopg.Connection, hr_model_id: int, lr_model_id: int, *,
                        sigma_h: float | None = None, lr_version: int | None = None) -> bool:
    """For a run queued with ``border_set => 'auto'``, at claim: detect the set ``auto`` unless it
    exists (detected ahead, perhaps edited in QGIS since: it is used as it is). True if detected."""
    with conn.transaction():
        # two workers claiming two 'auto' runs of one HR model: the second waits, then finds the set
        conn.execute("SELECT pg_advisory_xact_lock(%s, %s)", (_AUTO_LOCK, hr_model_id))
        exists = conn.execute("SELECT EXISTS (SELECT 1 FROM hr_model.borders WHERE model_id = %s AND border_set = %s)",
                              (hr_model_id, AUTO_SET)).fetchone()
        if exists and exists[0]:
            return False
        names = conn.execute("SELECT (SELECT name FROM hr_model.models WHERE model_id = %s), "
                             "(SELECT name FROM lr_model.models WHERE model_id = %s)",
                             (hr_model_id, lr_model_id)).fetchone()
        assert names is not None
        detect_and_store(conn, names[0], names[1], params=DetectParams(sigma_h=sigma_h), lr_version=lr_version)
    return True


def detect_and_store(conn: psycopg.Connection, hr_name: str, lr_name: str, *, border_set: str = AUTO_SET,
                     params: DetectParams | None = None, inner_from_table: str | None = None,
                     ids: list[str] | None = None, replace: bool = False, lr_version: int | None = None) -> Detection:
    """Detect the borders of an HR model over an LR model (or map footprints from a table onto
    it) and store them as ``border_set`` with ``source = 'auto'`` and the thresholds used. The
    set ``auto`` is always replaced (it is derived data); another set only with ``replace``."""
    p = params or DetectParams()
    info = model_info(conn, "hr", hr_name)
    hr = export_mesh(conn, "hr", hr_name)
    lr = _lr_near(conn, lr_name, hr, info.srid, lr_version)
    if inner_from_table:
        parts = read_layer(conn, inner_from_table, info.srid, ids=ids, with_role=False)
        rings = []
        for part in parts:
            if part.geometry.get("type") != "Polygon":
                raise InputError(f"{part.label} is a {part.geometry.get('type')}, not a polygon",
                                 hint="footprints are polygons (or multi-polygons) of the object's outline")
            rings.append((part.label, np.asarray(part.geometry["coordinates"][0], np.float64)[:, :2]))
        if not rings:
            raise InputError(f"table {inner_from_table} has no footprint rows", hint="add polygons or check --id")
        det = footprint_borders(hr.vertices, hr.faces, lr.vertices, lr.faces, rings, p)
        det.thresholds["footprints"] = {"table": inner_from_table, "ids": ids}
    else:
        det = detect_borders(hr.vertices, hr.faces, lr.vertices, lr.faces, p)
    det.thresholds["lr_model"] = lr_name
    det.thresholds["detected_objects"] = det.objects
    store_borders(conn, hr_name, BorderLoops(inner=det.inner, outer=det.outer), hr.vertices, border_set=border_set,
                  source="auto", replace=replace or border_set == AUTO_SET, params=det.thresholds)
    return det


def fetch_loops(conn: psycopg.Connection, hr_model_id: int, border_set: str) -> BorderLoops:
    rows = conn.execute(
        sql.SQL("SELECT role, vertex_ids FROM hr_model.borders WHERE model_id = %s AND border_set = %s ORDER BY role, ordinal"),
        (hr_model_id, border_set)).fetchall()
    outer = [np.array(v, np.int64) for r, v in rows if r == "outer"]
    inner = [np.array(v, np.int64) for r, v in rows if r == "inner"]
    if len(outer) != 1 or not inner:
        raise InputError(f"border set {border_set!r} needs one outer and at least one inner border")
    return BorderLoops(inner=inner, outer=outer[0])
