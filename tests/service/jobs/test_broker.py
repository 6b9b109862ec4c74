"""The "still in the broker?" probe, on both transports' real storage."""

from __future__ import annotations

from pathlib import Path

import pytest

from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.queue import send_task
from roadload_service.jobs.units import new_task_id
from roadload_service.settings import Settings
from tests.worker.brokers import delete_messages
from tests.worker.conftest import _free_port


@pytest.fixture(params=["embedded", "redis"])
def broker(request: pytest.FixtureRequest, tmp_path: Path) -> Settings:
    name = "sqla_broker" if request.param == "embedded" else "redis_broker"
    url: str = request.getfixturevalue(name)
    return Settings(data_dir=tmp_path / "data", broker_url=url)


def test_the_probe_sees_exactly_the_waiting_messages(broker: Settings) -> None:
    assert waiting_task_ids(broker) == set()  # nothing ever sent: an empty answer, not None
    ids = [new_task_id() for _ in range(3)]
    for i, task_id in enumerate(ids):
        assert send_task(broker, "roadload.test.nothing", i, task_id=task_id) == task_id
    assert waiting_task_ids(broker) == set(ids)
    assert delete_messages(broker, {ids[1]}) == 1  # the broker lost one
    assert waiting_task_ids(broker) == {ids[0], ids[2]}


def test_an_unreachable_broker_gives_no_answer(tmp_path: Path) -> None:
    down = Settings(data_dir=tmp_path, broker_url=f"redis://127.0.0.1:{_free_port()}/0")
    assert waiting_task_ids(down) is None
    assert waiting_task_ids(Settings(data_dir=tmp_path, broker_url="memory://")) is None
