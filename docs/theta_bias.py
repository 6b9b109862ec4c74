"""Measure the bias of the θ estimator on generated profiles (the table in docs/road_model.md).

Run from the repository root: ``python docs/theta_bias.py``. Nothing here feeds back into the
estimator: its bias correction is analytic (``roadload._identification.theta_bias_model``) and has
no fitted constant, so every profile below is a profile the method was not calibrated on.

For each true θ and seed a 50 km profile (the paper's recording length) is generated with the
package defaults (Δx = 0.05 m, band 0.01–10 m⁻¹, 200 m sections) and θ is estimated four ways:

- ``unfiltered``: gamma ML on the section variances of the raw profile;
- ``raw``: gamma ML on the section variances of the profile band-limited to 0.05–1 m⁻¹;
- ``corrected``: ``estimate_theta`` (band-limited, bias corrected) — what the package reports;
- ``oracle``: gamma ML on the generator's own ratios r_j of the same sections, i.e. the best any
  estimator could do from that many sections (its spread is the irreducible sampling error).
"""

from __future__ import annotations

import sys

import numpy as np

from roadload._identification import _gamma_shape_ml, estimate_theta
from roadload._road import generate_profile

THETAS = (0.3, 0.6, 1.0, 2.0, 3.0)
SEEDS = range(2000, 2040)  # never used by the tests or during development
LENGTH_M = 50_000.0
STEP_M = 0.05
SECTION_SAMPLES = 4000


def _ml(values: np.ndarray) -> float:
    ratios = values / values.mean()
    return _gamma_shape_ml(-float(np.mean(np.log(ratios))))


def measure(theta: float, seed: int) -> dict[str, float]:
    """Return the four θ estimates of one generated profile."""
    profile = generate_profile(1e-4, theta, LENGTH_M, np.random.default_rng(seed))
    est = estimate_theta(profile.heights, STEP_M)
    n = est.n_sections
    raw_sections = profile.heights[: n * SECTION_SAMPLES].reshape(n, SECTION_SAMPLES)
    return {
        "unfiltered": _ml(raw_sections.var(axis=1)),
        "raw": est.theta_uncorrected,
        "corrected": est.theta,
        "oracle": _ml(profile.section_ratios[:n]),
    }


def main() -> int:
    """Print the bias table as markdown."""
    keys = ("unfiltered", "raw", "corrected", "oracle")
    print(f"{len(SEEDS)} seeds ({SEEDS.start}–{SEEDS.stop - 1}), {LENGTH_M / 1000:g} km profiles")
    print("| θ | " + " | ".join(f"{k}: mean/θ (sd/θ)" for k in keys) + " | corrected/oracle |")
    print("|---|" + "---|" * (len(keys) + 1))
    for theta in THETAS:
        rows = [measure(theta, seed) for seed in SEEDS]
        table = {k: np.array([r[k] for r in rows]) / theta for k in keys}
        cells = [f"{table[k].mean():.3f} ({table[k].std(ddof=1):.3f})" for k in keys]
        ratio = table["corrected"].mean() / table["oracle"].mean()
        print(f"| {theta:g} | " + " | ".join(cells) + f" | {ratio:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
