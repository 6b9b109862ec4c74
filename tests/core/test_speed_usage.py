import math

import numpy as np
import pytest
from scipy import stats

from roadload._speed import SpeedModelError, draw_speeds
from roadload._usage import draw_usage


def test_speed_marginals_and_correlation() -> None:
    rng = np.random.default_rng(7)
    mean = np.array([25.0, 43.0, 84.0])
    std = np.array([4.8, 5.7, 14.8])
    x = np.array([draw_speeds(mean, std, 0.8, 5.0, rng) for _ in range(20000)])
    # 20 000 draws: standard errors ~ std/141 on the mean, ~0.5 % on the std, ~0.003 on rho;
    # truncation at 5 km/h removes < 1e-5 of the mass here, so the tolerances are ~4 SE.
    assert x.mean(axis=0) == pytest.approx(mean, rel=0.01)
    assert x.std(axis=0) == pytest.approx(std, rel=0.03)
    corr = np.corrcoef(x.T)[np.triu_indices(3, 1)]
    assert corr == pytest.approx(0.8, abs=0.015)


def test_speed_truncation_keeps_each_marginal_and_the_copula() -> None:
    """Gaussian copula: each marginal is exactly its truncated normal, ranks keep ρ's dependence.

    20 000 vectors, component 0 N(6, 3²) truncated at 5 km/h (α = −1/3, 37 % of the mass cut),
    component 1 N(50, 1²) (nothing cut). KS against the truncated normal at its 1e-4 quantile
    (2.15/sqrt(N) = 0.015). Spearman's ρ_S of a Gaussian copula is (6/π) asin(ρ/2) whatever the
    marginals: 0.4826 for ρ = 0.5; its SE ≈ (1 − ρ_S²)·1.06/sqrt(N) ≈ 0.006, tolerance 4 SE.
    """
    rng = np.random.default_rng(3)
    n = 20_000
    x = np.array([draw_speeds([6.0, 50.0], [3.0, 1.0], 0.5, 5.0, rng) for _ in range(n)])
    assert x.min() >= 5.0
    ks0 = stats.kstest(x[:, 0], stats.truncnorm(-1 / 3, np.inf, loc=6.0, scale=3.0).cdf)
    assert ks0.statistic < 2.15 / math.sqrt(n)
    assert stats.kstest(x[:, 1], stats.norm(50.0, 1.0).cdf).statistic < 2.15 / math.sqrt(n)
    rho_s = stats.spearmanr(x[:, 0], x[:, 1]).statistic
    assert abs(rho_s - 6 / math.pi * math.asin(0.25)) < 4 * 0.006


def test_speeds_take_a_fixed_number_of_normals() -> None:
    # 1 + k normals whatever the bound: the stream after a draw does not depend on speed_min_kmh
    states = set()
    for bound in (0.0, 5.0, 60.0):
        rng = np.random.default_rng(9)
        draw_speeds([25.0, 43.0, 84.0], [4.8, 5.7, 14.8], 0.8, bound, rng)
        states.add(str(rng.bit_generator.state))
    assert len(states) == 1


def test_speed_far_tail_truncation_is_drawn_not_refused() -> None:
    """N(1, 0.01²) truncated at 5 (α = 400): the excess over the bound is ≈ Exp(rate α/σ).

    Mean excess σ/α = 2.5e-5 km/h; 2000 draws give an SE of 2.5e-5/45, tolerance 10 % (4.5 SE).
    """
    rng = np.random.default_rng(0)
    x = np.array([draw_speeds([1.0], [0.01], 0.5, 5.0, rng)[0] for _ in range(2000)])
    assert x.min() >= 5.0
    assert (x - 5.0).mean() == pytest.approx(0.01 / 400, rel=0.1)


def test_speed_impossible_truncation_is_an_error() -> None:
    with pytest.raises(SpeedModelError, match="speed_min_kmh"):
        draw_speeds([1.0, 30.0], [0.0, 5.0], 0.5, 5.0, np.random.default_rng(0))
    assert draw_speeds([7.0], [0.0], 0.5, 5.0, np.random.default_rng(0))[0] == 7.0


def test_rho_one_gives_equal_z_scores() -> None:
    x = draw_speeds([10.0, 20.0], [1.0, 2.0], 1.0, 0.1, np.random.default_rng(1))
    assert (x[0] - 10.0) == pytest.approx((x[1] - 20.0) / 2.0)


def test_dirichlet_usage_mean_and_zero_shares() -> None:
    mean = np.array([50.0, 30.0, 0.0, 20.0])
    u = draw_usage("dirichlet", mean, 40000, np.random.default_rng(2), concentration=20.0)
    assert np.allclose(u.sum(axis=1), 1.0)
    assert np.all(u[:, 2] == 0.0)
    # Dirichlet(20 p): var of share i = p(1-p)/21; SE of the mean over 40 000 = sqrt(var/4e4).
    assert u.mean(axis=0) == pytest.approx(mean / 100, abs=0.003)
    assert u[:, 0].var() == pytest.approx(0.5 * 0.5 / 21, rel=0.05)


def test_survey_usage_takes_whole_rows() -> None:
    rows = np.array([[100.0, 0.0], [20.0, 80.0]])
    u = draw_usage("survey", [50, 50], 1000, np.random.default_rng(4), survey_rows=rows)
    assert {tuple(r) for r in u} == {(1.0, 0.0), (0.2, 0.8)}


def test_usage_errors() -> None:
    with pytest.raises(ValueError, match="unknown usage model"):
        draw_usage("uniform", [1.0], 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="survey rows"):
        draw_usage("survey", [1.0], 2, np.random.default_rng(0))
