"""Per-object benchmark (issue 7): a terrain loaded once, then ``collar run --lr-model`` per object.

Shape of a case of size N (HR collar vertices): the HR patch of :func:`collar_testing.cases.make_case`
on the Minnesota DEM, and an LR TIN of 10·N faces (capped at 10.04 M, the national-terrain shape
of the issue: 1 M collar vertices against 10 M LR faces) on the case's 5 m LR lattice, extended
far beyond the DEM (heights clamped at its edge). Every stage is measured beside a baseline taken
in the same run on the same rows, because the machine is shared:

* ``collar load lr`` (CLI, wall) vs a bare binary COPY of the same arrays into unindexed tables;
* ``collar run`` (CLI under ``/usr/bin/time -v``: wall and peak RSS of the largest process of its
  tree, the forked child included) and its own stage timings from report.json:
  classify vs scipy connected components over the same HR faces, z projection in points/s,
  fetch vs a bare COPY out of the same HR rows, CDT vs Triangle alone on the very input the stage
  passes to it, write vs a bare COPY in of the same transition rows, export vs writing the same
  bytes to fresh files in the export's conditions (:func:`export_baseline` says why those),
  pictures (target 3 s absolute).

Sizes: ``BENCH_SIZES=10k,100k,1M`` (default), ``10M`` is opt-in. Results per size are kept in
``$BENCH_WORK`` (default /tmp/collar-bench-perobject) and reused by a later run unless
``BENCH_FRESH=1`` (a 1M case takes minutes on a loaded machine), as are the generated PLYs.

Which ``collar run`` case this measures: ``collar load lr`` writes the terrain cache
(:mod:`collar.terrain_cache`, here ``$BENCH_WORK/terrain-cache`` unless ``COLLAR_CACHE_DIR`` is
set), so the measured run (``run``, the stage table) reads integrated.ply's terrain from the
cache, as every run on a terrain loaded or read before by the machine does. The same command
then runs again with ``COLLAR_CACHE_DIR=`` (cache off), reported as
``run_terrain_from_database``: the first run on a version the machine never held.

    python bench/bench_perobject.py [sizes...]       # prints JSON; embedded cluster
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_transition import DEM, SRID, bare_copy_in, drop_tables, mesh_cols, observe, triangle_alone

SIZES = {"10k": 10_000, "100k": 100_000, "1M": 1_000_000, "10M": 10_000_000}
DEFAULT_SIZES = ("10k", "100k", "1M")
LR_FACES_PER_HR_VERTEX = 10
LR_FACES_CAP = 10_040_000

TARGET_RUN_S = 45.0
TARGET_RUN_OVER_TRIANGLE = 50.0
TARGET_CLASSIFY_S = 3.0
TARGET_PROJECT_PTS_PER_S = 300_000
TARGET_COPY_RATIO = 2.0  # fetch, write, load vs bare binary COPY
TARGET_CHECKS_S = 3.0
TARGET_PICTURES_S = 3.0
TARGET_RSS_KB_PER_VERTEX = 1.5
TARGET_GROWTH = 1.2  # cost(1M)/cost(100k) <= 1.2 x the baseline's ratio


def selected_sizes(quick: bool = False) -> list[str]:
    env = os.environ.get("BENCH_SIZES", "")
    labels = [s.strip() for s in env.split(",") if s.strip()] or (["10k", "100k"] if quick else list(DEFAULT_SIZES))
    unknown = [s for s in labels if s not in SIZES]
    if unknown:
        raise SystemExit(f"BENCH_SIZES: unknown size(s) {unknown}; choose from {list(SIZES)}")
    return labels


def work_dir() -> Path:
    return Path(os.environ.get("BENCH_WORK", "/tmp/collar-bench-perobject"))


# -- inputs ---------------------------------------------------------------------------------------
def terrain(case, n_faces: int):
    """An LR grid of about ``n_faces`` faces on the case's LR lattice, centred on its HR patch."""
    from scipy import ndimage

    from collar.mesh import TriMesh
    from collar_testing.dem import load_dem

    dem = load_dem(DEM)
    spacing = float(case.meta["lr"]["spacing"])
    x0, y0 = case.lr.vertices[:, 0].min(), case.lr.vertices[:, 1].min()
    cx, cy = case.hr.vertices[:, :2].mean(axis=0)
    side = int(np.sqrt(n_faces / 2)) + 1
    i0 = int(np.round((cx - x0) / spacing)) - side // 2
    j0 = int(np.round((cy - y0) / spacing)) - side // 2
    xs = x0 + (i0 + np.arange(side)) * spacing
    ys = y0 + (j0 + np.arange(side)) * spacing
    gx, gy = np.meshgrid(xs, ys)
    r, c = dem.rowcol(gx.ravel(), gy.ravel())
    z = ndimage.map_coordinates(np.nan_to_num(dem.z, nan=float(np.nanmean(dem.z))), [r, c], order=1, mode="nearest")
    v = np.column_stack([gx.ravel(), gy.ravel(), z])
    idx = np.arange(side * side).reshape(side, side)
    a, b, cc, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return TriMesh(v, np.concatenate([np.column_stack([a, b, cc]), np.column_stack([a, cc, d])]))


def make_inputs(label: str, n: int) -> dict:
    """hr.ply, lr.ply, borders.geojson of a case (cached in the work folder)."""
    from collar.ply import write_ply
    from collar_testing.cases import make_case

    folder = work_dir() / label
    meta_path = folder / "meta.json"
    if meta_path.exists():  # (a case copied from another work folder keeps the folder it was made in)
        return {**json.loads(meta_path.read_text()), "folder": str(folder)}
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    case = make_case(DEM, hr_vertices_target=n, name=f"po{label}")
    lr = terrain(case, min(LR_FACES_PER_HR_VERTEX * n, LR_FACES_CAP))
    write_ply(folder / "hr.ply", case.hr)
    write_ply(folder / "lr.ply", lr)
    (folder / "borders.geojson").write_text(json.dumps(case.borders))
    meta = {"folder": str(folder), "hr_vertices": case.hr.n_vertices, "hr_faces": case.hr.n_faces,
            "lr_vertices": lr.n_vertices, "lr_faces": lr.n_faces, "lr_spacing_m": float(case.meta["lr"]["spacing"]),
            "make_s": time.perf_counter() - t}
    meta_path.write_text(json.dumps(meta))
    return meta


# -- measuring a command ----------------------------------------------------------------------------
def timed_cli(args: list[str], dsn: str, **extra_env: str) -> dict:
    """Run ``collar ARGS --dsn DSN`` under ``/usr/bin/time -v``: wall seconds and peak RSS (kB)."""
    env = {k: v for k, v in os.environ.items() if k not in ("COLLAR_DSN", "PGHOST", "PGDATABASE", "PGSERVICE", "PGPORT")}
    env.setdefault("COLLAR_CACHE_DIR", str(work_dir() / "terrain-cache"))
    env.update(extra_env)
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "collar.cli", *args, "--dsn", dsn]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"collar {' '.join(args[:2])} failed ({p.returncode}): {p.stderr[-2000:]}")
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    return {"wall_s": wall, "max_rss_kb": int(rss.group(1)) if rss else None, "stdout": p.stdout.strip()[-400:]}


# -- baselines ------------------------------------------------------------------------------------
def classify_baseline(hr, border_loops: list[np.ndarray]) -> float:
    """scipy connected components over the HR face adjacency, border edges cut: the in-memory
    form of step 1's classification."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = time.perf_counter()
    f = hr.faces
    n = hr.n_vertices
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    face = np.tile(np.arange(len(f)), 3)
    bkeys = np.concatenate([np.minimum(lp, np.roll(lp, -1)) * n + np.maximum(lp, np.roll(lp, -1)) for lp in border_loops])
    keep = ~np.isin(key, bkeys)
    order = np.argsort(key[keep], kind="stable")
    k, fc = key[keep][order], face[keep][order]
    same = k[1:] == k[:-1]
    g = coo_matrix((np.ones(int(same.sum())), (fc[:-1][same], fc[1:][same])), shape=(len(f), len(f)))
    connected_components(g, directed=False)
    return time.perf_counter() - t


#: PLY files ``collar run`` exports, in the order it writes them
EXPORTED = ("transition.ply", "integrated.ply")


def dirty_mb() -> float:
    """The machine's page-cache pool of written-but-not-yet-on-disk pages (Dirty + Writeback), MB."""
    got = {}
    with open("/proc/meminfo") as fh:
        for line in fh:
            key, _, rest = line.partition(":")
            if key in ("Dirty", "Writeback"):
                got[key] = int(rest.split()[0]) / 1024
    return sum(got.values())


def export_baseline(out: Path, repeat: int = 3) -> dict:
    """What the export cannot beat: the bytes of the run's PLYs, already in memory, written to
    fresh files beside them (same filesystem), both kept until both are written as the export's
    are, no fsync (the export does none), right after the run (seconds after its export), the
    median of ``repeat``; each repeat's files are removed after it.

    Why so, measured on this machine (a 2-core virtual machine, ext4 on a virtual disk, shared):
    a write into the page cache costs from 0.3 ms to 10-20 ms per MB, changing within a minute
    (30 MB writes in one loop: 0.016 s, then 0.40-0.77 s, then 0.02 s), as kernel CPU time (sys
    ≈ half the wall at ~half a core; no voluntary waits, no direct reclaim, the dirty pool at
    0.3-0.5 GB, far below the kernel's thresholds of 1.9 / 3.9 GB). The export's 430 MB at 1 M
    met the slow state (4-7 s of it), its 43 MB at 100 k mostly did not: that, not the code, made
    export grow 27x. The former baseline (numpy reading each PLY back and rewriting it, each file
    removed before the next, after the other baselines' tens of seconds of database work, once)
    met whatever state it found then: 0.082 s at 100 k and 0.098 s at 1 M, 1.19x for 10x the
    bytes, so it set a disk-cold export beside a memory-speed write. The same bytes written in the
    export's minute meet its state; the dirty pool at each repeat is kept beside the figure."""
    blobs = [np.fromfile(out / name, dtype=np.uint8) for name in EXPORTED]
    times, pools = [], []
    for _ in range(repeat):
        pools.append(dirty_mb())
        t = time.perf_counter()
        for name, blob in zip(EXPORTED, blobs, strict=True):
            with open(out / f"{name}.baseline", "wb") as fh:
                fh.write(blob.data)
        times.append(time.perf_counter() - t)
        for name in EXPORTED:
            (out / f"{name}.baseline").unlink()
    return {"s": float(np.median(times)), "all_s": times, "bytes": int(sum(b.size for b in blobs)),
            "dirty_mb_at_starts": pools}


def run_baselines(conn, run_id: int, hr) -> dict:
    """Triangle alone, bare COPY out (fetch) / in (write) of the same rows, classification in scipy."""
    import triangle

    import collar.db.runs as q
    from collar.db.bulk import copy_out_stream as copy_out  # the baseline: a plain binary COPY TO
    from collar.db.geometry import pointz_ewkb, trianglez_ewkb
    from collar.db.results import fetch_transition, run_row
    from collar.triangulate import CollarInput, triangulate_transition

    run = q.Run.from_row(run_row(conn, run_id))
    t = time.perf_counter()
    data = q.fetch_step_one(conn, run)  # the worker's path: no HR mesh at hand, the collar joined on the server
    fetch_join_s = time.perf_counter() - t
    inp = CollarInput(hr_xyz=data.hr_xyz, hr_id=data.hr_vertex_id, hr_z_low=data.hr_z_low,
                      lr_xyz=data.lr_xyz, lr_id=data.lr_vertex_id, lr_z_high=data.lr_z_high,
                      lr_faces=data.lr_faces, inner_loops=data.inner_loops, outer_loop=data.outer_loop)
    calls: list = []
    with observe(triangle, "triangulate", calls):
        triangulate_transition(inp)
    tri_s, n_tri = triangle_alone(calls[-1][0][0], 3)
    ids = data.hr_vertex_id
    bare_copy_in(conn, {"bench_po_fh": [("vertex_id", "int8", ids), ("x", "float8", data.hr_xyz[:, 0]),
                                        ("y", "float8", data.hr_xyz[:, 1]), ("z", "float8", data.hr_xyz[:, 2]),
                                        ("z_low", "float8", data.hr_z_low)]})
    t = time.perf_counter()
    copy_out(conn, "SELECT vertex_id, x, y, z, z_low FROM bench_po_fh",
             [("id", "int8"), ("x", "float8"), ("y", "float8"), ("z", "float8"), ("z_low", "float8")])
    fetch_base = time.perf_counter() - t
    v, fc = fetch_transition(conn, run_id)
    nv, nf = len(v["x"]), len(fc)
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    cols = [("run_id", "int8", np.zeros(nv, np.int64)), ("vertex_id", "int4", np.arange(nv))]
    cols += [(("lambda_" if k == "lambda" else k), "float8", v[k])
             for k in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda", "eps")]
    cols += [("origin", "int2", v["origin"].astype(np.int16)), ("source_vertex_id", "int4", v["source_vertex_id"]),
             ("geom", "bytes", pointz_ewkb(xyz, SRID))]
    fcols = [("run_id", "int8", np.zeros(nf, np.int64)), ("face_id", "int4", np.arange(nf)),
             ("v1", "int4", fc[:, 0]), ("v2", "int4", fc[:, 1]), ("v3", "int4", fc[:, 2]),
             ("geom", "bytes", trianglez_ewkb(xyz.take(fc, axis=0), SRID))]
    write_base = bare_copy_in(conn, {"bench_po_tp": cols, "bench_po_tf": fcols})
    drop_tables(conn, "bench_po_fh", "bench_po_tp", "bench_po_tf")
    # the loops index the fetched collar vertices; the baseline works on HR vertex ids
    loops = [data.hr_vertex_id[np.asarray(lp, dtype=np.int64)] for lp in [*data.inner_loops, data.outer_loop]]
    return {"triangle_alone_s": tri_s, "triangles": n_tri, "fetch_bare_copy_out_s": fetch_base, "fetch_joined_s": fetch_join_s,
            "write_bare_copy_in_s": write_base, "classify_scipy_s": classify_baseline(hr, loops)}


# -- one case ---------------------------------------------------------------------------------------
def bench_size(conn, dsn: str, label: str) -> dict:
    from collar.ply import read_ply

    n = SIZES[label]
    meta = make_inputs(label, n)
    folder = Path(meta["folder"])
    name = f"terrain_{label}"
    startup = timed_cli(["models", "lr"], dsn)["wall_s"]  # interpreter, imports, connection
    t = time.perf_counter()
    lr = read_ply(folder / "lr.ply")
    read_lr_s = time.perf_counter() - t
    load = timed_cli(["load", "lr", str(folder / "lr.ply"), "--name", name, "--srid", str(SRID), "--replace"], dsn)
    lp, lf = mesh_cols(lr, SRID)
    base_load = bare_copy_in(conn, {"bench_po_lp": lp, "bench_po_lf": lf})
    drop_tables(conn, "bench_po_lp", "bench_po_lf")
    del lp, lf, lr
    load_db_s = load["wall_s"] - startup - read_lr_s
    out_dir = folder / "out"
    run = timed_cli(["run", "--hr", str(folder / "hr.ply"), "--lr-model", name, "--borders", str(folder / "borders.geojson"),
                     "--out", str(out_dir), "--eps-strategy", "none", "--hr-name", f"object_{label}"], dsn)
    export_base = export_baseline(out_dir)  # in the export's minute, before the other baselines
    report = json.loads((out_dir / "report.json").read_text())
    hr = read_ply(folder / "hr.ply")
    base = run_baselines(conn, int(report["run_id"]), hr)
    base |= {"export_same_bytes_s": export_base["s"], "export_same_bytes": export_base}
    conn.commit()  # (the baselines' reads hold locks the next run's replace of the HR object waits for)
    # the same run with the terrain cache off (integrated.ply's terrain read from the database),
    # after the baselines: its --hr-name replaces the first run's object and so that run
    uncached = timed_cli(["run", "--hr", str(folder / "hr.ply"), "--lr-model", name, "--borders",
                          str(folder / "borders.geojson"), "--out", str(folder / "out-uncached"), "--eps-strategy",
                          "none", "--hr-name", f"object_{label}"], dsn, COLLAR_CACHE_DIR="")
    uncached_report = json.loads((folder / "out-uncached" / "report.json").read_text())
    ct, tm, counts = report["command_timings"], report["timings"], report["counts"]
    n_collar = int(counts["hr_collar_vertices"])
    n_proj = n_collar + int(counts["lr_vertices_in_zone_c"])
    stages = {  # seconds, each beside its same-run baseline
        "load_lr_db": (load_db_s, base_load),
        "classify": (float(tm["classify_s"]), base["classify_scipy_s"]),
        "project": (float(tm["project_s"]), None),
        "fetch": (float(tm["fetch_s"]), base["fetch_bare_copy_out_s"]),
        # `collar worker` (no HR mesh at hand): the collar's coordinates joined from hr_model.points
        "fetch_worker_path": (base["fetch_joined_s"], base["fetch_bare_copy_out_s"]),
        "triangulate": (float(tm["triangulate_s"]), base["triangle_alone_s"]),
        "blend": (float(tm["blend_s"]), base["triangle_alone_s"]),  # growth beside an O(n log n) stage
        "checks": (float(tm["check_s"]), None),
        "write": (float(tm.get("write_s", float("nan"))), base["write_bare_copy_in_s"]),
        # the GiST indexes of the results and layers, built after the write's commit while the
        # command exports (seconds on their own connection, overlapping export and pictures)
        "layer_indexes_after_commit": (float(ct.get("layer_indexes_s", float("nan"))), None),
        "export": (float(ct["export_s"]), base["export_same_bytes_s"]),
        "pictures": (float(ct["pictures_s"]), None),
        "run_total": (run["wall_s"], base["triangle_alone_s"]),
    }
    result = {
        "case": {**meta, "hr_collar_vertices": n_collar, "lr_imported_faces": int(counts["lr_imported_faces"]),
                 "transition_faces": int(counts["transition_faces"])},
        "cli_startup_s": startup,
        "load_lr": {"cli_wall_s": load["wall_s"], "read_ply_s": read_lr_s, "db_s": load_db_s,
                    "baseline_bare_copy_s": base_load, "ratio": load_db_s / base_load,
                    "cli_ratio": load["wall_s"] / base_load},
        "run": {"wall_s": run["wall_s"], "max_rss_kb": run["max_rss_kb"],
                "rss_kb_per_collar_vertex": run["max_rss_kb"] / n_collar if run["max_rss_kb"] else None,
                "over_triangle_alone": run["wall_s"] / base["triangle_alone_s"],
                "command_timings": ct, "timings": {k: v for k, v in tm.items() if isinstance(v, (int, float))},
                "lr_read_from": report["inputs"].get("lr_read_from")},
        # the same command right after, the terrain cache off: what the first run on a terrain
        # version this machine neither loaded nor read before costs
        "run_terrain_from_database": {
            "wall_s": uncached["wall_s"], "max_rss_kb": uncached["max_rss_kb"],
            "export_s": float(uncached_report["command_timings"]["export_s"]),
            "lr_read_from": uncached_report["inputs"].get("lr_read_from")},
        "project_points_per_s": n_proj / float(tm["project_s"]),
        "baselines": base,
        "stages": {k: {"s": s, "baseline_s": b, "ratio": (s / b) if b else None} for k, (s, b) in stages.items()},
    }
    conn.execute("SELECT model.drop_model('hr', %s, cascade => true)", (f"object_{label}",))
    conn.execute("SELECT model.drop_model('lr', %s, cascade => true)", (name,))
    conn.commit()
    shutil.rmtree(work_dir() / "terrain-cache", ignore_errors=True)  # the dropped terrain's entry
    return result


def summarise(cases: dict[str, dict]) -> dict:
    big = cases[max(cases, key=lambda k: SIZES[k])]
    r, st = big["run"], big["stages"]
    targets = {
        f"run <= {TARGET_RUN_S:.0f} s": r["wall_s"] <= TARGET_RUN_S,
        f"run <= {TARGET_RUN_OVER_TRIANGLE:.0f}x Triangle alone": r["over_triangle_alone"] <= TARGET_RUN_OVER_TRIANGLE,
        f"classify <= {TARGET_CLASSIFY_S:.0f} s": st["classify"]["s"] <= TARGET_CLASSIFY_S,
        "z projection >= 300k points/s": big["project_points_per_s"] >= TARGET_PROJECT_PTS_PER_S,
        "fetch <= 2x bare COPY": st["fetch"]["ratio"] <= TARGET_COPY_RATIO,
        "write <= 2x bare COPY": st["write"]["ratio"] <= TARGET_COPY_RATIO,
        "checks <= 3 s": st["checks"]["s"] <= TARGET_CHECKS_S,
        "pictures <= 3 s": st["pictures"]["s"] <= TARGET_PICTURES_S,
        "LR load <= 2x bare COPY": big["load_lr"]["ratio"] <= TARGET_COPY_RATIO,
        "peak RSS <= 1.5 kB per collar vertex": (r["rss_kb_per_collar_vertex"] or 1e9) <= TARGET_RSS_KB_PER_VERTEX,
    }
    out: dict = {"largest": max(cases, key=lambda k: SIZES[k]), "targets": {f"{k} (at {max(cases, key=lambda k: SIZES[k])})": v
                                                                            for k, v in targets.items()}}
    if "1M" in cases and "100k" in cases:
        growth = {}
        for stage in cases["1M"]["stages"]:
            a, b = cases["1M"]["stages"][stage], cases["100k"]["stages"][stage]
            g = a["s"] / b["s"]
            gb = (a["baseline_s"] / b["baseline_s"]) if a["baseline_s"] and b["baseline_s"] else None
            growth[stage] = {"growth": g, "baseline_growth": gb, "ok": (g <= TARGET_GROWTH * gb) if gb else None}
        out["growth_1M_over_100k"] = growth
    return out


def table(cases: dict[str, dict]) -> list[str]:
    """The per-stage table of the issue: seconds beside the baseline per size, then the growth
    1M / 100k beside the baseline's growth (target: at most 1.2 x it)."""
    labels = sorted(cases, key=lambda k: SIZES[k])
    growth = summarise(cases).get("growth_1M_over_100k", {})
    lines = ["| stage | " + " | ".join(f"{k} s (baseline s, ratio)" for k in labels)
             + (" | 1M / 100k (baseline's, ok) |" if growth else " |"),
             "|---|" + "---|" * (len(labels) + bool(growth))]
    for stage in cases[labels[0]]["stages"]:
        cells = []
        for k in labels:
            e = cases[k]["stages"][stage]
            cells.append(f"{e['s']:.3g}" + (f" ({e['baseline_s']:.3g}, {e['ratio']:.2f}x)" if e["baseline_s"] else ""))
        if growth:
            g = growth[stage]
            cells.append(f"{g['growth']:.3g}" + (f" ({g['baseline_growth']:.3g}, {'ok' if g['ok'] else 'missed'})"
                                                 if g["baseline_growth"] else " (no baseline)"))
        lines.append(f"| {stage} | " + " | ".join(cells) + " |")
    tail = " | |" if growth else " |"
    lines.append("| z projection points/s | " + " | ".join(f"{cases[k]['project_points_per_s']:.3g}" for k in labels) + tail)
    lines.append("| peak RSS kB / collar vertex | " + " | ".join(
        f"{cases[k]['run']['rss_kb_per_collar_vertex']:.3g} ({cases[k]['run']['max_rss_kb'] / 1e6:.2f} GB)" for k in labels) + tail)
    lines.append("| run, terrain from the database (cache off): wall s (export s) | " + " | ".join(
        _uncached_cell(cases[k]) for k in labels) + tail)
    lines.append("| export baseline: bytes; its repeats; the machine's dirty pool at each | " + " | ".join(
        _pool_cell(cases[k]) for k in labels) + tail)
    lines.append("| LR faces loaded (load ratio to bare COPY) | " + " | ".join(
        f"{cases[k]['case']['lr_faces']:,} ({cases[k]['load_lr']['ratio']:.2f}x)" for k in labels) + tail)
    lines.append("| measured at (load average) | " + " | ".join(
        f"{cases[k].get('measured_at', '?')} ({', '.join(f'{x:.1f}' for x in cases[k].get('loadavg', []))})"
        for k in labels) + tail)
    return lines


def _pool_cell(case: dict) -> str:
    """The export baseline's bytes, its repeats and the dirty-page pool they met (absent from
    results saved before the baseline measured them)."""
    e = case["baselines"].get("export_same_bytes")
    if not e:
        return "-"
    return (f"{e['bytes'] / 1e6:.0f} MB; " + "/".join(f"{t:.3g}" for t in e["all_s"]) + " s; "
            + "/".join(f"{d:.0f}" for d in e["dirty_mb_at_starts"]) + " MB")


def _uncached_cell(case: dict) -> str:
    """The cache-off run's wall and export seconds (absent from results saved before it existed)."""
    u = case.get("run_terrain_from_database")
    return f"{u['wall_s']:.3g} ({u['export_s']:.3g})" if u else "-"


def run(dsn: str, labels: list[str]) -> dict:
    from collar.db.connect import connect

    conn = connect(dsn)
    cases: dict[str, dict] = {}
    fresh = os.environ.get("BENCH_FRESH") == "1"
    try:
        for label in labels:
            saved = work_dir() / label / "result.json"
            if saved.exists() and not fresh:
                cases[label] = json.loads(saved.read_text())
                cases[label]["reused_from"] = str(saved)
            else:
                cases[label] = bench_size(conn, dsn, label)
                cases[label]["measured_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
                cases[label]["loadavg"] = list(os.getloadavg())
                saved.write_text(json.dumps(cases[label], default=str))
            print(f"  perobject {label}: {json.dumps(cases[label]['stages'], default=str)}", file=sys.stderr)
    finally:
        conn.close()
    return {"cases": cases, "summary": summarise(cases), "table": table(cases)}


if __name__ == "__main__":
    from benchdb import bench_dsn, drop_bench_db

    labels = sys.argv[1:] or selected_sizes()
    url, own = bench_dsn(None)
    try:
        res = run(url, labels)
        print(json.dumps(res, indent=2, default=str))
    finally:
        if own:
            drop_bench_db()
