"""A case whose HR object is a real range scan set onto a DEM (``make_scan_case``).

The scan (``scan_face000.ply`` of the shared data) is GPL-3: cases built from it are used from the
shared folder and never committed (``meta["do_not_commit"]``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy import sparse

from collar.errors import BorderError, InputError
from collar.mesh import TriMesh, boundary_edges, edges_of
from collar.samples import Case
from collar_testing.cases import borders_geojson, loops_from_edges
from collar_testing.dem import SOURCES, choose_centre, hash_unit, load_dem, lr_grid, sample_dem

__all__ = ["make_scan_case"]


def _clean_scan(vertices: np.ndarray, faces: np.ndarray, max_rounds: int = 50) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Largest edge-connected component, pinched boundary vertices removed; returns vertices,
    faces (compacted) and the boundary loops."""
    faces = np.asarray(faces, dtype=np.int64)
    for _ in range(max_rounds):
        # keep the largest edge-connected component
        he = edges_of(faces)
        und = np.sort(he, axis=1)
        _, inv = np.unique(und, axis=0, return_inverse=True)
        inv = inv.ravel()
        fidx = np.repeat(np.arange(len(faces)), 3)
        order = np.argsort(inv, kind="stable")
        same = inv[order][1:] == inv[order][:-1]
        a, b = fidx[order][:-1][same], fidx[order][1:][same]
        g = sparse.coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(len(faces), len(faces)))
        _, lab = sparse.csgraph.connected_components(g, directed=False)
        faces = faces[lab == np.argmax(np.bincount(lab))]
        be = boundary_edges(faces)
        starts, cnt = np.unique(be[:, 0], return_counts=True)
        pinched = starts[cnt > 1]
        # also vertices where non-manifold edges meet
        if len(pinched) == 0:
            try:
                loops = loops_from_edges(be)
            except BorderError:
                loops = None
            if loops is not None:
                break
        bad = np.isin(faces, pinched).any(axis=1)
        faces = faces[~bad]
    else:
        raise InputError("could not clean the scan's boundary into simple loops")
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return np.asarray(vertices)[used], remap[faces], [remap[lp] for lp in loops]


def _loop_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0] - xy[0, 0], xy[:, 1] - xy[0, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def make_scan_case(
    scan_path: str | os.PathLike[str],
    dem_path: str | os.PathLike[str],
    *,
    object_width: float = 8.0,
    collar_width: float = 6.0,
    hr_cell: float | None = None,
    centre: tuple[float, float] | None = None,
    lr_spacing: float | None = None,
    lr_extent: float | None = 120.0,
    z_offset: float = 0.30,
    tilt_deg: tuple[float, float] = (0.15, -0.10),
    roughness: float = 0.02,
    seed: int = 0,
    name: str = "scan_on_dem",
) -> Case:
    """A case whose HR object is a real range scan (2.5D relative to the scanner) set onto a DEM.

    The scan (e.g. ``scan_face000.ply``, GPL-3: use it from the shared folder, never commit a
    derived file) is cleaned (largest component, pinched boundary vertices removed), scaled to
    ``object_width`` in plan, its depth (scanner z, towards the scanner) scaled alike and added
    to the DEM ground under it: a relief standing on the terrain. The collar is a constrained
    Delaunay triangulation (``triangle``) of a grid of spacing ``hr_cell`` (default: the scan's
    median edge length after scaling, times 4) between the scan's outer boundary and a square
    ``collar_width`` beyond the scan's bounding box; its vertices take DEM heights (bicubic) plus
    roughness. The scan's own holes stay open edges of the HR object (zone A).

    Returns
    -------
    Case
        ``hr_object_face`` = the scan's faces; one inner loop (the scan's outer boundary); the
        outer loop = the square; ``meta["licence"]`` says the scan's licence.
    """
    import plyfile
    import shapely
    import triangle

    dem = load_dem(dem_path)
    ply = plyfile.PlyData.read(str(scan_path), known_list_len={"face": {"vertex_indices": 3}})
    sv = np.stack([np.asarray(ply["vertex"].data[k], dtype=np.float64) for k in "xyz"], axis=1)
    sf = np.asarray(ply["face"].data["vertex_indices"], dtype=np.int64).reshape(-1, 3)
    sv, sf, loops = _clean_scan(sv, sf)
    areas = [_loop_area(sv[lp, :2]) for lp in loops]
    k_out = int(np.argmax(areas))
    if areas[k_out] <= 0:
        raise InputError("the scan's outer boundary is not counter-clockwise in plan", hint="is it 2.5D?")
    outer_scan = loops[k_out]
    lo, hi = sv[:, :2].min(0), sv[:, :2].max(0)
    s = object_width / float(hi[0] - lo[0])
    mid = (lo + hi) / 2
    edge_len = np.linalg.norm(sv[sf[:, 0], :2] - sv[sf[:, 1], :2], axis=1)
    h = float(hr_cell) if hr_cell is not None else float(np.median(edge_len)) * s * 4.0
    half = (hi - lo) * s / 2 + collar_width
    lr_step = max(1, int(round((max(5.0, dem.dx) if lr_spacing is None else lr_spacing) / dem.dx)))
    margin = 2 * lr_step * dem.dx + 2 * dem.dx
    if centre is None:
        cx, cy = choose_centre(dem, float(half[0]) + margin, float(half[1]) + margin)
    else:
        cx, cy = float(centre[0]), float(centre[1])
    # scan into world plan coordinates; depth above the local ground
    X = cx + (sv[:, 0] - mid[0]) * s
    Y = cy + (sv[:, 1] - mid[1]) * s
    z_ref = float(np.median(sv[outer_scan, 2]))
    Z = sample_dem(dem, X, Y, 3) + (sv[:, 2] - z_ref) * s
    # collar grid outside the scan's outline (kept a little away from it), square boundary
    nx, ny = int(np.ceil(2 * half[0] / h)), int(np.ceil(2 * half[1] / h))
    gx = cx - nx * h / 2 + np.arange(nx + 1) * h
    gy = cy - ny * h / 2 + np.arange(ny + 1) * h
    GX, GY = np.meshgrid(gx, gy)
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    GX, GY, ii, jj = GX.ravel(), GY.ravel(), ii.ravel(), jj.ravel()
    outline = shapely.Polygon(np.c_[X[outer_scan], Y[outer_scan]])
    far = shapely.distance(outline, shapely.points(GX, GY)) > 0.5 * h
    on_sq = (ii == 0) | (jj == 0) | (ii == nx) | (jj == ny)
    keep = far | on_sq
    GX, GY, ii, jj, on_sq = GX[keep], GY[keep], ii[keep], jj[keep], on_sq[keep]
    gz = sample_dem(dem, GX, GY, 3) + roughness * hash_unit(ii, jj, seed)
    # triangulate the collar in a local origin
    n_loop = len(outer_scan)
    pts = np.concatenate([np.c_[X[outer_scan], Y[outer_scan]], np.c_[GX, GY]]) - [cx, cy]
    gi = np.flatnonzero(on_sq)
    ang = np.arctan2(GY[gi] - cy, GX[gi] - cx)
    ring = n_loop + gi[np.argsort(ang, kind="stable")]
    segs = np.concatenate([
        np.c_[np.arange(n_loop), np.roll(np.arange(n_loop), -1)],
        np.c_[ring, np.roll(ring, -1)],
    ])
    hole = np.array(outline.representative_point().coords[0]) - [cx, cy]
    t = triangle.triangulate({"vertices": pts, "segments": segs, "holes": hole[None]}, "pQ")
    if len(t["vertices"]) != len(pts):
        raise InputError("the collar triangulation needed Steiner points", hint="use another hr_cell")
    cf = t["triangles"].astype(np.int64)
    # HR = scan vertices, then collar grid vertices; collar faces index the scan loop directly
    n_s = len(sv)
    cmap = np.concatenate([outer_scan, n_s + np.arange(len(GX))])
    verts = np.concatenate([np.c_[X, Y, Z], np.c_[GX, GY, gz]])
    faces = np.concatenate([sf, cmap[cf]])
    obj = np.zeros(len(faces), dtype=bool)
    obj[: len(sf)] = True
    tx, ty = np.tan(np.radians(tilt_deg[0])), np.tan(np.radians(tilt_deg[1]))
    verts[:, 2] += z_offset + tx * (verts[:, 0] - cx) + ty * (verts[:, 1] - cy)
    hr = TriMesh(verts, faces).validate()
    outer_loop = cmap[ring]
    window = None if lr_extent is None else (cx - lr_extent, cx + lr_extent, cy - lr_extent, cy + lr_extent)
    lr, dropped = lr_grid(dem, lr_step, window)
    src = SOURCES.get(dem.name, {"licence": "see the data's README", "source": dem.note})
    meta: dict[str, Any] = {
        "name": name,
        "crs": dem.crs,
        "dem": dem.name,
        "licence": f"HR object: GPL-3 (MeshLab sample {Path(scan_path).name}; do not commit derived files); "
        f"terrain: {src['licence']}",
        "source": f"{Path(scan_path).name} placed onto {dem.name} ({src['source']})",
        "centre": [cx, cy],
        "hr": {"cell": h, "vertices": hr.n_vertices, "faces": hr.n_faces, "scan_vertices": n_s,
               "scan_faces": len(sf), "scan_holes": len(loops) - 1, "scale": s},
        "collar_width": collar_width,
        "object": {"kind": "scan", "faces": int(obj.sum()), "width": object_width},
        "co_registration": {"z_offset": z_offset, "tilt_deg": list(tilt_deg), "about": [cx, cy]},
        "lr": {"spacing": lr_step * dem.dx, "step_cells": lr_step, "extent": lr_extent, "vertices": lr.n_vertices,
               "faces": lr.n_faces, "faces_dropped_nodata": dropped},
        "outer": "hr_boundary",
        "inner_borders": 1,
        "false_origin": list(dem.false_origin),
        "do_not_commit": True,
    }
    borders = borders_geojson(hr, [outer_scan], outer_loop, crs=dem.crs, name=name)
    return Case(name, hr, lr, obj, [outer_scan], outer_loop, borders, dem.crs, meta)
