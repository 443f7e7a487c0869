"""The pre-issue-7 geodesic solver of step 3, kept as a test oracle for :mod:`collar.blend`.

A banded Gauss–Seidel sweep: the same first-order triangle (planar-wavefront, causality-checked)
update and the same Dijkstra edge updates as the fast marching of :mod:`collar.blend`, but the
vertices are processed in bands of width ``max(h_med/2, d_max/2000)`` ordered by a scipy Dijkstra
pre-pass, each band vectorised in numpy and relaxed twice, the result clipped by the Dijkstra
distance. It is independent code reaching the same answer by another order of evaluation, so
the two agreeing within the stated tolerance on random collars is a check of the new kernel.
(It is slow: up to 4000 numpy rounds per border; 10-15 s at 1 M vertices.)
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from collar.triangulate import TransitionMesh

#: upper bound on the number of bands of one sweep
MAX_BANDS = 2000


def _corner_geometry(xy: np.ndarray, faces: np.ndarray) -> dict[str, np.ndarray]:
    """Per corner (c; a, b) of every face: |a|, |b| and u, v, w of the planar update."""
    p = [xy[faces[:, k]] for k in range(3)]
    e = [p[(k + 1) % 3] - p[k] for k in range(3)]
    L2 = [np.einsum("ij,ij->i", ek, ek) for ek in e]
    aa = np.stack([L2[0], L2[1], L2[2]], axis=1).ravel()
    bb = np.stack([L2[2], L2[0], L2[1]], axis=1).ravel()
    ab = -np.stack([np.einsum("ij,ij->i", e[k], e[k - 1]) for k in range(3)], axis=1).ravel()
    det = aa * bb - ab * ab
    bad = ~(det > 1e-12 * aa * bb)
    inv = np.where(bad, np.nan, 1.0 / np.where(bad, 1.0, det))
    return {"c": faces.ravel(), "a": faces[:, [1, 2, 0]].ravel(), "b": faces[:, [2, 0, 1]].ravel(),
            "la": np.sqrt(aa), "lb": np.sqrt(bb), "u": bb * inv, "v": aa * inv, "w": ab * inv}


def _band_update(r: dict[str, np.ndarray], s: int, e: int, d: np.ndarray) -> None:
    da, db = d[r["a"][s:e]], d[r["b"][s:e]]
    cand = np.minimum(da + r["la"][s:e], db + r["lb"][s:e])
    u, v, w = r["u"][s:e], r["v"][s:e], r["w"][s:e]
    with np.errstate(invalid="ignore"):
        A2 = u + v - 2.0 * w
        B2 = (u - w) * da + (v - w) * db
        C2 = u * da * da + v * db * db - 2.0 * w * da * db - 1.0
        t = (B2 + np.sqrt(B2 * B2 - A2 * C2)) / A2
        ua, ub = t - da, t - db
        ok = (u * ua - w * ub >= 0) & (v * ub - w * ua >= 0) & (ua >= 0) & (ub >= 0)
    np.minimum.at(d, r["c"][s:e], np.where(ok, np.minimum(cand, t), cand))


def _eikonal(r: dict[str, np.ndarray], g: csr_matrix, h: float, src: np.ndarray, n: int) -> np.ndarray:
    dg = dijkstra(g, directed=False, indices=src, min_only=True)
    dmax = float(np.max(np.where(np.isfinite(dg), dg, 0.0)))
    delta = max(0.5 * h, dmax / MAX_BANDS, 1e-12)
    key = np.where(np.isfinite(dg), dg, dmax + 2 * delta)
    band = np.minimum(np.floor(key[r["c"]] / delta), 32000).astype(np.int16)
    order = np.argsort(band, kind="stable")
    rr = {k: v[order] for k, v in r.items()}
    band = band[order]
    cuts = np.flatnonzero(band[1:] != band[:-1]) + 1
    d = np.full(n, np.inf)
    d[src] = 0.0
    for s, e in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(band)].tolist()):
        for _ in range(2):
            _band_update(rr, s, e, d)
    return np.minimum(dg, d)


def banded_distances(mesh: TransitionMesh) -> tuple[np.ndarray, np.ndarray]:
    """(d_in, d_out) (N,) as the pre-issue-7 :func:`collar.blend.geodesic_distances` computed
    them (inf where unreachable; no NaN/0 convention outside zone C)."""
    n = mesh.n_vertices
    xy = mesh.xyz[:, :2] - mesh.centre
    faces = mesh.faces[mesh.face_in_zone_c]
    r = _corner_geometry(xy, faces)
    g = csr_matrix((r["la"], (r["c"], r["a"])), shape=(n, n))
    h = float(np.median(g.data)) if g.nnz else 1.0
    zc = np.zeros(n, bool)
    zc[faces.ravel()] = True
    out = []
    for mask in (mesh.on_inner_border, mesh.on_outer_border):
        src = np.flatnonzero(mask & zc)
        d = _eikonal(r, g, h, src, n)
        d[src] = 0.0
        out.append(d)
    return out[0], out[1]


def dijkstra_distances(mesh: TransitionMesh) -> tuple[np.ndarray, np.ndarray]:
    """(d_in, d_out) along zone-C mesh edges: the length of a path inside the domain, a true
    upper bound of the geodesic distance."""
    n = mesh.n_vertices
    xy = mesh.xyz[:, :2] - mesh.centre
    f = mesh.faces[mesh.face_in_zone_c]
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = csr_matrix((np.hypot(*(xy[a] - xy[b]).T), (a, b)), shape=(n, n))
    zc = np.zeros(n, bool)
    zc[f.ravel()] = True
    d_in, d_out = (dijkstra(g, directed=False, indices=np.flatnonzero(m & zc), min_only=True)
                   for m in (mesh.on_inner_border, mesh.on_outer_border))
    return d_in, d_out
