"""The bundled sample and the case folder format (``hr.ply``, ``lr.ply``, ``borders.geojson``, ``case.json``).

At run time collar needs only this: ``collar demo`` reads the small committed Minnesota fixture
under ``collar/samples/minnesota/``. The builders that make such cases from the shared DEMs, and
(re)build the fixture, are test and benchmark support (``collar_testing``, not installed with
collar).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse

from collar.errors import BorderError
from collar.mesh import TriMesh, edges_of
from collar.ply import read_ply

__all__ = [
    "Case",
    "bundled_sample_dir",
    "faces_inside_loops",
    "load_bundled_sample",
    "load_case",
    "shared_data_dir",
]


@dataclass
class Case:
    """One HR/LR/borders test case.

    Attributes
    ----------
    name : str
    hr : TriMesh
        HR patch, (n, 3) float64 vertices, (m, 3) int64 CCW faces.
    lr : TriMesh
        LR TIN, same CRS.
    hr_object_face : (m,) bool
        Zone A: HR faces inside the inner border(s).
    inner_loops : list of (k,) int64
        Each inner border as HR vertex indices, counter-clockwise, not repeating the first.
    outer_loop : (k,) int64 or None
        The outer border as HR vertex indices (CCW), or None for ``outer = auto``.
    borders : dict
        GeoJSON FeatureCollection (see ``collar_testing.cases.borders_geojson``).
    crs : str
    meta : dict
        Parameters, provenance, attribution, counts; JSON-serialisable.
    """

    name: str
    hr: TriMesh
    lr: TriMesh
    hr_object_face: NDArray[np.bool_]
    inner_loops: list[NDArray[np.int64]]
    outer_loop: NDArray[np.int64] | None
    borders: dict[str, Any]
    crs: str
    meta: dict[str, Any] = field(default_factory=dict)


def faces_inside_loops(faces: np.ndarray, loops: list[np.ndarray]) -> NDArray[np.bool_]:
    """Faces (m,) bool enclosed by CCW loops of mesh edges, found topologically.

    Seeds are the faces on the left of each loop edge (the face that has the directed edge
    ``(a, b)``); the fill spreads across every edge that is not a loop edge. Works for 3-D objects
    (overhangs) because no plan-view test is used.

    Raises
    ------
    BorderError
        If a loop edge is not an edge of a face with that direction.
    """
    faces = np.asarray(faces, dtype=np.int64)
    m = len(faces)
    he = edges_of(faces)  # (3m, 2), face of half-edge h is h // 3
    face_of = np.repeat(np.arange(m, dtype=np.int64), 3)
    n = int(faces.max()) + 1 if m else 0
    key = he[:, 0] * n + he[:, 1]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    lk = [np.stack([lp, np.roll(lp, -1)], 1) for lp in loops if len(lp)]
    if not lk:
        return np.zeros(m, dtype=bool)
    loop_edges = np.concatenate(lk).astype(np.int64)
    lkey = loop_edges[:, 0] * n + loop_edges[:, 1]
    pos = np.searchsorted(skey, lkey)
    ok = (pos < len(skey)) & (skey[np.minimum(pos, len(skey) - 1)] == lkey)
    if not ok.all():
        a, b = loop_edges[~ok][0]
        raise BorderError(
            f"{int((~ok).sum())} border segments are not HR edges with the border's orientation (first: {a}->{b})",
            hint="an inner border must be a counter-clockwise loop of HR mesh edges",
        )
    seeds = face_of[order[pos]]
    # face adjacency across non-border edges
    und = np.sort(he, axis=1)
    ukey = und[:, 0] * n + und[:, 1]
    border_und = np.sort(loop_edges, axis=1)
    border_key = np.unique(border_und[:, 0] * n + border_und[:, 1])
    free = ~np.isin(ukey, border_key)
    o2 = np.argsort(ukey[free], kind="stable")
    k2 = ukey[free][o2]
    f2 = face_of[free][o2]
    same = k2[1:] == k2[:-1]
    fa, fb = f2[:-1][same], f2[1:][same]
    g = sparse.coo_matrix((np.ones(len(fa), dtype=np.int8), (fa, fb)), shape=(m, m))
    _, label = sparse.csgraph.connected_components(g, directed=False)
    return np.isin(label, np.unique(label[seeds]))


def load_case(folder: str | os.PathLike[str]) -> Case:
    """Read a case folder (as ``collar_testing.cases.write_case`` writes it) (zone A recomputed from the inner borders)."""
    folder = Path(folder)
    hr = read_ply(folder / "hr.ply")
    lr = read_ply(folder / "lr.ply")
    borders = json.loads((folder / "borders.geojson").read_text())
    meta = json.loads((folder / "case.json").read_text()) if (folder / "case.json").is_file() else {}
    inner, outer = [], None
    for feat in borders["features"]:
        idx = feat["properties"].get("hr_vertex_index")
        if feat["properties"]["role"] == "inner":
            inner.append(np.array(idx, dtype=np.int64))
        elif idx is not None:
            outer = np.array(idx, dtype=np.int64)
    obj = faces_inside_loops(hr.faces, inner)
    crs = meta.get("crs", "")
    return Case(meta.get("name", folder.name), hr, lr, obj, inner, outer, borders, crs, meta)


def shared_data_dir() -> Path | None:
    """``$COLLAR_SHARED_DATA`` where set, else ``../shared/data`` beside the repository; None if absent."""
    env = os.environ.get("COLLAR_SHARED_DATA")
    folder = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return folder if folder.is_dir() else None


def bundled_sample_dir() -> Path:
    """Folder of the committed Minnesota fixture inside the package."""
    return Path(__file__).resolve().parent / "samples" / "minnesota"


def load_bundled_sample() -> Case:
    """The committed Minnesota fixture as a :class:`Case` (no shared data needed)."""
    return load_case(bundled_sample_dir())
