"""``roadload study run``: a baseline campaign and one-at-a-time variations of its settings."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from roadload_cli.inputs import load_dataset, progress_bar, read_json
from roadload_cli.parsing import (
    CliError,
    Parser,
    add_setting_flags,
    non_negative_int,
    positive_int,
    settings_from_args,
)


def _cmd_study_run(args: argparse.Namespace) -> int:
    from roadload import (
        DEFAULT_VEHICLE,
        CampaignResult,
        StudyError,
        Vehicle,
        parse_factor,
        preset_factors,
        run_study,
    )

    try:
        factors = [f for name in args.preset for f in preset_factors(name)]
        factors += [parse_factor(text) for text in args.factor]
    except StudyError as exc:
        raise CliError(str(exc)) from None
    if not factors:
        raise CliError("give at least one --factor NAME=LEVEL[,LEVEL...] or a --preset")
    dataset = load_dataset(args)
    vehicle = (
        Vehicle.from_dict(read_json(args.vehicle, "vehicle")) if args.vehicle else DEFAULT_VEHICLE
    )
    settings = settings_from_args(args)
    out = Path(args.out)
    if not out.parent.exists():
        raise CliError(f"--out {out}: directory {out.parent} does not exist")
    variants_dir = Path(args.variants_dir) if args.variants_dir else None
    if variants_dir is not None and not variants_dir.is_dir():
        raise CliError(f"--variants-dir {variants_dir}: not a directory")
    reference = CampaignResult.load(args.reference) if args.reference else None
    workers = args.workers or (os.cpu_count() or 1)

    from roadload import plan_study

    # Planned first, so a bad level is refused before any simulation runs and the bar knows
    # its total.
    plan = plan_study(dataset, vehicle, settings, args.seed, factors)
    update, close = progress_bar(plan.profiles(), args.quiet, "profile")
    try:
        study = run_study(
            dataset,
            vehicle,
            settings,
            args.seed,
            factors,
            reference=reference,
            workers=workers,
            progress=update,
        )
    finally:
        close()
    doc = study.document
    if reference is not None and doc["reference"] is not None:
        doc["reference"]["name"] = str(args.reference)
    if variants_dir is not None:
        for index, result in study.results.items():
            result.save(variants_dir / f"variant_{index:02d}.json")
    out.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    if not args.quiet:
        print(format_study(doc))
        print(f"wrote {out}")
    return 0


def format_study(doc: dict[str, Any]) -> str:
    """Return the study's table as text: each variant's design-quantile ratio per criterion."""
    q = doc["design_quantile"]
    criteria = doc["criteria"]
    width = max(16, *(len(row["label"]) for row in doc["factors"]))
    head = f"{'variant':<{width}}" + "".join(f"  {c:>34}" for c in criteria)
    lines = [
        f"region {doc['region']}, seed {doc['seed']}: D(q={q:g}) of each variant / baseline's "
        "[bootstrap interval]",
        head,
    ]
    base = doc["baseline"]["design_quantile_interval"]
    lines.append(
        f"{'baseline':<{width}}"
        + "".join(f"  {'D = ' + format(base[c]['estimate'], '.4g'):>34}" for c in criteria)
    )
    for row in doc["factors"]:
        cells = []
        for c in criteria:
            r = row["ratio"][c]
            cells.append(f"  {r['value']:.3f} [{r['low']:.3f}, {r['high']:.3f}]".rjust(36))
        lines.append(f"{row['label']:<{width}}" + "".join(cells))
    for c in criteria:
        lines.append(f"ranking ({c}): {', '.join(doc['ranking'][c])}")
    return "\n".join(lines)


def register(sub: Any) -> None:
    """Add ``study run`` to the ``roadload`` parser's subparsers."""
    from roadload import PRESETS

    study = sub.add_parser("study", help="sensitivity studies: which assumption moves the target")
    ssub = study.add_subparsers(dest="action", required=True, parser_class=Parser)
    run = ssub.add_parser(
        "run",
        help="run a baseline and one-at-a-time variants with its seed; write study.json",
    )
    run.add_argument("--region", help="region of the packaged reference data (A or B)")
    run.add_argument("--dataset", help="region dataset JSON (reference_campaign.json layout)")
    run.add_argument("--vehicle", help="vehicle.json (defaults: the documented vehicle)")
    run.add_argument(
        "--factor",
        action="append",
        default=[],
        metavar="NAME=L1,L2",
        help="a setting and its levels (repeatable): a number, a name "
        "(s0_distribution=lognormal) or LOW:HIGH for band_per_m",
    )
    run.add_argument(
        "--preset",
        action="append",
        default=[],
        choices=sorted(PRESETS),
        help="a named set of factors (repeatable)",
    )
    run.add_argument(
        "--reference",
        default=None,
        help="result.json to report each variant's life ratio against",
    )
    run.add_argument("--seed", type=non_negative_int, default=1, help="seed of every variant [1]")
    run.add_argument(
        "--workers", type=positive_int, default=None, help="processes for the simulations [cores]"
    )
    run.add_argument(
        "--variants-dir", default=None, help="also write each variant's result.json here"
    )
    run.add_argument("--out", required=True, help="study.json to write")
    run.add_argument("--quiet", action="store_true", help="no progress bar or table")
    add_setting_flags(run)
    run.set_defaults(func=_cmd_study_run)
