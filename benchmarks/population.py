"""Population stage (``build_result``) at M = 10⁵ and 10⁶, beside the previous release.

Measures wall time and the peak resident memory of a process that runs ``build_result`` on one
fixed SimulationBlock (region A, N = 50 simulated customers, L = 2 km profiles, simulated once by
this script), for the working tree and for the previous release (commit ``edd8a49``, extracted
read-only with ``git archive`` into ``/tmp/prev_pop``). Each measurement runs in its own
subprocess, so the peak RSS is that of the population stage alone (plus the interpreter and
numpy, about 60 MB, the same for both).

The previous release takes about 6 minutes and 11 GB at M = 10⁶, so it is measured at M = 10⁵
only unless ``--previous-at-million`` is given.

Usage::

    python3 benchmarks/population.py [--previous-at-million] [--sizes 100000 1000000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from roadload import CampaignSettings

REPO = Path(__file__).resolve().parents[1]
PREVIOUS_COMMIT = "edd8a49"
PREVIOUS_TREE = Path("/tmp/prev_pop")
SEED = 2015
N_SIMULATED = 50
PROFILE_KM = 2.0


def _settings(m: int) -> CampaignSettings:
    from roadload import CampaignSettings, reference_region

    region = reference_region("A")
    return CampaignSettings(
        simulations_per_situation=N_SIMULATED, profile_length_km=PROFILE_KM, virtual_customers=m
    ).resolved(
        surveyed_customers=region.surveyed_customers,
        has_survey_rows=region.survey_rows is not None,
    )


def _simulate(path: Path) -> float:
    """Simulate the block once (working tree) and store it; return the seconds it took."""
    import numpy as np

    from roadload import DEFAULT_VEHICLE, reference_region
    from roadload._campaign import run_simulations

    t0 = time.perf_counter()
    block = run_simulations(reference_region("A"), DEFAULT_VEHICLE, _settings(1), SEED, workers=2)
    elapsed = time.perf_counter() - t0
    arrays: dict[str, Any] = {f"damage__{c}": d for c, d in block.damage.items()}
    arrays.update(indices=block.indices, s0=block.s0, theta=block.theta, speed_kmh=block.speed_kmh)
    np.savez(path, **arrays)
    return elapsed


def _child(npz: str, m: int) -> None:
    """Run build_result once on the stored block and print wall time and peak RSS as JSON."""
    import numpy as np

    from roadload import DEFAULT_VEHICLE, reference_region
    from roadload._campaign import SimulationBlock
    from roadload._result import build_result

    with np.load(npz) as z:
        block = SimulationBlock(
            indices=z["indices"],
            damage={k.split("__", 1)[1]: z[k] for k in z.files if k.startswith("damage__")},
            s0=z["s0"],
            theta=z["theta"],
            speed_kmh=z["speed_kmh"],
        )
    settings = _settings(m)
    t0 = time.perf_counter()
    result = build_result(reference_region("A"), DEFAULT_VEHICLE, settings, SEED, block)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    criterion = next(iter(result.design_quantile_interval))
    iv = result.design_quantile_interval[criterion]
    print(
        json.dumps(
            {
                "wall_s": wall,
                "peak_mb": peak_mb,
                "criterion": criterion,
                "estimate": iv.estimate,
                "low": iv.low,
                "high": iv.high,
                "module": str(Path(build_result.__code__.co_filename).parents[1]),
            }
        )
    )


def _extract_previous() -> Path:
    backend = PREVIOUS_TREE / "backend"
    if not (backend / "roadload" / "_result.py").exists():
        PREVIOUS_TREE.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", PREVIOUS_COMMIT, "backend/roadload"],
            check=True,
            capture_output=True,
        )
        subprocess.run(["tar", "-x", "-C", str(PREVIOUS_TREE)], input=archive.stdout, check=True)
    return backend


def _measure(backend: Path, npz: Path, m: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(backend))
    out = subprocess.run(
        [sys.executable, __file__, "--child", str(npz), str(m)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),  # not the repo: the working tree's package must not shadow
    )
    row: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument(
        "--previous-at-million",
        action="store_true",
        help="also run the previous release above M = 100 000 (about 6 min and 11 GB at 10⁶)",
    )
    parser.add_argument("--child", nargs=2, metavar=("NPZ", "M"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child[0], int(args.child[1]))
        return
    previous = _extract_previous()
    current = REPO / "backend"
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "block.npz"
        sim_s = _simulate(npz)
        print(
            f"simulations (N = {N_SIMULATED}, L = {PROFILE_KM} km, region A, 2 workers): "
            f"{sim_s:.2f} s, once for all rows"
        )
        print(f"{'M':>9}  {'release':<22} {'wall s':>8} {'peak MB':>8}   design-quantile interval")
        for m in args.sizes:
            runs = [("working tree", current)]
            if m <= 100_000 or args.previous_at_million:
                runs.append((f"previous ({PREVIOUS_COMMIT})", previous))
            for label, backend in runs:
                r = _measure(backend, npz, m)
                print(
                    f"{m:>9}  {label:<22} {r['wall_s']:>8.2f} {r['peak_mb']:>8.0f}   "
                    f"{r['criterion']}: {r['estimate']:.4g} [{r['low']:.4g}, {r['high']:.4g}]",
                    flush=True,
                )
            if not (m <= 100_000 or args.previous_at_million):
                print(f"{m:>9}  previous ({PREVIOUS_COMMIT})    (skipped: --previous-at-million)")


if __name__ == "__main__":
    main()
