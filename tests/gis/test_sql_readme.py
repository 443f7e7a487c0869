"""The SQL side a user meets after the demo: the README's SQL run verbatim in psql, comments on
everything visible, one error for unknown runs, no NOTICE noise."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import psycopg
import pytest
from gis_support import Demo, client_missing

README = Path(__file__).resolve().parents[2] / "README.md"


def _readme_sql() -> str:
    text = README.read_text()
    section = text[text.index("### SQL\n"):text.index("### Command line")]
    blocks = re.findall(r"```sql\n(.*?)```", section, re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_readme_sql_runs_verbatim_in_psql_after_the_demo(demo: Demo) -> None:
    psql = shutil.which("psql") or client_missing("psql")
    p = subprocess.run([str(psql), "-X", "-v", "ON_ERROR_STOP=1", demo.url], input=_readme_sql(),
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "demo_hr" in p.stdout
    assert "seams_watertight | true" in p.stdout.replace("  ", " ") or re.search(r"seams_watertight\s*\|\s*true", p.stdout)
    assert "cancelled" in p.stdout
    assert "NOTICE" not in p.stderr, p.stderr
    with psycopg.connect(demo.url) as conn:  # the queued run was deleted again, the demo run is intact
        assert conn.execute("SELECT array_agg(status) FROM model.runs").fetchone()[0] == ["done"]


def test_unknown_run_is_the_same_error_everywhere(demo: Demo) -> None:
    with psycopg.connect(demo.url, autocommit=True) as conn:
        for call in ("SELECT * FROM model.run_status(%s)", "SELECT model.cancel_run(%s)",
                     "SELECT model.delete_run(%s)", "SELECT model.create_run_layers(%s)"):
            with pytest.raises(psycopg.Error) as exc:
                conn.execute(call, (987654,))
            assert exc.value.diag.sqlstate == "CL040", call
            assert exc.value.diag.message_hint


def test_build_and_delete_print_no_notices(demo: Demo) -> None:
    notices: list[str] = []
    with psycopg.connect(demo.url) as conn:
        conn.add_notice_handler(lambda d: notices.append(f"{d.severity}: {d.message_primary}"))
        run = conn.execute("SELECT model.build_transition(hr_model => 'demo_hr', lr_model => 'demo_lr')").fetchone()[0]
        conn.commit()
        conn.execute("SELECT model.delete_run(%s)", (run,))
        conn.commit()
    assert notices == []


def test_every_visible_table_view_and_column_has_a_comment(demo: Demo) -> None:
    with psycopg.connect(demo.url) as conn:
        rels = conn.execute(
            """SELECT n.nspname || '.' || c.relname, c.oid FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
                WHERE n.nspname IN ('hr_model', 'lr_model', 'model') AND c.relkind IN ('r', 'p', 'v', 'm')""").fetchall()
        assert len(rels) > 20
        no_table = [name for name, oid in rels if conn.execute("SELECT obj_description(%s, 'pg_class')", (oid,)).fetchone()[0] is None]
        no_column = conn.execute(
            """SELECT n.nspname || '.' || c.relname || '.' || a.attname FROM pg_attribute a
                 JOIN pg_class c ON c.oid = a.attrelid JOIN pg_namespace n ON n.oid = c.relnamespace
                WHERE n.nspname IN ('hr_model', 'lr_model', 'model') AND c.relkind IN ('r', 'p', 'v', 'm')
                  AND NOT c.relispartition AND a.attnum > 0 AND NOT a.attisdropped
                  AND col_description(c.oid, a.attnum) IS NULL ORDER BY 1""").fetchall()
    assert no_table == []
    assert [r[0] for r in no_column] == []


def test_layer_bounding_box_filters_can_use_an_index(demo: Demo) -> None:
    """QGIS filters a layer by `geom && <view box>`; the cast in the view must not cost a full scan."""
    with psycopg.connect(demo.url) as conn:
        conn.execute("SET enable_seqscan = off")
        xmin, ymin = conn.execute(f"SELECT min(x), min(y) FROM model.run_{demo.run_id}_transition_points").fetchone()
        box = f"ST_MakeEnvelope({xmin}, {ymin}, {xmin + 5}, {ymin + 5}, {demo.srid})"
        for layer in ("lr_model.demo_lr_faces", f"model.run_{demo.run_id}_transition_faces",
                      f"model.run_{demo.run_id}_transition_points"):
            plan = "\n".join(r[0] for r in conn.execute(f"EXPLAIN SELECT * FROM {layer} WHERE geom && {box}"))
            assert "_layer_geom_idx" in plan, plan
