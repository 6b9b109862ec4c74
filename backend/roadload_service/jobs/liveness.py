"""The reaper's decision about one unit of work: a pure function of its own state.

Liveness is judged per unit, never from the whole queue: a unit is alive while its attempt
beats, waiting while its message is in the broker (however long the queue ahead of it), and
lost otherwise. So a message deleted from the broker is sent again within ``stale_after_s``
however busy the workers are, and a unit waiting its turn is never sent twice (its deliveries
stay bounded). Without a broker answer (`roadload_service.jobs.broker` could not look), a sent
unit counts as waiting until its send is ``stale_after_s`` old.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum

NEVER_SENT_GRACE_S = 30.0
"""A unit created but not yet sent is left to its creator this long (at most the staleness
threshold) before the reaper sends it, so the two rarely both send it."""


class Action(StrEnum):
    """What the reaper does with a unit."""

    WAIT = "wait"
    """Alive, waiting in the broker, or just sent: nothing."""
    SEND = "send"
    """Never sent, or its message and attempt are gone: send it (again)."""
    FAIL = "fail"
    """Gone, and its attempts are used up: fail the job."""


@dataclass(frozen=True)
class UnitState:
    """What the decision reads of one unit (the `UnitMixin` columns and its job's creation)."""

    sent_at: datetime | None
    started_at: datetime | None
    heartbeat_at: datetime | None
    attempts: int
    created_at: datetime


def is_stale(moment: datetime | None, now: datetime, stale_after_s: float) -> bool:
    """Return whether ``moment`` (a last sign of life) is missing or older than the threshold."""
    return moment is None or (now - moment).total_seconds() > stale_after_s


def is_alive(unit: UnitState, now: datetime, stale_after_s: float) -> bool:
    """Return whether an attempt started since the last send and still beats."""
    started = unit.started_at is not None and (
        unit.sent_at is None or unit.started_at >= unit.sent_at
    )
    return started and not is_stale(unit.heartbeat_at, now, stale_after_s)


def decide(
    unit: UnitState,
    *,
    now: datetime,
    in_broker: bool | None,
    max_attempts: int,
    stale_after_s: float,
) -> Action:
    """Return what to do with a unit that has no stored result.

    Parameters
    ----------
    unit : UnitState
        The unit's own sent / started / heartbeat times and attempts.
    now : datetime
        When the broker was looked at (aware UTC); a send after it cannot have been seen.
    in_broker : bool or None
        Whether the unit's last message is waiting in the broker (None: unknown).
    max_attempts : int
        The job's attempt limit.
    stale_after_s : float
        Age of a last sign of life (send or heartbeat) beyond which it counts as dead.

    Returns
    -------
    Action
        WAIT, SEND, or FAIL when it would be sent with its attempts used up.
    """
    grace = min(stale_after_s, NEVER_SENT_GRACE_S)
    if in_broker:
        # Waiting its turn (or requeued after its worker died): it will be delivered.
        return Action.WAIT
    if is_alive(unit, now, stale_after_s):
        return Action.WAIT
    started = unit.started_at is not None and (
        unit.sent_at is None or unit.started_at >= unit.sent_at
    )
    if unit.sent_at is None:
        if (now - unit.created_at).total_seconds() < grace:
            return Action.WAIT  # its creator is probably sending it right now
    elif not started:
        # Sent, never started, not in the broker: taken by a worker that died, or lost. A
        # send within the allowance may not have reached the broker yet, or a worker is taking
        # it; half the threshold, so that with a reaper run at least every half threshold a
        # lost message is sent again within the threshold.
        allowance = (
            min(stale_after_s / 2, NEVER_SENT_GRACE_S) if in_broker is False else stale_after_s
        )
        if not is_stale(unit.sent_at, now, allowance):
            return Action.WAIT
    return Action.FAIL if unit.attempts >= max_attempts else Action.SEND


def resend_reason(unit: UnitState) -> str:
    """Return why a unit the decision sends is sent again (the metrics' ``reason``).

    ``never_sent``: its send was never recorded; ``dead``: an attempt started since its last
    send and its heartbeat went stale; ``lost``: sent, never started, and not in the broker.
    """
    if unit.sent_at is None:
        return "never_sent"
    if unit.started_at is not None and unit.started_at >= unit.sent_at:
        return "dead"
    return "lost"
