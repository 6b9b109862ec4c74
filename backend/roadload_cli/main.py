"""The ``roadload`` console script.

Numerical commands call the ``roadload`` library. Every bad argument or input file ends with a
one-line message on stderr and exit code 2; a finished command exits 0. The parser's shared
pieces (the one-line error, argument types, the campaign setting flags) are in
`roadload_cli.parsing`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from roadload_cli.inputs import load_dataset, progress_bar, read_json
from roadload_cli.parsing import (
    EXIT_USAGE,
    CliError,
    Parser,
    add_setting_flags,
    finite_float,
    non_negative_int,
    positive_float,
    positive_int,
    settings_from_args,
)


# -- campaign run -----------------------------------------------------------------------------
class _PopulationBar:
    """The second bar of ``campaign run``: the population stage, once the simulations are done.

    Its first report closes the profiles' bar (they are all done by then) and opens this one,
    in steps of the population stage (`roadload.build_result`'s ``population_progress``), the
    step just finished shown beside it.
    """

    def __init__(self, quiet: bool, close_simulations: Callable[[], None]) -> None:
        self._quiet = quiet
        self._close_simulations = close_simulations
        self._bar: Any = None

    def update(self, stage: str, done: int, total: int) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._close_simulations()
            self._bar = tqdm(
                total=total,
                unit="step",
                desc="population",
                disable=True if self._quiet else None,
                file=sys.stderr,
            )
        self._bar.set_postfix_str(stage, refresh=False)
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _cmd_campaign_run(args: argparse.Namespace) -> int:
    from roadload import DEFAULT_VEHICLE, N_SITUATIONS, Vehicle, run_campaign

    dataset = load_dataset(args)
    vehicle = (
        Vehicle.from_dict(read_json(args.vehicle, "vehicle")) if args.vehicle else DEFAULT_VEHICLE
    )
    # --tyre-stiffness-factor and the other vehicle factors are campaign settings now: their
    # flags come with the others, and run_campaign applies them to the vehicle.
    settings = settings_from_args(args)
    workers = args.workers or (os.cpu_count() or 1)
    out = Path(args.out)
    if not out.parent.exists():
        raise CliError(f"--out {out}: directory {out.parent} does not exist")
    update, close = progress_bar(
        settings.simulations_per_situation * N_SITUATIONS, args.quiet, "profile"
    )
    population = _PopulationBar(args.quiet, close)
    try:
        result = run_campaign(
            dataset,
            vehicle,
            settings,
            args.seed,
            workers=workers,
            progress=update,
            population_progress=population.update,
        )
    finally:
        close()
        population.close()
    result.save(out)
    if not args.quiet:
        q = result.settings.design_quantile
        for criterion, iv in result.design_quantile_interval.items():
            print(
                f"{criterion}: damage at q={q:g} {iv.estimate:.4g} "
                f"[{iv.low:.4g}, {iv.high:.4g}] ({iv.confidence_level:.0%} bootstrap)"
            )
        print(f"wrote {out}")
    return 0


def _cmd_campaign_compare(args: argparse.Namespace) -> int:
    from roadload import CampaignResult, compare

    paths = list(dict.fromkeys([*args.results, args.reference]))
    results = {p: CampaignResult.load(p) for p in paths}
    criterion = args.criterion or results[args.reference].settings.criteria[0]
    comparison = compare(
        results, args.reference, criterion=criterion, design_quantile=args.design_quantile
    )
    if args.json:
        Path(args.json).write_text(json.dumps(comparison.to_dict(), indent=1), encoding="utf-8")
    print(_format_comparison(comparison))
    return 0


def _format_comparison(cmp: Any) -> str:
    keys = list(cmp.tables[0].life_km)
    width = max(12, *(len(t.name) for t in cmp.tables))
    lines = [
        f"criterion {cmp.criterion}; target = damage at q={cmp.design_quantile:g} of "
        f"{cmp.reference} ({cmp.target:.4g}); mileage {cmp.mileage_km:g} km",
        "mean fatigue life (km) of the customers at each population damage quantile:",
        f"{'population':<{width}} {'region':<6} "
        + " ".join(f"{'q=' + format(float(k), 'g'):>10}" for k in keys)
        + f"  {'D(q*)/target [interval]':>28}",
    ]
    for t in cmp.tables:
        r = t.design_ratio
        ratio = f"{r.estimate:.3f} [{r.low:.3f}, {r.high:.3f}]{' paired' if t.paired else ''}"
        lines.append(
            f"{t.name:<{width}} {t.region:<6} "
            + " ".join(f"{t.life_km[k]:>10.4g}" for k in keys)
            + f"  {ratio:>28}"
        )
    return "\n".join(lines)


# -- road -------------------------------------------------------------------------------------
def _cmd_road_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from roadload import generate_profile, write_opencrg, write_profile_csv

    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".crg"):
        raise CliError(f"--out {out}: the file name must end in .csv or .crg")
    rng = np.random.default_rng(np.random.SeedSequence(args.seed))
    profile = generate_profile(
        args.s0,
        args.theta,
        args.length_km * 1000.0,
        rng,
        spatial_step_m=args.spatial_step_m,
        band_per_m=tuple(args.band_per_m),
        section_length_m=args.section_length_m,
        stationary=args.stationary,
    )
    if suffix == ".csv":
        write_profile_csv(out, profile.heights, profile.spatial_step_m)
    else:
        write_opencrg(
            out,
            profile.heights,
            profile.spatial_step_m,
            comment=f"roadload road generate: S0={args.s0:g} m^3, theta={args.theta:g}, "
            f"{'stationary' if args.stationary else 'gamma-modulated'}, "
            f"seed={args.seed}",
        )
    print(f"wrote {out}: {profile.heights.size} samples, {profile.length_m:g} m")
    return 0


def _cmd_road_identify(args: argparse.Namespace) -> int:
    from roadload import identify_profile, read_opencrg, read_profile_csv

    path = Path(args.profile)
    if not path.is_file():
        raise CliError(f"{path}: no such file")
    if path.suffix.lower() == ".crg":
        distance, heights = read_opencrg(path)
    else:
        distance, heights = read_profile_csv(path)
    step = float(distance[1] - distance[0]) if len(distance) > 1 else 0.0
    stats = identify_profile(heights, step, section_length_m=args.section_length_m)
    print(
        f"length {stats.length_m:g} m, S0 {stats.s0:.4g} m^3 (ISO 8608 class "
        f"{stats.iso_class}), theta {stats.theta:.3g}, IRI {stats.iri_m_per_km:.3g} m/km"
    )
    return 0


# -- parser -----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """Return the ``roadload`` argument parser."""
    from roadload import __version__

    parser = Parser(prog="roadload", description="Road-induced fatigue loads across customers.")
    parser.add_argument("--version", action="version", version=f"roadload {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    campaign = sub.add_parser("campaign", help="simulated campaigns and their populations")
    csub = campaign.add_subparsers(dest="action", required=True, parser_class=Parser)
    run = csub.add_parser("run", help="run a campaign and write result.json")
    run.add_argument("--region", help="region of the packaged reference data (A or B)")
    run.add_argument("--dataset", help="region dataset JSON (reference_campaign.json layout)")
    run.add_argument("--vehicle", help="vehicle.json (defaults: the documented vehicle)")
    run.add_argument(
        "--seed", type=non_negative_int, default=1, help="seed of every random draw [1]"
    )
    run.add_argument(
        "--workers", type=positive_int, default=None, help="processes for the simulations [cores]"
    )
    run.add_argument("--out", required=True, help="result.json to write")
    run.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    add_setting_flags(run)
    run.set_defaults(func=_cmd_campaign_run)

    cmp = csub.add_parser("compare", help="life tables of populations against a reference")
    cmp.add_argument("results", nargs="+", help="result.json files")
    cmp.add_argument("--reference", required=True, help="result.json of the reference population")
    cmp.add_argument(
        "--design-quantile",
        type=finite_float,
        default=None,
        help="q* of the reference [its setting]",
    )
    cmp.add_argument(
        "--criterion",
        default=None,
        help="sprung_acceleration, unsprung_acceleration, suspension_travel, tyre_force or "
        "suspension_force [the first of the reference]",
    )
    cmp.add_argument("--json", default=None, help="also write the comparison as JSON here")
    cmp.set_defaults(func=_cmd_campaign_compare)

    road = sub.add_parser("road", help="random road profiles")
    rsub = road.add_subparsers(dest="action", required=True, parser_class=Parser)
    gen = rsub.add_parser("generate", help="generate an ISO 8608 road profile")
    gen.add_argument("--s0", type=positive_float, required=True, help="S0, m^3 (e.g. 1e-4)")
    gen.add_argument(
        "--theta", type=positive_float, default=1.0, help="gamma shape of section variances [1]"
    )
    gen.add_argument("--stationary", action="store_true", help="no gamma modulation")
    gen.add_argument("--length-km", type=positive_float, required=True, help="length, km")
    gen.add_argument("--seed", type=non_negative_int, default=1, help="seed [1]")
    gen.add_argument("--spatial-step-m", type=positive_float, default=0.05, help="[0.05]")
    gen.add_argument(
        "--band-per-m",
        type=positive_float,
        nargs=2,
        default=[0.01, 10.0],
        metavar=("LOW", "HIGH"),
        help="[0.01 10]",
    )
    gen.add_argument("--section-length-m", type=positive_float, default=200.0, help="[200]")
    gen.add_argument("--out", required=True, help="profile.csv or profile.crg")
    gen.set_defaults(func=_cmd_road_generate)

    ident = rsub.add_parser("identify", help="S0, theta, ISO class and IRI of a profile")
    ident.add_argument("profile", help="profile .csv (distance_m,height_m) or .crg")
    ident.add_argument("--section-length-m", type=positive_float, default=200.0, help="[200]")
    ident.set_defaults(func=_cmd_road_identify)

    from roadload_cli.estimate import register as register_estimate

    register_estimate(sub)

    from roadload_cli.study import register as register_study

    register_study(sub)

    from roadload_cli.schedule import register as register_schedule

    register_schedule(sub)

    # db, admin, backup, restore, api, worker, serve: they import the service only when run.
    from roadload_cli.service_commands import register

    register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``roadload`` command; return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except CliError as exc:
        print(f"roadload: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, OSError) as exc:
        # The library's input errors (DatasetError, SettingsError, ResultError, ...) are
        # ValueErrors with a message made for the user.
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:
            message = f"{exc.filename}: {exc.strerror}"
        print(f"roadload: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("roadload: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
