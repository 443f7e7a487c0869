"""Benchmark of step 4: refinement vs removal vs pydelatin (issue 14), the curve sweep,
removals per second, and quality against MeshLab's quadric collapse.

``run()`` returns a dict of figures; ``python bench/bench_simplify.py [sizes...]`` prints it as
JSON. Surfaces are transition-like: a square DEM patch (``shared/data/dem_minnesota_1m.npz``
resampled, plus 2 cm noise as a scan would have; a synthetic fractal field if the file is
absent) with a round object cut out in the middle, frozen along both borders, eps growing from
0 at the object to eps_max at the outer border (eq. 5).

The quadric comparison (``pymeshlab``, benchmark only) collapses a patch to a target triangle
count, measures the result's exact max vertical error with ``collar_testing.checker``, then runs
``collar.simplify`` with that error as a constant eps and reports both triangle counts.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from collar.simplify import HAVE_NUMBA, simplify, tolerance_field
from collar_testing.checker import check_simplification, measure_error

ROOT = Path(__file__).resolve().parents[1]

DEM = ROOT.parent / "shared" / "data" / "dem_minnesota_1m.npz"


def _height_source():
    if DEM.exists():
        z = np.load(DEM)["z"]
        z = np.where(np.isfinite(z), z, np.nanmean(z))
        return z, "dem_minnesota_1m"
    rng = np.random.default_rng(0)  # synthetic: spectral fractal, ~1 m cells
    k = np.fft.fftfreq(400)[:, None] ** 2 + np.fft.fftfreq(400)[None, :] ** 2
    spec = (rng.normal(size=(400, 400)) + 1j * rng.normal(size=(400, 400))) / np.maximum(k, 1e-4) ** 1.1
    z = np.real(np.fft.ifft2(spec))
    return 5 * (z - z.mean()) / z.std(), "synthetic_fractal"


def transition_surface(n_vertices: int, seed: int = 0, hole: bool = True):
    """A square grid patch (~n_vertices) over the DEM, object disc removed.

    Returns vertices (n, 3) float64, faces (m, 3) int64, d_n (n,), frozen (n,) bool, source.
    """
    from scipy.ndimage import map_coordinates

    src, name = _height_source()
    N = max(8, int(round(np.sqrt(n_vertices))))
    side = float(min(src.shape) - 1)  # metres (1 m cells)
    g = np.linspace(0.0, side, N)
    x, y = np.meshgrid(g, g)
    x = x.ravel()
    y = y.ravel()
    rng = np.random.default_rng(seed)
    z = map_coordinates(src, [y, x], order=1) + 0.02 * rng.normal(size=x.size)
    idx = np.arange(N * N).reshape(N, N)
    a = idx[:-1, :-1].ravel()
    b = idx[:-1, 1:].ravel()
    c = idx[1:, 1:].ravel()
    d = idx[1:, :-1].ravel()
    f = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)
    cx = cy = side / 2
    r = np.hypot(x - cx, y - cy)
    r_in, r_out = 0.15 * side, 0.5 * side
    if hole:
        f = f[~(r[f] < r_in).any(axis=1)]
    used = np.zeros(len(x), bool)
    used[f.ravel()] = True
    d_n = np.clip((r_out - r) / (r_out - r_in), 0.0, 1.0)
    # frozen: the object's border ring (the hole boundary) and the outer boundary
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(he, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    frozen = np.zeros(len(x), bool)
    frozen[he[cnt[inv.ravel()] == 1].ravel()] = True
    d_n[frozen & (r < r_in + side / N * 2)] = 1.0
    return np.c_[x, y, z], f, d_n, frozen, name


def _quadric_collapse(v: np.ndarray, f: np.ndarray, target_faces: int, placement: bool = False):
    """MeshLab quadric edge collapse to ``target_faces``; returns (vertices, faces, seconds)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    t = time.perf_counter()
    # every parameter given: pymeshlab keeps them between calls in one process
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces), targetperc=0.0, qualitythr=0.3, preserveboundary=True,
        boundaryweight=1.0, preservenormal=True, preservetopology=True,
        optimalplacement=placement, planarquadric=False, planarweight=0.001,
        qualityweight=False, autoclean=True, selected=False,
    )
    dt = time.perf_counter() - t
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64), dt


def _warm_up() -> None:
    """Compile / load the numba kernels once so the first size does not pay for it."""
    from collar.refine import warm_up_insertion

    v, f, d_n, frozen, _ = transition_surface(400)
    for method in ("refine", "removal"):
        simplify(v, f, tolerance_field(d_n, 0.25), frozen, method=method)
    warm_up_insertion()  # the exact check's fix kernels, which a small surface may not call


def bench_speed(sizes=(10_000, 100_000, 1_000_000), eps_max: float = 0.25) -> list[dict]:
    """Removals per second of ``collar.simplify``; baseline: MeshLab's quadric collapse on the
    same surface down to the same face count, timed in the same run (no error bound there)."""
    try:
        import pymeshlab  # noqa: F401
        have_meshlab = True
    except ImportError:
        have_meshlab = False
    _warm_up()
    out = []
    for n in sizes:
        v, f, d_n, frozen, name = transition_surface(n)
        eps = tolerance_field(d_n, eps_max)
        t = time.perf_counter()
        rr = simplify(v, f, eps, frozen, method="refine")
        dt_refine = time.perf_counter() - t
        t = time.perf_counter()
        c = time.process_time()
        r = simplify(v, f, eps, frozen, method="removal")
        dt = time.perf_counter() - t
        cpu = time.process_time() - c  # the machine is shared: CPU time is the steadier figure
        greedy = dt - r.stats["seconds_prepare"] - r.stats["seconds_initial_queue"]
        entry = {
            "vertices": int(len(v)), "faces_in": int(len(f)), "faces_out": int(len(r.faces)),
            "removed": r.removed, "seconds": round(dt, 3),
            "cpu_seconds": round(cpu, 3),
            "seconds_prepare": round(r.stats["seconds_prepare"], 3),
            "seconds_initial_queue": round(r.stats["seconds_initial_queue"], 3),
            "removals_per_s": round(r.removed / dt),
            "removals_per_cpu_s": round(r.removed / max(cpu, 1e-9)),
            "removals_per_s_greedy_phase": round(r.removed / max(greedy, 1e-9)),
            "evaluations": r.stats["evaluations"], "eps_max": eps_max, "source": name,
            "refine_seconds": round(dt_refine, 3), "refine_faces_out": int(len(rr.faces)),
            "removal_over_refine_seconds": round(dt / max(dt_refine, 1e-9), 2),
            "target_removals_per_s": 50_000, "met": r.removed / dt >= 50_000,
        }
        if have_meshlab:
            qv, qf, qdt = _quadric_collapse(v, f, len(r.faces))
            q_removed = int(len(np.unique(f)) - len(np.unique(qf)))
            entry["baseline_quadric_seconds"] = round(qdt, 3)
            entry["baseline_quadric_faces_out"] = int(len(qf))
            entry["baseline_quadric_removals_per_s"] = round(q_removed / qdt)
            entry["ours_over_quadric_time"] = round(dt / qdt, 3)
        out.append(entry)
    return out


def bench_quadric(n_vertices: int = 40_000, target_fraction: float = 0.1) -> dict:
    """Triangle counts at equal max vertical error: MeshLab quadric collapse vs ours."""
    try:
        import pymeshlab
    except ImportError:
        return {"skipped": "pymeshlab not installed (pip install pymeshlab)"}
    v, f, _, _, name = transition_surface(n_vertices, hole=False)
    res = {"vertices": int(len(v)), "faces_in": int(len(f)), "source": name}
    for placement in (False, True):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
        target = int(len(f) * target_fraction)
        # every parameter given: pymeshlab keeps them between calls in one process
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=target, targetperc=0.0, qualitythr=0.3, preserveboundary=True,
            boundaryweight=1.0, preservenormal=True, preservetopology=True,
            optimalplacement=placement, planarquadric=False, planarweight=0.001,
            qualityweight=False, autoclean=True, selected=False,
        )
        m = ms.current_mesh()
        qv = np.asarray(m.vertex_matrix(), np.float64)
        qf = np.asarray(m.face_matrix(), np.int64)
        # quadric may flip faces in plan: count them, measure on the CCW ones' union anyway
        a, b, c = (qv[qf[:, i], :2] for i in range(3))
        s = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        flipped = int((s <= 0).sum())
        key = "quadric_optimal_placement" if placement else "quadric_vertex_subset"
        entry = {"faces": int(len(qf)), "flipped_in_plan": flipped}
        if flipped == 0:
            rep = measure_error(v, f, qv, qf)
            err = rep.max_abs_dz
            entry.update(max_vertical_error=err, outside_points=rep.n_outside)
            t = time.perf_counter()
            r = simplify(v, f, np.full(len(v), err), np.zeros(len(v), bool))
            entry["ours_seconds"] = round(time.perf_counter() - t, 3)
            check_simplification(v, f, np.full(len(v), err), r.keep, r.faces)
            entry["ours_faces_at_same_error"] = int(len(r.faces))
            entry["ours_over_quadric"] = round(len(r.faces) / len(qf), 3)
            # and the other way round: our max error at (at most) the quadric's face count
            lo, hi = 0.0, err
            for _ in range(10):
                mid = 0.5 * (lo + hi)
                if len(simplify(v, f, np.full(len(v), mid), np.zeros(len(v), bool)).faces) <= len(qf):
                    hi = mid
                else:
                    lo = mid
            r = simplify(v, f, np.full(len(v), hi), np.zeros(len(v), bool))
            entry["ours_faces_at_eps"] = int(len(r.faces))
            entry["ours_max_vertical_error_at_quadric_count"] = measure_error(v, f, v, r.faces).max_abs_dz
        res[key] = entry
    return res


def dem_grid(side: int):
    """The Minnesota 1 m DEM as a grid TIN of side x side vertices (mirror-tiled past 400).

    Returns vertices (n, 3) with x = column, y = row, faces (m, 3) CCW, and the height grid.
    """
    src, _ = _height_source()
    big = src
    while min(big.shape) < side:
        big = np.block([[big, big[:, ::-1]], [big[::-1], big[::-1, ::-1]]])
    z = np.ascontiguousarray(big[:side, :side], dtype=np.float64)
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float))
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    idx = np.arange(side * side).reshape(side, side)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)
    return v, f, z


def _pydelatin(z: np.ndarray, eps: float):
    """pydelatin (greedy insertion on the grid) at max_error eps; faces in our vertex indexing.

    pydelatin flips the y axis (its y = rows - 1 - row) and returns float32 heights: its
    vertices are mapped back to our grid indices, whose float64 heights are the true ones.
    """
    from pydelatin import Delatin

    t = time.perf_counter()
    c = time.process_time()
    d = Delatin(z, max_error=eps)
    dt = time.perf_counter() - t
    cpu = time.process_time() - c
    H, W = z.shape
    pv = np.rint(d.vertices[:, :2]).astype(np.int64)
    ours = (H - 1 - pv[:, 1]) * W + pv[:, 0]
    pf = ours[np.asarray(d.triangles, np.int64)]
    return pf, dt, cpu


def _issue14_row(v, f, z, e: float, side: int, true_error_up_to: int, refine_repeats: int = 1) -> dict:
    """One column of issue 14's table: refine, removal and pydelatin at uniform eps e.

    Seconds are wall (``*_seconds``) and CPU of all threads (``*_cpu_seconds``: step 4 runs
    parts on both cores, so its CPU seconds exceed its wall seconds on an idle machine).
    ``refine_repeats``: the refinement that many times, the minimum of each kept (the machine
    is shared: the minimum is the least disturbed run), every sample beside it."""
    frozen = np.zeros(len(v), bool)
    eps = np.full(len(v), e)
    row: dict = {"vertices": int(len(v)), "faces_in": int(len(f)), "eps": e}
    row["load_average_1min"] = round(os.getloadavg()[0], 1)
    for method in ("refine", "removal"):
        walls, cpus = [], []
        for _ in range(refine_repeats if method == "refine" else 1):
            t = time.perf_counter()
            c = time.process_time()
            r = simplify(v, f, eps, frozen, method=method)
            walls.append(round(time.perf_counter() - t, 3))
            cpus.append(round(time.process_time() - c, 3))
        row[f"{method}_faces"] = int(len(r.faces))
        row[f"{method}_seconds"] = min(walls)
        row[f"{method}_cpu_seconds"] = min(cpus)
        row[f"{method}_max_excess"] = r.stats["max_excess"]
        if len(walls) > 1:
            row[f"{method}_seconds_samples"] = walls
            row[f"{method}_cpu_seconds_samples"] = cpus
            row["load_average_1min_after_repeats"] = round(os.getloadavg()[0], 1)
        if method == "refine":
            row["refine_builds"] = r.stats["builds"]
            row["refine_rounds"] = r.stats["rounds"]
            row["refine_refined_vertices"] = r.stats["refined_vertices"]
            row["refine_seconds_refinement"] = round(r.stats["seconds_refine"], 3)
            row["refine_seconds_removal_pass"] = round(r.stats["seconds_removal"], 3)
    try:
        pf, pdt, pcpu = _pydelatin(z, e)
        row["pydelatin_faces"] = int(len(pf))
        row["pydelatin_seconds"] = round(pdt, 3)
        row["pydelatin_cpu_seconds"] = round(pcpu, 3)
        if side <= true_error_up_to:
            row["pydelatin_true_max_error"] = measure_error(v, f, v, pf).max_abs_dz
    except ImportError:
        row["pydelatin"] = "not installed (pip install -e '.[bench]')"
    row["output_fraction"] = round(row["refine_faces"] / len(f), 4)
    row["refine_over_removal_faces"] = round(row["refine_faces"] / row["removal_faces"], 3)
    row["removal_over_refine_seconds"] = round(row["removal_seconds"] / max(row["refine_seconds"], 1e-9), 2)
    print("issue14", json.dumps(row), flush=True)
    return row


def _eps_at_fraction(rows: list[dict], fraction: float) -> float | None:
    """The eps whose refine output is ``fraction`` of the input faces, interpolated in
    log(eps) / log(faces) between the two measured columns around it (3 significant digits)."""
    rs = sorted(rows, key=lambda r: r["eps"])
    target = fraction * rs[0]["faces_in"]
    for a, b in zip(rs, rs[1:], strict=False):
        if a["refine_faces"] >= target >= b["refine_faces"]:
            t = np.log(target / a["refine_faces"]) / np.log(b["refine_faces"] / a["refine_faces"])
            e = float(np.exp(np.log(a["eps"]) + t * (np.log(b["eps"]) - np.log(a["eps"]))))
            return float(f"{e:.3g}")
    return None


def bench_issue14(sides=(316, 1000), eps_values=(0.05, 0.1, 0.2, 0.5), true_error_up_to: int = 316) -> list[dict]:
    """Issue 14's table, same run: uniform eps on the DEM grid, faces and seconds of the
    refinement (default), of the removal simplifier, and of pydelatin; pydelatin's true max
    error (checker: every grid vertex and every edge crossing) where the grid is small enough
    to check in bench time (``true_error_up_to``). Per side one more column: the eps where the
    refinement's output is ~10 % of the input faces (interpolated from the measured columns,
    then measured; flagged ``eps_10pct``), where issue 14's 3 s target applies."""
    rows = []
    _warm_up()  # numba's compile (or cache load) is not step 4's time
    for side in sides:
        v, f, z = dem_grid(side)
        mine = [_issue14_row(v, f, z, e, side, true_error_up_to) for e in eps_values]
        e10 = _eps_at_fraction(mine, 0.1)
        if e10 is not None and e10 not in eps_values:
            extra = _issue14_row(v, f, z, e10, side, true_error_up_to, refine_repeats=3)
            extra["eps_10pct"] = True
            mine.append(extra)
        rows += mine
    return rows


def step4_target(rows: list[dict]) -> dict:
    """Issue 14's speed target on the largest size: refine <= 3 s at the ~10 % output column
    (min of 3 repeats). Met on the wall seconds, the time step 4 takes; its CPU seconds (all
    threads: the parallel parts run on both cores) are reported beside them."""
    n = max(r["vertices"] for r in rows)
    at = [r for r in rows if r["vertices"] == n and r.get("eps_10pct")]
    if not at:
        return {"target": "step 4 <= 3 s at ~10 % output", "met": None, "why": "no ~10 % column measured"}
    r = at[0]
    return {"target": f"step 4 <= 3 s (wall, min of 3) at {n:,} vertices, eps {r['eps']:g} "
                      f"(output {100 * r['output_fraction']:.1f} % of the input faces)",
            "refine_cpu_seconds": r["refine_cpu_seconds"], "refine_seconds": r["refine_seconds"],
            "refine_seconds_samples": r.get("refine_seconds_samples"),
            "load_average_1min": r["load_average_1min"],
            "met": r["refine_seconds"] <= 3.0}


def bench_curve(side: int = 1000) -> dict:
    """The curve strategy's sweep (one refinement over decreasing levels) against one
    simplification at the eps where the output is ~10 % of the input, same surface, same run."""
    from collar.epsilon import simplification_curve

    v, f, _ = dem_grid(side)
    frozen = np.zeros(len(v), bool)
    d_n = np.zeros(len(v))  # eps = eps_max everywhere (d_n = 0: outer border and beyond)
    t = time.perf_counter()
    c = time.process_time()
    curve = simplification_curve(v, f, d_n, frozen, np.linspace(0.05, 1.0, 20))
    sweep = time.perf_counter() - t
    sweep_cpu = time.process_time() - c
    # eps of the ~10 % output, from the curve itself
    target = 0.1 * len(f)
    i = int(np.argmin(np.abs(curve.n_faces - target)))
    e10 = float(curve.eps[i])
    t = time.perf_counter()
    c = time.process_time()
    r = simplify(v, f, np.full(len(v), e10), frozen)
    one = time.perf_counter() - t
    one_cpu = time.process_time() - c
    return {
        "vertices": int(len(v)), "sweep_seconds": round(sweep, 3), "levels_done": int(len(curve.eps)),
        "smallest_eps_done": float(curve.eps[0]), "faces_at_smallest": int(curve.n_faces[0]),
        "eps_10pct": e10, "one_simplification_seconds": round(one, 3), "faces_one": int(len(r.faces)),
        "sweep_cpu_seconds": round(sweep_cpu, 3), "one_simplification_cpu_seconds": round(one_cpu, 3),
        "sweep_over_one": round(sweep / max(one, 1e-9), 2),
        "sweep_over_one_cpu": round(sweep_cpu / max(one_cpu, 1e-9), 2), "target_sweep_over_one": 4.0,
        "met": sweep_cpu <= 4.0 * one_cpu, "load_average_1min": round(os.getloadavg()[0], 1),
    }


def run(sizes=(10_000, 100_000, 1_000_000)) -> dict:
    """All figures: ``issue14`` (refinement / removal / pydelatin on the DEM grid), ``curve``,
    ``speed`` (transition-like surfaces, both methods) and ``quadric`` (equal-error comparison)."""
    sides = tuple(int(round(np.sqrt(n))) for n in sizes if n >= 100_000) or (316,)
    res: dict = {"numba": HAVE_NUMBA, "cpu_count": os.cpu_count()}
    res["issue14"] = bench_issue14(sides)
    res["curve"] = bench_curve(max(sides))
    res["speed"] = bench_speed(sizes)
    res["quadric"] = bench_quadric()
    tgt = step4_target(res["issue14"])
    res["table"] = issue14_table(res["issue14"], res["curve"]).splitlines() + ["", f"target: {tgt['target']}: "
                   f"{tgt.get('refine_cpu_seconds')} CPU s / {tgt.get('refine_seconds')} s wall at load "
                   f"{tgt.get('load_average_1min')}: {'met' if tgt['met'] else 'NOT met'}"]
    res["summary"] = {
        "targets": {
            tgt["target"]: tgt["met"],
            "faces at equal exact error <= removal simplifier's": all(r["refine_faces"] <= r["removal_faces"]
                                                                      for r in res["issue14"]),
            "faces <= pydelatin's at its (grid-only) max_error": all(
                r["refine_faces"] <= r.get("pydelatin_faces", np.inf) for r in res["issue14"]),
            "curve sweep <= 4x one simplification": res["curve"]["met"],
        },
        "removals_per_s": {str(e["vertices"]): e["removals_per_s"] for e in res["speed"]},
    }
    return res


def main(argv: list[str]) -> None:
    """``bench_simplify.py [sizes...]``: every figure as JSON; ``bench_simplify.py issue14
    [sides...]``: only issue 14's table and the curve sweep (the largest side), as markdown."""
    if argv and argv[0] == "issue14":
        sides = tuple(int(s) for s in argv[1:]) or (316, 1000)
        rows = bench_issue14(sides)
        curve = bench_curve(max(sides))
        print(issue14_table(rows, curve))
        tgt = step4_target(rows)
        print(json.dumps({"issue14": rows, "curve": curve, "step4_target": tgt}, default=str))
        return
    sz = tuple(int(s) for s in argv) or (10_000, 100_000, 1_000_000)
    print(json.dumps(run(sz), indent=2, default=str))


def issue14_table(rows: list[dict], curve: dict | None = None) -> str:
    """Issue 14's table as markdown, from :func:`bench_issue14` rows (and :func:`bench_curve`)."""
    out = []
    for n in sorted({r["vertices"] for r in rows}):
        rs = sorted((r for r in rows if r["vertices"] == n), key=lambda r: r["eps"])
        out += [f"### {n:,} vertices (Minnesota 1 m DEM grid{', mirror-tiled' if n > 160_000 else ''}), uniform eps",
                "", "| eps (m) | " + " | ".join(f"{r['eps']:g}" for r in rs) + " |",
                "|---|" + "---|" * len(rs)]

        def line(label, fn, rs=rs, out=out):
            out.append(f"| {label} | " + " | ".join(fn(r) for r in rs) + " |")

        line("output / input faces (refine)", lambda r: f"{100 * r['refine_faces'] / r['faces_in']:.1f} %"
             + (" (~10 % column)" if r.get("eps_10pct") else ""))
        line("load average (1 min) at the row's start", lambda r: f"{r.get('load_average_1min', '-')}")
        line("collar refine (default): faces / wall s", lambda r: f"{r['refine_faces']:,} / {r['refine_seconds']:.2f}"
             + (" (min of 3)" if "refine_seconds_samples" in r else ""))
        line("  CPU s (all threads): refine / removal / pydelatin",
             lambda r: f"{r.get('refine_cpu_seconds', 0):.2f} / {r.get('removal_cpu_seconds', 0):.2f} / "
                       f"{r.get('pydelatin_cpu_seconds', 0):.2f}")
        line("  of which refinement / removal pass (s)",
             lambda r: f"{r['refine_seconds_refinement']:.2f} / {r['refine_seconds_removal_pass']:.2f}")
        line("collar removal (before): faces / s", lambda r: f"{r['removal_faces']:,} / {r['removal_seconds']:.2f}")
        line("pydelatin: faces / s", lambda r: f"{r.get('pydelatin_faces', '-'):,} / {r.get('pydelatin_seconds', 0):.2f}"
             if "pydelatin_faces" in r else "-")
        line("pydelatin true max error", lambda r: f"{r['pydelatin_true_max_error']:.3f}" if "pydelatin_true_max_error" in r else "-")
        line("refine / removal faces", lambda r: f"{r['refine_over_removal_faces']:.3f}")
        line("removal / refine seconds", lambda r: f"{r['removal_over_refine_seconds']:.2f}")
        line("refine max(|dz| - eps)", lambda r: f"{r['refine_max_excess']:.1e}")
        out.append("")
    if curve:
        out += ["### curve strategy sweep", "", "| figure | value |", "|---|---|"]
        out += [f"| {k} | {v} |" for k, v in curve.items()]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main(sys.argv[1:])
