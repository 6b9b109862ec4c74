"""The reporter writes a slow stage's progress as it moves, not only at the next beat."""

from __future__ import annotations

from typing import Any

import pytest

from roadload_service.jobs import reporter as reporter_module
from roadload_service.jobs.reporter import Reporter


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_report_beats_once_a_second_within_a_long_interval(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock = _Clock()
    monkeypatch.setattr(reporter_module.time, "monotonic", clock)
    beats: list[float] = []
    # No database here: the beat itself (its writes) is what the other job tests exercise.
    rep = Reporter(sessions=Any, model=Any, attempt=Any, interval_s=5.0)  # type: ignore[arg-type]
    monkeypatch.setattr(rep, "beat", lambda: (beats.append(rep.fraction), _reset(rep, clock)))
    rep.report(0.2)  # 0 s since the reporter started: nothing written yet
    assert beats == []
    clock.now += 1.5
    rep.report(0.4)  # a second has passed: written, though the 5 s interval has not
    assert beats == [0.4]
    clock.now += 0.5
    rep.report(0.6)  # half a second later: held back
    assert beats == [0.4] and rep.fraction == 0.6
    clock.now += 0.6
    rep.report(1.7)  # clipped to 1
    assert beats == [0.4, 1.0]


def _reset(rep: Reporter, clock: _Clock) -> None:
    rep._last_beat = clock.now
