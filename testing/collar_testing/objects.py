"""Synthetic HR patches with known objects, for automatic-border tests.

Every builder returns an :class:`ObjectCase`: an HR grid over an undulating terrain (with
deterministic roughness and a co-registration offset and tilt against the LR), an LR grid TIN
of the same terrain at a coarser spacing, and which HR faces are the object (the truth the
detection is measured against) and each object's true plan area.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from collar.mesh import TriMesh

OFFSET = (500_000.0, 5_000_000.0)  # georeferenced: millimetres must survive


def terrain(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    lx, ly = x - OFFSET[0], y - OFFSET[1]
    return 200.0 + 0.04 * lx - 0.02 * ly + 0.6 * np.sin(lx / 9.0) * np.cos(ly / 11.0)


@dataclass
class ObjectCase:
    name: str
    hr: TriMesh
    lr: TriMesh
    object_face: np.ndarray  # (m,) bool: the true object
    true_areas: list[float] = field(default_factory=list)  # plan area of each object's footprint
    footprints: list[np.ndarray] = field(default_factory=list)  # (k, 2) true outlines


def _grid(n: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (x, y) of an (n+1)² grid, its faces (two per cell, CCW), cell index of each face."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    x = OFFSET[0] + i.ravel() * h
    y = OFFSET[1] + j.ravel() * h
    a = (np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]).ravel()
    b, c, d = a + 1, a + n + 2, a + n + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    cell = np.concatenate([np.arange(n * n), np.arange(n * n)])
    return x, y, faces.astype(np.int64), cell


def _rough(n_vertices: int, amp: float = 0.02, seed: int = 0) -> np.ndarray:
    return amp * (np.random.default_rng(seed).random(n_vertices) - 0.5) * 2


def _lr(extent: float, spacing: float = 4.0) -> TriMesh:
    m = int(np.ceil((extent + 2 * spacing) / spacing))
    x, y, f, _ = _grid(m, spacing)
    x, y = x - spacing, y - spacing
    return TriMesh(np.column_stack([x, y, terrain(x, y)]), f)


def _coreg(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """HR − LR co-registration error: 0.25 m offset, 0.1° tilt."""
    return 0.25 + np.tan(np.radians(0.1)) * (x - OFFSET[0])


def pits(rects: list[tuple[float, float, float, float]], *, n: int = 80, h: float = 0.5, depth: float = 2.0,
         name: str = "pit") -> ObjectCase:
    """Excavation pits: grid vertices strictly inside each rectangle (x0, y0, x1, y1, local
    metres) lowered by ``depth``; the object = the faces with a lowered vertex (floor + walls)."""
    x, y, faces, _ = _grid(n, h)
    z = terrain(x, y) + _coreg(x, y) + _rough(len(x))
    lx, ly = x - OFFSET[0], y - OFFSET[1]
    obj = np.zeros(len(faces), bool)
    areas, outlines = [], []
    for x0, y0, x1, y1 in rects:
        inside = (lx > x0 + 1e-9) & (lx < x1 - 1e-9) & (ly > y0 + 1e-9) & (ly < y1 - 1e-9)
        z[inside] -= depth
        obj |= inside[faces].any(axis=1)
        areas.append((x1 - x0) * (y1 - y0))
        outlines.append(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) + OFFSET)
    return ObjectCase(name, TriMesh(np.column_stack([x, y, z]), faces), _lr(n * h), obj, areas, outlines)


def no_object(n: int = 60, h: float = 0.5) -> ObjectCase:
    return pits([], n=n, h=h, name="bare terrain")


def building(*, n: int = 60, h: float = 0.5, foot: tuple[float, float] = (12.0, 18.0), eave: float = 0.75,
             height: float = 6.0) -> ObjectCase:
    """A building with vertical walls (wall foot and top share x, y) on a square footprint
    ``foot`` (local min, max), a flat roof ring at ``height`` over the terrain, and eaves
    overhanging the collar by ``eave`` in plan, closed by a roof fan: a manifold 3D object."""
    x, y, faces, cell = _grid(n, h)
    z = terrain(x, y) + _coreg(x, y) + _rough(len(x))
    c0, c1 = foot
    cx = (cell % n) * h + h / 2
    cy = (cell // n) * h + h / 2
    inside = (cx > c0) & (cx < c1) & (cy > c0) & (cy < c1)
    faces = faces[~inside]
    k0, k1 = round(c0 / h), round(c1 / h)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)  # [j, i]
    ring = np.asarray([idx[k0, i] for i in range(k0, k1)] + [idx[j, k1] for j in range(k0, k1)]
                      + [idx[k1, i] for i in range(k1, k0, -1)] + [idx[j, k0] for j in range(k1, k0, -1)], np.int64)
    k = len(ring)
    v = np.column_stack([x, y, z])
    roof_z = float(z[ring].max()) + height
    top = v[ring].copy()
    top[:, 2] = roof_z
    mid = (c0 + c1) / 2
    ev = v[ring].copy()
    scale = ((c1 - c0) / 2 + eave) / ((c1 - c0) / 2)
    ev[:, 0] = OFFSET[0] + mid + (ev[:, 0] - OFFSET[0] - mid) * scale
    ev[:, 1] = OFFSET[1] + mid + (ev[:, 1] - OFFSET[1] - mid) * scale
    ev[:, 2] = roof_z - 0.3
    t0, e0 = len(v), len(v) + k
    apex = e0 + k
    v = np.vstack([v, top, ev, [[OFFSET[0] + mid, OFFSET[1] + mid, roof_z + 2.0]]])
    nxt = np.roll(np.arange(k), -1)
    walls = np.concatenate([np.column_stack([ring, ring[nxt], t0 + nxt]),
                            np.column_stack([ring, t0 + nxt, t0 + np.arange(k)])])
    eaves = np.concatenate([np.column_stack([t0 + np.arange(k), t0 + nxt, e0 + nxt]),
                            np.column_stack([t0 + np.arange(k), e0 + nxt, e0 + np.arange(k)])])
    roof = np.column_stack([e0 + np.arange(k), e0 + nxt, np.full(k, apex)])
    all_faces = np.concatenate([faces, walls, eaves, roof])
    obj = np.zeros(len(all_faces), bool)
    obj[len(faces):] = True
    outline = np.array([[c0, c0], [c1, c0], [c1, c1], [c0, c1]]) + OFFSET
    return ObjectCase("building", TriMesh(v, all_faces), _lr(n * h), obj, [(c1 - c0) ** 2], [outline])
