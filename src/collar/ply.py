"""The one PLY reader and writer of collar.

Reading uses plyfile with its fast paths (memory-mapped binary bodies, fixed triangle list
length); only when a face is not a triangle does it fall back to the general parser and
fan-triangulate convex polygons. Writing packs the header and one numpy buffer per element
ourselves, which is byte-identical to plyfile's output and far faster for list properties.

Vertex coordinates are always returned as float64. Known extra properties are kept:

- vertex: ``red green blue alpha`` (uint8), ``nx ny nz`` (float32)
- face: ``red green blue alpha`` (uint8)

Examples
--------
>>> import numpy as np, tempfile, os
>>> from collar.mesh import TriMesh
>>> m = TriMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1.5]]), np.array([[0, 1, 2]]))
>>> path = os.path.join(tempfile.mkdtemp(), "t.ply")
>>> write_ply(path, m)
>>> back = read_ply(path)
>>> bool((back.vertices == m.vertices).all() and (back.faces == m.faces).all())
True
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
import plyfile

from collar.errors import MeshError, PlyFormatError
from collar.mesh import TriMesh, degenerate_faces, validate_arrays

log = logging.getLogger(__name__)

#: extra vertex properties the database has columns for, with their PLY/numpy type
VERTEX_EXTRAS: dict[str, str] = {
    "red": "u1", "green": "u1", "blue": "u1", "alpha": "u1",
    "nx": "f4", "ny": "f4", "nz": "f4",
}
#: extra face properties the database has columns for
FACE_EXTRAS: dict[str, str] = {"red": "u1", "green": "u1", "blue": "u1", "alpha": "u1"}

_FACE_LIST_NAMES = ("vertex_indices", "vertex_index")
_PLY_TYPE = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
    "f4": "float", "f8": "double",
}


def read_ply(path: str | Path, *, drop_degenerate: bool = False) -> TriMesh:
    """Read a triangle mesh from an ASCII or binary (either endianness) PLY file.

    Parameters
    ----------
    path : path of the file.
    drop_degenerate : drop faces that repeat a vertex or have zero area instead of failing.

    Returns
    -------
    TriMesh with ``vertices`` (n, 3) float64, ``faces`` (m, 3) int64 and the known extra
    properties in ``vertex_data`` / ``face_data``.

    Raises
    ------
    PlyFormatError : missing file, not a PLY, truncated or malformed body, no vertex element.
    MeshError : NaN/inf coordinates, indices out of range, non-convex polygons, degenerate faces.
    """
    path = Path(path)
    if path.is_dir():
        raise PlyFormatError(f"{path}: is a folder, not a PLY file", hint="give the path of the .ply file in it")
    if not path.is_file():
        raise PlyFormatError(f"{path}: no such file")
    data = _parse(path)
    if "vertex" not in data:
        raise PlyFormatError(f"{path}: the PLY has no 'vertex' element")
    vert = data["vertex"].data
    names = vert.dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise PlyFormatError(f"{path}: vertex element lacks coordinate(s) {', '.join(missing)}")
    vertices = np.column_stack([np.asarray(vert[c], dtype=np.float64) for c in "xyz"])
    _warn_float32_georef(path, vert, vertices)
    vertex_data = {k: _extra(path, "vertex", k, vert[k], t) for k, t in VERTEX_EXTRAS.items() if k in names}
    dropped = [k for k in names if k not in "xyz" and k not in VERTEX_EXTRAS]
    if dropped:
        log.warning("%s: vertex properties not kept (no column for them): %s", path, ", ".join(dropped))

    faces = np.empty((0, 3), dtype=np.int64)
    face_data: dict[str, np.ndarray] = {}
    polygons: tuple[np.ndarray, np.ndarray] | None = None
    if "face" in data:
        faces, face_data, polygons = _faces(path, data["face"].data)
    try:
        validate_arrays(vertices, faces)
    except MeshError as exc:
        raise MeshError(f"{path}: {exc.message}", hint=exc.hint) from None
    if polygons is not None:
        _check_convex(path, vertices, *polygons)
    bad = degenerate_faces(faces) | _zero_area(vertices, faces)
    if bad.any():
        if not drop_degenerate:
            raise MeshError(
                f"{path}: {int(bad.sum())} degenerate faces (repeated vertex or zero area), "
                f"first is face {int(np.flatnonzero(bad)[0])}",
                hint="clean the mesh, or pass --drop-degenerate to drop them",
            )
        log.warning("%s: dropped %d degenerate faces", path, int(bad.sum()))
        faces = faces[~bad]
        face_data = {k: v[~bad] for k, v in face_data.items()}
    return TriMesh(vertices, faces, vertex_data, face_data)


def write_ply(path: str | Path, mesh: TriMesh, *, comments: list[str] | None = None) -> None:
    """Write ``mesh`` as a binary little-endian PLY.

    Vertices are written as ``double x, y, z`` followed by every ``vertex_data`` column in its
    own dtype; faces as ``uchar``-counted ``int`` ``vertex_indices`` followed by every
    ``face_data`` column. Column names become property names.
    """
    mesh.validate()
    n, m = mesh.n_vertices, mesh.n_faces
    if m and int(mesh.faces.max()) > np.iinfo(np.int32).max:
        raise MeshError("too many vertices for int32 face indices")
    vfields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    vfields += [(k, "<" + np.asarray(v).dtype.str[1:]) for k, v in mesh.vertex_data.items()]
    face_extras = [(k, "<" + np.asarray(v).dtype.str[1:]) for k, v in mesh.face_data.items()]
    fdt = np.dtype([("count", "u1"), ("vertex_indices", "<i4", (3,)), *face_extras])
    with open(path, "wb") as fh:
        fh.write(ply_header(n, vfields, m, face_extras, comments))
        for buf, a, b in _buffered(fh, np.dtype(vfields), n):
            buf["x"], buf["y"], buf["z"] = mesh.vertices[a:b].T
            for k, v in mesh.vertex_data.items():
                buf[k] = np.asarray(v)[a:b]
        for buf, a, b in _buffered(fh, fdt, m):
            buf["count"] = 3
            buf["vertex_indices"] = mesh.faces[a:b]
            for k, v in mesh.face_data.items():
                buf[k] = np.asarray(v)[a:b]


#: bytes of records :func:`write_ply` builds at a time, in one reused buffer: a whole body built
#: at once (transition.ply at 1 M collar vertices: 57 MB of vertices, 23 MB of faces) touched
#: that much fresh memory, 0.6-1.2 s of the export when the machine was slow to hand out pages
WRITE_BUFFER_BYTES = 16 << 20


def _buffered(fh: BinaryIO, dtype: np.dtype, n: int) -> Iterator[tuple[np.ndarray, int, int]]:
    """(buffer, a, b) for rows a..b of ``n`` records, in order; each buffer, once the caller has
    filled it, is written to ``fh`` before the next is handed out."""
    rows = max(1, WRITE_BUFFER_BYTES // dtype.itemsize)
    whole = np.empty(min(n, rows), dtype=dtype)
    for a in range(0, n, rows):
        b = min(a + rows, n)
        buf = whole[:b - a]
        yield buf, a, b
        fh.write(_raw(buf))


#: a block of faces for :func:`write_ply_streamed`: the (k, 3) corners, the lookup that maps them
#: to the file's vertex indices (None: they are the indices), and one value per face extra
#: (a scalar for the whole block, or a (k,) array)
FaceBlock = tuple[np.ndarray, "np.ndarray | None", tuple]

#: face records built at a time by :func:`write_ply_streamed` (one buffer, reused)
STREAM_CHUNK = 2_000_000


def write_ply_streamed(path: str | Path, n_vertices: int, vertex_blocks: Iterable[np.ndarray], n_faces: int,
                       face_blocks: Iterable[FaceBlock], face_extras: list[tuple[str, str]],
                       comments: list[str] | None = None) -> None:
    """Write a binary PLY from blocks, byte for byte what :func:`write_ply` writes for the mesh
    they concatenate to (``double x, y, z`` vertices, no vertex extras; triangles with
    ``face_extras``), without that mesh ever existing.

    Why: ``integrated.ply`` of a 1 M-vertex object in a 10 M-face terrain is 348 MB, most of it
    the terrain, which the caller holds already (memory-mapped from the terrain cache). Vertex
    blocks ((k, 3) float64, C order: slices of the terrain's points) go to the file as they are,
    no copy; face blocks are gathered through their lookup into one reused buffer of
    :data:`STREAM_CHUNK` records. So the cost is that of writing the bytes: profiled at that
    size, building the records took 0.21 s and gathering their corners 0.08 s, the write calls
    0.6 s when the machine's page cache took bytes fast and 7 s when it did not (see
    docs/performance.md, "Export"). A block count that disagrees with
    ``n_vertices`` / ``n_faces`` raises MeshError and removes the file (no half-written PLY).
    """
    if n_vertices - 1 > np.iinfo(np.int32).max:
        raise MeshError("too many vertices for int32 face indices")
    vfields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    fdt = np.dtype([("count", "u1"), ("vertex_indices", "<i4", (3,)), *face_extras])
    path = Path(path)
    try:
        with open(path, "wb") as fh:
            fh.write(ply_header(n_vertices, vfields, n_faces, face_extras, comments))
            wrote_v = _write_vertex_blocks(fh, vertex_blocks)
            wrote_f = _write_face_blocks(fh, face_blocks, fdt, [name for name, _ in face_extras], n_faces)
        if (wrote_v, wrote_f) != (n_vertices, n_faces):
            raise MeshError(f"{path}: the blocks held {wrote_v} vertices and {wrote_f} faces, the header "
                            f"says {n_vertices} and {n_faces}")
    except BaseException:
        path.unlink(missing_ok=True)
        raise


def _write_vertex_blocks(fh: BinaryIO, blocks: Iterable[np.ndarray]) -> int:
    """Each (k, 3) block's float64 bytes, written from the block itself; returns the rows."""
    rows = 0
    for block in blocks:
        b = np.ascontiguousarray(block, dtype="<f8")
        if b.ndim != 2 or b.shape[1] != 3:
            raise MeshError(f"a vertex block has shape {b.shape}, not (k, 3)")
        fh.write(_raw(b))
        rows += len(b)
    return rows


def _write_face_blocks(fh: BinaryIO, blocks: Iterable[FaceBlock], fdt: np.dtype, extras: list[str], n_faces: int) -> int:
    """Each block's face records, built in one reused buffer (of at most ``n_faces`` records);
    returns the faces written.

    Only the rows a block uses are touched: the count byte once per row of the buffer, a scalar
    extra again only when it changes (the integrated model's parts are long blocks of one part
    and one colour). Filling the whole 34 MB buffer for a 10 k model's 0.1 M faces cost 0.14 s
    profiled and 0.6 s of its export at load 5 (fresh pages came slowly)."""
    buf = np.empty(min(STREAM_CHUNK, n_faces), dtype=fdt)
    idx = buf["vertex_indices"]
    counted = 0  # leading rows whose count byte is set
    same = 0  # leading rows holding the scalar extras ``last``
    last: tuple | None = None
    rows = 0
    for faces, lookup, values in blocks:
        scalars = all(np.ndim(v) == 0 for v in values)
        if not scalars or values != last:
            same, last = 0, (values if scalars else None)
        for i in range(0, len(faces), STREAM_CHUNK):
            f = faces[i:i + STREAM_CHUNK]
            k = len(f)
            if k > counted:
                buf["count"][counted:k] = 3
                counted = k
            if k > same:
                for name, v in zip(extras, values, strict=True):
                    buf[name][same:k] = v if np.ndim(v) == 0 else v[i + same:i + k]
                same = k if scalars else 0
            _put_corners(idx[:k], f, lookup)
            fh.write(_raw(buf[:k]))
            rows += k
    return rows


def _put_corners(out: np.ndarray, faces: np.ndarray, lookup: np.ndarray | None) -> None:
    """``out[:] = lookup[faces]`` (or ``faces``) into the records' corner column: in one compiled
    pass for a chunk of :data:`collar.jit.COMPILED_FROM` faces or more (10 M faces: 0.03 s
    against 0.15 s for numpy's gather into a temporary and its strided copy, measured here)."""
    from collar.jit import COMPILED_FROM, HAVE_NUMBA

    if lookup is None:
        out[:] = faces
    elif HAVE_NUMBA and len(faces) >= COMPILED_FROM:
        from collar._ply_records import gather_corners

        gather_corners(lookup, np.ascontiguousarray(faces), out)
    else:
        out[:] = lookup[faces]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the corner gather for int32 and int64 faces into
    integrated.ply's records (``python -m collar.jit``)."""
    from collar._ply_records import gather_corners

    buf = np.zeros(1, dtype=[("count", "u1"), ("vertex_indices", "<i4", (3,)), *((c, "u1") for c in ("part", "red", "green", "blue"))])
    for dtype in (np.int32, np.int64):
        gather_corners(np.zeros(3, dtype=np.int32), np.array([[0, 1, 2]], dtype=dtype), buf["vertex_indices"])


def _raw(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, without copying them."""
    return a.reshape(-1).view(np.uint8).data


def ply_header(n_vertices: int, vertex_fields: list[tuple[str, str]], n_faces: int,
               face_extras: list[tuple[str, str]], comments: list[str] | None = None) -> bytes:
    """The header :func:`write_ply` writes: binary little-endian, ``vertex_fields`` (name, numpy
    dtype) per vertex, triangles as a ``uchar``-counted ``int`` list followed by ``face_extras``.
    Shared with streamed writers (:meth:`collar.integrate.Integration.write_ply`)."""
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in (comments or [])]
    lines.append(f"element vertex {n_vertices}")
    lines += [f"property {_ply_type(t)} {name}" for name, t in vertex_fields]
    lines.append(f"element face {n_faces}")
    lines.append("property list uchar int vertex_indices")
    lines += [f"property {_ply_type(t)} {name}" for name, t in face_extras]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def _ply_type(dtype_str: str) -> str:
    key = np.dtype(dtype_str).str[1:]
    if key not in _PLY_TYPE:
        raise MeshError(f"no PLY type for numpy dtype {dtype_str}")
    return _PLY_TYPE[key]


def _parse(path: Path) -> plyfile.PlyData:
    """Parse with the triangle fast path, falling back to variable-length faces."""
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic[:3] != b"ply":
        raise PlyFormatError(f"{path}: not a PLY file (it does not start with 'ply')")
    try:
        for name in _FACE_LIST_NAMES:
            try:
                return plyfile.PlyData.read(path, mmap=True, known_list_len={"face": {name: 3}})
            except plyfile.PlyElementParseError as exc:
                if "unexpected list length" in str(exc):
                    break  # polygons present: use the general parser below
                raise
            except KeyError:
                continue
        return plyfile.PlyData.read(path, mmap=True)
    except plyfile.PlyHeaderParseError as exc:
        raise PlyFormatError(f"{path}: malformed PLY header: {exc}") from None
    except plyfile.PlyElementParseError as exc:
        raise PlyFormatError(
            f"{path}: PLY body is truncated or malformed ({exc})",
            hint="the file may have been cut off during transfer; export it again",
        ) from None
    except (ValueError, EOFError, OverflowError) as exc:
        # OverflowError: an ASCII value that does not fit its declared type (a list count of 300 for uchar)
        raise PlyFormatError(f"{path}: PLY body is truncated or malformed ({exc})") from None


def _faces(
    path: Path, face: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray], tuple[np.ndarray, np.ndarray] | None]:
    """Triangles (m, 3) int64, their extra columns, and (flat indices, lengths) when polygons were fanned."""
    names = face.dtype.names or ()
    list_name = next((n for n in _FACE_LIST_NAMES if n in names), None)
    if list_name is None:
        raise PlyFormatError(f"{path}: face element has no vertex_indices list")
    face_data = {k: _extra(path, "face", k, face[k], t) for k, t in FACE_EXTRAS.items() if k in names}
    col = face[list_name]
    if col.dtype != object:  # fast path: (m, 3) array
        return np.asarray(col, dtype=np.int64).reshape(-1, 3), face_data, None
    return _fan_triangulate(path, col, face_data)


def _fan_triangulate(
    path: Path, lists: np.ndarray, face_data: dict[str, np.ndarray]
) -> tuple[np.ndarray, dict[str, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Fan-triangulate polygons from their first vertex; convexity is checked by the caller."""
    lengths = np.fromiter((len(p) for p in lists), dtype=np.int64, count=len(lists))
    if (lengths < 3).any():
        raise MeshError(f"{path}: {int((lengths < 3).sum())} faces have fewer than 3 vertices")
    flat = np.concatenate([np.asarray(p, dtype=np.int64) for p in lists]) if len(lists) else np.empty(0, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    ntri = lengths - 2
    owner = np.repeat(np.arange(len(lists)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    first = flat[starts[owner]]
    tris = np.column_stack([first, flat[starts[owner] + k + 1], flat[starts[owner] + k + 2]])
    npoly = int((lengths > 3).sum())
    if npoly:
        log.warning("%s: %d polygons with more than 3 vertices were fan-triangulated", path, npoly)
    return tris, {k2: v[owner] for k2, v in face_data.items()}, (flat, lengths)


def _check_convex(path: Path, vertices: np.ndarray, flat: np.ndarray, lengths: np.ndarray) -> None:
    """Every corner of a convex polygon turns the same way about the polygon's normal."""
    if flat.size and (flat.min() < 0 or flat.max() >= len(vertices)):
        return  # index errors are reported by validate_arrays
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    pos = np.arange(len(flat)) - starts
    n = np.repeat(lengths, lengths)
    prev = flat[starts + (pos - 1) % n]
    nxt = flat[starts + (pos + 1) % n]
    p = vertices[flat]
    turn = np.cross(p - vertices[prev], vertices[nxt] - p)  # (k, 3)
    owner = np.repeat(np.arange(len(lengths)), lengths)
    normal = np.zeros((len(lengths), 3))
    np.add.at(normal, owner, np.cross(p, vertices[nxt]))  # Newell's normal
    bad = np.unique(owner[np.einsum("ij,ij->i", turn, normal[owner]) < 0])
    if len(bad):
        raise MeshError(
            f"{path}: {len(bad)} polygon faces are not convex (first: face {int(bad[0])}); "
            "only triangles and convex polygons can be loaded",
            hint="triangulate the mesh in your modelling tool before loading",
        )


def _zero_area(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces whose corners are collinear or coincident (3D cross product exactly zero).

    A face with non-zero plan area cannot be degenerate, so the 3D test runs only on the few
    faces whose plan cross product is zero (vertical faces and true degenerates).
    """
    if not len(faces):
        return np.zeros(0, dtype=bool)
    x, y = vertices[:, 0].copy(), vertices[:, 1].copy()
    i0, i1, i2 = (faces[:, k].copy() for k in range(3))  # contiguous: take() is fastest on these
    x0, y0 = x.take(i0), y.take(i0)
    plan = (x.take(i1) - x0) * (y.take(i2) - y0) - (y.take(i1) - y0) * (x.take(i2) - x0)
    bad = np.zeros(len(faces), dtype=bool)
    cand = np.flatnonzero(plan == 0.0)
    if len(cand):
        c = vertices.take(faces[cand], axis=0)
        bad[cand] = ~np.any(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]) != 0.0, axis=1)
    return bad


def _warn_float32_georef(path: Path, vert: np.ndarray, vertices: np.ndarray) -> None:
    if vert.dtype["x"].itemsize == 4 and len(vertices) and np.abs(vertices[:, :2]).max() > 1e5:
        log.warning(
            "%s: coordinates are float32 at magnitude %.0f: they carry only ~%.2g units of "
            "precision; export the mesh with double coordinates to keep millimetres",
            path, np.abs(vertices[:, :2]).max(), np.spacing(np.float32(np.abs(vertices[:, :2]).max())),
        )


def _extra(path: Path, element: str, name: str, values: np.ndarray, kind: str) -> np.ndarray:
    """An extra property as its column type, refusing values the type would silently change
    (a float red = 300.7 was stored as 44)."""
    src = np.asarray(values)
    if kind == "u1":
        if src.dtype.kind == "f" and len(src) and not (np.isfinite(src).all() and (src == np.round(src)).all()):
            raise MeshError(f"{path}: {element} property {name!r} holds non-integer values (e.g. {src[np.flatnonzero(src != np.round(src))[0]].item():g})",
                            hint="colour channels are integers 0..255")
        if len(src) and (src.min() < 0 or src.max() > 255):
            raise MeshError(f"{path}: {element} property {name!r} has values outside 0..255 "
                            f"(seen {src.min().item()}..{src.max().item()})", hint="colour channels are integers 0..255")
    elif kind == "f4" and src.dtype.kind == "f" and len(src) and not np.isfinite(src).all():
        raise MeshError(f"{path}: {element} property {name!r} contains NaN or infinity")
    return src.astype(kind)
