"""Step 3 alone (issue 7, branch `blend`): ``blend()`` with the fast marching of collar.blend
beside the former banded sweep (collar_testing.banded_eikonal), same process, same mesh.

The mesh is the bench case's transition mesh built without the database: the HR patch of
:func:`collar_testing.cases.make_case` on the Minnesota DEM (as bench_perobject.py), step 1 by
:func:`collar_testing.exact.collar_input`, step 2 by :func:`collar.triangulate.triangulate_transition`.
Wall and CPU seconds (the machine is shared, CPU time is the steadier figure) and the load average
beside each repeat, and the largest difference of the two results.

    python bench/bench_blend.py [100k 1M]      # prints JSON
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_transition import DEM

SIZES = {"10k": 10_000, "100k": 100_000, "1M": 1_000_000}


def transition_mesh(n: int):
    from collar.triangulate import triangulate_transition
    from collar_testing.cases import make_case
    from collar_testing.exact import collar_input

    return triangulate_transition(collar_input(make_case(DEM, hr_vertices_target=n, name="blend")))


def _banded_geodesic(mesh, progress=None):
    """The former geodesic_distances (banded sweep) with the present NaN / 0 outside zone C."""
    from collar_testing.banded_eikonal import banded_distances

    d_in, d_out = banded_distances(mesh)
    d_in[~mesh.in_zone_c], d_out[~mesh.in_zone_c] = np.nan, 0.0
    return d_in, d_out


def run_blend(mesh, banded: bool):
    """``collar.blend.blend`` as the worker calls it; with ``banded`` its distances by the former
    sweep (d_n, λ and z by the very same code)."""
    from unittest import mock

    from collar import blend as b

    if not banded:
        return b.blend(mesh, progress=lambda f: None)
    with mock.patch.object(b, "geodesic_distances", _banded_geodesic):
        return b.blend(mesh, progress=lambda f: None)


def bench_size(label: str, repeat: int = 3) -> dict:
    from collar.blend import compile_kernels

    compile_kernels()
    mesh = transition_mesh(SIZES[label])
    rec: dict = {"transition_vertices": int(mesh.n_vertices), "zone_c_faces": int(mesh.face_in_zone_c.sum()),
                 "hr_collar_vertices": int((mesh.origin == 0).sum()), "new_wall_s": [], "new_cpu_s": [],
                 "old_wall_s": [], "old_cpu_s": [], "load1": []}
    for _ in range(repeat):
        for name, banded in (("old", True), ("new", False)):
            rec["load1"].append(round(os.getloadavg()[0], 1))
            w, c = time.perf_counter(), time.process_time()
            out = run_blend(mesh, banded)
            rec[f"{name}_wall_s"].append(round(time.perf_counter() - w, 3))
            rec[f"{name}_cpu_s"].append(round(time.process_time() - c, 3))
            rec[name] = out
    zc = mesh.in_zone_c
    f = mesh.faces[mesh.face_in_zone_c]
    xy = mesh.xyz[:, :2] - mesh.centre
    rec["h_med"] = float(np.median(np.hypot(*(xy[f[:, 0]] - xy[f[:, 1]]).T)))
    for name in ("d_in", "d_out", "z"):
        diff = np.abs(getattr(rec["old"], name)[zc] - getattr(rec["new"], name)[zc])
        rec[f"max_abs_diff_{name}"], rec[f"mean_abs_diff_{name}"] = float(diff.max()), float(diff.mean())
    del rec["old"], rec["new"]
    return rec


if __name__ == "__main__":
    labels = sys.argv[1:] or ["100k", "1M"]
    print(json.dumps({label: bench_size(label) for label in labels}, indent=1))
