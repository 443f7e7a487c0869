"""`make bench`: speed figures, each beside a baseline measured in the same run.

Writes ``bench/results.json`` and a readable ``bench/results.md``. Times are medians of a
few repeats; the ratios against the baselines are what to compare across machines.

    python bench/run.py [--out bench/results.json] [--only io,db,...] [--quick]

Suites: ``io`` (PLY), ``db`` (load/export), ``transition`` (steps 1-3 through the database,
``bench/bench_transition.py``), ``simplify`` (step 4, ``bench/bench_simplify.py``), ``detect``
(automatic borders, ``bench/bench_detect.py``), ``queue`` (100 queued runs drained by 2 workers)
and ``versions`` (apply on a 10 M-face terrain), both in ``bench/bench_versions.py``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchdb import BENCH_DB, bench_dsn, drop_bench_db
from collar.mesh import TriMesh


def timed(fn: Callable[[], object], repeat: int = 3) -> float:
    """Median wall time of ``repeat`` calls, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def grid_mesh(n_side: int, x0: float = 500000.0, y0: float = 5820000.0) -> TriMesh:
    """A georeferenced terrain-like grid mesh: n_side² vertices, 2(n_side−1)² faces."""
    xs, ys = np.meshgrid(np.arange(n_side) * 0.5, np.arange(n_side) * 0.5)
    z = 100 + 3 * np.sin(xs / 17.0) * np.cos(ys / 23.0)
    v = np.column_stack([x0 + xs.ravel(), y0 + ys.ravel(), z.ravel()])
    idx = np.arange(n_side * n_side).reshape(n_side, n_side)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return TriMesh(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


# -- issue 2: PLY and database I/O ---------------------------------------------------------------
def bench_io(quick: bool) -> dict:
    from collar.ply import read_ply, write_ply

    mesh = grid_mesh(300 if quick else 1000)
    tmp = Path(tempfile.mkdtemp())
    path = tmp / "m.ply"
    write_ply(path, mesh)
    raw = path.read_bytes()
    header_len = raw.index(b"end_header\n") + len(b"end_header\n")
    vdt = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    fdt = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
    nv, nf = mesh.n_vertices, mesh.n_faces

    def raw_read() -> None:
        buf = np.fromfile(path, dtype=np.uint8)
        vs = buf[header_len:header_len + nv * vdt.itemsize].view(vdt)
        fs = buf[header_len + nv * vdt.itemsize:].view(fdt)
        np.column_stack([vs["x"], vs["y"], vs["z"]]), fs["v"].astype(np.int64)

    body = raw[header_len:]

    def raw_write() -> None:
        with open(tmp / "raw.bin", "wb") as fh:
            fh.write(raw[:header_len])
            fh.write(np.frombuffer(body, np.uint8).tobytes())

    t_read, t_read_raw = timed(lambda: read_ply(path)), timed(raw_read)
    t_write, t_write_raw = timed(lambda: write_ply(tmp / "w.ply", mesh)), timed(raw_write)
    return {
        "mesh": {"vertices": nv, "faces": nf, "bytes": len(raw)},
        "ply_read_s": t_read, "ply_read_raw_numpy_s": t_read_raw, "ply_read_ratio": t_read / t_read_raw,
        "ply_write_s": t_write, "ply_write_raw_numpy_s": t_write_raw, "ply_write_ratio": t_write / t_write_raw,
        "target": "PLY read within 3x raw numpy",
        "met": t_read / t_read_raw <= 3.0,
    }


def bench_db(quick: bool, dsn: str) -> dict:
    from psycopg import sql

    from collar.db.bulk import copy_in as _copy_in
    from collar.db.connect import connect
    from collar.db.geometry import pointz_ewkb, trianglez_ewkb
    from collar.db.meshes import export_mesh, load_mesh

    mesh = grid_mesh(300 if quick else 1000)
    conn = connect(dsn)
    nv, nf = mesh.n_vertices, mesh.n_faces

    def our_load() -> None:
        load_mesh(conn, "lr", mesh, "bench", srid=25832, replace=True, cascade=True)

    def baseline_copy() -> None:
        # the same rows, binary COPY into bare tables: no registry, no indexes, no constraints
        with conn.transaction():
            conn.execute("DROP TABLE IF EXISTS bench_points, bench_faces")
            conn.execute("CREATE TABLE bench_points (model_id int8, vertex_id int4, x float8, y float8, z float8, geom geometry)")
            conn.execute("CREATE TABLE bench_faces (model_id int8, face_id int4, v1 int4, v2 int4, v3 int4, geom geometry)")
            _copy_in(conn, sql.SQL("bench_points"), [
                ("model_id", "int8", np.ones(nv, np.int64)), ("vertex_id", "int4", np.arange(nv)),
                ("x", "float8", mesh.vertices[:, 0]), ("y", "float8", mesh.vertices[:, 1]), ("z", "float8", mesh.vertices[:, 2]),
                ("geom", "bytes", pointz_ewkb(mesh.vertices, 25832))])
            f = mesh.faces
            _copy_in(conn, sql.SQL("bench_faces"), [
                ("model_id", "int8", np.ones(nf, np.int64)), ("face_id", "int4", np.arange(nf)),
                ("v1", "int4", f[:, 0]), ("v2", "int4", f[:, 1]), ("v3", "int4", f[:, 2]),
                ("geom", "bytes", trianglez_ewkb(mesh.vertices[f], 25832))])

    def baseline_copy_out() -> None:
        for q in ("COPY (SELECT x, y, z FROM bench_points ORDER BY vertex_id) TO STDOUT (FORMAT binary)",
                  "COPY (SELECT v1, v2, v3 FROM bench_faces ORDER BY face_id) TO STDOUT (FORMAT binary)"):
            with conn.cursor().copy(q) as cp:
                for _ in cp:
                    pass

    t_load = timed(our_load, 2)
    t_copy = timed(baseline_copy, 2)
    t_export = timed(lambda: export_mesh(conn, "lr", "bench"), 3)
    t_copy_out = timed(baseline_copy_out, 3)
    conn.execute("DROP TABLE IF EXISTS bench_points, bench_faces")
    conn.execute("SELECT model.drop_model('lr', 'bench')")
    conn.commit()
    conn.close()
    return {
        "mesh": {"vertices": nv, "faces": nf},
        "load_s": t_load, "load_vertices_per_s": nv / t_load,
        "baseline_binary_copy_same_rows_s": t_copy, "load_ratio": t_load / t_copy,
        "export_s": t_export, "baseline_copy_out_s": t_copy_out, "export_ratio": t_export / t_copy_out,
        "target": "load >= 500k vertices/s",
        "met": nv / t_load >= 500_000,
    }


# -- issue 3: steps 1-3 through the database ----------------------------------------------------
def bench_transition(quick: bool, dsn: str) -> dict:
    import bench_transition

    return bench_transition.run(dsn, (10_000, 100_000) if quick else (10_000, 100_000, 1_000_000))


# -- issue 7: per object against a terrain loaded once ------------------------------------------
def bench_perobject(quick: bool, dsn: str) -> dict:
    import bench_perobject as bp

    return bp.run(dsn, bp.selected_sizes(quick))


# -- issue 4: step 4, simplification --------------------------------------------------------------
def bench_simplify(quick: bool) -> dict:
    import bench_simplify as bs

    return bs.run((10_000, 100_000) if quick else (10_000, 100_000, 1_000_000))


def bench_detect(quick: bool) -> dict:
    import bench_detect

    return bench_detect.bench(quick)


def bench_queue(quick: bool, dsn: str) -> dict:
    from bench_versions import bench_queue as run

    return run(quick, dsn)


def bench_versions(quick: bool, dsn: str) -> dict:
    from bench_versions import bench_versions as run

    return run(quick, dsn)


SUITES: dict[str, Callable[..., dict]] = {"transition": bench_transition, "perobject": bench_perobject,
                                          "simplify": bench_simplify, "detect": bench_detect, "queue": bench_queue,
                                          "versions": bench_versions}
DB_SUITES = ("transition", "perobject", "queue", "versions")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/results.json"))
    ap.add_argument("--only", default="", help="comma-separated suites: io,db,transition,perobject,simplify,detect,"
                                               "queue,versions (perobject sizes: BENCH_SIZES=10k,100k,1M; 10M opt-in)")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    ap.add_argument("--dsn", default=None)
    args = ap.parse_args()
    only = set(filter(None, args.only.split(",")))

    import os

    results: dict[str, object] = {"quick": args.quick, "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                  "cpu_count": os.cpu_count(), "loadavg_at_start": os.getloadavg()}
    def want(name: str) -> bool:
        return not only or name in only

    if want("io"):
        results["io"] = bench_io(args.quick)
        print("io", json.dumps(results["io"]))
    dsn, own_db = None, False
    if want("db") or any(want(s) for s in DB_SUITES):
        dsn, own_db = bench_dsn(args.dsn)
        results["database"] = "embedded cluster, fresh database " + BENCH_DB if own_db else "given by --dsn / environment"
    if want("db"):
        results["db"] = bench_db(args.quick, dsn)
        print("db", json.dumps(results["db"]))
    for name, fn in SUITES.items():
        if want(name):
            t = time.perf_counter()
            try:
                results[name] = fn(args.quick, dsn) if name in DB_SUITES else fn(args.quick)
            except Exception as exc:  # keep the other suites' figures; say what broke
                import traceback

                traceback.print_exc()
                results[name] = {"error": f"{type(exc).__name__}: {exc}"}
            results[name]["suite_seconds"] = time.perf_counter() - t
            results[name]["loadavg_after"] = list(os.getloadavg())  # the machine may be shared
            print(name, json.dumps(results[name], default=str))
            _write(args.out, results)  # after each suite: a late failure keeps the earlier figures
    if own_db:
        drop_bench_db()
    results["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    _write(args.out, results)
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")


GENERATED_MARKER = "<!-- everything below is written by `make bench` (bench/run.py); notes go above this line -->"


def _write(out: Path, results: dict) -> None:
    """Write the JSON and the markdown. Suites not run this time keep their last figures (stamped
    with the run that measured them), so ``--only`` refreshes a part without losing the rest; the
    notes above :data:`GENERATED_MARKER` in the markdown are kept as written."""
    out.parent.mkdir(parents=True, exist_ok=True)
    merged = {**_earlier_suites(out, results), **results}
    out.write_text(json.dumps(merged, indent=2, default=str))
    md = out.with_suffix(".md")
    notes = md.read_text().split(GENERATED_MARKER)[0].rstrip() + "\n\n" if md.exists() else ""
    md.write_text(notes + GENERATED_MARKER + "\n\n" + to_markdown(merged))


def _earlier_suites(out: Path, results: dict) -> dict:
    """The suites of the previous results file that this run did not measure."""
    try:
        earlier = json.loads(out.read_text())
    except (OSError, ValueError):
        return {}
    kept = {}
    for suite, figures in earlier.items():
        if isinstance(figures, dict) and suite not in results and suite in (*SUITES, "io", "db"):
            figures.setdefault("measured_in_run_started", earlier.get("started"))
            kept[suite] = figures
    return kept


def to_markdown(results: dict) -> str:
    lines = ["# collar benchmark results", "", f"started {results.get('started')}, finished {results.get('finished')}, "
             f"quick={results.get('quick')}", "", "## targets", "", "| suite | target | met |", "|---|---|---|"]
    for suite, figures in results.items():
        if not isinstance(figures, dict):
            continue
        if "error" in figures:
            lines.append(f"| {suite} | (suite failed: {figures['error']}) | - |")
        elif "target" in figures:
            lines.append(f"| {suite} | {figures['target']} | {figures.get('met')} |")
        for k, v in figures.get("summary", {}).get("targets", {}).items():
            lines.append(f"| {suite} | {k} | {v} |")
        if "target" in figures.get("summary", {}):
            lines.append(f"| {suite} | {figures['summary']['target']} | {figures['summary'].get('met')} |")
    lines.append("")
    lines += NOTES
    for suite, figures in results.items():
        if not isinstance(figures, dict):
            continue
        lines += [f"## {suite}", ""]
        if figures.get("table"):
            lines += ["per stage, seconds (same-run baseline seconds, ratio):", "", *figures["table"], ""]
        lines += ["| figure | value |", "|---|---|"]
        for k, v in _flatten({k: v for k, v in figures.items() if k != "table"}):
            lines.append(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")
        lines.append("")
    return "\n".join(lines)


NOTES = [
    "The machine is shared (2 cores, 8 engineers working at once): absolute seconds are noisy, so every",
    "figure stands beside a baseline measured in the same run on the same rows; compare the ratios.",
    "`loadavg_at_start` / `loadavg_after` / per-case `loadavg` say how loaded it was.",
    "",
]


def _flatten(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            for i, e in enumerate(v):
                yield from _flatten(e, f"{prefix}{k}[{e.get('vertices', i)}].")
        else:
            yield f"{prefix}{k}", v


if __name__ == "__main__":
    main()
