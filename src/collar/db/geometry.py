"""The one place geometry is converted between numpy arrays and PostGIS (EWKB, binary COPY).

All builders are vectorised: rows are numpy structured arrays laid out exactly as
PostgreSQL's binary COPY format expects (big-endian field headers, EWKB little-endian bodies).
"""

from __future__ import annotations

import numpy as np

COPY_HEADER = b"PGCOPY\n\xff\r\n\x00" + (0).to_bytes(4, "big") + (0).to_bytes(4, "big")
COPY_TRAILER = (-1).to_bytes(2, "big", signed=True)

_EWKB_Z = 0x80000000
_EWKB_SRID = 0x20000000
_POINT, _POLYGON = 1, 3
POINTZ_EWKB_SIZE = 1 + 4 + 4 + 24
TRIANGLEZ_EWKB_SIZE = 1 + 4 + 4 + 4 + 4 + 4 * 24

# PostgreSQL binary wire types for our column kinds
_PG_DTYPE = {"int2": ">i2", "int4": ">i4", "int8": ">i8", "float4": ">f4", "float8": ">f8"}


def pointz_ewkb(xyz: np.ndarray, srid: int) -> np.ndarray:
    """EWKB PointZ for each row of ``xyz`` (n, 3) float64, as an (n,) array of 33-byte records."""
    dt = np.dtype([("order", "u1"), ("type", "<u4"), ("srid", "<u4"), ("xyz", "<f8", (3,))])
    out = np.empty(len(xyz), dtype=dt)
    out["order"] = 1
    out["type"] = _POINT | _EWKB_Z | _EWKB_SRID
    out["srid"] = srid
    out["xyz"] = xyz
    return out.view(np.dtype((np.void, POINTZ_EWKB_SIZE)))


def trianglez_ewkb(corners: np.ndarray, srid: int) -> np.ndarray:
    """EWKB PolygonZ (one closed ring of 4 points) for triangles ``corners`` (m, 3, 3) float64."""
    dt = np.dtype([
        ("order", "u1"), ("type", "<u4"), ("srid", "<u4"), ("nrings", "<u4"), ("npoints", "<u4"),
        ("ring", "<f8", (4, 3)),
    ])
    out = np.empty(len(corners), dtype=dt)
    out["order"] = 1
    out["type"] = _POLYGON | _EWKB_Z | _EWKB_SRID
    out["srid"] = srid
    out["nrings"] = 1
    out["npoints"] = 4
    out["ring"][:, :3] = corners
    out["ring"][:, 3] = corners[:, 0]
    return out.view(np.dtype((np.void, TRIANGLEZ_EWKB_SIZE)))


def copy_rows(columns: list[tuple[str, str, np.ndarray]]) -> bytes:
    """One binary-COPY body (header, rows, trailer) from column arrays.

    ``columns`` holds ``(name, kind, values)`` where kind is int2/int4/int8/float4/float8 or
    ``bytes`` (values an (n,) fixed-size void array, e.g. from :func:`pointz_ewkb`). No NULLs.
    """
    return COPY_HEADER + copy_row_array(columns).tobytes() + COPY_TRAILER


#: rows of :func:`copy_row_array` filled at a time: a block of wide rows (a terrain face is
#: 271 bytes on the wire: 2 MB) stays in the CPU cache while each of its fields is written
PACK_BLOCK_ROWS = 8192


def copy_row_array(columns: list[tuple[str, str, np.ndarray]]) -> np.ndarray:
    """The rows of :func:`copy_rows` as a structured array laid out as the wire wants them
    (written as they are, without the header/trailer copies of the whole body).

    Filled one block of :data:`PACK_BLOCK_ROWS` rows at a time, each block's fields one after
    the other. Written field by field over the whole array, every field pass streamed all the
    rows through memory again: 2.05 s per 500 k terrain faces (31 fields), against 0.31 s in
    blocks, the bytes identical -- it had been most of a 10M-face load's COPY."""
    n = len(columns[0][2])
    fields: list[tuple] = [("nfields", ">i2")]
    for name, kind, values in columns:
        size = values.dtype.itemsize if kind == "bytes" else np.dtype(_PG_DTYPE[kind]).itemsize
        fields.append((f"{name}__len", ">i4"))
        fields.append((name, np.dtype((np.void, size)) if kind == "bytes" else _PG_DTYPE[kind]))
    rows = np.empty(n, dtype=fields)
    template = np.zeros((), dtype=fields)  # the field count and lengths, the same in every row
    template["nfields"] = len(columns)
    for name, _kind, _values in columns:
        template[f"{name}__len"] = rows.dtype[name].itemsize
    for start in range(0, n, PACK_BLOCK_ROWS):
        stop = min(start + PACK_BLOCK_ROWS, n)
        block = rows[start:stop]
        block[...] = template
        for name, _kind, values in columns:
            block[name] = values[start:stop]
    return rows


def parse_copy(data: bytes, columns: list[tuple[str, str]]) -> np.ndarray:
    """Parse a binary-COPY body of fixed-width, NULL-free numeric columns into a structured array."""
    fields: list[tuple[str, str]] = [("nfields", ">i2")]
    for name, kind in columns:
        fields += [(f"{name}__len", ">i4"), (name, _PG_DTYPE[kind])]
    dt = np.dtype(fields)
    body = memoryview(data)[len(COPY_HEADER): len(data) - 2]
    if len(body) % dt.itemsize:
        raise ValueError("COPY data has NULLs or variable-width fields")
    rows = np.frombuffer(body, dtype=dt)
    if len(rows) and (rows["nfields"] != len(columns)).any():
        raise ValueError("unexpected field count in COPY data")
    return rows
