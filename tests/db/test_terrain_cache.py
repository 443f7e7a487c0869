"""The client's terrain cache (collar.terrain_cache): what a hit returns is what the database
returns, and a key that could be stale (a replaced load, another version, another database) or
a damaged entry is a miss that reads the database."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import psycopg
import pytest
from plyfile import PlyData

from collar import terrain_cache
from collar.db import runs
from collar.db.meshes import load_mesh
from collar.db.results import run_row
from collar.db.terrain import cache_loaded_terrain, terrain_key
from collar.samples import bundled_sample_dir
from collar.terrain_cache import TerrainArrays
from collar_testing.cli import collar
from collar_testing.pipeline import apply_now
from collar_testing.town import SRID, terrain

SAMPLE = bundled_sample_dir()
SAMPLE_SRID = 26915


@pytest.fixture
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A cache folder of this test's own (for this process and the commands it starts)."""
    where = tmp_path / "cache"
    monkeypatch.setenv(terrain_cache.CACHE_DIR_ENV, str(where))
    return where


def _entries(root: Path) -> list[Path]:
    return sorted(p.parent for p in (root / "terrain").rglob("key.json"))


def _run(out: Path, dsn: str, name: str = "dtm") -> tuple[dict, PlyData]:
    p = collar("run", "--hr", SAMPLE / "hr.ply", "--lr-model", name, "--borders", SAMPLE / "borders.geojson",
               "--out", out, dsn=dsn)
    assert p.returncode == 0, p.stderr
    return json.loads((out / "report.json").read_text()), PlyData.read(str(out / "integrated.ply"))


def _same_ply(a: PlyData, b: PlyData) -> None:
    assert a["vertex"].count == b["vertex"].count and a["face"].count == b["face"].count
    for prop in ("x", "y", "z"):
        assert np.array_equal(np.asarray(a["vertex"][prop]), np.asarray(b["vertex"][prop]))
    assert np.array_equal(np.vstack(a["face"]["vertex_indices"]), np.vstack(b["face"]["vertex_indices"]))
    assert np.array_equal(np.asarray(a["face"]["part"]), np.asarray(b["face"]["part"]))


def test_cached_load_hits_and_exports_what_the_database_read_exports(tmp_path: Path, dsn: str, db: psycopg.Connection,
                                                                     cache_dir: Path) -> None:
    """collar load lr caches version 1 from the arrays it loaded, which are what fetch_lr_arrays
    reads back; the first run hits, and its integrated.ply equals a run's with the cache off; a
    damaged entry is a miss (same PLY), rewritten, so the next run hits again."""
    load = collar("load", "lr", SAMPLE / "lr.ply", "--name", "dtm", "--srid", str(SAMPLE_SRID), dsn=dsn)
    assert load.returncode == 0, load.stderr
    (entry,) = _entries(cache_dir)
    (model_id,) = db.execute("SELECT model_id FROM lr_model.models WHERE name = 'dtm'").fetchone()

    hit_report, hit = _run(tmp_path / "hit", dsn)
    assert hit_report["inputs"]["lr_read_from"] == "cache"
    run = runs.Run.from_row(run_row(db, hit_report["run_id"]))
    want, vids, fids = runs.fetch_lr_arrays(db, run, local=False)
    key = terrain_key(db, model_id, 1)
    assert key is not None
    got = terrain_cache.read(key)
    assert got is not None and got.faces.dtype == want.faces.dtype and got.points.dtype == want.vertices.dtype
    assert np.array_equal(got.points, want.vertices) and np.array_equal(got.faces, want.faces)
    assert np.array_equal(got.vertex_ids, vids) and np.array_equal(got.face_ids, fids)
    del got

    with pytest.MonkeyPatch.context() as off:
        off.setenv(terrain_cache.CACHE_DIR_ENV, "")  # set and empty: the cache is off
        db_report, from_db = _run(tmp_path / "off", dsn)
    assert db_report["inputs"]["lr_read_from"] == "database"
    _same_ply(hit, from_db)

    faces = entry / "faces.npy"
    raw = bytearray(faces.read_bytes())
    raw[-5] ^= 0x40  # one flipped bit in the last face
    faces.write_bytes(bytes(raw))
    assert terrain_cache.read(key) is None
    bad_report, after_damage = _run(tmp_path / "damaged", dsn)
    assert bad_report["inputs"]["lr_read_from"] == "database"
    _same_ply(after_damage, from_db)
    again, _ = _run(tmp_path / "again", dsn)  # the miss wrote the entry anew
    assert again["inputs"]["lr_read_from"] == "cache"
    (entry / "points.npy").write_bytes(b"\x93NUMPY short")  # a truncated file
    assert terrain_cache.read(key) is None
    db.commit()


def test_a_replaced_load_another_version_or_database_misses(db: psycopg.Connection, cache_dir: Path) -> None:
    """The key of a model loaded again under its name (--replace) differs from the old one's and
    writing it removes the old entry; another version and another database never read an entry;
    an entry whose stored key is not the one asked for is a miss."""
    mesh = terrain()
    first = load_mesh(db, "lr", mesh, "dtm", srid=SRID)
    cache_loaded_terrain(db, first.model_id, mesh)
    old = terrain_key(db, first.model_id, 1)
    assert old is not None and terrain_cache.read(old) is not None
    assert terrain_cache.read(dataclasses.replace(old, version=2)) is None
    assert terrain_cache.read(dataclasses.replace(old, database_oid=old.database_oid + 1)) is None
    assert terrain_cache.read(dataclasses.replace(old, system_identifier="1")) is None

    replaced = load_mesh(db, "lr", terrain((0.5, 0.25)), "dtm", srid=SRID, replace=True)
    new = terrain_key(db, replaced.model_id, 1)
    assert new is not None and new != old and new.model_name == old.model_name
    assert terrain_cache.read(new) is None  # the replaced load's arrays are never handed out
    cache_loaded_terrain(db, replaced.model_id, terrain((0.5, 0.25)))
    assert terrain_cache.read(old) is None and len(_entries(cache_dir)) == 1  # the old load's entry is gone

    (entry,) = _entries(cache_dir)
    meta = json.loads((entry / "key.json").read_text())
    meta["key"]["loaded_at"] = "2000-01-01T00:00:00.000000Z"  # an entry at the right place with another key
    (entry / "key.json").write_text(json.dumps(meta))
    assert terrain_cache.read(new) is None
    db.commit()


def test_a_new_version_read_from_the_database_is_cached_and_versions_are_bounded(
        town: psycopg.Connection, dsn: str, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """After an apply (face ids with gaps), the export's read of the new version misses, stores
    it, and the next read hits with the same arrays; only KEEP_VERSIONS versions stay."""
    db = town
    (model_id,) = db.execute("SELECT model_id FROM lr_model.models WHERE name = 'dtm'").fetchone()
    cache_loaded_terrain(db, model_id, terrain())
    apply_now(db, dsn, "a")
    r = runs.build_transition(db, "b", "dtm")
    run = runs.claim(db, "w", r)
    assert run is not None  # (reads the newest version: 2)
    db.commit()
    want, vids, fids = runs.fetch_lr_arrays(db, run, local=False)
    assert len(fids) and int(fids[-1]) != len(fids) - 1  # the apply left gaps in the face ids
    sources = []
    for _ in range(2):
        reader, start = runs.read_terrain_aside(dsn)
        start(run)
        got, gvids, gfids = reader.result()
        reader.wait_cached()
        sources.append(reader.source)
        assert np.array_equal(got.vertices, want.vertices) and np.array_equal(got.faces, want.faces)
        assert np.array_equal(gvids, vids) and np.array_equal(gfids, fids)
    assert sources == ["database", "cache"]
    assert [e.name for e in _entries(cache_dir)] == ["v1", "v2"]

    monkeypatch.setattr(terrain_cache, "KEEP_VERSIONS", 1)
    key = terrain_key(db, model_id, 3)
    assert key is not None
    terrain_cache.write(key, TerrainArrays(want.vertices, want.faces, vids, fids))
    assert [e.name for e in _entries(cache_dir)] == ["v3"]
    db.commit()


def test_cache_folder_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(terrain_cache.CACHE_DIR_ENV, "")
    assert terrain_cache.cache_root() is None
    monkeypatch.setenv(terrain_cache.CACHE_DIR_ENV, str(tmp_path))
    assert terrain_cache.cache_root() == tmp_path / "terrain"
    monkeypatch.delenv(terrain_cache.CACHE_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert terrain_cache.cache_root() == tmp_path / "xdg" / "collar" / "terrain"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert terrain_cache.cache_root() == Path.home() / ".cache" / "collar" / "terrain"
