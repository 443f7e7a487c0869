"""The database a benchmark measures in (shared by ``run.py`` and the suites run on their own).

Kept apart from ``run.py`` so a suite started as a script (``python bench/bench_transition.py``)
needs no import of the driver that imports it.
"""

from __future__ import annotations

BENCH_DB = "collar_bench"


def bench_dsn(dsn: str | None) -> tuple[str, bool]:
    """The database to measure in, and whether it is the bench's own (created fresh, dropped after).

    With ``--dsn`` / ``$COLLAR_DSN`` / ``PG*`` that database is used as is. Otherwise the embedded
    cluster is started and a fresh database ``collar_bench`` is made in it, so the figures do not
    depend on what is loaded in (or which migrations were applied to) the user's ``collar`` database.
    """
    import psycopg

    from collar.db.cluster import Cluster, default_data_dir
    from collar.db.connect import resolve_dsn, user_database_given

    url = resolve_dsn(dsn)
    if user_database_given(dsn):
        return url, False
    cluster = Cluster(default_data_dir())
    with psycopg.connect(cluster.url("postgres"), autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{BENCH_DB}"')
        conn.execute(f'CREATE DATABASE "{BENCH_DB}"')
    return cluster.url(BENCH_DB), True


def drop_bench_db() -> None:
    import psycopg

    from collar.db.cluster import Cluster, default_data_dir

    with psycopg.connect(Cluster(default_data_dir()).url("postgres"), autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{BENCH_DB}"')
