"""Incremental constrained Delaunay insertion for the greedy refinement of step 4 (issue 14).

Why a kernel of its own: rebuilding the whole CDT per refinement pass cost 60-230 s at 1 M
vertices (bench/results_simplify.md, before). Garland & Heckbert's greedy insertion keeps one
triangulation and changes it locally: the worst point goes in (split of its triangle, or of
the edge it lies on), Lawson flips restore the Delaunay property -- never across a
constrained edge -- and only the points of the triangles that changed are located and
measured again. Every triangle created by an insertion is incident to the new vertex, so the
points to redistribute lie in its star and are placed by the angle around it (binary search,
no point-in-triangle scan over the star).

The mesh lives in flat arrays (one ``Mesh`` of :mod:`collar.refine` holds them):

- ``T`` (cap, 3) CCW vertices, ``N`` (cap, 3) neighbour across edge j = (T[j], T[j+1]) or -1,
  ``C`` (cap, 3) constrained edge (never flipped), ``ver`` a stamp per triangle (heap entries
  carry it: stale ones are skipped), ``dirty`` (changed since the last exact check);
- ``head``/``nxt``: the not-yet-inserted points of each triangle as a linked list, ``tri_of``
  the triangle of each point, ``wv``/``wr`` each triangle's worst point and its ratio
  ``|dz| / (eps + slack)``; ``vt`` one triangle per kept vertex;
- a binary max-heap of (ratio, triangle, stamp).

Coordinates are those of :class:`collar._kernels.OriginalTIN` (a local origin: georeferenced
decimals stay out of the predicates); orientation tests that decide validity (on an edge, a
flip's convexity) use a relative tolerance of 1e-12 of the edge length.
"""

from __future__ import annotations

import numpy as np

from collar._kernels import is_orig_edge, is_sliver, njit, orient, walk
from collar.jit import PARALLEL_LOCK, prange

# indices into the int64 state vector ``st``
NTRI = 0  # triangles in use
HSIZE = 1  # heap entries
NBUF = 2  # points waiting for redistribution
NSTAR = 3  # triangles of the last star
ERR = 4  # first internal error (0: none)
NINS = 5  # insertions so far (the next one's rank)

#: an insertion refused: the point is not inside its triangle (a numerically broken location)
ERR_OUTSIDE = 1
#: the heap or the triangle arrays are full (capacity estimate wrong: internal error)
ERR_FULL = 2


@njit(cache=True, inline="always")
def _incircle(ax, ay, bx, by, cx, cy, dx, dy):
    """> 0 when d lies inside the circumcircle of the CCW triangle abc (relative to d)."""
    adx = ax - dx
    ady = ay - dy
    bdx = bx - dx
    bdy = by - dy
    cdx = cx - dx
    cdy = cy - dy
    return ((adx * adx + ady * ady) * (bdx * cdy - bdy * cdx)
            + (bdx * bdx + bdy * bdy) * (cdx * ady - cdy * adx)
            + (cdx * cdx + cdy * cdy) * (adx * bdy - ady * bdx))


@njit(cache=True)
def heap_push(hk, ht, hv, st, key, t, v):
    """Push (key, t, v) on the max-heap."""
    i = st[HSIZE]
    if i >= hk.shape[0]:
        st[ERR] = ERR_FULL
        return
    st[HSIZE] = i + 1
    while i > 0:
        p = (i - 1) // 2
        if hk[p] >= key:
            break
        hk[i] = hk[p]
        ht[i] = ht[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    ht[i] = t
    hv[i] = v


@njit(cache=True)
def heap_pop(hk, ht, hv, st):
    """Remove the top of the max-heap."""
    n = st[HSIZE] - 1
    st[HSIZE] = n
    if n <= 0:
        return
    key = hk[n]
    t = ht[n]
    v = hv[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and hk[c + 1] > hk[c]:
            c += 1
        if hk[c] <= key:
            break
        hk[i] = hk[c]
        ht[i] = ht[c]
        hv[i] = hv[c]
        i = c
    hk[i] = key
    ht[i] = t
    hv[i] = v


@njit(cache=True)
def _set(T, ver, vt, dirty, t, a, b, c):
    T[t, 0] = a
    T[t, 1] = b
    T[t, 2] = c
    ver[t] += 1
    dirty[t] = True
    vt[a] = t
    vt[b] = t
    vt[c] = t


@njit(cache=True)
def _link(T, N, o, x, y, t):
    """Triangle o (if any) now borders t across its edge x -> y."""
    if o < 0:
        return
    for e in range(3):
        if T[o, e] == x and T[o, (e + 1) % 3] == y:
            N[o, e] = t
            return


@njit(cache=True)
def _detach(t, head, nxt, buf, st):
    """Move the points of triangle t to the redistribution buffer."""
    u = head[t]
    while u >= 0:
        buf[st[NBUF]] = u
        st[NBUF] += 1
        u = nxt[u]
    head[t] = -1


@njit(cache=True)
def _split3(t, u, T, N, C, ver, vt, dirty, st, stack, ns):
    """Split triangle t = (a, b, c) at interior point u into (a,b,u), (b,c,u), (c,a,u)."""
    a = T[t, 0]
    b = T[t, 1]
    c = T[t, 2]
    na = N[t, 0]
    nb = N[t, 1]
    nc = N[t, 2]
    ca = C[t, 0]
    cb = C[t, 1]
    cc = C[t, 2]
    t1 = st[NTRI]
    t2 = t1 + 1
    st[NTRI] += 2
    _set(T, ver, vt, dirty, t, a, b, u)
    _set(T, ver, vt, dirty, t1, b, c, u)
    _set(T, ver, vt, dirty, t2, c, a, u)
    N[t, 0] = na
    N[t, 1] = t1
    N[t, 2] = t2
    N[t1, 0] = nb
    N[t1, 1] = t2
    N[t1, 2] = t
    N[t2, 0] = nc
    N[t2, 1] = t
    N[t2, 2] = t1
    C[t, 0] = ca
    C[t1, 0] = cb
    C[t2, 0] = cc
    for x in (t, t1, t2):
        C[x, 1] = False
        C[x, 2] = False
    _link(T, N, nb, c, b, t1)
    _link(T, N, nc, a, c, t2)
    stack[ns] = t
    stack[ns + 1] = t1
    stack[ns + 2] = t2
    return ns + 3


@njit(cache=True)
def _split_edge(t, e, u, T, N, C, ver, vt, dirty, st, stack, ns, head, nxt, buf):
    """Split the (unconstrained, interior) edge e of t at u: t and its neighbour become four."""
    a = T[t, e]
    b = T[t, (e + 1) % 3]
    c = T[t, (e + 2) % 3]
    o = N[t, e]
    j = 0
    for k in range(3):
        if T[o, k] == b and T[o, (k + 1) % 3] == a:
            j = k
    d = T[o, (j + 2) % 3]
    n_bc = N[t, (e + 1) % 3]
    n_ca = N[t, (e + 2) % 3]
    c_bc = C[t, (e + 1) % 3]
    c_ca = C[t, (e + 2) % 3]
    n_ad = N[o, (j + 1) % 3]
    n_db = N[o, (j + 2) % 3]
    c_ad = C[o, (j + 1) % 3]
    c_db = C[o, (j + 2) % 3]
    _detach(o, head, nxt, buf, st)
    t1 = st[NTRI]
    t2 = t1 + 1
    st[NTRI] += 2
    _set(T, ver, vt, dirty, t, b, c, u)
    _set(T, ver, vt, dirty, t1, c, a, u)
    _set(T, ver, vt, dirty, o, a, d, u)
    _set(T, ver, vt, dirty, t2, d, b, u)
    N[t, 0] = n_bc
    N[t, 1] = t1
    N[t, 2] = t2
    N[t1, 0] = n_ca
    N[t1, 1] = o
    N[t1, 2] = t
    N[o, 0] = n_ad
    N[o, 1] = t2
    N[o, 2] = t1
    N[t2, 0] = n_db
    N[t2, 1] = t
    N[t2, 2] = o
    C[t, 0] = c_bc
    C[t1, 0] = c_ca
    C[o, 0] = c_ad
    C[t2, 0] = c_db
    for x in (t, t1, o, t2):
        C[x, 1] = False
        C[x, 2] = False
    _link(T, N, n_ca, a, c, t1)
    _link(T, N, n_db, b, d, t2)
    stack[ns] = t
    stack[ns + 1] = t1
    stack[ns + 2] = o
    stack[ns + 3] = t2
    return ns + 4


@njit(cache=True)
def _flip_if_illegal(t, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, tol):
    """Lawson flip of edge 0 of t = (a, b, u) when d (across it) is inside the circumcircle of
    abu; the edge must be unconstrained and the quad a-d-b-u strictly convex. Returns the
    other triangle of the flip or -1."""
    o = N[t, 0]
    if o < 0 or C[t, 0]:
        return -1
    a = T[t, 0]
    b = T[t, 1]
    u = T[t, 2]
    j = 0
    for k in range(3):
        if T[o, k] == b and T[o, (k + 1) % 3] == a:
            j = k
    d = T[o, (j + 2) % 3]
    ux = X[u]
    uy = Y[u]
    if _incircle(X[a] - ux, Y[a] - uy, X[b] - ux, Y[b] - uy, 0.0, 0.0, X[d] - ux, Y[d] - uy) <= 0.0:
        return -1
    # convexity: both new triangles strictly CCW (with a margin against round-off)
    la = abs(X[d] - ux) + abs(Y[d] - uy)
    if orient(0.0, 0.0, X[a] - ux, Y[a] - uy, X[d] - ux, Y[d] - uy) <= tol * la * la:
        return -1
    if orient(0.0, 0.0, X[d] - ux, Y[d] - uy, X[b] - ux, Y[b] - uy) <= tol * la * la:
        return -1
    n_bu = N[t, 1]
    n_ua = N[t, 2]
    c_bu = C[t, 1]
    c_ua = C[t, 2]
    n_ad = N[o, (j + 1) % 3]
    n_db = N[o, (j + 2) % 3]
    c_ad = C[o, (j + 1) % 3]
    c_db = C[o, (j + 2) % 3]
    _detach(o, head, nxt, buf, st)
    _set(T, ver, vt, dirty, t, a, d, u)
    _set(T, ver, vt, dirty, o, d, b, u)
    N[t, 0] = n_ad
    N[t, 1] = o
    N[t, 2] = n_ua
    N[o, 0] = n_db
    N[o, 1] = n_bu
    N[o, 2] = t
    C[t, 0] = c_ad
    C[t, 1] = False
    C[t, 2] = c_ua
    C[o, 0] = c_db
    C[o, 1] = c_bu
    C[o, 2] = False
    _link(T, N, n_ad, d, a, t)
    _link(T, N, n_bu, u, b, o)
    return o


@njit(cache=True, inline="always")
def _pseudo_angle(dx, dy):
    """A monotone stand-in for atan2 in [0, 4) (no trigonometry)."""
    s = abs(dx) + abs(dy)
    if s == 0.0:
        return 0.0
    p = dx / s
    if dy >= 0.0:
        return 1.0 - p
    return 3.0 + p


@njit(cache=True)
def _star(u, T, N, vt, star):
    """The triangles around kept vertex u in CCW order (from the boundary if u is on it);
    returns their number."""
    t0 = vt[u]
    t = t0
    # clockwise to the boundary, if any: across edge (u, next) of each triangle
    while True:
        i = 0 if T[t, 0] == u else (1 if T[t, 1] == u else 2)
        o = N[t, i]
        if o < 0 or o == t0:
            break
        t = o
    start = t
    k = 0
    while True:
        star[k] = t
        k += 1
        i = 0 if T[t, 0] == u else (1 if T[t, 1] == u else 2)
        t = N[t, (i + 2) % 3]
        if t < 0 or t == start or k >= star.shape[0]:
            break
    return k


@njit(cache=True)
def _measure(p, t, X, Y, P, T, slack):
    """(ratio, excess) of point p against the plane of triangle t (P: x, y, z, eps rows)."""
    a = T[t, 0]
    b = T[t, 1]
    c = T[t, 2]
    ax = P[a, 0]
    ay = P[a, 1]
    az = P[a, 2]
    Bx = P[b, 0] - ax
    By = P[b, 1] - ay
    Cx = P[c, 0] - ax
    Cy = P[c, 1] - ay
    d = Bx * Cy - By * Cx
    Ux = P[p, 0] - ax
    Uy = P[p, 1] - ay
    w1 = (Ux * Cy - Uy * Cx) / d
    w2 = (Bx * Uy - By * Ux) / d
    dz = abs(az + w1 * (P[b, 2] - az) + w2 * (P[c, 2] - az) - P[p, 2])
    return dz / (P[p, 3] + slack), dz - P[p, 3]


@njit(cache=True)
def _add_point(p, t, r, head, nxt, tri_of, wv, wr):
    nxt[p] = head[t]
    head[t] = p
    tri_of[p] = t
    if r > wr[t]:
        wr[t] = r
        wv[t] = p


@njit(cache=True)
def _redistribute(u, X, Y, P, T, N, vt, kept, head, nxt, buf, st, tri_of, wv, wr, star, theta,
                  slack, hk, ht, hv, ver):
    """Place the buffered points in the star of the new vertex u (by their angle around u),
    measure them, and push the star's triangles on the heap."""
    k = _star(u, T, N, vt, star)
    st[NSTAR] = k
    ux = X[u]
    uy = Y[u]
    for j in range(k):
        t = star[j]
        wv[t] = -1
        wr[t] = -1.0
        i = 0 if T[t, 0] == u else (1 if T[t, 1] == u else 2)
        a = T[t, (i + 1) % 3]
        th = _pseudo_angle(X[a] - ux, Y[a] - uy)
        if j > 0:
            while th < theta[j - 1]:
                th += 4.0
        theta[j] = th
    for s in range(st[NBUF]):
        p = buf[s]
        if kept[p]:
            continue
        ph = _pseudo_angle(P[p, 0] - ux, P[p, 1] - uy)
        while ph < theta[0]:
            ph += 4.0
        while ph >= theta[0] + 4.0:
            ph -= 4.0
        lo = 0
        hi = k - 1
        while lo < hi:  # the last wedge whose first ray is at or before the point
            mid = (lo + hi + 1) // 2
            if theta[mid] <= ph:
                lo = mid
            else:
                hi = mid - 1
        t = star[lo]
        r, _ = _measure(p, t, X, Y, P, T, slack)
        _add_point(p, t, r, head, nxt, tri_of, wv, wr)
    st[NBUF] = 0
    for j in range(k):
        t = star[j]
        if wv[t] >= 0:
            heap_push(hk, ht, hv, st, wr[t], t, ver[t])


@njit(cache=True)
def insert(u, X, Y, P, T, N, C, ver, vt, dirty, kept, head, nxt, buf, st, tri_of, wv, wr, stack,
           star, theta, slack, tol, hk, ht, hv, rank):
    """Insert point u (in triangle tri_of[u]), restore Delaunay by flips, redistribute;
    rank[u] = the insertion's number (the removal pass visits the latest first)."""
    t = tri_of[u]
    kept[u] = True
    rank[u] = st[NINS]
    st[NINS] += 1
    _detach(t, head, nxt, buf, st)
    ux = X[u]
    uy = Y[u]
    # the edge u is closest to (in units of its length): on it -> split the edge
    emin = -1
    smin = np.inf
    for e in range(3):
        a = T[t, e]
        b = T[t, (e + 1) % 3]
        L = abs(X[b] - X[a]) + abs(Y[b] - Y[a])
        s = orient(X[a] - ux, Y[a] - uy, X[b] - ux, Y[b] - uy, 0.0, 0.0) / (L * L)
        if s < smin:
            smin = s
            emin = e
    if smin <= tol and not C[t, emin] and N[t, emin] >= 0:
        ns = _split_edge(t, emin, u, T, N, C, ver, vt, dirty, st, stack, 0, head, nxt, buf)
    elif smin > 0.0:
        ns = _split3(t, u, T, N, C, ver, vt, dirty, st, stack, 0)
    else:
        st[ERR] = ERR_OUTSIDE
        return
    while ns > 0:
        ns -= 1
        t = stack[ns]
        o = _flip_if_illegal(t, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, tol)
        if o >= 0:
            stack[ns] = t
            stack[ns + 1] = o
            ns += 2
    _redistribute(u, X, Y, P, T, N, vt, kept, head, nxt, buf, st, tri_of, wv, wr, star, theta, slack,
                  hk, ht, hv, ver)


@njit(cache=True)
def greedy(stop, X, Y, P, T, N, C, ver, vt, dirty, kept, head, nxt, buf, st, tri_of, wv, wr, stack,
           star, theta, slack, tol, hk, ht, hv, rank, max_insert):
    """Insert the worst point while its ratio exceeds ``stop`` (at most max_insert of them);
    returns the number inserted."""
    done = 0
    while st[HSIZE] > 0 and done < max_insert and st[ERR] == 0:
        if st[HSIZE] + st[NTRI] > hk.shape[0]:  # room for a whole star after the next insertion
            init_heap(st, wv, wr, ver, hk, ht, hv)
        key = hk[0]
        t = ht[0]
        if hv[0] != ver[t] or wv[t] < 0:
            heap_pop(hk, ht, hv, st)
            continue
        if key <= stop:
            break
        heap_pop(hk, ht, hv, st)
        u = wv[t]
        insert(u, X, Y, P, T, N, C, ver, vt, dirty, kept, head, nxt, buf, st, tri_of, wv, wr, stack,
               star, theta, slack, tol, hk, ht, hv, rank)
        done += 1
    return done


@njit(cache=True)
def locate_all(pts, T, X, Y, P, kept, tri_in, head, nxt, tri_of, wv, wr, slack):
    """Link every point to its triangle (tri_in from a global location) and measure it."""
    for i in range(pts.shape[0]):
        p = pts[i]
        if kept[p]:
            continue
        t = tri_in[p]
        r, _ = _measure(p, t, X, Y, P, T, slack)
        _add_point(p, t, r, head, nxt, tri_of, wv, wr)


@njit(cache=True)
def _fix_for(a, b, kept, tri_of, X, Y, P, T, slack, ins, ni, segs, nseg):
    """The fix of a broken crossing with original edge (a, b): insert the worse of its ends not
    yet kept, or force (a, b) as an edge when both are kept."""
    if kept[a] and kept[b]:
        segs[nseg, 0] = min(a, b)
        segs[nseg, 1] = max(a, b)
        return ni, nseg + 1
    if kept[a]:
        ins[ni] = b
    elif kept[b]:
        ins[ni] = a
    else:
        ra, _ = _measure(a, tri_of[a], X, Y, P, T, slack)
        rb, _ = _measure(b, tri_of[b], X, Y, P, T, slack)
        ins[ni] = a if ra >= rb else b
    return ni + 1, nseg


#: outcome of one slot of :func:`_check_triangle` (slot 0: the sliver itself, 1-3: its edges)
_PASS = 0
_FIX = 1  # a crossing (a, b) broke the bound, or the floor / a sliver asks for refinement: _fix_for
_ADD = 2  # insert vertex a (an original vertex on the edge that is off, or a sliver's worst point)
_BROKEN = 3  # the edge cannot be traced through the original surface
#: parts a parallel loop deals its blocks to (:func:`_check_dirty`)
_PARTS = 64


@njit(cache=True)
def _check_triangle(t, j, X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, maxsteps, T, N, dirty, kept, slack, sin_min,
                    use_floor, floor, wv, code, pa, pb, accm, out, hit):
    """The exact test of dirty triangle t (its edges walked through the original surface), the
    density floor and the sliver angle; the outcome goes to row j of code / pa / pb, the largest
    excess and |dz| of the edges that passed to accm[j]. Reads the mesh only, so the triangles of
    one check run on all cores (:func:`_check_dirty`)."""
    for s in range(4):
        code[j, s] = _PASS
    accm[j, 0] = -np.inf
    accm[j, 1] = 0.0
    sl = is_sliver(X[T[t, 0]], Y[T[t, 0]], X[T[t, 1]], Y[T[t, 1]], X[T[t, 2]], Y[T[t, 2]],
                   orient(X[T[t, 0]], Y[T[t, 0]], X[T[t, 1]], Y[T[t, 1]], X[T[t, 2]], Y[T[t, 2]]),
                   sin_min)
    if sl and wv[t] >= 0:  # a new sliver holding points: its worst goes in
        code[j, 0] = _ADD
        pa[j, 0] = wv[t]
        sl = False
    for e in range(3):
        o = N[t, e]
        if o >= 0 and dirty[o] and o < t and not sl:
            continue
        p = T[t, e]
        q = T[t, (e + 1) % 3]
        if is_orig_edge(p, q, vt_ptr, vt_idx, F0):
            continue
        out[0] = -np.inf
        out[1] = 0.0
        out[2] = 0.0
        ok = walk(p, q, X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, slack, maxsteps, out, hit)
        a = -1
        b = -1
        if ok:
            accm[j, 0] = max(accm[j, 0], out[0])
            accm[j, 1] = max(accm[j, 1], out[2])
            if sl and hit[2] >= 0:  # an empty sliver: refine its edges
                a = hit[2]
                b = hit[3]
            elif use_floor and hit[2] >= 0:
                L = np.sqrt((X[p] - X[q]) ** 2 + (Y[p] - Y[q]) ** 2)
                if L > max(floor[p], floor[q]):
                    a = hit[2]
                    b = hit[3]
        elif hit[0] >= 0 and hit[1] < 0:  # an original vertex on the edge is off
            if not kept[hit[0]]:
                code[j, 1 + e] = _ADD
                pa[j, 1 + e] = hit[0]
                continue
            code[j, 1 + e] = _BROKEN
            return
        elif hit[0] >= 0:
            a = hit[0]
            b = hit[1]
        elif hit[2] >= 0:  # walk failure: refine where it was
            a = hit[2]
            b = hit[3]
        else:
            code[j, 1 + e] = _BROKEN
            return
        if a >= 0:
            code[j, 1 + e] = _FIX
            pa[j, 1 + e] = a
            pb[j, 1 + e] = b


@njit(cache=True, parallel=True)
def _check_dirty(dl, walk_order, X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, maxsteps, T, N, dirty, kept, slack, sin_min,
                 use_floor, floor, wv, code, pa, pb, accm):
    """:func:`_check_triangle` for each triangle of ``dl`` (taken in ``walk_order``), in blocks of 256 dealt round-robin
    to :data:`_PARTS` parts (numba splits the parts into one contiguous run per core: dealt
    round-robin, each core gets blocks from the whole index range, whose walks differ in
    length from one region to the next).

    Why parallel: the first check walks every edge of the refined surface through the original
    one (~390 k edges at 1 M vertices, eps 0.063: 0.6-0.7 CPU s, the largest single step after
    the insertion itself); each walk only reads."""
    nd = dl.shape[0]
    nblock = (nd + 255) // 256
    for part in prange(_PARTS):
        out = np.empty(3)
        hit = np.empty(4, dtype=np.int64)
        for blk in range(part, nblock, _PARTS):
            for jj in range(blk * 256, min(nd, (blk + 1) * 256)):
                j = walk_order[jj]
                _check_triangle(dl[j], j, X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, maxsteps, T, N, dirty, kept,
                                slack, sin_min, use_floor, floor, wv, code, pa, pb, accm, out, hit)


@njit(cache=True)
def _dirty_list(dirty, ntri):
    return np.flatnonzero(dirty[:ntri])


@njit(cache=True)
def _gather_fixes(dl, code, pa, pb, accm, kept, tri_of, X, Y, P, T, slack, dirty, ntri, ins, segs, acc):
    """The fixes of :func:`_check_dirty`'s outcomes in triangle order (the serial check's order
    before: the same fixes, the same result); the dirty flags reset but on the triangles whose
    check asked for a fix. Returns (vertices to insert, segments to force) counts written to
    ins / segs, or (-1 - t, 0) when an edge of triangle t cannot be traced."""
    ni = 0
    nseg = 0
    nfail = 0
    failed = np.empty(ins.shape[0], dtype=np.int64)
    for j in range(dl.shape[0]):
        t = dl[j]
        acc[0] = max(acc[0], accm[j, 0])
        acc[1] = max(acc[1], accm[j, 1])
        for s in range(4):
            c = code[j, s]
            if c == _ADD:
                ins[ni] = pa[j, s]
                ni += 1
            elif c == _FIX:
                ni, nseg = _fix_for(pa[j, s], pb[j, s], kept, tri_of, X, Y, P, T, slack, ins, ni, segs, nseg)
            elif c == _BROKEN:
                return -1 - t, 0
            if c != _PASS and s > 0:
                failed[nfail] = t
                nfail += 1
    for t in range(ntri):
        dirty[t] = False
    for i in range(nfail):  # a fix need not touch the edge that asked for it: walk it again
        dirty[failed[i]] = True
    return ni, nseg


def check_edges(X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, maxsteps, T, N, dirty, st, kept, tri_of, wr,
                slack, sin_min, use_floor, floor, wv, ins, segs, acc):
    """The exact test on the triangles changed since the last call (their edges walked through
    the original triangulation, see :func:`collar._kernels.walk`), plus the density floor
    and the sliver angle. Returns (vertices to insert, segments to force) counts written to
    ins / segs, or (-1 - t, 0) when an edge of triangle t cannot be traced. acc[0] = max
    excess, acc[1] = max |dz| over the edges that passed.

    The walks run on all cores (:func:`_check_dirty`), the fixes are gathered in triangle
    order after them: the outcome is the serial check's, bit for bit."""
    ntri = int(st[NTRI])
    dl = _dirty_list(dirty, ntri)
    nd = len(dl)
    code = np.empty((nd, 4), np.int8)
    pa = np.empty((nd, 4), np.int64)
    pb = np.empty((nd, 4), np.int64)
    accm = np.empty((nd, 2))
    # walked in the order of their first vertex: consecutive walks then read neighbouring parts of
    # the original surface's arrays (the insertion appends triangles in no spatial order): at 1 M
    # vertices, eps 0.063, 0.82-1.02 against 0.97-1.20 CPU s for the checks (side by side, load 4.8)
    walk_order = np.argsort(T[dl, 0], kind="stable")
    with PARALLEL_LOCK:
        _check_dirty(dl, walk_order, X, Y, ZZ, EE, P, F0, N0, vt_ptr, vt_idx, maxsteps, T, N, dirty, kept, slack, sin_min,
                     use_floor, floor, wv, code, pa, pb, accm)
    return _gather_fixes(dl, code, pa, pb, accm, kept, tri_of, X, Y, P, T, slack, dirty, ntri, ins, segs, acc)


@njit(cache=True, inline="always")
def _index(T, t, v):
    return 0 if T[t, 0] == v else (1 if T[t, 1] == v else 2)


@njit(cache=True)
def _find_edge(x, y, T, N, vt):
    """(t, e) with T[t, e] = x and T[t, e + 1] = y, or (-1, -1): around x both ways."""
    t0 = vt[x]
    for direction in range(2):
        t = t0
        while True:
            i = _index(T, t, x)
            if T[t, (i + 1) % 3] == y:
                return t, i
            t = N[t, (i + 2) % 3] if direction == 0 else N[t, i]
            if t < 0 or t == t0:
                break
    return -1, -1


@njit(cache=True)
def _first_crossing(a, b, X, Y, T, N, vt):
    """The triangle (a, x, y) at a whose wedge holds b strictly: (t, i of a), (-1, 0) when a-b
    is an edge already, (-1, -1) when no wedge holds it (b on a ray: a vertex on a-b)."""
    t0 = vt[a]
    for direction in range(2):
        t = t0
        while True:
            i = _index(T, t, a)
            x = T[t, (i + 1) % 3]
            y = T[t, (i + 2) % 3]
            if x == b or y == b:
                return -1, 0
            if (orient(X[a], Y[a], X[x], Y[x], X[b], Y[b]) > 0.0
                    and orient(X[a], Y[a], X[y], Y[y], X[b], Y[b]) < 0.0):
                return t, i
            t = N[t, (i + 2) % 3] if direction == 0 else N[t, i]
            if t < 0 or t == t0:
                break
    return -1, -1


@njit(cache=True)
def _crossings(a, b, X, Y, T, N, vt, qx, qy):
    """The edges (x, y) that segment a -> b crosses, in order, x right of it and y left:
    their number, 0 when a-b is an edge, -1 when the segment meets a vertex or leaves the mesh."""
    t, i = _first_crossing(a, b, X, Y, T, N, vt)
    if t < 0:
        return 0 if i == 0 else -1
    x = T[t, (i + 1) % 3]
    y = T[t, (i + 2) % 3]
    e = (i + 1) % 3
    k = 0
    while k < qx.shape[0]:
        qx[k] = x
        qy[k] = y
        k += 1
        o = N[t, e]
        if o < 0:
            return -1
        j = _index(T, o, y)  # o holds y -> x -> d
        d = T[o, (j + 2) % 3]
        if d == b:
            return k
        sd = orient(X[a], Y[a], X[b], Y[b], X[d], Y[d])
        if sd == 0.0:
            return -1
        if sd < 0.0:
            x = d
            e = (j + 2) % 3  # d -> y
        else:
            y = d
            e = (j + 1) % 3  # x -> d
        t = o
    return -1


@njit(cache=True)
def _strictly_cross(a, b, p, q, X, Y):
    s1 = orient(X[a], Y[a], X[b], Y[b], X[p], Y[p])
    s2 = orient(X[a], Y[a], X[b], Y[b], X[q], Y[q])
    s3 = orient(X[p], Y[p], X[q], Y[q], X[a], Y[a])
    s4 = orient(X[p], Y[p], X[q], Y[q], X[b], Y[b])
    return s1 * s2 < 0.0 and s3 * s4 < 0.0


@njit(cache=True)
def force_segment(a, b, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, kept, tri_of, wv, wr, P,
                  slack, hk, ht, hv, tol, qx, qy):
    """Make the original edge a-b (both ends kept) a constrained edge of the mesh by flipping
    the edges it crosses (Sloan 1993: a crossing edge whose quad is not convex waits in the
    queue until its neighbours moved). Points of flipped triangles are redistributed. Returns
    False when it cannot (a constrained edge in the way, a vertex on a-b, no progress)."""
    k = _crossings(a, b, X, Y, T, N, vt, qx, qy)
    if k < 0:
        return False
    head_q = 0
    n_q = k
    budget = 64 * k + 64
    while n_q > 0 and budget > 0:
        budget -= 1
        x = qx[head_q]
        y = qy[head_q]
        head_q = (head_q + 1) % qx.shape[0]
        n_q -= 1
        t, e = _find_edge(x, y, T, N, vt)
        if t < 0 or C[t, e]:
            return False
        o = N[t, e]
        p = T[t, (e + 2) % 3]
        j = _index(T, o, y)
        q = T[o, (j + 2) % 3]
        if _flip_diagonal(t, e, o, j, p, q, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, kept, tri_of,
                          wv, wr, P, slack, hk, ht, hv, tol, False):
            if p != a and p != b and q != a and q != b and _strictly_cross(a, b, p, q, X, Y):
                r = (head_q + n_q) % qx.shape[0]
                right = orient(X[a], Y[a], X[b], Y[b], X[p], Y[p]) < 0.0
                qx[r] = p if right else q
                qy[r] = q if right else p
                n_q += 1
        else:
            r = (head_q + n_q) % qx.shape[0]
            qx[r] = x
            qy[r] = y
            n_q += 1
    if n_q > 0:
        return False
    t, e = _find_edge(a, b, T, N, vt)
    if t < 0:
        return False
    C[t, e] = True
    o = N[t, e]
    if o >= 0:
        C[o, (_index(T, o, b))] = True  # o holds b -> a
    return True


@njit(cache=True)
def _flip_diagonal(t, e, o, j, p, q, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, kept, tri_of, wv,
                   wr, P, slack, hk, ht, hv, tol, constrain=True):
    """Flip edge e of t (x -> y, p opposite) with o (q opposite) into p-q (constrained or not):
    t becomes (x, q, p), o becomes (q, y, p)."""
    x = T[t, e]
    y = T[t, (e + 1) % 3]
    ux = X[p]
    uy = Y[p]
    la = abs(X[q] - ux) + abs(Y[q] - uy)
    if orient(0.0, 0.0, X[x] - ux, Y[x] - uy, X[q] - ux, Y[q] - uy) <= tol * la * la:
        return False
    if orient(0.0, 0.0, X[q] - ux, Y[q] - uy, X[y] - ux, Y[y] - uy) <= tol * la * la:
        return False
    if C[t, e]:
        return False
    n_yp = N[t, (e + 1) % 3]
    n_px = N[t, (e + 2) % 3]
    c_yp = C[t, (e + 1) % 3]
    c_px = C[t, (e + 2) % 3]
    n_xq = N[o, (j + 1) % 3]
    n_qy = N[o, (j + 2) % 3]
    c_xq = C[o, (j + 1) % 3]
    c_qy = C[o, (j + 2) % 3]
    _detach(t, head, nxt, buf, st)
    _detach(o, head, nxt, buf, st)
    _set(T, ver, vt, dirty, t, x, q, p)
    _set(T, ver, vt, dirty, o, q, y, p)
    N[t, 0] = n_xq
    N[t, 1] = o
    N[t, 2] = n_px
    N[o, 0] = n_qy
    N[o, 1] = n_yp
    N[o, 2] = t
    C[t, 0] = c_xq
    C[t, 1] = constrain
    C[t, 2] = c_px
    C[o, 0] = c_qy
    C[o, 1] = c_yp
    C[o, 2] = constrain
    _link(T, N, n_xq, q, x, t)
    _link(T, N, n_yp, p, y, o)
    for x2 in (t, o):
        wv[x2] = -1
        wr[x2] = -1.0
    for s in range(st[NBUF]):
        pt = buf[s]
        if kept[pt]:
            continue
        # the side of p -> q the point lies on picks the triangle
        side = orient(X[p], Y[p], X[q], Y[q], P[pt, 0], P[pt, 1])
        tt = o if side >= 0.0 else t  # t = (x, q, p) is right of p -> q
        r, _ = _measure(pt, tt, X, Y, P, T, slack)
        _add_point(pt, tt, r, head, nxt, tri_of, wv, wr)
    st[NBUF] = 0
    for x2 in (t, o):
        if wv[x2] >= 0:
            heap_push(hk, ht, hv, st, wr[x2], x2, ver[x2])
    return True


@njit(cache=True)
def init_heap(st, wv, wr, ver, hk, ht, hv):
    """One heap entry per triangle holding points (also drops the stale entries)."""
    st[HSIZE] = 0
    for t in range(st[NTRI]):
        if wv[t] >= 0:
            heap_push(hk, ht, hv, st, wr[t], t, ver[t])


@njit(cache=True)
def insert_many(ws, X, Y, P, T, N, C, ver, vt, dirty, kept, head, nxt, buf, st, tri_of, wv, wr, stack,
                star, theta, slack, tol, hk, ht, hv, rank):
    """Insert each of ws not yet kept (the fixes of one exact check)."""
    for w in ws:
        if kept[w] or st[ERR] != 0:
            continue
        if st[HSIZE] + st[NTRI] > hk.shape[0]:
            init_heap(st, wv, wr, ver, hk, ht, hv)
        insert(w, X, Y, P, T, N, C, ver, vt, dirty, kept, head, nxt, buf, st, tri_of, wv, wr, stack,
               star, theta, slack, tol, hk, ht, hv, rank)


@njit(cache=True)
def force_many(segs, X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf, kept, tri_of, wv, wr, P, slack,
               hk, ht, hv, tol):
    """force_segment for each segment; returns the mask of those that need a CDT rebuild."""
    bad = np.zeros(segs.shape[0], dtype=np.bool_)
    qx = np.empty(4096, dtype=np.int64)
    qy = np.empty(4096, dtype=np.int64)
    for i in range(segs.shape[0]):
        if st[HSIZE] + st[NTRI] > hk.shape[0]:
            init_heap(st, wv, wr, ver, hk, ht, hv)
        bad[i] = not force_segment(segs[i, 0], segs[i, 1], X, Y, T, N, C, ver, vt, dirty, st, head, nxt, buf,
                                   kept, tri_of, wv, wr, P, slack, hk, ht, hv, tol, qx, qy)
    return bad


@njit(cache=True)
def worst_points(pts, kept, tri_of, X, Y, P, T, slack):
    """(max excess, max |dz|) over the points not kept, against their triangles."""
    mx = -np.inf
    md = 0.0
    for p in pts:
        if kept[p]:
            continue
        _, ex = _measure(p, tri_of[p], X, Y, P, T, slack)
        mx = max(mx, ex)
        md = max(md, ex + P[p, 3])
    return mx, md
