"""The integrated model: zone B + transition surface + HR object as one indexed mesh (docs/design.md §4).

The transition surface's vertices that came from HR and lie on the HR object (the inner border)
become the object's own vertices; those that came from LR and lie on zone B (the boundary of R)
become zone B's own vertices. The seams are therefore shared vertices, not coincident copies, and a
renderer or a mesh tool sees one watertight surface. A seam vertex whose coordinates differ between
the transition and the part it is shared with would be a crack: :func:`integrate` raises.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from collar.errors import MeshError
from collar.jit import COMPILED_FROM, HAVE_NUMBA, njit
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh

__all__ = ["PART_COLOURS", "PART_HR", "PART_LR", "PART_TRANSITION", "Integration", "MeshArrays", "MeshLike", "integrate",
           "plan_integration"]

PART_LR, PART_TRANSITION, PART_HR = 0, 1, 2

#: RGB uint8 per part, the paper's colour code (§4): LR green, transition blue, HR yellow.
PART_COLOURS: NDArray[np.uint8] = np.array([[60, 170, 60], [40, 90, 220], [240, 200, 30]], dtype=np.uint8)


def _used(faces: np.ndarray, n: int) -> NDArray[np.bool_]:
    used = np.zeros(n, dtype=bool)
    used[faces.ravel()] = True
    return used


def integrate(
    lr: TriMesh,
    lr_keep_face: np.ndarray,
    hr: TriMesh,
    hr_object_face: np.ndarray,
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    transition_origin: np.ndarray,
    transition_source_index: np.ndarray,
    *,
    seam_tolerance: float = 0.0,
) -> TriMesh:
    """Join zone B, the transition surface and the HR object into one mesh with shared seams.

    Parameters
    ----------
    lr : TriMesh
        The LR model, (nl, 3) float64 vertices, (ml, 3) faces.
    lr_keep_face : (ml,) bool
        Zone B: LR faces copied unchanged.
    hr : TriMesh
        The HR model, (nh, 3) float64 vertices, (mh, 3) faces.
    hr_object_face : (mh,) bool
        Zone A: HR object faces copied unchanged.
    transition_xyz : (N, 3) float64
        Transition surface vertices (original coordinates).
    transition_faces : (F, 3) int
        Transition faces, indices into ``transition_xyz``, CCW in plan.
    transition_origin : (N,) uint8
        ``ORIGIN_HR`` HR vertex, ``ORIGIN_LR`` LR vertex, ``ORIGIN_CROSSING`` a crossing of an LR edge
        with the outer border (``collar.mesh``).
    transition_source_index : (N,) int64
        Index into ``hr.vertices`` (HR origin), into ``lr.vertices`` (LR origin), −1 for crossings.
    seam_tolerance : float
        Largest coordinate difference accepted at a shared seam vertex (default 0: bit for bit).

    Returns
    -------
    TriMesh
        Vertices: zone B's (in LR order), then zone A's (in HR order), then the transition's own
        (in transition order); only referenced vertices. Faces: zone B (in LR order), transition
        (in given order), zone A (in HR order). ``face_data``: ``part`` (m,) uint8 (0 LR,
        1 transition, 2 HR) and ``red``, ``green``, ``blue`` (m,) uint8. ``vertex_data``:
        ``part`` (n,) uint8 of the part a vertex was taken from (0 zone B, 2 zone A, 1 transition
        only).

    Raises
    ------
    MeshError
        On inconsistent array shapes, a source index out of range, or a seam vertex whose
        transition coordinates differ from the zone A / zone B vertex it is shared with (a crack).
    """
    plan = plan_integration(lr, lr_keep_face, hr, hr_object_face, transition_xyz, transition_faces,
                            transition_origin, transition_source_index, seam_tolerance=seam_tolerance)
    return plan.mesh()


class MeshLike(Protocol):
    """What integration reads of a mesh: a :class:`TriMesh`, or :class:`MeshArrays` (any int faces)."""

    @property
    def vertices(self) -> np.ndarray: ...
    @property
    def faces(self) -> np.ndarray: ...
    @property
    def n_vertices(self) -> int: ...
    @property
    def n_faces(self) -> int: ...


@dataclass
class MeshArrays:
    """Vertices and faces as they are (a TriMesh makes its faces int64: 240 MB for a 10 M-face
    terrain whose int32 indices are 120 MB)."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)


#: faces gathered at a time when the integrated model is streamed or compacted
CHUNK = 2_000_000


#: a selection of rows in at most this many runs is streamed as slices of its source, no gather
MAX_RUNS = 4096

#: the integrated model's vertex indices (a PLY's are int32: 2^31 vertices is far beyond any terrain)
INDEX = np.int32


def _kept_chunks(faces: np.ndarray, keep: np.ndarray, chunk: int = CHUNK) -> Iterator[np.ndarray]:
    """``faces[keep]`` in chunks, in order, without the whole selection in memory at once (a
    chunk kept whole is a slice of ``faces``, not a copy)."""
    for i in range(0, len(faces), chunk):
        k = keep[i:i + chunk]
        yield faces[i:i + chunk] if k.all() else faces[i:i + chunk][k]


def _kept_rows(src: np.ndarray, keep: np.ndarray, chunk: int = CHUNK) -> Iterator[np.ndarray]:
    """``src[keep]`` as blocks, in order: slices of ``src`` when ``keep`` is at most
    :data:`MAX_RUNS` runs, else gathered chunks.

    Why: zone B's vertices are the terrain's minus those only the removed faces use, a few
    hundred runs of a 5 M-point array (120 MB at 1 M collar vertices, memory-mapped from the
    terrain cache); as slices they go from the mapping to the file with no copy in between."""
    edges = np.flatnonzero(np.diff(keep.view(np.int8), prepend=np.int8(0), append=np.int8(0)))
    if len(edges) // 2 <= MAX_RUNS:
        for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
            yield src[a:b]
        return
    idx = np.flatnonzero(keep)
    for i in range(0, len(idx), chunk):
        yield src[idx[i:i + chunk]]


@dataclass
class Integration:
    """Where each vertex and face of the integrated model comes from, without copying them yet.

    :meth:`mesh` assembles the model in memory; :meth:`write_ply` streams the same model to a PLY
    part by part and chunk by chunk, so a 10 M-face terrain is never held twice (the assembled
    mesh of a 1 M-vertex object in such a terrain is ~0.6 GB, its face records another 0.2 GB).
    """

    lr: MeshLike
    keep_b: np.ndarray  #: (ml,) bool zone B faces of ``lr``
    hr: MeshLike
    keep_a: np.ndarray  #: (mh,) bool zone A faces of ``hr``
    txyz: np.ndarray
    tf: np.ndarray  #: transition faces (transition indices)
    map_b: np.ndarray  #: LR vertex -> integrated index, -1 unused
    map_a: np.ndarray  #: HR vertex -> integrated index, -1 unused
    tmap: np.ndarray  #: transition vertex -> integrated index (shared or own)
    own: np.ndarray  #: transition vertices that are the transition's own
    nb: int
    na: int
    n_own: int
    n_fb: int
    n_fa: int

    @property
    def n_vertices(self) -> int:
        return self.nb + self.na + self.n_own

    @property
    def n_faces(self) -> int:
        return self.n_fb + len(self.tf) + self.n_fa

    def part_of_faces(self) -> NDArray[np.uint8]:
        return np.concatenate([np.full(self.n_fb, PART_LR, np.uint8), np.full(len(self.tf), PART_TRANSITION, np.uint8),
                               np.full(self.n_fa, PART_HR, np.uint8)])

    def faces_per_part(self) -> dict[int, int]:
        return {PART_LR: self.n_fb, PART_TRANSITION: len(self.tf), PART_HR: self.n_fa}

    def vertex_coordinates(self, idx: np.ndarray) -> NDArray[np.float64]:
        """(k, 3) coordinates of integrated vertices ``idx`` (without assembling the model)."""
        idx = np.asarray(idx, dtype=np.int64)
        out = np.empty((len(idx), 3))
        for lo, hi, src, keep in ((0, self.nb, self.lr.vertices, self.map_b >= 0),
                                  (self.nb, self.nb + self.na, self.hr.vertices, self.map_a >= 0),
                                  (self.nb + self.na, self.n_vertices, self.txyz, self.own)):
            sel = (idx >= lo) & (idx < hi)
            if sel.any():
                out[sel] = src[np.flatnonzero(keep)[idx[sel] - lo]]
        return out

    def window_mesh(self, lo: np.ndarray, hi: np.ndarray) -> TriMesh:
        """The integrated model around the collar: every transition and zone A face, and the zone B
        faces whose plan box meets the box ``lo``..``hi``; ``face_data`` as :meth:`mesh` gives.

        What the pictures draw (they show the collar and a margin): at 1 M collar vertices in a
        10 M-face terrain a few hundred thousand LR faces instead of all of them.
        """
        blocks: list[np.ndarray] = []
        lv = self.lr.vertices
        lx, ly = np.ascontiguousarray(lv[:, 0]), np.ascontiguousarray(lv[:, 1])
        for f in _kept_chunks(self.lr.faces, self.keep_b):
            meets = _boxes_meet(lx, ly, np.ascontiguousarray(f), float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
            blocks.append(self.map_b[f[meets]])
        blocks += [self.tmap[self.tf], *(self.map_a[f] for f in _kept_chunks(self.hr.faces, self.keep_a))]
        n_t = len(self.tf)
        n_b = sum(len(b) for b in blocks) - n_t - self.n_fa
        parts = np.concatenate([np.full(n_b, PART_LR, np.uint8), np.full(n_t, PART_TRANSITION, np.uint8),
                                np.full(self.n_fa, PART_HR, np.uint8)])
        used = np.zeros(self.n_vertices, dtype=bool)
        for b in blocks:
            used[b.ravel()] = True
        # (np.unique of 10 M indices hashes for seconds.) The window is taken while the terrain
        # is held, at the run's peak of memory: the ranks are int32 and each block is renumbered
        # and dropped in turn, so no int64 copy of the window's faces is made beside the blocks
        local = np.cumsum(used, dtype=np.int32)
        local -= 1
        faces = np.empty((len(parts), 3), dtype=np.int64)
        at = 0
        while blocks:
            b = blocks.pop(0)
            faces[at:at + len(b)] = local[b]
            at += len(b)
        del local
        rgb = PART_COLOURS[parts]
        return TriMesh(self.vertex_coordinates(np.flatnonzero(used)), faces,
                       face_data={"part": parts, "red": rgb[:, 0].copy(), "green": rgb[:, 1].copy(),
                                  "blue": rgb[:, 2].copy()})

    def vertex_parts(self) -> Iterator[np.ndarray]:
        """The integrated vertices in order, as (k, 3) float64 blocks: zone B, zone A, own."""
        for src, keep in ((self.lr.vertices, self.map_b >= 0), (self.hr.vertices, self.map_a >= 0), (self.txyz, self.own)):
            yield from _kept_rows(src, keep)

    def face_sources(self) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
        """The integrated faces in order, as (corners in their part's numbering, the lookup to
        the integrated numbering, part code) blocks: ``lookup[corners]`` are the faces."""
        for f in _kept_chunks(self.lr.faces, self.keep_b):
            yield f, self.map_b, PART_LR
        for i in range(0, len(self.tf), CHUNK):
            yield self.tf[i:i + CHUNK], self.tmap, PART_TRANSITION
        for f in _kept_chunks(self.hr.faces, self.keep_a):
            yield f, self.map_a, PART_HR

    def face_parts(self) -> Iterator[tuple[np.ndarray, int]]:
        """The integrated faces in order, as ((k, 3) int block, part code) pairs."""
        for f, lookup, code in self.face_sources():
            yield lookup[f], code

    def mesh(self) -> TriMesh:
        """The integrated model as one TriMesh (see :func:`integrate`)."""
        verts = np.concatenate([np.zeros((0, 3)), *self.vertex_parts()])
        faces = np.concatenate([np.zeros((0, 3), np.int64), *(f for f, _ in self.face_parts())])
        part = self.part_of_faces()
        rgb = PART_COLOURS[part]
        vpart = np.concatenate([np.full(self.nb, PART_LR, np.uint8), np.full(self.na, PART_HR, np.uint8),
                                np.full(self.n_own, PART_TRANSITION, np.uint8)])
        out = TriMesh(verts, faces, vertex_data={"part": vpart},
                      face_data={"part": part, "red": rgb[:, 0].copy(), "green": rgb[:, 1].copy(), "blue": rgb[:, 2].copy()})
        return out.validate()

    def write_ply(self, path: str | Path, *, comments: list[str] | None = None) -> None:
        """Write :meth:`mesh` without its ``vertex_data`` as a binary PLY, byte for byte what
        :func:`collar.ply.write_ply` writes for it, streamed from the parts' own arrays by
        :func:`collar.ply.write_ply_streamed`.

        No array of the whole model exists: zone B's vertices go to the file as slices of the
        terrain's points (:func:`_kept_rows`), the faces chunk by chunk through their part's
        lookup into one reused record buffer. At 1 M collar vertices in a 10 M-face terrain the
        records' building is 0.3 s (profiled, quiet state) to 1.7 s (load 6.8); the rest is the
        write calls (bench/results.md, issue 7 note of branch ``export2``).
        """
        from collar.ply import write_ply_streamed

        blocks = ((f, lookup, (code, *(int(c) for c in PART_COLOURS[code]))) for f, lookup, code in self.face_sources())
        write_ply_streamed(path, self.n_vertices, self.vertex_parts(), self.n_faces, blocks,
                           [(name, "u1") for name in ("part", "red", "green", "blue")], comments)


@njit(cache=True)
def _mark_used(faces, keep, used):  # pragma: no cover - compiled
    """``used[faces[keep]] = True`` without selecting the kept faces first."""
    for i in range(faces.shape[0]):
        if keep[i]:
            used[faces[i, 0]] = True
            used[faces[i, 1]] = True
            used[faces[i, 2]] = True


@njit(cache=True)
def _boxes_meet(vx, vy, faces, x0, y0, x1, y1):  # pragma: no cover - compiled
    """(m,) bool: faces whose plan box meets the box (x0, y0)..(x1, y1) (one pass, no (m, 3) gathers)."""
    out = np.zeros(faces.shape[0], dtype=np.bool_)
    for i in range(faces.shape[0]):
        a, b, c = faces[i, 0], faces[i, 1], faces[i, 2]
        out[i] = (max(vx[a], vx[b], vx[c]) >= x0 and min(vx[a], vx[b], vx[c]) <= x1
                  and max(vy[a], vy[b], vy[c]) >= y0 and min(vy[a], vy[b], vy[c]) <= y1)
    return out


def plan_integration(
    lr: MeshLike,
    lr_keep_face: np.ndarray,
    hr: MeshLike,
    hr_object_face: np.ndarray,
    transition_xyz: np.ndarray,
    transition_faces: np.ndarray,
    transition_origin: np.ndarray,
    transition_source_index: np.ndarray,
    *,
    seam_tolerance: float = 0.0,
) -> Integration:
    """The :class:`Integration` of the parts (arguments and checks as :func:`integrate`)."""
    lr_keep_face = np.asarray(lr_keep_face, dtype=bool)
    hr_object_face = np.asarray(hr_object_face, dtype=bool)
    txyz = np.ascontiguousarray(transition_xyz, dtype=np.float64)
    tf = np.ascontiguousarray(transition_faces, dtype=np.int64)
    origin = np.asarray(transition_origin).astype(np.int64)
    src = np.asarray(transition_source_index, dtype=np.int64)
    _check_inputs(lr, lr_keep_face, hr, hr_object_face, txyz, tf, origin, src)

    map_b, nb = _compact_map(lr.faces, lr_keep_face, lr.n_vertices, 0)
    map_a, na = _compact_map(hr.faces, hr_object_face, hr.n_vertices, nb)
    tmap = _seam_map(lr, hr, map_b, map_a, txyz, origin, src, seam_tolerance)
    shared = tmap >= 0
    used_t = _used(tf, len(txyz)) if tf.size else np.zeros(len(txyz), dtype=bool)
    own = used_t & ~shared
    n_own = int(own.sum())
    tmap[own] = nb + na + np.arange(n_own, dtype=INDEX)
    return Integration(lr, lr_keep_face, hr, hr_object_face, txyz, tf, map_b, map_a, tmap, own, nb, na, n_own,
                       int(lr_keep_face.sum()), int(hr_object_face.sum()))


def _check_inputs(lr: MeshLike, lr_keep_face: np.ndarray, hr: MeshLike, hr_object_face: np.ndarray,
                  txyz: np.ndarray, tf: np.ndarray, origin: np.ndarray, src: np.ndarray) -> None:
    """Shapes, origin codes and source indices agree (MeshError saying which does not)."""
    if lr.n_vertices + hr.n_vertices + len(txyz) > np.iinfo(INDEX).max:
        raise MeshError("too many vertices for int32 vertex indices (a PLY's face indices are int32)")
    if lr_keep_face.shape != (lr.n_faces,):
        raise MeshError(f"lr_keep_face has shape {lr_keep_face.shape}, LR has {lr.n_faces} faces")
    if hr_object_face.shape != (hr.n_faces,):
        raise MeshError(f"hr_object_face has shape {hr_object_face.shape}, HR has {hr.n_faces} faces")
    n_t = len(txyz)
    if txyz.ndim != 2 or txyz.shape[1] != 3 or origin.shape != (n_t,) or src.shape != (n_t,):
        raise MeshError("transition_xyz must be (N, 3) with transition_origin and transition_source_index (N,)")
    if tf.size and (tf.ndim != 2 or tf.shape[1] != 3 or tf.min() < 0 or tf.max() >= n_t):
        raise MeshError("transition_faces must be (F, 3) with indices into transition_xyz")
    if not np.isin(origin, (ORIGIN_HR, ORIGIN_LR, ORIGIN_CROSSING)).all():
        raise MeshError(f"transition_origin must hold {ORIGIN_HR} (HR), {ORIGIN_LR} (LR) or {ORIGIN_CROSSING} (crossing)")
    for code, mesh, label in ((ORIGIN_HR, hr, "HR"), (ORIGIN_LR, lr, "LR")):
        s = src[origin == code]
        if s.size and (s.min() < 0 or s.max() >= mesh.n_vertices):
            raise MeshError(f"transition_source_index of {label} vertices outside 0..{mesh.n_vertices - 1}")


def _compact_map(faces: np.ndarray, keep: np.ndarray, n: int, offset: int) -> tuple[NDArray[np.int32], int]:
    """Old vertex index -> new (``offset`` + rank among the vertices ``faces[keep]`` use), −1 if unused.

    The vertices are marked in one compiled pass over the faces (a 10 M-face terrain: 0.03 s;
    numpy's chunked selection and scatter took 0.3-0.5 s of the export) and ranked in another:
    numpy's ``full`` and ``arange`` of the ranks touch two fresh arrays, which took 0.27 and
    0.44 s at 5 M vertices when the machine was slow to hand out pages (docs/performance.md)."""
    used = np.zeros(n, dtype=bool)
    compiled = HAVE_NUMBA and len(faces) >= COMPILED_FROM
    if compiled:
        _mark_used(np.ascontiguousarray(faces), np.ascontiguousarray(keep, dtype=bool), used)
    else:
        for f in _kept_chunks(faces, keep):
            used[f.ravel()] = True
    out = np.empty(n, dtype=INDEX)
    if compiled:
        return out, int(_rank_used(used, offset, out))
    k = int(used.sum())
    out.fill(-1)
    out[used] = offset + np.arange(k, dtype=INDEX)
    return out, k


@njit(cache=True)
def _rank_used(used, offset, out):  # pragma: no cover - compiled
    """``out[i]`` = ``offset`` + rank of ``i`` among the used, −1 where unused; returns the used count."""
    r = 0
    for i in range(used.shape[0]):
        if used[i]:
            out[i] = offset + r
            r += 1
        else:
            out[i] = -1
    return r


def _seam_map(lr: MeshLike, hr: MeshLike, map_b: np.ndarray, map_a: np.ndarray, txyz: np.ndarray,
              origin: np.ndarray, src: np.ndarray, seam_tolerance: float) -> NDArray[np.int32]:
    """Where each transition vertex goes: the zone A / zone B vertex it shares, else −1.

    Every shared vertex must have the coordinates of the one it is shared with (within
    ``seam_tolerance``): otherwise the integrated model would crack there, a MeshError.
    """
    n_t = len(txyz)
    tmap = np.full(n_t, -1, dtype=INDEX)
    is_hr, is_lr = origin == ORIGIN_HR, origin == ORIGIN_LR
    tmap[is_hr] = map_a[src[is_hr]]
    tmap[is_lr] = map_b[src[is_lr]]
    shared = tmap >= 0
    ref = np.empty((n_t, 3))
    ref[is_hr] = hr.vertices[src[is_hr]]
    ref[is_lr] = lr.vertices[src[is_lr]]
    diff = np.zeros(n_t)
    diff[shared] = np.abs(txyz[shared] - ref[shared]).max(axis=1)
    bad = shared & ~(diff <= seam_tolerance)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        which = "HR object" if origin[k] == ORIGIN_HR else "zone B"
        raise MeshError(
            f"{int(bad.sum())} seam vertices of the transition differ from the {which} vertex they share "
            f"(first: transition vertex {k}, source {int(src[k])}, by {diff[k]:.3g}); the model would crack",
            hint="the transition must keep HR z on the inner border and LR z on the boundary of R",
        )
    return tmap


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the window selection for int32 and int64 faces (``python -m collar.jit``)."""
    v = np.zeros(3)
    for dtype in (np.int32, np.int64):
        _boxes_meet(v, v, np.array([[0, 1, 2]], dtype=dtype), 0.0, 0.0, 1.0, 1.0)


def compile_export_kernels() -> None:
    """Compile (or load from numba's cache) the export's kernels: the used-vertex marking and
    ranking and the PLY's corner gather (``python -m collar.jit``). Not part of the pictures'
    warm-up (:func:`compile_kernels`): loading them in that thread while a small export ran
    held the interpreter (10 k: export 0.56 s against 0.19 s on main, load 5-6); a large export
    loads them at its first call, 0.1-0.4 s against the 0.5-1.5 s they save there."""
    from collar import ply

    for dtype in (np.int32, np.int64):
        _mark_used(np.array([[0, 1, 2]], dtype=dtype), np.ones(1, dtype=bool), np.zeros(3, dtype=bool))
    _rank_used(np.ones(3, dtype=bool), 0, np.zeros(3, dtype=INDEX))
    ply.compile_kernels()
