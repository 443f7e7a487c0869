"""Bulk data paths: binary COPY in and out, and fill-then-attach partitions."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import psycopg
from psycopg import sql

from collar.db.geometry import COPY_HEADER, copy_rows, parse_copy


def new_partition(conn: psycopg.Connection, s: sql.Identifier, parent: str, suffix: str, key: str, value: int) -> sql.Composed:
    """A bare table shaped like ``s.parent`` (no indexes yet: they are built once, after COPY)."""
    table = sql.SQL("{}.{}").format(s, sql.Identifier(f"{parent}_{suffix}"))
    conn.execute(sql.SQL("CREATE TABLE {} (LIKE {}.{} INCLUDING DEFAULTS INCLUDING CONSTRAINTS, CHECK ({} = {}))").format(
        table, s, sql.Identifier(parent), sql.Identifier(key), sql.Literal(value)))
    return table


def attach_partition(conn: psycopg.Connection, s: sql.Identifier, parent: str, table: sql.Composable, value: int) -> None:
    """Attach ``table``; indexes already built on it are adopted, missing ones are built now."""
    conn.execute(sql.SQL("ALTER TABLE {}.{} ATTACH PARTITION {} FOR VALUES IN ({})").format(
        s, sql.Identifier(parent), table, sql.Literal(value)))


def copy_in(conn: psycopg.Connection, table: sql.Composable, cols: list[tuple[str, str, Any]], chunk: int = 500_000,
            progress: Callable[[float], None] | None = None) -> None:
    """Binary COPY of column arrays (see :func:`collar.db.geometry.copy_rows`) into ``table``.

    ``progress`` gets the fraction of rows sent after each chunk. A column may be given as a
    function of (start, stop) returning that slice, so derived columns (EWKB geometries, triangle
    corners) exist one chunk at a time: a 10M-face LR would otherwise hold ~2 GB of them at once.
    """
    names = sql.SQL(", ").join(sql.Identifier(c[0]) for c in cols)
    n = next(len(v) for _, _, v in cols if not callable(v))
    with conn.cursor().copy(sql.SQL("COPY {} ({}) FROM STDIN (FORMAT binary)").format(table, names)) as cp:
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


def copy_out(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
             params: tuple | None = None) -> np.ndarray:
    """Run ``query`` through binary COPY TO and parse its fixed-width, NULL-free columns."""
    q = sql.SQL(query) if isinstance(query, str) else query
    buf = bytearray()
    with conn.cursor().copy(sql.SQL("COPY ({}) TO STDOUT (FORMAT binary)").format(q), params) as cp:
        for block in cp:
            buf += block
    return parse_copy(bytes(buf), cols)
