"""Terrain-versions cases: one LR grid terrain and annulus HR objects 10 m apart on it.

Each object's collar (r 3..6) covers part of the other's transition surface (terrain once applied)
but neither touches the other's object. Used by the versions, ETL and CLI/API tests.
"""

from __future__ import annotations

import numpy as np
import psycopg

from collar.db.borders import load_borders_file
from collar.db.meshes import load_mesh
from collar.mesh import TriMesh
from collar.quality import TerrainObject
from collar_testing import synthetic
from collar_testing.pipeline import rings_geojson

SRID = 25832
CENTRES = {"a": (0.0, 0.0), "b": (10.0, 0.0), "c": (3.5, 0.5), "d": (19.0, 4.0)}
#: the georeferenced variant's shift (x ~ 5 000 000 m, as synthetic.georef_annulus_case)
GEO = (5_000_000.0, 5_800_000.0)


def terrain(offset: tuple[float, float] = (0.0, 0.0)) -> TriMesh:
    """A 2 m LR grid TIN over [-14, 24] x [-12, 12] (the synthetic cases' undulating surface),
    shifted by ``offset`` (rounded to mm; heights from the local frame, as synthetic.build_case)."""
    spacing, x0, y0, nx, ny = 2.0, -14.137, -12.291, 21, 13
    lx, ly = np.meshgrid(x0 + spacing * np.arange(nx), y0 + spacing * np.arange(ny))
    xy = np.column_stack([lx.ravel(), ly.ravel()])
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (j * nx + i).ravel()
    faces = np.vstack([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)]).astype(np.int64)
    z = synthetic.lr_z_default(xy[:, 0], xy[:, 1])
    if any(offset):
        xy = np.round(xy + np.asarray(offset, dtype=np.float64), 3)
    return TriMesh(np.column_stack([xy, z]), faces)


def hr_object(centre: tuple[float, float], offset: tuple[float, float] = (0.0, 0.0)) -> synthetic.SyntheticCase:
    """An annulus scan (collar r 3..6, object inside r 3) at ``centre`` of the local frame."""
    return synthetic.build_case(synthetic.circle(6.0, 0.5, centre), [synthetic.circle(3.0, 0.5, centre)], 0.5, 2.0,
                                hr_z=synthetic.hr_z_default(0.5), densify=False, offset=offset)


def load_object(db: psycopg.Connection, name: str, offset: tuple[float, float] = (0.0, 0.0)) -> synthetic.SyntheticCase:
    case = hr_object(CENTRES[name], offset)
    load_mesh(db, "hr", TriMesh(case.hr_xyz, case.hr_faces), name, srid=SRID, replace=True)
    load_borders_file(db, name, rings_geojson(case.outer_xy, case.inner_xy), replace=True)
    return case


def tri_set(mesh: TriMesh) -> set[bytes]:
    """Triangles as coordinate triples, rotation-normalised (order of faces and vertex ids aside)."""
    out = set()
    for f in mesh.faces:
        corners = mesh.vertices[f]
        k = min(range(3), key=lambda i: tuple(corners[i]))
        out.add(np.roll(corners, -k, axis=0).tobytes())
    return out


def assert_valid_tin(mesh: TriMesh, n_boundary: int) -> None:
    """Watertight: each directed edge once, each undirected edge in at most two faces, and the
    only boundary edges are the terrain's own outer ones; every vertex referenced."""
    f = mesh.faces
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed), "a directed edge twice: inconsistent orientation or overlap"
    und = np.sort(directed, axis=1)
    _, counts = np.unique(und, axis=0, return_counts=True)
    assert counts.max() <= 2
    assert int((counts == 1).sum()) == n_boundary, "open edges other than the terrain's outer boundary"
    assert len(np.unique(f)) == mesh.n_vertices
    assert np.isfinite(mesh.vertices).all()


def boundary_edges(mesh: TriMesh) -> int:
    und = np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(und, axis=0, return_counts=True)
    return int((counts == 1).sum())


def object_face_mask(case: synthetic.SyntheticCase) -> np.ndarray:
    """(len(case.hr_faces),) bool: the object's faces (every HR face that is not a collar face)."""
    collar = {tuple(sorted(f)) for f in case.hr_collar[case.hr_collar_faces].tolist()}
    return np.array([tuple(sorted(f)) not in collar for f in case.hr_faces.tolist()], dtype=bool)


def terrain_object(case: synthetic.SyntheticCase) -> TerrainObject:
    """The case as collar.quality.check_terrain takes an integrated object."""
    return TerrainObject(TriMesh(case.hr_xyz, case.hr_faces), object_face_mask(case), case.outer_xy,
                         len(case.inner_xy))
