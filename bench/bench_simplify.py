"""Benchmark of step 4: removals per second, and quality against MeshLab's quadric collapse.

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
from collar_testing.checker import check_simplification, ensure_blend_weight, measure_error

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
    v, f, d_n, frozen, _ = transition_surface(400)
    simplify(v, f, tolerance_field(d_n, 0.25), frozen)


def bench_speed(sizes=(10_000, 100_000, 1_000_000), eps_max: float = 0.25) -> list[dict]:
    """Removals per second of ``collar.simplify``; baseline: MeshLab's quadric collapse on the
    same surface down to the same face count, timed in the same run (no error bound there)."""
    ensure_blend_weight()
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
        c = time.process_time()
        r = simplify(v, f, eps, frozen)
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


def run(sizes=(10_000, 100_000, 1_000_000)) -> dict:
    """All figures: ``speed`` (per size) and ``quadric`` (equal-error comparison)."""
    return {
        "numba": HAVE_NUMBA,
        "cpu_count": os.cpu_count(),
        "speed": bench_speed(sizes),
        "quadric": bench_quadric(),
    }


if __name__ == "__main__":
    sz = tuple(int(s) for s in sys.argv[1:]) or (10_000, 100_000, 1_000_000)
    print(json.dumps(run(sz), indent=2))
