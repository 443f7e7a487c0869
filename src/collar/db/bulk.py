"""Bulk data paths: binary COPY in and out, and fill-then-attach partitions."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import psycopg
from psycopg import pq, sql
from psycopg.copy import QueuedLibpqWriter

from collar.db.geometry import COPY_HEADER, COPY_TRAILER, copy_row_array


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
            progress: Callable[[float], None] | None = None, *, freeze: bool = False) -> None:
    """Binary COPY of column arrays (see :func:`collar.db.geometry.copy_row_array`) into ``table``.

    ``progress`` gets the fraction of rows sent after each chunk. A column may be given as a
    function of (start, stop) returning that slice, so derived columns (EWKB geometries, triangle
    corners) exist one chunk at a time: a 10M-face LR would otherwise hold ~2 GB of them at once.

    ``freeze``: ``COPY ... FREEZE``, for a table created in the current (sub)transaction (a fresh
    partition): its rows are written frozen and all-visible. Without it the first scan after the
    COPY (the first index build) set the hint bit of every row and so wrote the whole table out
    again, and a later anti-wraparound vacuum would rewrite it once more.
    """
    names = sql.SQL(", ").join(sql.Identifier(c[0]) for c in cols)
    n = next(len(v) for _, _, v in cols if not callable(v))
    cur = conn.cursor()
    options = sql.SQL("FORMAT binary, FREEZE" if freeze else "FORMAT binary")
    # a writer thread sends a chunk while the next one is packed here (packing and sending were
    # each ~half of a 1M-face COPY, one after the other)
    with cur.copy(sql.SQL("COPY {} ({}) FROM STDIN ({})").format(table, names, options),
                  writer=QueuedLibpqWriter(cur)) as cp:
        # one COPY, fed in chunks so peak memory stays bounded for national-scale meshes
        cp.write(COPY_HEADER)
        for start in range(0, max(n, 1), chunk):
            stop = min(start + chunk, n)
            rows = copy_row_array([(c, k, v(start, stop) if callable(v) else v[start:stop]) for c, k, v in cols])
            cp.write(rows.view(np.uint8).data)  # the rows as laid out, no bytes copy of them
            del rows
            if progress:
                progress(stop / n if n else 1.0)
        cp.write(COPY_TRAILER)


#: rows fetched packed (one bytea per column, see :func:`copy_out`); a result with more comes
#: through the COPY stream instead. 32 M rows keep each packed int8 column at 256 MB, well under
#: PostgreSQL's 1 GB per value and modest in the server's memory.
PACKED_MAX_ROWS = 32_000_000
#: bytes of COPY data parsed at a time on the streamed path: bounds the raw buffer beside the
#: parsed arrays
PARSE_BATCH_BYTES = 32 << 20
#: key values per query of :func:`copy_out_ranges` (2 M terrain faces: 32 MB packed)
RANGE_ROWS = 2_000_000
_SEND = {"int2": "int2send", "int4": "int4send", "int8": "int8send", "float4": "float4send", "float8": "float8send"}
_BIG_ENDIAN = {"int2": ">i2", "int4": ">i4", "int8": ">i8", "float4": ">f4", "float8": ">f8"}
_NATIVE = {"int2": "i2", "int4": "i4", "int8": "i8", "float4": "f4", "float8": "f8"}
_NULLS = ("fetch needs NULL-free fixed-width columns of the kinds given: column {} has NULLs or another type "
          "(coalesce it, cast it)")


def copy_out(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
             params: tuple | dict | None = None, *, key: str | None = None) -> np.ndarray:
    """Rows of ``query`` (fixed-width, NULL-free numeric columns, in its order) as a structured array.

    The server packs each column into one bytea (``string_agg`` of its binary send form over the
    query's rows, in one plain aggregate), parsed here with ``np.frombuffer``: no per-row work
    on this side. A binary COPY TO arrives as one message per row, which psycopg reads at
    ~2 µs of Python each (1 M LR faces: 2.9 s streamed, 1.3 s packed, same run). A row ordinal
    travels along, so the order survives whatever plan the aggregate gets. The former packing
    grouped rows in chunks by their ordinal, which made the server sort them again (on disk past
    ``work_mem``): fetch grew 11.1x from 100 k to 1 M collar vertices against COPY's 5.7x.
    Results over :data:`PACKED_MAX_ROWS` rows come through the COPY stream instead
    (:func:`copy_out_stream`), so no value nears PostgreSQL's 1 GB limit; when the planner
    expects that many the rows are counted first, so no packed result is built only to be
    dropped (it was, up to 32 M rows of it).

    ``key``: a column of the result whose values ascend in the query's order (its ORDER BY
    column, unique); the order is then restored from it and no ordinal is numbered (the
    window that numbers 10 M rows costs ~2 s of the server's time).
    """
    q = sql.SQL(query) if isinstance(query, str) else query
    names = [f"c{i}" for i in range(len(cols))]
    aggs = [sql.SQL("string_agg({}(q.{}), ''::bytea)").format(sql.SQL(_SEND[kind]), sql.Identifier(n))
            for n, (_, kind) in zip(names, cols)]
    nulls = [sql.SQL("count(*) FILTER (WHERE q.{} IS NULL)").format(sql.Identifier(n)) for n in names]
    ordinal = sql.SQL("''::bytea" if key else "string_agg(int8send(q.__ord), ''::bytea)")
    numbered = sql.SQL("" if key else ", row_number() OVER () AS __ord")
    packed = sql.SQL(
        "SELECT count(*), {ordinal}, {aggs}, {nulls} "
        "FROM (SELECT s.*{numbered} FROM ({query}) AS s({names}) LIMIT {cap}) q").format(
        ordinal=ordinal, numbered=numbered, aggs=sql.SQL(", ").join(aggs), nulls=sql.SQL(", ").join(nulls), query=q,
        names=sql.SQL(", ").join(map(sql.Identifier, names)), cap=sql.Literal(PACKED_MAX_ROWS + 1))
    if _may_exceed_packed(conn, q, params) and _count_capped(conn, q, params) > PACKED_MAX_ROWS:
        return copy_out_stream(conn, q, cols, params)  # counted first: no packed result built to be dropped
    row = _fetch_packed(conn, packed, params)
    n, k = int(row[0]), len(cols)
    if n > PACKED_MAX_ROWS:  # the planner expected fewer: the packed rows were built for nothing
        return copy_out_stream(conn, q, cols, params)
    for (name, _), nulls_in in zip(cols, row[2 + k:]):
        if nulls_in:
            raise ValueError(_NULLS.format(name))
    out = np.empty(n, dtype=[(name, _NATIVE[kind]) for name, kind in cols])
    if n == 0:
        return out
    for i, (name, kind) in enumerate(cols):
        out[name] = np.frombuffer(row[2 + i], _BIG_ENDIAN[kind])
        row[2 + i] = None
    ords = out[key] if key else np.frombuffer(row[1], ">i8")
    if not (np.diff(ords) > 0).all():
        out = out[np.argsort(ords, kind="stable")]
    return out


def _fetch_packed(conn: psycopg.Connection, packed: sql.Composed, params: tuple | dict | None) -> list:
    """The one row of the packing aggregate, as a list (each column is dropped once parsed:
    never all of them twice). The cursor is closed before returning: libpq's copy of the
    packed columns is freed before they are parsed (with it they would exist three times at
    once: libpq's result, Python's bytes, the array)."""
    with _no_jit(conn), conn.cursor(binary=True) as cur:
        got = cur.execute(packed, params).fetchone()
    assert got is not None  # a plain aggregate returns one row
    return list(got)


def _may_exceed_packed(conn: psycopg.Connection, q: sql.Composable, params: tuple | dict | None) -> bool:
    """Whether the planner expects more than half of :data:`PACKED_MAX_ROWS` rows from ``q``
    (one EXPLAIN, ~1 ms): only then is it worth counting the rows before packing them."""
    with conn.cursor() as cur:
        got = cur.execute(sql.SQL("EXPLAIN (FORMAT JSON) {}").format(q), params).fetchone()
    plan: Any = got[0] if got else None
    if isinstance(plan, str):
        plan = json.loads(plan)
    try:
        return float(plan[0]["Plan"]["Plan Rows"]) > PACKED_MAX_ROWS / 2
    except (TypeError, KeyError, IndexError):
        return True  # no estimate: count


def _count_capped(conn: psycopg.Connection, q: sql.Composable, params: tuple | dict | None) -> int:
    """Rows of ``q``, counted up to one past :data:`PACKED_MAX_ROWS`."""
    with _no_jit(conn), conn.cursor() as cur:
        got = cur.execute(sql.SQL("SELECT count(*) FROM (SELECT 1 FROM ({}) AS s LIMIT {}) AS c").format(
            q, sql.Literal(PACKED_MAX_ROWS + 1)), params).fetchone()
    return int(got[0]) if got else 0


def copy_out_ranges(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
                    params: dict, *, key: str, lo: int, hi: int, step: int | None = None) -> Iterator[np.ndarray]:
    """:func:`copy_out` of ``query`` for key values ``lo``..``hi`` in ranges of ``step``, in order.

    ``query`` filters on ``%(range_lo)s <= key < %(range_hi)s`` (its ``key`` column, unique);
    each range is one :func:`copy_out`. A caller filling its own arrays range by range never
    holds the packed result of the whole query beside its parse: for the 10 M faces of a
    terrain that transient was ~0.3 GB (the peak of ``collar run --lr-model`` at 1 M).
    ``step`` defaults to :data:`RANGE_ROWS`.
    """
    step = step or RANGE_ROWS
    for start in range(lo, hi + 1, step):
        yield copy_out(conn, query, cols, {**params, "range_lo": start, "range_hi": min(start + step, hi + 1)}, key=key)


def copy_out_stream(conn: psycopg.Connection, query: sql.Composable | str, cols: list[tuple[str, str]],
                    params: tuple | dict | None = None) -> np.ndarray:
    """The same rows through a plain binary COPY TO (also the bench's baseline: what COPY alone costs).

    Parsed with numpy in batches of :data:`PARSE_BATCH_BYTES` (fixed-width rows: a structured
    view), so the raw bytes never pile up beside the parsed arrays.
    """
    q = sql.SQL(query) if isinstance(query, str) else query
    wire = np.dtype([("nfields", ">i2")] + [f for name, kind in cols
                                             for f in ((f"{name}__len", ">i4"), (name, _BIG_ENDIAN[kind]))])
    native = np.dtype([(name, _NATIVE[kind]) for name, kind in cols])
    parts: list[np.ndarray] = []
    buf = bytearray()
    start = len(COPY_HEADER)  # the header arrives once, before the first row
    with _no_jit(conn), conn.cursor().copy(sql.SQL("COPY ({}) TO STDOUT (FORMAT binary)").format(q), params) as cp:
        for block in cp:
            buf += block
            if len(buf) >= PARSE_BATCH_BYTES:
                buf = _parse_batch(buf, start, wire, native, cols, parts)
                start = 0
    rest = buf[start:]
    if len(rest) < 2 or bytes(rest[-2:]) != COPY_TRAILER:
        raise ValueError("COPY data ended without its trailer")
    _parse_batch(rest[:-2], 0, wire, native, cols, parts, final=True)
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


@contextmanager
def _no_jit(conn: psycopg.Connection) -> Iterator[None]:
    """PostgreSQL's JIT off for one fetch: a fetch is a scan and a join, which JIT compiles for
    0.1–0.25 s on every call (most of a 100 k-vertex fetch) and does not speed up. The session's
    setting comes back after; a failed transaction takes the change back with it."""
    prev = conn.execute("SELECT current_setting('jit'), set_config('jit', 'off', false)").fetchone()
    try:
        yield
    finally:
        if prev and prev[0] != "off" and conn.info.transaction_status != pq.TransactionStatus.INERROR:
            conn.execute("SELECT set_config('jit', %s, false)", (prev[0],))


def _parse_batch(buf: bytearray, start: int, wire: np.dtype, native: np.dtype, cols: list[tuple[str, str]],
                 parts: list[np.ndarray], *, final: bool = False) -> bytearray:
    """Parse the whole rows of ``buf[start:]`` into ``parts`` (native byte order); return the rest."""
    n = (len(buf) - start) // wire.itemsize
    end = start + n * wire.itemsize
    rows = np.frombuffer(buf, dtype=wire, count=n, offset=start)
    if n:
        for name, _ in cols:
            if (rows[f"{name}__len"] != wire[name].itemsize).any():
                raise ValueError(_NULLS.format(name))
    if (n and (rows["nfields"] != len(cols)).any()) or (final and end != len(buf)):
        raise ValueError("COPY data has NULLs, variable-width fields or rows of another shape: fetch needs "
                         "NULL-free fixed-width columns (coalesce them)")
    out = np.empty(n, dtype=native)
    for name, _ in cols:
        out[name] = rows[name]
    parts.append(out)
    return buf[end:]
