"""Synthetic recordings of a known road, made with the core's road generator and quarter car.

A road of known S0 and θ (`roadload.generate_profile`) is driven at constant speed by the
default vehicle (`roadload.simulate`, first-order hold: not the filter's zero-order hold), the
paper's three sensors are written to a CSV file in the units a logger gives (mm, g, m/s²), with
2 % noise of each channel's RMS and gravity on the body accelerometer. The truth to compare an
estimate with is S0 fitted on the generated profile over the same 0.05–1 m⁻¹ band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roadload import DEFAULT_VEHICLE, generate_profile, identify_profile, simulate

STEP_M = 0.05
BAND = (0.05, 1.0)
GRAVITY = 9.80665
CHANNEL_MAP = {
    "time": "time_s",
    "speed": "speed_kmh",
    "suspension_travel": "travel",
    "sprung_acceleration": "acc_body",
    "unsprung_acceleration": "acc_wheel",
}
"""Role → channel of the files `recording` writes."""


@dataclass(frozen=True)
class Recording:
    """A CSV file and the truth behind it."""

    content: bytes
    s0_true_m3: float  # S0 fitted on the generated profile over BAND
    theta_true: float  # θ identified on the generated profile
    speed_kmh: float
    length_m: float


def recording(
    seed: int,
    *,
    s0_m3: float = 1e-4,
    theta: float = 1.5,
    length_m: float = 1000.0,
    speed_kmh: float = 50.0,
    noise: float = 0.02,
) -> Recording:
    """Return the CSV recording of the default car driving a generated road.

    The sample rate is ``v / 0.05 m`` (278 Hz at 50 km/h): the quarter car is simulated on
    the profile's own grid.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    profile = generate_profile(
        s0_m3, theta, length_m, rng, spatial_step_m=STEP_M, band_per_m=(0.01, 10.0)
    )
    heights = np.asarray(profile.heights, dtype=np.float64)
    # Shorter roads (for the "too short" case) have no S0 over the band to compare with.
    truth = identify_profile(heights, STEP_M, band_per_m=BAND) if length_m >= 400 else None
    v = speed_kmh / 3.6
    car = DEFAULT_VEHICLE.quarter_car("0%")
    outputs = ("suspension_travel", "sprung_acceleration", "unsprung_acceleration")
    y = simulate(car, heights, STEP_M, v, outputs=outputs)
    rms = np.sqrt(np.mean((y - y.mean(axis=0)) ** 2, axis=0))
    y = y + noise * rms * rng.standard_normal(y.shape)
    t = np.arange(heights.size) * (STEP_M / v)
    speed = speed_kmh * (1.0 + noise * rng.standard_normal(t.size))
    lines = ["time_s,speed_kmh,travel,acc_body,acc_wheel", "s,km/h,mm,g,m/s²"]
    travel_mm = 1000.0 * y[:, 0] + 35.0  # static deflection: removed with the mean
    body_g = (y[:, 1] + GRAVITY) / GRAVITY
    lines += [
        f"{t[k]:.6f},{speed[k]:.4f},{travel_mm[k]:.5f},{body_g[k]:.6f},{y[k, 2]:.5f}"
        for k in range(t.size)
    ]
    return Recording(
        ("\n".join(lines) + "\n").encode(),
        float(truth.s0) if truth else float("nan"),
        float(truth.theta) if truth else float("nan"),
        speed_kmh,
        length_m,
    )
