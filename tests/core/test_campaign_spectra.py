"""Rainflow range spectra in every campaign: counted, stored in their sidecar, used at any β."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import roadload._result as result_module
from roadload._campaign import (
    SimulationBlock,
    _situation_road,
    effective_vehicle,
    regenerate_road,
    simulate_customers,
)
from roadload._datasets import reference_region
from roadload._fused import RangeSpectrum, default_range_bins, simulate_damage
from roadload._population import customer_damage
from roadload._quarter_car import DEFAULT_VEHICLE, discretize
from roadload._result import (
    SIDECAR_ALIGNMENT,
    CampaignResult,
    ResultError,
    run_campaign,
    spectra_damage,
)
from roadload._settings import CampaignSettings
from roadload._situations import SITUATIONS

DATA = Path(__file__).parent / "data"
A = reference_region("A")
ALL_FOUR = ("sprung_acceleration", "unsprung_acceleration", "tyre_force", "suspension_force")
N, M, SEED = 3, 200, 5
SETTINGS = CampaignSettings(
    simulations_per_situation=N,
    profile_length_km=1.0,
    virtual_customers=M,
    bootstrap_replicates=20,
    criteria=ALL_FOUR,
)
# The measured binning error of the "mean" estimate (25 bins a decade, docs/spectra.md) is at
# most 8e-6 at β = 3, 4e-4 at β = 6 and 3.1e-3 at β = 9 over 150 profiles of 1 km and 30 of
# 20 km: 2 % bounds it with room, and a wrong bin, sum or weight would be far outside it.
BINNING_RTOL = 0.02


@pytest.fixture(scope="module")
def result() -> CampaignResult:
    return run_campaign(A, DEFAULT_VEHICLE, SETTINGS, SEED)


@pytest.fixture(scope="module")
def exact(result: CampaignResult) -> dict[float, dict[str, np.ndarray]]:
    """simulate_damage of the regenerated profiles at β = 2, 3, 6, 9: (N, 15) per criterion."""
    cars = {p: DEFAULT_VEHICLE.quarter_car(p) for p in {s.payload for s in SITUATIONS}}
    betas = (2.0, 3.0, 6.0, 9.0)
    out = {b: {c: np.empty((N, 15)) for c in ALL_FOUR} for b in betas}
    for i in range(N):
        for j, situation in enumerate(SITUATIONS):
            _, _, speed, profile = regenerate_road(A, result.settings, SEED, i, j)
            dt = result.settings.spatial_step_m / (speed / 3.6)
            model = discretize(cars[situation.payload], dt, hold="foh")
            for b in betas:
                values = simulate_damage(model, profile.heights, b, outputs=ALL_FOUR)
                for k, c in enumerate(ALL_FOUR):
                    out[b][c][i, j] = values[k]
    return out


# -- (a) damage at other exponents from the spectra ---------------------------------------------
def test_the_campaign_stores_a_spectrum_per_profile_and_criterion(result: CampaignResult) -> None:
    assert result.has_spectra
    assert result.spectrum_bins == {c: default_range_bins(c) for c in ALL_FOUR}
    for c in ALL_FOUR:
        spectra = result.profile_spectra(c)
        assert spectra.shape == (N, 15, 3, result.spectrum_bins[c].n_bins + 2)
        assert spectra.dtype == np.float64
        # Every profile has cycles, none below the underflow or above the default spans.
        assert np.all(spectra[:, :, 0].sum(axis=-1) > 100)
        assert np.all(spectra[:, :, :, -1] == 0.0), "a cycle reached the overflow"
        one = result.profile_spectrum(c, 1, 4)
        assert isinstance(one, RangeSpectrum)
        np.testing.assert_array_equal(one.counts, spectra[1, 4, 0])
        np.testing.assert_array_equal(one.range_square_sums, spectra[1, 4, 2])


@pytest.mark.parametrize("beta", [3.0, 6.0, 9.0])
def test_damage_from_the_spectra_is_within_the_binning_error(
    result: CampaignResult, exact: dict[float, dict[str, np.ndarray]], beta: float
) -> None:
    for c in ALL_FOUR:
        # The estimate itself, also at the campaign's β where profile_damage_at is exact.
        estimate = spectra_damage(result.profile_spectra(c), beta)
        np.testing.assert_allclose(estimate, exact[beta][c], rtol=BINNING_RTOL, err_msg=c)
        # It is RangeSpectrum.damage, vectorised (same operations, same summation order).
        one = result.profile_spectrum(c, 2, 7).damage(beta)
        assert estimate[2, 7] == pytest.approx(one, rel=1e-14)
    at = result.profile_damage_at(beta)
    for c in ALL_FOUR:
        if beta == result.settings.basquin_beta:
            # The stored damage itself: exactly the kernel's.
            np.testing.assert_array_equal(at[c], exact[beta][c], err_msg=c)
        else:
            np.testing.assert_allclose(at[c], exact[beta][c], rtol=BINNING_RTOL, err_msg=c)


def test_damage_at_beta_2_is_exact(
    result: CampaignResult, exact: dict[float, dict[str, np.ndarray]]
) -> None:
    """Σn·Δ² is stored: the mean-and-spread estimate is exact at β = 2 but for rounding."""
    for c, damage in result.profile_damage_at(2.0).items():
        np.testing.assert_allclose(damage, exact[2.0][c], rtol=1e-9, err_msg=c)


def test_customer_damage_at_is_the_campaign_formula(result: CampaignResult) -> None:
    index, usage = result.customer_simulation, result.population.usage
    at_9 = result.customer_damage_at(9.0)
    for c, d in result.profile_damage_at(9.0).items():
        np.testing.assert_array_equal(at_9[c], customer_damage(d, index, usage, result.scale))
    own = result.customer_damage_at(result.settings.basquin_beta)
    for c in ALL_FOUR:
        np.testing.assert_array_equal(own[c], result.customers[c])
    with pytest.raises(ValueError, match="beta"):
        result.customer_damage_at(-1.0)


# -- (b) a customer's spectrum ------------------------------------------------------------------
def test_customer_spectrum_is_its_usage_weighted_mileage_scaled_profiles(
    result: CampaignResult,
) -> None:
    usage = result.population.usage
    for customer in (0, 17, M - 1):
        s = int(result.customer_simulation[customer])
        for c in ALL_FOUR:
            got = result.customer_spectrum(customer, c)
            profiles = [result.profile_spectrum(c, s, j) for j in range(15)]
            want = RangeSpectrum.combine(profiles, result.scale * usage[customer])
            # Σ_j (scale·u_j)·x_j against scale·Σ_j u_j·x_j: the same terms, other rounding.
            for name in ("counts", "range_sums", "range_square_sums"):
                np.testing.assert_allclose(
                    getattr(got, name), getattr(want, name), rtol=1e-12, atol=0, err_msg=name
                )
            # At the campaign's β the spectrum's damage is the stored one within the binning.
            assert got.damage(result.settings.basquin_beta) == pytest.approx(
                result.customers[c][customer], rel=BINNING_RTOL
            )
            levels, above = got.exceedance()
            assert levels.shape == above.shape == (got.bins.n_bins + 1,)
            assert above[0] == pytest.approx(got.counts[1:].sum(), rel=1e-12)
            assert np.all(np.diff(above) <= 0)


def test_customer_spectrum_damage_equals_stored_damage_at_beta_2() -> None:
    """A campaign run at β = 2, where the spectrum's damage is exact (Σn·Δ² is stored).

    What is left is rounding: the stored damage sums the cycles' n·Δ² in the kernel's order,
    the spectrum per bin and then over bins, and the weights multiply sums, not cycles.
    """
    settings = CampaignSettings(
        simulations_per_situation=2,
        profile_length_km=0.4,
        virtual_customers=50,
        bootstrap_replicates=20,
        basquin_beta=2.0,
    )
    r = run_campaign(A, DEFAULT_VEHICLE, settings, 9)
    for c in r.settings.criteria:
        for customer in range(0, 50, 7):
            got = r.customer_spectrum(customer, c).damage(2.0)
            assert got == pytest.approx(r.customers[c][customer], rel=1e-9), (c, customer)


def test_quantile_customer_is_the_nearest_rank(result: CampaignResult) -> None:
    for c in ALL_FOUR:
        order = np.argsort(result.customers[c], kind="stable")
        # q = 0.9 of 200: position ceil(180) − 1 = 179 (0.9 read as 9/10).
        assert result.quantile_customer(0.9, c) == order[179]
        assert result.quantile_customer(0.0, c) == order[0]
        assert result.quantile_customer(1.0, c) == order[M - 1]
        assert result.quantile_customer(0.5025, c) == order[math.ceil(0.5025 * M) - 1]
        ranked_9 = np.argsort(result.customer_damage_at(9.0)[c], kind="stable")
        assert result.quantile_customer(0.99, c, beta=9.0) == ranked_9[197]
    with pytest.raises(ValueError, match=r"q must be in \[0, 1\]"):
        result.quantile_customer(1.5, ALL_FOUR[0])
    with pytest.raises(ValueError, match="criterion must be one of"):
        result.quantile_customer(0.5, "suspension_travel")


# -- (c) storage --------------------------------------------------------------------------------
def _manifest(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc


def test_save_and_load_round_trip_with_the_spectra_sidecar(
    result: CampaignResult, tmp_path: Path
) -> None:
    path = tmp_path / "result.json"
    result.save(path)
    sidecar = tmp_path / "result.json.spectra.bin"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json", sidecar.name]
    spec = _manifest(path)["spectra"]
    raw = sidecar.read_bytes()
    assert spec["file"] == sidecar.name and spec["bytes"] == len(raw)
    assert spec["sha256"] == hashlib.sha256(raw).hexdigest()
    assert spec["quantities"] == ["counts", "range_sums", "range_sq_sums"]
    assert set(spec["arrays"]) == set(spec["bins"]) == set(ALL_FOUR)
    for c in ALL_FOUR:
        bins = default_range_bins(c)
        assert spec["bins"][c] == {"lower": bins.lower, "upper": bins.upper, "per_decade": 25}
        a = spec["arrays"][c]
        assert a["dtype"] == "<f8" and a["shape"] == [N, 15, 3, bins.n_bins + 2]
        assert a["offset"] % SIDECAR_ALIGNMENT == 0
        # As an outside reader would: raw little-endian C order at the offset.
        got = np.frombuffer(raw, "<f8", count=math.prod(a["shape"]), offset=a["offset"])
        np.testing.assert_array_equal(got.reshape(a["shape"]), result.profile_spectra(c))

    back = CampaignResult.load(path, verify=True)
    assert back.has_spectra and back.spectrum_bins == result.spectrum_bins
    for c in ALL_FOUR:
        stored = back.profile_spectra(c)
        np.testing.assert_array_equal(stored, result.profile_spectra(c))
        assert not stored.flags.writeable
        base: np.ndarray | None = stored
        while base is not None and not isinstance(base, np.memmap):
            base = base.base
        assert isinstance(base, np.memmap), "the spectra are mapped, not read"
        np.testing.assert_array_equal(
            back.profile_damage_at(9.0)[c], result.profile_damage_at(9.0)[c]
        )
        # The mapped population's usage is percent / 100: the same fractions to rounding.
        np.testing.assert_allclose(
            back.customer_spectrum(5, c).range_sums,
            result.customer_spectrum(5, c).range_sums,
            rtol=1e-14,
        )

    # Also beside a customer sidecar: both written, both read.
    other = tmp_path / "big"
    other.mkdir()
    result.save(other / "result.json", inline_max=10)
    assert sorted(p.name for p in other.iterdir()) == [
        "result.json",
        "result.json.customers.bin",
        "result.json.spectra.bin",
    ]
    both = CampaignResult.load(other / "result.json", verify=True)
    # The loaded usage is the stored percent / 100: the fractions to within rounding (1 ulp).
    np.testing.assert_allclose(
        both.customer_damage_at(3.0)["tyre_force"],
        result.customer_damage_at(3.0)["tyre_force"],
        rtol=1e-14,
    )


def test_sidecars_are_written_before_result_json(
    result: CampaignResult, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    order: list[str] = []
    original = result_module._durable_write

    def recording(target: Path, write: Any) -> None:
        original(target, write)
        order.append(target.name)

    monkeypatch.setattr(result_module, "_durable_write", recording)
    result.save(tmp_path / "result.json", inline_max=10)
    assert order[-1] == "result.json"
    assert set(order[:-1]) == {"result.json.customers.bin", "result.json.spectra.bin"}


def test_damaged_spectra_sidecar_is_refused(result: CampaignResult, tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    result.save(path)
    sidecar = tmp_path / "result.json.spectra.bin"
    raw = sidecar.read_bytes()

    sidecar.write_bytes(raw[:-8])
    with pytest.raises(ResultError, match=r"sidecar of \d+ bytes where result\.json says"):
        CampaignResult.load(path)
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 0x01
    sidecar.write_bytes(bytes(flipped))
    CampaignResult.load(path)  # same size: only the hash sees it
    with pytest.raises(ResultError, match="SHA-256"):
        CampaignResult.load(path, verify=True)
    sidecar.unlink()
    # Missing altogether (result.json copied alone): readable, without spectra, saying why.
    alone = CampaignResult.load(path)
    assert not alone.has_spectra
    assert alone.customers.keys() == result.customers.keys()
    with pytest.raises(ResultError, match=r"is not beside result\.json"):
        alone.profile_damage_at(3.0)

    sidecar.write_bytes(raw)
    doc = _manifest(path)
    for bad in ("../result.json.spectra.bin", "/etc/passwd", "", "..", "a\\b"):
        broken = json.loads(json.dumps(doc))
        broken["spectra"]["file"] = bad
        with pytest.raises(ResultError, match=r"spectra\.file must be a file name"):
            CampaignResult.from_dict(broken, base_dir=tmp_path)
    cases: dict[str, Callable[[dict[str, Any]], object]] = {
        "shape": lambda s: s["bins"]["tyre_force"].update(per_decade=20),
        "dtype": lambda s: s["arrays"]["tyre_force"].update(dtype="<f4"),
        "outside the file": lambda s: s["arrays"]["sprung_acceleration"].update(offset=10**9),
        "quantities": lambda s: s.update(quantities=["counts"]),
        "range bins": lambda s: s["bins"]["tyre_force"].update(lower=-1.0),
        "missing field": lambda s: s["arrays"].pop("suspension_force"),
    }
    for message, damage in cases.items():
        broken = json.loads(json.dumps(doc))
        damage(broken["spectra"])
        with pytest.raises(ResultError, match=message):
            CampaignResult.from_dict(broken, base_dir=tmp_path)


def test_a_result_without_spectra_removes_a_stale_sidecar(
    result: CampaignResult, tmp_path: Path
) -> None:
    path = tmp_path / "result.json"
    result.save(path)
    old = CampaignResult.from_dict(json.loads((DATA / "schema2" / "B_seed7.json").read_text()))
    old.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    assert "spectra" not in _manifest(path) and not CampaignResult.load(path).has_spectra


def test_without_base_dir_the_spectra_are_not_mapped(
    result: CampaignResult, tmp_path: Path
) -> None:
    path = tmp_path / "result.json"
    result.save(path)
    doc = _manifest(path)
    r = CampaignResult.from_dict(doc)
    assert not r.has_spectra
    np.testing.assert_array_equal(r.customers["tyre_force"], result.customers["tyre_force"])
    with pytest.raises(ResultError, match="base_dir"):
        r.profile_damage_at(3.0)


# -- (d) results written before spectra ---------------------------------------------------------
@pytest.mark.parametrize(
    "file", ["schema2/B_seed7.json", "schema2/A_seed3_tyre125.json", "schema1/region_A_seed1.json"]
)
def test_older_results_load_without_spectra(file: str, tmp_path: Path) -> None:
    r = CampaignResult.load(DATA / file)
    assert not r.has_spectra
    c = r.settings.criteria[0]
    calls: dict[str, Callable[[], object]] = {
        "spectrum_bins": lambda: r.spectrum_bins,
        "profile_spectra": lambda: r.profile_spectra(c),
        "profile_spectrum": lambda: r.profile_spectrum(c, 0, 0),
        "profile_damage_at": lambda: r.profile_damage_at(3.0),
        "customer_damage_at": lambda: r.customer_damage_at(r.settings.basquin_beta),
        "customer_spectrum": lambda: r.customer_spectrum(0, c),
        "quantile_customer": lambda: r.quantile_customer(0.5, c),
    }
    for name, call in calls.items():
        with pytest.raises(ResultError, match="holds no rainflow range spectra"):
            call()
            pytest.fail(f"{name} did not raise")
    assert r.spectra_arrays() is None


# -- (e) the damage is the damage-only kernel's, bit for bit ------------------------------------
def test_damage_is_unchanged_bit_for_bit() -> None:
    # Against the schema-2 fixture, written before spectra were counted.
    old = json.loads((DATA / "schema2" / "B_seed7.json").read_text())
    settings = CampaignSettings.from_dict(old["settings"])
    block = simulate_customers(
        reference_region("B"), effective_vehicle(DEFAULT_VEHICLE, None, settings), settings, 7,
        [0, 3],
    )  # fmt: skip
    assert block.has_spectra
    for c in settings.criteria:
        np.testing.assert_array_equal(block.damage[c], np.asarray(old["simulations"][c])[[0, 3]])
    # Against the damage-only kernel on the campaign's own float32 profiles, four criteria.
    small = SETTINGS.resolved(surveyed_customers=A.surveyed_customers, has_survey_rows=False)
    block = simulate_customers(A, DEFAULT_VEHICLE, small, SEED, [1])
    for j in (0, 7, 14):
        _, _, profile = _situation_road(A, small, SEED, 1, j, dtype=np.float32)
        dt = small.spatial_step_m / (block.speed_kmh[0, j] / 3.6)
        model = discretize(DEFAULT_VEHICLE.quarter_car(SITUATIONS[j].payload), dt, hold="foh")
        alone = simulate_damage(model, profile.heights, small.basquin_beta, outputs=ALL_FOUR)
        for k, c in enumerate(ALL_FOUR):
            assert block.damage[c][0, j] == alone[k], (j, c)


# -- (f) two roads per situation ----------------------------------------------------------------
def test_spectra_of_two_roads_per_situation_are_summed() -> None:
    settings = CampaignSettings(
        simulations_per_situation=1, profile_length_km=0.6, roads_per_situation=2
    ).resolved(surveyed_customers=A.surveyed_customers, has_survey_rows=False)
    block = simulate_customers(A, DEFAULT_VEHICLE, settings, 3, [0])
    criteria = settings.criteria
    bins = [default_range_bins(c) for c in criteria]
    for j in (2, 11):
        dt = settings.spatial_step_m / (block.speed_kmh[0, j] / 3.6)
        model = discretize(DEFAULT_VEHICLE.quarter_car(SITUATIONS[j].payload), dt, hold="foh")
        per_road = []
        for road in (0, 1):
            _, _, profile = _situation_road(A, settings, 3, 0, j, road=road, dtype=np.float32)
            per_road.append(
                simulate_damage(model, profile.heights, 6.0, outputs=criteria, spectra=bins)[1]
            )
        for k, c in enumerate(criteria):
            one, two = per_road[0][k], per_road[1][k]
            want = np.stack([one.counts, one.range_sums, one.range_square_sums]) + np.stack(
                [two.counts, two.range_sums, two.range_square_sums]
            )
            # Road 0 assigned, road 1 added: the very additions, so bit for bit.
            np.testing.assert_array_equal(block.spectra[c][0, j], want, err_msg=c)
            assert two.counts.sum() > 0 and one.counts.sum() > 0


def test_concatenate_carries_spectra_only_when_every_block_has_them() -> None:
    settings = CampaignSettings(simulations_per_situation=3, profile_length_km=0.2)
    a = simulate_customers(A, DEFAULT_VEHICLE, settings, 1, [0, 2])
    b = simulate_customers(A, DEFAULT_VEHICLE, settings, 1, [1])
    both = SimulationBlock.concatenate([a, b])
    whole = simulate_customers(A, DEFAULT_VEHICLE, settings, 1, range(3))
    for c in settings.criteria:
        np.testing.assert_array_equal(both.spectra[c], whole.spectra[c])
    bare = SimulationBlock(b.indices, b.damage, b.s0, b.theta, b.speed_kmh)
    merged = SimulationBlock.concatenate([a, bare])
    assert not merged.has_spectra and merged.spectrum_bins == {}
    np.testing.assert_array_equal(
        merged.damage["sprung_acceleration"], whole.damage["sprung_acceleration"]
    )
