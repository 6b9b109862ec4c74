"""result.json schema 2: inline and sidecar forms, lazy loading, durability, schema-1 reading."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import roadload._result as result_module
from roadload._campaign import SimulationBlock
from roadload._datasets import reference_region
from roadload._life import compare
from roadload._quarter_car import DEFAULT_VEHICLE
from roadload._result import (
    INLINE_CUSTOMERS_MAX,
    SCHEMA_VERSION,
    SIDECAR_ALIGNMENT,
    CampaignResult,
    ResultError,
    build_result,
)
from roadload._settings import CampaignSettings

SCHEMA1 = Path(__file__).parent / "data" / "schema1"
SCHEMA1_FILES = sorted(SCHEMA1.glob("region_A_seed*.json"))
INLINE_KEYS = ("customers", "customer_simulation", "customer_assignment", "customer_usage_percent")
N, M = 12, 300
SMALL = 100  # an inline limit below M: the sidecar path at a test's size


def synthetic(seed: int, m: int = M, factor: float = 1.0, **changes: Any) -> CampaignResult:
    """A schema-2 result over lognormal 'simulations' (the result layer does not care)."""
    dataset = reference_region("A")
    settings = CampaignSettings(
        simulations_per_situation=N,
        profile_length_km=1.0,
        virtual_customers=m,
        bootstrap_replicates=100,
        **changes,
    ).resolved(surveyed_customers=m, has_survey_rows=False)
    rng = np.random.default_rng(1000 + seed)
    damage = {c: factor * rng.lognormal(3.0, 1.0, size=(N, 15)) for c in settings.criteria}
    block = SimulationBlock(
        indices=np.arange(N),
        damage=damage,
        s0=rng.random((N, 15)),
        theta=rng.random((N, 15)),
        speed_kmh=rng.random((N, 15)),
    )
    return build_result(dataset, DEFAULT_VEHICLE, settings, seed, block)


def assert_same_arrays(a: CampaignResult, b: CampaignResult) -> None:
    """Bit for bit: every per-customer and per-simulation array, and every statistic."""
    for c in a.settings.criteria:
        np.testing.assert_array_equal(a.customers[c], b.customers[c], strict=True)
        np.testing.assert_array_equal(a.simulations.damage[c], b.simulations.damage[c])
    np.testing.assert_array_equal(a.customer_simulation, b.customer_simulation, strict=True)
    np.testing.assert_array_equal(a.population.assignment, b.population.assignment, strict=True)
    np.testing.assert_array_equal(a.customer_usage_percent, b.customer_usage_percent, strict=True)
    for name in ("s0", "theta", "speed_kmh"):
        np.testing.assert_array_equal(getattr(a.simulations, name), getattr(b.simulations, name))
    assert a.quantiles == b.quantiles
    assert a.design_quantile_interval == b.design_quantile_interval
    assert a.convergence == b.convergence


def test_constants() -> None:
    assert SCHEMA_VERSION == 2
    assert INLINE_CUSTOMERS_MAX == 100_000


# -- schema 2, inline --------------------------------------------------------------------------
def test_inline_round_trip(tmp_path: Path) -> None:
    a = synthetic(1)
    path = tmp_path / "result.json"
    a.save(path)
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["schema_version"] == 2 and doc["random_streams"] == 2
    assert "customer_arrays" not in doc
    for key in INLINE_KEYS:
        assert key in doc, key
    assert np.asarray(doc["customer_usage_percent"]).shape == (M, 15)
    assert doc == a.to_dict(), "save writes the document to_dict describes"
    b = CampaignResult.load(path)
    assert b.random_streams == 2
    assert b.to_dict() == a.to_dict()
    assert_same_arrays(a, b)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_floats_round_trip_exactly(tmp_path: Path) -> None:
    """The shortest-repr writer must give back the same float64, awkward values included."""
    a = synthetic(2)
    awkward = np.array(
        [0.1 + 0.2, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -0.0, 1e16, 1 / 3]
    )
    damages = a.customers["sprung_acceleration"].copy()
    damages[: awkward.size] = awkward
    a = dataclasses.replace(a, customers=a.customers | {"sprung_acceleration": damages})
    for limit in (None, SMALL):
        path = tmp_path / f"r{limit}.json"
        a.save(path, inline_max=limit)
        b = CampaignResult.load(path)
        got = b.customers["sprung_acceleration"]
        assert got.tobytes() == damages.tobytes(), limit  # -0.0 too, so bytes, not ==
        assert_same_arrays(a, b)


@pytest.mark.parametrize("limit", [None, SMALL])
def test_nan_and_inf_are_refused_and_leave_nothing(tmp_path: Path, limit: int | None) -> None:
    a = synthetic(3)
    for bad in (np.nan, np.inf):
        damages = a.customers["sprung_acceleration"].copy()
        damages[7] = bad
        broken = dataclasses.replace(a, customers=a.customers | {"sprung_acceleration": damages})
        with pytest.raises(ValueError, match="not JSON compliant"):
            broken.save(tmp_path / "result.json", inline_max=limit)
        with pytest.raises(ValueError, match="not JSON compliant"):
            broken.document_and_sidecar(inline_max=limit)
    bad_quantiles = dataclasses.replace(a, quantiles={"sprung_acceleration": {"0.5": np.nan}})
    with pytest.raises(ValueError, match="not JSON compliant"):
        bad_quantiles.save(tmp_path / "result.json", inline_max=limit)
    assert list(tmp_path.iterdir()) == []


# -- schema 2, sidecar -------------------------------------------------------------------------
def test_sidecar_round_trip_and_layout(tmp_path: Path) -> None:
    a = synthetic(4)
    path = tmp_path / "result.json"
    a.save(path, inline_max=SMALL)
    sidecar = tmp_path / "result.json.customers.bin"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json", sidecar.name]
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["schema_version"] == 2 and doc["random_streams"] == 2
    for key in INLINE_KEYS:
        assert key not in doc, key
    manifest = doc["customer_arrays"]
    raw = sidecar.read_bytes()
    assert manifest["file"] == sidecar.name
    assert manifest["bytes"] == len(raw)
    assert manifest["sha256"] == hashlib.sha256(raw).hexdigest()
    expected = {f"customers/{c}": a.customers[c] for c in a.settings.criteria} | {
        "customer_simulation": a.customer_simulation,
        "customer_assignment": a.population.assignment,
        "customer_usage_percent": 100.0 * a.population.usage,
    }
    assert set(manifest["arrays"]) == set(expected)
    end = 0
    for name, spec in sorted(manifest["arrays"].items(), key=lambda kv: kv[1]["offset"]):
        want = expected[name]
        assert spec["dtype"] == ("<i8" if name == "customer_simulation" else "<f8"), name
        assert spec["shape"] == list(want.shape), name
        assert spec["offset"] % SIDECAR_ALIGNMENT == 0 and spec["offset"] >= end, name
        # Read the layout as an outside reader would: raw little-endian C-order at the offset.
        count = int(np.prod(spec["shape"]))
        got = np.frombuffer(raw, dtype=spec["dtype"], count=count, offset=spec["offset"])
        np.testing.assert_array_equal(got.reshape(spec["shape"]), want)
        end = spec["offset"] + got.nbytes
    assert end == len(raw)

    b = CampaignResult.load(path, verify=True)
    assert_same_arrays(a, b)
    assert b.to_dict() == a.to_dict(), "the inline document of the loaded result is the same"
    # Saved again through the mapped population: same bytes (usage percent is not recomputed).
    again = tmp_path / "again"
    again.mkdir()
    b.save(again / "result.json", inline_max=SMALL)
    assert (again / "result.json.customers.bin").read_bytes() == raw


def test_module_threshold_applies(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(result_module, "INLINE_CUSTOMERS_MAX", SMALL)
    synthetic(5).save(tmp_path / "r.json")
    assert (tmp_path / "r.json.customers.bin").is_file()
    assert "customer_arrays" in json.loads((tmp_path / "r.json").read_text())
    monkeypatch.setattr(result_module, "INLINE_CUSTOMERS_MAX", M)  # M itself stays inline
    synthetic(5).save(tmp_path / "r.json")
    assert "customers" in json.loads((tmp_path / "r.json").read_text())
    assert not (tmp_path / "r.json.customers.bin").exists(), "the stale sidecar is removed"


def test_sidecar_is_mapped_lazily(tmp_path: Path) -> None:
    a = synthetic(6)
    path = tmp_path / "result.json"
    a.save(path, inline_max=SMALL)
    b = CampaignResult.load(path)

    def mapped(arr: np.ndarray) -> bool:
        while arr is not None:
            if isinstance(arr, np.memmap):
                return True
            arr = arr.base  # type: ignore[assignment]
        return False

    for arr in (
        *b.customers.values(),
        b.population.assignment,
        b.customer_simulation,
        b.customer_usage_percent,
    ):
        assert mapped(arr)
        assert not arr.flags.writeable, "a loaded result cannot write into its file"
    # The fractions are derived on first use only, then kept.
    assert "usage" not in vars(b.population)
    np.testing.assert_array_equal(b.population.usage, a.customer_usage_percent / 100.0)
    assert "usage" in vars(b.population)
    # customer_simulation is the stored array for the campaign's N, derived for a smaller n.
    assert mapped(b.population.simulation_index(N))
    np.testing.assert_array_equal(
        b.population.simulation_index(N // 2), a.population.simulation_index(N // 2)
    )


def test_document_and_sidecar_match_save(tmp_path: Path) -> None:
    a = synthetic(7)
    content, sidecar = a.document_and_sidecar("mine.json", inline_max=SMALL)
    assert sidecar is not None and sidecar.file == "mine.json.customers.bin"
    stream = io.BytesIO()
    sidecar.write(stream)
    assert len(stream.getvalue()) == sidecar.nbytes
    a.save(tmp_path / "mine.json", inline_max=SMALL)
    assert (tmp_path / "mine.json").read_bytes() == content
    assert (tmp_path / sidecar.file).read_bytes() == stream.getvalue()
    inline, none = a.document_and_sidecar()
    assert none is None and json.loads(inline) == a.to_dict()


def test_sidecar_missing_or_damaged_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    synthetic(8).save(path, inline_max=SMALL)
    sidecar = tmp_path / "result.json.customers.bin"
    raw = sidecar.read_bytes()

    sidecar.write_bytes(raw[:-1])
    with pytest.raises(ResultError, match=r"sidecar of \d+ bytes where result\.json says"):
        CampaignResult.load(path)
    sidecar.write_bytes(raw + b"\0")
    with pytest.raises(ResultError, match=r"sidecar of \d+ bytes where result\.json says"):
        CampaignResult.load(path)
    # Same size, other content: only the hash sees it, so only verify=True refuses it.
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    sidecar.write_bytes(bytes(flipped))
    CampaignResult.load(path)
    with pytest.raises(ResultError, match="SHA-256"):
        CampaignResult.load(path, verify=True)
    sidecar.unlink()
    with pytest.raises(ResultError, match=r"sidecar named by result\.json is missing"):
        CampaignResult.load(path)


def test_sidecar_document_needs_base_dir_and_a_plain_name(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    synthetic(9).save(path, inline_max=SMALL)
    doc = json.loads(path.read_text())
    with pytest.raises(ResultError, match="base_dir"):
        CampaignResult.from_dict(doc)
    assert CampaignResult.from_dict(doc, base_dir=tmp_path).customers
    for bad in ("../result.json.customers.bin", "/etc/passwd", "", ".."):
        doc["customer_arrays"]["file"] = bad
        with pytest.raises(ResultError, match="must be a file name"):
            CampaignResult.from_dict(doc, base_dir=tmp_path)


def test_sidecar_manifest_mismatches_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    synthetic(10).save(path, inline_max=SMALL)
    doc = json.loads(path.read_text())
    cases = {
        "dtype": lambda d: d["arrays"]["customer_assignment"].update(dtype="<f4"),
        "shape": lambda d: d["arrays"]["customer_usage_percent"].update(shape=[M, 14]),
        "outside the file": lambda d: d["arrays"]["customer_simulation"].update(offset=10**9),
        "missing field": lambda d: d["arrays"].pop("customer_simulation"),
    }
    for message, damage in cases.items():
        broken = json.loads(json.dumps(doc))
        damage(broken["customer_arrays"])
        with pytest.raises(ResultError, match=message):
            CampaignResult.from_dict(broken, base_dir=tmp_path)


def test_save_leaves_no_temporary_files(tmp_path: Path) -> None:
    a = synthetic(11)
    for limit in (None, SMALL, None, SMALL):
        a.save(tmp_path / "result.json", inline_max=limit)
        names = sorted(p.name for p in tmp_path.iterdir())
        want = ["result.json"] + (["result.json.customers.bin"] if limit else [])
        assert names == want, names


# -- schema versions ---------------------------------------------------------------------------
@pytest.mark.parametrize("version", [0, 3, "2", None, True, 2.5])
def test_unknown_schema_version_is_refused(version: object) -> None:
    doc = synthetic(12).to_dict()
    doc["schema_version"] = version
    with pytest.raises(ResultError, match="unsupported result schema_version"):
        CampaignResult.from_dict(doc)


def test_schema2_needs_random_streams() -> None:
    doc = synthetic(12).to_dict()
    del doc["random_streams"]
    with pytest.raises(ResultError, match="missing field 'random_streams'"):
        CampaignResult.from_dict(doc)


@pytest.mark.parametrize("path", SCHEMA1_FILES, ids=lambda p: p.name)
def test_schema1_fixture_reads_and_round_trips(path: Path, tmp_path: Path) -> None:
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["schema_version"] == 1
    r = CampaignResult.load(path)
    assert r.random_streams == 1
    m = doc["settings"]["virtual_customers"]
    assert r.population.usage.shape == (m, 15)
    out = r.to_dict()
    # Every schema-1 key keeps its value (so its meaning); schema 2 only adds random_streams
    # and realised (derived from the draws), and settings declared since, at their defaults.
    assert set(out) - set(doc) == {"random_streams", "realised"}
    defaults = CampaignSettings().to_dict()
    for key, value in doc.items():
        if key == "settings":
            assert out[key] == defaults | value
        elif key != "schema_version":
            assert out[key] == value, key
    for c in r.settings.criteria:
        np.testing.assert_array_equal(r.customers[c], np.asarray(doc["customers"][c]))
        assert r.quantiles[c] == doc["quantiles"][c]
    np.testing.assert_array_equal(r.customer_simulation, doc["customer_simulation"])
    # Re-saved, it is a schema-2 document that still says which streams made it.
    for limit in (None, SMALL):
        target = tmp_path / f"resaved_{limit}.json"
        r.save(target, inline_max=limit)
        again = json.loads(target.read_text())
        assert again["schema_version"] == 2 and again["random_streams"] == 1
        back = CampaignResult.load(target)
        assert back.random_streams == 1
        assert_same_arrays(r, back)


def test_compare_across_schemas(tmp_path: Path) -> None:
    s1 = CampaignResult.load(SCHEMA1 / "region_A_seed1.json")
    s2_old = CampaignResult.load(SCHEMA1 / "region_A_seed2.json")
    # The same population written as schema 2 with a sidecar: the comparison must not move.
    s2_old.save(tmp_path / "seed2.json", inline_max=SMALL)
    s2_new = CampaignResult.load(tmp_path / "seed2.json")
    before = compare({"one": s1, "two": s2_old}, "one").to_dict()
    after = compare({"one": s1, "two": s2_new}, "one").to_dict()
    assert after == before
    # And against a result built by this release (streams 2) with the fixture's settings.
    settings = dataclasses.asdict(s1.settings)
    fresh = synthetic(
        13, m=500, mileage_km=settings["mileage_km"], basquin_beta=settings["basquin_beta"]
    )
    assert fresh.random_streams == 2 and fresh.settings.criteria == s1.settings.criteria
    fresh.save(tmp_path / "fresh.json", inline_max=SMALL)
    loaded = CampaignResult.load(tmp_path / "fresh.json")
    cmp = compare({"schema1": s1, "schema2": loaded}, "schema1")
    table = cmp.tables[1]
    assert table.name == "schema2" and not table.paired
    assert table.design_ratio.low <= table.design_ratio.estimate <= table.design_ratio.high
    assert cmp.target == pytest.approx(np.quantile(s1.customers["sprung_acceleration"], 0.99))
    reverse = compare({"schema1": s1, "schema2": loaded}, "schema2")
    assert reverse.target == pytest.approx(
        np.quantile(loaded.customers["sprung_acceleration"], 0.99)
    )


def test_a_seed_beyond_64_bits_is_still_written(tmp_path: Path) -> None:
    """orjson stops at 64-bit integers; the CLI takes any seed >= 0 (the stdlib path writes it)."""
    a = dataclasses.replace(synthetic(14), seed=2**70 + 1)
    for limit in (None, SMALL):
        path = tmp_path / f"r{limit}.json"
        a.save(path, inline_max=limit)
        b = CampaignResult.load(path)
        assert b.seed == 2**70 + 1 and isinstance(b.seed, int)
        assert_same_arrays(a, b)
