"""Writing and reading result.json at large M, beside the previous release's way in the same run.

Run: ``python benchmarks/result_io.py`` (``--sizes 100000`` for one size). The previous release
wrote ``json.dumps(result.to_dict())`` (every array as a list of Python floats) and read it back
with ``json.loads`` + ``CampaignResult.from_dict``; this release encodes the numpy arrays directly
(orjson) and, above ``INLINE_CUSTOMERS_MAX`` customers, keeps them in a binary sidecar mapped
lazily on load. Each timing is the best of a few repeats; memory is the peak resident memory a
call adds (Linux VmHWM). Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import roadload
from roadload import (
    DEFAULT_VEHICLE,
    CampaignResult,
    CampaignSettings,
    Interval,
    SimulationBlock,
    customer_damage,
    draw_population,
    quantile_table,
    reference_region,
)

N = 50
SEED = 7


def synthetic_result(m: int) -> CampaignResult:
    """Return a result of M virtual customers over lognormal 'simulations' (seeded, SEED)."""
    dataset = reference_region("A")
    settings = CampaignSettings(
        simulations_per_situation=N, profile_length_km=2.0, virtual_customers=m
    ).resolved(surveyed_customers=dataset.surveyed_customers, has_survey_rows=False)
    rng = np.random.default_rng(SEED)
    damage = {c: rng.lognormal(3.0, 1.0, size=(N, 15)) for c in settings.criteria}
    block = SimulationBlock(
        indices=np.arange(N),
        damage=damage,
        s0=rng.random((N, 15)),
        theta=rng.random((N, 15)),
        speed_kmh=rng.random((N, 15)),
    )
    assert settings.usage_model is not None
    draws = draw_population(
        SEED, m, settings.usage_model, dataset.usage_vector(), concentration=20.0
    )
    index = draws.simulation_index(N)
    scale = settings.mileage_km / settings.profile_length_km
    customers = {c: customer_damage(d, index, draws.usage, scale) for c, d in damage.items()}
    quantiles = {c: quantile_table(d) for c, d in customers.items()}
    q = settings.design_quantile
    intervals = {
        c: Interval(
            float(np.quantile(d, q)),
            float(np.quantile(d, q - 0.001)),
            float(np.quantile(d, q + 0.001)),
            settings.confidence_level,
        )
        for c, d in customers.items()
    }
    return CampaignResult(
        region="A",
        seed=SEED,
        settings=settings,
        vehicle=DEFAULT_VEHICLE,
        vehicle_overrides={},
        dataset=dataset,
        simulations=block,
        population=draws,
        customers=customers,
        quantiles=quantiles,
        design_quantile_interval=intervals,
        convergence={},
        contributions={c: np.full(15, 1 / 15) for c in customers},
    )


def _status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1e3
    raise RuntimeError(f"no {field} in /proc/self/status")


def timed(func: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Return (best wall time s, peak resident memory one call adds, MB).

    The peak is Linux's VmHWM, reset before the call (writing 5 to /proc/self/clear_refs):
    (tracemalloc's peak for orjson's parser is far from what the process really holds.)
    """
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - t0)
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
    before = _status_mb("VmRSS")
    kept = func()  # kept until the peak is read: a loaded result's arrays count
    peak = _status_mb("VmHWM") - before
    del kept
    return best, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(
        f"roadload {roadload.__version__}; INLINE_CUSTOMERS_MAX = {roadload.INLINE_CUSTOMERS_MAX}"
    )
    print(f"{'M':>9} {'step':<28} {'previous s':>10} {'MB':>7} {'now s':>8} {'MB':>7} {'ratio':>6}")
    for m in args.sizes:
        measure(m, args.repeats)


def measure(m: int, repeats: int) -> None:
    """Print the rows of one size M."""
    result = synthetic_result(m)
    with tempfile.TemporaryDirectory() as tmp:
        old_path, new_path = Path(tmp) / "old.json", Path(tmp) / "result.json"

        def old_save() -> None:
            old_path.write_text(json.dumps(result.to_dict(), allow_nan=False), "utf-8")

        def old_load() -> CampaignResult:
            return CampaignResult.from_dict(json.loads(old_path.read_text("utf-8")))

        def new_save() -> None:
            result.save(new_path)

        def new_load() -> CampaignResult:
            return CampaignResult.load(new_path)

        def new_load_quantile() -> float:
            r = CampaignResult.load(new_path)
            return float(np.quantile(r.customers[r.settings.criteria[0]], 0.99))

        rows = [
            ("save", old_save, new_save),
            ("load", old_load, new_load),
            ("load + one D(0.99)", old_load, new_load_quantile),
        ]
        for name, old, new in rows:
            t_old, mb_old = timed(old, 1 if m > 200_000 else repeats)
            t_new, mb_new = timed(new, repeats)
            print(
                f"{m:>9} {name:<28} {t_old:>10.3f} {mb_old:>7.0f} {t_new:>8.3f} "
                f"{mb_new:>7.0f} {t_old / t_new:>6.1f}"
            )
        sizes = {p.name: p.stat().st_size / 1e6 for p in Path(tmp).iterdir()}
        print(f"{'':>9} files MB: " + ", ".join(f"{k} {v:.1f}" for k, v in sizes.items()))
        check = CampaignResult.load(new_path, verify=True)
        for c, d in result.customers.items():
            assert np.array_equal(check.customers[c], d), "customers differ after the trip"


if __name__ == "__main__":
    main()
