"""A client-side cache of a terrain version's arrays, so ``collar run --lr-model`` need not read
the whole terrain from the database again for ``integrated.ply``.

Why: the export of ``integrated.ply`` needs every face and point of the run's terrain version
(10 M faces and 5 M points at the issue's 1 M-vertex shape). Read from the database that is a
scan of the faces' 2.8 GB heap, 5-12 s of server time depending on the load of the machine and
the biggest single cost left in a ~48 s run; the same arrays as .npy files are ~300 MB
(30 B per face) that the page cache usually still holds.

Why it cannot go stale: a published terrain version is immutable in collar's data model (faces
and points are versioned with born/died; an apply or a revert adds a version, nothing rewrites
one). A cache entry is named and checked by :class:`TerrainKey`: the database's identity (the
cluster's system identifier, the database's name and oid), the model's id, its load timestamp
(so a ``collar load lr --replace`` reusing the name never meets the entry of the model it
replaced) and the version. The key is computed by the database layer
(:func:`collar.db.terrain.terrain_key`); this module has no database imports. Editing
``lr_model`` rows by hand, outside collar's functions, is unsupported: the cache cannot see it.

Where: ``$COLLAR_CACHE_DIR`` or else ``$XDG_CACHE_HOME/collar`` (``~/.cache/collar``);
``COLLAR_CACHE_DIR=`` (set and empty) turns the cache off. One directory per version, written
under a temporary name and renamed into place (two concurrent runs never read half an entry),
with the key, every array's shape, dtype and CRC-32 in ``key.json``. A read that finds anything
amiss (no entry, another key, a short or damaged file) returns None and the caller reads the
database; that is logged at debug level only, a miss is not an error.

How much: :data:`KEEP_VERSIONS` per model (see there), and the entries of models replaced under
the same name in the same database are removed when a new one is written.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: environment variable naming the cache folder; set and empty, it turns the cache off
CACHE_DIR_ENV = "COLLAR_CACHE_DIR"

#: versions kept per model. The newest is what new runs read; the one before is what a run
#: claimed just before an apply published the next version still exports. Each entry is a
#: whole copy of the version (~30 B per face: 300 MB for a 10 M-face terrain; versions share
#: nothing on disk), so a scheduled ETL applying a run an hour would otherwise add 7 GB a day.
KEEP_VERSIONS = 2

#: a temporary entry folder this old was left by a writer that died (a write takes ~0.5 s)
STALE_TMP_S = 3600.0

#: layout of an entry; an entry of another format is a miss
FORMAT = 1

#: the arrays of an entry, as :func:`collar.db.runs.fetch_lr_arrays` returns them for the
#: whole terrain: (n, 3) float64 points, (m, 3) int32 faces indexing them, the int32 vertex ids
#: and face ids of the version (sorted)
ARRAYS = ("points", "faces", "vertex_ids", "face_ids")
_DTYPES = {"points": "<f8", "faces": "<i4", "vertex_ids": "<i4", "face_ids": "<i4"}


@dataclass(frozen=True)
class TerrainKey:
    """What identifies one terrain version's rows for ever (see the module docstring)."""

    system_identifier: str
    database: str
    database_oid: int
    model_id: int
    model_name: str
    loaded_at: str  # the registry row's loaded_at, to the microsecond
    version: int

    def model_dir(self) -> str:
        """The entry folder of the model (all its versions), unique per database and load."""
        return f"{self._hash(self.model_id, self.loaded_at)}"

    def name_dir(self) -> str:
        """The folder of the model's name in its database (its replaced loads are siblings)."""
        return self._hash(self.system_identifier, self.database, self.database_oid, "lr", self.model_name)

    @staticmethod
    def _hash(*parts: object) -> str:
        return hashlib.sha256("\x1f".join(map(str, parts)).encode()).hexdigest()[:24]


@dataclass
class TerrainArrays:
    """One version's arrays (what :data:`ARRAYS` names)."""

    points: np.ndarray
    faces: np.ndarray
    vertex_ids: np.ndarray
    face_ids: np.ndarray


def cache_root() -> Path | None:
    """The cache folder, or None when ``COLLAR_CACHE_DIR`` is set and empty (cache off)."""
    env = os.environ.get(CACHE_DIR_ENV)
    if env is not None:
        return Path(env).expanduser() / "terrain" if env.strip() else None
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "collar" / "terrain"


def entry_dir(root: Path, key: TerrainKey) -> Path:
    """The folder of one version's entry."""
    return root / key.name_dir() / key.model_dir() / f"v{key.version}"


def holds(key: TerrainKey, root: Path | None = None) -> bool:
    """Whether the cache has an entry stored under ``key`` (its key.json only: :func:`read`
    still checks the arrays, and may yet find them damaged)."""
    root = root if root is not None else cache_root()
    if root is None:
        return False
    try:
        meta = json.loads((entry_dir(root, key) / "key.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT and meta.get("key") == asdict(key)


def read(key: TerrainKey, root: Path | None = None) -> TerrainArrays | None:
    """The version's arrays from the cache (memory-mapped copy-on-write: pages come in as the
    export touches them and count once, as the arrays read from the database would), or None
    (no entry, another key, a damaged file: the caller reads the database)."""
    root = root if root is not None else cache_root()
    if root is None:
        return None
    where = entry_dir(root, key)
    try:
        meta = json.loads((where / "key.json").read_text())
        if meta.get("format") != FORMAT or meta.get("key") != asdict(key):
            log.debug("terrain cache %s: another key, reading the database", where)
            return None
        got = {name: _load_checked(where / f"{name}.npy", meta["arrays"][name]) for name in ARRAYS}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.debug("terrain cache %s unusable (%s), reading the database", where, exc)
        return None
    arrays = TerrainArrays(**got)
    if len(arrays.points) != len(arrays.vertex_ids) or len(arrays.faces) != len(arrays.face_ids):
        log.debug("terrain cache %s: array lengths disagree, reading the database", where)
        return None
    return arrays


def _load_checked(path: Path, want: dict) -> np.ndarray:
    """One array, mapped, after its shape, dtype and CRC-32 matched ``key.json`` (the CRC reads
    300 MB in ~0.15 s here; a flipped bit would otherwise go into integrated.ply unseen)."""
    a = np.load(path, mmap_mode="c", allow_pickle=False)
    if list(a.shape) != want["shape"] or a.dtype.str != want["dtype"]:
        raise ValueError(f"{path.name}: {a.dtype.str}{list(a.shape)}, key.json says {want['dtype']}{want['shape']}")
    if _crc32(a) != want["crc32"]:
        raise ValueError(f"{path.name}: checksum mismatch")
    return a


def _crc32(a: np.ndarray) -> int:
    """CRC-32 of a C-contiguous array's bytes."""
    return zlib.crc32(np.ascontiguousarray(a).reshape(-1).view(np.uint8).data)


def write(key: TerrainKey, arrays: TerrainArrays, root: Path | None = None) -> Path | None:
    """Store the version's arrays (in a temporary folder renamed into place, replacing an entry
    found there: one :func:`read` refused, or a concurrent writer's equal one), then remove the
    entries :data:`KEEP_VERSIONS` and replaced loads leave over. Returns the entry's folder, or
    None when the cache is off or the write failed (logged at debug: the run does not need it).

    A reader that mapped the entry being replaced keeps its files (renames and unlinks leave a
    mapped inode alone); one looking in between the two renames finds none and reads the database."""
    root = root if root is not None else cache_root()
    if root is None:
        return None
    where = entry_dir(root, key)
    tmp: Path | None = None
    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=where.parent))
        specs: dict[str, dict] = {}
        for name in ARRAYS:
            a = np.ascontiguousarray(getattr(arrays, name), dtype=_DTYPES[name])
            np.save(tmp / f"{name}.npy", a, allow_pickle=False)
            specs[name] = {"shape": list(a.shape), "dtype": a.dtype.str, "crc32": _crc32(a)}
        (tmp / "key.json").write_text(json.dumps({"format": FORMAT, "key": asdict(key), "arrays": specs}))
        _rename_into_place(tmp, where)
        tmp = None
        _evict(root, key)
    except OSError as exc:
        log.debug("terrain cache: could not write %s (%s)", where, exc)
        return None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return where


def _rename_into_place(tmp: Path, where: Path) -> None:
    """``tmp`` becomes ``where`` (a folder rename is atomic, but not over a non-empty folder: one
    there is moved aside first and removed)."""
    try:
        os.rename(tmp, where)
        return
    except OSError:
        if not where.exists():
            raise
    old = Path(tempfile.mkdtemp(prefix=".tmp-old-", dir=where.parent))
    os.rename(where, old / "entry")
    os.rename(tmp, where)
    shutil.rmtree(old, ignore_errors=True)


def _evict(root: Path, key: TerrainKey) -> None:
    """Keep the newest :data:`KEEP_VERSIONS` versions of the model; drop the entries of loads
    this one replaced (same name, same database: never read again) and temporary folders a
    killed writer left (older than :data:`STALE_TMP_S`)."""
    name_dir = root / key.name_dir()
    for other in name_dir.iterdir():
        if other.name != key.model_dir() and other.is_dir():
            shutil.rmtree(other, ignore_errors=True)
    versions = []
    for d in (name_dir / key.model_dir()).iterdir():
        if d.is_dir() and d.name.startswith("v") and d.name[1:].isdigit():
            versions.append((int(d.name[1:]), d))
        elif d.name.startswith(".tmp-") and time.time() - d.stat().st_mtime > STALE_TMP_S:
            shutil.rmtree(d, ignore_errors=True)
    for _, d in sorted(versions, reverse=True)[KEEP_VERSIONS:]:
        shutil.rmtree(d, ignore_errors=True)
