"""The reaper's decision per unit: a pure function of the unit's own state and the broker."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from roadload_service.jobs.liveness import Action, UnitState, decide, is_alive, resend_reason

NOW = datetime(2026, 12, 16, 12, 0, tzinfo=UTC)
STALE = 120.0


def ago(seconds: float) -> datetime:
    return NOW - timedelta(seconds=seconds)


def unit(**kw: object) -> UnitState:
    values: dict[str, object] = {
        "sent_at": None,
        "started_at": None,
        "heartbeat_at": None,
        "attempts": 0,
        "created_at": ago(3600),
    }
    values.update(kw)
    return UnitState(**values)  # type: ignore[arg-type]


def act(u: UnitState, in_broker: bool | None, max_attempts: int = 3) -> Action:
    return decide(u, now=NOW, in_broker=in_broker, max_attempts=max_attempts, stale_after_s=STALE)


def test_a_message_waiting_in_the_broker_is_never_sent_again_however_old() -> None:
    # Sent a day ago, behind a long queue: waiting, whatever the other units do.
    assert act(unit(sent_at=ago(86400)), in_broker=True) is Action.WAIT
    # Requeued after its worker died (Redis): it will run again, no second copy.
    dead = unit(sent_at=ago(600), started_at=ago(590), heartbeat_at=ago(500), attempts=1)
    assert act(dead, in_broker=True) is Action.WAIT


def test_a_message_missing_from_the_broker_is_lost_after_the_grace() -> None:
    # Judged per unit: no "queue moving" exemption exists any more.
    assert act(unit(sent_at=ago(31)), in_broker=False) is Action.SEND
    assert resend_reason(unit(sent_at=ago(31))) == "lost"
    # Just sent: it may not have reached the broker yet, or a worker is taking it.
    assert act(unit(sent_at=ago(5)), in_broker=False) is Action.WAIT


def test_without_a_broker_answer_a_send_counts_until_it_is_stale() -> None:
    assert act(unit(sent_at=ago(STALE - 1)), in_broker=None) is Action.WAIT
    assert act(unit(sent_at=ago(STALE + 1)), in_broker=None) is Action.SEND


def test_a_beating_attempt_is_alive_and_a_silent_one_dead() -> None:
    alive = unit(sent_at=ago(600), started_at=ago(590), heartbeat_at=ago(10), attempts=1)
    assert is_alive(alive, NOW, STALE)
    assert act(alive, in_broker=False) is Action.WAIT
    silent = unit(sent_at=ago(600), started_at=ago(590), heartbeat_at=ago(STALE + 1), attempts=1)
    assert act(silent, in_broker=False) is Action.SEND
    assert resend_reason(silent) == "dead"
    # An attempt that ended (its heartbeat cleared after a failed input read): dead at once.
    assert act(unit(sent_at=ago(60), started_at=ago(59), attempts=1), False) is Action.SEND


def test_never_sent_waits_for_its_creator_then_is_sent() -> None:
    assert act(unit(created_at=ago(5)), in_broker=False) is Action.WAIT
    assert act(unit(created_at=ago(31)), in_broker=False) is Action.SEND
    assert resend_reason(unit()) == "never_sent"


@pytest.mark.parametrize("in_broker", [False, None])
def test_a_lost_unit_with_its_attempts_used_up_fails(in_broker: bool | None) -> None:
    used = unit(sent_at=ago(600), started_at=ago(590), heartbeat_at=ago(500), attempts=3)
    assert act(used, in_broker=in_broker) is Action.FAIL
    assert act(used, in_broker=in_broker, max_attempts=4) is Action.SEND


def test_a_send_after_the_look_at_the_broker_is_not_taken_for_lost() -> None:
    later = unit(sent_at=NOW + timedelta(seconds=1))
    assert act(later, in_broker=False) is Action.WAIT
