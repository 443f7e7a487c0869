"""Automatic borders (collar.detect) on synthetic pits, beside the LR height lookup of the same
HR vertices (the one step any detection must pay: Δz needs the terrain under every vertex)."""

from __future__ import annotations

import time

from collar.detect import detect_borders, lr_heights
from collar_testing import objects


def bench(quick: bool) -> dict:
    sizes = [150] if quick else [150, 450, 1000]  # grid cells a side: 23 k, 204 k, 1 M HR vertices
    rows = []
    for n in sizes:
        h = 0.5
        side = n * h
        case = objects.pits([(0.3 * side, 0.3 * side, 0.6 * side, 0.55 * side)], n=n, h=h, name=f"pit{n}")
        t = time.perf_counter()
        lr_heights(case.hr.vertices, case.lr.vertices, case.lr.faces)  # the same call detect_borders makes
        base = time.perf_counter() - t
        t = time.perf_counter()
        det = detect_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces)
        took = time.perf_counter() - t
        missed = int((case.object_face & ~det.object_face).sum())
        rows.append({"vertices": case.hr.n_vertices, "faces": case.hr.n_faces, "detect_s": took,
                     "lr_lookup_baseline_s": base, "ratio": took / base if base else None,
                     "object_faces_missed": missed})
    return {"sizes": rows, "target": "detection at 1M HR vertices <= 30 s, no object face missed",
            "met": all(r["object_faces_missed"] == 0 for r in rows)
            and (quick or rows[-1]["detect_s"] <= 30.0)}
