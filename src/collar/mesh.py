"""Triangle meshes as arrays: the data contract between the steps.

A :class:`TriMesh` holds

- ``vertices`` : (n, 3) float64, original coordinates (never shifted or rounded)
- ``faces`` : (m, 3) int64, indices into ``vertices``, counter-clockwise seen from above
  where the surface is 2.5D
- ``vertex_data`` : dict of name -> (n,) or (n, k) arrays (colour, z_low, d_n, ...)
- ``face_data`` : dict of name -> (m,) or (m, k) arrays (part, colour, ...)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from collar.errors import MeshError

# Where a transition-surface vertex comes from (the ``origin`` column of model.transition_points;
# its CHECK constraint and comment in migrations/0003 list the same codes, tests/db/test_schema.py
# holds the two together).
ORIGIN_HR: int = 0  #: an HR collar vertex (``source_vertex_id`` is its HR vertex id)
ORIGIN_LR: int = 1  #: an LR vertex of zone C (``source_vertex_id`` is its LR vertex id)
ORIGIN_CROSSING: int = 2  #: a crossing of an LR edge with the outer border (no source vertex)

#: Largest coordinate magnitude accepted (m). Beyond any Earth CRS (ECEF ~6.4e6, Web Mercator
#: ~2e7); a float64 there still resolves 2 µm. Coordinates scaled by 1e300 made ST_Area Infinity.
MAX_ABS_COORDINATE: float = 1e10

log = logging.getLogger(__name__)


@dataclass
class TriMesh:
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    vertex_data: dict[str, np.ndarray] = field(default_factory=dict)
    face_data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def validate(self) -> TriMesh:
        """Check shapes, finiteness and index range; raise :class:`MeshError` otherwise."""
        validate_arrays(self.vertices, self.faces)
        for name, arr in self.vertex_data.items():
            if len(arr) != self.n_vertices:
                raise MeshError(f"vertex property {name!r} has {len(arr)} rows for {self.n_vertices} vertices")
        for name, arr in self.face_data.items():
            if len(arr) != self.n_faces:
                raise MeshError(f"face property {name!r} has {len(arr)} rows for {self.n_faces} faces")
        return self


def validate_arrays(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Raise :class:`MeshError` unless vertices are (n, 3) finite and faces (m, 3) in range."""
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"vertices must be (n, 3), got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"faces must be (m, 3) triangles, got shape {faces.shape}")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {first})",
            hint="remove or fix those vertices before loading",
        )
    big = (np.abs(vertices) > MAX_ABS_COORDINATE).any(axis=1)
    if big.any():
        first = int(np.flatnonzero(big)[0])
        raise MeshError(
            f"{int(big.sum())} vertices have coordinates beyond ±{MAX_ABS_COORDINATE:.0e} (first: vertex {first}, "
            f"{vertices[first].tolist()})",
            hint="the coordinates are not metres of a projected or local CRS; check the export's units and scale",
        )
    if faces.size:
        lo, hi = int(faces.min()), int(faces.max())
        if lo < 0 or hi >= len(vertices):
            nbad = int(((faces < 0) | (faces >= len(vertices))).any(axis=1).sum())
            raise MeshError(
                f"{nbad} faces reference vertex indices outside 0..{len(vertices) - 1} (seen {lo}..{hi})",
                hint="the face list does not match the vertex list; re-export the mesh",
            )


def degenerate_faces(faces: np.ndarray) -> np.ndarray:
    """Boolean mask (m,) of faces that repeat a vertex index."""
    return (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])


def signed_area_2d(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Plan-view signed area (m,) float64; positive for counter-clockwise faces."""
    a = vertices[faces[:, 0], :2]
    b = vertices[faces[:, 1], :2]
    c = vertices[faces[:, 2], :2]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def edges_of(faces: np.ndarray) -> np.ndarray:
    """Directed half-edges (3m, 2) int64 in face order: (a,b), (b,c), (c,a) for every face."""
    return np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """Directed edges (k, 2) used by exactly one face, oriented as in that face."""
    he = edges_of(faces)
    key = np.sort(he, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return he[counts[inverse.ravel()] == 1]


#: the kinds of :func:`mesh_problem_sites`, in report order; the same names are the ``kind``
#: values of ``hr_model.mesh_problems`` (migrations/0020) minus the plural
PROBLEM_KINDS: tuple[str, ...] = ("duplicate_vertices", "unreferenced_vertices", "non_manifold_edges",
                                  "faces_against_majority")


@dataclass(frozen=True)
class ProblemSites:
    """Where the defects of :func:`mesh_problem_sites` are, by element id.

    ``duplicate_vertices`` (k, 2): a vertex and another at the same x, y, z (both used by faces);
    ``unreferenced_vertices`` (k,); ``non_manifold_edges`` (k, 2) vertex pairs;
    ``faces_against_majority`` (k,) face ids."""

    duplicate_vertices: NDArray[np.int64]
    unreferenced_vertices: NDArray[np.int64]
    non_manifold_edges: NDArray[np.int64]
    faces_against_majority: NDArray[np.int64]

    def counts(self) -> dict[str, int]:
        return {k: int(len(getattr(self, k))) for k in PROBLEM_KINDS}


def mesh_problem_sites(mesh: TriMesh) -> ProblemSites:
    """The defects that do not stop a load but can break a collar built on them, located:
    duplicate vertices (two vertices faces use at the same x, y, z: a seam), unreferenced vertices, non-manifold edges (shared by
    more than two faces), and faces facing against the majority in plan (folds, or overlapping
    layers where the surface should be 2.5D). Sorts only, no set operations on rows: 4.6 s at
    1M vertices / 2M faces measured on the shared machine at load average 11 on 2 cores (16.5 s
    with np.unique on rows), so a fraction of a load's time; locating them as well costs nothing
    more (0.66 s against 0.95 s for the counts alone at load average 3). The ids let a build refuse
    the problems that lie in its collar and accept those elsewhere (hr_model.mesh_problems)."""
    v, f = mesh.vertices, mesh.faces
    none1, none2 = np.empty(0, np.int64), np.empty((0, 2), np.int64)
    dup, unref, fins, against = none2, none1, none2, none1
    used = np.bincount(f.ravel(), minlength=len(v)) > 0 if len(f) else np.ones(len(v), dtype=bool)
    if len(v) > 1:  # among the vertices faces use: an unused copy is an unreferenced vertex
        dup = _same_position_pairs(v, np.flatnonzero(used))
    if len(f):
        unref = np.flatnonzero(~used).astype(np.int64)
        nxt = f[:, [1, 2, 0]]
        n = np.int64(len(v))
        key = np.sort((np.minimum(f, nxt) * n + np.maximum(f, nxt)).ravel())
        if len(key) > 2:
            third = key[2:] == key[:-2]  # an edge seen three or more times, counted once
            first = third & np.concatenate(([True], key[1:-2] != key[:-3]))
            k = key[2:][first]
            fins = np.column_stack([k // n, k % n]).astype(np.int64)
        area = signed_area_2d(v, f)
        ccw, cw = int((area > 0).sum()), int((area < 0).sum())
        against = np.flatnonzero(area < 0 if ccw >= cw else area > 0).astype(np.int64)
    return ProblemSites(dup, unref, fins, against)


def _same_position_pairs(v: np.ndarray, ids: np.ndarray) -> NDArray[np.int64]:
    """Pairs (later, earlier) of consecutive vertices among ``ids`` at the same x, y, z, in x, y, z
    order: what a stable lexsort of the rows gives (1.8–2.5 s at 1 M vertices under load), from one
    sort of a 64-bit mix of the coordinates' bits instead. Only the runs of equal mix (the
    duplicates, and in theory a collision) are lexsorted and compared exactly."""
    rows = v[ids] + 0.0  # -0.0 -> 0.0: equal positions, equal bits
    bits = rows.view(np.uint64)
    mix = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)
    mix ^= bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)
    mix ^= bits[:, 2] * np.uint64(0x165667B19E3779F9)
    order = np.argsort(mix, kind="stable")
    m = mix[order]
    tie = m[1:] == m[:-1]
    if not tie.any():
        return np.empty((0, 2), np.int64)
    in_run = np.zeros(len(order), bool)
    in_run[1:] |= tie
    in_run[:-1] |= tie
    cand = ids[np.sort(order[in_run])]  # in index order, so the lexsort below is stable by id
    c = v[cand]
    cand = cand[np.lexsort((c[:, 2], c[:, 1], c[:, 0]))]
    s = v[cand]
    same = (s[1:] == s[:-1]).all(axis=1)
    return np.column_stack([cand[1:][same], cand[:-1][same]]).astype(np.int64)


def mesh_problems(mesh: TriMesh) -> dict[str, int]:
    """Counts of :func:`mesh_problem_sites`."""
    return mesh_problem_sites(mesh).counts()


def log_mesh_problems(label: str, sites: ProblemSites) -> dict[str, int]:
    """Log the counts of ``sites`` (one warning line when any is non-zero)."""
    found = sites.counts()
    if any(found.values()):
        text = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in found.items() if n)
        log.warning("%s: %s (loaded as is)", label, text)
    return found


def report_mesh_problems(label: str, mesh: TriMesh) -> dict[str, int]:
    """Log the counts of :func:`mesh_problems` (one warning line when any is non-zero)."""
    return log_mesh_problems(label, mesh_problem_sites(mesh))


def merge_duplicate_vertices(mesh: TriMesh) -> tuple[TriMesh, int]:
    """Point every face at the first of each group of vertices with the same x, y, z; returns the
    mesh and the number of vertices no face uses any more. The vertices themselves stay (a
    vertex_id is its PLY index, and borders or other tables may name them): the merged copies
    become unreferenced vertices, which a build accepts (sql/mesh_problems.sql says why). Exact
    equality only, like :func:`mesh_problem_sites`: a tolerance would move the scan's geometry."""
    v, f = mesh.vertices, mesh.faces
    if len(v) < 2:
        return mesh, 0
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    s = v[order]
    new_group = np.concatenate(([True], ~(s[1:] == s[:-1]).all(axis=1)))
    group = np.cumsum(new_group) - 1
    first = np.full(int(group[-1]) + 1, len(v), dtype=np.int64)
    np.minimum.at(first, group, order)
    target = np.empty(len(v), dtype=np.int64)
    target[order] = first[group]
    merged = int((target != np.arange(len(v))).sum())
    if not merged:
        return mesh, 0
    return TriMesh(v, target[f], dict(mesh.vertex_data), dict(mesh.face_data)), merged
