"""The reference campaign's range spectra against exact rainflow, and what counting them costs.

Run: ``python benchmarks/spectra.py`` (``--help`` for the options). In one session on this
machine:

1. the region A reference campaign (N = 50, 15 situations, 20 km, defaults) with all four
   criteria (the two accelerations, tyre force, suspension force), through `run_campaign`;
2. for every one of its 750 profiles, the road regenerated exactly (`regenerate_road`) and the
   exact rainflow pseudo-damage at β = 3, 6 and 9 (`simulate_damage`, the damage-only kernel),
   against the damage recomputed from the stored spectrum alone (`profile_damage_at`);
3. the cost of counting: the fused kernel on one 20 km profile with and without spectra (the
   peer), best of several runs each.

It prints, per criterion and β, the largest and the mean relative error of the counts-only
damage (issue 14's acceptance: within 2 % for every criterion of the reference campaign), the
same for the 99 % customer of each criterion (its damage from its spectrum, mileage-scaled,
against `customer_damage` of the exact profile damages), and the kernel times and their ratio.
Not run by CI; nothing here asserts.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from roadload import (
    DEFAULT_VEHICLE,
    SITUATIONS,
    CampaignSettings,
    customer_damage,
    default_range_bins,
    discretize,
    reference_region,
    regenerate_road,
    run_campaign,
    simulate_damage,
    spectra_damage,
)

CRITERIA = ("sprung_acceleration", "unsprung_acceleration", "tyre_force", "suspension_force")
BETAS = (3.0, 6.0, 9.0)


def _best(fn: object, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    """Run the campaign, the exact counts and the kernel timing; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("-n", "--simulations-per-situation", type=int, default=50)
    parser.add_argument("--profile-length-km", type=float, default=20.0)
    opts = parser.parse_args()
    region = reference_region("A")
    settings = CampaignSettings(
        simulations_per_situation=opts.simulations_per_situation,
        profile_length_km=opts.profile_length_km,
        criteria=CRITERIA,
    )
    start = time.perf_counter()
    result = run_campaign(region, DEFAULT_VEHICLE, settings, opts.seed, workers=opts.workers)
    print(f"campaign: {time.perf_counter() - start:.1f} s (N = {opts.simulations_per_situation})")
    n = result.settings.simulations_per_situation
    exact = {b: {c: np.empty((n, len(SITUATIONS))) for c in CRITERIA} for b in BETAS}
    cars = {p: DEFAULT_VEHICLE.quarter_car(p) for p in {s.payload for s in SITUATIONS}}
    start = time.perf_counter()
    for s in range(n):
        for j, situation in enumerate(SITUATIONS):
            _, _, speed, profile = regenerate_road(region, result.settings, opts.seed, s, j)
            dt = result.settings.spatial_step_m / (speed / 3.6)
            model = discretize(cars[situation.payload], dt, hold="foh")
            heights = np.asarray(profile.heights, dtype=np.float32)
            for b in BETAS:
                values = simulate_damage(model, heights, b, outputs=CRITERIA)
                for k, c in enumerate(CRITERIA):
                    exact[b][c][s, j] = values[k]
    took = time.perf_counter() - start
    print(f"exact rainflow at 3 slopes, {n * len(SITUATIONS)} profiles: {took:.1f} s")
    # The kernel's damage at the campaign's β is the stored one, bit for bit.
    same = all(
        np.array_equal(exact[result.settings.basquin_beta][c], result.simulations.damage[c])
        for c in CRITERIA
    )
    print(f"exact damage at the campaign's beta equals the stored damage bit for bit: {same}")
    print()
    print("counts-only damage vs exact, relative error (largest |e| / mean e), per profile")
    print(f"{'criterion':24s}" + "".join(f"{'beta=' + format(b, 'g'):>24s}" for b in BETAS))
    index = result.population.simulation_index(n)
    usage = result.population.usage
    scale = result.settings.mileage_km / result.settings.profile_length_km
    customer_rows = []
    for c in CRITERIA:
        cells, cust = [], []
        for b in BETAS:
            # From the counts alone at every β (profile_damage_at would give the stored,
            # exact damage at the campaign's own β).
            binned = spectra_damage(result.profile_spectra(c), b)
            e = binned / exact[b][c] - 1.0
            cells.append(f"{np.max(np.abs(e)):.2e} / {np.mean(e):+.1e}")
            # The 99 % customer by the exact damage, and its damage from the spectra.
            d_exact = customer_damage(exact[b][c], index, usage, scale)
            d_binned = customer_damage(binned, index, usage, scale)
            q99 = int(np.argsort(d_exact, kind="stable")[int(np.ceil(0.99 * d_exact.size)) - 1])
            cust.append(f"{d_binned[q99] / d_exact[q99] - 1.0:+.2e}")
        print(f"{c:24s}" + "".join(f"{x:>24s}" for x in cells))
        customer_rows.append((c, cust))
    print()
    print("99 % customer (by exact damage): its counts-only damage / exact − 1")
    for c, cust in customer_rows:
        print(f"{c:24s}" + "".join(f"{x:>24s}" for x in cust))

    # Cost of counting, on one 20 km profile of the city at 50 % payload, warm kernels.
    _, _, speed, profile = regenerate_road(region, result.settings, opts.seed, 0, 1)
    heights = np.asarray(profile.heights, dtype=np.float32)
    model = discretize(cars["50%"], result.settings.spatial_step_m / (speed / 3.6), hold="foh")
    bins = [default_range_bins(c) for c in CRITERIA]
    for outputs in (CRITERIA[:2], CRITERIA):
        sub = bins[: len(outputs)]
        simulate_damage(model, heights, 6.0, outputs=outputs)
        simulate_damage(model, heights, 6.0, outputs=outputs, spectra=sub)
        plain = _best(lambda o=outputs: simulate_damage(model, heights, 6.0, outputs=o), 15)
        counted = _best(
            lambda o=outputs, sb=sub: simulate_damage(model, heights, 6.0, outputs=o, spectra=sb),
            15,
        )
        print(
            f"\nkernel, {len(outputs)} criteria, {heights.size} samples: damage only "
            f"{plain * 1e3:.2f} ms (peer), with spectra {counted * 1e3:.2f} ms, "
            f"ratio {counted / plain:.2f}"
        )


if __name__ == "__main__":
    main()
