"""Road model: ISO 8608 spectrum and classes, profile generation (METHOD.md §2)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import special, stats

import roadload._road as road_module
from roadload._identification import welch_psd
from roadload._road import (
    ISO_CLASS_BOUNDS,
    ISO_CLASS_GEOMETRIC_MEAN,
    N0_PER_M,
    ZIGGURAT_R,
    RoadProfile,
    fft_length,
    generate_profile,
    iso8608_class,
    iso8608_psd,
    standard_normals,
)

DX = 0.05


# ------------------------------------------------------------------------------------------
# ISO 8608


def test_psd_is_s0_at_n0_and_falls_with_waviness() -> None:
    assert N0_PER_M == 0.1
    gd = iso8608_psd([0.1, 0.2, 1.0], 64e-6)
    np.testing.assert_allclose(gd, [64e-6, 16e-6, 0.64e-6], rtol=1e-14)
    gd = iso8608_psd(np.array([0.05]), 1e-4, waviness=3.0)
    np.testing.assert_allclose(gd, [8e-4], rtol=1e-14)
    assert iso8608_psd(0.1, 2e-6, n0=0.2, waviness=2.0) == pytest.approx(8e-6, rel=1e-14)


@pytest.mark.parametrize("bad_n", [[0.0, 0.1], [-1.0], [np.nan]])
def test_psd_rejects_non_positive_frequency(bad_n: list[float]) -> None:
    with pytest.raises(ValueError, match="spatial frequencies"):
        iso8608_psd(bad_n, 1e-4)


@pytest.mark.parametrize("bad_s0", [0.0, -1e-6, np.nan, np.inf])
def test_psd_rejects_bad_s0(bad_s0: float) -> None:
    with pytest.raises(ValueError, match="s0"):
        iso8608_psd([0.1], bad_s0)


def test_iso_classes_bounds_and_geometric_means() -> None:
    assert list(ISO_CLASS_BOUNDS) == list("ABCDEFGH")
    assert ISO_CLASS_BOUNDS["A"] == (0.0, 32e-6)
    assert ISO_CLASS_BOUNDS["B"] == (32e-6, 128e-6)
    assert ISO_CLASS_BOUNDS["C"] == (128e-6, 512e-6)
    assert ISO_CLASS_BOUNDS["H"][1] == math.inf
    letters = list(ISO_CLASS_BOUNDS)
    for lower, upper in itertools.pairwise(letters):
        assert ISO_CLASS_BOUNDS[lower][1] == ISO_CLASS_BOUNDS[upper][0]
    for letter, mean in ISO_CLASS_GEOMETRIC_MEAN.items():
        low, high = ISO_CLASS_BOUNDS[letter]
        if letter not in ("A", "H"):  # open-ended classes: ISO gives their means as 16e-6 · 4^k
            assert mean == pytest.approx(math.sqrt(low * high), rel=1e-12)
        assert iso8608_class(mean) == letter
    assert ISO_CLASS_GEOMETRIC_MEAN["A"] == pytest.approx(16e-6)
    assert ISO_CLASS_GEOMETRIC_MEAN["B"] == pytest.approx(64e-6)


def test_iso_class_boundaries_belong_to_the_upper_class() -> None:
    assert iso8608_class(32e-6) == "B"
    assert iso8608_class(np.nextafter(32e-6, 0.0)) == "A"
    assert iso8608_class(128e-6) == "C"
    assert iso8608_class(np.nextafter(128e-6, 0.0)) == "B"
    assert iso8608_class(1e-12) == "A"
    assert iso8608_class(131072e-6) == "H"
    assert iso8608_class(1.0) == "H"
    # the paper's region A city roads (114e-6 m³) are class B, off-road (604e-6 m³) class D
    assert iso8608_class(114.38e-6) == "B"
    assert iso8608_class(603.63e-6) == "D"


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_iso_class_rejects_bad_s0(bad: float) -> None:
    with pytest.raises(ValueError, match="s0"):
        iso8608_class(bad)


# ------------------------------------------------------------------------------------------
# generation: structure, determinism, draw order


def test_profile_structure() -> None:
    p = generate_profile(64e-6, 1.0, 1000.0, np.random.default_rng(0))
    assert isinstance(p, RoadProfile)
    assert p.heights.shape == (20_000,)
    assert p.heights.dtype == np.float64
    assert not p.heights.flags.writeable
    assert p.spatial_step_m == DX
    assert p.section_length_m == 200.0
    assert p.length_m == pytest.approx(1000.0)
    assert p.n_sections == 5
    np.testing.assert_allclose(p.distance_m[:3], [0.0, 0.05, 0.1])
    assert p.distance_m.shape == p.heights.shape
    assert np.all(p.section_ratios > 0.0)


def test_partial_and_irregular_sections() -> None:
    p = generate_profile(64e-6, 1.0, 1050.0, np.random.default_rng(0))
    assert p.n_sections == 6  # five complete sections and a 50 m one
    # 330.01 m is 6600.2 samples: boundaries round to 0, 6600, 13200, 19801, so 4 sections
    p = generate_profile(64e-6, 1.0, 1000.0, np.random.default_rng(0), section_length_m=330.01)
    assert p.n_sections == 4
    p = generate_profile(64e-6, 1.0, 1000.0, np.random.default_rng(0), stationary=True)
    np.testing.assert_array_equal(p.section_ratios, np.ones(5))


def test_same_seed_same_profile_different_seed_different() -> None:
    a = generate_profile(1e-4, 0.8, 2000.0, np.random.default_rng(42))
    b = generate_profile(1e-4, 0.8, 2000.0, np.random.default_rng(42))
    c = generate_profile(1e-4, 0.8, 2000.0, np.random.default_rng(43))
    np.testing.assert_array_equal(a.heights, b.heights)
    np.testing.assert_array_equal(a.section_ratios, b.section_ratios)
    assert not np.allclose(a.heights, c.heights)
    assert not np.allclose(a.section_ratios, c.section_ratios)


def _reference_profile(
    s0: float,
    theta: float,
    n: int,
    seed: int,
    stationary: bool,
    band: tuple[float, float],
    noise_seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Straightforward float64 implementation of the documented recipe (numpy.fft, no caching)."""
    rng = np.random.default_rng(seed)
    m = fft_length(n)
    per_section = 4000  # 200 m / 0.05 m
    n_sections = -(-m // per_section)
    ratios = np.ones(n_sections) if stationary else rng.gamma(theta, 1.0 / theta, n_sections)
    noise_rng = rng if noise_seed is None else np.random.default_rng(noise_seed)
    noise = standard_normals(noise_rng, m).astype(np.float64)
    section = np.arange(m) // per_section
    modulated = noise * np.sqrt(s0 * ratios[section])
    freq = np.fft.rfftfreq(m, DX)
    amp = np.zeros(freq.size)
    inside = (freq >= band[0]) & (freq <= band[1])
    amp[inside] = np.sqrt(0.1**2 * freq[inside] ** -2.0 / (2 * DX))
    heights = np.fft.irfft(amp * np.fft.rfft(modulated), m)[:n]
    return heights, ratios


@pytest.mark.parametrize("stationary", [False, True])
def test_generation_follows_the_documented_recipe_and_draw_order(stationary: bool) -> None:
    """Gamma ratios first (unless stationary), then the ziggurat normals, then the FFT filter.

    Both precisions draw the same float32 normals. Single precision FFTs carry a relative
    rounding error ~ eps32 · log2(M) ≈ 6e-8 · 19 in each pass; 1e-5 of the profile's standard
    deviation bounds the worst sample with margin. Double precision must agree to rounding
    (1e-10). With ``noise_rng`` the ratios come from ``rng`` and the noise from ``noise_rng``.
    """
    n = 30_000
    band = (0.01, 10.0)
    for precision, tol in (("single", 1e-5), ("double", 1e-10)):
        for noise_seed in (None, 12):
            ref, ratios = _reference_profile(1e-4, 0.7, n, 11, stationary, band, noise_seed)
            p = generate_profile(
                1e-4,
                0.7,
                n * DX,
                np.random.default_rng(11),
                stationary=stationary,
                precision=precision,  # type: ignore[arg-type]
                noise_rng=None if noise_seed is None else np.random.default_rng(noise_seed),
            )
            scale = ref.std()
            assert np.max(np.abs(p.heights - ref)) / scale < tol
            np.testing.assert_array_equal(p.section_ratios, ratios[: p.n_sections])


def test_ziggurat_normals_follow_the_standard_normal() -> None:
    """Moments, KS distance and the frequencies of the wedge and tail regions of 4 000 000 draws.

    Standard errors for N = 4e6: mean 1/sqrt(N) = 5e-4, variance sqrt(2/N) = 7e-4, excess
    kurtosis sqrt(24/N) = 2.4e-3; tolerances are 5 SE. The KS statistic's 1e-3 quantile is
    1.95/sqrt(N) ≈ 1e-3. Beyond r = 3.654 (the ziggurat's tail code) the expected count is
    N · 2Q(r) ≈ 1032 (Poisson SE 32); beyond 4.5, 27 (SE 5.2): tolerances 5 SE.
    """
    n = 4_000_000
    x = standard_normals(np.random.default_rng(20261216), n).astype(np.float64)
    assert abs(x.mean()) < 5 * 5e-4
    assert abs(x.var() - 1.0) < 5 * 7e-4
    assert abs(stats.kurtosis(x)) < 5 * 2.4e-3
    assert stats.kstest(x, "norm").statistic < 1.95 / math.sqrt(n)
    for bound, se in ((ZIGGURAT_R, 32.0), (4.5, 5.2)):
        expected = n * 2.0 * special.ndtr(-bound)
        assert abs(np.count_nonzero(np.abs(x) > bound) - expected) < 5 * se
    # both signs in each tail
    assert x.max() > ZIGGURAT_R and x.min() < -ZIGGURAT_R


def test_ziggurat_normals_depend_on_the_stream_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    """A prefix is the same for any size, and refills (forced here) continue the same stream."""
    full = standard_normals(np.random.default_rng(3), 50_000)
    np.testing.assert_array_equal(standard_normals(np.random.default_rng(3), 1000), full[:1000])
    # With no margin the first batch (n/2 + 16 outputs) runs out and the refill path is taken
    # many times; the values must not change.
    monkeypatch.setattr(road_module, "_WORDS_PER_NORMAL", 0.0)
    np.testing.assert_array_equal(standard_normals(np.random.default_rng(3), 50_000), full)
    assert standard_normals(np.random.default_rng(3), 0).size == 0


# ------------------------------------------------------------------------------------------
# acceptance: spectrum and section ends


def test_averaged_psd_matches_target_within_10_percent() -> None:
    """Averaged Welch PSD of gamma-modulated profiles within ±10 % of Gd over 0.02–5 m⁻¹.

    Averaging: 32 profiles of 20 km (θ = 1, seeds 0–31), Welch with 1000 m Hann segments (0.02 m⁻¹
    is bin 20, where Hann smoothing of n⁻² biases by ≈ 1/k² = 0.25 %), the 32 PSDs averaged, then
    bins grouped in third-octave bands and each band's mean compared with the band's mean target.
    Why so many: the ratios are not renormalised, so a profile's level is S0 · mean(r_j); over
    3200 sections of θ = 1 that common factor has a standard deviation 1/sqrt(3200) = 1.8 %. The
    narrowest band (6 bins of ~2400 degrees of freedom each) adds ≈ 1.3 %, so 10 % is more than
    four standard deviations away from the expected value, which is exactly Gd.
    """
    s0 = 1e-4
    total = None
    for seed in range(32):
        p = generate_profile(s0, 1.0, 20_000.0, np.random.default_rng(seed))
        freq, gd = welch_psd(p.heights, DX, segment_length_m=1000.0)
        total = gd if total is None else total + gd
    assert total is not None
    mean_psd = total / 32
    edges = 0.02 * 2.0 ** (np.arange(0, 30) / 3.0)
    edges = edges[edges <= 5.0 + 1e-9]
    for lo, hi in itertools.pairwise(edges):
        band = (freq >= lo) & (freq < hi)
        ratio = mean_psd[band].mean() / iso8608_psd(freq[band], s0).mean()
        assert abs(ratio - 1.0) < 0.10, f"{lo:.3f}-{hi:.3f} 1/m: ratio {ratio:.3f}"


def _steps_at_and_inside_section_ends(p: RoadProfile) -> tuple[float, float]:
    steps = np.abs(np.diff(p.heights))
    per_section = round(p.section_length_m / p.spatial_step_m)
    at_end = np.zeros(steps.size, dtype=bool)
    at_end[per_section - 1 :: per_section] = True  # step from the last sample of j to j + 1
    return float(steps[at_end].max()), float(steps[~at_end].max())


def test_no_elevation_steps_at_section_ends() -> None:
    """The largest step across a section end is no larger than the largest inside sections.

    θ = 0.3 makes neighbouring variances differ by orders of magnitude. The same check on the
    paper's literal recipe (weighting a finished stationary profile by sqrt(r_j)) fails, which
    shows the check can see the steps it guards against.
    """
    p = generate_profile(1e-4, 0.3, 20_000.0, np.random.default_rng(5))
    at_end, inside = _steps_at_and_inside_section_ends(p)
    assert at_end <= inside

    flat = generate_profile(1e-4, 0.3, 20_000.0, np.random.default_rng(5), stationary=True)
    per_section = 4000
    weights = np.repeat(np.sqrt(p.section_ratios), per_section)[: flat.heights.size]
    naive = RoadProfile(flat.heights * weights, DX, 200.0, p.section_ratios)
    naive_end, naive_inside = _steps_at_and_inside_section_ends(naive)
    assert naive_end > naive_inside


# ------------------------------------------------------------------------------------------
# validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"s0": 0.0}, "s0"),
        ({"s0": -1e-4}, "s0"),
        ({"s0": np.nan}, "s0"),
        ({"theta": 0.0}, "theta"),
        ({"theta": -1.0}, "theta"),
        ({"theta": np.nan}, "theta"),
        ({"theta": np.inf}, "theta"),
        ({"length_m": 0.0}, "length_m"),
        ({"length_m": np.inf}, "length_m"),
        ({"length_m": 50.0}, "too short"),
        ({"spatial_step_m": 0.0}, "spatial_step_m"),
        ({"spatial_step_m": -0.05}, "spatial_step_m"),
        ({"band_per_m": (0.01, 20.0)}, "Nyquist"),
        ({"band_per_m": (1.0, 0.5)}, "lower < upper"),
        ({"band_per_m": (0.0, 1.0)}, "lower < upper"),
        ({"band_per_m": (np.nan, 1.0)}, "lower < upper"),
        ({"band_per_m": (0.1,)}, "pair"),
        ({"section_length_m": 0.0}, "section_length_m"),
        ({"section_length_m": 0.01}, "shorter than spatial_step_m"),
        ({"waviness": np.nan}, "waviness"),
        ({"precision": "half"}, "precision"),
    ],
)
def test_generate_profile_validates_inputs(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"s0": 1e-4, "theta": 1.0, "length_m": 1000.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        generate_profile(rng=np.random.default_rng(0), **args)  # type: ignore[arg-type]


def test_stationary_profile_ignores_theta_value() -> None:
    a = generate_profile(1e-4, 1.0, 1000.0, np.random.default_rng(1), stationary=True)
    b = generate_profile(1e-4, np.inf, 1000.0, np.random.default_rng(1), stationary=True)
    np.testing.assert_array_equal(a.heights, b.heights)


def test_road_profile_validates_shapes() -> None:
    with pytest.raises(ValueError, match="1-D"):
        RoadProfile(np.zeros((2, 2)), DX, 200.0, np.ones(1))
    with pytest.raises(ValueError, match="spatial_step_m"):
        RoadProfile(np.zeros(4), 0.0, 200.0, np.ones(1))


def test_fft_length_is_the_smallest_mostly_radix_2_length() -> None:
    assert fft_length(400_000) == 409_600  # 2^14 · 25
    assert fft_length(1) == 1 and fft_length(3) == 3 and fft_length(1000) == 1024
    for n in range(1, 5000, 37):
        m = fft_length(n)
        assert m >= n
        k = m
        while k % 2 == 0:
            k //= 2
        assert k in (1, 3, 5, 9, 15, 25)
        # nothing of that form lies between n and m
        assert all(c << a < n or c << a >= m for c in (1, 3, 5, 9, 15, 25) for a in range(20))
