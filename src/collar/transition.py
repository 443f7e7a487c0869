"""Steps 2–4 in order, on arrays: the pure core the worker calls (no database here).

    step 1 (SQL, ``sql/zone_c.sql`` + ``sql/delta_z.sql``)  ->  :class:`CollarInput`
    step 2 :func:`collar.triangulate.triangulate_transition`  ->  TransitionMesh
    step 3 :func:`collar.blend.blend`                         ->  blended heights
    step 4 :func:`collar.simplify.simplify`                   ->  fewer, larger triangles outward
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from collar.blend import BlendResult, blend
from collar.mesh import ORIGIN_CROSSING
from collar.tolerance import DEFAULT, Tolerance
from collar.triangulate import CollarInput, TransitionMesh, triangulate_transition

Progress = Callable[[str, float], None]


@dataclass
class TransitionParams:
    """What a run asks for (``model.runs.params``)."""

    weight: str = "spline"
    eps_strategy: str = "none"  # one of collar.eps_strategies.STRATEGIES
    eps_max: float | None = None
    sigma_h: float | None = None
    density_floor: bool = False

    @classmethod
    def from_dict(cls, d: dict) -> TransitionParams:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d and d[k] is not None})


@dataclass
class TransitionResult:
    """The transition surface, ready to write.

    ``vertices`` maps column name -> (N,) array: x, y, z, z_low, z_high, dz, d_n, lambda, eps
    (float64), origin (uint8), source_vertex_id (int64, -1 for crossings). ``faces`` (F, 3) int64
    indexes them. ``unsimplified`` keeps the step-3 surface (xyz (N0, 3), faces (F0, 3)).
    """

    vertices: dict[str, NDArray]
    faces: NDArray[np.int64]
    mesh: TransitionMesh
    blended: BlendResult
    unsimplified: tuple[NDArray[np.float64], NDArray[np.int64]]
    counts: dict[str, int | float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    epsilon: dict[str, Any] = field(default_factory=dict)
    simplify_stats: dict[str, Any] = field(default_factory=dict)
    kept: NDArray[np.bool_] | None = None  # (N0,) unsimplified vertices still in ``vertices``


def build_transition_surface(
    inp: CollarInput,
    params: TransitionParams,
    *,
    tol: Tolerance = DEFAULT,
    progress: Progress | None = None,
    curve_png: Path | None = None,
    lr_ring: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None,
) -> TransitionResult:
    """Run steps 2–4 on the output of step 1.

    ``lr_ring`` (vertices, faces): the LR triangles around the imported ones, for
    ``lr-irregularity`` when zone C lies inside one LR triangle (paper §3.4.1.3).
    """
    report = progress or (lambda step, frac: None)
    timings: dict[str, float] = {}

    report("triangulate", 0.0)
    t = time.perf_counter()
    mesh = triangulate_transition(inp, tol, progress=lambda f: report("triangulate", f))
    timings["triangulate_s"] = time.perf_counter() - t

    report("blend", 0.0)
    t = time.perf_counter()
    bl = blend(mesh, params.weight, progress=lambda f: report("blend", f))
    timings["blend_s"] = time.perf_counter() - t
    report("blend", 1.0)

    xyz = np.column_stack([mesh.xyz[:, 0], mesh.xyz[:, 1], bl.z])
    faces = mesh.faces
    keep = np.ones(len(xyz), dtype=bool)
    eps = np.full(len(xyz), np.nan)
    epsilon: dict[str, object] = {"strategy": "none", "value": None, "reason": "no simplification asked for"}
    stats: dict[str, object] = {}
    if params.eps_strategy != "none":
        report("simplify", 0.0)
        t = time.perf_counter()
        keep, faces, eps, epsilon, stats = _simplify_step(inp, params, mesh, bl, xyz, tol, report, curve_png, lr_ring)
        timings["simplify_s"] = time.perf_counter() - t

    # compact to the kept vertices, keeping their order
    new_index = np.cumsum(keep) - 1
    out_faces = new_index[faces]
    dz = mesh.z_high - mesh.z_low
    cols: dict[str, NDArray] = {
        "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
        "z_low": mesh.z_low, "z_high": mesh.z_high, "dz": dz,
        "d_n": bl.d_n, "lambda": bl.lam, "eps": eps,
        "origin": mesh.origin.astype(np.uint8), "source_vertex_id": mesh.source_id.astype(np.int64),
    }
    cols = {k: np.ascontiguousarray(v[keep]) for k, v in cols.items()}
    counts = {
        "transition_vertices_unsimplified": int(len(xyz)),
        "transition_faces_unsimplified": int(len(mesh.faces)),
        "transition_vertices": int(keep.sum()),
        "transition_faces": int(len(out_faces)),
        "outer_border_crossings": int((mesh.origin == ORIGIN_CROSSING).sum()),
        **{f"triangulate_{k}": v for k, v in mesh.stats.items() if isinstance(v, (int, float))},
    }
    return TransitionResult(cols, out_faces, mesh, bl, (xyz, mesh.faces), counts, timings, epsilon, stats, keep)


def _simplify_step(
    inp: CollarInput, params: TransitionParams, mesh: TransitionMesh, bl: BlendResult, xyz: NDArray[np.float64],
    tol: Tolerance, report: Progress, curve_png: Path | None,
    lr_ring: tuple[NDArray[np.float64], NDArray[np.int64]] | None,
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.float64], dict[str, object], dict[str, object]]:
    """Step 4: eps_max by the chosen strategy, then the simplification within eq. 5's field.
    Returns (keep, faces, eps, epsilon description, simplifier stats)."""
    from collar.epsilon import choose_eps_max
    from collar.simplify import density_floor_field, simplify, tolerance_field

    faces = mesh.faces
    keep = np.ones(len(xyz), dtype=bool)
    eps = np.full(len(xyz), np.nan)
    stats: dict[str, object] = {}
    frozen = frozen_vertices(mesh)
    strategy: str | float = params.eps_strategy
    if params.eps_strategy == "value" and params.eps_max is not None:
        strategy = params.eps_max
    choice = choose_eps_max(
        strategy, sigma_h_value=params.sigma_h, lr_vertices=inp.lr_xyz, lr_faces=inp.lr_faces,
        lr_ring_vertices=None if lr_ring is None else lr_ring[0],
        lr_ring_faces=None if lr_ring is None else lr_ring[1],
        vertices=xyz, faces=faces, d_n=bl.d_n, frozen=frozen, kind=params.weight, plot_path=curve_png,
    )
    epsilon = {"strategy": choice.strategy, "value": choice.value, "reason": choice.reason, **choice.details}
    if choice.value is not None and choice.value > 0:
        eps = tolerance_field(bl.d_n, choice.value, params.weight)
        floor = None
        if params.density_floor:
            hr_spacing, lr_spacing = _spacings(mesh)
            floor = density_floor_field(bl.d_n, hr_spacing, lr_spacing)
        res = simplify(xyz, faces, eps, frozen, density_floor=floor, tol=tol,
                       progress=lambda f: report("simplify", f))
        keep, faces = res.keep, res.faces
        stats = dict(res.stats) if hasattr(res, "stats") else {}
        stats["removed"] = int(res.removed)
    return keep, faces, eps, epsilon, stats


def frozen_vertices(mesh: TransitionMesh) -> NDArray[np.bool_]:
    """The vertices step 4 keeps whatever eps allows: the inner borders, the boundary of R,
    the outer border's vertices (HR ones and its LR-edge crossings) and every vertex outside it.

    Why these (issue 14): outside the outer border the transition surface is the LR surface cut
    by the border (docs/design.md §3.2); its LR vertices and crossings stay, and so do the LR edge
    pieces between them (the simplifier keeps every original edge between frozen vertices as a
    constraint). The outer border itself is the seam with the LR model: frozen whole, it is the
    same polyline in every run (whatever eps_max), so the transition surface and the LR cut
    along it meet without a crack to re-check. The HR-dense ring this leaves at the junction is
    input spacing, not simplification: ``density_grows_outward`` leaves the faces touching it
    out (:func:`collar.quality.check_density`).
    """
    return mesh.on_inner_border | mesh.on_r_boundary | ~mesh.in_zone_c | mesh.on_outer_border


def _spacings(mesh: TransitionMesh) -> tuple[float, float]:
    """Median edge length among HR-only and LR-only edges of the unsimplified surface."""
    e = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    length = np.hypot(*(mesh.xyz[e[:, 0], :2] - mesh.xyz[e[:, 1], :2]).T)
    o = mesh.origin
    hr = (o[e[:, 0]] == 0) & (o[e[:, 1]] == 0)
    lr = (o[e[:, 0]] != 0) & (o[e[:, 1]] != 0)
    hr_spacing = float(np.median(length[hr])) if hr.any() else float(np.median(length))
    lr_spacing = float(np.median(length[lr])) if lr.any() else hr_spacing
    return hr_spacing, max(lr_spacing, hr_spacing)
