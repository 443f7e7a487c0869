"""The PLY reader/writer: formats, extra properties, polygons, and every input error."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import plyfile
import pytest

from collar.errors import MeshError, PlyFormatError
from collar.mesh import TriMesh
from collar.ply import read_ply, write_ply

GEO = np.array([[500000.123, 5820000.456, 101.001], [500001.789, 5820000.001, 102.5], [500000.5, 5820001.999, 99.75],
                [500002.25, 5820002.5, 100.0]])
TRIS = np.array([[0, 1, 2], [1, 3, 2]])


def _plyfile_write(path: Path, verts: np.ndarray, faces: list[list[int]], *, text: bool = False, byte_order: str = "<",
                   vdtype: str = "f8", colours: bool = False) -> None:
    vfields = [("x", vdtype), ("y", vdtype), ("z", vdtype)] + ([("red", "u1"), ("green", "u1"), ("blue", "u1")] if colours else [])
    v = np.empty(len(verts), dtype=vfields)
    v["x"], v["y"], v["z"] = verts.T
    if colours:
        v["red"], v["green"], v["blue"] = 10, 200, 30
    f = np.empty(len(faces), dtype=[("vertex_indices", "O")])
    for i, face in enumerate(faces):
        f["vertex_indices"][i] = np.array(face, dtype=np.int32)
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex"), plyfile.PlyElement.describe(f, "face")],
                    text=text, byte_order=byte_order).write(str(path))


@pytest.mark.parametrize("text,byte_order", [(True, "="), (False, "<"), (False, ">")])
def test_reads_ascii_and_both_endiannesses(tmp_path: Path, text: bool, byte_order: str) -> None:
    p = tmp_path / "m.ply"
    _plyfile_write(p, GEO, TRIS.tolist(), text=text, byte_order=byte_order)
    m = read_ply(p)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    if text:
        np.testing.assert_allclose(m.vertices, GEO, rtol=0, atol=1e-6)
    else:
        assert (m.vertices == GEO).all()  # bit-exact, millimetres at 5.8e6 kept
    assert (m.faces == TRIS).all()


def test_float32_coordinates_are_widened_and_warned_about_when_georeferenced(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    p = tmp_path / "m.ply"
    _plyfile_write(p, GEO, TRIS.tolist(), vdtype="f4")
    with caplog.at_level(logging.WARNING):
        m = read_ply(p)
    assert m.vertices.dtype == np.float64
    assert (m.vertices == GEO.astype(np.float32).astype(np.float64)).all()
    assert "float32" in caplog.text


def test_write_then_read_is_exact_with_colours(tmp_path: Path) -> None:
    mesh = TriMesh(GEO, TRIS, {"red": np.array([1, 2, 3, 4], np.uint8), "green": np.zeros(4, np.uint8),
                               "blue": np.full(4, 255, np.uint8)}, {"red": np.array([7, 8], np.uint8)})
    p = tmp_path / "c.ply"
    write_ply(p, mesh)
    back = read_ply(p)
    assert (back.vertices == mesh.vertices).all() and (back.faces == mesh.faces).all()
    assert (back.vertex_data["red"] == [1, 2, 3, 4]).all() and (back.face_data["red"] == [7, 8]).all()
    # our packed writer and plyfile agree on the bytes plyfile reads
    data = plyfile.PlyData.read(str(p))
    assert data["vertex"].count == 4 and data["face"].count == 2


def test_write_in_small_buffers_writes_the_same_bytes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """write_ply builds its records a buffer at a time: buffers of one and three records write
    the bytes one buffer for everything writes, and they read back exactly."""
    import collar.ply as ply

    mesh = TriMesh(GEO, TRIS, {"red": np.array([1, 2, 3, 4], np.uint8), "nx": np.linspace(0, 1, 4).astype(np.float32)},
                   {"red": np.array([7, 8], np.uint8)})
    write_ply(tmp_path / "whole.ply", mesh, comments=["c"])
    for records in (1, 3):
        monkeypatch.setattr(ply, "WRITE_BUFFER_BYTES", records * 13)  # 13 B: one face record here
        write_ply(tmp_path / f"by{records}.ply", mesh, comments=["c"])
        assert (tmp_path / f"by{records}.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()
    back = read_ply(tmp_path / "by1.ply")
    assert (back.vertices == mesh.vertices).all() and (back.faces == mesh.faces).all()
    assert (back.vertex_data["nx"] == mesh.vertex_data["nx"]).all() and (back.face_data["red"] == [7, 8]).all()


def test_colours_from_other_writers_are_kept(tmp_path: Path) -> None:
    p = tmp_path / "m.ply"
    _plyfile_write(p, GEO, TRIS.tolist(), colours=True)
    m = read_ply(p)
    assert set(m.vertex_data) == {"red", "green", "blue"} and (m.vertex_data["green"] == 200).all()


def test_convex_quads_are_fan_triangulated_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    p = tmp_path / "q.ply"
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    _plyfile_write(p, square, [[0, 1, 2, 3], [1, 4, 2]])
    with caplog.at_level(logging.WARNING):
        m = read_ply(p)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]
    assert "fan-triangulated" in caplog.text


def test_non_convex_polygon_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "nc.ply"
    dart = np.array([[0, 0, 0], [2, 1, 0], [4, 0, 0], [2, 3, 0]], float)  # reflex at vertex 1 seen from 0
    _plyfile_write(p, dart, [[1, 2, 3, 0]])
    with pytest.raises(MeshError, match="not convex"):
        read_ply(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(PlyFormatError, match="no such file"):
        read_ply(tmp_path / "nope.ply")


def test_not_a_ply(tmp_path: Path) -> None:
    p = tmp_path / "x.ply"
    p.write_text("solid stl\n")
    with pytest.raises(PlyFormatError, match="not a PLY"):
        read_ply(p)


def test_truncated_binary_body(tmp_path: Path) -> None:
    p = tmp_path / "t.ply"
    write_ply(p, TriMesh(GEO, TRIS))
    p.write_bytes(p.read_bytes()[:-7])
    with pytest.raises(PlyFormatError, match="truncated"):
        read_ply(p)


def test_ascii_value_too_large_for_its_type(tmp_path: Path) -> None:
    p = tmp_path / "o.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty double x\nproperty double y\nproperty double z\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n300\n")
    with pytest.raises(PlyFormatError, match="truncated or malformed"):
        read_ply(p)


def test_nan_coordinates(tmp_path: Path) -> None:
    p = tmp_path / "n.ply"
    bad = GEO.copy()
    bad[2, 1] = np.nan
    _plyfile_write(p, bad, TRIS.tolist())
    with pytest.raises(MeshError, match="NaN or infinite.*vertex 2"):
        read_ply(p)


def test_face_index_out_of_range(tmp_path: Path) -> None:
    p = tmp_path / "o.ply"
    _plyfile_write(p, GEO, [[0, 1, 2], [1, 3, 9]])
    with pytest.raises(MeshError, match="outside 0..3"):
        read_ply(p)


def test_degenerate_faces_are_counted_and_can_be_dropped(tmp_path: Path) -> None:
    p = tmp_path / "d.ply"
    _plyfile_write(p, GEO, [[0, 1, 2], [1, 1, 2], [0, 0, 3], [1, 3, 2]])
    with pytest.raises(MeshError, match="2 degenerate faces"):
        read_ply(p)
    m = read_ply(p, drop_degenerate=True)
    assert m.faces.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_real_range_scan_reads_fast_path(shared_data: Path) -> None:
    m = read_ply(shared_data / "scan_face000.ply")
    assert m.n_vertices == 85849 and m.n_faces == 166259
    assert np.isfinite(m.vertices).all()
