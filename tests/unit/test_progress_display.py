"""Progress lines of ``collar run`` in a non-terminal: fractions, not a repeated ``0%``."""

from __future__ import annotations

import logging

import pytest

import collar.oneshot as oneshot


def test_plain_progress_says_fractions_once_and_skips_quick_steps(monkeypatch: pytest.MonkeyPatch,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    clock = {"t": 0.0}
    monkeypatch.setattr(oneshot.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(oneshot.sys.stderr, "isatty", lambda: False, raising=False)
    caplog.set_level(logging.INFO, logger="collar.oneshot")
    with oneshot.progress_display() as show:
        for t, step, frac in [(0.0, "fetch", 0.0), (0.1, "fetch", 1.0),  # quick: no line
                              (0.1, "blend", 0.0), (1.1, "blend", 0.0), (2.1, "blend", 0.0),  # one 0% after 2 s
                              (3.1, "blend", 0.0), (4.1, "blend", 0.0), (5.1, "blend", 0.0),  # repeats: none
                              (7.2, "blend", 0.55), (7.3, "blend", 1.0)]:
            clock["t"] = t
            show(step, frac)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["blend 0%", "blend 55%", "blend 100%"], lines
