"""Progress moves within every step of a run, in the callback and in the plain log lines a
non-terminal shows (issue 7, item 6): no step may jump from 0 to 100 %."""

from __future__ import annotations

import logging
import re

import psycopg
import pytest

from collar import oneshot
from collar.db import runs
from collar.triangulate import TRIANGULATE_SHARES, triangulate_transition
from collar.worker import process_run
from collar_testing import synthetic
from collar_testing.pipeline import load_annulus

SRID = 25832
#: every step a run without simplification goes through, in order
STEPS = ("select", "fetch", "triangulate", "blend", "check", "write")
LINE = re.compile(r"^(\w+) (\d+)%$")


@pytest.fixture
def case_db(db: psycopg.Connection) -> psycopg.Connection:
    load_annulus(db, srid=SRID)
    return db


def test_every_step_reports_fractions_between_0_and_1_and_the_plain_log_shows_them(
        case_db: psycopg.Connection, dsn: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(oneshot, "PLAIN_EVERY_S", 0.0)  # a line for every advance (2 s apart on a real run)
    monkeypatch.setattr("sys.stderr.isatty", lambda: False)
    run_id = runs.build_transition(case_db, "case_hr", "case_lr")
    run = runs.claim(case_db, "w", run_id)
    assert run is not None
    seen: list[tuple[str, float]] = []
    with caplog.at_level(logging.INFO, logger="collar.oneshot"), oneshot.progress_display() as plain:
        def progress(step: str, frac: float) -> None:
            seen.append((step, frac))
            plain(step, frac)

        assert process_run(dsn, run, "w", progress=progress) is True
    order = list(dict.fromkeys(s for s, _ in seen))
    assert order == list(STEPS), order
    for step in STEPS:
        fr = [f for s, f in seen if s == step]
        assert any(0.0 < f < 1.0 for f in fr), f"{step} only reported {sorted(set(fr))}"
        assert fr == sorted(fr), f"{step} went backwards: {fr}"
    lines = [LINE.match(r.getMessage()) for r in caplog.records if r.name == "collar.oneshot"]
    percent: dict[str, set[int]] = {}
    for m in filter(None, lines):
        percent.setdefault(m.group(1), set()).add(int(m.group(2)))
    for step in STEPS:
        assert any(0 < p < 100 for p in percent.get(step, ())), f"the log of {step} shows only {percent.get(step)}"


def test_triangulate_reports_its_stage_shares_in_order() -> None:
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    got: list[float] = []
    triangulate_transition(case.inp, progress=got.append)
    assert got == sorted(got) and got[-1] == 1.0
    assert set(TRIANGULATE_SHARES.values()) <= set(got)
