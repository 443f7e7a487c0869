"""Step 4: variable-error simplification of the transition surface; the vertex-removal pass.

:func:`simplify` is step 4's entry point. Its default, ``method="refine"``
(:mod:`collar.refine`), builds the surface by greedy insertion and then runs the removal pass
of this module on it. ``method="removal"`` runs the removal pass on the full surface: kept
because it wins where the output is close to the input -- at eps 0 (the zero-error removal
of ``lr-irregularity``'s eps_DP^r) 0.36 CPU s against 1.49 for the refinement on the 100 k
Minnesota grid, at eps 0.005 m (87 % of the faces stay) 0.73 against 1.17 with the same face
count (173,426 vs 173,526) -- and loses from about half the input down: at eps 0.02 m (41 %)
1.65 against 1.06 CPU s and 1 % more faces; at the ~10 % outputs of a collar 6-20x the time
and 1.02-1.07x the faces (bench/results_simplify.md).
The removal pass:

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
    triangles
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
error test and the star has at most ``FANMAX`` vertices, every valid fan is tried and the one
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
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from collar._kernels import (
    FANMAX,
    HAVE_NUMBA,
    KMAX,
    OriginalTIN,
    adjacency,
    ear_clip,
    fan,
    njit,
    orient,
    ring,
    vertex_triangles,
    walk,
)
from collar.errors import InputError
from collar.jit import PARALLEL_LOCK, prange
from collar.tolerance import DEFAULT, Tolerance

__all__ = [
    "SimplifyResult",
    "simplify",
    "tolerance_field",
    "density_floor_field",
    "HAVE_NUMBA",
]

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
    border
    the mutual distance of connected points is the measure. The bound grows linearly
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





@njit(cache=True)
def _locate(x, y, ntri, tris, px, py):
    """Index of the new triangle containing (x, y) (largest min barycentric) and barycentrics."""
    best = 0
    bestmin = -np.inf
    b0b = 0.0
    b1b = 0.0
    b2b = 0.0
    for j in range(ntri):
        a = tris[j, 0]
        b = tris[j, 1]
        c = tris[j, 2]
        d = orient(px[a], py[a], px[b], py[b], px[c], py[c])
        w0 = orient(x, y, px[b], py[b], px[c], py[c]) / d
        w1 = orient(px[a], py[a], x, y, px[c], py[c]) / d
        w2 = 1.0 - w0 - w1
        m = min(w0, min(w1, w2))
        if m > bestmin:
            bestmin = m
            best = j
            b0b = w0
            b1b = w1
            b2b = w2
            if m >= 0.0:
                break
    return best, b0b, b1b, b2b




@njit(cache=True)
def _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx,
                head, nxt_l, slack, maxsteps, out, rcap, bc, hit):
    """Long because one numba kernel runs both corner kinds of the exact test (the points in
    the hole, the new diagonals' crossings) over the same hole triangles with one early exit;
    split, every part would take the same 20 arrays and hand the exit back.

    Exact test of one retriangulation of v's hole against the original surface.

    out[0] = max(|dz| - eps), out[1] = max |dz| / (eps + slack) (the greedy key),
    out[2] = max |dz|. Returns False as soon as |dz| - eps > slack somewhere, or as soon as the
    key reaches ``rcap`` (the fan search's best so far: this one cannot beat it). ``bc``
    ((KMAX, 7)) and ``hit`` (4 int64) are the caller's scratch: this runs once per candidate
    triangulation (up to 13 per evaluation, ~1 M times at 1 M vertices), and two allocations
    per call cost more than its early exit on the removed vertex.
    """
    ntri = k - 2
    maxex = -np.inf
    maxr = 0.0
    maxd = 0.0
    # barycentrics of each new triangle relative to its first vertex (no cancellation from
    # large coordinates): w1 = (U x C) / d, w2 = (B x U) / d with U = u - a
    for j in range(ntri):
        a = tris[j, 0]
        b = tris[j, 1]
        c = tris[j, 2]
        ax = px[a]
        ay = py[a]
        Bx = px[b] - ax
        By = py[b] - ay
        Cx = px[c] - ax
        Cy = py[c] - ay
        d = Bx * Cy - By * Cx
        bc[j, 0] = ax
        bc[j, 1] = ay
        bc[j, 2] = Bx / d
        bc[j, 3] = By / d
        bc[j, 4] = Cx / d
        bc[j, 5] = Cy / d
        za = Z[ring_v[a]]
        bc[j, 6] = za
    # (a) the removed point and the original vertices already under the hole
    u = v
    j = -1
    while True:
        x = P[u, 0]
        y = P[u, 1]
        best = 0
        bestmin = -np.inf
        w1b = 0.0
        w2b = 0.0
        for t in range(ntri):
            Ux = x - bc[t, 0]
            Uy = y - bc[t, 1]
            w1 = Ux * bc[t, 5] - Uy * bc[t, 4]
            w2 = bc[t, 2] * Uy - bc[t, 3] * Ux
            m = min(w1, min(w2, 1.0 - w1 - w2))
            if m > bestmin:
                bestmin = m
                best = t
                w1b = w1
                w2b = w2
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
            if maxr >= rcap:
                return False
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
        if not walk(ring_v[diag[dd, 0]], ring_v[diag[dd, 1]], X, Y, Z, E, P, F0, N0, vt_ptr,
                     vt_idx, slack, maxsteps, out, hit):
            return False
        if out[1] >= rcap:
            return False
    return True


@njit(cache=True)
def _fan_keeps_v(v, k, apex, px, py, ring_v, Z, P, slack):
    """False when the removed vertex v is off by more than its eps under the fan from ``apex``
    (same arithmetic and triangle choice as :func:`_hole_error`, so the fan search's result
    is unchanged). Why: most fan candidates of an infeasible vertex fail at v itself; this
    test skips their validity checks (three square roots per triangle) and their set-up."""
    x = P[v, 0]
    y = P[v, 1]
    ax = px[apex]
    ay = py[apex]
    bestmin = -np.inf
    zz = 0.0
    za = Z[ring_v[apex]]
    for j in range(k - 2):
        b = (apex + 1 + j) % k
        c = (apex + 2 + j) % k
        Bx = px[b] - ax
        By = py[b] - ay
        Cx = px[c] - ax
        Cy = py[c] - ay
        d = Bx * Cy - By * Cx
        if not d > 0.0:
            return True  # not a valid fan: fan() says so
        Ux = x - ax
        Uy = y - ay
        w1 = Ux * (Cy / d) - Uy * (Cx / d)
        w2 = (Bx / d) * Uy - (By / d) * Ux
        m = min(w1, min(w2, 1.0 - w1 - w2))
        if m > bestmin:
            bestmin = m
            zz = za + w1 * (Z[ring_v[b]] - za) + w2 * (Z[ring_v[c]] - za)
            if m >= 0.0:
                break
    return abs(zz - P[v, 2]) - P[v, 3] <= slack


@njit(cache=True)
def _evaluate(v, commit, thr, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep,
              head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
              ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nxt, res, bc, fw, hit):
    """Long because the removal's steps (ring, retriangulation with the fan fallback, exact
    test, commit) share ~35 arrays inside numba: helpers would carry 30-argument signatures,
    harder to read than one function in commented sections.

    Try removing v. res[0] = key (error ratio), res[1] = max excess, res[2] = max |dz|.

    Returns k (ring size, polygon vertices in ring_v[:k]) when the removal is valid, else -1.
    With commit, a valid removal whose key is <= thr is applied to the current mesh (res[3]
    = 1 then, else 0).
    """
    res[3] = 0.0
    k = ring(v, CF, CN, vtri, ring_v, ring_t, ring_i, ring_v.shape[0])
    if k < 3:
        return -1
    for j in range(k):
        w = ring_v[j]
        px[j] = X[w]
        py[j] = Y[w]
        fl[j] = floor[w] if use_floor else 0.0
    out = fw[0:3]  # scratch of the caller (see _hole_error)
    ntri = k - 2
    known = int(res[4])
    ok = False
    if known >= -1:
        # the star and its point lists are those of the evaluation that found this choice
        # valid (res[0:3] its figures): rebuild the choice, no second exact test
        if known == -1:
            ok = ear_clip(k, px, py, X[v], Y[v], sin_min, use_floor, fl, tris, diag, prv, nxt) == ntri
        else:
            ok = fan(k, known, px, py, sin_min, use_floor, fl, tris, diag)
        out[0] = res[1]
        out[1] = res[0]
        out[2] = res[2]
    choice = known
    if not ok:
        # 1st choice: Delaunay-like ear clipping
        choice = -1
        ok = ear_clip(k, px, py, X[v], Y[v], sin_min, use_floor, fl, tris, diag, prv, nxt) == ntri
        if ok:
            ok = _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0, vt_ptr,
                             vt_idx, head, nxt_l, slack, maxsteps, out, np.inf, bc, hit)
    if not ok and 3 < k <= FANMAX:
        # 2nd choice: the best valid fan (data-dependent alternatives: along a ridge or a
        # valley the Delaunay diagonals are often the wrong ones)
        best_apex = -1
        best = fw[3:6]
        best[1] = np.inf
        for apex in range(k):
            if not _fan_keeps_v(v, k, apex, px, py, ring_v, Z, P, slack):
                continue
            if not fan(k, apex, px, py, sin_min, use_floor, fl, tris, diag):
                continue
            if _hole_error(v, k, tris, diag, ring_v, ring_t, px, py, X, Y, Z, E, P, F0, N0,
                           vt_ptr, vt_idx, head, nxt_l, slack, maxsteps, out, best[1], bc, hit):
                if out[1] < best[1]:
                    best[0] = out[0]
                    best[1] = out[1]
                    best[2] = out[2]
                    best_apex = apex
        if best_apex >= 0:
            fan(k, best_apex, px, py, sin_min, use_floor, fl, tris, diag)
            out[0] = best[0]
            out[1] = best[1]
            out[2] = best[2]
            ok = True
            choice = best_apex
    if not ok:
        return -1
    res[0] = out[1]
    res[1] = out[0]
    res[2] = out[2]
    res[4] = choice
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
        hk[i] = hk[p]
        hv[i] = hv[p]
        hs[i] = hs[p]
        i = p
    hk[i] = key
    hv[i] = v
    hs[i] = st


@njit(cache=True)
def _heap_pop(hk, hv, hs, hn):
    key = hk[0]
    v = hv[0]
    st = hs[0]
    n = hn[0] - 1
    hn[0] = n
    if n > 0:
        lk = hk[n]
        lv = hv[n]
        ls = hs[n]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= n:
                break
            if c + 1 < n and hk[c + 1] < hk[c]:
                c += 1
            if hk[c] >= lk:
                break
            hk[i] = hk[c]
            hv[i] = hv[c]
            hs[i] = hs[c]
            i = c
        hk[i] = lk
        hv[i] = lv
        hs[i] = ls
    return key, v, st


@njit(cache=True)
def _heap_compact(hk, hv, hs, hn, stamp, keep):
    """Drop stale entries and rebuild the heap (valid entries <= one per vertex)."""
    n = hn[0]
    m = 0
    for i in range(n):
        if hs[i] == stamp[hv[i]] and keep[hv[i]]:
            hk[m] = hk[i]
            hv[m] = hv[i]
            hs[m] = hs[i]
            m += 1
    hn[0] = 0
    tk = hk[:m].copy()
    tv = hv[:m].copy()
    ts = hs[:m].copy()
    for i in range(m):
        _heap_push(hk, hv, hs, hn, tk[i], tv[i], ts[i])


@njit(cache=True, inline="always")
def _count_removal(acc, res):
    """One removal done: count it and keep the largest excess and |dz| its evaluation found."""
    acc[0] += 1
    if res[1] > acc[2]:
        acc[2] = res[1]
    if res[2] > acc[3]:
        acc[3] = res[2]


@njit(cache=True, inline="always")
def _memo(memo, v, res, on):
    """Keep a valid evaluation's choice (-1 ear clipping, else the fan's apex) and figures."""
    if on:
        memo[v, 0] = res[4]
        memo[v, 1] = res[1]
        memo[v, 2] = res[2]


@njit(cache=True, parallel=True)
def _evaluate_many(vs, ks, rs, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, head, nxt_l,
                   sin_min, use_floor, floor, slack, maxsteps):
    """:func:`_evaluate` (no commit) of each kept vertex of ``vs``, in blocks of 64 over the
    cores: ring size (or -1) to ``ks``, the figures (``res[:5]``) to ``rs``.

    Why: the lazy greedy's waiting vertices (an infeasible vertex whose star changed) are
    evaluated in one batch when the heap runs empty, and an evaluation only reads the mesh: at
    1 M vertices, eps 0.063, 90 k of the pass's 257 k evaluations are these."""
    nb = (vs.shape[0] + 63) // 64
    for blk in prange(nb):
        ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit = _scratch()
        for i in range(blk * 64, min(vs.shape[0], (blk + 1) * 64)):
            v = vs[i]
            ks[i] = -1
            if not keep[v]:
                continue
            res[4] = -2.0
            ks[i] = _evaluate(v, False, np.inf, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                              keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                              ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit)
            for c in range(5):
                rs[i, c] = res[c]


@njit(cache=True)
def _run(phase, budget, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
         head, nxt_l, stamp, dirty, lastkey, hk, hv, hs, hn, sin_min, use_floor, floor, slack,
         maxsteps, acc, defer, waiting, nwait, memo, order, seen):
    """Long because the heap loop with its lazy re-evaluation and its progress budget is one
    numba loop over the ~35 arrays of :func:`_evaluate`.

    phase 0: evaluate every removable vertex into the heap; phase 1: greedy removals;

    acc: [removed, evaluations, max_excess, max_abs_dz]. Returns the number of removals done
    (phase 1) and stops after `budget` removals so that the caller can report progress.

    The refinement's pass (:mod:`collar.refine`, with ``defer``) runs :func:`_sweep` instead of
    phase 0; the ring vertices it passed wait in ``waiting[:nwait[0]]`` for phase 1.

    ``defer``: an infeasible vertex whose star changed waits in ``waiting`` and is evaluated
    once when the heap runs empty (not once per neighbour removed), and a vertex whose star
    did not change since its evaluation is committed with that evaluation's choice (``memo``:
    choice, excess, |dz|) instead of a second exact test (at 1 M, eps 0.07, without the
    sweep: 364 k -> 284 k evaluations, 3.8 -> 2.8 CPU s, 175,230 -> 175,280 faces).
    """
    kmax = KMAX
    ring_v = np.empty(kmax, dtype=np.int64)
    ring_t = np.empty(kmax, dtype=np.int64)
    ring_i = np.empty(kmax, dtype=np.int64)
    px = np.empty(kmax)
    py = np.empty(kmax)
    fl = np.empty(kmax)
    tris = np.empty((kmax, 3), dtype=np.int64)
    diag = np.empty((kmax, 2), dtype=np.int64)
    prv = np.empty(kmax, dtype=np.int64)
    nx = np.empty(kmax, dtype=np.int64)
    res = np.empty(5)
    bc = np.empty((kmax, 7))
    fw = np.empty(6)
    hit = np.empty(4, dtype=np.int64)
    cap = hk.shape[0]
    done = 0
    if phase == 0:
        for i in range(order.shape[0]):
            v = order[i]
            if not removable[v] or not keep[v]:
                continue
            acc[1] += 1
            res[4] = -2.0
            k = _evaluate(v, False, np.inf, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                          keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                          ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit)
            if k > 0:
                lastkey[v] = res[0]
                _memo(memo, v, res, defer)
                _heap_push(hk, hv, hs, hn, res[0], v, stamp[v])
            else:
                lastkey[v] = np.inf
        return 0
    # Lazy greedy: a vertex whose star changed is marked dirty and re-queued with its last
    # key (keys mostly grow as the surface coarsens); it is re-evaluated only when it reaches
    # the top, and removed right away if it is still the cheapest. A vertex whose star
    # changes several times before its turn is evaluated once.
    while done < budget:
        if hn[0] == 0:
            if nwait[0] == 0:
                break
            # the infeasible vertices whose star changed: evaluated once each, now (on all cores)
            nw = nwait[0]
            wk = np.empty(nw, dtype=np.int64)
            wres = np.empty((nw, 5))
            _evaluate_many(waiting[:nw], wk, wres, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                           keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps)
            for i in range(nw):
                v = waiting[i]
                dirty[v] = False
                if not keep[v]:
                    continue
                acc[1] += 1
                stamp[v] += 1
                if wk[i] > 0:
                    for c in range(5):
                        res[c] = wres[i, c]
                    lastkey[v] = res[0]
                    _memo(memo, v, res, defer)
                    if hn[0] >= cap:
                        _heap_compact(hk, hv, hs, hn, stamp, keep)
                    _heap_push(hk, hv, hs, hn, res[0], v, stamp[v])
            nwait[0] = 0
            continue
        key, v, st = _heap_pop(hk, hv, hs, hn)
        if st != stamp[v] or not keep[v]:
            continue
        thr = np.inf
        if dirty[v]:
            thr = hk[0] if hn[0] > 0 else np.inf
        acc[1] += 1
        res[4] = -2.0
        if defer and not dirty[v]:  # star unchanged since its evaluation: reuse its choice
            res[0] = lastkey[v]
            res[1] = memo[v, 1]
            res[2] = memo[v, 2]
            res[4] = memo[v, 0]
        dirty[v] = False
        k = _evaluate(v, True, thr, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                      keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                      ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit)
        stamp[v] += 1
        if k < 0:
            lastkey[v] = np.inf  # infeasible until a neighbour's removal changes its star
            continue
        if res[3] == 0.0:  # valid but no longer the cheapest: back in the queue
            lastkey[v] = res[0]
            _memo(memo, v, res, defer)
            if hn[0] >= cap:
                _heap_compact(hk, hv, hs, hn, stamp, keep)
            _heap_push(hk, hv, hs, hn, res[0], v, stamp[v])
            continue
        done += 1
        _count_removal(acc, res)
        for j in range(k):
            w = ring_v[j]
            if not removable[w]:
                continue
            if defer and lastkey[w] == np.inf:
                if not dirty[w]:
                    dirty[w] = True
                    waiting[nwait[0]] = w
                    nwait[0] += 1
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


@njit(cache=True)
def _scratch():
    """The per-caller scratch arrays of :func:`_evaluate` (one set per thread)."""
    kmax = KMAX
    return (np.empty(kmax, dtype=np.int64), np.empty(kmax, dtype=np.int64), np.empty(kmax, dtype=np.int64),
            np.empty(kmax), np.empty(kmax), np.empty(kmax), np.empty((kmax, 3), dtype=np.int64),
            np.empty((kmax, 2), dtype=np.int64), np.empty(kmax, dtype=np.int64), np.empty(kmax, dtype=np.int64),
            np.empty(5), np.empty((kmax, 7)), np.empty(6), np.empty(4, dtype=np.int64))


@njit(cache=True, inline="always")
def _side(y, ymid):
    """0 below the sweep's dividing line, 1 above it, 2 on it."""
    return 0 if y < ymid else (1 if y > ymid else 2)


@njit(cache=True)
def _sweep_one(v, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable, head, nxt_l,
               dirty, sin_min, use_floor, floor, slack, maxsteps, acc, waiting, nwait, seen, sc):
    """The sweep's step at v: removed at once when the bound allows (the exact test of
    :func:`_evaluate`); the ring vertices already passed then wait in ``waiting`` for the lazy
    greedy (phase 1 of :func:`_run`)."""
    ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit = sc
    seen[v] = True
    acc[1] += 1
    res[4] = -2.0
    k = _evaluate(v, True, np.inf, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri,
                  keep, head, nxt_l, sin_min, use_floor, floor, slack, maxsteps,
                  ring_v, ring_t, ring_i, px, py, fl, tris, diag, prv, nx, res, bc, fw, hit)
    if k > 0:
        _count_removal(acc, res)
        for j in range(k):
            w = ring_v[j]
            if removable[w] and seen[w] and not dirty[w]:
                dirty[w] = True
                waiting[nwait[0]] = w
                nwait[0] += 1


@njit(cache=True)
def _ring_on_side(v, part, ymid, Y, CF, CN, vtri, ring_v, ring_t, ring_i):
    """Whether v's star lies wholly on its side of the dividing line (v and every ring vertex)."""
    k = ring(v, CF, CN, vtri, ring_v, ring_t, ring_i, ring_v.shape[0])
    if k < 3:
        return True  # _evaluate refuses it without touching the mesh
    for j in range(k):
        if _side(Y[ring_v[j]], ymid) != part:
            return False
    return True


@njit(cache=True)
def _sweep_part(part, ymid, order, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
                head, nxt_l, dirty, sin_min, use_floor, floor, slack, maxsteps, acc, waiting, nwait, seen,
                later):
    """The sweep over the vertices on side ``part`` whose star lies wholly on that side; the
    others are marked ``later`` (:func:`_sweep`)."""
    sc = _scratch()
    for i in range(order.shape[0]):
        v = order[i]
        if not removable[v] or not keep[v] or _side(Y[v], ymid) != part:
            continue
        if not _ring_on_side(v, part, ymid, Y, CF, CN, vtri, sc[0], sc[1], sc[2]):
            later[v] = True
            continue
        _sweep_one(v, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable, head, nxt_l,
                   dirty, sin_min, use_floor, floor, slack, maxsteps, acc, waiting, nwait, seen, sc)


@njit(cache=True, parallel=True)
def _sweep_halves(ymid, order, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
                  head, nxt_l, dirty, sin_min, use_floor, floor, slack, maxsteps, acc2, waiting2, nwait2, seen,
                  later):
    """:func:`_sweep_part` below and above the dividing line at once, one core each.

    Race-free: a removal rewrites the triangles of its star and the adjacency slots of the
    triangles across the star polygon's edges; a star wholly below the line and one wholly above
    share no triangle, and a triangle across an edge of one has two vertices on that side, so
    it is no star of the other side, nor across an edge of it. Each side's decisions depend on
    its side of the mesh alone: the result does not depend on the threads' timing."""
    for part in prange(2):
        _sweep_part(part, ymid, order, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep,
                    removable, head, nxt_l, dirty, sin_min, use_floor, floor, slack, maxsteps, acc2[part],
                    waiting2[part], nwait2[part:part + 1], seen, later)


@njit(cache=True)
def _sweep_rest(ymid, order, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable,
                head, nxt_l, dirty, sin_min, use_floor, floor, slack, maxsteps, acc, waiting, nwait, seen, later,
                acc2, waiting2, nwait2):
    """After :func:`_sweep_halves`: the vertices on the line or with a star across it, in the
    sweep's order; the halves' counts and waiting lists joined into ``acc`` / ``waiting``."""
    for part in range(2):
        acc[0] += acc2[part, 0]
        acc[1] += acc2[part, 1]
        acc[2] = max(acc[2], acc2[part, 2])
        acc[3] = max(acc[3], acc2[part, 3])
        for i in range(nwait2[part]):
            waiting[nwait[0]] = waiting2[part, i]
            nwait[0] += 1
    sc = _scratch()
    for i in range(order.shape[0]):
        v = order[i]
        if not removable[v] or not keep[v] or not (later[v] or _side(Y[v], ymid) == 2):
            continue
        _sweep_one(v, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, CF, CN, alive, vtri, keep, removable, head, nxt_l,
                   dirty, sin_min, use_floor, floor, slack, maxsteps, acc, waiting, nwait, seen, sc)


def _sweep(tin: OriginalTIN, state: RemovalState, alive: NDArray[np.bool_], removable: NDArray[np.bool_],
           dirty: NDArray[np.bool_], sin_min: float, acc: NDArray[np.float64], waiting: NDArray[np.int64],
           nwait: NDArray[np.int64], seen: NDArray[np.bool_], order: NDArray[np.int64]) -> None:
    """The refinement's removal sweep: each vertex of ``order`` removed at once where the bound
    allows; the ring vertices already passed wait for the lazy greedy.

    Why a sweep: on the refined surface most vertices can go or not regardless of order, and
    cheapest-first only costs a second evaluation per removal. Measured at 1 M vertices, eps
    0.0632 m (output 10 % of the input): 2.9 -> 1.55 CPU s for the pass and 199,670 -> 197,596
    faces; at 100 k, eps 0.05-0.5, 0.6-0.75x the CPU and 0.5-1.2 % fewer faces
    (bench/results_simplify.md).

    Why in two halves: the two sides of a line through the median y of ``order`` are swept at
    once, one core each (:func:`_sweep_halves`), then the stars across the line in order."""
    ymid = float(np.median(tin.Y[order])) if len(order) else 0.0
    m = len(order)
    acc2 = np.zeros((2, 4))
    acc2[:, 2] = -np.inf
    waiting2 = np.empty((2, m), np.int64)
    nwait2 = np.zeros(2, np.int64)
    later = np.zeros(tin.n, bool)
    args = (tin.X, tin.Y, tin.Z, tin.eps, tin.P, tin.faces, tin.N0, tin.vt.ptr, tin.vt.idx, state.CF, state.CN,
            alive, state.vtri, state.keep, removable, state.head, state.nxt_l, dirty, sin_min, tin.use_floor,
            tin.floor, tin.slack, tin.maxsteps)
    with PARALLEL_LOCK:
        _sweep_halves(ymid, order, *args, acc2, waiting2, nwait2, seen, later)
    _sweep_rest(ymid, order, *args, acc, waiting, nwait, seen, later, acc2, waiting2, nwait2)



# --------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------



def simplify(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    eps: NDArray[np.float64],
    frozen: NDArray[np.bool_],
    *,
    density_floor: NDArray[np.float64] | None = None,
    progress: Callable[[float], None] | None = None,
    tol: Tolerance = DEFAULT,
    method: str = "refine",
) -> SimplifyResult:
    """Variable-error simplification of a height-field TIN, exact vertical bound.

    Parameters
    ----------
    vertices : (n, 3) float64
        Vertex coordinates (any origin
        computations run in a local origin).
    faces : (m, 3) int64
        Triangles, counter-clockwise and non-degenerate in plan, a consistently oriented manifold.
    eps : (n,) float64
        Vertical tolerance per vertex (>= 0), interpolated linearly on the original triangles.
    frozen : (n,) bool
        Vertices that must stay (inner borders, boundary of R). Vertices on the mesh boundary
        are frozen in any case.
    density_floor : (n,) float64, optional
        Longest edge allowed at each vertex (see :func:`density_floor_field`): a new edge
        longer than the larger bound of its two endpoints is refused.
    progress : callable(float), optional
        Called with a fraction in [0, 1] from time to time, then 1.0 at the end.
    tol : Tolerance
        ``sliver_angle_deg`` is the smallest angle a new triangle may have.
    method : ``"refine"`` (default) or ``"removal"``
        ``refine`` (:func:`collar.refine.refine`): greedy insertion from the frozen vertices,
        then removal on the refined surface -- cost follows the output: at 1 M vertices 3-20x
        faster than ``removal`` where the output is <= 14 % of the input, 0.93-0.98x its faces
        (bench/results_simplify.md). ``removal``: greedy vertex removal from the full surface
        (this module), the faster one where the output stays above about half the input (the
        module docstring gives the figures).

    Returns
    -------
    SimplifyResult
    """
    if method == "refine":
        from collar.refine import refine  # the refinement builds on this module's removal pass

        return refine(vertices, faces, eps, frozen, density_floor=density_floor, progress=progress, tol=tol)
    if method != "removal":
        raise InputError(f"unknown simplification method {method!r}", hint="use refine or removal")
    t_start = time.perf_counter()
    tin = OriginalTIN(vertices, faces, eps, frozen, density_floor)
    n = tin.n
    if tin.m == 0:
        return SimplifyResult(np.zeros(n, bool), tin.faces.copy(), 0, {"max_excess": 0.0})
    state = RemovalState.full(tin)
    return remove_vertices(tin, state, progress=progress, tol=tol, t_start=t_start)


@dataclass
class RemovalState:
    """The current surface a removal pass starts from: triangles (``CF``, indexing the
    original vertices), their adjacency ``CN``, one incident triangle per kept vertex and, per
    current triangle, the linked list of the original vertices already gone that lie in it."""

    CF: NDArray[np.int64]
    CN: NDArray[np.int64]
    vtri: NDArray[np.int64]
    keep: NDArray[np.bool_]
    head: NDArray[np.int64]
    nxt_l: NDArray[np.int64]

    @classmethod
    def full(cls, tin: OriginalTIN) -> RemovalState:
        """The unsimplified surface itself: nothing removed yet."""
        return cls(tin.faces.copy(), tin.N0.copy(), tin.vt.first.copy(), tin.referenced.copy(),
                   np.full(tin.m, -1, dtype=np.int64), np.full(tin.n, -1, dtype=np.int64))

    @classmethod
    def from_surface(cls, tin: OriginalTIN, faces: NDArray[np.int64], keep: NDArray[np.bool_],
                     point_tri: NDArray[np.int64]) -> RemovalState:
        """A coarser surface over the same domain: ``faces`` (current triangles), ``keep``
        (their vertices) and ``point_tri`` (the current triangle holding each removed vertex)."""
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        CN, _ = adjacency(faces, tin.n)
        vtri = vertex_triangles(faces, tin.n).first
        head = np.full(len(faces), -1, dtype=np.int64)
        nxt_l = np.full(tin.n, -1, dtype=np.int64)
        _link_points(point_tri, head, nxt_l)
        return cls(faces.copy(), CN, vtri, keep.copy(), head, nxt_l)


@njit(cache=True)
def _link_points(point_tri, head, nxt_l):
    for u in range(point_tri.shape[0]):
        t = point_tri[u]
        if t >= 0:
            nxt_l[u] = head[t]
            head[t] = u


def remove_vertices(
    tin: OriginalTIN,
    state: RemovalState,
    *,
    progress: Callable[[float], None] | None = None,
    tol: Tolerance = DEFAULT,
    t_start: float | None = None,
    sweep: NDArray[np.int64] | None = None,
) -> SimplifyResult:
    """Greedy removal from ``state`` (a surface within eps of ``tin``) until nothing can go.

    Every removal is tested against the ORIGINAL surface, so the result stays within eps.
    ``sweep`` (the refinement's pass, see :func:`_run`): vertices visited in this order, each
    removed at once where the bound allows, then the lazy greedy on the vertices that became
    removable; same exact test. ``method="removal"`` (and ``lr-irregularity``) keep the
    cheapest-first greedy from the start.
    """
    defer = sweep is not None
    order = np.arange(state.keep.shape[0], dtype=np.int64) if sweep is None else np.ascontiguousarray(sweep, np.int64)
    t_start = time.perf_counter() if t_start is None else t_start
    n, m = tin.n, len(state.CF)
    keep = state.keep
    removable = tin.removable & keep
    alive = np.ones(m, dtype=bool)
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
    waiting = np.empty(n if defer else 1, dtype=np.int64)
    nwait = np.zeros(1, dtype=np.int64)
    seen = np.zeros(n if defer else 1, dtype=bool)
    args = (tin.X, tin.Y, tin.Z, tin.eps, tin.P, tin.faces, tin.N0, tin.vt.ptr, tin.vt.idx,
            state.CF, state.CN, alive, state.vtri, keep, removable, state.head, state.nxt_l, stamp,
            dirty, lastkey, hk, hv, hs, hn, sin_min, tin.use_floor, tin.floor, tin.slack,
            tin.maxsteps, acc, defer, waiting, nwait, np.full((n if defer else 1, 3), -2.0), order, seen)
    t_prep = time.perf_counter()
    if defer:
        _sweep(tin, state, alive, removable, dirty, sin_min, acc, waiting, nwait, seen, order)
    else:
        _run(0, 0, *args)
    t_init = time.perf_counter()
    n_removable = int(removable.sum())
    budget = max(1000, n_removable // 50)
    while True:
        with PARALLEL_LOCK:  # the lazy greedy's batches of evaluations run on all cores
            done = _run(1, budget, *args)
        if progress is not None:
            progress(min(1.0, acc[0] / max(1, n_removable)))
        if done < budget:
            break
    if progress is not None:
        progress(1.0)
    out_faces = state.CF[alive]
    stats = {
        "method": "removal",
        "max_excess": float(acc[2]) if acc[0] > 0 else 0.0,
        "max_abs_dz": float(acc[3]),
        "slack": tin.slack,
        "evaluations": int(acc[1]),
        "frozen": int(np.count_nonzero(tin.referenced & ~tin.removable)),
        "unreferenced": int(np.count_nonzero(~tin.referenced)),
        "removable": n_removable,
        "seconds": time.perf_counter() - t_start,
        "seconds_prepare": t_prep - t_start,
        "seconds_initial_queue": t_init - t_prep,
        "numba": HAVE_NUMBA,
    }
    return SimplifyResult(keep=keep, faces=out_faces, removed=int(acc[0]), stats=stats)
