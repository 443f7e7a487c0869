"""Fixtures shared by the database tests."""

from __future__ import annotations

import psycopg
import pytest

from collar.db.meshes import load_mesh
from collar_testing.town import SRID, load_object, terrain


@pytest.fixture
def town(db: psycopg.Connection) -> psycopg.Connection:
    """Terrain ``dtm`` (version 1) and HR objects ``a`` and ``b`` with their borders."""
    load_mesh(db, "lr", terrain(), "dtm", srid=SRID)
    for name in ("a", "b"):
        load_object(db, name)
    return db
