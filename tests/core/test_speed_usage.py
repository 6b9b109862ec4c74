import numpy as np
import pytest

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


def test_speed_truncation_redraws_the_whole_vector() -> None:
    rng = np.random.default_rng(3)
    x = np.array([draw_speeds([6.0, 50.0], [3.0, 1.0], 0.0, 5.0, rng) for _ in range(5000)])
    assert x.min() >= 5.0
    # With rho = 0 the second component is independent of the accept decision: its
    # distribution must stay N(50, 1) (a component-wise clip or redraw would also pass this,
    # but a biased whole-vector rule would not keep the first one's truncated shape below).
    assert x[:, 1].mean() == pytest.approx(50.0, abs=0.05)
    assert (x[:, 0] < 6.0).mean() == pytest.approx((0.5 - 0.3694) / (1 - 0.3694), abs=0.03)


def test_speed_impossible_truncation_is_an_error() -> None:
    with pytest.raises(SpeedModelError, match="speed_min_kmh"):
        draw_speeds([1.0], [0.01], 0.5, 5.0, np.random.default_rng(0))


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
