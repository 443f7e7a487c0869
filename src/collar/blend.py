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
paths); the triangle update removes most of that bias. Why not a heap-ordered fast marching
loop: that is a Python loop over vertices (too slow at 1 M). Instead the vertices are processed
in *bands* of width ``max(h_med/2, d_max/2000)`` ordered by a Dijkstra pre-pass
(``scipy.sparse.csgraph.dijkstra``, C speed); each band is vectorised and relaxed twice
(Gauss–Seidel inside the band), so a sweep costs a bounded number (<= 4000) of numpy rounds plus
O(N) work. (A second sweep ordered by the first result was measured to change nothing and is
off by default.) The result is finally clipped by the Dijkstra distance, which is a true upper
bound (the length of a path inside the domain).

Stated tolerance (asserted by the unit tests), with ``h`` the longest edge of the zone-C
triangles at the vertex::

    |d − d_true| <= 0.01 · d_true + 0.5 · h

``d_true`` is the exact distance to the *polygonal* border (the mesh edges; a circle differs by
the sagitta ``h²/(8r)``). Measured: annulus (d_in = r − r_in, d_out = r_out − r) max error 0.36 h
(from the inner circle) and 0.11 h (from the outer); U-shaped collar against the exact
visibility-graph distance max 0.66 h, i.e. 0.78 of the bound, with a mean bias of +0.28 h from the
small inner square, whose corners act as point sources (first-order fast marching overestimates
diverging wavefronts). Straight-line distance is wrong there by > 100 %. Errors shrink linearly
with h.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from collar.errors import InputError, TriangulationError
from collar.triangulate import TransitionMesh

Fraction = Callable[[float], None]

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
class _Corners:
    """Corner records (c; a, b) of the domain faces with the geometry of the planar update.

    For corner C of face (C, A, B) with ``a = A − C``, ``b = B − C``, ``det = |a|²|b|² − (a·b)²``
    and ``u = |b|²/det``, ``v = |a|²/det``, ``w = a·b/det``, the unit-gradient condition on the
    linear interpolant of ``(d_A, d_B, t)`` is ``A2 t² − 2 B2 t + C2 = 0`` with
    ``A2 = u + v − 2w``, ``B2 = (u − w) d_A + (v − w) d_B``, ``C2 = u d_A² + v d_B² − 2w d_A d_B − 1``.
    Computed once per face (shared gathers), then permuted into band order per sweep, so
    relaxing a band is pure slicing.
    """

    __slots__ = ("c", "a", "b", "la", "lb", "u", "v", "w")
    _FIELDS = ("c", "a", "b", "la", "lb", "u", "v", "w")
    c: NDArray[np.int32]  # (3F,) the corner's vertex
    a: NDArray[np.int32]  # (3F,) the next vertex of its face
    b: NDArray[np.int32]  # (3F,) the one after
    la: NDArray[np.float64]  # (3F,) |a|
    lb: NDArray[np.float64]  # (3F,) |b|
    u: NDArray[np.float64]  # (3F,) |b|²/det
    v: NDArray[np.float64]  # (3F,) |a|²/det
    w: NDArray[np.float64]  # (3F,) a·b/det

    @classmethod
    def from_faces(cls, xy: np.ndarray, faces: np.ndarray) -> _Corners:
        r = object.__new__(cls)
        p = [xy[faces[:, k]] for k in range(3)]  # (F, 2) each
        e = [p[(k + 1) % 3] - p[k] for k in range(3)]  # e[k]: from vertex k to k+1
        L2 = [np.einsum("ij,ij->i", ek, ek) for ek in e]
        # corner k: a = e[k] (to k+1), b = -e[k-1] (to k+2 == k-1)
        aa = np.stack([L2[0], L2[1], L2[2]], axis=1).ravel()
        bb = np.stack([L2[2], L2[0], L2[1]], axis=1).ravel()
        ab = -np.stack([np.einsum("ij,ij->i", e[k], e[k - 1]) for k in range(3)], axis=1).ravel()
        det = aa * bb - ab * ab
        bad = ~(det > 1e-12 * aa * bb)  # degenerate corner: planar update impossible
        inv = np.where(bad, np.nan, 1.0 / np.where(bad, 1.0, det))
        f32 = faces.astype(np.int32)  # half the memory traffic of the gathers (n < 2**31)
        r.c = f32.ravel()
        r.a = f32[:, [1, 2, 0]].ravel()
        r.b = f32[:, [2, 0, 1]].ravel()
        r.la, r.lb = np.sqrt(aa), np.sqrt(bb)
        r.u, r.v, r.w = bb * inv, aa * inv, ab * inv
        return r

    def take(self, order: np.ndarray) -> _Corners:
        r = object.__new__(_Corners)
        for k in self._FIELDS:
            setattr(r, k, getattr(self, k)[order])
        return r

    def graph(self, n: int):
        """Half-edge graph (CSR): corner c -> a is the half-edge c->a of its face; interior edges
        appear once per direction, so it is used as an undirected graph without a costly unique."""
        return csr_matrix((self.la, (self.c, self.a)), shape=(n, n))


def _band_update(r: _Corners, s: int, e: int, d: np.ndarray) -> None:
    """Relax corners s:e of r in place on d (planar update + edge updates)."""
    da, db = d[r.a[s:e]], d[r.b[s:e]]
    cand = np.minimum(da + r.la[s:e], db + r.lb[s:e])  # Dijkstra edge updates (inf-safe)
    u, v, w = r.u[s:e], r.v[s:e], r.w[s:e]
    with np.errstate(invalid="ignore"):
        A2 = u + v - 2.0 * w
        B2 = (u - w) * da + (v - w) * db
        C2 = u * da * da + v * db * db - 2.0 * w * da * db - 1.0
        t = (B2 + np.sqrt(B2 * B2 - A2 * C2)) / A2  # NaN where no real root / inf input
        ua, ub = t - da, t - db
        # causality: the characteristic through C enters through the edge AB
        ok = (u * ua - w * ub >= 0) & (v * ub - w * ua >= 0) & (ua >= 0) & (ub >= 0)
    np.minimum.at(d, r.c[s:e], np.where(ok, np.minimum(cand, t), cand))


def _sweep(corners: _Corners, key: np.ndarray, delta: float, src: np.ndarray,
           n: int, inner_passes: int = 2, progress: Fraction | None = None) -> np.ndarray:
    """One banded Gauss–Seidel sweep: corners ordered by key[c] in bands of width delta.

    ``progress`` gets the fraction of corners swept, every 5 % (the bands are the unit of work)."""
    band = np.minimum(np.floor(key[corners.c] / delta), 32000).astype(np.int16)
    order = np.argsort(band, kind="stable")  # int16 + stable: radix sort, O(n)
    r = corners.take(order)
    band = band[order]
    cuts = np.flatnonzero(band[1:] != band[:-1]) + 1
    d = np.full(n, np.inf)
    d[src] = 0.0
    total, next_report = max(len(band), 1), 0.05
    for s, e in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(band)].tolist()):
        for _ in range(inner_passes):
            _band_update(r, s, e, d)
        if progress is not None and (e / total >= next_report or e == total):
            progress(e / total)
            next_report = e / total + 0.05
    return d


#: upper bound on the number of bands of one sweep (bounds the Python-level loop)
MAX_BANDS = 2000


def _eikonal(corners: _Corners, g, h: float, src: np.ndarray, n: int, sweeps: int = 1,
             progress: Fraction | None = None) -> np.ndarray:
    """Distance (n,) from the vertices ``src`` through ``faces`` (inf if unreachable).

    ``progress``: the Dijkstra start counts as the first 20 % (measured share at 1M vertices)."""
    report = progress or (lambda f: None)
    dg = dijkstra(g, directed=False, indices=src, min_only=True)
    report(0.2)
    dmax = float(np.max(np.where(np.isfinite(dg), dg, 0.0)))
    delta = max(0.5 * h, dmax / MAX_BANDS, 1e-12)
    best = dg
    for i in range(sweeps):
        key = np.where(np.isfinite(best), best, dmax + 2 * delta)  # unreachable: last band
        best = np.minimum(best, _sweep(corners, key, delta, src, n,
                                       progress=lambda f, i=i: report(0.2 + 0.8 * (i + f) / sweeps)))
    return best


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
    corners = _Corners.from_faces(xy, faces)
    g = corners.graph(n)
    h = float(np.median(g.data)) if g.nnz else 1.0
    res = []
    report = progress or (lambda f: None)
    for k, src_mask in enumerate((mesh.on_inner_border, mesh.on_outer_border)):
        src = np.flatnonzero(src_mask & zc)
        if len(src) == 0:
            raise TriangulationError("a border has no vertex on the zone-C triangles")
        d = _eikonal(corners, g, h, src, n, progress=lambda f, k=k: report((k + f) / 2))
        d[src] = 0.0
        res.append(d)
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
        Gets the fraction of the geodesic distance work done (two sweeps, one per border).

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
