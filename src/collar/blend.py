"""Step 3: blend heights over zone C (docs/design.md §3.3, paper eqs. 1, 3, 4).

``d_n = d_out / (d_out + d_in)`` with **geodesic** distances inside zone C, ``λ = f(d_n)``,
``z = z_low + λ·(z_high − z_low)`` inside zone C and ``z = z_low`` (the LR surface) outside.

Geodesic distance method
------------------------
The domain is the union of the zone-C faces of the transition mesh (exactly the zone C polygon,
because the borders are constraint edges). Distances to a border are solved as the eikonal
equation ``|∇d| = 1`` on that triangulation with the first-order *triangle (planar-wavefront)
update* of Kimmel & Sethian (1998): for a corner C of triangle ABC with known ``d_A``, ``d_B``
the candidate is the ``d_C`` that makes the linear interpolant have unit gradient, accepted
only if its characteristic enters C through the edge AB (causality); otherwise the edge
updates ``d_A + |AC|``, ``d_B + |BC|`` (Dijkstra) are used. The planar update is exact for
straight wavefronts (a straight border, and the first ring next to any border edge: it yields
the perpendicular distance to the edge), and first-order accurate where wavefronts bend
(around reflex corners of a concave collar, and concentric circles). Paths can never leave the
domain, because information only travels through zone-C triangles; so a U-shaped collar gets
the distance around the notch, not across it.

Why this and not plain Dijkstra: Dijkstra on mesh edges overestimates by up to ~5–8 % (zig-zag
paths); the triangle update removes most of that bias.

Order of evaluation: heap-ordered fast marching (Sethian 1996), compiled with numba (cached and
compiled ahead, see :mod:`collar.jit`). A vertex is *accepted* when it is the smallest of the
heap; then the two other corners of every face at it are updated from accepted values only (the
planar update where both other corners are accepted, the edge updates always), so each vertex is
accepted once and each face corner updated at most twice: O(N log N) with a small constant, one
pass per border. The edge updates are part of every update, so ``d(y) <= d(x) + |xy|`` along
every zone-C edge and the result never exceeds the Dijkstra distance (a true upper bound, the
length of a path inside the domain): no pre-pass and no clip are needed. Ties in the heap are
broken by vertex id, so the result is deterministic. Measured on the issue-7 bench collar
(873,556 HR collar vertices, 1.74 M zone-C faces), both in the same process on the shared 2-core
machine at load average 5–10: 0.8–1.1 s CPU (0.8–6.0 s wall) for both borders, d_n and z, where
the former banded sweep (vertices in <= 2000 bands ordered by a scipy Dijkstra pre-pass, each
band relaxed twice in numpy: up to 4000 numpy rounds per border) took 3.3–7.4 s CPU (3.4–27 s
wall); at 87,720 collar vertices 0.07–0.09 s against 0.25–0.32 s CPU. The two differ by at most
0.025 median edge lengths at 1 M (0.42 at one vertex of 100 k), mean 1e-7 m (bench/results.md, "Issue 7
note (branch `blend`)").

Stated tolerance (asserted by the unit tests)::

    |d − d_true| <= 0.01 · d_true + 0.5 · h

with ``h`` the longer of the longest zone-C edge at the vertex and the median zone-C edge length.
(The error is accumulated along the path, so a short edge at the vertex itself — a crossing of
the outer border with an LR edge, say — does not make it smaller; the former statement with the
local edge alone was exceeded there by both methods, by up to 1.44 times on random collars.)
``d_true`` is the exact distance to the *polygonal* border (the mesh edges; a circle differs by
the sagitta ``h²/(8r)``). Measured (with ``h_med`` the median zone-C edge length): annulus
(d_in = r − r_in, d_out = r_out − r) max error 0.26 h_med from the inner circle and 0.10 h_med
from the outer (0.42 and 0.16 of the bound); U-shaped collar against the exact visibility-graph
distance max 0.73 h_med, 0.82 of the bound, with a mean bias of +0.44 h_med from the small inner
square, whose corners act as point sources (first-order fast marching overestimates diverging
wavefronts); 14 random star-shaped collars (tests/unit/test_blend.py), at every vertex whose
straight path to the border stays in zone C, at most 0.79 of the bound, max 0.56 h_med. The
banded sweep gave the same annulus and U figures to two digits, and 0.92 of the bound, 0.68 h_med
on the random collars. Straight-line distance is wrong on the U by > 100 %. Errors shrink
linearly with h.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from collar.errors import InputError, TriangulationError
from collar.jit import njit
from collar.triangulate import TransitionMesh

Fraction = Callable[[float], None]


def _scaled(report: Fraction, start: float, share: float) -> Fraction:
    """``report`` for a sub-task that owns ``share`` of the work from ``start`` on."""
    return lambda f: report(start + share * f)

#: the paper's default weight function
DEFAULT_WEIGHT = "spline"


# ---------------------------------------------------------------------------------------
# weight functions
# ---------------------------------------------------------------------------------------
def weight(d_n: NDArray[np.float64] | float, kind: str = DEFAULT_WEIGHT) -> NDArray[np.float64]:
    """Weight λ = f(d_n) (paper eq. 3 and the alternatives of §3.3).

    Parameters
    ----------
    d_n : (N,) float64 or float
        Normalised distance in [0, 1] (0 outer border, 1 inner border); clipped to [0, 1].
    kind : str
        ``"spline"`` (eq. 3, C1: ``2d²`` for d <= 0.5, ``−2d² + 4d − 1`` above; f(0)=0, f(1)=1,
        f'(0)=f'(1)=0), ``"linear"`` (``d``) or ``"power:A"`` (``d**A``, A > 0).

    Returns
    -------
    (N,) float64
        λ in [0, 1].

    Raises
    ------
    InputError
        Unknown kind or a bad exponent.
    """
    d = np.clip(np.asarray(d_n, dtype=np.float64), 0.0, 1.0)
    k = kind.strip().lower()
    if k == "spline":
        return np.where(d <= 0.5, 2.0 * d * d, -2.0 * d * d + 4.0 * d - 1.0)
    if k == "linear":
        return d.copy()
    if k.startswith("power:") or k.startswith("power="):
        try:
            a = float(k[6:])
        except ValueError:
            raise InputError(f"weight {kind!r}: the exponent after 'power:' must be a number") from None
        if not (np.isfinite(a) and a > 0):
            raise InputError(f"weight {kind!r}: the exponent must be > 0")
        return d**a
    raise InputError(
        f"unknown weight function {kind!r}",
        hint="use 'spline' (default, eq. 3), 'linear' or 'power:A' with A > 0",
    )


# ---------------------------------------------------------------------------------------
# geodesic distances
# ---------------------------------------------------------------------------------------
#: accepted vertices per kernel call: the kernel returns this often so progress can move
#: (about 25 reports per border at any size)
PROGRESS_STEPS = 25

_FAR, _TRIAL, _ACCEPTED = 0, 1, 2


@njit(cache=True, inline="always")
def _before(ka, a, kb, b):
    """Heap order: smaller distance first, ties by vertex id (a total order: deterministic)."""
    return ka < kb or (ka == kb and a < b)


@njit(cache=True)
def _sift_up(heap, key, pos, i):
    """Move heap slot i up to its place (its key just decreased)."""
    x, kx = heap[i], key[i]
    while i > 0:
        p = (i - 1) >> 1
        if not _before(kx, x, key[p], heap[p]):
            break
        heap[i], key[i] = heap[p], key[p]
        pos[heap[i]] = i
        i = p
    heap[i], key[i] = x, kx
    pos[x] = i


@njit(cache=True)
def _pop(heap, key, pos, hsize):
    """Remove and return the heap's smallest vertex."""
    top = heap[0]
    pos[top] = -1
    n = hsize[0] - 1
    hsize[0] = n
    if n == 0:
        return top
    x, kx = heap[n], key[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and _before(key[c + 1], heap[c + 1], key[c], heap[c]):
            c += 1
        if not _before(key[c], heap[c], kx, x):
            break
        heap[i], key[i] = heap[c], key[c]
        pos[heap[i]] = i
        i = c
    heap[i], key[i] = x, kx
    pos[x] = i
    return top


@njit(cache=True)
def _corner_update(xy, d, state, c, a, b):
    """Candidate for d_c from the corner (c; a, b) of one face, from *accepted* values only.

    The edge updates ``d_a + |ac|``, ``d_b + |bc|`` (Dijkstra), and the planar-wavefront update
    where both a and b are accepted and its characteristic enters c through the edge ab
    (causality; see :func:`geodesic_distances`)."""
    inf = np.inf
    da = d[a] if state[a] == _ACCEPTED else inf
    db = d[b] if state[b] == _ACCEPTED else inf
    ax, ay = xy[a, 0] - xy[c, 0], xy[a, 1] - xy[c, 1]
    bx, by = xy[b, 0] - xy[c, 0], xy[b, 1] - xy[c, 1]
    aa = ax * ax + ay * ay
    bb = bx * bx + by * by
    cand = min(da + math.sqrt(aa), db + math.sqrt(bb))
    if da == inf or db == inf:
        return cand
    ab = ax * bx + ay * by
    det = aa * bb - ab * ab
    if not det > 1e-12 * aa * bb:  # degenerate corner: no planar update
        return cand
    u, v, w = bb / det, aa / det, ab / det
    A2 = u + v - 2.0 * w
    B2 = (u - w) * da + (v - w) * db
    C2 = u * da * da + v * db * db - 2.0 * w * da * db - 1.0
    disc = B2 * B2 - A2 * C2
    if not (disc >= 0.0 and A2 > 0.0):
        return cand
    t = (B2 + math.sqrt(disc)) / A2
    ua, ub = t - da, t - db
    if ua >= 0.0 and ub >= 0.0 and u * ua - w * ub >= 0.0 and v * ub - w * ua >= 0.0:
        return min(cand, t)
    return cand


@njit(cache=True)
def _march(xy, ring_ptr, ring, d, state, heap, key, pos, hsize, budget):
    """Fast marching: accept up to ``budget`` vertices in heap order; returns how many.

    ``ring[ring_ptr[x]:ring_ptr[x + 1]]`` are the (next, previous) vertices of x in each face at x
    (CCW); when x is accepted, both are updated from that face. ``heap``/``key``: a binary
    min-heap of the trial vertices and their distances, ``pos`` each vertex's slot (-1: none).
    Resumable: all state lives in the arrays."""
    done = 0
    while hsize[0] > 0 and done < budget:
        x = _pop(heap, key, pos, hsize)
        state[x] = _ACCEPTED
        done += 1
        for k in range(ring_ptr[x], ring_ptr[x + 1]):
            y, z = ring[k, 0], ring[k, 1]  # the face is (x, y, z), CCW
            for s in range(2):
                c, a, b = (y, z, x) if s == 0 else (z, x, y)  # corner (c; a, b), CCW
                if state[c] == _ACCEPTED:
                    continue
                t = _corner_update(xy, d, state, c, a, b)
                if t < d[c]:
                    d[c] = t
                    if state[c] == _FAR:
                        state[c] = _TRIAL
                        i = hsize[0]
                        hsize[0] = i + 1
                        heap[i] = c
                    else:
                        i = pos[c]
                    key[i] = t
                    _sift_up(heap, key, pos, i)
    return done


@njit(cache=True)
def _face_rings(faces, ring_ptr):
    """For each corner of each face, (next, previous) vertex, grouped by the corner's vertex in
    face order (a counting sort, O(F)): the marching reads one contiguous run per vertex."""
    ring = np.empty((3 * len(faces), 2), np.int32)
    nxt = ring_ptr[:-1].copy()
    for f in range(len(faces)):
        for j in range(3):
            v = faces[f, j]
            ring[nxt[v], 0] = faces[f, (j + 1) % 3]
            ring[nxt[v], 1] = faces[f, (j + 2) % 3]
            nxt[v] += 1
    return ring


@dataclass(frozen=True)
class _Domain:
    """The zone-C triangulation as the marching kernel reads it (all C-contiguous)."""

    xy: NDArray[np.float64]  # (N, 2) local frame
    ring_ptr: NDArray[np.int64]  # (N+1,)
    ring: NDArray[np.int32]  # (3F, 2) (next, previous) per face corner, grouped by vertex

    @classmethod
    def of(cls, xy: np.ndarray, faces: np.ndarray, n: int) -> _Domain:
        f32 = np.ascontiguousarray(faces, dtype=np.int32)  # n < 2**31; half the memory traffic
        ring_ptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(f32.ravel(), minlength=n), out=ring_ptr[1:])
        return cls(np.ascontiguousarray(xy, dtype=np.float64), ring_ptr, _face_rings(f32, ring_ptr))


def _eikonal(dom: _Domain, src: np.ndarray, total: int, progress: Fraction | None = None) -> np.ndarray:
    """Distance (N,) from the vertices ``src`` through the domain's faces (inf if unreachable).

    ``progress`` gets the fraction of the ``total`` (zone-C) vertices accepted so far."""
    n = len(dom.ring_ptr) - 1
    d = np.full(n, np.inf)
    state = np.zeros(n, np.int8)
    heap = np.empty(n, np.int32)
    key = np.zeros(n)  # the sources' keys: 0
    pos = np.full(n, -1, np.int32)
    hsize = np.zeros(1, np.int64)
    d[src] = 0.0
    state[src] = _TRIAL
    heap[: len(src)] = np.sort(src)  # equal keys sorted by id: already a valid heap
    pos[heap[: len(src)]] = np.arange(len(src), dtype=np.int32)
    hsize[0] = len(src)
    budget, done = max(1, -(-total // PROGRESS_STEPS)), 0
    while hsize[0] > 0:
        done += int(_march(dom.xy, dom.ring_ptr, dom.ring, d, state, heap, key, pos, hsize, budget))
        if progress is not None:
            progress(min(1.0, done / max(total, 1)))
    return d


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the marching kernel with a run's argument types
    (``python -m collar.jit`` calls it, so a first run pays no compile)."""
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    dom = _Domain.of(xy, np.array([[0, 1, 2], [1, 3, 2]], dtype=np.int64), 4)
    _eikonal(dom, np.array([0, 1], dtype=np.int64), 4, progress=lambda f: None)


def geodesic_distances(mesh: TransitionMesh, progress: Fraction | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Geodesic distances inside zone C to the inner borders and to the outer border.

    Parameters
    ----------
    mesh : TransitionMesh
        Step-2 output; its zone-C faces (``face_in_zone_c``) are the domain.

    Returns
    -------
    d_in, d_out : (N,) float64
        Shortest-path length inside zone C to any inner-border vertex/edge, resp. to the
        outer border. Exactly 0 on the respective border. Outside zone C (``in_zone_c``
        False): ``d_out = 0`` and ``d_in = NaN``. Accuracy: see the module docstring
        (``|d − d_true| <= 1 % · d_true + 0.5 h``).

    Raises
    ------
    TriangulationError
        A zone-C vertex cannot be reached from a border (disconnected zone C).
    """
    n = mesh.n_vertices
    xy = mesh.xyz[:, :2] - mesh.centre  # local frame: full precision in the differences
    faces = mesh.faces[mesh.face_in_zone_c]
    zc = np.zeros(n, bool)
    zc[faces.ravel()] = True
    dom = _Domain.of(xy, faces, n)
    total = int(zc.sum())
    res = []
    report = progress or (lambda f: None)
    for k, src_mask in enumerate((mesh.on_inner_border, mesh.on_outer_border)):
        src = np.flatnonzero(src_mask & zc)
        if len(src) == 0:
            raise TriangulationError("a border has no vertex on the zone-C triangles")
        res.append(_eikonal(dom, src, total, progress=_scaled(report, k / 2, 0.5)))
    d_in, d_out = res
    unreached = zc & ~(np.isfinite(d_in) & np.isfinite(d_out))
    if unreached.any():
        raise TriangulationError(f"{int(unreached.sum())} zone-C vertices are not connected to both borders")
    outside = ~zc
    d_in[outside] = np.nan
    d_out[outside] = 0.0
    return d_in, d_out


def normalised_distance(d_in: NDArray[np.float64], d_out: NDArray[np.float64],
                        in_zone_c: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """``d_n = d_out / (d_out + d_in)`` (eq. 4), (N,) float64.

    Exactly 1 where ``d_in == 0`` (inner border), exactly 0 where ``d_out == 0`` (outer border)
    and wherever ``in_zone_c`` is False.
    """
    d_in = np.asarray(d_in, np.float64)
    d_out = np.asarray(d_out, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        dn = d_out / (d_out + d_in)
    dn = np.where(d_in == 0, 1.0, dn)
    dn = np.where(d_out == 0, 0.0, dn)
    if in_zone_c is not None:
        dn = np.where(in_zone_c, dn, 0.0)
    return np.clip(np.nan_to_num(dn, nan=0.0), 0.0, 1.0)


@dataclass
class BlendResult:
    """Per-vertex results of step 3, all (N,) float64.

    ``d_in`` (NaN outside zone C), ``d_out`` (0 outside), ``d_n`` (eq. 4), ``lam`` (λ = f(d_n)),
    ``z`` (blended height), ``weight_kind``.
    """

    d_in: NDArray[np.float64]
    d_out: NDArray[np.float64]
    d_n: NDArray[np.float64]
    lam: NDArray[np.float64]
    z: NDArray[np.float64]
    weight_kind: str = DEFAULT_WEIGHT


def blend(mesh: TransitionMesh, weight_kind: str = DEFAULT_WEIGHT, progress: Fraction | None = None) -> BlendResult:
    """Blend the heights of the transition mesh (step 3).

    Parameters
    ----------
    mesh : TransitionMesh
        Step-2 output (``z_low``, ``z_high``, border flags, zone-C faces).
    weight_kind : str
        See :func:`weight`.
    progress : callable, optional
        Gets the fraction of the geodesic distance work done (two marching passes, one per border).

    Returns
    -------
    BlendResult
        ``z = (1 − λ)·z_low + λ·z_high`` in zone C (algebraically eq. 1, ``z_low + λΔz``, but
        exact at both ends: λ = 1 gives ``z_high`` bit for bit, λ = 0 gives ``z_low``),
        ``z = z_low`` outside zone C. Inner-border HR vertices keep their HR z, outer-border
        vertices get the LR z.
    """
    lam_check = weight(np.array([0.0, 1.0]), weight_kind)  # validate kind before the heavy part
    del lam_check
    d_in, d_out = geodesic_distances(mesh, progress)
    dn = normalised_distance(d_in, d_out, mesh.in_zone_c)
    lam = weight(dn, weight_kind)
    zc = mesh.in_zone_c & ~mesh.on_outer_border
    zh = mesh.z_high
    if np.isnan(zh[zc & (lam > 0)]).any():
        raise InputError("a zone-C vertex has no z_high", hint="step 1 must project HR heights onto every zone-C vertex")
    with np.errstate(invalid="ignore"):
        zb = (1.0 - lam) * mesh.z_low + lam * np.where(np.isnan(zh), 0.0, zh)
    z = np.where(zc & (lam > 0), zb, mesh.z_low)
    z = np.where(mesh.on_inner_border, mesh.z_high, z)  # HR border vertices: exact HR z
    z = np.where(mesh.on_outer_border, mesh.z_low, z)
    return BlendResult(d_in=d_in, d_out=d_out, d_n=dn, lam=lam, z=z, weight_kind=weight_kind)
