"""db.bulk.copy_out: rows of a query as numpy columns, in the query's order, NULLs refused.

Both paths are exercised: the packed one (one aggregate per column) and the COPY stream a
result over ``PACKED_MAX_ROWS`` rows takes, whose batches are made smaller than the result here.
"""

from __future__ import annotations

import numpy as np
import psycopg
import pytest

from collar.db import bulk
from collar.db.bulk import copy_out, copy_out_stream

COLS = [("id", "int4"), ("big", "int8"), ("small", "int2"), ("x", "float8"), ("f", "float4")]
QUERY = ("SELECT g, g::int8 * 3000000000, (g % 30000)::int2, (g * 0.5 + 5e6)::float8, (g / 7.0)::float4 "
         "FROM generate_series(1, 5000) g ORDER BY (g * 7919) % 5003, g")


def _expected() -> np.ndarray:
    g = np.arange(1, 5001)
    g = g[np.lexsort((g, (g * 7919) % 5003))]
    return g


@pytest.mark.parametrize("path", ["packed", "streamed", "streamed after a low estimate"])
def test_rows_come_in_the_query_order_with_their_types(db: psycopg.Connection, monkeypatch: pytest.MonkeyPatch,
                                                       path: str) -> None:
    query = QUERY
    if path != "packed":
        monkeypatch.setattr(bulk, "PACKED_MAX_ROWS", 100)
        monkeypatch.setattr(bulk, "PARSE_BATCH_BYTES", 1000)  # many batches, rows split across blocks
    if path == "streamed after a low estimate":  # the planner expects ~5 rows: packed, then found too many
        query = QUERY.replace("generate_series(1, 5000) g", "generate_series(1, 5000) g WHERE g % 7 = (g + 7) % 7")
    got = copy_out(db, query, COLS)
    g = _expected()
    assert got.dtype.names == ("id", "big", "small", "x", "f")
    assert np.array_equal(got["id"], g)
    assert np.array_equal(got["big"], g.astype(np.int64) * 3_000_000_000)
    assert np.array_equal(got["small"], (g % 30000).astype(np.int16))
    assert np.array_equal(got["x"], g * 0.5 + 5e6)  # float8 bit for bit
    assert np.array_equal(got["f"], (g / 7.0).astype(np.float32))


def test_a_result_expected_over_the_packed_limit_is_counted_not_packed(db: psycopg.Connection,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """When the planner expects more rows than the packed path takes, they are counted first and
    streamed: the packing aggregate never runs (it built up to 32 M rows only to drop them)."""
    monkeypatch.setattr(bulk, "PACKED_MAX_ROWS", 100)

    def never(*a: object, **k: object) -> list:
        raise AssertionError("the packed aggregate ran for a result known to exceed PACKED_MAX_ROWS")

    monkeypatch.setattr(bulk, "_fetch_packed", never)
    got = copy_out(db, QUERY, COLS)  # generate_series: estimated 1000 rows, 5000 counted
    assert np.array_equal(got["id"], _expected())


def test_a_small_result_expected_small_is_not_counted(db: psycopg.Connection, monkeypatch: pytest.MonkeyPatch) -> None:
    """The count is paid only where the estimate is large: a fetch stays one query plus an EXPLAIN."""
    def never(*a: object, **k: object) -> int:
        raise AssertionError("counted a result the planner expects to be small")

    monkeypatch.setattr(bulk, "_count_capped", never)
    got = copy_out(db, QUERY, COLS)
    assert np.array_equal(got["id"], _expected())


def test_order_restored_from_a_key_column(db: psycopg.Connection) -> None:
    """With ``key`` no ordinal travels: the order is that of the key column, ascending."""
    got = copy_out(db, "SELECT g, g * 2.0 FROM generate_series(1, 3000) g ORDER BY g DESC",
                   [("id", "int4"), ("x", "float8")], key="id")
    assert np.array_equal(got["id"], np.arange(1, 3001)) and np.array_equal(got["x"], np.arange(1, 3001) * 2.0)


@pytest.mark.parametrize("fetch", [copy_out, copy_out_stream])
def test_nulls_and_empty_results(db: psycopg.Connection, fetch) -> None:
    with pytest.raises(ValueError, match="NULL"):
        fetch(db, "SELECT g, CASE WHEN g = 3 THEN NULL ELSE g END FROM generate_series(1, 5) g",
              [("a", "int4"), ("b", "int4")])
    empty = fetch(db, "SELECT 1::int8, 2.0::float8 WHERE false", [("a", "int8"), ("b", "float8")])
    assert len(empty) == 0 and empty.dtype.names == ("a", "b")


def test_jit_setting_comes_back(db: psycopg.Connection) -> None:
    """The fetch turns JIT off for itself only."""
    db.execute("SET jit = on")
    copy_out(db, QUERY, COLS)
    assert db.execute("SHOW jit").fetchone()[0] == "on"
    with pytest.raises(ValueError):
        copy_out(db, "SELECT NULL::int4", [("a", "int4")])
    assert db.execute("SHOW jit").fetchone()[0] == "on"


def test_ranges_come_in_key_order_and_skip_nothing(db: psycopg.Connection) -> None:
    """Ranges of 7 over keys with gaps (a filtered query): every row once, ascending, the last range short."""
    query = ("SELECT g, g * 0.25 + 5e6 FROM generate_series(1, 100) g "
             "WHERE g %% 3 <> 0 AND g >= %(range_lo)s AND g < %(range_hi)s ORDER BY g DESC")
    parts = list(bulk.copy_out_ranges(db, query, [("id", "int4"), ("x", "float8")], {}, key="id", lo=1, hi=100, step=7))
    assert len(parts) == 15  # 1..100 in ranges of 7
    got = np.concatenate(parts)
    want = np.array([g for g in range(1, 101) if g % 3])
    assert np.array_equal(got["id"], want) and np.array_equal(got["x"], want * 0.25 + 5e6)
