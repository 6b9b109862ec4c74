from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload import DatasetError, RegionDataset, reference_document
from roadload_service.audit.models import AuditEntry
from roadload_service.datasets.models import (
    DatasetImmutableError,
    DatasetVersion,
    RoadTypeStatsRow,
    UsageRow,
)
from roadload_service.datasets.service import (
    FieldChange,
    NotFoundError,
    SurveyFileError,
    create_dataset_version,
    create_region,
    diff_versions,
    get_version,
    load_version,
)


def _data(region: str = "A") -> dict[str, Any]:
    return copy.deepcopy(reference_document()["regions"][region])


def _survey(rows: int, seed: int = 1) -> list[list[float]]:
    shares = np.random.default_rng(seed).dirichlet(np.ones(15), size=rows) * 100.0
    return shares.tolist()  # type: ignore[no-any-return]


@pytest.fixture
def region(session: Session) -> str:
    create_region(session, "T", "test region")
    return "T"


def _new(session: Session, region: str, data: dict[str, Any], data_dir: Path) -> DatasetVersion:
    return create_dataset_version(
        session, region, data, author_id=None, reason="test", data_dir=data_dir
    )


def test_versions_are_numbered_per_region_with_parents(
    session: Session, region: str, tmp_path: Path
) -> None:
    v1 = _new(session, region, _data(), tmp_path)
    v2 = _new(session, region, _data("B"), tmp_path)
    create_region(session, "U")
    u1 = _new(session, "U", _data(), tmp_path)
    assert (v1.number, v1.parent_id) == (1, None)
    assert (v2.number, v2.parent_id) == (2, v1.id)
    assert (u1.number, u1.parent_id) == (1, None)
    assert get_version(session, region).id == v2.id
    assert get_version(session, region, 1).id == v1.id
    with pytest.raises(NotFoundError):
        get_version(session, region, 3)
    audit = session.scalars(
        select(AuditEntry).where(AuditEntry.object_id == v2.id, AuditEntry.action.like("dataset%"))
    ).one()
    assert audit.detail == {"region": region, "number": 2, "reason": "test"}


def test_round_trip_to_region_dataset(session: Session, region: str, tmp_path: Path) -> None:
    data = _data()
    data["survey_rows"] = _survey(40)
    version = _new(session, region, data, tmp_path)
    session.expire_all()
    loaded = load_version(session.get_one(DatasetVersion, version.id), tmp_path)
    expected = RegionDataset.from_dict(region, data)
    assert isinstance(loaded, RegionDataset)
    assert loaded.to_dict() == expected.to_dict()
    assert loaded.survey_rows is not None
    assert np.array_equal(loaded.survey_rows, np.asarray(data["survey_rows"]))
    assert version.survey_respondents == 40
    assert (tmp_path / str(version.survey_path)).is_file()


def test_altered_survey_file_is_detected(session: Session, region: str, tmp_path: Path) -> None:
    data = _data()
    data["survey_rows"] = _survey(5)
    version = _new(session, region, data, tmp_path)
    np.savez(tmp_path / str(version.survey_path), survey_rows=np.full((5, 15), 100.0 / 15))
    with pytest.raises(SurveyFileError, match="does not match"):
        load_version(version, tmp_path)


def test_bad_usage_is_rejected_and_nothing_stored(
    session: Session, region: str, tmp_path: Path
) -> None:
    data = _data()
    data["usage_percent"]["city"]["0%"] -= 1.0  # the table now sums to 99 %
    data["survey_rows"] = _survey(4)

    def counts() -> tuple[int | None, ...]:
        return tuple(
            session.scalar(select(func.count()).select_from(m))
            for m in (DatasetVersion, RoadTypeStatsRow, UsageRow, AuditEntry)
        )

    before = counts()
    with pytest.raises(DatasetError, match=r"usage sums to 99\.000 %, expected 100 %"):
        _new(session, region, data, tmp_path)
    assert counts() == before
    assert not (tmp_path / "surveys").exists()


@pytest.mark.parametrize(
    ("stat", "value", "message"),
    [
        # Table 2's 114.38·10⁻⁶ m³ typed without its 10⁻⁶.
        ("S0_mean", 114.38, r"road_types\.city: S0_mean 114\.38 m³ .* outside the ISO 8608 bounds"),
        ("S0_std", 44.98, r"road_types\.city: S0_std 44\.98 m³ .* more than 3 × S0_mean"),
    ],
)
def test_s0_outside_the_iso_bounds_is_rejected_and_nothing_stored(
    session: Session, region: str, tmp_path: Path, stat: str, value: float, message: str
) -> None:
    _new(session, region, _data(), tmp_path)
    data = _data()
    data["road_types"]["city"][stat] = value
    data["survey_rows"] = _survey(4)

    def counts() -> tuple[int | None, ...]:
        return tuple(
            session.scalar(select(func.count()).select_from(m))
            for m in (DatasetVersion, RoadTypeStatsRow, UsageRow, AuditEntry)
        )

    before = counts()
    with pytest.raises(DatasetError, match=message):
        _new(session, region, data, tmp_path)
    assert counts() == before
    assert get_version(session, region).number == 1
    assert not (tmp_path / "surveys").exists()


def test_blank_reason_is_rejected(session: Session, region: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="reason"):
        create_dataset_version(
            session, region, _data(), author_id=None, reason="  ", data_dir=tmp_path
        )


def test_unknown_region(session: Session, tmp_path: Path) -> None:
    with pytest.raises(NotFoundError, match="no region 'nowhere'"):
        _new(session, "nowhere", _data(), tmp_path)


def test_orm_refuses_updates_and_deletes(session: Session, region: str, tmp_path: Path) -> None:
    version = _new(session, region, _data(), tmp_path)
    session.commit()
    version.reason = "rewritten history"
    with pytest.raises(DatasetImmutableError, match="change reason"), session.begin_nested():
        session.flush()
    session.rollback()
    stats = session.scalars(
        select(RoadTypeStatsRow).where(RoadTypeStatsRow.version_id == version.id)
    ).first()
    assert stats is not None
    stats.s0_mean_m3 = 1.0
    with pytest.raises(DatasetImmutableError, match="s0_mean_m3"), session.begin_nested():
        session.flush()
    session.rollback()
    with pytest.raises(DatasetImmutableError, match="deleted"), session.begin_nested():
        session.delete(version)
        session.flush()
    session.rollback()


@pytest.mark.parametrize("model", [DatasetVersion, RoadTypeStatsRow, UsageRow])
def test_database_refuses_updates_and_deletes(
    session: Session, region: str, tmp_path: Path, model: type[Any]
) -> None:
    # Bulk statements bypass the ORM events; the triggers installed by the migration catch them.
    _new(session, region, _data(), tmp_path)
    column = {DatasetVersion: "reason", RoadTypeStatsRow: "theta_mean", UsageRow: "percent"}[model]
    value: Any = "rewritten" if column == "reason" else 1.0
    with pytest.raises(IntegrityError, match="immutable"), session.begin_nested():
        session.execute(update(model).values({column: value}))
    with pytest.raises(IntegrityError, match="immutable"), session.begin_nested():
        session.execute(model.__table__.delete())


def test_diff_versions(session: Session, region: str, tmp_path: Path) -> None:
    v1 = _new(session, region, _data(), tmp_path)
    data = _data()
    data["road_types"]["city"]["S0_mean"] = 2e-4
    data["usage_percent"]["city"]["0%"] -= 0.5
    data["usage_percent"]["highway"]["100%"] += 0.5
    data["surveyed_customers"] = 1500
    data["survey_rows"] = _survey(3)
    v2 = _new(session, region, data, tmp_path)
    changes = diff_versions(v1, v2)
    assert changes[:4] == [
        FieldChange("surveyed_customers", 2000, 1500),
        FieldChange("road_types.city.S0_mean", 0.00011438, 2e-4),
        FieldChange("usage_percent.city.0%", 20.6, 20.6 - 0.5),
        FieldChange("usage_percent.highway.100%", 4.4, 4.4 + 0.5),
    ]
    assert changes[4].field == "survey_rows"
    assert changes[4].old is None and changes[4].new == v2.survey_sha256
    assert len(changes) == 5
    assert diff_versions(v1, v1) == []
