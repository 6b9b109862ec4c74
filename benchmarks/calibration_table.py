"""Round-trip table of road estimation with and without vehicle calibration (issue 16).

Run from the repository root: ``python benchmarks/calibration_table.py`` (about 2 minutes on
this 2-core machine). The recordings come from the independent truth car of
tests/core/test_calibration.py (continuous, tyre damping 100 N·s/m, ks +10 %, cs −10 %, 420 kg,
2 % sensor noise, 5 km of an ISO road S0 = 1e-4 m³). Per case it prints, at 25 / 50 / 90 km/h,
the S0 ratio by the issue's metric (log-mean of ``P(n)·(n/n0)²`` over the Welch bins in
0.05–1 m⁻¹, estimate over truth) and the mean PSD ratio over 0.05–0.1 and 0.1–1 m⁻¹, as a
Markdown table (the one in docs/estimation.md). Then the sprung-mass scans that show why the mass
ratios are left nominal.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np


def _load() -> Any:
    # the truth car lives with its test; the repository root makes ``tests`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from tests.core import test_calibration as truth

    return truth


def _band_ratios(est: np.ndarray, true: np.ndarray, truth: Any) -> tuple[float, float, float]:
    from roadload import welch_psd

    n = min(est.size, true.size)
    f, g_est = welch_psd(est[:n], 0.05, segment_length_m=500.0)
    _, g_true = welch_psd(true[:n], 0.05, segment_length_m=500.0)
    low = (f >= 0.05) & (f < 0.1)
    high = (f >= 0.1) & (f <= 1.0)
    s0 = truth._s0_metric(est[:n]) / truth._s0_metric(true[:n])
    return s0, float(np.mean(g_est[low] / g_true[low])), float(np.mean(g_est[high] / g_true[high]))


def _innovation_scans(truth: Any, ks_over_ms: float, cs_over_ms: float) -> None:
    """Innovation log-likelihood and whiteness of the filter against the sprung mass."""
    from roadload import ChannelMap, QuarterCar, RoadKalmanFilter
    from roadload._calibration import innovation_whiteness

    cmap = ChannelMap.parse({"speed": "speed", **{r: r for r in truth.THREE}})
    print("\ninnovations against the sprung mass (mt 40 kg, kt 200 kN/m, calibrated ks/ms, cs/ms;")
    print("first 200 s, default tuning; log-likelihood relative to its best over the scan):")
    for v in truth.SPEEDS_KMH:
        meas, _ = truth._recording(v)
        resp = {k: x[: int(200 * truth.FS_HZ)] for k, x in cmap.signals(meas).responses.items()}
        rows = []
        for ms in (340.0, 380.0, 420.0, 460.0, 500.0):
            car = QuarterCar(ms, 40.0, ks_over_ms * ms, cs_over_ms * ms, 2e5)
            kf = RoadKalmanFilter(car, 1.0 / truth.FS_HZ, truth.THREE)
            res = kf.run(resp, v / 3.6)
            e, std = kf.innovations(resp, v / 3.6, res.filtered)
            (g,) = np.unique(kf.grid_index(v / 3.6))
            mdl, ss = kf.model(int(g)), kf.steady(int(g))
            cov = mdl.ca @ ss.p_pred @ mdl.ca.T + mdl.r
            e = e[2500:]
            quad = np.einsum("ni,ij,nj->", e, np.linalg.inv(cov), e)
            loglik = -0.5 * (float(quad) + e.shape[0] * float(np.linalg.slogdet(cov)[1]))
            white = innovation_whiteness(e, std[2500:], res.channels)["channels"]
            rows.append((ms, loglik, white["sprung_acceleration"]["rho_rms"]))
        best = max(r[1] for r in rows)
        print(
            f"  {v:.0f} km/h: "
            + ", ".join(f"{ms:.0f} kg: {ll - best:+.0f} / rho {rho:.4f}" for ms, ll, rho in rows)
        )


def main() -> None:
    """Print the table and the mass scans."""
    from roadload import DEFAULT_VEHICLE, ChannelMap, estimate_road

    truth = _load()
    maps = {
        3: ChannelMap.parse({"speed": "speed", **{r: r for r in truth.THREE}}),
        4: ChannelMap.parse(
            {"speed": "speed", **{r: r for r in (*truth.THREE, "sprung_displacement")}}
        ),
    }
    print(
        "| payload entered | sensors | method | calibrated | 25 km/h | 50 km/h | 90 km/h |\n"
        "|---|---|---|---|---|---|---|"
    )
    scans = {}
    for payload, label in (("50%", "right (50 %, 420 kg)"), ("0%", "wrong (0 %, 380 kg)")):
        for sensors in (3, 4):
            for smoother in (False, True):
                for calibrate in (False, True):
                    cells = []
                    for v in truth.SPEEDS_KMH:
                        meas, true = truth._recording(v)
                        est = estimate_road(
                            meas,
                            maps[sensors],
                            DEFAULT_VEHICLE,
                            payload=payload,
                            smoother=smoother,
                            calibrate=calibrate,
                        )
                        s0, low, high = _band_ratios(est.heights, true, truth)
                        cells.append(f"{s0:.3f} ({low:.2f} / {high:.2f})")
                        if calibrate and est.calibration is not None and sensors == 3:
                            scans[(payload, v)] = est.calibration
                    print(
                        f"| {label} | {sensors} | {'smoother' if smoother else 'filter'} | "
                        f"{'yes' if calibrate else 'no'} | {' | '.join(cells)} |"
                    )
    print("\nidentified (three sensors, wrong payload; truth ks/ms 57.62, cs/ms 3.214, ζ 0.212):")
    for (payload, v), cal in sorted(scans.items()):
        if payload != "0%":
            continue
        k, c = cal["parameters"][0], cal["parameters"][1]
        body = cal["body_calibrated"]
        masses = ", ".join(
            f"{row['band_hz'][0]:g}-{row['band_hz'][1]:g} Hz: "
            + (">= " if row["at_edge"] else "")
            + f"{row['sprung_mass_kg']:.0f} kg"
            + (f" ± {row['standard_error_kg']:.0f}" if row["standard_error_kg"] else "")
            for row in cal["mass"]["bands"]
        )
        print(
            f"  {v:.0f} km/h: ks/ms {k['value']:.3f} ± {k['standard_error']:.3f}, "
            f"cs/ms {c['value']:.4f} ± {c['standard_error']:.4f}, "
            f"ζ {body['body_damping_ratio']:.4f}; mass scan (truth 420 kg): {masses}"
        )
    cal = scans[("0%", 50.0)]
    _innovation_scans(truth, cal["parameters"][0]["value"], cal["parameters"][1]["value"])


if __name__ == "__main__":
    main()
