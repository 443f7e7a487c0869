"""Choosing eps_max, the tolerance at the outer border (paper §3.4.1).

Strategies
----------
``sigma-h``
    eps_max = sigma_H, the LR model's known vertical accuracy (§3.4.1.1).
``lr-irregularity``
    The smallest eps at which the imported LR triangles alone lose a vertex (§3.4.1.2),
    computed directly: for every interior LR vertex, the best removal error over the
    retriangulations :func:`collar.simplify.simplify` tries (Delaunay-like ear clipping, then
    every valid fan), minimised over vertices: simplifying the LR triangles with a constant
    eps removes a vertex exactly when eps >= this value.
``curve``
    The simplification curve (triangle count versus eps_max over a sweep, §3.4.1.3) with its
    knee, where it turns linear, picked automatically.
``none``
    No simplification (the caller skips step 4).
a number
    Used as given.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from collar._kernels import FANMAX, KMAX, adjacency, ear_clip, fan, njit, ring, vertex_triangles
from collar.eps_strategies import STRATEGIES
from collar.errors import InputError
from collar.mesh import signed_area_2d, validate_arrays
from collar.simplify import simplify, tolerance_field
from collar.tolerance import DEFAULT

__all__ = [
    "EpsChoice",
    "LRPlanarError",
    "Curve",
    "sigma_h",
    "lr_irregularity",
    "simplification_curve",
    "find_knee",
    "plot_curve",
    "choose_eps_max",
    "STRATEGIES",
]



@dataclass
class Curve:
    """A simplification curve.

    Attributes
    ----------
    eps : (s,) float64
        eps_max values of the sweep, increasing.
    n_faces, n_vertices : (s,) int64
        Triangles / vertices left after simplifying with each eps_max.
    """

    eps: NDArray[np.float64]
    n_faces: NDArray[np.int64]
    n_vertices: NDArray[np.int64]

    def to_json(self) -> str:
        return json.dumps(
            {"eps": self.eps.tolist(), "n_faces": self.n_faces.tolist(), "n_vertices": self.n_vertices.tolist()}
        )

    @classmethod
    def from_json(cls, text: str) -> Curve:
        d = json.loads(text)
        return cls(np.asarray(d["eps"], float), np.asarray(d["n_faces"], np.int64), np.asarray(d["n_vertices"], np.int64))

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["eps_max", "n_faces", "n_vertices"])
        for e, f, v in zip(self.eps.tolist(), self.n_faces.tolist(), self.n_vertices.tolist()):
            w.writerow([repr(e), f, v])
        return buf.getvalue()


@dataclass
class EpsChoice:
    """eps_max with how and why it was chosen.

    ``strategy`` is one of :data:`collar.eps_strategies.STRATEGIES`
    ``skip`` is True for ``none``.
    ``curve`` holds the sweep for the ``curve`` strategy
    ``details`` the figures behind the
    choice (lr-irregularity: ``eps_dp_r``, ``eps_dp_r_before`` and ``zero_error_vertices_removed``
    for an oversampled LR, ``widened_to_lr_ring``; a fallback: ``fallback_from``).
    """

    value: float
    strategy: str
    reason: str
    curve: Curve | None = field(default=None, repr=False)
    details: dict = field(default_factory=dict)

    @property
    def skip(self) -> bool:
        return self.strategy == "none"


# --------------------------------------------------------------------------------------------
# sigma-h
# --------------------------------------------------------------------------------------------


def sigma_h(value: float) -> EpsChoice:
    """eps_max = sigma_H (the LR model's vertical accuracy, in data units)."""
    v = _positive(value, "sigma_H")
    return EpsChoice(v, "sigma-h", f"eps_max = sigma_H = {v:g} (given LR vertical accuracy)")


def _positive(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise InputError(f"{what} must be a finite number >= 0, got {value!r}")
    return v


# --------------------------------------------------------------------------------------------
# lr-irregularity
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _tri_error(k, px, py, pz, vx, vy, vz, tris, ntri):
    """Max |dz| of retriangulation `tris` of the star polygon against the star itself.

    On the star, the original surface is the fan around v
    the maximum of |dz| sits at v or at
    a crossing of a new diagonal with a spoke v -> p_l (both surfaces linear in each overlay
    cell). Returns inf if the triangulation is not CCW / non-degenerate.
    """
    err = 0.0
    # v in the new triangulation
    found = False
    for j in range(ntri):
        a = tris[j, 0]
        b = tris[j, 1]
        c = tris[j, 2]
        d = (px[b] - px[a]) * (py[c] - py[a]) - (py[b] - py[a]) * (px[c] - px[a])
        if not d > 0.0:
            return np.inf
        w0 = ((px[b] - vx) * (py[c] - vy) - (py[b] - vy) * (px[c] - vx)) / d
        w1 = ((px[c] - vx) * (py[a] - vy) - (py[c] - vy) * (px[a] - vx)) / d
        w2 = 1.0 - w0 - w1
        if not found and min(w0, min(w1, w2)) >= -1e-12:
            found = True
            err = abs(w0 * pz[a] + w1 * pz[b] + w2 * pz[c] - vz)
    if not found:
        return np.inf
    # diagonals x spokes
    for j in range(ntri):
        for e in range(3):
            a = tris[j, e]
            b = tris[j, (e + 1) % 3]
            if b == (a + 1) % k or a == (b + 1) % k or a > b:
                continue  # polygon edge, or diagonal seen from its other triangle
            rx = px[b] - px[a]
            ry = py[b] - py[a]
            for sp in range(k):
                if sp == a or sp == b:
                    continue
                sx = px[sp] - vx
                sy = py[sp] - vy
                den = rx * sy - ry * sx
                if den == 0.0:
                    continue
                apx = vx - px[a]
                apy = vy - py[a]
                t = (apx * sy - apy * sx) / den  # along the diagonal
                u = (apx * ry - apy * rx) / den  # along the spoke v -> p_l
                if t < 0.0 or t > 1.0 or u < 0.0 or u > 1.0:
                    continue
                zd = pz[a] + t * (pz[b] - pz[a])
                zs = vz + u * (pz[sp] - vz)
                d = abs(zd - zs)
                if d > err:
                    err = d
    return err


@njit(cache=True)
def _best_removal_errors(X, Y, Z, F, N, vtri, interior, sin_min, counts):
    """Best single-removal error per interior vertex, over the triangulations simplify tries."""
    n = X.shape[0]
    out = np.full(n, np.inf)
    kmax = KMAX
    ring_v = np.empty(kmax, dtype=np.int64)
    ring_t = np.empty(kmax, dtype=np.int64)
    ring_i = np.empty(kmax, dtype=np.int64)
    px = np.empty(kmax)
    py = np.empty(kmax)
    pz = np.empty(kmax)
    fl = np.zeros(kmax)
    tris = np.empty((kmax, 3), dtype=np.int64)
    diag = np.empty((kmax, 2), dtype=np.int64)
    prv = np.empty(kmax, dtype=np.int64)
    nx = np.empty(kmax, dtype=np.int64)
    for v in range(n):
        if not interior[v]:
            continue
        k = ring(v, F, N, vtri, ring_v, ring_t, ring_i, kmax)
        if k < 3 or k != counts[v]:  # open or pinched star: simplify freezes those
            continue
        for j in range(k):
            px[j] = X[ring_v[j]]
            py[j] = Y[ring_v[j]]
            pz[j] = Z[ring_v[j]]
        best = np.inf
        nt = ear_clip(k, px, py, X[v], Y[v], sin_min, False, fl, tris, diag, prv, nx)
        if nt == k - 2:
            best = _tri_error(k, px, py, pz, X[v], Y[v], Z[v], tris, nt)
        for apex in range(k if 3 < k <= FANMAX else 0):  # every valid fan, as simplify does
            if not fan(k, apex, px, py, sin_min, False, fl, tris, diag):
                continue
            e = _tri_error(k, px, py, pz, X[v], Y[v], Z[v], tris, k - 2)
            if e < best:
                best = e
        out[v] = best
    return out


class LRPlanarError(InputError):
    """lr-irregularity has no positive value: the LR triangles around zone C are one plane
    (every vertex removable at zero error). :func:`choose_eps_max` falls back to the curve."""


def _lr_tin(v: NDArray[np.float64], f: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """CCW, non-degenerate faces and the interior-vertex mask of an LR TIN."""
    area = signed_area_2d(v, f)
    f = np.where((area < 0)[:, None], f[:, ::-1], f)  # orientation does not matter here
    f = np.ascontiguousarray(f[area != 0])
    _, boundary = adjacency(f, len(v))
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    return f, used & ~boundary


def _removal_errors(v: NDArray[np.float64], f: NDArray[np.int64], candidates: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Best single-removal error of each candidate interior vertex (inf elsewhere)."""
    N, _ = adjacency(f, len(v))
    vt = vertex_triangles(f, len(v))
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    sin_min = math.sin(math.radians(DEFAULT.sliver_angle_deg))
    return _best_removal_errors(v[:, 0] - c[0], v[:, 1] - c[1], v[:, 2] - c[2], f, N, vt.first, candidates,
                                sin_min, vt.counts)


def _widen_to_ring(
    v: NDArray[np.float64], f: NDArray[np.int64], interior: NDArray[np.bool_],
    ring_vertices: NDArray[np.float64] | None, ring_faces: NDArray[np.int64] | None, details: dict[str, object],
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_], str]:
    """Zone C inside one LR triangle (no interior vertex among the imported ones): the LR ring
    around them instead, when given and it has one (paper §3.4.1.3). Returns (v, f, interior,
    what was measured)."""
    where = "imported LR triangles"
    if not interior.any() and ring_vertices is not None and ring_faces is not None:
        rv = np.ascontiguousarray(ring_vertices, dtype=np.float64)
        rf = np.ascontiguousarray(ring_faces, dtype=np.int64)
        validate_arrays(rv, rf)
        rf, rint = _lr_tin(rv, rf)
        if rint.any():
            details.update(widened_to_lr_ring=True, imported_faces=int(len(f)), ring_faces=int(len(rf)),
                           ring_interior_vertices=int(rint.sum()))
            v, f, interior = rv, rf, rint
            where = f"LR ring of {len(rf)} triangles around zone C (it lies inside {details['imported_faces']} LR triangle(s))"
    return v, f, interior, where


def _without_redundant_samples(
    v: NDArray[np.float64], f: NDArray[np.int64], interior: NDArray[np.bool_], err: NDArray[np.float64],
    zero: float, where: str, details: dict[str, object],
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """eps_DP^r = 0 (an oversampled LR): the vertices removable at zero error go first (exact
    removal at eps = 0), then the single-removal errors are measured again; only positive
    ones count. Returns (errors, finite mask); LRPlanarError when nothing positive is left."""
    finite = np.isfinite(err)
    details["eps_dp_r_before"] = float(err[finite].min())
    r = simplify(v, f, np.zeros(len(v)), ~interior, method="removal")
    details["zero_error_vertices_removed"] = int(r.removed)
    f = np.ascontiguousarray(r.faces)
    _, interior2 = _lr_tin(v, f)
    interior = interior2 & interior
    err = _removal_errors(v, f, interior) if interior.any() else np.full(len(v), np.inf)
    err = np.where(err > zero, err, np.inf)
    finite = np.isfinite(err)
    if not finite.any():
        raise LRPlanarError(
            f"lr-irregularity: the {where} are one plane: all {details['zero_error_vertices_removed']} "
            f"interior vertices that can go, go at zero error, so no positive eps_max follows from them",
            hint="use --eps-strategy curve, --sigma-h or --eps-max",
        )
    return err, finite


def lr_irregularity(
    lr_vertices: NDArray[np.float64],
    lr_faces: NDArray[np.int64],
    *,
    ring_vertices: NDArray[np.float64] | None = None,
    ring_faces: NDArray[np.int64] | None = None,
) -> EpsChoice:
    """Smallest eps at which the LR triangles alone lose a vertex (paper §3.4.1.2), with the
    paper's two critical cases (§3.4.1.3) solved.

    * **eps_DP^r = 0** (an oversampled LR: grids with flat patches, integer or quantised
      heights): vertices removable at zero error are redundant samples, not information about
      the LR's accuracy. They are taken out first (removal at eps = 0, exact), then eps_DP^r is
      the smallest single-removal error left, which is positive. Both numbers and how many
      vertices went are in ``details``. If nothing positive is left (one plane),
      :class:`LRPlanarError` says so (the dispatcher then falls back to the curve).
    * **zone C inside one LR triangle** (no interior LR vertex among the imported triangles):
      with ``ring_vertices`` / ``ring_faces`` -- the LR triangles around the imported ones --
      the measure widens to that ring, as the paper suggests, and ``details`` says so.

    Parameters
    ----------
    lr_vertices : (m, 3) float64, lr_faces : (k, 3) int64
        The imported LR triangles (any orientation
        degenerate ones are ignored).
    ring_vertices, ring_faces : optional
        A wider LR neighbourhood (containing the imported triangles), used only when the
        imported triangles have no interior vertex.

    Raises
    ------
    InputError
        No interior LR vertex (and no wider ring that has one), or no valid retriangulation.
    LRPlanarError
        Every interior LR vertex goes at zero error.
    """
    v = np.ascontiguousarray(lr_vertices, dtype=np.float64)
    f = np.ascontiguousarray(lr_faces, dtype=np.int64)
    validate_arrays(v, f)
    if len(f) == 0:
        raise InputError("lr-irregularity: no LR triangles given")
    details: dict[str, object] = {}
    f, interior = _lr_tin(v, f)
    v, f, interior, where = _widen_to_ring(v, f, interior, ring_vertices, ring_faces, details)
    if not interior.any():
        raise InputError(
            "lr-irregularity: the imported LR triangles have no interior vertex, so no LR vertex "
            "can be removed (zone C lies inside very few LR triangles)",
            hint="give --eps-max or --sigma-h, or --eps-strategy curve",
        )
    scale = max(1.0, float(np.ptp(v[:, 2])), float(np.ptp(v[:, 0])), float(np.ptp(v[:, 1])))
    zero = 1e-12 * scale
    err = _removal_errors(v, f, interior)
    finite = np.isfinite(err)
    if not finite.any():
        raise InputError(
            "lr-irregularity: no interior LR vertex has a valid retriangulation",
            hint="give --eps-max or --sigma-h",
        )
    n_int = int(interior.sum())
    if float(err[finite].min()) <= zero:
        err, finite = _without_redundant_samples(v, f, interior, err, zero, where, details)
    i = int(np.argmin(np.where(finite, err, np.inf)))
    val = float(err[i])
    details["eps_dp_r"] = val
    reason = (f"smallest single-vertex removal error over {n_int} interior vertices of the {where}: "
              f"{val:g} at LR vertex {i} (x={v[i, 0]:.3f}, y={v[i, 1]:.3f})")
    if "zero_error_vertices_removed" in details:
        reason = (f"LR oversampled (eps_DP^r = 0): {details['zero_error_vertices_removed']} redundant vertices "
                  f"removable at zero error taken out first; then {reason}")
    return EpsChoice(val, "lr-irregularity", reason, details=details)


# --------------------------------------------------------------------------------------------
# simplification curve
# --------------------------------------------------------------------------------------------

_W: dict = {}


def _worker_init(vertices, faces, d_n, frozen, kind):
    _W.update(vertices=vertices, faces=faces, d_n=d_n, frozen=frozen, kind=kind)


def _worker_run(e: float) -> tuple[int, int]:
    eps = tolerance_field(_W["d_n"], e, _W["kind"])
    r = simplify(_W["vertices"], _W["faces"], eps, _W["frozen"])
    return int(len(r.faces)), int(r.keep.sum())


def simplification_curve(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    d_n: NDArray[np.float64],
    frozen: NDArray[np.bool_],
    eps_values: NDArray[np.float64] | None = None,
    workers: int | None = os.cpu_count(),
    *,
    kind: str = "spline",
    method: str = "levels",
    max_fraction: float = 0.5,
) -> Curve:
    """Triangle count after simplification for each eps_max of a sweep.

    Parameters
    ----------
    vertices : (n, 3) float64, faces : (m, 3) int64
        The unsimplified transition surface.
    d_n : (n,) float64, frozen : (n,) bool
        As for :func:`collar.simplify.simplify` (eps = f(1 - d_n) * eps_max).
    eps_values : (s,) float64, optional
        The sweep
        default 21 values from 0 to 5 % of the height range.
    workers : int
        Processes for ``method="each"`` (1 runs in this process).
    method : ``"levels"`` (default) or ``"each"``
        ``levels``: one greedy insertion stopped at each eps_max from the largest down
        (:func:`collar.refine.refine_levels`): the sweep costs about one insertion to its
        smallest level (at 1 M vertices 0.52x one simplification at the ~10 % eps,
        bench/results_simplify.md); it stops after the first eps_max whose output exceeds
        ``max_fraction`` of the input vertices, and counts the vertex-bound insertion (before
        the exact edge check and the removal pass of :func:`collar.refine.refine`). ``each``: a full
        simplification per eps_max (in parallel), exact counts, the old way.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if eps_values is None:
        eps_values = np.linspace(0.0, 0.05 * float(np.ptp(vertices[:, 2])), 21)
    eps_values = np.sort(np.asarray(eps_values, dtype=np.float64))
    if len(eps_values) == 0 or np.any(eps_values < 0) or not np.all(np.isfinite(eps_values)):
        raise InputError("eps_values must be a non-empty list of finite numbers >= 0")
    args = (vertices, np.asarray(faces, np.int64), np.asarray(d_n, np.float64), np.asarray(frozen, bool), kind)
    if method == "levels":
        from collar.refine import refine_levels

        unit = tolerance_field(args[2], 1.0, kind)
        e, nf, nv = refine_levels(args[0], args[1], unit, args[3], eps_values, max_fraction=max_fraction)
        return Curve(e, nf, nv)
    if method != "each":
        raise InputError(f"unknown curve method {method!r}", hint="use levels or each")
    workers = max(1, min(int(workers or 1), len(eps_values)))
    if workers == 1:
        _worker_init(*args)
        res = [_worker_run(e) for e in eps_values.tolist()]
    else:
        import multiprocessing

        # spawn: safe even when the caller has threads (a worker's heartbeat); numba's cache
        # makes the start cheap
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_init, initargs=args) as ex:
            res = list(ex.map(_worker_run, eps_values.tolist()))
    return Curve(eps_values, np.array([r[0] for r in res], np.int64), np.array([r[1] for r in res], np.int64))


def find_knee(eps: NDArray[np.float64], counts: NDArray[np.int64]) -> tuple[float, int]:
    """Where the simplification curve turns linear: max distance below the chord.

    Both axes are normalised to [0, 1] (Kneedle, Satopää et al. 2011, for a decreasing convex
    curve)
    the knee is the sample farthest below the straight line from the first to the last
    sample. Returns (eps at the knee, its index). A curve without a knee (fewer than 3 samples,
    flat, or nowhere more than 2 % of the normalised range below the chord) gives its first
    sample: the safe, least simplified choice.
    """
    x = np.asarray(eps, dtype=np.float64)
    y = np.asarray(counts, dtype=np.float64)
    if len(x) != len(y) or len(x) == 0:
        raise InputError("find_knee: eps and counts must be non-empty and of equal length")
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float(x[0]), int(order[0])
    xn = (x - x[0]) / (x[-1] - x[0])
    yn = (y - y.min()) / np.ptp(y)
    chord = yn[0] + (yn[-1] - yn[0]) * xn
    gap = chord - yn  # > 0 where the curve is below the chord
    i = int(np.argmax(gap))
    if gap[i] <= 0.02:  # (nearly) straight: no knee, stay at the safe end
        return float(x[0]), int(order[0])
    return float(x[i]), int(order[i])


def plot_curve(curve: Curve, choice: EpsChoice | None, path_png: str | os.PathLike) -> None:
    """Plot triangle count versus eps_max and mark the chosen eps_max (PNG, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(curve.eps, curve.n_faces, "o-", color="tab:blue", ms=3, label="triangles")
    if choice is not None:
        y = np.interp(choice.value, curve.eps, curve.n_faces)
        ax.plot([choice.value], [y], "o", mfc="none", mec="tab:red", ms=12, mew=2,
                label=f"eps_max = {choice.value:g} ({choice.strategy})")
    ax.set_xlabel("eps_max")
    ax.set_ylabel("triangles after simplification")
    ax.set_title("Simplification curve")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.fspath(path_png))


# --------------------------------------------------------------------------------------------
# dispatcher
# --------------------------------------------------------------------------------------------


def choose_eps_max(
    strategy: str | float,
    *,
    sigma_h_value: float | None = None,
    lr_vertices: NDArray[np.float64] | None = None,
    lr_faces: NDArray[np.int64] | None = None,
    lr_ring_vertices: NDArray[np.float64] | None = None,
    lr_ring_faces: NDArray[np.int64] | None = None,
    vertices: NDArray[np.float64] | None = None,
    faces: NDArray[np.int64] | None = None,
    d_n: NDArray[np.float64] | None = None,
    frozen: NDArray[np.bool_] | None = None,
    eps_values: NDArray[np.float64] | None = None,
    workers: int | None = os.cpu_count(),
    kind: str = "spline",
    plot_path: str | os.PathLike | None = None,
) -> EpsChoice:
    """Pick eps_max by strategy name (``sigma-h``, ``lr-irregularity``, ``curve``, ``none``) or number.

    ``sigma-h`` needs ``sigma_h_value``
    ``lr-irregularity`` needs ``lr_vertices``/``lr_faces``
    (optionally the wider ``lr_ring_*``
    with the surface arguments it falls back to the curve
    on a planar LR)
    ``curve`` needs ``vertices``, ``faces``, ``d_n``, ``frozen`` (and optionally ``eps_values``,
    ``plot_path``).
    """
    if isinstance(strategy, (int, float)) and not isinstance(strategy, bool):
        v = _positive(strategy, "eps_max")
        return EpsChoice(v, "value", f"eps_max = {v:g} (given)")
    s = str(strategy).strip().lower()
    try:
        v = float(s)
    except ValueError:
        pass
    else:
        v = _positive(v, "eps_max")
        return EpsChoice(v, "value", f"eps_max = {v:g} (given)")
    if s == "none":
        return EpsChoice(0.0, "none", "no simplification requested")
    if s == "sigma-h":
        if sigma_h_value is None:
            raise InputError("strategy sigma-h needs the LR vertical accuracy", hint="give --sigma-h VALUE")
        return sigma_h(sigma_h_value)
    if s == "lr-irregularity":
        if lr_vertices is None or lr_faces is None:
            raise InputError("strategy lr-irregularity needs the imported LR triangles")
        try:
            return lr_irregularity(lr_vertices, lr_faces, ring_vertices=lr_ring_vertices, ring_faces=lr_ring_faces)
        except LRPlanarError as exc:
            if vertices is None or faces is None or d_n is None or frozen is None:
                raise
            planar = str(exc)
        c = choose_eps_max("curve", vertices=vertices, faces=faces, d_n=d_n, frozen=frozen, eps_values=eps_values,
                           workers=workers, kind=kind, plot_path=plot_path)
        c.reason = f"{planar}; fell back to the curve: {c.reason}"
        c.details["fallback_from"] = "lr-irregularity"
        return c
    if s == "curve":
        if vertices is None or faces is None or d_n is None or frozen is None:
            raise InputError("strategy curve needs the transition surface, d_n and the frozen mask")
        curve = simplification_curve(vertices, faces, d_n, frozen, eps_values, workers, kind=kind)
        e, i = find_knee(curve.eps, curve.n_faces)
        choice = EpsChoice(
            e, "curve",
            f"knee of the simplification curve over eps_max in [{curve.eps[0]:g}, {curve.eps[-1]:g}] "
            f"({len(curve.eps)} samples): {curve.n_faces[i]} triangles at eps_max = {e:g}",
            curve=curve,
        )
        if plot_path is not None:
            plot_curve(curve, choice, plot_path)
        return choice
    raise InputError(
        f"unknown eps_max strategy {strategy!r}",
        hint=f"use {', '.join(x for x in STRATEGIES if x != 'value')} or a number",
    )
