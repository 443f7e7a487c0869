"""Test set-up: one throwaway PostGIS cluster per test session, one database per test.

The cluster is collar's own embedded cluster (``collar.db.cluster``) in a temporary folder,
started as the ``postgres`` user when the tests run as root (PostgreSQL refuses root). Every
test that asks for ``db`` gets a fresh database cloned from a template that already has
PostGIS, the migrations and the SQL functions, so tests cannot see each other's data.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import psycopg
import pytest
from pytest_postgresql import factories

from collar.db.cluster import Cluster

REPO = Path(__file__).resolve().parents[1]

_CLUSTER_DIR = Path(tempfile.gettempdir()) / f"collar-test-{os.getpid()}"
_PORT = 5440
# pg_cron keeps its jobs in the maintenance database; tests schedule them into their own one
CLUSTER = Cluster(_CLUSTER_DIR, port=_PORT, cron_database="postgres")
# the terrain cache of the commands the tests run (collar.terrain_cache), not the user's ~/.cache
_CACHE_DIR = Path(tempfile.gettempdir()) / f"collar-test-cache-{os.getpid()}"
os.environ.setdefault("COLLAR_CACHE_DIR", str(_CACHE_DIR))


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):
        return
    os.chmod(tempfile.gettempdir(), os.stat(tempfile.gettempdir()).st_mode | 0o001)
    CLUSTER.up()


def pytest_unconfigure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):
        return
    try:
        CLUSTER.down()
    finally:
        shutil.rmtree(_CLUSTER_DIR, ignore_errors=True)
        shutil.rmtree(_CACHE_DIR, ignore_errors=True)


def _prepare_template(**kwargs: object) -> None:
    """PostGIS + all migrations + SQL functions, once, in the template database."""
    from collar.db.migrate import migrate

    with psycopg.connect(host=kwargs["host"], port=kwargs["port"], user=kwargs["user"], dbname=kwargs["dbname"]) as conn:
        conn.execute("CREATE EXTENSION IF NOT EXISTS postgis")
        conn.commit()
        migrate(conn)
        conn.commit()


postgresql_proc = factories.postgresql_noproc(
    host=str(_CLUSTER_DIR), port=_PORT, user="postgres", dbname="collar_test", load=[_prepare_template]
)
postgresql = factories.postgresql("postgresql_proc")


@pytest.fixture
def db(postgresql: psycopg.Connection) -> psycopg.Connection:
    """A connection to a fresh, migrated PostGIS database."""
    return postgresql


@pytest.fixture
def dsn(postgresql: psycopg.Connection) -> str:
    """Connection URL of the fresh test database (for code that opens its own connections)."""
    info = postgresql.info
    return f"postgresql://{info.user}@/{info.dbname}?host={info.host}&port={info.port}"


@pytest.fixture
def maintenance_dsn() -> str:
    return CLUSTER.url("postgres")


@pytest.fixture
def shared_data() -> Path:
    """../shared/data (or $COLLAR_SHARED_DATA), or a skip with the reason where it is absent."""
    from collar_testing.shared import require_shared

    return require_shared()


@pytest.fixture(scope="session")
def cluster() -> Cluster:
    """The session's test cluster (for fixtures that need a database of their own for a whole session)."""
    return CLUSTER
