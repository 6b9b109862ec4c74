"""Road estimation speed: the steady-state fast path against a per-step numpy Kalman loop.

Run: ``python benchmarks/estimation.py`` (``--samples N`` to change the size). One row:
1 000 000 samples × 3 channels (suspension travel, body and wheel accelerations at 500 Hz,
50 km/h), the compiled steady-state filter against the straightforward numpy loop of the same
filter (B.7–B.11 step by step), both timed in this run, and the largest difference of their road
estimates once the loop's gain has converged, relative to the road's RMS (must be ≤ 1e-6).
Timings are the best of several repeats (the machine is shared); the numpy loop runs once.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from roadload import (
    DEFAULT_VEHICLE,
    ChannelMap,
    Measurement,
    RoadKalmanFilter,
    calibrate_vehicle,
    estimate_road,
    generate_profile,
    kalman_filter_reference,
    simulate,
)
from roadload._measurement import Channel

ROLES = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
FS = 500.0
SPEED = 50.0 / 3.6


def _data(n: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    dx = SPEED / FS
    road = generate_profile(1e-4, 1.0, n * dx, rng, spatial_step_m=dx).heights[:n]
    car = DEFAULT_VEHICLE.quarter_car("0%")
    y = simulate(car, road, dx, SPEED, outputs=ROLES)
    y += 0.02 * y.std(axis=0) * rng.standard_normal(y.shape)
    return {r: y[:, j] - y[:, j].mean() for j, r in enumerate(ROLES)}, np.asarray(road)


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=1_000_000)
    args = parser.parse_args()
    n = args.samples
    responses, _ = _data(n)
    car = DEFAULT_VEHICLE.quarter_car("0%")
    kf = RoadKalmanFilter(car, 1.0 / FS, ROLES)
    kf.run({k: v[:1000] for k, v in responses.items()}, SPEED)  # compile / load the cache

    fast_s = _best(lambda: kf.run(responses, SPEED), 5)
    fast = kf.run(responses, SPEED).road

    # the whole estimate_road (signals, filter, time to distance, S0, θ, IRI) on the same data
    channels = {
        r: Channel(r, v, "m/s²" if "acc" in r else "m", "", None) for r, v in responses.items()
    }
    channels["speed"] = Channel("speed", np.full(n, SPEED), "m/s", "m/s", "velocity")
    meas = Measurement(np.arange(n) / FS, channels, None, "csv", True)
    cmap = ChannelMap.parse({"speed": "speed", **{r: r for r in ROLES}})
    pipeline_s = _best(lambda: estimate_road(meas, cmap, DEFAULT_VEHICLE), 3)
    smoother_s = _best(lambda: kf.run(responses, SPEED, smoother=True), 3)
    # issue 16: what --calibrate adds (body-equation fit, mass scan, a second filter run and the
    # innovation whiteness of both runs), and the calibration fit alone
    calibrated_s = _best(lambda: estimate_road(meas, cmap, DEFAULT_VEHICLE, calibrate=True), 3)
    fit_s = _best(lambda: calibrate_vehicle(responses, 1.0 / FS, car), 3)

    (g,) = np.unique(kf.grid_index(SPEED))
    model = kf.model(int(g))
    y = kf.measurement_matrix(responses)
    t0 = time.perf_counter()
    ref = kalman_filter_reference(y, model)[:, 4]  # default start: P0 ≠ the Riccati solution
    loop_s = time.perf_counter() - t0

    # converged: the slowest closed-loop mode (|λ| ≈ 0.99993 at 50 km/h) has decayed by e^-35
    tail = slice(n // 2, None)
    rms = float(np.std(ref))
    diff = float(np.max(np.abs(fast[tail] - ref[tail]))) / rms
    ratio = loop_s / fast_s
    print(f"road estimation, {n} samples x {len(ROLES)} channels (500 Hz, 50 km/h)")
    print(f"  steady-state filter (compiled)   {fast_s:8.3f} s")
    print(f"  + RTS smoother                   {smoother_s:8.3f} s")
    print(f"  whole estimate_road              {pipeline_s:8.3f} s")
    print(f"  whole estimate_road --calibrate  {calibrated_s:8.3f} s")
    print(f"  calibration adds                 {calibrated_s - pipeline_s:8.3f} s (<= 1 s)")
    print(f"  calibrate_vehicle alone          {fit_s:8.3f} s")
    print(f"  per-step numpy Kalman loop       {loop_s:8.3f} s")
    print(f"  ratio loop / fast                {ratio:8.0f} x")
    print(f"  max |fast - loop| / RMS, 2nd half {diff:.2e}")
    ok = fast_s <= 1.0 and ratio >= 20.0 and diff <= 1e-6
    print(f"  acceptance (<= 1 s, >= 20x, <= 1e-6): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
