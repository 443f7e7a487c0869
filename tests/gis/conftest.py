"""The demo run once per session, in a database of its own on the test cluster, for the tests
that look at it through real clients (QGIS, GDAL, psql, Chromium)."""

from __future__ import annotations

import json

import psycopg
import pytest
from gis_support import Demo

from collar.db.cluster import Cluster

DEMO_DB = "collar_gis_demo"


@pytest.fixture(scope="session")
def demo(cluster: Cluster, tmp_path_factory: pytest.TempPathFactory) -> Demo:
    from collar.oneshot import demo as run_demo

    with psycopg.connect(cluster.url("postgres"), autocommit=True) as conn:
        conn.execute(f"DROP DATABASE IF EXISTS {DEMO_DB}")
        conn.execute(f"CREATE DATABASE {DEMO_DB}")
    url = cluster.url(DEMO_DB)
    out = tmp_path_factory.mktemp("demo")
    run_demo(out, dsn=url)
    report = json.loads((out / "report.json").read_text())
    with psycopg.connect(url) as conn:
        params = conn.info.get_parameters()
        srid = conn.execute("SELECT srid FROM model.runs WHERE run_id = %s", (report["run_id"],)).fetchone()[0]
    return Demo(url, out, report, int(report["run_id"]), int(srid),
                {"host": params["host"], "port": int(params["port"]), "dbname": params["dbname"], "user": params["user"]})
