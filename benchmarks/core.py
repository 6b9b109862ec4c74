"""Speed and memory of the numerical core, each figure beside a peer measured in the same run.

Run: ``python benchmarks/core.py`` (add ``--quick`` for a smaller campaign row, ``--profile-only``
for the per-profile rows alone). Prints one table: every row has an absolute figure on this
machine and a ratio against its peer. The machines are noisy, so each timing is the best (or, for
the per-profile rows, the median) of several repeats; nothing here asserts a time.

The per-profile rows time one simulated 20 km profile at the campaign defaults (Δx = 0.05 m, band
0.01–10 1/m, 200 m sections, sprung + unsprung acceleration, β = 6), road generation included,
exactly as ``simulate_customers`` runs it, beside the previous release (``--baseline REV``,
default edd8a49) measured in the same run: the release's ``backend/roadload`` is extracted with
``git archive`` into a temporary directory and timed by the same child script in a subprocess
with that directory on ``PYTHONPATH``; the children of both versions alternate, so that the load
of the machine falls on both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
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
    "campaign_wall_s": 5.0,
    "campaign_rss_mb": 400.0,
    "profile_ms": 7.0,
}

BASELINE_REV = "edd8a49"
"""The previous release, measured beside this tree by the per-profile rows."""

REPO = Path(__file__).resolve().parents[1]

# Times the parts of one campaign profile with whatever roadload is first on sys.path; prints JSON
# lists of milliseconds. Only APIs present in both releases are used (the normals part uses the
# ziggurat of this tree when it exists, numpy's float32 normals, as the release drew them, if not).
_PROFILE_CHILD = r"""
import json, sys, time
import numpy as np, scipy.fft
from threadpoolctl import threadpool_limits
import roadload
from roadload import DEFAULT_VEHICLE, CampaignSettings, discretize, reference_region
from roadload._campaign import _situation_road
from roadload._fused import simulate_damage
from roadload import _road

repeats = int(sys.argv[1])
threadpool_limits(limits=1)
region = reference_region("A")
s = CampaignSettings()
model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), s.spatial_step_m / (50 / 3.6), hold="foh")
n_fft = _road.fft_length(round(s.profile_length_m / s.spatial_step_m))
buf = np.empty(n_fft, dtype=np.float32)
rng = np.random.default_rng(0)
if hasattr(_road, "standard_normals"):
    bounds = _road.section_bounds(n_fft, s.section_length_m, s.spatial_step_m)
    scale = np.ones(bounds.size - 1, dtype=np.float32)
    normals = lambda: _road._modulated_noise(rng, buf, bounds, scale)
else:
    normals = lambda: rng.standard_normal(dtype=np.float32, out=buf)
spectrum = scipy.fft.rfft(buf, workers=1)
parts = {
    "normals": normals,
    "rfft": lambda: scipy.fft.rfft(buf, workers=1),
    "irfft": lambda: scipy.fft.irfft(spectrum, n_fft, workers=1),
}
out = {k: [] for k in ("profile", "road", "kernel", *parts)}
customer = 0
for r in range(repeats + 1):  # the first round warms caches and kernels
    customer += 1
    t0 = time.perf_counter()
    _, _, profile = _situation_road(region, s, 7, customer, 4, dtype=np.float32)
    t1 = time.perf_counter()
    simulate_damage(model, profile.heights, s.basquin_beta, outputs=s.criteria)
    t2 = time.perf_counter()
    del profile
    times = {"profile": t2 - t0, "road": t1 - t0, "kernel": t2 - t1}
    for name, f in parts.items():
        t = time.perf_counter()
        f()
        times[name] = time.perf_counter() - t
    if r:
        for k, v in times.items():
            out[k].append(v * 1e3)
print(json.dumps(out))
"""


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


def extract_release(rev: str, into: Path) -> Path:
    """Extract ``backend/roadload`` of ``rev`` (read-only ``git archive``); return its root."""
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, "backend/roadload"],
        capture_output=True,
        check=True,
    ).stdout
    tar_path = into / "release.tar"
    tar_path.write_bytes(archive)
    with tarfile.open(tar_path) as tar:
        tar.extractall(into, filter="data")
    return into / "backend"


def profile_parts(backend: Path, repeats: int) -> dict[str, list[float]]:
    """Run the per-profile child with ``backend`` first on PYTHONPATH; return ms per part."""
    env = dict(os.environ, PYTHONPATH=str(backend))
    out = subprocess.run(
        [sys.executable, "-c", _PROFILE_CHILD, str(repeats)],
        capture_output=True,
        text=True,
        check=True,
        env=env,
        cwd=str(backend),
    )
    parts: dict[str, list[float]] = json.loads(out.stdout.strip().splitlines()[-1])
    return parts


def row_profile(rows: list[tuple[str, str, str, str]], baseline: str, rounds: int = 3) -> None:
    """Per-profile time of this tree and of the release ``baseline``, alternating children."""
    # A fixed directory per revision, rebuilt each run: numba's on-disk cache is keyed by the
    # source path, so the release's kernels compile once, not in every run.
    tmp = Path(tempfile.gettempdir()) / f"roadload-baseline-{baseline}"
    shutil.rmtree(tmp / "backend", ignore_errors=True)
    tmp.mkdir(exist_ok=True)
    prev = extract_release(baseline, tmp)
    here = REPO / "backend"
    ours: dict[str, list[float]] = {}
    theirs: dict[str, list[float]] = {}
    for _ in range(rounds):
        for backend, acc in ((here, ours), (prev, theirs)):
            for k, v in profile_parts(backend, 15).items():
                acc.setdefault(k, []).extend(v)

    def med(d: dict[str, list[float]], k: str) -> float:
        return float(np.median(d[k]))

    n = len(ours["profile"])
    rows.append(
        (
            f"one 20 km profile, defaults (median of {n})",
            f"{med(ours, 'profile'):.2f} ms",
            f"{baseline} {med(theirs, 'profile'):.2f} ms",
            f"{med(theirs, 'profile') / med(ours, 'profile'):.2f}x faster "
            f"(goal <= {GOALS['profile_ms']:.0f} ms)",
        )
    )
    rows.append(
        (
            "  min over repeats",
            f"{min(ours['profile']):.2f} ms",
            f"{baseline} {min(theirs['profile']):.2f} ms",
            f"{min(theirs['profile']) / min(ours['profile']):.2f}x",
        )
    )
    for label, key in (
        ("  road generation (streams, S0, θ, ratios, noise, FFTs)", "road"),
        ("  fused quarter car + rainflow", "kernel"),
        ("  parts: white noise (409 600 normals, scaled)", "normals"),
        ("  parts: rfft float32", "rfft"),
        ("  parts: irfft float32", "irfft"),
    ):
        rows.append(
            (
                label,
                f"{med(ours, key):.2f} ms",
                f"{baseline} {med(theirs, key):.2f} ms",
                f"{med(theirs, key) / med(ours, key):.2f}x",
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
            f"{wall1 / wall2:.2f}x (goal <= {GOALS['campaign_wall_s']:.0f} s)",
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
    parser.add_argument(
        "--baseline",
        default=BASELINE_REV,
        metavar="REV",
        help=f"previous release timed beside this tree (default {BASELINE_REV})",
    )
    parser.add_argument(
        "--profile-only", action="store_true", help="only the per-profile rows (fast)"
    )
    args = parser.parse_args()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "roadload-numba"))
    rows: list[tuple[str, str, str, str]] = []
    row_profile(rows, args.baseline)
    if not args.profile_only:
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
