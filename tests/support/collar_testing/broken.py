"""HR meshes with one known defect at a chosen place: the mesh problems of collar.mesh.mesh_problem_sites,
made on purpose (tests of CL032 and of the error catalogue)."""

from __future__ import annotations

import numpy as np

from collar.mesh import TriMesh


def vertex_at(mesh: TriMesh, x: float, y: float = 0.0) -> int:
    """The vertex nearest (x, y): in the collar for 3 < x < 6, in the object for x < 3."""
    return int(np.argmin(np.hypot(mesh.vertices[:, 0] - x, mesh.vertices[:, 1] - y)))


def duplicate_at(mesh: TriMesh, *xy: float) -> TriMesh:
    """A seam: a copy of the vertex nearest xy, used by one of its faces instead of the original."""
    k = vertex_at(mesh, *xy)
    v = np.vstack([mesh.vertices, mesh.vertices[k]])
    f = mesh.faces.copy()
    face = int(np.flatnonzero((f == k).any(axis=1))[0])
    f[face][f[face] == k] = len(mesh.vertices)
    return TriMesh(v, f)


def fin_at(mesh: TriMesh, *xy: float) -> TriMesh:
    """A third face on an interior edge near xy (a fin standing up from the surface)."""
    k = vertex_at(mesh, *xy)
    face = mesh.faces[int(np.flatnonzero((mesh.faces == k).any(axis=1))[0])]
    face = np.roll(face, -int(np.flatnonzero(face == k)[0]))
    a, b = int(face[0]), int(face[1])  # an edge at an interior vertex: interior
    d = mesh.vertices[b, :2] - mesh.vertices[a, :2]
    left = 0.1 * np.array([-d[1], d[0]]) / np.hypot(*d)  # counter-clockwise in plan, like the rest
    tip = (mesh.vertices[a] + mesh.vertices[b]) / 2 + [left[0], left[1], 0.4]
    return TriMesh(np.vstack([mesh.vertices, tip]), np.vstack([mesh.faces, [a, b, len(mesh.vertices)]]))


def flipped_at(mesh: TriMesh, *xy: float) -> TriMesh:
    """One face near xy turned the other way round (a fold in plan)."""
    k = vertex_at(mesh, *xy)
    f = mesh.faces.copy()
    face = int(np.flatnonzero((f == k).any(axis=1))[0])
    f[face] = f[face][::-1]
    return TriMesh(mesh.vertices, f)


def loose_at(mesh: TriMesh, x: float, y: float = 0.0) -> TriMesh:
    """A vertex near xy that no face uses."""
    return TriMesh(np.vstack([mesh.vertices, [x, y + 0.01, 1.0]]), mesh.faces)


def far_fragment(mesh: TriMesh) -> TriMesh:
    """A patch of HR ground outside the drawn outer border (the far HR): a 2 x 2 grid at x ~ 20."""
    xs, ys = np.meshgrid([20.0, 20.5, 21.0], [0.0, 0.5, 1.0])
    v = np.column_stack([xs.ravel(), ys.ravel(), np.full(9, 101.0)])
    a = np.array([0, 1, 3, 4])
    f = np.vstack([np.column_stack([a, a + 1, a + 4]), np.column_stack([a, a + 4, a + 3])]) + len(mesh.vertices)
    return TriMesh(np.vstack([mesh.vertices, v]), np.vstack([mesh.faces, f]))
