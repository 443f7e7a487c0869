"""Bounded fuzzing of the two readers of user files: whatever the bytes, ``read_ply`` and
``read_geojson`` either return a mesh / borders or raise collar's own error (one line for the
CLI) -- never another exception."""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np
import plyfile
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from collar.borders import read_geojson
from collar.errors import CollarError
from collar.ply import read_ply

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_TMP = Path(tempfile.mkdtemp(prefix="collar-fuzz-"))


def _read_bytes(data: bytes) -> None:
    path = _TMP / "fuzz.ply"
    path.write_bytes(data)
    try:
        mesh = read_ply(path)
    except CollarError as exc:
        assert exc.one_line() and "\n" not in exc.one_line()
        return
    assert mesh.vertices.dtype == np.float64 and mesh.faces.shape[1] == 3
    assert np.isfinite(mesh.vertices).all()
    if len(mesh.faces):
        assert 0 <= mesh.faces.min() and mesh.faces.max() < len(mesh.vertices)


def _good_ply(binary: bool) -> bytes:
    v = np.array([(0.0, 0.0, 0.0, 10), (1.0, 0.0, 0.5, 20), (1.0, 1.0, 1.0, 30), (0.0, 1.0, 0.2, 40)],
                 dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1")])
    f = np.array([([0, 1, 2],), ([0, 2, 3],)], dtype=[("vertex_indices", "i4", (3,))])
    buf = io.BytesIO()
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")],
                    text=not binary).write(buf)
    return buf.getvalue()


@FUZZ
@given(binary=st.booleans(), cut=st.integers(0, 400), flips=st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)),
                                                                     max_size=6), tail=st.binary(max_size=40))
def test_mutated_ply_gives_only_collar_errors(binary: bool, cut: int, flips: list[tuple[int, int]], tail: bytes) -> None:
    data = bytearray(_good_ply(binary))
    for pos, byte in flips:
        if pos < len(data):
            data[pos] = byte
    _read_bytes(bytes(data[: max(cut, 1)] if cut < len(data) else data) + tail)


_TYPES = st.sampled_from(["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "float32"])


@FUZZ
@given(fmt=st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]),
       n_vertex=st.integers(0, 6), props=st.lists(st.sampled_from(["x", "y", "z", "red", "nx", "alpha"]), max_size=6),
       types=st.lists(_TYPES, min_size=6, max_size=6), n_face=st.integers(0, 4), list_name=st.sampled_from(
           ["vertex_indices", "vertex_index", "indices"]), body=st.one_of(st.binary(max_size=200), st.text(
           alphabet="0123456789 .-e\nnaif", max_size=200).map(str.encode)))
def test_generated_headers_and_bodies_give_only_collar_errors(fmt: str, n_vertex: int, props: list[str], types: list[str],
                                                              n_face: int, list_name: str, body: bytes) -> None:
    header = ["ply", f"format {fmt} 1.0", f"element vertex {n_vertex}"]
    header += [f"property {t} {p}" for p, t in zip(dict.fromkeys(props), types)]
    header += [f"element face {n_face}", f"property list uchar int {list_name}", "end_header"]
    _read_bytes(("\n".join(header) + "\n").encode() + body)


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=30,
)
_COORD = st.lists(st.one_of(st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                            st.text(max_size=2), st.none()), min_size=0, max_size=4)
_GEOM = st.one_of(
    _JSON,
    st.fixed_dictionaries({"type": st.sampled_from(["LineString", "Polygon", "Point", "MultiPolygon", 7]),
                           "coordinates": st.one_of(_JSON, st.lists(_COORD, max_size=8),
                                                    st.lists(st.lists(_COORD, max_size=8), max_size=3))}),
)
_FEATURE = st.one_of(_JSON, st.fixed_dictionaries({
    "type": st.sampled_from(["Feature", "feature", None]),
    "properties": st.one_of(_JSON, st.fixed_dictionaries({"role": st.sampled_from(["inner", "outer", " Inner ", "", 3, None]),
                                                          "auto": _JSON})),
    "geometry": _GEOM,
}))
_COLLECTION = st.one_of(_JSON, st.fixed_dictionaries({
    "type": st.sampled_from(["FeatureCollection", "Feature"]),
    "features": st.one_of(_JSON, st.lists(_FEATURE, max_size=4)),
}, optional={"crs": _JSON, "outer": _JSON}))


def _read_json(obj: object) -> None:
    try:
        borders = read_geojson(obj if isinstance(obj, dict) else json.dumps(obj, allow_nan=True), srid=25832)
    except CollarError as exc:
        assert exc.one_line() and "\n" not in exc.one_line()
        return
    for b in borders:
        assert b.auto or (b.coords.ndim == 2 and len(b.coords) >= 3 and np.isfinite(b.coords).all())


@FUZZ
@given(obj=_COLLECTION)
def test_generated_geojson_gives_only_collar_errors(obj: object) -> None:
    _read_json(obj)


@FUZZ
@given(text=st.text(max_size=120))
def test_any_text_as_geojson_gives_only_collar_errors(text: str) -> None:
    path = _TMP / "fuzz.geojson"
    path.write_text(text, encoding="utf-8")
    try:
        read_geojson(path)
    except CollarError:
        pass

