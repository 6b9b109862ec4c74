"""``roadload schedule``: whole laps of proving-ground events that reproduce a campaign's target."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from pathlib import Path
from typing import Any

from roadload_cli.parsing import CliError


def _slopes(text: str) -> tuple[float, ...]:
    """Parse ``3,6,9``: Basquin slopes > 0 (an empty text: none besides the campaign's β)."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            value = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {part!r}") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"slopes must be positive numbers, got {part!r}")
        out.append(value)
    return tuple(out)


def _weight(text: str) -> tuple[str, float]:
    """Parse ``CRITERION=W`` (W a finite number >= 0)."""
    name, eq, value = text.partition("=")
    if not eq or not name.strip():
        raise argparse.ArgumentTypeError(f"must read CRITERION=WEIGHT, got {text!r}")
    try:
        w = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"weight of {name.strip()}: not a number: {value!r}"
        ) from None
    if not math.isfinite(w) or w < 0:
        raise argparse.ArgumentTypeError(f"weight of {name.strip()}: must be >= 0, got {value!r}")
    return name.strip(), w


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _cmd_schedule(args: argparse.Namespace) -> int:
    from roadload import CampaignResult, parse_event, plan_schedule

    if not args.event:
        raise CliError("give at least one --event NAME=ROAD@SPEED_KMH[,payload=50%][,lap_km=X]")
    out = Path(args.out)
    if not out.parent.exists():
        raise CliError(f"--out {out}: directory {out.parent} does not exist")
    source = Path(args.result)
    if not source.is_file():
        raise CliError(f"--result {source}: no such file")
    events = [parse_event(text) for text in args.event]
    weights = dict(args.weight)
    if len(weights) != len(args.weight):
        raise CliError("--weight: each criterion may be given once")
    result = CampaignResult.load(source)
    schedule = plan_schedule(
        result,
        events,
        quantile=args.quantile,
        target=args.target,
        slopes=args.slopes,
        weights=weights,
        provenance={"result_file": source.name, "result_sha256": _sha256(source)},
    )
    doc = schedule.to_dict()
    out.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    if not args.quiet:
        print(format_schedule(doc))
        print(f"wrote {out}")
    return 0


def format_schedule(doc: dict[str, Any]) -> str:
    """Return a schedule as text: laps and km per event, then achieved / target per slope."""
    criteria = doc["criteria"]
    if doc["target_mode"] == "customer":
        who = doc["target_customer"]
        head = (
            f"target: virtual customer {who['index']} (simulated customer "
            f"{who['simulated_customer']}), at q={doc['quantile']:g} of {who['quantile_of']}"
        )
    else:
        head = f"target: each criterion's own q={doc['quantile']:g} (envelope)"
    width = max(8, *(len(e["name"]) for e in doc["events"]))
    lines = [head, f"{'event':<{width}} {'laps':>8} {'km':>12}"]
    for e in doc["events"]:
        lines.append(
            f"{e['name']:<{width}} {e['repetitions']:>8d} {e['repetitions'] * e['lap_km']:>12.1f}"
        )
    lines.append(
        f"test {doc['test_km']:.1f} km for {doc['mileage_km']:g} km of customer use: "
        f"equivalence ratio {doc['equivalence_ratio']:.3g}"
    )
    columns = [(f"beta={doc['beta']:g}", doc["ratio"])]
    columns += [
        (f"beta={key}", block["ratio"])
        for key, block in doc["slopes"].items()
        if float(key) != doc["beta"]
    ]
    cwidth = max(22, *(len(c) for c in criteria))
    lines.append(
        f"{'achieved / target':<{cwidth}}" + "".join(f" {name:>10}" for name, _ in columns)
    )
    for c in criteria:
        lines.append(f"{c:<{cwidth}}" + "".join(f" {r[c]:>10.4f}" for _, r in columns))
    return "\n".join(lines)


def register(sub: Any) -> None:
    """Add ``schedule`` to the ``roadload`` parser's subparsers."""
    cmd = sub.add_parser(
        "schedule",
        help="proving-ground laps that reproduce a campaign's damage target; write schedule.json",
    )
    cmd.add_argument("--result", required=True, help="result.json of a campaign (with spectra)")
    cmd.add_argument(
        "--quantile",
        type=float,
        default=None,
        help="design quantile of the target, in (0, 1) [the campaign's design_quantile]",
    )
    cmd.add_argument(
        "--target",
        choices=("customer", "envelope"),
        default="customer",
        help="customer: the customer at the quantile of the first criterion, all its "
        "criteria; envelope: each criterion's own quantile [customer]",
    )
    cmd.add_argument(
        "--event",
        action="append",
        default=[],
        metavar="NAME=ROAD@SPEED_KMH[,payload=50%][,lap_km=X]",
        help="an event (repeatable): ROAD a profile .csv/.crg or an ISO 8608 class "
        "CLASS[:length_km[:seed]]; payload 0%%, 50%% or 100%% [50%%]; lap_km the cost of a lap "
        "[the road's length]",
    )
    cmd.add_argument(
        "--slopes",
        type=_slopes,
        default=(3.0, 6.0, 9.0),
        metavar="B1,B2,...",
        help="Basquin slopes matched besides the campaign's beta, from the spectra [3,6,9]",
    )
    cmd.add_argument(
        "--weight",
        type=_weight,
        action="append",
        default=[],
        metavar="CRITERION=W",
        help="weight of a criterion's log errors (repeatable) [1 each]",
    )
    cmd.add_argument("--out", required=True, help="schedule.json to write")
    cmd.add_argument("--quiet", action="store_true", help="no table")
    cmd.set_defaults(func=_cmd_schedule)
