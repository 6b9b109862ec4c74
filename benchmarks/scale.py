"""Scale: whole ``roadload campaign run`` commands, this tree beside the previous release.

Run: ``python benchmarks/scale.py`` (``--help`` for the options). Each row is one CLI run,
timed as a whole under ``/usr/bin/time``: wall time and the peak resident memory of the
largest process of the run (GNU time reports the largest of the command's process tree: the
CLI and its worker processes). The previous release (default: commit edd8a49, the last of
result schema 1) is extracted with ``git archive`` into a temporary directory and run from
there with ``PYTHONPATH``, in the same session, so both columns saw the same machine state;
each release runs a tiny campaign first, which compiles its numba kernels into their on-disk
cache, so that no row pays a compilation.

The old release takes about 6 minutes and 11 GB at M = 1 000 000: it is only run for that row
with ``--previous-at-million``. Not run by CI; nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# The command: 50 simulated customers per situation on 2 km profiles (about 1 s of
# simulation), so the population stage dominates as M grows.
SCALE_ARGS = ("--region", "A", "--simulations-per-situation", "50", "--profile-length-km", "2")
# The region A reference campaign: every setting at its default (N = 50, L = 20 km, M = 2 000).
REFERENCE_ARGS = ("--region", "A")

GOALS = {
    "M = 1 000 000": (15.0, 800.0),
    "M = 100 000": (5.0, None),
    "reference campaign A": (5.0, 400.0),
}


def extract_release(rev: str, into: Path) -> Path:
    """Extract ``backend/`` of commit ``rev`` into ``into``; return its backend directory."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "backend"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into / "backend"


def run_cli(args: list[str], pythonpath: Path | None, out: Path) -> tuple[float, float]:
    """Run ``roadload campaign run ARGS --out OUT``; return (wall s, peak RSS MB)."""
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    cmd = [
        "/usr/bin/time",
        "-f",
        "WALL=%e RSS_KB=%M",
        sys.executable,
        "-c",
        "import sys; from roadload_cli.main import main; sys.exit(main())",
        "campaign",
        "run",
        *args,
        "--quiet",
        "--out",
        str(out),
    ]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    found = re.search(r"WALL=([\d.]+) RSS_KB=(\d+)", done.stderr)
    if done.returncode != 0 or found is None:
        raise RuntimeError(f"{' '.join(args)} failed ({done.returncode}): {done.stderr[-800:]}")
    return float(found.group(1)), int(found.group(2)) / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--baseline", default="edd8a49", help="commit of the previous release")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--previous-at-million",
        action="store_true",
        help="also run the previous release at M = 1 000 000 (about 6 min, 11 GB)",
    )
    args = parser.parse_args()
    workers = ["--workers", str(args.workers)]
    rows = [
        ("reference campaign A", [*REFERENCE_ARGS, *workers], True),
        ("M = 2 000", [*SCALE_ARGS, *workers, "--virtual-customers", "2000"], True),
        ("M = 100 000", [*SCALE_ARGS, *workers, "--virtual-customers", "100000"], True),
        (
            "M = 1 000 000",
            [*SCALE_ARGS, *workers, "--virtual-customers", "1000000"],
            args.previous_at_million,
        ),
    ]
    with tempfile.TemporaryDirectory(prefix="roadload-scale-") as tmp:
        work = Path(tmp)
        previous = extract_release(args.baseline, work)
        # Each release compiles its numba kernels on its first run (cached on disk after):
        # a tiny campaign per release first, so no row pays a compilation.
        tiny = ["--region", "A", "--simulations-per-situation", "2", "--profile-length-km", "0.4"]
        for path in (None, previous):
            run_cli([*tiny, *workers, "--virtual-customers", "20"], path, work / "warm.json")
        header = f"{'run':<22} {'wall s':>8} {'RSS MB':>8} | {'previous s':>10} {'MB':>8} | "
        print(header + f"{'speed-up':>8} {'memory':>7}  goal")
        for name, cli_args, with_previous in rows:
            wall, rss = run_cli(cli_args, None, work / "new.json")
            line = f"{name:<22} {wall:8.2f} {rss:8.0f} | "
            if with_previous:
                old_wall, old_rss = run_cli(cli_args, previous, work / "old.json")
                line += f"{old_wall:10.2f} {old_rss:8.0f} | "
                line += f"{old_wall / wall:7.1f}x {rss / old_rss:6.2f}x"
            else:
                line += f"{'(not run)':>10} {'':>8} | {'':>8} {'':>7}"
            goal = GOALS.get(name)
            if goal is not None:
                wall_goal, rss_goal = goal
                line += f"  <= {wall_goal:g} s" + (f", <= {rss_goal:g} MB" if rss_goal else "")
            print(line, flush=True)
            sidecar = work / "new.json.customers.bin"
            size = (work / "new.json").stat().st_size + (
                sidecar.stat().st_size if sidecar.exists() else 0
            )
            print(f"{'':<22} result files {size / 1e6:.1f} MB", flush=True)


if __name__ == "__main__":
    main()
