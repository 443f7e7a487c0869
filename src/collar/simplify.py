"""Step 4: variable-error simplification of the transition surface by vertex removal.

The surface is a height field over its plan domain: a triangle mesh with counter-clockwise
faces in plan. A vertex is removed by deleting its star (the triangles around it) and
retriangulating the resulting star polygon in plan (ear clipping, Delaunay-like ear choice,
with a sliver and an optional edge-length guard). The removal is accepted only if

* every new triangle is counter-clockwise and not a sliver in plan, and
* the vertical distance between the candidate surface and the **original, unsimplified**
  surface is ``<= eps(x, y)`` everywhere on the hole, ``eps`` interpolated linearly on the
  original triangles.

Exactness. On each cell of the overlay of a new triangle with an original triangle both
surfaces and ``eps`` are linear, so ``|dz| - eps`` is convex there and its maximum sits at a
cell corner. Cell corners are (a) original vertices inside the hole, (b) the hole polygon's
vertices (``dz = 0`` there, they are original vertices), (c) crossings of new diagonals with
original edges and (d) crossings of the hole's boundary edges with original edges -- (d) lie on
edges of the current surface which already passed the test when they were created and do not
change. So the test checks (a) and (c) exactly:

(a) every removed original vertex is kept in a list attached to the current triangle that
    contains it; the hole's lists plus the vertex being removed are located in the new
    triangles;
(c) each new diagonal is traced through the *original* triangulation by a straight walk
    (orientation tests against the one line of the diagonal, so every vertex is classified once
    and the walk is consistent), evaluating every edge crossing and every original vertex the
    diagonal passes through.

Anything unexpected in the walk (leaving the mesh, too many steps) rejects the removal:
failures are conservative. The acceptance slack is ``slack = 1e-12 * scale`` (``scale`` = the
larger of the plan extent and the height range, at least 1), reported in the stats.

Retriangulation. First choice: ear clipping that takes, among valid ears (convex, no other
polygon vertex in the closed ear, smallest angle >= ``tol.sliver_angle_deg``, new diagonal
within the density floor), the one with the smallest power of the removed point with respect
to its circumcircle (Devillers' rule: Delaunay-like triangles). If that candidate fails the
error test and the star has at most ``_FANMAX`` vertices, every valid fan is tried and the one
with the smallest error ratio is taken: the data-dependent alternative that keeps diagonals
along ridges and valleys, which roughly halves the triangle count on terrain.

Greedy order: a binary heap keyed by the removal's error ratio ``max |dz| / (eps + slack)``
(cheapest first), with per-vertex stamps to drop stale entries. It is a lazy greedy: after a
removal the hole's polygon vertices are marked dirty and re-queued with their previous key;
a dirty vertex is re-evaluated when it reaches the top and removed at once if it is still no
dearer than the next entry, else re-queued with its new key. The loop ends when the queue is
empty, i.e. no vertex can go. The kernel is compiled with numba when it is installed (about
two orders of magnitude faster than the pure-Python fallback, which runs the same code).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from collar.errors import InputError, MeshError
from collar.mesh import signed_area_2d, validate_arrays
from collar.tolerance import DEFAULT, Tolerance

try:  # numba is optional: the same code runs as plain Python (slowly) without it
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


__all__ = [
    "SimplifyResult",
    "simplify",
    "tolerance_field",
    "density_floor_field",
    "HAVE_NUMBA",
]

#: largest star (one-ring) a removal considers; bigger stars are left alone
_KMAX = 1024
#: stars up to this size also try every fan when the Delaunay-like choice fails
_FANMAX = 12


@dataclass
class SimplifyResult:
    """Outcome of :func:`simplify`.

    Attributes
    ----------
    keep : (n,) bool
        True for vertices still used by the simplified surface.
    faces : (f, 3) int64
        Simplified triangles, counter-clockwise in plan, indexing the ORIGINAL vertex array.
    removed : int
        Number of vertices removed.
    stats : dict
        ``max_excess`` (max of ``|dz| - eps`` measured over all accepted removals, <= ``slack``),
        ``max_abs_dz`` (largest vertical deviation measured), ``slack``, ``evaluations``,
        ``frozen`` (vertices never considered, incl. boundary), ``unreferenced``, ``seconds``,
        ``numba``.
    """

    keep: NDArray[np.bool_]
    faces: NDArray[np.int64]
    removed: int
    stats: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# tolerance and density fields
# --------------------------------------------------------------------------------------------


def tolerance_field(d_n: NDArray[np.float64], eps_max: float, kind: str = "spline") -> NDArray[np.float64]:
    """Per-vertex tolerance ``eps = f(1 - d_n) * eps_max`` (paper eq. 5).

    Parameters
    ----------
    d_n : (n,) float64
        Normalised distance, 1 on the inner border, 0 on the outer border and beyond.
    eps_max : float
        Tolerance at the outer border (>= 0).
    kind : str
        Weight function of step 3 (``"spline"``, ``"linear"``, ``"power:A"``), the same
        :func:`collar.blend.weight`.

    Returns
    -------
    (n,) float64
        0 on the inner border, ``eps_max`` on the outer border.
    """
    from collar.blend import weight  # lazy: blend.py is step 3's module

    if not (math.isfinite(eps_max) and eps_max >= 0):
        raise InputError(f"eps_max must be a finite number >= 0, got {eps_max!r}")
    d = np.clip(np.asarray(d_n, dtype=np.float64), 0.0, 1.0)
    return np.asarray(weight(1.0 - d, kind), dtype=np.float64) * float(eps_max)


def density_floor_field(
    d_n: NDArray[np.float64], hr_spacing: float, lr_spacing: float
) -> NDArray[np.float64]:
    """Longest edge allowed at each vertex: HR spacing at the inner border, LR at the outer.

    Paper §6.1 asks for a point-density threshold that varies from the inner to the outer
    border; the mutual distance of connected points is the measure. The bound grows linearly
    with ``1 - d_n``.

    Parameters
    ----------
    d_n : (n,) float64
        Normalised distance (1 inner border, 0 outer border).
    hr_spacing, lr_spacing : float
        Typical edge lengths of the HR and LR models (> 0).

    Returns
    -------
    (n,) float64
        ``hr + (lr - hr) * (1 - d_n)``.
    """
    if not (hr_spacing > 0 and lr_spacing > 0):
        raise InputError(f"spacings must be > 0, got hr={hr_spacing!r}, lr={lr_spacing!r}")
    d = np.clip(np.asarray(d_n, dtype=np.float64), 0.0, 1.0)
    return hr_spacing + (lr_spacing - hr_spacing) * (1.0 - d)


# --------------------------------------------------------------------------------------------
# numba kernel
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def _ring(v, CF, CN, vtri, ring_v, ring_t, ring_i, kmax):
    """Ordered CCW one-ring of interior vertex v: polygon vertices, triangles, v's local index.

    Returns k, or -1 if the ring is open (boundary) or too large.
    """
    t0 = vtri[v]
    if t0 < 0:
        return -1
    t = t0
    k = 0
    while True:
        if k >= kmax:
            return -1
        i = 0
        if CF[t, 1] == v:
            i = 1
        elif CF[t, 2] == v:
            i = 2
        ring_v[k] = CF[t, (i + 1) % 3]
        ring_t[k] = t
        ring_i[k] = i
        k += 1
        t = CN[t, (i + 2) % 3]  # across edge (c, v): next triangle CCW around v
        if t < 0:
            return -1
        if t == t0:
            return k


@njit(cache=True)
def _ear_clip(k, px, py, vx, vy, sin_min, use_floor, fl, tris, diag, prv, nxt):
    """Triangulate the CCW star polygon (px, py)[:k] by ear clipping.

    Ear choice: smallest power of the removed point (vx, vy) with respect to the ear's
    circumcircle (Devillers' Delaunay-removal rule), among ears that are convex, contain no
    other polygon vertex (closed test), are not slivers (min angle sine >= sin_min) and whose
    new diagonal respects the density floor. Writes tris (k-2, 3) and diag (k-3, 2) as
    polygon-local indices; returns k - 2, or -1 if no valid ear exists.
    """
    for i in range(k):
        prv[i] = (i - 1) % k
        nxt[i] = (i + 1) % k
    remaining = k
    nt = 0
    start = 0
    while remaining > 3:
        best = -1
        bestscore = np.inf
        i = start
        for _ in range(remaining):
            a = prv[i]
            c = nxt[i]
            ax = px[a]; ay = py[a]; bx = px[i]; by = py[i]; cx = px[c]; cy = py[c]
            d2 = _orient(ax, ay, bx, by, cx, cy)
            if d2 > 0.0:
                ok = True
                # sliver guard: sin(min angle) = 2A / (product of the two longer sides)
                lab = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
                lbc = math.sqrt((cx - bx) ** 2 + (cy - by) ** 2)
                lca = math.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)
                smallest = min(lab, min(lbc, lca))
                prod = lab * lbc * lca / smallest
                if d2 < sin_min * prod:
                    ok = False
                if ok and use_floor:
                    if lca > max(fl[a], fl[c]):
                        ok = False
                if ok:
                    j = nxt[c]
                    while j != a:
                        qx = px[j]; qy = py[j]
                        if (_orient(ax, ay, bx, by, qx, qy) >= 0.0
                                and _orient(bx, by, cx, cy, qx, qy) >= 0.0
                                and _orient(cx, cy, ax, ay, qx, qy) >= 0.0):
                            ok = False
                            break
                        j = nxt[j]
                if ok:
                    # power of v wrt circumcircle(a, b, c) = -incircle / orient
                    adx = ax - vx; ady = ay - vy
                    bdx = bx - vx; bdy = by - vy
                    cdx = cx - vx; cdy = cy - vy
                    inc = ((adx * adx + ady * ady) * (bdx * cdy - cdx * bdy)
                           - (bdx * bdx + bdy * bdy) * (adx * cdy - cdx * ady)
                           + (cdx * cdx + cdy * cdy) * (adx * bdy - bdx * ady))
                    score = -inc / d2
                    if score < bestscore:
                        bestscore = score
                        best = i
            i = nxt[i]
        if best < 0:
            return -1
        a = prv[best]
        c = nxt[best]
        tris[nt, 0] = a
        tris[nt, 1] = best
        tris[nt, 2] = c
        diag[nt, 0] = a
        diag[nt, 1] = c
        nt += 1
        nxt[a] = c
        prv[c] = a
        start = c
        remaining -= 1
    # the last triangle: only its shape needs checking
    b = start
    a = prv[b]
    c = nxt[b]
    ax = px[a]; ay = py[a]; bx = px[b]; by = py[b]; cx = px[c]; cy = py[c]
    d2 = _orient(ax, ay, bx, by, cx, cy)
    if not d2 > 0.0:
        return -1
    lab = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
    lbc = math.sqrt((cx - bx) ** 2 + (cy - by) ** 2)
    lca = math.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)
    smallest = min(lab, min(lbc, lca))
    if d2 < sin_min * (lab * lbc * lca / smallest):
        return -1
    tris[nt, 0] = a
    tris[nt, 1] = b
    tris[nt, 2] = c
    nt += 1
    return nt


@njit(cache=True)
def _locate(x, y, ntri, tris, px, py):
    """Index of the new triangle containing (x, y) (largest min barycentric) and barycentrics."""
    best = 0
    bestmin = -np.inf
    b0b = 0.0; b1b = 0.0; b2b = 0.0
    for j in range(ntri):
        a = tris[j, 0]; b = tris[j, 1]; c = tris[j, 2]
        d = _orient(px[a], py[a], px[b], py[b], px[c], py[c])
        w0 = _orient(x, y, px[b], py[b], px[c], py[c]) / d
        w1 = _orient(px[a], py[a], x, y, px[c], py[c]) / d
        w2 = 1.0 - w0 - w1
        m = min(w0, min(w1, w2))
        if m > bestmin:
            bestmin = m
            best = j
            b0b = w0; b1b = w1; b2b = w2
            if m >= 0.0:
                break
    return best, b0b, b1b, b2b


@njit(cache=True)
def _walk(p, q, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, slack, maxsteps, out):
    """Trace the segment p->q (original vertices) through the original triangulation.

    Evaluates ``|dz| - eps`` at every crossing with an original edge and at every original
    vertex on the segment. out[0] = max excess, out[1] = max ratio, out[2] = max |dz|.
    Returns False on excess > slack or on any walk failure (conservative).
    """
    px = X[p]; py = Y[p]; zp = Z[p]
    dx = X[q] - px; dy = Y[q] - py; dz = Z[q] - zp
    L2 = dx * dx + dy * dy
    if L2 <= 0.0:
        return False
    cur = p
    steps = 0
    while cur != q:
        # at an original vertex on the line: find where the segment leaves it
        found = 0
        R = -1; Lv = -1; tri = -1; nxtv = -1
        cx0 = X[cur]; cy0 = Y[cur]
        for s in range(vt_ptr[cur], vt_ptr[cur + 1]):
            t = vt_idx[s]
            i = 0
            if F0[t, 1] == cur:
                i = 1
            elif F0[t, 2] == cur:
                i = 2
            x = F0[t, (i + 1) % 3]
            y = F0[t, (i + 2) % 3]
            sx = dx * (Y[x] - py) - dy * (X[x] - px)
            sy = dx * (Y[y] - py) - dy * (X[y] - px)
            if sx == 0.0 and (X[x] - cx0) * dx + (Y[x] - cy0) * dy > 0.0:
                found = 2; nxtv = x
                break
            if sy == 0.0 and (X[y] - cx0) * dx + (Y[y] - cy0) * dy > 0.0:
                found = 2; nxtv = y
                break
            if sx < 0.0 and sy > 0.0:
                found = 1; R = x; Lv = y; tri = t
                break
        if found == 0:
            return False
        if found == 2:
            w = nxtv
        else:
            w = -1
            # signed distances of the current edge's ends to the line (carried along: each
            # vertex is classified once, which keeps the walk consistent)
            sR = dx * (P[R, 1] - py) - dy * (P[R, 0] - px)
            sL = dx * (P[Lv, 1] - py) - dy * (P[Lv, 0] - px)
            while True:
                steps += 1
                if steps > maxsteps:
                    return False
                # crossing of the line with original edge R -> Lv
                tt = sR / (sR - sL)
                xR = P[R, 0]; yR = P[R, 1]
                ix = xR + tt * (P[Lv, 0] - xR)
                iy = yR + tt * (P[Lv, 1] - yR)
                ss = ((ix - px) * dx + (iy - py) * dy) / L2
                if ss < 0.0:
                    ss = 0.0
                elif ss > 1.0:
                    ss = 1.0
                z0 = P[R, 2] + tt * (P[Lv, 2] - P[R, 2])
                e0 = P[R, 3] + tt * (P[Lv, 3] - P[R, 3])
                d = abs(zp + ss * dz - z0)
                ex = d - e0
                if ex > slack:
                    return False
                if ex > out[0]:
                    out[0] = ex
                r = d / (e0 + slack)
                if r > out[1]:
                    out[1] = r
                if d > out[2]:
                    out[2] = d
                # step into the triangle across R -> Lv
                j = 0
                if F0[tri, 1] == R:
                    j = 1
                elif F0[tri, 2] == R:
                    j = 2
                nt = N0[tri, j]
                if nt < 0:
                    return False
                o = F0[nt, 0]
                if o == R or o == Lv:
                    o = F0[nt, 1]
                    if o == R or o == Lv:
                        o = F0[nt, 2]
                so = dx * (P[o, 1] - py) - dy * (P[o, 0] - px)
                tri = nt
                if so == 0.0:
                    w = o
                    break
                elif so > 0.0:
                    Lv = o
                    sL = so
                else:
                    R = o
                    sR = so
        # original vertex w on the segment
        if w != q:
            ss = ((X[w] - px) * dx + (Y[w] - py) * dy) / L2
            if ss <= 0.0 or ss >= 1.0:
                return False  # not progressing: numerically inconsistent, refuse
            d = abs(zp + ss * dz - Z[w])
            ex = d - E[w]
            if ex > slack:
                return False
            if ex > out[0]:
                out[0] = ex
            r = d / (E[w] + slack)
            if r > out[1]:
                out[1] = r
            if d > out[2]:
                out[2] = d
        steps += 1
        if steps > maxsteps:
            return False
        cur = w
    return True


@njit(cache=True)
def _fan(k, apex, px, py, sin_min, use_floor, fl, tris, diag):
    """Fan triangulation of the star polygon from `apex`; False if a triangle is invalid."""
    for j in range(k - 2):
        a = apex
        b = (apex + 1 + j) % k
        c = (apex + 2 + j) % k
        ax = px[a]; ay = py[a]; bx = px[b]; by = py[b]; cx = px[c]; cy = py[c]
        d2 = _orient(ax, ay, bx, by, cx, cy)
        if not d2 > 0.0:
            return False
        lab = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        lbc = math.sqrt((cx - bx) ** 2 + (cy - by) ** 2)
        lca = math.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)
        smallest = min(lab, min(lbc, lca))
        if d2 < sin_min * (lab * lbc * lca / smallest):
            return False
        if use_floor and j < k - 3 and lca > max(fl[a], fl[c]):
            return False
        tris[j, 0] = a; tris[j, 1] = b; tris[j, 2] = c
        if j < k - 3:
            diag[j, 0] = a; diag[j, 1] = c
    return True



@njit(cache=True)
def _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx,
                head, nxt_l, slack, maxsteps, out):
    """Exact test of one retriangulation of v's hole against the original surface.

    out[0] = max(|dz| - eps), out[1] = max |dz| / (eps + slack) (the greedy key),
    out[2] = max |dz|. Returns False as soon as |dz| - eps > slack somewhere.
    """
    ntri = k - 2
    maxex = -np.inf
    maxr = 0.0
    maxd = 0.0
    # barycentrics of each new triangle relative to its first vertex (no cancellation from
    # large coordinates): w1 = (U x C) / d, w2 = (B x U) / d with U = u - a
    bc = np.empty((ntri, 7))
    for j in range(ntri):
        a = tris[j, 0]; b = tris[j, 1]; c = tris[j, 2]
        ax = px[a]; ay = py[a]
        Bx = px[b] - ax; By = py[b] - ay; Cx = px[c] - ax; Cy = py[c] - ay
        d = Bx * Cy - By * Cx
        bc[j, 0] = ax; bc[j, 1] = ay
        bc[j, 2] = Bx / d; bc[j, 3] = By / d; bc[j, 4] = Cx / d; bc[j, 5] = Cy / d
        za = Z[ring_v[a]]
        bc[j, 6] = za
    # (a) the removed point and the original vertices already under the hole
    u = v
    j = -1
    while True:
        x = P[u, 0]; y = P[u, 1]
        best = 0
        bestmin = -np.inf
        w1b = 0.0; w2b = 0.0
        for t in range(ntri):
            Ux = x - bc[t, 0]; Uy = y - bc[t, 1]
            w1 = Ux * bc[t, 5] - Uy * bc[t, 4]
            w2 = bc[t, 2] * Uy - bc[t, 3] * Ux
            m = min(w1, min(w2, 1.0 - w1 - w2))
            if m > bestmin:
                bestmin = m; best = t; w1b = w1; w2b = w2
                if m >= 0.0:
                    break
        za = bc[best, 6]
        zz = za + w1b * (Z[ring_v[tris[best, 1]]] - za) + w2b * (Z[ring_v[tris[best, 2]]] - za)
        d = abs(zz - P[u, 2])
        e = P[u, 3]
        ex = d - e
        if ex > slack:
            return False
        if ex > maxex:
            maxex = ex
        r = d / (e + slack)
        if r > maxr:
            maxr = r
        if d > maxd:
            maxd = d
        # next point: walk the linked lists of the k hole triangles
        if u != v:
            u = nxt_l[u]
        else:
            u = -1
        while u < 0:
            j += 1
            if j >= k:
                break
            u = head[ring_t[j]]
        if u < 0:
            break
    # (c) crossings of the new diagonals with original edges
    out[0] = maxex
    out[1] = maxr
    out[2] = maxd
    for dd in range(k - 3):
        if not _walk(ring_v[diag[dd, 0]], ring_v[diag[dd, 1]], X, Y, Z, E, P, F0, N0, vt_ptr,
                     vt_idx, slack, maxsteps, out):
            return False
    return True


@njit(cache=True)
def _evaluate(v, commit, thr, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep,
              head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
              ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nxt, res):
    """Try removing v. res[0] = key (error ratio), res[1] = max excess, res[2] = max |dz|.

    Returns k (ring size, polygon vertices in ring_v[:k]) when the removal is valid, else -1.
    With commit, a valid removal whose key is <= thr is applied to the current mesh (res[3]
    = 1 then, else 0).
    """
    res[3] = 0.0
    k = _ring(v, CF, CN, vtri, ring_v, ring_t, ring_i, ring_v.shape[0])
    if k < 3:
        return -1
    for j in range(k):
        w = ring_v[j]
        px[j] = X[w]
        py[j] = Y[w]
        fl[j] = floor[w] if use_floor else 0.0
    out = np.empty(3)
    ntri = k - 2
    # 1st choice: Delaunay-like ear clipping
    ok = _ear_clip(k, px, py, X[v], Y[v], sin_min, use_floor, fl, tris, diag, prv, nxt) == ntri
    if ok:
        ok = _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0, vt_ptr,
                         vt_idx, head, nxt_l, slack, maxsteps, out)
    if not ok and 3 < k <= _FANMAX:
        # 2nd choice: the best valid fan (data-dependent alternatives: along a ridge or a
        # valley the Delaunay diagonals are often the wrong ones)
        best_apex = -1
        best = np.empty(3)
        best[1] = np.inf
        for apex in range(k):
            if not _fan(k, apex, px, py, sin_min, use_floor, fl, tris, diag):
                continue
            if _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0,
                           vt_ptr, vt_idx, head, nxt_l, slack, maxsteps, out):
                if out[1] < best[1]:
                    best[0] = out[0]; best[1] = out[1]; best[2] = out[2]
                    best_apex = apex
        if best_apex >= 0:
            _fan(k, best_apex, px, py, sin_min, use_floor, fl, tris, diag)
            out[0] = best[0]; out[1] = best[1]; out[2] = best[2]
            ok = True
    if not ok:
        return -1
    res[0] = out[1]
    res[1] = out[0]
    res[2] = out[2]
    if not (commit and out[1] <= thr):
        return k
    # ---- apply: gather hole points, rewrite triangles, relink adjacency and point lists
    count = 1
    for j in range(k):
        u = head[ring_t[j]]
        while u >= 0:
            count += 1
            u = nxt_l[u]
    pts = np.empty(count, dtype=np.int64)
    pts[0] = v
    c = 1
    for j in range(k):
        u = head[ring_t[j]]
        while u >= 0:
            pts[c] = u
            c += 1
            u = nxt_l[u]
        head[ring_t[j]] = -1
    # outer neighbours across polygon edge j (ring_v[j] -> ring_v[j+1])
    outer = np.empty(k, dtype=np.int64)
    for j in range(k):
        outer[j] = CN[ring_t[j], (ring_i[j] + 1) % 3]
    slots = ring_t[:ntri].copy()
    for j in range(ntri, k):
        alive[ring_t[j]] = False
        CF[ring_t[j], 0] = -1
        CF[ring_t[j], 1] = -1
        CF[ring_t[j], 2] = -1
    for s in range(ntri):
        sl = slots[s]
        for e in range(3):
            CF[sl, e] = ring_v[tris[s, e]]
    for s in range(ntri):
        sl = slots[s]
        for e in range(3):
            a = tris[s, e]
            b = tris[s, (e + 1) % 3]
            if b == (a + 1) % k:  # polygon edge a: link to the outer neighbour
                on = outer[a]
                CN[sl, e] = on
                if on >= 0:
                    va = ring_v[a]
                    for e2 in range(3):
                        if CF[on, e2] == ring_v[b] and CF[on, (e2 + 1) % 3] == va:
                            CN[on, e2] = sl
                            break
            else:  # diagonal: the other new triangle has it reversed
                for s2 in range(ntri):
                    if s2 == s:
                        continue
                    hit = -1
                    for e2 in range(3):
                        if tris[s2, e2] == b and tris[s2, (e2 + 1) % 3] == a:
                            hit = e2
                            break
                    if hit >= 0:
                        CN[sl, e] = slots[s2]
                        break
            vtri[ring_v[a]] = sl
    vtri[v] = -1
    keep[v] = False
    res[3] = 1.0
    for c in range(count):
        u = pts[c]
        tj, b0, b1, b2 = _locate(X[u], Y[u], ntri, tris, px, py)
        sl = slots[tj]
        nxt_l[u] = head[sl]
        head[sl] = u
    return k


@njit(cache=True)
def _heap_push(hk, hv, hs, hn, key, v, st):
    i = hn[0]
    hn[0] = i + 1
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]; hv[i] = hv[p]; hs[i] = hs[p]
        i = p
    hk[i] = key; hv[i] = v; hs[i] = st


@njit(cache=True)
def _heap_pop(hk, hv, hs, hn):
    key = hk[0]; v = hv[0]; st = hs[0]
    n = hn[0] - 1
    hn[0] = n
    if n > 0:
        lk = hk[n]; lv = hv[n]; ls = hs[n]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= n:
                break
            if c + 1 < n and hk[c + 1] < hk[c]:
                c += 1
            if hk[c] >= lk:
                break
            hk[i] = hk[c]; hv[i] = hv[c]; hs[i] = hs[c]
            i = c
        hk[i] = lk; hv[i] = lv; hs[i] = ls
    return key, v, st


@njit(cache=True)
def _heap_compact(hk, hv, hs, hn, stamp, keep):
    """Drop stale entries and rebuild the heap (valid entries <= one per vertex)."""
    n = hn[0]
    m = 0
    for i in range(n):
        if hs[i] == stamp[hv[i]] and keep[hv[i]]:
            hk[m] = hk[i]; hv[m] = hv[i]; hs[m] = hs[i]
            m += 1
    hn[0] = 0
    tk = hk[:m].copy(); tv = hv[:m].copy(); ts = hs[:m].copy()
    for i in range(m):
        _heap_push(hk, hv, hs, hn, tk[i], tv[i], ts[i])


@njit(cache=True)
def _run(phase, budget, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
         head, nxt_l, stamp, dirty, lastkey, hk, hv, hs, hn, sin_min, use_floor, floor, slack,
         maxsteps, acc):
    """phase 0: evaluate every removable vertex into the heap; phase 1: greedy removals.

    acc: [removed, evaluations, max_excess, max_abs_dz]. Returns the number of removals done
    (phase 1) and stops after `budget` removals so that the caller can report progress.
    """
    kmax = _KMAX
    ring_v = np.empty(kmax, dtype=np.int64)
    ring_t = np.empty(kmax, dtype=np.int64)
    ring_i = np.empty(kmax, dtype=np.int64)
    px = np.empty(kmax); py = np.empty(kmax); fl = np.empty(kmax)
    tris = np.empty((kmax, 3), dtype=np.int64)
    diag = np.empty((kmax, 2), dtype=np.int64)
    prv = np.empty(kmax, dtype=np.int64)
    nx = np.empty(kmax, dtype=np.int64)
    res = np.empty(4)
    n = X.shape[0]
    cap = hk.shape[0]
    done = 0
    if phase == 0:
        for v in range(n):
            if not removable[v]:
                continue
            acc[1] += 1
            k = _evaluate(v, False, np.inf, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                          keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                          ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res)
            if k > 0:
                lastkey[v] = res[0]
                _heap_push(hk, hv, hs, hn, res[0], v, stamp[v])
            else:
                lastkey[v] = np.inf
        return 0
    # Lazy greedy: a vertex whose star changed is marked dirty and re-queued with its last
    # key (keys mostly grow as the surface coarsens); it is re-evaluated only when it reaches
    # the top, and removed right away if it is still the cheapest. A vertex whose star
    # changes several times before its turn is evaluated once.
    while hn[0] > 0 and done < budget:
        key, v, st = _heap_pop(hk, hv, hs, hn)
        if st != stamp[v] or not keep[v]:
            continue
        thr = np.inf
        if dirty[v]:
            thr = hk[0] if hn[0] > 0 else np.inf
        acc[1] += 1
        dirty[v] = False
        k = _evaluate(v, True, thr, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                      keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                      ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res)
        stamp[v] += 1
        if k < 0:
            lastkey[v] = np.inf  # infeasible until a neighbour's removal changes its star
            continue
        if res[3] == 0.0:  # valid but no longer the cheapest: back in the queue
            lastkey[v] = res[0]
            if hn[0] >= cap:
                _heap_compact(hk, hv, hs, hn, stamp, keep)
            _heap_push(hk, hv, hs, hn, res[0], v, stamp[v])
            continue
        done += 1
        acc[0] += 1
        if res[1] > acc[2]:
            acc[2] = res[1]
        if res[2] > acc[3]:
            acc[3] = res[2]
        for j in range(k):
            w = ring_v[j]
            if not removable[w]:
                continue
            stamp[w] += 1
            dirty[w] = True
            kk = lastkey[w]
            if kk < key:
                kk = key
            if kk == np.inf:
                kk = key
            if hn[0] >= cap:
                _heap_compact(hk, hv, hs, hn, stamp, keep)
            _heap_push(hk, hv, hs, hn, kk, w, stamp[w])
    return done


# --------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------


def _adjacency(faces: NDArray[np.int64], n: int) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Triangle adjacency (m, 3) across edge j = (f[j], f[j+1]) and a boundary-vertex mask.

    Raises MeshError for an edge used twice in the same direction (inconsistent orientation or
    a non-manifold edge).
    """
    m = len(faces)
    a = faces.reshape(-1)
    b = np.roll(faces, -1, axis=1).reshape(-1)
    key = a * n + b
    order = np.argsort(key, kind="stable")
    ks = key[order]
    if m and np.any(ks[1:] == ks[:-1]):
        raise MeshError(
            "an edge is used twice in the same direction: faces are not consistently oriented "
            "or the surface is not a manifold",
            hint="the transition surface must be a 2.5D manifold triangulation, CCW in plan",
        )
    twin_key = b * n + a
    pos = np.searchsorted(ks, twin_key)
    pos = np.minimum(pos, len(ks) - 1)
    has = ks[pos] == twin_key if m else np.zeros(0, bool)
    nbr = np.full(3 * m, -1, dtype=np.int64)
    nbr[has] = order[pos[has]] // 3
    boundary = np.zeros(n, dtype=bool)
    boundary[a[~has]] = True
    boundary[b[~has]] = True
    return nbr.reshape(m, 3), boundary


def simplify(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    eps: NDArray[np.float64],
    frozen: NDArray[np.bool_],
    *,
    density_floor: NDArray[np.float64] | None = None,
    progress: Callable[[float], None] | None = None,
    tol: Tolerance = DEFAULT,
) -> SimplifyResult:
    """Greedy variable-error vertex-removal simplification of a height-field TIN.

    Parameters
    ----------
    vertices : (n, 3) float64
        Vertex coordinates (any origin; computations run in a local origin).
    faces : (m, 3) int64
        Triangles, counter-clockwise and non-degenerate in plan, a consistently oriented manifold.
    eps : (n,) float64
        Vertical tolerance per vertex (>= 0), interpolated linearly on the original triangles.
    frozen : (n,) bool
        Vertices that must stay (inner borders, boundary of R). Vertices on the mesh boundary
        are frozen in any case.
    density_floor : (n,) float64, optional
        Longest edge allowed at each vertex (see :func:`density_floor_field`): a removal is
        refused if it creates an edge longer than the larger bound of its two endpoints.
    progress : callable(float), optional
        Called with a fraction in [0, 1] from time to time (removals done over removable
        vertices, then 1.0 at the end).
    tol : Tolerance
        ``sliver_angle_deg`` is the smallest angle a new triangle may have.

    Returns
    -------
    SimplifyResult
    """
    import time

    t_start = time.perf_counter()
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    validate_arrays(vertices, faces)
    n = len(vertices)
    m = len(faces)
    eps = np.ascontiguousarray(eps, dtype=np.float64)
    frozen = np.ascontiguousarray(frozen, dtype=bool)
    if eps.shape != (n,):
        raise InputError(f"eps must have shape ({n},), got {eps.shape}")
    if frozen.shape != (n,):
        raise InputError(f"frozen must have shape ({n},), got {frozen.shape}")
    if not np.all(np.isfinite(eps)) or np.any(eps < 0):
        raise InputError("eps must be finite and >= 0 at every vertex")
    use_floor = density_floor is not None
    if use_floor:
        floor = np.ascontiguousarray(density_floor, dtype=np.float64)
        if floor.shape != (n,):
            raise InputError(f"density_floor must have shape ({n},), got {floor.shape}")
    else:
        floor = np.zeros(1)

    if m == 0:
        return SimplifyResult(np.zeros(n, bool), faces.copy(), 0, {"max_excess": 0.0})
    area2 = signed_area_2d(vertices, faces)
    if np.any(~(area2 > 0)):
        nbad = int(np.count_nonzero(~(area2 > 0)))
        raise MeshError(
            f"{nbad} faces are clockwise or degenerate in plan (first: face "
            f"{int(np.flatnonzero(~(area2 > 0))[0])})",
            hint="simplification needs a height field: CCW, non-degenerate triangles in plan",
        )
    N0, boundary = _adjacency(faces, n)

    # local origin: keep the georeferenced decimals out of the arithmetic
    lo = vertices.min(axis=0)
    hi = vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    X = vertices[:, 0] - centre[0]
    Y = vertices[:, 1] - centre[1]
    Z = vertices[:, 2] - centre[2]
    # x, y, z, eps side by side: the hole's points are visited in no spatial order, one
    # cache line per point instead of four
    P = np.ascontiguousarray(np.stack([X, Y, Z, eps], axis=1))
    scale = max(1.0, float(np.max(hi[:2] - lo[:2])), float(hi[2] - lo[2]))
    slack = 1e-12 * scale

    # vertex -> original triangles (CSR) and one incident triangle per vertex
    flat = faces.reshape(-1)
    counts = np.bincount(flat, minlength=n)
    vt_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=vt_ptr[1:])
    vt_idx = (np.argsort(flat, kind="stable") // 3).astype(np.int64)
    referenced = counts > 0
    vtri = np.full(n, -1, dtype=np.int64)
    vtri[flat[::-1]] = (np.arange(3 * m, dtype=np.int64) // 3)[::-1]

    # interior vertices whose star is not one closed fan ("pinched") are frozen as well
    ring_len = _ring_lengths(faces, N0, vtri, counts)
    pinched = referenced & ~boundary & (ring_len != counts)
    removable = referenced & ~boundary & ~frozen & ~pinched

    CF = faces.copy()
    CN = N0.copy()
    alive = np.ones(m, dtype=bool)
    keep = referenced.copy()
    head = np.full(m, -1, dtype=np.int64)
    nxt_l = np.full(n, -1, dtype=np.int64)
    stamp = np.zeros(n, dtype=np.int64)
    dirty = np.zeros(n, dtype=bool)
    lastkey = np.full(n, np.inf)
    cap = 2 * n + 64
    hk = np.empty(cap)
    hv = np.empty(cap, dtype=np.int64)
    hs = np.empty(cap, dtype=np.int64)
    hn = np.zeros(1, dtype=np.int64)
    acc = np.array([0.0, 0.0, -np.inf, 0.0])
    sin_min = math.sin(math.radians(tol.sliver_angle_deg))
    maxsteps = 4 * m + 16

    args = (X, Y, Z, eps, P, faces, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
            head, nxt_l, stamp, dirty, lastkey, hk, hv, hs, hn, sin_min, use_floor, floor, slack,
            maxsteps, acc)
    t_prep = time.perf_counter()
    _run(0, 0, *args)
    t_init = time.perf_counter()
    n_removable = int(removable.sum())
    budget = max(1000, n_removable // 50)
    while True:
        done = _run(1, budget, *args)
        if progress is not None:
            progress(min(1.0, acc[0] / max(1, n_removable)))
        if done < budget:
            break
    if progress is not None:
        progress(1.0)
    out_faces = CF[alive]
    stats = {
        "max_excess": float(acc[2]) if acc[0] > 0 else 0.0,
        "max_abs_dz": float(acc[3]),
        "slack": slack,
        "evaluations": int(acc[1]),
        "frozen": int(np.count_nonzero(referenced & ~removable)),
        "unreferenced": int(np.count_nonzero(~referenced)),
        "removable": n_removable,
        "seconds": time.perf_counter() - t_start,
        "seconds_prepare": t_prep - t_start,
        "seconds_initial_queue": t_init - t_prep,
        "numba": HAVE_NUMBA,
    }
    return SimplifyResult(keep=keep, faces=out_faces, removed=int(acc[0]), stats=stats)


@njit(cache=True)
def _ring_lengths(faces, N0, vtri, counts):
    """Length of the closed fan found by rotating around each interior vertex (-1 if open)."""
    n = vtri.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    for v in range(n):
        t0 = vtri[v]
        if t0 < 0:
            continue
        t = t0
        k = 0
        while True:
            i = 0
            if faces[t, 1] == v:
                i = 1
            elif faces[t, 2] == v:
                i = 2
            k += 1
            t = N0[t, (i + 2) % 3]
            if t < 0:
                k = -1
                break
            if t == t0 or k > counts[v]:
                break
        out[v] = k
    return out
