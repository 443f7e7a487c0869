"""HR/LR/borders cases built from a DEM, as a user would bring them.

A *case* (``collar.samples.Case``) is:

- **HR**: a fine triangulated patch (a regular grid finer than the DEM, heights by bicubic
  upsampling plus a small deterministic roughness) with an **object** in the middle, an excavation
  pit or a raised block whose steep walls are carved into / extruded from the surface, and a ring of
  ground around it, the **collar**.
- **LR**: a coarse TIN of a much larger area, every k-th DEM cell triangulated as a grid; cells
  without data (NaN) are left out of the triangulation.
- a vertical **offset and tilt** of HR against LR, as co-registration leaves them;
- **borders** as a GeoJSON FeatureCollection: ``role=inner`` (the object's outline, a closed loop of
  HR vertices joined by HR edges) and ``role=outer`` (the HR boundary, an inset loop of HR vertices,
  or ``auto``).

Both meshes keep the DEM's real georeference. Everything is deterministic: the same arguments give
the same bytes. :func:`make_case` reads as its recipe: plan the patch, lay the HR ground grid, carve
the object, misregister HR, choose the outer border, thin the DEM into LR, describe the case.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from collar.errors import BorderError, InputError
from collar.mesh import TriMesh, boundary_edges
from collar.ply import write_ply
from collar.samples import Case
from collar_testing.dem import (
    SOURCES,
    Dem,
    choose_centre,
    grid_faces,
    hash_unit,
    load_dem,
    lr_grid,
    sample_dem,
    window_valid,
)

__all__ = [
    "ObjectKind",
    "ObjectShape",
    "OuterMode",
    "borders_geojson",
    "loops_from_edges",
    "make_case",
    "object_mask",
    "write_case",
]

ObjectKind = Literal["pit", "block", "none"]
ObjectShape = Literal["rect", "L", "disc"]
OuterMode = Literal["hr_boundary", "inset", "auto"]


def loops_from_edges(edges: np.ndarray) -> list[NDArray[np.int64]]:
    """Chain directed boundary edges (k, 2) int into closed loops.

    Each loop is a (n,) int64 array of vertex indices, starting at its smallest index, not
    repeating the first vertex. Loops are sorted by first vertex.

    Raises
    ------
    BorderError
        If a vertex starts or ends more than one edge (a pinched boundary) or a chain is open.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges) == 0:
        return []
    starts, counts = np.unique(edges[:, 0], return_counts=True)
    if (counts > 1).any() or len(np.unique(edges[:, 1])) != len(edges):
        bad = int(starts[counts > 1][0]) if (counts > 1).any() else -1
        raise BorderError(
            f"boundary is pinched: a vertex (e.g. {bad}) is on two loops",
            hint="choose an object outline that does not touch itself diagonally",
        )
    nxt = dict(zip(edges[:, 0].tolist(), edges[:, 1].tolist()))
    loops: list[NDArray[np.int64]] = []
    seen: set[int] = set()
    for s in sorted(nxt):
        if s in seen:
            continue
        loop = [s]
        seen.add(s)
        v = nxt[s]
        while v != s:
            if v not in nxt:
                raise BorderError(f"boundary chain from vertex {s} is open at vertex {v}")
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def object_mask(u: np.ndarray, v: np.ndarray, shape: ObjectShape, ax: float, ay: float) -> np.ndarray:
    """Cell mask for an object of half sizes ax, ay centred at (0, 0); u, v cell-centre offsets."""
    if shape == "rect":
        return (np.abs(u) < ax) & (np.abs(v) < ay)
    if shape == "L":
        return (np.abs(u) < ax) & (np.abs(v) < ay) & ~((u > 0) & (v > 0))
    if shape == "disc":
        return (u / ax) ** 2 + (v / ay) ** 2 < 1.0
    raise InputError(f"unknown object shape {shape!r}", hint="use 'rect', 'L' or 'disc'")


@dataclass(frozen=True)
class PatchPlan:
    """The resolved sizes and place of an HR patch: every length in the DEM's units."""

    dem: Dem
    h: float  # HR grid spacing
    nx: int  # HR cells along x
    ny: int  # HR cells along y
    cx: float  # object centre
    cy: float
    collar_width: float
    ox: float  # object bounding box (0 for object_kind "none")
    oy: float
    object_height: float
    lr_step: int  # LR spacing in DEM cells
    margin: float  # valid DEM needed around the patch

    @property
    def xmin(self) -> float:
        return self.cx - self.nx * self.h / 2

    @property
    def ymin(self) -> float:
        return self.cy - self.ny * self.h / 2


@dataclass
class HrGrid:
    """The HR node grid: integer indices (I, J), plan coordinates, DEM ground heights, CCW faces."""

    i: NDArray[np.int64]
    j: NDArray[np.int64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    ground: NDArray[np.float64]
    faces: NDArray[np.int64]


@dataclass
class CarvedObject:
    """Heights after carving the object, its faces (zone A), its outline loops and its metadata."""

    z: NDArray[np.float64]
    object_face: NDArray[np.bool_]
    inner_loops: list[NDArray[np.int64]]
    meta: dict[str, Any]


def plan_patch(
    dem: Dem,
    *,
    hr_vertices_target: int | None,
    hr_cell: float | None,
    centre: tuple[float, float] | None,
    collar_width: float | None,
    object_size: tuple[float, float] | None,
    object_kind: ObjectKind,
    object_height: float | None,
    lr_spacing: float | None,
) -> PatchPlan:
    """Resolve the defaults (which scale with the DEM cell ``c``), the HR spacing and the centre."""
    cs = dem.dx
    collar_width = 15.0 * cs if collar_width is None else float(collar_width)
    ox, oy = (20.0 * cs, 14.0 * cs) if object_size is None else (float(object_size[0]), float(object_size[1]))
    if object_kind == "none":
        ox = oy = 0.0
    object_height = max(2.5 * cs, 1.0) if object_height is None else float(object_height)
    lr_step = max(1, int(round((max(5.0, cs) if lr_spacing is None else lr_spacing) / cs)))
    width, height = ox + 2 * collar_width, oy + 2 * collar_width
    if collar_width <= 0 or width <= 0 or height <= 0:
        raise InputError("collar_width and object_size must be positive")
    h, nx, ny = hr_spacing(width, height, hr_vertices_target, hr_cell)
    if collar_width < 3 * h:
        raise InputError(f"collar_width {collar_width:g} is less than 3 HR cells ({h:g})")
    margin = 2 * lr_step * cs + 2 * cs
    half_w, half_h = nx * h / 2 + margin, ny * h / 2 + margin
    if centre is None:
        cx, cy = choose_centre(dem, half_w, half_h)
    else:
        cx, cy = float(centre[0]), float(centre[1])
        if not window_valid(dem, cx - half_w, cx + half_w, cy - half_h, cy + half_h):
            raise InputError(
                f"the DEM has no data (NaN or outside) within the HR patch at centre ({cx}, {cy}) plus a margin of {margin:g}",
                hint="move the centre or leave it to the automatic choice",
            )
    return PatchPlan(dem, h, nx, ny, cx, cy, collar_width, ox, oy, object_height, lr_step, margin)


def hr_spacing(width: float, height: float, target: int | None, cell: float | None) -> tuple[float, int, int]:
    """HR spacing and cell counts: ``cell`` if given, else the spacing whose grid has ``target`` nodes."""
    if cell is None:
        if target is None or target < 16:
            raise InputError("give hr_cell or hr_vertices_target >= 16")
        # (width·u + 1)(height·u + 1) = target, solved for u = cells per unit length
        a, b, cc = width * height, width + height, 1.0 - float(target)
        u = (-b + np.sqrt(b * b - 4 * a * cc)) / (2 * a)
        nx = max(4, int(round(width * u)))
        h = width / nx
    else:
        h = float(cell)
        nx = max(4, int(round(width / h)))
    return h, nx, max(4, int(round(height / h)))


def hr_ground_grid(plan: PatchPlan, interp_order: int) -> HrGrid:
    """The HR node grid over the patch, heights upsampled from the DEM."""
    i2, j2 = np.meshgrid(np.arange(plan.nx + 1, dtype=np.int64), np.arange(plan.ny + 1, dtype=np.int64))
    i, j = i2.ravel(), j2.ravel()
    x = np.asarray(plan.xmin + i * plan.h, dtype=np.float64)
    y = np.asarray(plan.ymin + j * plan.h, dtype=np.float64)
    ground = sample_dem(plan.dem, x, y, interp_order)
    return HrGrid(i, j, x, y, ground, grid_faces(plan.nx, plan.ny))


def carve_object(plan: PatchPlan, grid: HrGrid, kind: ObjectKind, shape: ObjectShape) -> CarvedObject:
    """Set the object's inside nodes to its level: a pit's floor below the lowest rim ground, a
    block's top above the highest ground of its footprint; its walls are the HR cells of the rim."""
    nx, ny, h = plan.nx, plan.ny, plan.h
    ic, jc = np.meshgrid(np.arange(nx), np.arange(ny))
    u = plan.xmin + (ic + 0.5) * h - plan.cx
    v = plan.ymin + (jc + 0.5) * h - plan.cy
    cell_mask = object_mask(u, v, shape, plan.ox / 2, plan.oy / 2) if kind != "none" else np.zeros_like(u, bool)
    z = grid.ground.copy()
    object_face = np.repeat(cell_mask.ravel(), 2)
    meta: dict[str, Any] = {"kind": kind}
    if not cell_mask.any():
        return CarvedObject(z, object_face, [], meta)
    if cell_mask[0].any() or cell_mask[-1].any() or cell_mask[:, 0].any() or cell_mask[:, -1].any():
        raise InputError("object touches the HR boundary", hint="increase collar_width")
    # node is inside the object (off its outline) if all four cells around it are object cells
    pad = np.zeros((ny + 2, nx + 2), dtype=bool)
    pad[1:-1, 1:-1] = cell_mask
    inside = (pad[:-1, :-1] & pad[:-1, 1:] & pad[1:, :-1] & pad[1:, 1:]).ravel()  # (ny+1)·(nx+1)
    rim = np.zeros(len(z), dtype=bool)
    rim[grid.faces[object_face].ravel()] = True
    rim &= ~inside
    if kind == "pit":
        level = float(grid.ground[rim].min()) - plan.object_height
    elif kind == "block":
        level = float(grid.ground[rim | inside].max()) + plan.object_height
    else:
        raise InputError(f"unknown object kind {kind!r}", hint="use 'pit', 'block' or 'none'")
    z[inside] = level
    meta.update(
        shape=shape,
        size=[plan.ox, plan.oy],
        level=level,
        height=plan.object_height,
        wall_slope_deg=float(np.degrees(np.arctan2(plan.object_height, h))),
        faces=int(object_face.sum()),
    )
    return CarvedObject(z, object_face, loops_from_edges(boundary_edges(grid.faces[object_face])), meta)


def misregister(plan: PatchPlan, grid: HrGrid, z: np.ndarray, *, roughness: float, seed: int,
                z_offset: float, tilt_deg: tuple[float, float]) -> TriMesh:
    """The HR mesh: roughness, then the co-registration error of HR against LR (offset and tilt)."""
    z = z + roughness * hash_unit(grid.i, grid.j, seed)
    tx, ty = np.tan(np.radians(tilt_deg[0])), np.tan(np.radians(tilt_deg[1]))
    z = z + z_offset + tx * (grid.x - plan.cx) + ty * (grid.y - plan.cy)
    return TriMesh(np.stack([grid.x, grid.y, z], axis=1), grid.faces)


def grid_ring(nx: int, ny: int, k: int) -> NDArray[np.int64]:
    """Node indices of the CCW ring ``k`` cells inside the boundary of an (nx × ny)-cell grid."""
    i0, i1, j0, j1 = k, nx - k, k, ny - k
    bottom = [(i, j0) for i in range(i0, i1)]
    right = [(i1, j) for j in range(j0, j1)]
    top = [(i, j1) for i in range(i1, i0, -1)]
    left = [(i0, j) for j in range(j1, j0, -1)]
    pts = np.array(bottom + right + top + left, dtype=np.int64)
    return pts[:, 1] * (nx + 1) + pts[:, 0]


def outer_border_loop(plan: PatchPlan, grid: HrGrid, carved: CarvedObject, outer: OuterMode,
                      outer_inset: float | None) -> NDArray[np.int64] | None:
    """The outer border as HR vertex indices: the HR boundary, an inset ring, or None (``auto``)."""
    if outer == "hr_boundary":
        return grid_ring(plan.nx, plan.ny, 0)
    if outer == "inset":
        k = max(1, int(round((plan.collar_width / 5 if outer_inset is None else outer_inset) / plan.h)))
        loop = grid_ring(plan.nx, plan.ny, k)
        if carved.object_face.any() and np.isin(loop, grid.faces[carved.object_face]).any():
            raise InputError("outer_inset reaches the object", hint="use a smaller inset")
        return loop
    if outer == "auto":
        return None
    raise InputError(f"unknown outer mode {outer!r}", hint="use 'hr_boundary', 'inset' or 'auto'")


def lr_for_case(plan: PatchPlan, lr_extent: float | None) -> tuple[TriMesh, int]:
    """The LR TIN (the whole DEM, or ±``lr_extent`` around the centre) and its dropped no-data faces."""
    if lr_extent is None:
        return lr_grid(plan.dem, plan.lr_step, None)
    need = max(plan.nx, plan.ny) * plan.h / 2 + plan.margin
    if lr_extent < need:
        raise InputError(f"lr_extent {lr_extent:g} does not cover the HR patch widely (need >= {need:g})")
    cx, cy = plan.cx, plan.cy
    return lr_grid(plan.dem, plan.lr_step, (cx - lr_extent, cx + lr_extent, cy - lr_extent, cy + lr_extent))


def case_meta(plan: PatchPlan, name: str, hr: TriMesh, lr: TriMesh, dropped: int, carved: CarvedObject, *,
              interp_order: int, roughness: float, seed: int, z_offset: float, tilt_deg: tuple[float, float],
              lr_extent: float | None, outer: OuterMode) -> dict[str, Any]:
    """Parameters, provenance, attribution and counts of a case (JSON-serialisable, ``case.json``)."""
    dem = plan.dem
    src = SOURCES.get(dem.name, {"licence": "see the data's README", "source": dem.note})
    x, y = hr.vertices[:, 0], hr.vertices[:, 1]
    return {
        "name": name,
        "crs": dem.crs,
        "units": "metre" if dem.crs.startswith("EPSG:26") else "unknown",
        "dem": dem.name,
        "dem_note": dem.note,
        "licence": src["licence"],
        "source": src["source"],
        "centre": [plan.cx, plan.cy],
        "hr": {
            "cell": plan.h,
            "nx": plan.nx,
            "ny": plan.ny,
            "vertices": hr.n_vertices,
            "faces": hr.n_faces,
            "bbox": [float(x.min()), float(y.min()), float(x.max()), float(y.max())],
            "upsampling": {1: "bilinear", 3: "bicubic"}.get(interp_order, f"spline order {interp_order}"),
            "roughness": roughness,
            "seed": seed,
        },
        "collar_width": plan.collar_width,
        "object": carved.meta,
        "co_registration": {"z_offset": z_offset, "tilt_deg": list(tilt_deg), "about": [plan.cx, plan.cy]},
        "lr": {
            "spacing": plan.lr_step * dem.dx,
            "step_cells": plan.lr_step,
            "extent": lr_extent,
            "vertices": lr.n_vertices,
            "faces": lr.n_faces,
            "faces_dropped_nodata": dropped,
        },
        "outer": outer,
        "inner_borders": len(carved.inner_loops),
        "false_origin": list(dem.false_origin),
    }


def make_case(
    dem_path: str | os.PathLike[str],
    *,
    hr_vertices_target: int | None = 20000,
    hr_cell: float | None = None,
    centre: tuple[float, float] | None = None,
    collar_width: float | None = None,
    object_size: tuple[float, float] | None = None,
    object_kind: ObjectKind = "pit",
    object_shape: ObjectShape = "rect",
    object_height: float | None = None,
    lr_spacing: float | None = None,
    lr_extent: float | None = None,
    z_offset: float = 0.30,
    tilt_deg: tuple[float, float] = (0.15, -0.10),
    roughness: float = 0.02,
    interp_order: int = 3,
    outer: OuterMode = "hr_boundary",
    outer_inset: float | None = None,
    false_origin: tuple[float, float] | None = None,
    seed: int = 0,
    name: str | None = None,
) -> Case:
    """Build an HR/LR/borders case from a DEM. Long because it documents its twenty keyword
    arguments here, where callers look; the body is the recipe of the module docstring, one line
    per step (plan, ground grid, carve, misregister, outer border, LR, describe).

    Lengths are in the DEM's units (metres for the shared DEMs). Defaults that are ``None`` scale
    with the DEM cell size ``c``.

    Parameters
    ----------
    dem_path
        DEM ``.npz`` (see :func:`collar_testing.dem.load_dem`).
    hr_vertices_target
        Wanted number of HR vertices (10_000, 100_000, 1_000_000 for benchmarks); sets the HR cell.
        Ignored if ``hr_cell`` is given.
    hr_cell
        HR grid spacing. Must be finer than the DEM for the case to make sense (not enforced).
    centre
        (x, y) of the object in world coordinates. ``None``: the position nearest the DEM centre
        whose surroundings (HR patch plus two LR spacings) hold no NaN cell.
    collar_width
        Width of the ground ring between the object's outline and the HR boundary (default 15 c).
    object_size
        (width, height) of the object's bounding box in plan (default 20 c × 14 c).
    object_kind
        ``"pit"`` (floor ``object_height`` below the lowest rim ground), ``"block"`` (flat top
        ``object_height`` above the highest ground of its footprint) or ``"none"`` (collar only,
        no inner border).
    object_shape
        ``"rect"``, ``"L"`` (concave) or ``"disc"`` (staircase outline along HR edges).
    object_height
        Depth of the pit / height of the block (default 2.5 c, at least 1).
    lr_spacing
        LR sample spacing; rounded to a whole number of DEM cells (default max(5, c): 5 m on a
        1 m DEM, the DEM itself on a 30 m one).
    lr_extent
        Half-width of the LR area around the centre; ``None`` = the whole DEM.
    z_offset, tilt_deg
        Co-registration error applied to HR: ``z += z_offset + tan(tx)·(x−cx) + tan(ty)·(y−cy)``.
    roughness
        Amplitude of the deterministic uniform roughness added to HR heights.
    interp_order
        1 bilinear, 3 bicubic upsampling of the DEM for HR.
    outer
        ``"hr_boundary"``: the outer border is the HR boundary loop, written out;
        ``"inset"``: a loop of HR vertices ``outer_inset`` inside the HR boundary (HR faces outside
        it are beyond the border); ``"auto"``: a feature ``{"role": "outer", "auto": true}`` with no
        geometry, meaning the HR boundary.
    outer_inset
        Inset distance for ``outer="inset"`` (default a fifth of the collar width).
    false_origin
        See :func:`collar_testing.dem.load_dem`.
    seed
        Seed of the roughness hash.
    name
        Case name (default from the DEM file and the HR size).

    Returns
    -------
    Case

    Raises
    ------
    InputError
        If the patch does not fit into the valid part of the DEM or parameters are inconsistent.
    """
    dem = load_dem(dem_path, false_origin=false_origin)
    plan = plan_patch(
        dem, hr_vertices_target=hr_vertices_target, hr_cell=hr_cell, centre=centre, collar_width=collar_width,
        object_size=object_size, object_kind=object_kind, object_height=object_height, lr_spacing=lr_spacing,
    )
    grid = hr_ground_grid(plan, interp_order)
    carved = carve_object(plan, grid, object_kind, object_shape)
    hr = misregister(plan, grid, carved.z, roughness=roughness, seed=seed, z_offset=z_offset, tilt_deg=tilt_deg)
    outer_loop = outer_border_loop(plan, grid, carved, outer, outer_inset)
    lr, dropped = lr_for_case(plan, lr_extent)
    name = name or f"{Path(dem.name).stem}_hr{hr.n_vertices}"
    meta = case_meta(plan, name, hr, lr, dropped, carved, interp_order=interp_order, roughness=roughness,
                     seed=seed, z_offset=z_offset, tilt_deg=tilt_deg, lr_extent=lr_extent, outer=outer)
    borders = borders_geojson(hr, carved.inner_loops, outer_loop, crs=dem.crs, name=name)
    return Case(name, hr, lr, carved.object_face, carved.inner_loops, outer_loop, borders, dem.crs, meta)


def borders_geojson(
    hr: TriMesh,
    inner_loops: list[np.ndarray],
    outer_loop: np.ndarray | None,
    *,
    crs: str = "",
    name: str = "",
) -> dict[str, Any]:
    """GeoJSON FeatureCollection of the borders.

    Each loop becomes a ``Polygon`` feature whose ring repeats the HR vertices' exact
    coordinates ``[x, y, z]`` (closed, counter-clockwise), with properties ``role``
    (``"inner"``/``"outer"``), ``name`` and ``hr_vertex_index`` (the loop as HR vertex indices).
    ``outer_loop=None`` writes ``{"role": "outer", "auto": true}`` with a null geometry. A
    ``crs`` member (GDAL's ``urn:ogc:def:crs:EPSG::<code>`` form) is added for EPSG codes.
    """

    def feature(loop: np.ndarray, role: str, fname: str) -> dict[str, Any]:
        loop = np.asarray(loop, dtype=np.int64)
        ring = hr.vertices[np.concatenate([loop, loop[:1]])]
        return {
            "type": "Feature",
            "properties": {"role": role, "name": fname, "hr_vertex_index": loop.tolist()},
            "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]},
        }

    feats = [feature(lp, "inner", f"object {k + 1}") for k, lp in enumerate(inner_loops)]
    if outer_loop is None:
        feats.append({"type": "Feature", "properties": {"role": "outer", "name": "collar", "auto": True}, "geometry": None})
    else:
        feats.append(feature(outer_loop, "outer", "collar"))
    fc: dict[str, Any] = {"type": "FeatureCollection", "name": name or "borders"}
    if crs.upper().startswith("EPSG:"):
        fc["crs"] = {"type": "name", "properties": {"name": f"urn:ogc:def:crs:EPSG::{crs.split(':', 1)[1]}"}}
    fc["features"] = feats
    return fc


def write_case(case: Case, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write ``hr.ply``, ``lr.ply``, ``borders.geojson`` and ``case.json`` (metadata) to a folder.

    Returns a dict name -> path. The bytes depend only on the case (reproducible).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head = [f"collar sample case {case.name}", f"crs {case.crs}", f"source {case.meta.get('source', '')}",
            f"licence {case.meta.get('licence', '')}"]
    paths = {"hr": out / "hr.ply", "lr": out / "lr.ply", "borders": out / "borders.geojson", "meta": out / "case.json"}
    write_ply(paths["hr"], case.hr, comments=head + ["HR patch (object + collar), co-registration offset/tilt applied"])
    write_ply(paths["lr"], case.lr, comments=head + [f"LR TIN, every {case.meta.get('lr', {}).get('step_cells', '?')}-th DEM cell"])
    paths["borders"].write_text(json.dumps(case.borders, indent=1) + "\n")
    paths["meta"].write_text(json.dumps(case.meta, indent=1, sort_keys=True) + "\n")
    return paths
