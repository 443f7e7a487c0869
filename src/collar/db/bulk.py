"""Bulk data paths: binary COPY in and out, and fill-then-attach partitions."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import psycopg
from psycopg import sql
from psycopg.copy import QueuedLibpqWriter

from collar.db.geometry import COPY_HEADER, copy_rows, parse_copy


def new_partition(conn: psycopg.Connection, s: sql.Identifier, parent: str, suffix: str, key: str, value: int) -> sql.Composed:
    """A bare table shaped like ``s.parent`` (no indexes yet: they are built once, after COPY)."""
    table = sql.SQL("{}.{}").format(s, sql.Identifier(f"{parent}_{suffix}"))
    conn.execute(sql.SQL("CREATE TABLE {} (LIKE {}.{} INCLUDING DEFAULTS INCLUDING CONSTRAINTS, CHECK ({} = {}))").format(
        table, s, sql.Identifier(parent), sql.Identifier(key), sql.Literal(value)))
    return table


def attach_partition(conn: psycopg.Connection, s: sql.Identifier, parent: str, table: sql.Composable, value: int) -> None:
    """Attach ``table``; indexes already built on it are adopted, missing ones are built now."""
    # through model.attach_partition (SECURITY DEFINER): the loading or writing role owns the
    # partition but not the parent, and readers must see the new partition
    conn.execute("SELECT model.attach_partition(%s::regclass, %s::regclass, %s)",
                 (sql.SQL("{}.{}").format(s, sql.Identifier(parent)).as_string(conn), table.as_string(conn), value))


def copy_in(conn: psycopg.Connection, table: sql.Composable, cols: list[tuple[str, str, Any]], chunk: int = 500_000,
            progress: Callable[[float], None] | None = None) -> None:
    """Binary COPY of column arrays (see :func:`collar.db.geometry.copy_rows`) into ``table``.

    ``progress`` gets the fraction of rows sent after each chunk. A column may be given as a
    function of (start, stop) returning that slice, so derived columns (EWKB geometries, triangle
    corners) exist one chunk at a time: a 10M-face LR would otherwise hold ~2 GB of them at once.
    """
    names = sql.SQL(", ").join(sql.Identifier(c[0]) for c in cols)
    n = next(len(v) for _, _, v in cols if not callable(v))
    cur = conn.cursor()
    # a writer thread sends a chunk while the next one is packed here (packing and sending were
    # each ~half of a 1M-face COPY, one after the other)
    with cur.copy(sql.SQL("COPY {} ({}) FROM STDIN (FORMAT binary)").format(table, names),
                  writer=QueuedLibpqWriter(cur)) as cp:
        # one COPY, fed in chunks so peak memory stays bounded for national-scale meshes
        for start in range(0, max(n, 1), chunk):
            stop = min(start + chunk, n)
            body = copy_rows([(c, k, v(start, stop) if callable(v) else v[start:stop]) for c, k, v in cols])
            if start:
                body = body[len(COPY_HEADER):]  # header only once
            if stop < n:
                body = body[:-2]  # trailer only once
            cp.write(body)
            del body
            if progress:
                progress(stop / n if n else 1.0)


#: rows per fetched blob: bounds each aggregate (PostgreSQL values are capped at 1 GB) and the
#: server's memory for it
FETCH_CHUNK_ROWS = 4_000_000
_SEND = {"int2": "int2send", "int4": "int4send", "int8": "int8send", "float4": "float4send", "float8": "float8send"}
_BIG_ENDIAN = {"int2": ">i2", "int4": ">i4", "int8": ">i8", "float4": ">f4", "float8": ">f8"}
_NATIVE = {"int2": "i2", "int4": "i4", "int8": "i8", "float4": "f4", "float8": "f8"}


def copy_out(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
             params: tuple | dict | None = None) -> np.ndarray:
    """Rows of ``query`` (fixed-width, NULL-free numeric columns, in its order) as a structured array.

    The server packs each column into one bytea per chunk of rows (``string_agg`` of the
    binary send form), parsed here with ``np.frombuffer``. A binary COPY TO cannot do this: it
    arrives as one protocol message per row, and psycopg's per-row read cost ~8 µs of Python
    each, 150 s for a 10M-face terrain, where this takes seconds. A row ordinal travels along,
    so the order survives whatever plan the aggregate gets.
    """
    q = sql.SQL(query) if isinstance(query, str) else query
    names = [f"c{i}" for i in range(len(cols))]
    aggs = [sql.SQL("string_agg({}(q.{}), ''::bytea)").format(sql.SQL(_SEND[kind]), sql.Identifier(n))
            for n, (_, kind) in zip(names, cols)]
    wrapped = sql.SQL(
        "SELECT (q.__ord - 1) / {chunk} AS part, string_agg(int8send(q.__ord), ''::bytea), {aggs} "
        "FROM (SELECT s.*, row_number() OVER () AS __ord FROM ({query}) AS s({names})) q "
        "GROUP BY 1 ORDER BY 1").format(chunk=sql.Literal(FETCH_CHUNK_ROWS), aggs=sql.SQL(", ").join(aggs),
                                        query=q, names=sql.SQL(", ").join(map(sql.Identifier, names)))
    parts = conn.cursor(binary=True).execute(wrapped, params).fetchall()
    ords = np.concatenate([np.frombuffer(r[1], ">i8") for r in parts]) if parts else np.empty(0, ">i8")
    out = np.empty(len(ords), dtype=[(name, _NATIVE[kind]) for name, kind in cols])
    for i, (name, kind) in enumerate(cols):
        col: np.ndarray = (np.concatenate([np.frombuffer(r[2 + i], _BIG_ENDIAN[kind]) for r in parts]) if parts
                           else np.empty(0, _BIG_ENDIAN[kind]))
        if len(col) != len(ords):
            raise ValueError(f"column {name} has NULLs: fetch needs NULL-free columns (coalesce them)")
        out[name] = col
    if len(ords) and not (np.diff(ords) > 0).all():
        out = out[np.argsort(ords, kind="stable")]
    return out


def copy_out_stream(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
                    params: tuple | None = None) -> np.ndarray:
    """The same rows through a plain binary COPY TO (the bench's baseline: what COPY alone costs)."""
    q = sql.SQL(query) if isinstance(query, str) else query
    buf = bytearray()
    with conn.cursor().copy(sql.SQL("COPY ({}) TO STDOUT (FORMAT binary)").format(q), params) as cp:
        for block in cp:
            buf += block
    return parse_copy(bytes(buf), cols)
