"""Put synthetic or real cases through the database and the worker, as users do."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import psycopg

from collar.db.borders import load_borders_file
from collar.db.meshes import load_mesh
from collar.db.results import fetch_transition, run_row
from collar.db.runs import build_transition, claim
from collar.mesh import TriMesh
from collar.worker import process_run


def rings_geojson(outer_xy: np.ndarray | None, inner_xy: list[np.ndarray]) -> dict[str, Any]:
    """GeoJSON borders from plan rings (outer None = auto)."""
    def line(r: np.ndarray) -> dict[str, Any]:
        pts = [[float(x), float(y)] for x, y in np.asarray(r)[:, :2]]
        return {"type": "LineString", "coordinates": pts + [pts[0]]}

    feats: list[dict[str, Any]] = [{"type": "Feature", "properties": {"role": "inner"}, "geometry": line(r)} for r in inner_xy]
    if outer_xy is None:
        feats.append({"type": "Feature", "properties": {"role": "outer", "outer": "auto"}, "geometry": None})
    else:
        feats.append({"type": "Feature", "properties": {"role": "outer"}, "geometry": line(outer_xy)})
    return {"type": "FeatureCollection", "features": feats}


def load_case(conn: psycopg.Connection, hr: TriMesh, lr: TriMesh, borders: dict | Path, *, srid: int = 0,
              name: str = "case") -> None:
    load_mesh(conn, "hr", hr, f"{name}_hr", srid=srid, replace=True, cascade=True)
    load_mesh(conn, "lr", lr, f"{name}_lr", srid=srid, replace=True, cascade=True)
    load_borders_file(conn, f"{name}_hr", borders, replace=True)


def load_annulus(conn: psycopg.Connection, *, srid: int = 0) -> None:
    """The small annulus case (r 3–6 m, h 0.5 m, LR spacing 2 m) as models case_hr / case_lr with its
    borders: the case the worker, cancel and progress tests run."""
    from collar_testing import synthetic

    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    load_case(conn, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy), srid=srid)


def run_case(conn: psycopg.Connection, dsn: str, *, name: str = "case", **params: Any) -> tuple[int, dict[str, Any], dict[str, np.ndarray], np.ndarray]:
    """build_transition + one worker pass; returns (run_id, run row, vertices, faces)."""
    run_id = build_transition(conn, f"{name}_hr", f"{name}_lr", **params)
    run = claim(conn, "test-worker", run_id)
    assert run is not None
    process_run(dsn, run, "test-worker")
    conn.commit()
    row = run_row(conn, run_id)
    assert row is not None and row["status"] == "done", row
    vertices, faces = fetch_transition(conn, run_id)
    return run_id, row, vertices, faces


def apply_now(conn: psycopg.Connection, dsn: str, hr: str, lr: str = "dtm") -> int:
    """Queue an apply run of ``hr`` on terrain ``lr``, process it in this process, commit: the new version's run id."""
    run_id = build_transition(conn, hr, lr, apply=True)
    run = claim(conn, "test-worker", run_id)
    assert run is not None
    process_run(dsn, run, "test-worker")
    conn.commit()
    return run_id


def failed_checks(row: dict, allow: tuple[str, ...] = ()) -> list[dict]:
    return [c for c in row["report"]["checks"] if c.get("passed") is False and c["name"] not in allow]
