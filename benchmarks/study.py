"""A study of the paper's assumptions at the paper's size, timed against one campaign.

Run: ``python benchmarks/study.py`` (``--help`` for the options). Measures, in one session on
this machine:

1. one reference campaign (``roadload campaign run --region A --workers 2``, every setting at
   its default) — the peer;
2. the study of the paper's unmeasured assumptions (``roadload study run --region A --preset
   paper_assumptions --workers 2``): the baseline, 6 variants that simulate (S0 lognormal, θ_min
   0.1 and 0.3, 8 roads per situation, a 0.2 m tyre envelope, a band up to 5 cycles/m) and 2
   that reuse the baseline's simulations (α₀ = 5 and 100).

It prints both wall times, the study's budget ``(1 + simulating variants) × campaign + 10 %``
and the ratio of the study's time to that budget, then the study's table (each variant's 99 %
damage over the baseline's, paired bootstrap interval) as docs/studies.md quotes it. Both runs
go through the CLI, timed as whole commands (process start and imports included). A tiny
campaign first fills numba's on-disk cache so that no timed run compiles. Not run by CI;
nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(args: list[str]) -> tuple[float, float]:
    """Run one CLI command; return (wall s, CPU s of it and its worker processes)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "roadload_cli.main", *args], check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    """Run the campaign and the study; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--region", default="A")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", default=None, help="directory to keep study.json in")
    opts = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(opts.keep or tmp)
        common = ["--region", opts.region, "--seed", str(opts.seed), "--quiet"]
        _run(
            [
                *("campaign", "run", *common, "--simulations-per-situation", "1"),
                *("--profile-length-km", "1", "--out", str(out / "warm.json")),
            ]
        )
        campaign = [
            *("campaign", "run", *common, "--workers", str(opts.workers)),
            *("--out", str(out / "campaign.json")),
        ]
        # The peer runs before and after the study, so that a change of the machine's load
        # during the study shows as a spread between the two instead of hiding in the ratio.
        first = _run(campaign)
        study_s, study_cpu = _run(
            [
                *("study", "run", *common, "--workers", str(opts.workers)),
                *("--preset", "paper_assumptions", "--out", str(out / "study.json")),
            ]
        )
        second = _run(campaign)
        doc = json.loads((out / "study.json").read_text(encoding="utf-8"))
    campaign_s = (first[0] + second[0]) / 2
    campaign_cpu = (first[1] + second[1]) / 2
    simulating = sum(1 for v in doc["plan"]["variants"][1:] if v["simulates"])
    budget = (1 + simulating) * campaign_s * 1.10
    print(
        f"one campaign (region {opts.region}, --workers {opts.workers}): {first[0]:.1f} s before "
        f"and {second[0]:.1f} s after the study, mean {campaign_s:.1f} s wall, "
        f"{campaign_cpu:.1f} s CPU"
    )
    print(
        f"study, {len(doc['factors'])} variants of which {simulating} simulate: {study_s:.1f} s "
        f"wall, {study_cpu:.1f} s CPU; budget (1 + {simulating}) x campaign + 10 % = "
        f"{budget:.1f} s wall; study / budget = {study_s / budget:.2f} wall, "
        f"{study_cpu / ((1 + simulating) * campaign_cpu * 1.10):.2f} CPU"
    )
    criteria = doc["criteria"]
    print("| variant | " + " | ".join(f"{c}: D(0.99) / baseline [95 %]" for c in criteria) + " |")
    print("|---|" + "---|" * len(criteria))
    for row in doc["factors"]:
        cells = [
            f"{row['ratio'][c]['value']:.3f} [{row['ratio'][c]['low']:.3f}, "
            f"{row['ratio'][c]['high']:.3f}]"
            for c in criteria
        ]
        print(f"| {row['label']} | " + " | ".join(cells) + " |")
    for c in criteria:
        print(f"ranking ({c}): {', '.join(doc['ranking'][c])}")


if __name__ == "__main__":
    main()
