"""A case whose HR object is a real range scan set onto a DEM (``make_scan_case``).

The scan (``scan_face000.ply`` of the shared data) is GPL-3: cases built from it are used from the
shared folder and never committed (``meta["do_not_commit"]``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from collar.errors import BorderError, InputError
from collar.mesh import TriMesh, boundary_edges, edges_of
from collar.samples import Case
from collar_testing.cases import borders_geojson, loops_from_edges
from collar_testing.dem import SOURCES, Dem, choose_centre, hash_unit, load_dem, lr_grid, sample_dem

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
    dem = load_dem(dem_path)
    scan = read_scan(scan_path)
    place = place_scan(scan, dem, object_width=object_width, collar_width=collar_width, hr_cell=hr_cell,
                       centre=centre, lr_spacing=lr_spacing)
    grid = collar_grid(place, dem, len(scan.outer), roughness=roughness, seed=seed)
    cf = triangulate_collar(place, place.xyz[scan.outer, :2], grid)
    # HR = scan vertices, then collar grid vertices; collar faces index the scan loop directly
    n_s = len(scan.vertices)
    cmap = np.concatenate([scan.outer, n_s + np.arange(len(grid.xyz))])
    verts = np.concatenate([place.xyz, grid.xyz])
    faces = np.concatenate([scan.faces, cmap[cf]])
    obj = np.zeros(len(faces), dtype=bool)
    obj[: len(scan.faces)] = True
    cx, cy = place.centre
    tx, ty = np.tan(np.radians(tilt_deg[0])), np.tan(np.radians(tilt_deg[1]))
    verts[:, 2] += z_offset + tx * (verts[:, 0] - cx) + ty * (verts[:, 1] - cy)
    hr = TriMesh(verts, faces).validate()
    outer_loop = cmap[grid.ring]
    window = None if lr_extent is None else (cx - lr_extent, cx + lr_extent, cy - lr_extent, cy + lr_extent)
    lr, dropped = lr_grid(dem, place.lr_step, window)
    src = SOURCES.get(dem.name, {"licence": "see the data's README", "source": dem.note})
    meta: dict[str, Any] = {
        "name": name,
        "crs": dem.crs,
        "dem": dem.name,
        "licence": f"HR object: GPL-3 (MeshLab sample {Path(scan_path).name}; do not commit derived files); "
        f"terrain: {src['licence']}",
        "source": f"{Path(scan_path).name} placed onto {dem.name} ({src['source']})",
        "centre": [cx, cy],
        "hr": {"cell": place.h, "vertices": hr.n_vertices, "faces": hr.n_faces, "scan_vertices": n_s,
               "scan_faces": len(scan.faces), "scan_holes": scan.n_loops - 1, "scale": place.scale},
        "collar_width": collar_width,
        "object": {"kind": "scan", "faces": int(obj.sum()), "width": object_width},
        "co_registration": {"z_offset": z_offset, "tilt_deg": list(tilt_deg), "about": [cx, cy]},
        "lr": {"spacing": place.lr_step * dem.dx, "step_cells": place.lr_step, "extent": lr_extent,
               "vertices": lr.n_vertices, "faces": lr.n_faces, "faces_dropped_nodata": dropped},
        "outer": "hr_boundary",
        "inner_borders": 1,
        "false_origin": list(dem.false_origin),
        "do_not_commit": True,
    }
    borders = borders_geojson(hr, [scan.outer], outer_loop, crs=dem.crs, name=name)
    return Case(name, hr, lr, obj, [scan.outer], outer_loop, borders, dem.crs, meta)


@dataclass
class Scan:
    """A cleaned scan in its own frame: vertices (n, 3), faces (m, 3), its outer boundary loop."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    outer: NDArray[np.int64]
    n_loops: int  # boundary loops: the outer one and the scan's holes


@dataclass
class ScanPlacement:
    """The scan scaled and set onto the DEM: world xyz (n, 3), centre, scale, collar extent."""

    xyz: NDArray[np.float64]
    centre: tuple[float, float]
    scale: float
    h: float  # collar grid spacing
    half: NDArray[np.float64]  # half sizes of the collar square
    lr_step: int
    outline: Any  # shapely Polygon of the scan's outer boundary in world plan coordinates


@dataclass
class CollarGrid:
    """Collar grid vertices (k, 3) outside the scan's outline, and the square's CCW ring as HR
    indices counted after the scan's outer-loop vertices (``n_loop + grid index``)."""

    xyz: NDArray[np.float64]
    ring: NDArray[np.int64]


def read_scan(scan_path: str | os.PathLike[str]) -> Scan:
    """The scan's largest clean component and its outer boundary (the CCW loop of largest area)."""
    import plyfile

    ply = plyfile.PlyData.read(str(scan_path), known_list_len={"face": {"vertex_indices": 3}})
    sv = np.stack([np.asarray(ply["vertex"].data[k], dtype=np.float64) for k in "xyz"], axis=1)
    sf = np.asarray(ply["face"].data["vertex_indices"], dtype=np.int64).reshape(-1, 3)
    sv, sf, loops = _clean_scan(sv, sf)
    areas = [_loop_area(sv[lp, :2]) for lp in loops]
    k_out = int(np.argmax(areas))
    if areas[k_out] <= 0:
        raise InputError("the scan's outer boundary is not counter-clockwise in plan", hint="is it 2.5D?")
    return Scan(sv, sf, loops[k_out], len(loops))


def place_scan(scan: Scan, dem: Dem, *, object_width: float, collar_width: float, hr_cell: float | None,
               centre: tuple[float, float] | None, lr_spacing: float | None) -> ScanPlacement:
    """Scale the scan to ``object_width``, centre it, and stand its depth on the DEM ground."""
    import shapely

    sv = scan.vertices
    lo, hi = sv[:, :2].min(0), sv[:, :2].max(0)
    s = object_width / float(hi[0] - lo[0])
    mid = (lo + hi) / 2
    edge_len = np.linalg.norm(sv[scan.faces[:, 0], :2] - sv[scan.faces[:, 1], :2], axis=1)
    h = float(hr_cell) if hr_cell is not None else float(np.median(edge_len)) * s * 4.0
    half = (hi - lo) * s / 2 + collar_width
    lr_step = max(1, int(round((max(5.0, dem.dx) if lr_spacing is None else lr_spacing) / dem.dx)))
    margin = 2 * lr_step * dem.dx + 2 * dem.dx
    if centre is None:
        cx, cy = choose_centre(dem, float(half[0]) + margin, float(half[1]) + margin)
    else:
        cx, cy = float(centre[0]), float(centre[1])
    # scan into world plan coordinates; depth above the local ground
    x = cx + (sv[:, 0] - mid[0]) * s
    y = cy + (sv[:, 1] - mid[1]) * s
    z_ref = float(np.median(sv[scan.outer, 2]))
    z = sample_dem(dem, x, y, 3) + (sv[:, 2] - z_ref) * s
    outline = shapely.Polygon(np.c_[x[scan.outer], y[scan.outer]])
    return ScanPlacement(np.c_[x, y, z], (cx, cy), s, h, half, lr_step, outline)


def collar_grid(place: ScanPlacement, dem: Dem, n_loop: int, *, roughness: float, seed: int) -> CollarGrid:
    """Grid points of the collar square kept half a cell off the scan's outline, DEM heights plus
    roughness, and the square's boundary as a CCW ring."""
    import shapely

    (cx, cy), h, half = place.centre, place.h, place.half
    nx, ny = int(np.ceil(2 * half[0] / h)), int(np.ceil(2 * half[1] / h))
    gx = cx - nx * h / 2 + np.arange(nx + 1) * h
    gy = cy - ny * h / 2 + np.arange(ny + 1) * h
    gx2, gy2 = np.meshgrid(gx, gy)
    ii2, jj2 = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    gxs, gys, ii, jj = gx2.ravel(), gy2.ravel(), ii2.ravel(), jj2.ravel()
    far = shapely.distance(place.outline, shapely.points(gxs, gys)) > 0.5 * h
    on_sq = (ii == 0) | (jj == 0) | (ii == nx) | (jj == ny)
    keep = far | on_sq
    gxs, gys, ii, jj, on_sq = gxs[keep], gys[keep], ii[keep], jj[keep], on_sq[keep]
    gz = sample_dem(dem, gxs, gys, 3) + roughness * hash_unit(ii, jj, seed)
    gi = np.flatnonzero(on_sq)
    ang = np.arctan2(gys[gi] - cy, gxs[gi] - cx)
    return CollarGrid(np.c_[gxs, gys, gz], n_loop + gi[np.argsort(ang, kind="stable")])


def triangulate_collar(place: ScanPlacement, ring_xy: np.ndarray, grid: CollarGrid) -> NDArray[np.int64]:
    """CDT of the collar (in a local origin) between the scan's outline ``ring_xy`` (its outer loop's
    world plan coordinates) and the square; faces index the outline's vertices first, then the
    grid's. No Steiner points are accepted."""
    import triangle

    centre = np.array(place.centre)
    n_loop = len(ring_xy)
    pts = np.concatenate([ring_xy, grid.xyz[:, :2]]) - centre
    segs = np.concatenate([
        np.c_[np.arange(n_loop), np.roll(np.arange(n_loop), -1)],
        np.c_[grid.ring, np.roll(grid.ring, -1)],
    ])
    hole = np.array(place.outline.representative_point().coords[0]) - centre
    t = triangle.triangulate({"vertices": pts, "segments": segs, "holes": hole[None]}, "pQ")
    if len(t["vertices"]) != len(pts):
        raise InputError("the collar triangulation needed Steiner points", hint="use another hr_cell")
    return np.asarray(t["triangles"], dtype=np.int64)
