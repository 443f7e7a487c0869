"""The integrated model: zone B + transition surface + HR object as one indexed mesh (docs/design.md §4).

The transition surface's vertices that came from HR and lie on the HR object (the inner border)
become the object's own vertices; those that came from LR and lie on zone B (the boundary of R)
become zone B's own vertices. The seams are therefore shared vertices, not coincident copies, and a
renderer or a mesh tool sees one watertight surface. A seam vertex whose coordinates differ between
the transition and the part it is shared with would be a crack: :func:`integrate` raises.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from collar.errors import MeshError
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh

__all__ = ["PART_COLOURS", "PART_HR", "PART_LR", "PART_TRANSITION", "integrate"]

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
    lr_keep_face = np.asarray(lr_keep_face, dtype=bool)
    hr_object_face = np.asarray(hr_object_face, dtype=bool)
    txyz = np.ascontiguousarray(transition_xyz, dtype=np.float64)
    tf = np.ascontiguousarray(transition_faces, dtype=np.int64)
    origin = np.asarray(transition_origin).astype(np.int64)
    src = np.asarray(transition_source_index, dtype=np.int64)
    _check_inputs(lr, lr_keep_face, hr, hr_object_face, txyz, tf, origin, src)

    fb = lr.faces[lr_keep_face]
    fa = hr.faces[hr_object_face]
    map_b, nb = _compact_map(fb, lr.n_vertices, 0)
    map_a, na = _compact_map(fa, hr.n_vertices, nb)
    tmap = _seam_map(lr, hr, map_b, map_a, txyz, origin, src, seam_tolerance)
    shared = tmap >= 0
    used_t = _used(tf, len(txyz)) if tf.size else np.zeros(len(txyz), dtype=bool)
    own = used_t & ~shared
    n_own = int(own.sum())
    tmap[own] = nb + na + np.arange(n_own)

    verts = np.concatenate([lr.vertices[map_b >= 0], hr.vertices[map_a >= 0], txyz[own]])
    ft = tmap[tf] if tf.size else np.zeros((0, 3), dtype=np.int64)
    faces = np.concatenate([map_b[fb], ft, map_a[fa]])
    part = np.concatenate([
        np.full(len(fb), PART_LR, np.uint8),
        np.full(len(ft), PART_TRANSITION, np.uint8),
        np.full(len(fa), PART_HR, np.uint8),
    ])
    rgb = PART_COLOURS[part]
    vpart = np.concatenate([np.full(nb, PART_LR, np.uint8), np.full(na, PART_HR, np.uint8), np.full(n_own, PART_TRANSITION, np.uint8)])
    out = TriMesh(
        verts,
        faces,
        vertex_data={"part": vpart},
        face_data={"part": part, "red": rgb[:, 0].copy(), "green": rgb[:, 1].copy(), "blue": rgb[:, 2].copy()},
    )
    return out.validate()


def _check_inputs(lr: TriMesh, lr_keep_face: np.ndarray, hr: TriMesh, hr_object_face: np.ndarray,
                  txyz: np.ndarray, tf: np.ndarray, origin: np.ndarray, src: np.ndarray) -> None:
    """Shapes, origin codes and source indices agree (MeshError saying which does not)."""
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


def _compact_map(faces: np.ndarray, n: int, offset: int) -> tuple[NDArray[np.int64], int]:
    """Old vertex index -> new (``offset`` + rank among the vertices ``faces`` use), −1 if unused."""
    used = _used(faces, n)
    k = int(used.sum())
    out = np.full(n, -1, dtype=np.int64)
    out[used] = offset + np.arange(k)
    return out, k


def _seam_map(lr: TriMesh, hr: TriMesh, map_b: np.ndarray, map_a: np.ndarray, txyz: np.ndarray,
              origin: np.ndarray, src: np.ndarray, seam_tolerance: float) -> NDArray[np.int64]:
    """Where each transition vertex goes: the zone A / zone B vertex it shares, else −1.

    Every shared vertex must have the coordinates of the one it is shared with (within
    ``seam_tolerance``): otherwise the integrated model would crack there, a MeshError.
    """
    n_t = len(txyz)
    tmap = np.full(n_t, -1, dtype=np.int64)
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
