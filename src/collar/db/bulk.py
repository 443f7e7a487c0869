"""Bulk data paths: binary COPY in and out, and fill-then-attach partitions."""

from __future__ import annotations

from typing import Any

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
    # through model.attach_partition (SECURITY DEFINER): the loading or writing role owns the
    # partition but not the parent, and readers must see the new partition
    conn.execute("SELECT model.attach_partition(%s::regclass, %s::regclass, %s)",
                 (sql.SQL("{}.{}").format(s, sql.Identifier(parent)).as_string(conn), table.as_string(conn), value))


def copy_in(conn: psycopg.Connection, table: sql.Composable, cols: list[tuple[str, str, np.ndarray]], chunk: int = 500_000) -> None:
    """Binary COPY of column arrays (see :func:`collar.db.geometry.copy_rows`) into ``table``."""
    names = sql.SQL(", ").join(sql.Identifier(c[0]) for c in cols)
    n = len(cols[0][2])
    with conn.cursor().copy(sql.SQL("COPY {} ({}) FROM STDIN (FORMAT binary)").format(table, names)) as cp:
        # one COPY, fed in chunks so peak memory stays bounded for national-scale meshes
        for start in range(0, max(n, 1), chunk):
            body = copy_rows([(c, k, v[start:start + chunk]) for c, k, v in cols])
            if start:
                body = body[len(COPY_HEADER):]  # header only once
            if start + chunk < n:
                body = body[:-2]  # trailer only once
            cp.write(body)


def copy_out(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
             params: tuple | dict[str, Any] | None = None) -> np.ndarray:
    """Run ``query`` through binary COPY TO and parse its fixed-width, NULL-free columns."""
    q = sql.SQL(query) if isinstance(query, str) else query
    buf = bytearray()
    with conn.cursor().copy(sql.SQL("COPY ({}) TO STDOUT (FORMAT binary)").format(q), params) as cp:
        for block in cp:
            buf += block
    return parse_copy(bytes(buf), cols)
