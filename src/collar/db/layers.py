"""The layers GIS clients open: the per-model and per-run views of sql/layers.sql, their default
QGIS styles in ``public.layer_styles``, and what a QGIS project needs to know about them."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import psycopg
from psycopg.rows import dict_row

from collar.errors import InputError
from collar.gis.styles import GEOM_LINE, GEOM_POINT, GEOM_POLYGON, GEOMETRY_NAME, LayerFacts, Style, styles_for

if TYPE_CHECKING:
    from collar.gis.project import Crs

#: (what, wkb type, geometry type, style kind) of each per-run layer, drawing order top to bottom
RUN_LAYERS = (
    ("borders", "LineStringZ", GEOM_LINE, "borders"),
    ("transition_points", "PointZ", GEOM_POINT, "transition_points"),
    ("transition_faces", "PolygonZ", GEOM_POLYGON, "transition_faces"),
    ("integrated", "PolygonZ", GEOM_POLYGON, "integrated"),
)


@dataclass(frozen=True)
class Layer:
    """One layer view as a client sees it."""

    schema: str
    name: str
    wkb_type: str
    srid: int
    n_features: int  # -1: not counted
    extent: tuple[float, float, float, float] | None
    styles: tuple[Style, ...]
    title: str


def _row(cur: psycopg.Cursor) -> tuple[Any, ...]:
    """The one row a statement returns (an aggregate or a function call always returns one)."""
    row = cur.fetchone()
    assert row is not None
    return row


def _plan_area(extent: tuple[float, float, float, float] | None) -> float:
    return 0.0 if extent is None else max(extent[2] - extent[0], 0.0) * max(extent[3] - extent[1], 0.0)


def write_styles(conn: psycopg.Connection, schema: str, table: str, styles: list[Style] | tuple[Style, ...]) -> None:
    """Replace the styles of one layer in QGIS's layer_styles (QGIS opens the default one with the layer)."""
    conn.execute("DELETE FROM public.layer_styles WHERE f_table_catalog = current_database() AND f_table_schema = %s "
                 "AND f_table_name = %s AND f_geometry_column = 'geom'", (schema, table))
    for st in styles:
        conn.execute(
            "INSERT INTO public.layer_styles (f_table_catalog, f_table_schema, f_table_name, f_geometry_column, stylename, "
            "styleqml, useasdefault, description, type) "
            "VALUES (current_database(), %s, %s, 'geom', %s, XMLPARSE(DOCUMENT %s), %s, %s, %s)",
            (schema, table, st.name, st.qml, st.default, st.description, GEOMETRY_NAME[st.geometry]))


def create_model_layers(conn: psycopg.Connection, kind: str, model_id: int, n_faces: int, n_points: int,
                        xy: np.ndarray) -> list[str]:
    """The views of a freshly loaded model (sql/layers.sql) and their default styles; ``xy`` its plan coordinates."""
    names = _row(conn.execute("SELECT model.create_model_layers(%s, %s)", (kind, model_id)))[0]
    if kind == "lr":  # HR models get theirs from collar qgis (see sql/layers.sql)
        conn.execute("SELECT model.index_layers(%s, %s)", (kind, model_id))
    extent = (float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max())) if len(xy) else None
    area = _plan_area(extent)
    for qualified in names:
        schema, table = qualified.split(".", 1)
        what = table.rsplit("_", 1)[1]
        if what == "faces":
            facts = LayerFacts(f"{kind}_faces", n_faces, area)
        elif what == "points":
            facts = LayerFacts("points", n_points, area)
        else:
            facts = LayerFacts("borders", 0, area)
        write_styles(conn, schema, table, styles_for(facts))
    return names


@dataclass(frozen=True)
class RunStats:
    """What a run's styles need from its transition surface, when the writer holds the arrays:
    the aggregate over the rows it has just written cost ~1.2 s at 88 k vertices (a quarter
    of that write), for figures the arrays give in milliseconds."""

    n_points: int
    n_faces: int
    extent: tuple[float, float, float, float] | None  # plan box of the vertices
    dz_absmax: float | None  # None: dz undefined everywhere
    has_eps: bool

    @classmethod
    def of(cls, vertices: dict[str, np.ndarray], n_faces: int) -> RunStats:
        """From the writer's (N,) arrays x, y, dz, eps (NaN: undefined, NULL in the table)."""
        x, y = np.asarray(vertices["x"]), np.asarray(vertices["y"])
        dz = np.abs(np.asarray(vertices["dz"], dtype=np.float64))
        defined = ~np.isnan(dz)
        extent = (float(x.min()), float(y.min()), float(x.max()), float(y.max())) if len(x) else None
        return cls(len(x), int(n_faces), extent, float(dz[defined].max()) if defined.any() else None,
                   bool((~np.isnan(np.asarray(vertices["eps"], dtype=np.float64))).any()))

    @classmethod
    def stored(cls, conn: psycopg.Connection, run_id: int) -> RunStats:
        """The same figures of a run as its tables hold them."""
        n_pts, xmin, ymin, xmax, ymax, dz_absmax, has_eps = _row(conn.execute(
            """SELECT count(*), min(p.x), min(p.y), max(p.x), max(p.y), max(abs(p.dz)),
                      coalesce(bool_or(p.eps IS NOT NULL), false)
                 FROM model.transition_points p WHERE p.run_id = %s""", (run_id,)))
        n_faces = _row(conn.execute("SELECT count(*) FROM model.transition_faces WHERE run_id = %s", (run_id,)))[0]
        extent = None if xmin is None else (float(xmin), float(ymin), float(xmax), float(ymax))
        return cls(int(n_pts), int(n_faces), extent, None if dz_absmax is None else float(dz_absmax), bool(has_eps))


def create_run_layers(conn: psycopg.Connection, run_id: int, *, eps_max: float | None = None,
                      stats: RunStats | None = None, indexes: bool = True) -> list[str]:
    """The views of a run whose results were just written, and their default styles (same transaction).

    ``indexes``: with the layers' GiST indexes (False: the writer builds them after its commit,
    ``model.index_run_layers``).
    """
    fn = "model.create_run_layers" if indexes else "model._run_layer_views"
    names = _row(conn.execute(f"SELECT {fn}(%s)", (run_id,)))[0]
    write_run_styles(conn, run_id, eps_max=eps_max, stats=stats)
    return names


def write_run_styles(conn: psycopg.Connection, run_id: int, *, eps_max: float | None = None,
                     stats: RunStats | None = None) -> None:
    """Default styles of a run's layers, from what the run's results hold (Δz range; ε_max, else the report's).

    ``stats``: the figures of the transition surface, from the writer's arrays; read from the
    tables when not given (a project made for a run written earlier).
    """
    reported_eps, lr_faces, lr_area = _row(conn.execute(
        """SELECT (r.report -> 'epsilon' ->> 'value')::float8, m.n_faces,
                  ST_Area(ST_EstimatedExtent('lr_model', 'faces_m' || m.model_id, 'geom')::geometry)
             FROM model.runs r JOIN lr_model.models m ON m.model_id = r.lr_model_id WHERE r.run_id = %s""", (run_id,)))
    if stats is None:
        stats = RunStats.stored(conn, run_id)
    area = _plan_area(stats.extent)
    eps_max = eps_max or reported_eps
    eps = eps_max if stats.has_eps else None
    facts = {
        "integrated": LayerFacts("integrated", int(lr_faces) + stats.n_faces, float(lr_area or 0.0)),
        "borders": LayerFacts("borders", 0, area),
        "transition_faces": LayerFacts("transition_faces", stats.n_faces, area, eps, stats.dz_absmax),
        "transition_points": LayerFacts("transition_points", stats.n_points, area, eps, stats.dz_absmax),
    }
    for what, _, _, kind in RUN_LAYERS:
        write_styles(conn, "model", f"run_{run_id}_{what}", styles_for(facts[kind]))


def run_layers(conn: psycopg.Connection, run_id: int) -> tuple[dict, list[Layer]]:
    """The run row (with model names) and its layers with counts, extents and stored styles, for a project."""
    cur = conn.cursor(row_factory=dict_row)
    run = cur.execute(
        "SELECT r.run_id, r.status, r.srid, r.border_set, r.hr_model_id, r.lr_model_id, h.name AS hr_name, l.name AS lr_name "
        "FROM model.runs r JOIN hr_model.models h ON h.model_id = r.hr_model_id "
        "JOIN lr_model.models l ON l.model_id = r.lr_model_id WHERE r.run_id = %s", (run_id,)).fetchone()
    if run is None:
        err = InputError(f"run {run_id} does not exist", hint="list runs with: SELECT run_id, status FROM model.runs")
        err.sqlstate = "CL040"
        raise err
    if _row(conn.execute("SELECT to_regclass(%s)", (f"model.run_{run_id}_integrated",)))[0] is None:
        err = InputError(f"run {run_id} has no results yet (status {run['status']})",
                         hint=f"wait for it: collar status {run_id}")
        err.sqlstate = "CL041"
        raise err
    # counts and extents of the run's own layers only: the integrated and model layers span the
    # whole terrain, whose full scan a project does not need
    layers = [_layer(conn, "model", f"run_{run_id}_{what}", wkb, run["srid"], _run_title(what, run),
                     measure=what != "integrated") for what, wkb, _, _ in RUN_LAYERS]
    for kind, name_col, model_col in (("hr", "hr_name", "hr_model_id"), ("lr", "lr_name", "lr_model_id")):
        table = _row(conn.execute("SELECT model.layer_name(%s, 'faces', %s)", (run[name_col], run[model_col])))[0]
        layers.append(_layer(conn, f"{kind}_model", table, "PolygonZ", run["srid"],
                             f"{kind.upper()} model {run[name_col]} (all faces)", measure=False))
    return run, layers


def _run_title(what: str, run: dict) -> str:
    return {
        "integrated": f"run {run['run_id']}: integrated model (LR, transition, HR)",
        "transition_faces": f"run {run['run_id']}: transition faces",
        "transition_points": f"run {run['run_id']}: transition vertices",
        "borders": f"run {run['run_id']}: borders ({run['border_set']})",
    }[what]


def _layer(conn: psycopg.Connection, schema: str, table: str, wkb: str, srid: int, title: str, *,
           measure: bool) -> Layer:
    from psycopg import sql

    n, xmin, ymin, xmax, ymax = -1, None, None, None, None
    if measure:
        n, xmin, ymin, xmax, ymax = _row(conn.execute(
            sql.SQL("SELECT n, ST_XMin(e), ST_YMin(e), ST_XMax(e), ST_YMax(e) "
                    "FROM (SELECT count(*) AS n, ST_Extent(geom) AS e FROM {}) s").format(sql.Identifier(schema, table))))
    rows = conn.execute(
        "SELECT stylename, styleqml::text, useasdefault, description, type FROM public.layer_styles "
        "WHERE f_table_catalog = current_database() AND f_table_schema = %s AND f_table_name = %s "
        "ORDER BY useasdefault DESC, id", (schema, table)).fetchall()
    geometry = {v: k for k, v in GEOMETRY_NAME.items()}
    styles = tuple(Style(r[0], r[1], bool(r[2]), r[3] or "", geometry.get(r[4], GEOM_POLYGON)) for r in rows)
    extent = None
    if xmin is not None and ymin is not None and xmax is not None and ymax is not None:
        extent = (float(xmin), float(ymin), float(xmax), float(ymax))
    return Layer(schema, table, wkb, srid, int(n), extent, styles, title)


def write_model_styles(conn: psycopg.Connection, kind: str, model_id: int) -> None:
    """Default styles of a model's layers from its registry row (for models loaded before styles existed)."""
    s = f"{kind}_model"
    name, n_faces, n_points, area = _row(conn.execute(
        f"SELECT name, n_faces, n_points, ST_Area(ST_EstimatedExtent('{s}', 'faces_m' || model_id, 'geom')::geometry) "
        f"FROM {s}.models WHERE model_id = %s", (model_id,)))
    whats = [("faces", LayerFacts(f"{kind}_faces", n_faces, float(area or 0.0))),
             ("points", LayerFacts("points", n_points, float(area or 0.0)))]
    if kind == "hr":
        whats.append(("borders", LayerFacts("borders", 0, 0.0)))
    for what, facts in whats:
        table = _row(conn.execute("SELECT model.layer_name(%s, %s, %s)", (name, what, model_id)))[0]
        write_styles(conn, s, table, styles_for(facts))


def run_project(conn: psycopg.Connection, run_id: int) -> tuple[str, list[Layer]]:
    """The QGIS project XML of a finished run (styles written first where a layer has none)."""
    from collar.gis.project import ProjectLayer, layer_id, postgres_uri, project_xml

    run, layers = run_layers(conn, run_id)
    with conn.transaction():  # (the run's own: a no-op unless its writer stopped before building them)
        conn.execute("SELECT model.index_layers('hr', %s), model.index_layers('lr', %s), model.index_run_layers(%s)",
                     (run["hr_model_id"], run["lr_model_id"], run_id))
    if any(not lyr.styles for lyr in layers):
        with conn.transaction():
            write_run_styles(conn, run_id)
            write_model_styles(conn, "hr", run["hr_model_id"])
            write_model_styles(conn, "lr", run["lr_model_id"])
        run, layers = run_layers(conn, run_id)
    params = conn.info.get_parameters()
    visible = {f"run_{run_id}_integrated", f"run_{run_id}_borders"}
    project_layers = [
        ProjectLayer(layer_id(lyr.name), lyr.title,
                     postgres_uri(params, lyr.schema, lyr.name, srid=lyr.srid, wkb_type=lyr.wkb_type),
                     lyr.wkb_type, lyr.name in visible, lyr.extent,
                     tuple((st.name, st.qml) for st in lyr.styles))
        for lyr in layers]
    faces = next(lyr for lyr in layers if lyr.name == f"run_{run_id}_transition_faces")
    view = None
    if faces.extent:
        x0, y0, x1, y1 = faces.extent
        pad = 0.25 * max(x1 - x0, y1 - y0)
        view = (x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    title = f"collar run {run_id}: HR {run['hr_name']} in LR {run['lr_name']}"
    crs = _crs(conn, run["srid"])
    return project_xml(title, crs, project_layers, view), layers


def _crs(conn: psycopg.Connection, srid: int) -> Crs:
    """The CRS from spatial_ref_sys for a project. PostGIS keeps WKT1 with a TOWGS84 clause, from
    which QGIS 3.22 builds an unnamed bound CRS (authid ''; layers in EPSG:N would then ask for a
    datum transformation); without the clause it identifies the EPSG code itself."""
    from collar.gis.project import Crs

    row = conn.execute("SELECT auth_name, srtext, proj4text, split_part(srtext, '\"', 2) FROM spatial_ref_sys "
                       "WHERE srid = %s", (srid,)).fetchone()
    if row is None:
        return Crs(srid)
    auth, wkt, proj4, name = row
    if auth == "EPSG":
        wkt = re.sub(r",TOWGS84\[[^\]]*\]", "", wkt)
    return Crs(srid, wkt, proj4, name)


def run_layer_names(conn: psycopg.Connection, run_id: int) -> list[str]:
    """Qualified names of a finished run's layers and of its models' layers."""
    rows = conn.execute(
        "SELECT 'model.run_' || r.run_id || '_' || w FROM model.runs r, unnest(%s::text[]) w WHERE r.run_id = %s "
        "UNION ALL SELECT 'hr_model.' || model.layer_name(h.name, w, h.model_id) FROM model.runs r "
        "JOIN hr_model.models h ON h.model_id = r.hr_model_id, unnest(ARRAY['faces', 'points', 'borders']) w WHERE r.run_id = %s "
        "UNION ALL SELECT 'lr_model.' || model.layer_name(l.name, w, l.model_id) FROM model.runs r "
        "JOIN lr_model.models l ON l.model_id = r.lr_model_id, unnest(ARRAY['faces', 'points']) w WHERE r.run_id = %s",
        ([what for what, *_ in RUN_LAYERS], run_id, run_id, run_id)).fetchall()
    return [r[0] for r in rows]
