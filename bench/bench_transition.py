"""Benchmark of steps 1–3 through the real database (issue 3), each stage beside a baseline.

``run(dsn, sizes)`` builds real-data cases with :func:`collar_testing.cases.make_case` on
``shared/data/dem_minnesota_1m.npz`` (HR collars of ~10k / 100k / 1M vertices), loads them,
runs ``model.build_transition`` (step 1 in SQL) and one worker pass (fetch, step 2 triangulate,
step 3 blend, checks, write) exactly as ``collar worker`` does, with ``eps_strategy='none'``.

Baselines, measured in the same run on the same data:

* **CDT stage vs Triangle alone**: the worker's call of ``triangle.triangulate`` is observed
  (wrapped, not changed) so the very input dict Triangle got — points, constraint segments,
  holes — is kept; Triangle is then timed alone on it with the same switches. The CDT stage is
  re-timed by calling :func:`collar.triangulate.triangulate_transition` on the fetched step-1
  data (medians where repeated).
* **step-1 z projection**: the same HR-collar-over-LR and LR-zone-C-over-HR lookups done in
  memory (shapely STRtree point-in-triangle + barycentric), beside ``project_s``.
* **blend (geodesic)**: multi-source Dijkstra on the zone-C edge graph (scipy), beside ``blend_s``.
* **load / write**: binary COPY of the same rows into bare tables (no registry, index, key).
* **fetch**: binary COPY out of the same rows/columns from bare tables.

    python bench/bench_transition.py [sizes...]       # prints JSON; embedded cluster
"""

from __future__ import annotations

import contextlib
import gc
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
DEM = ROOT.parent / "shared" / "data" / "dem_minnesota_1m.npz"
SRID = 26915  # the DEM's CRS (EPSG:26915, NAD83 / UTM 15N)
SWITCHES = "pQ"  # what collar.triangulate passes: 'p' (PSLG), quiet

TARGET_CDT_RATIO = 1.5
TARGET_STEPS_1_3_S = 40.0
TARGET_PROJECT_PTS_PER_S = 150_000


def _median_time(fn: Callable[[], object], repeat: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(max(1, repeat)):
        gc.collect()
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


@contextlib.contextmanager
def observe(module, attr: str, sink: list):
    """Wrap ``module.attr`` so each call's (args, kwargs, seconds) lands in ``sink``; unchanged result."""
    orig = getattr(module, attr)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return orig(*args, **kwargs)
        finally:
            sink.append((args, kwargs, time.perf_counter() - t))

    setattr(module, attr, wrapper)
    try:
        yield orig
    finally:
        setattr(module, attr, orig)


# -- baselines ----------------------------------------------------------------------------------
def triangle_alone(tri_in: dict, repeat: int) -> tuple[float, int]:
    import triangle

    inp = {k: np.array(v, copy=True) for k, v in tri_in.items()}
    out = {}

    def go() -> None:
        out["r"] = triangle.triangulate(inp, SWITCHES)

    t, _ = _median_time(go, repeat)
    return t, int(len(out["r"]["triangles"]))


def z_lookup_numpy(pts_xy: np.ndarray, tri_xyz: np.ndarray) -> np.ndarray:
    """Height of the first triangle containing each point (NaN if none): STRtree + barycentric."""
    import shapely

    polys = shapely.polygons(tri_xyz[:, [0, 1, 2, 0], :2])
    tree = shapely.STRtree(polys)
    pi, ti = tree.query(shapely.points(pts_xy), predicate="intersects")
    z = np.full(len(pts_xy), np.nan)
    a, b, c = tri_xyz[ti, 0], tri_xyz[ti, 1], tri_xyz[ti, 2]
    p = pts_xy[pi]
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    l1 = ((b[:, 1] - c[:, 1]) * (p[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (p[:, 1] - c[:, 1])) / det
    l2 = ((c[:, 1] - a[:, 1]) * (p[:, 0] - c[:, 0]) + (a[:, 0] - c[:, 0]) * (p[:, 1] - c[:, 1])) / det
    z[pi] = c[:, 2] + l1 * (a[:, 2] - c[:, 2]) + l2 * (b[:, 2] - c[:, 2])
    return z


def _dijkstra_baseline(mesh) -> float:
    """Two multi-source Dijkstra runs (inner, outer border) on the zone-C edge graph."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    t = time.perf_counter()
    f = mesh.faces[mesh.face_in_zone_c]
    xy = mesh.xyz[:, :2] - mesh.centre
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    w = np.hypot(*(xy[a] - xy[b]).T)
    n = mesh.n_vertices
    g = coo_matrix((w, (a, b)), shape=(n, n)).tocsr()
    for src in (mesh.on_inner_border, mesh.on_outer_border):
        dijkstra(g, directed=False, indices=np.flatnonzero(src), min_only=True)
    return time.perf_counter() - t


def bare_copy_in(conn, tables: dict[str, list[tuple[str, str, np.ndarray]]]) -> float:
    """Binary COPY of the same column arrays into bare temp tables; returns seconds."""
    from psycopg import sql

    from collar.db.bulk import copy_in

    pg = {"int8": "int8", "int4": "int4", "int2": "int2", "float8": "float8", "bytes": "geometry"}
    t = time.perf_counter()
    with conn.transaction():
        for name, cols in tables.items():
            conn.execute(sql.SQL("DROP TABLE IF EXISTS {}").format(sql.Identifier(name)))
            conn.execute(sql.SQL("CREATE TABLE {} ({})").format(
                sql.Identifier(name), sql.SQL(", ").join(sql.SQL(f"{c} {pg[k]}") for c, k, _ in cols)))
            copy_in(conn, sql.Identifier(name), cols)
    return time.perf_counter() - t


def drop_tables(conn, *names: str) -> None:
    from psycopg import sql

    with conn.transaction():
        for name in names:
            conn.execute(sql.SQL("DROP TABLE IF EXISTS {}").format(sql.Identifier(name)))


def mesh_cols(mesh, srid: int) -> tuple[list, list]:
    from collar.db.geometry import pointz_ewkb, trianglez_ewkb

    v, f = mesh.vertices, mesh.faces
    n, m = len(v), len(f)
    pts = [("model_id", "int8", np.ones(n, np.int64)), ("vertex_id", "int4", np.arange(n)),
           ("x", "float8", v[:, 0]), ("y", "float8", v[:, 1]), ("z", "float8", v[:, 2]),
           ("geom", "bytes", pointz_ewkb(v, srid))]
    corners = v.take(f, axis=0)
    fcs = [("model_id", "int8", np.ones(m, np.int64)), ("face_id", "int4", np.arange(m)),
           ("v1", "int4", f[:, 0]), ("v2", "int4", f[:, 1]), ("v3", "int4", f[:, 2])]
    fcs += [(f"{c}{ax}", "float8", corners[:, i, j]) for i, c in enumerate("abc") for j, ax in enumerate("xyz")]
    fcs.append(("geom", "bytes", trianglez_ewkb(corners, srid)))
    return pts, fcs


# -- one case -----------------------------------------------------------------------------------
def bench_case(conn, dsn: str, n_target: int, *, repeat: int,
               keep_case_dir: Path | None = None) -> dict:
    """One case through steps 1-3 as ``collar`` runs it, each stage beside its same-run baseline.

    The recipe: build the case, load it (beside a bare COPY), queue the run, let one worker pass
    do it (observed, not changed), then time the baselines on the very data the worker used:
    Triangle alone, the z projection in memory, Dijkstra, a bare COPY out and in.
    """
    import collar.db.runs as q

    name = f"bench{n_target}"
    case, out = _make_case(name, n_target, keep_case_dir)
    out["load"] = _load_case(conn, case, name)
    t = time.perf_counter()
    run_id = q.build_transition(conn, f"{name}_hr", f"{name}_lr", eps_strategy="none")
    queue_s = time.perf_counter() - t
    wp = _worker_pass(conn, dsn, run_id)
    wt, counts = wp.row["timings"], wp.row["counts"]
    step1 = _step1_record(wt, counts, queue_s)
    tri, mesh = _cdt_stage_beside_triangle(_collar_input(wp.data), float(wt["triangulate_s"]), repeat)
    proj_base_s, proj_max_dev = _projection_baseline(conn, run_id, case, wp.data, repeat)
    dij_s = _dijkstra_baseline(mesh)
    fetch_base_s = _fetch_baseline(conn, wp.data)
    write_base_s = _write_baseline(conn, wp.write_kwargs)
    drop_tables(conn, "bench_hp", "bench_hf", "bench_lp", "bench_lf", "bench_fh", "bench_tp", "bench_tf")

    fetch_s, tri_s, blend_s, check_s = (float(wt[k]) for k in ("fetch_s", "triangulate_s", "blend_s", "check_s"))
    checks = wp.row["report"]["checks"]
    out.update({
        "counts": {k: int(counts[k]) for k in ("hr_collar_vertices", "hr_collar_faces", "lr_imported_faces",
                                          "lr_imported_vertices", "lr_vertices_in_zone_c")},
        "step1": {**step1, "baseline_in_memory_lookup_s": proj_base_s,
                  "project_ratio": step1["project_s"] / proj_base_s,
                  "baseline_max_abs_dz_vs_sql": proj_max_dev},
        "fetch": {"s": fetch_s, "baseline_copy_out_hr_rows_s": fetch_base_s},
        "triangulate": {"worker_s": tri_s, **tri},
        "blend": {"s": blend_s, "baseline_dijkstra_s": dij_s, "ratio": blend_s / dij_s},
        "checks": {"s": check_s, "failed": [c["name"] for c in checks if c.get("passed") is False], "n": len(checks)},
        "write": {"s": wp.write_s, "baseline_bare_copy_s": write_base_s, "ratio": wp.write_s / write_base_s,
                  "transition_vertices": int(counts["transition_vertices"]),
                  "transition_faces": int(counts["transition_faces"])},
        "worker_wall_s": wp.wall_s,
        "worker_unaccounted_s": wp.wall_s - fetch_s - tri_s - blend_s - check_s - wp.write_s,
        "steps_1_3_s": step1["wall_s"] + fetch_s + tri_s + blend_s,
    })
    _drop_case(conn, run_id, name)
    return out


def _make_case(name: str, n_target: int, keep_case_dir: Path | None):
    """The case on the Minnesota DEM, and its record (sizes, spacings, seconds to build)."""
    from collar_testing.cases import make_case, write_case

    t = time.perf_counter()
    case = make_case(DEM, hr_vertices_target=n_target, name=name)
    make_case_s = time.perf_counter() - t
    if keep_case_dir is not None:
        write_case(case, keep_case_dir / name)
    hr, lr = case.hr, case.lr
    return case, {"case": {"name": name, "hr_vertices": hr.n_vertices, "hr_faces": hr.n_faces,
                           "hr_cell_m": case.meta["hr"]["cell"], "lr_vertices": lr.n_vertices,
                           "lr_faces": lr.n_faces, "lr_spacing_m": case.meta["lr"]["spacing"],
                           "make_case_s": make_case_s}}


def _load_case(conn, case, name: str) -> dict:
    """HR + LR + borders loaded as ``collar load`` does, beside a bare binary COPY of the same rows."""
    from collar.db.borders import load_borders_file
    from collar.db.meshes import load_mesh

    hr, lr = case.hr, case.lr
    t = time.perf_counter()
    load_mesh(conn, "hr", hr, f"{name}_hr", srid=SRID, replace=True, cascade=True)
    load_hr_s = time.perf_counter() - t
    t = time.perf_counter()
    load_mesh(conn, "lr", lr, f"{name}_lr", srid=SRID, replace=True, cascade=True)
    load_lr_s = time.perf_counter() - t
    t = time.perf_counter()
    load_borders_file(conn, f"{name}_hr", case.borders, replace=True)
    conn.commit()
    load_borders_s = time.perf_counter() - t
    hp, hf = mesh_cols(hr, SRID)
    lp, lf = mesh_cols(lr, SRID)
    base_load = bare_copy_in(conn, {"bench_hp": hp, "bench_hf": hf, "bench_lp": lp, "bench_lf": lf})
    del hp, hf, lp, lf
    load_s = load_hr_s + load_lr_s + load_borders_s
    return {"s": load_s, "hr_s": load_hr_s, "lr_s": load_lr_s, "borders_s": load_borders_s,
            "vertices_per_s": (hr.n_vertices + lr.n_vertices) / load_s,
            "baseline_bare_copy_s": base_load, "ratio": load_s / base_load}


@dataclass
class _WorkerPass:
    row: dict  # the run's row after the pass (status, timings, counts, report)
    wall_s: float
    data: object  # the step-1 data the worker fetched (collar.db.runs.fetch_step_one)
    write_kwargs: dict  # what write_results was given
    write_s: float


def _worker_pass(conn, dsn: str, run_id: int) -> _WorkerPass:
    """One worker pass over the queued run, exactly as ``collar worker`` does it: step 1 under the
    claim, fetch, triangulate, blend, checks, write. ``write_results`` and ``fetch_step_one`` are
    observed (their input kept for the baselines), not changed."""
    import collar.db.runs as q
    import collar.worker as worker_mod
    from collar.db.results import run_row

    run = q.claim(conn, "bench-worker", run_id)
    assert run is not None
    write_calls: list = []
    fetched: dict = {}
    orig_fetch = q.fetch_step_one

    def fetch_keep(*a, **k):
        fetched["data"] = orig_fetch(*a, **k)
        return fetched["data"]

    # No heartbeat during the bench: with the 5 s default, a heartbeat that fires while
    # write_results holds the run row FOR UPDATE deadlocks with its ATTACH PARTITION (which
    # locks model.runs through the foreign key) -- the 1M write takes ~15 s. Reported as a bug.
    heartbeat_s, worker_mod.HEARTBEAT_S = worker_mod.HEARTBEAT_S, 3600.0
    t = time.perf_counter()
    with observe(q, "write_results", write_calls):
        q.fetch_step_one = fetch_keep
        try:
            ok = worker_mod.process_run(dsn, run, "bench-worker")
        finally:
            q.fetch_step_one = orig_fetch
    wall_s = time.perf_counter() - t
    worker_mod.HEARTBEAT_S = heartbeat_s
    conn.commit()
    row = run_row(conn, run_id)
    if not ok or row["status"] != "done":
        raise RuntimeError(f"run {run_id} did not finish: {row['status']} {row.get('error')}")
    return _WorkerPass(row, wall_s, fetched["data"], write_calls[-1][1], write_calls[-1][2])


def _step1_record(wt: dict, counts: dict, queue_s: float) -> dict:
    """Step 1 as the worker recorded it (classify, project) and its projection rate."""
    n_proj = int(counts["hr_collar_vertices"]) + int(counts["lr_vertices_in_zone_c"])
    classify_s, project_s = float(wt["classify_s"]), float(wt["project_s"])
    return {"queue_s": queue_s, "wall_s": classify_s + project_s, "classify_s": classify_s,
            "project_s": project_s, "projected_points": n_proj, "project_points_per_s": n_proj / project_s}


def _collar_input(data):
    """The fetched step-1 data as step 2's input (the same arrays the worker used)."""
    from collar.triangulate import CollarInput

    return CollarInput(hr_xyz=data.hr_xyz, hr_id=data.hr_vertex_id, hr_z_low=data.hr_z_low,
                       lr_xyz=data.lr_xyz, lr_id=data.lr_vertex_id, lr_z_high=data.lr_z_high,
                       lr_faces=data.lr_faces, inner_loops=data.inner_loops, outer_loop=data.outer_loop)


def _cdt_stage_beside_triangle(inp, worker_triangulate_s: float, repeat: int):
    """The CDT stage re-timed in this process on the same input (the worker may run steps 2-4 in a
    child process, where its Triangle call cannot be observed), Triangle's input taken from it and
    Triangle timed alone on that. Returns the triangulate record and the stage's mesh."""
    import triangle

    from collar.triangulate import triangulate_transition

    cdt_samples = [worker_triangulate_s]
    tri_inside = []
    for _ in range(max(1, repeat - 1)):
        calls: list = []
        gc.collect()
        with observe(triangle, "triangulate", calls):
            t = time.perf_counter()
            mesh = triangulate_transition(inp)
            cdt_samples.append(time.perf_counter() - t)
        tri_inside.append(sum(c[2] for c in calls))
        tri_in = calls[-1][0][0]
        n_calls = len(calls)
    cdt_s = statistics.median(cdt_samples)
    tri_alone_s, n_tri = triangle_alone(tri_in, repeat)
    if n_tri != len(mesh.faces):
        raise RuntimeError(f"Triangle alone gave {n_tri} triangles, the CDT stage {len(mesh.faces)}")
    return {"cdt_stage_median_s": cdt_s, "cdt_samples_s": cdt_samples,
            "triangle_inside_stage_s": statistics.median(tri_inside),
            "triangle_calls_per_stage": n_calls,
            "triangle_alone_s": tri_alone_s,
            "triangle_points": int(len(tri_in["vertices"])), "triangle_segments": int(len(tri_in["segments"])),
            "triangle_holes": int(len(tri_in.get("holes", []))), "triangles": n_tri,
            "cdt_over_triangle": cdt_s / tri_alone_s}, mesh


def _projection_baseline(conn, run_id: int, case, data, repeat: int) -> tuple[float, float]:
    """Step 1's z projection done in memory: HR collar vertices over the LR faces, LR zone-C
    vertices over the HR zone-C faces. Returns (median seconds, max |dz| against the SQL's z_low)."""
    import collar.db.runs as q

    hr, lr = case.hr, case.lr
    lr_tri = lr.vertices[lr.faces]
    hr_ids = data.hr_vertex_id
    zc_lr = np.isfinite(data.lr_z_high)
    c_faces = q.fetch_face_ids(conn, run_id, "run_hr_faces", "C")
    hr_tri = hr.vertices[hr.faces[c_faces]]

    def proj() -> None:
        z_lookup_numpy(hr.vertices[hr_ids, :2], lr_tri)
        z_lookup_numpy(data.lr_xyz[zc_lr, :2], hr_tri)

    proj_base_s, _ = _median_time(proj, 1 if hr.n_vertices > 300_000 else repeat)
    zl = z_lookup_numpy(hr.vertices[hr_ids, :2], lr_tri)
    return proj_base_s, float(np.nanmax(np.abs(zl - data.hr_z_low)))


def _fetch_baseline(conn, data) -> float:
    """A plain binary COPY TO of the fetched HR rows and columns, out of a bare table."""
    from collar.db.bulk import copy_out_stream as copy_out

    cols = [("vertex_id", "int8", data.hr_vertex_id), ("x", "float8", data.hr_xyz[:, 0]),
            ("y", "float8", data.hr_xyz[:, 1]), ("z", "float8", data.hr_xyz[:, 2]), ("z_low", "float8", data.hr_z_low)]
    bare_copy_in(conn, {"bench_fh": cols})
    t = time.perf_counter()
    copy_out(conn, "SELECT vertex_id, x, y, z, z_low FROM bench_fh", [("id", "int8"), ("x", "float8"), ("y", "float8"),
                                                                      ("z", "float8"), ("z_low", "float8")])
    return time.perf_counter() - t


def _write_baseline(conn, wkw: dict) -> float:
    """The transition rows the worker wrote, binary COPY into bare tables (no registry, index, key)."""
    from collar.db.geometry import pointz_ewkb, trianglez_ewkb

    v, fc = wkw["vertices"], wkw["faces"]
    nv, nf = len(v["x"]), len(fc)
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    cols = [("run_id", "int8", np.zeros(nv, np.int64)), ("vertex_id", "int4", np.arange(nv))]
    cols += [(k, "float8", v[k]) for k in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")]
    cols += [("origin", "int2", v["origin"]), ("source_vertex_id", "int4", v["source_vertex_id"]),
             ("geom", "bytes", pointz_ewkb(xyz, SRID))]
    fcols = [("run_id", "int8", np.zeros(nf, np.int64)), ("face_id", "int4", np.arange(nf)),
             ("v1", "int4", fc[:, 0]), ("v2", "int4", fc[:, 1]), ("v3", "int4", fc[:, 2]),
             ("geom", "bytes", trianglez_ewkb(xyz.take(fc, axis=0), SRID))]
    t0 = time.perf_counter()
    bare_copy_in(conn, {"bench_tp": [(("lambda_" if c == "lambda" else c), k, a) for c, k, a in cols],
                        "bench_tf": fcols})
    return time.perf_counter() - t0


def _drop_case(conn, run_id: int, name: str) -> None:
    """The run and both models go (the cases are rebuilt each time)."""
    conn.execute("SELECT model.delete_run(%s)", (run_id,))
    conn.execute("SELECT model.drop_model('hr', %s)", (f"{name}_hr",))
    conn.execute("SELECT model.drop_model('lr', %s)", (f"{name}_lr",))
    conn.commit()


def run(dsn: str, sizes=(10_000, 100_000, 1_000_000)) -> dict:
    from collar.db.connect import connect

    conn = connect(dsn)
    cases = {}
    try:
        for n in sizes:
            repeat = 7 if n <= 20_000 else 3  # CDT / Triangle repeats (cheap even at 1M)
            cases[str(n)] = bench_case(conn, dsn, n, repeat=repeat)
            print(f"  transition {n}: {json.dumps(cases[str(n)], default=str)}", file=sys.stderr)
    finally:
        conn.close()
    big = cases[str(max(sizes))]
    worst_cdt = max(c["triangulate"]["cdt_over_triangle"] for c in cases.values())
    summary: dict = {
        "largest_case": max(sizes),
        "cdt_over_triangle": {k: c["triangulate"]["cdt_over_triangle"] for k, c in cases.items()},
        "cdt_over_triangle_worst": worst_cdt,
        "steps_1_3_s_largest": big["steps_1_3_s"],
        "project_points_per_s": {k: c["step1"]["project_points_per_s"] for k, c in cases.items()},
        "stages_largest_s": {"load": big["load"]["s"], "step1_classify": big["step1"]["classify_s"],
                             "step1_project": big["step1"]["project_s"], "fetch": big["fetch"]["s"],
                             "triangulate": big["triangulate"]["worker_s"], "blend": big["blend"]["s"],
                             "checks": big["checks"]["s"], "write": big["write"]["s"]},
    }
    summary["targets"] = {
        "CDT stage / Triangle alone <= 1.5 (all sizes)": worst_cdt <= TARGET_CDT_RATIO,
        f"steps 1-3 at {max(sizes)} <= 40 s": big["steps_1_3_s"] <= TARGET_STEPS_1_3_S,
        f"z projection >= 150k points/s at {max(sizes)}": big["step1"]["project_points_per_s"] >= TARGET_PROJECT_PTS_PER_S,
    }
    return {"cases": cases, "summary": summary}


if __name__ == "__main__":
    from benchdb import bench_dsn, drop_bench_db

    sz = tuple(int(s) for s in sys.argv[1:]) or (10_000, 100_000, 1_000_000)
    url, own = bench_dsn(None)
    try:
        print(json.dumps(run(url, sz), indent=2, default=str))
    finally:
        if own:
            drop_bench_db()
