"""Terrain versions from Python: the thin callers of ``sql/versions.sql`` (apply, list, revert, check).

The SQL functions hold the logic (which faces a version adds and retires); these only translate
their SQLSTATEs into collar's errors.
"""

from __future__ import annotations

from typing import Any

import psycopg

from collar.db.connect import scalar, translate


def apply_run(conn: psycopg.Connection, run_id: int) -> int | None:
    """``model.apply_run``: the new version number, or None when the run was only marked to
    publish once it succeeds (it is queued or running)."""
    return _call(conn, lambda: scalar(conn, "SELECT model.apply_run(%s)", (run_id,)))


def list_versions(conn: psycopg.Connection, lr_model: str) -> list[dict[str, Any]]:
    """``model.versions``: one dict per version of ``lr_model``, oldest first."""
    return _rows(conn, "SELECT * FROM model.versions(%s)", lr_model)


def check_versions(conn: psycopg.Connection, lr_model: str) -> list[dict[str, Any]]:
    """``model.check_versions``: one dict per version of ``lr_model`` with ``ok`` and, when not, the
    defect (faces whose points are not at their corners, open seam edges) and a repair ``hint``."""
    return _rows(conn, "SELECT * FROM model.check_versions(%s)", lr_model)


def applied_versions_of(conn: psycopg.Connection, hr_model: str) -> list[tuple[str, int, int]]:
    """(LR terrain, version, run id) of every terrain version the runs of HR model ``hr_model``
    published; empty if there is no such HR model or none of its runs was applied."""
    return [(str(r[0]), int(r[1]), int(r[2])) for r in conn.execute(
        "SELECT m.name, v.version, v.run_id FROM lr_model.versions v JOIN lr_model.models m USING (model_id) "
        "JOIN model.runs r ON r.run_id = v.run_id JOIN hr_model.models h ON h.model_id = r.hr_model_id "
        "WHERE v.kind = 'apply' AND h.name = %s ORDER BY m.name, v.version", (hr_model,)).fetchall()]


def revert_model(conn: psycopg.Connection, lr_model: str, version: int) -> int:
    """``model.revert_model``: the number of the new version holding version ``version``'s content."""
    return int(_call(conn, lambda: scalar(conn, "SELECT model.revert_model(%s, version => %s)", (lr_model, version))))


def _rows(conn: psycopg.Connection, query: str, lr_model: str) -> list[dict[str, Any]]:
    """The rows of a set-returning function of one LR name, as dicts."""
    def run() -> list[dict[str, Any]]:
        cur = conn.execute(query, (lr_model,))
        names = [d.name for d in cur.description or []]
        return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
    return _call(conn, run)


def _call(conn: psycopg.Connection, query: Any) -> Any:
    """Run ``query()``; a database error rolls the transaction back and becomes a collar error."""
    try:
        return query()
    except psycopg.Error as exc:
        conn.rollback()
        raise translate(exc) from exc
