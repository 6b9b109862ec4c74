"""The paper's two studies at the reference size, with bootstrap intervals.

Run: ``python benchmarks/paper_findings.py`` (``--help`` for the sizes).
Region A vs region B, and region A with the tyre stiffness × 1.25 (same seed: common random
numbers, paired bootstrap), default vehicle, both criteria. Prints the ratio of 99 % damages with
its 95 % interval and the life table against region A. Not run by CI (about 40 s on 2 cores).
"""

from __future__ import annotations

import argparse
import time

from roadload import DEFAULT_VEHICLE, CampaignSettings, compare, reference_region, run_campaign


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--simulations-per-situation", type=int, default=50)
    parser.add_argument("--profile-length-km", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    s = CampaignSettings(
        simulations_per_situation=args.simulations_per_situation,
        profile_length_km=args.profile_length_km,
    )
    t0 = time.perf_counter()
    runs = {
        "A": run_campaign(
            reference_region("A"), DEFAULT_VEHICLE, s, args.seed, workers=args.workers
        ),
        "B": run_campaign(
            reference_region("B"), DEFAULT_VEHICLE, s, args.seed, workers=args.workers
        ),
        "A kt x1.25": run_campaign(
            reference_region("A"),
            DEFAULT_VEHICLE,
            s,
            args.seed,
            workers=args.workers,
            vehicle_overrides={"tyre_stiffness_factor": 1.25},
        ),
    }
    print(
        f"N = {s.simulations_per_situation} x 15 x {s.profile_length_km:g} km, seed {args.seed}, "
        f"M = 2000 (A) / 500 (B); {time.perf_counter() - t0:.1f} s for the three campaigns\n"
    )
    for criterion in ("sprung_acceleration", "unsprung_acceleration"):
        cmp = compare(runs, "A", criterion=criterion)
        print(f"{criterion}: target = D_A(0.99) = {cmp.target:.4g}")
        keys = list(cmp.tables[0].life_km)
        print(
            f"  {'population':<11} {'D(0.99)/target [95% CI]':<30} life km at q = "
            + "  ".join(f"{float(k):g}" for k in keys)
        )
        for t in cmp.tables:
            r = t.design_ratio
            ci = f"{r.estimate:.3f} [{r.low:.3f}, {r.high:.3f}]{' paired' if t.paired else ''}"
            print(f"  {t.name:<11} {ci:<30} " + "  ".join(f"{t.life_km[k]:.4g}" for k in keys))
        print()


if __name__ == "__main__":
    main()
