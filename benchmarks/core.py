"""Speed and memory of the numerical core, each figure beside a peer measured in the same run.

Run: ``python benchmarks/core.py`` (add ``--quick`` for a smaller campaign row). Prints one table:
every row has an absolute figure on this machine and a ratio against its peer. The machines are
noisy, so each timing is the best of several repeats; nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import roadload
from roadload import (
    DEFAULT_VEHICLE,
    discretize,
    generate_profile,
    pseudo_damage,
    simulate_discrete,
)

GOALS = {
    "pseudo_damage_vs_rainflow": 40.0,
    "simulation_vs_dlsim": 50.0,
    "campaign_wall_s": 10.0,
    "campaign_rss_mb": 400.0,
}


def best_of(func: Callable[[], object], repeats: int) -> float:
    """Return the best wall time of ``repeats`` calls, s (after one warm-up call)."""
    func()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return min(times)


def acceleration_signal(n: int, seed: int) -> np.ndarray:
    """Body acceleration of the default car over a random city road: a realistic rainflow input."""
    rng = np.random.default_rng(seed)
    profile = generate_profile(1.1e-4, 1.28, n * 0.05, rng)
    model = discretize(DEFAULT_VEHICLE.quarter_car("0%"), 0.05 / (40 / 3.6))
    return simulate_discrete(model, profile.heights, outputs=("unsprung_acceleration",))[:, 0]


def row_pseudo_damage(rows: list[tuple[str, str, str, str]]) -> None:
    import fatpack
    import rainflow

    x = acceleration_signal(400_000, 1)
    ours = best_of(lambda: pseudo_damage(x, 6.0), 20)
    peer = best_of(lambda: sum(c * r**6 for r, c in rainflow.count_cycles(x)), 2)
    fat = best_of(lambda: float(np.sum(fatpack.find_rainflow_ranges(x) ** 6)), 3)
    rows.append(
        (
            "pseudo-damage, 400 000 samples",
            f"{ours * 1e3:.2f} ms",
            f"rainflow pkg {peer * 1e3:.0f} ms",
            f"{peer / ours:.0f}x (goal >= 40x)",
        )
    )
    rows.append(("", "", f"fatpack {fat * 1e3:.1f} ms", f"{fat / ours:.1f}x"))


def row_simulation(rows: list[tuple[str, str, str, str]]) -> None:
    from scipy import signal

    rng = np.random.default_rng(2)
    profile = generate_profile(1.1e-4, 1.28, 20_000.0, rng)
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), 0.05 / (50 / 3.6))
    outputs = ("sprung_acceleration", "unsprung_acceleration")
    ours = best_of(lambda: simulate_discrete(model, profile.heights, outputs=outputs), 20)
    rows_c = [roadload.OUTPUTS.index(o) for o in outputs]
    system = (
        model.phi,
        model.gamma.reshape(-1, 1),
        model.c[rows_c],
        model.d[rows_c].reshape(-1, 1),
        model.dt,
    )
    peer = best_of(lambda: signal.dlsim(system, profile.heights), 3)
    rows.append(
        (
            "quarter car, 20 km (400 000 samples)",
            f"{ours * 1e3:.2f} ms",
            f"scipy dlsim {peer * 1e3:.0f} ms",
            f"{peer / ours:.0f}x (goal >= 50x)",
        )
    )
    gen = best_of(lambda: generate_profile(1.1e-4, 1.28, 20_000.0, np.random.default_rng(3)), 10)
    white = best_of(lambda: np.random.default_rng(3).standard_normal(400_000), 10)
    rows.append(
        (
            "road profile, 20 km",
            f"{gen * 1e3:.2f} ms",
            f"400k normal draws {white * 1e3:.2f} ms",
            f"{gen / white:.1f}x the draws",
        )
    )


def naive_profile_seconds() -> float:
    """Time of one situation done the straightforward way (numpy FFT, dlsim, rainflow package)."""
    import rainflow
    from scipy import signal

    rng = np.random.default_rng(4)
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), 0.05 / (50 / 3.6))
    system = (
        model.phi,
        model.gamma.reshape(-1, 1),
        model.c[2:4],
        model.d[2:4].reshape(-1, 1),
        model.dt,
    )

    def one() -> None:
        h = generate_profile(1.1e-4, 1.28, 20_000.0, rng).heights
        _, y, _ = signal.dlsim(system, h)
        for k in range(2):
            sum(c * r**6 for r, c in rainflow.count_cycles(y[:, k]))

    return best_of(one, 1)


# Linux keeps a process's peak RSS across exec, and a fork's child starts at its parent's RSS, so
# a command started from this (large) process would report this process's memory. A small
# launcher process runs the command instead and reports RUSAGE_CHILDREN's ru_maxrss: that of the
# largest descendant it reaped (the CLI process or one of its pool processes), in kB.
_LAUNCHER = (
    "import resource, subprocess, sys, time\n"
    "t0 = time.perf_counter()\n"
    "subprocess.run(sys.argv[1:], check=True)\n"
    "print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def measured(cmd: list[str]) -> tuple[float, float]:
    """Run ``cmd`` from the launcher; return (wall s, peak RSS of its largest process, MB)."""
    out = subprocess.run(
        [sys.executable, "-c", _LAUNCHER, *cmd], capture_output=True, text=True, check=True
    )
    wall, kb = out.stdout.split()
    return float(wall), int(kb) / 1024.0


def campaign_command(workers: int, n: int, out: Path) -> tuple[float, float]:
    """Run the CLI campaign; return (wall s, peak RSS of the largest process, MB)."""
    return measured(
        [
            sys.executable,
            "-m",
            "roadload_cli.main",
            "campaign",
            "run",
            "--region",
            "A",
            "--simulations-per-situation",
            str(n),
            "--workers",
            str(workers),
            "--quiet",
            "--out",
            str(out),
        ]
    )


def baseline_rss_mb() -> float:
    """Peak RSS of a bare interpreter that imports roadload (numpy, scipy, numba), MB."""
    return measured([sys.executable, "-c", "import roadload"])[1]


def row_campaign(rows: list[tuple[str, str, str, str]], quick: bool) -> dict[str, float]:
    n = 10 if quick else 50
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        campaign_command(2, 2, out)  # warm the numba cache and the file cache
        wall2, rss2 = campaign_command(2, n, out)
        doc = json.loads(out.read_text())
        timing = doc["provenance"]["timing_s"]
        wall1, _ = campaign_command(1, n, out)
    naive = naive_profile_seconds() * n * 15
    base = baseline_rss_mb()
    label = f"region A campaign {n} x 15 x 20 km, M=2000"
    rows.append(
        (
            label + ", 2 workers",
            f"{wall2:.2f} s",
            f"1 worker {wall1:.2f} s",
            f"{wall1 / wall2:.2f}x (goal <= 10 s)",
        )
    )
    rows.append(
        (
            "",
            f"(simulations {timing['simulations']:.2f} s, population {timing['population']:.2f} s)",
            f"naive pipeline ~{naive:.0f} s",
            f"{naive / wall2:.0f}x",
        )
    )
    rows.append(
        (
            "peak RSS, largest process",
            f"{rss2:.0f} MB",
            f"import-only {base:.0f} MB",
            f"{rss2 / base:.2f}x (goal <= 400 MB)",
        )
    )
    return {"wall_s": wall2, "rss_mb": rss2}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="10 simulated customers, not 50")
    args = parser.parse_args()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "roadload-numba"))
    rows: list[tuple[str, str, str, str]] = []
    row_pseudo_damage(rows)
    row_simulation(rows)
    row_campaign(rows, args.quick)
    header = ("what", "roadload", "peer (same run)", "ratio")
    widths = [max(len(r[i]) for r in [*rows, header]) for i in range(4)]
    line = " | ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    print(line)
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    print(
        f"\nmachine: {os.cpu_count()} cores, python {sys.version.split()[0]}, "
        f"numpy {np.__version__}, roadload {roadload.__version__}"
    )


if __name__ == "__main__":
    main()
