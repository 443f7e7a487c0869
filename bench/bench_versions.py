"""Queueing and terrain versions, each beside a baseline measured in the same run.

``queue``: 100 ``build_transition`` calls (validate + queue; step 1 runs at claim), then two
worker processes drain them, step 1 included; exactly-once is checked on the run rows and the
result partitions. Baseline: the old path, step 1 in the caller's transaction, timed per call.

``versions``: a large LR grid terrain, then objects applied one after another as versions. Per
version: faces written and removed, points added, apply seconds, growth of the terrain's tables,
and export of the newest version. Baselines: copying the terrain's face partition once (what a
copy per version would cost at least); for the export, a bare binary COPY of the same rows and
columns and numpy writing as many bytes as the PLY has. Last, ``model.check_versions`` over all
versions.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

import numpy as np
import psycopg

from collar.db import runs as q
from collar.db.borders import load_borders_file
from collar.db.connect import connect
from collar.db.meshes import export_mesh, load_mesh
from collar.mesh import TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson
from collar_testing.town import terrain_object

SRID = 25832


def bench_queue(quick: bool, dsn: str) -> dict:
    n = 20 if quick else 100
    conn = connect(dsn)
    case = synthetic.annulus_case(r_in=5.0, r_out=10.0, h=0.35, lr_spacing=3.0)
    load_case(conn, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy), srid=SRID, name="qb")
    conn.execute("DELETE FROM model.runs")
    conn.commit()

    # baseline: step 1 in the caller's transaction, as build_transition did before
    base = []
    for _ in range(5):
        t = time.perf_counter()
        rid = conn.execute("SELECT model.build_transition('qb_hr', 'qb_lr')").fetchone()[0]
        conn.execute("SELECT model.run_step_one(%s)", (rid,))
        conn.commit()
        base.append(time.perf_counter() - t)
    conn.execute("DELETE FROM model.runs")
    conn.commit()

    per_call = []
    t0 = time.perf_counter()
    ids = []
    for _ in range(n):
        t = time.perf_counter()
        ids.append(q.build_transition(conn, "qb_hr", "qb_lr"))
        per_call.append(time.perf_counter() - t)
    queue_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    workers = [subprocess.Popen([sys.executable, "-m", "collar.cli", "-q", "worker", "--once", "--dsn", dsn],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [w.communicate(timeout=3600) for w in workers]
    drain_s = time.perf_counter() - t0

    rows = conn.execute("SELECT status, attempts, worker, (timings->>'classify_s')::float8 + (timings->>'project_s')::float8, "
                        "started_at, finished_at FROM model.runs WHERE run_id = ANY(%s) ORDER BY run_id", (ids,)).fetchall()
    parts = conn.execute("SELECT count(*) FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
                         "WHERE i.inhparent = 'model.transition_faces'::regclass").fetchone()[0]
    faces_per_run = conn.execute("SELECT count(DISTINCT n) FROM (SELECT count(*) n FROM model.transition_faces "
                                 "WHERE run_id = ANY(%s) GROUP BY run_id) s", (ids,)).fetchone()[0]
    step1 = [r[3] for r in rows if r[3] is not None]
    # step 1 of the two workers overlapping in time: the sum of step-1 seconds over the drain
    by_worker: dict[str, int] = {}
    for r in rows:
        by_worker[r[2]] = by_worker.get(r[2], 0) + 1
    conn.close()
    return {
        "runs": n, "hr_faces": len(case.hr_faces), "lr_faces": len(case.lr_faces),
        "queue_total_s": queue_s, "queue_per_call_median_s": statistics.median(per_call),
        "queue_per_call_max_s": max(per_call),
        "baseline_step1_in_caller_per_call_median_s": statistics.median(base),
        "queue_speedup_vs_baseline": statistics.median(base) / statistics.median(per_call),
        "drain_2_workers_s": drain_s, "runs_per_s": n / drain_s,
        "step1_median_s": statistics.median(step1) if step1 else None,
        "step1_sum_s": sum(step1),
        "all_done": all(r[0] == "done" for r in rows), "all_attempts_1": all(r[1] == 1 for r in rows),
        "result_partitions": parts, "distinct_face_counts": faces_per_run,
        "runs_per_worker": sorted(by_worker.values()),
        "worker_exit_codes": [w.returncode for w in workers],
        "worker_stderr_tail": [e[-300:] for _, e in outs if e],
        "target": "queue < 1 s per call; every run done exactly once",
        "met": bool(max(per_call) < 1.0 and all(r[0] == "done" and r[1] == 1 for r in rows) and parts == n),
    }


def _grid(n_side: int, spacing: float = 2.0) -> TriMesh:
    x0, y0 = 500_000.137 - n_side * spacing / 2, 5_820_000.291 - n_side * spacing / 2
    i = np.arange(n_side, dtype=np.float64)
    lx, ly = np.meshgrid(x0 + spacing * i, y0 + spacing * i)
    xy = np.column_stack([lx.ravel(), ly.ravel()])
    z = 100.0 + 0.5 * np.sin(xy[:, 0] / 40.0) * np.cos(xy[:, 1] / 50.0)
    a = (np.arange(n_side - 1)[None, :] + n_side * np.arange(n_side - 1)[:, None]).ravel()
    faces = np.vstack([np.stack([a, a + 1, a + n_side + 1], 1), np.stack([a, a + n_side + 1, a + n_side], 1)])
    return TriMesh(np.column_stack([xy, z]), faces.astype(np.int64))


def _table_bytes(conn: psycopg.Connection, model_id: int) -> int:
    return conn.execute("SELECT pg_total_relation_size(%s::regclass) + pg_total_relation_size(%s::regclass)",
                        (f"lr_model.faces_m{model_id}", f"lr_model.points_m{model_id}")).fetchone()[0]


def bench_versions(quick: bool, dsn: str) -> dict:
    import collar.worker as worker_mod

    # 2237^2 grid points: 10.0 M faces (COLLAR_BENCH_VERSIONS_SIDE for another size)
    n_side = 300 if quick else int(os.environ.get("COLLAR_BENCH_VERSIONS_SIDE", "2237"))
    conn = connect(dsn)
    grid = _grid(n_side)
    t = time.perf_counter()
    info = load_mesh(conn, "lr", grid, "big_dtm", srid=SRID, replace=True)
    load_s = time.perf_counter() - t
    size0 = size_load = _table_bytes(conn, info.model_id)
    t = time.perf_counter()
    conn.execute(f"CREATE TEMP TABLE copy_baseline AS SELECT * FROM lr_model.faces_m{info.model_id}")
    conn.execute("DROP TABLE copy_baseline")
    conn.commit()
    copy_s = time.perf_counter() - t

    centre = grid.vertices[:, :2].mean(axis=0)
    per_version = []
    objects = []
    for k, dx in enumerate((0.0, 30.0, 60.0)):
        c = (float(centre[0] + dx), float(centre[1]))
        case = synthetic.build_case(synthetic.circle(10.0, 0.35, c), [synthetic.circle(5.0, 0.35, c)], 0.35, 2.0,
                                    hr_z=lambda x, y: 100.5 + 0.5 * np.sin(x / 40.0) * np.cos(y / 50.0), densify=False)
        name = f"obj{k}"
        load_mesh(conn, "hr", TriMesh(case.hr_xyz, case.hr_faces), name, srid=SRID, replace=True)
        load_borders_file(conn, name, rings_geojson(case.outer_xy, case.inner_xy), replace=True)
        objects.append(terrain_object(case))
        t = time.perf_counter()
        rid = q.build_transition(conn, name, "big_dtm", apply=True)
        run = q.claim(conn, "bench", rid)
        assert run is not None
        worker_mod.process_run(dsn, run, "bench")
        run_s = time.perf_counter() - t
        conn.commit()
        row = conn.execute("SELECT status, error, timings FROM model.runs WHERE run_id = %s", (rid,)).fetchone()
        if row[0] != "done":
            raise RuntimeError(f"run {rid} {row[0]}: {row[1]}")
        v = conn.execute("SELECT version, faces_added, faces_removed, points_added, n_faces, seconds FROM model.versions('big_dtm') "
                         "ORDER BY version DESC LIMIT 1").fetchone()
        size = _table_bytes(conn, info.model_id)
        per_version.append({"version": v[0], "faces_added": v[1], "faces_removed": v[2], "points_added": v[3],
                            "n_faces": v[4], "apply_s": v[5], "whole_run_s": run_s,
                            "step1_s": row[2].get("classify_s", 0) + row[2].get("project_s", 0),
                            "table_growth_bytes": size - size0, "faces_written_per_terrain_face": v[1] / grid.n_faces})
        size0 = size
    export, newest = _export_newest(conn, info.model_id, per_version[-1]["version"])
    terrain_check = _check_newest(newest, grid, objects)
    del newest
    t = time.perf_counter()
    checked = conn.execute("SELECT version, ok FROM model.check_versions('big_dtm')").fetchall()
    check_s = time.perf_counter() - t
    conn.execute("SELECT model.drop_model('lr', 'big_dtm', cascade => true)")
    conn.commit()
    conn.close()
    return {
        "terrain_faces": grid.n_faces, "terrain_vertices": grid.n_vertices, "load_s": load_s,
        "baseline_copy_face_partition_s": copy_s, "terrain_tables_mib": size_load / 2**20,
        "versions": per_version, **export,
        "check_versions_s": check_s, "check_versions_all_ok": all(ok for _, ok in checked), **terrain_check,
        "target": "a version writes only the change (faces written << terrain faces; apply << copy)",
        "met": all(p["faces_added"] < grid.n_faces / 100 and p["apply_s"] < copy_s for p in per_version),
    }


def _check_newest(newest: TriMesh, base: TriMesh, objects: list) -> dict:
    """collar.quality.check_terrain on the exported newest version (against the load and the three
    objects): its seconds, and the invariants that failed (none expected)."""
    from collar.quality import check_terrain, failed_invariants

    t = time.perf_counter()
    checks = check_terrain(newest, base, objects)
    return {"check_terrain_newest_s": time.perf_counter() - t,
            "check_terrain_failed": [c["name"] for c in failed_invariants(checks)] or "none",
            "check_terrain_checks": len(checks)}


def _export_newest(conn: psycopg.Connection, model_id: int, version: int) -> tuple[dict, TriMesh]:
    """``collar export lr big_dtm`` in its two halves, each beside a same-run baseline: reading the
    newest version (export_mesh) against a bare binary COPY of the same rows and columns, and
    writing the PLY against numpy writing the same number of bytes."""
    import tempfile
    from pathlib import Path

    from collar.ply import write_ply

    t = time.perf_counter()
    newest = export_mesh(conn, "lr", "big_dtm")
    read_s = time.perf_counter() - t
    t = time.perf_counter()
    copied = 0
    for query in (f"SELECT face_id, v1, v2, v3, part FROM lr_model.faces WHERE model_id = {model_id} "
                  f"AND model._alive(born, died, {version})",
                  f"SELECT vertex_id::int8, x, y, z FROM lr_model.points WHERE model_id = {model_id} AND born <= {version}"):
        with conn.cursor().copy(f"COPY ({query}) TO STDOUT (FORMAT binary)") as cp:
            for block in cp:
                copied += len(block)
    copy_s = time.perf_counter() - t
    conn.commit()
    with tempfile.TemporaryDirectory() as tmp:
        ply = Path(tmp) / "newest.ply"
        t = time.perf_counter()
        write_ply(ply, newest)
        write_s = time.perf_counter() - t
        n_bytes = ply.stat().st_size
        ply.unlink()
        t = time.perf_counter()
        np.ones(n_bytes, dtype=np.uint8).tofile(Path(tmp) / "raw.bin")
        numpy_s = time.perf_counter() - t
    return {"export_newest_faces": newest.n_faces, "export_newest_s": read_s + write_s,
            "export_read_s": read_s, "baseline_bare_copy_same_rows_s": copy_s, "bare_copy_mib": copied / 2**20,
            "export_read_vs_copy": read_s / copy_s, "export_write_ply_s": write_s, "ply_mib": n_bytes / 2**20,
            "baseline_numpy_write_same_bytes_s": numpy_s, "export_write_vs_numpy": write_s / numpy_s}, newest
