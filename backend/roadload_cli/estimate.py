"""``roadload estimate``: road profile and road-model parameters from a recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from roadload_cli.parsing import positive_float


class _EstimateError(Exception):
    """A user error of this command (printed as one line by `roadload_cli.main`)."""


def _separator(text: str) -> str:
    # "\t" typed on a command line arrives as two characters
    value = {"\\t": "\t", "tab": "\t"}.get(text, text)
    if len(value) != 1:
        raise argparse.ArgumentTypeError(f"must be one character, got {text!r}")
    return value


def _json_file(path: str, what: str) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _EstimateError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise _EstimateError(f"{what} {path}: is a directory") from None
    except json.JSONDecodeError as exc:
        raise _EstimateError(
            f"{what} {path}: not valid JSON ({exc.msg}, line {exc.lineno})"
        ) from None
    except UnicodeDecodeError:
        raise _EstimateError(f"{what} {path}: not a text file") from None


def run(args: argparse.Namespace) -> int:
    """Run ``roadload estimate``; return the exit code (errors raise ValueError)."""
    from roadload import DEFAULT_VEHICLE, ChannelMap, Vehicle, estimate_road, read_measurement

    out = Path(args.out)
    if out.suffix.lower() not in (".csv", ".crg"):
        raise ValueError(f"--out {out}: the file name must end in .csv or .crg")
    channel_map = (
        ChannelMap.parse(_json_file(args.channels, "channel map")) if args.channels else None
    )
    vehicle = (
        Vehicle.from_dict(_json_file(args.vehicle, "vehicle")) if args.vehicle else DEFAULT_VEHICLE
    )
    time_channel = None
    if channel_map is not None and "time" in channel_map.roles:
        time_channel = channel_map.roles["time"].channel
    measurement = read_measurement(
        Path(args.file),
        args.format,
        delimiter=args.delimiter,
        decimal=args.decimal,
        sample_rate=args.sample_rate,
        time_channel=time_channel,
    )
    estimate = estimate_road(
        measurement,
        channel_map,
        vehicle,
        payload=args.payload,
        smoother=args.smoother,
        calibrate=args.calibrate,
    )
    estimate.write_profile(out)
    print(
        f"S0 {estimate.s0_m3:.4g} m^3 (ISO 8608 class {estimate.iso_class}), "
        f"theta {estimate.theta:.3g}, mean speed {estimate.mean_speed_kmh:.1f} km/h, "
        f"IRI {estimate.iri_m_per_km:.3g} m/km"
    )
    if estimate.calibration is not None:
        print(_calibration_summary(estimate.calibration, estimate.innovation_whiteness))
    print(
        f"wrote {out}: {estimate.length_m:g} m, {len(estimate.sections)} sections, channels "
        f"{', '.join(estimate.channels)}, drift: {estimate.drift_treatment}"
    )
    return 0


def _calibration_summary(cal: Any, whiteness: Any) -> str:
    """Return the calibration in a few lines (`RoadEstimate.calibration`, its whiteness)."""
    lines = []
    for p in cal["parameters"]:
        if p["identified"]:
            lines.append(
                f"calibrated {p['name']} {p['value']:.4g} +/- {p['standard_error']:.2g} "
                f"{p['unit']} (nominal {p['nominal']:.4g})"
            )
        else:
            lines.append(f"nominal {p['name']} {p['value']:.4g} {p['unit']}: {p['source']}")
    nom, calb = cal["body_nominal"], cal["body_calibrated"]
    lines.append(
        f"body {nom['body_frequency_hz']:.3f} Hz, damping ratio {nom['body_damping_ratio']:.3f} "
        f"(nominal) -> {calb['body_frequency_hz']:.3f} Hz, "
        f"{calb['body_damping_ratio']:.3f} (calibrated); fit R^2 {cal['fit']['r_squared']:.3f}"
    )
    for label in ("nominal", "calibrated"):
        chans = whiteness.get(label, {}).get("channels", {})
        text = ", ".join(f"{k} {v['rho_rms']:.3f}" for k, v in chans.items())
        lines.append(f"innovation autocorrelation (RMS, lags 1-20), {label}: {text}")
    return "\n".join(lines)


def _run_checked(args: argparse.Namespace) -> int:
    try:
        return run(args)
    except _EstimateError as exc:
        raise ValueError(str(exc)) from None


def register(sub: Any) -> None:
    """Add the ``estimate`` subcommand to the ``roadload`` parser's subparsers."""
    p = sub.add_parser(
        "estimate", help="estimate a road profile, S0, theta and IRI from a recording"
    )
    p.add_argument("file", help="recording: CSV or ASAM MDF4")
    p.add_argument("--format", choices=("csv", "mdf"), default=None, help="[from the content]")
    p.add_argument("--channels", default=None, help="channel map JSON (role -> channel)")
    p.add_argument("--vehicle", default=None, help="vehicle.json [the documented vehicle]")
    p.add_argument("--payload", choices=("0%", "50%", "100%"), default="0%", help="[0%%]")
    p.add_argument(
        "--sample-rate", type=positive_float, default=None, help="Hz, for a CSV without time"
    )
    p.add_argument("--delimiter", type=_separator, default=",", help="CSV delimiter [,]")
    p.add_argument("--decimal", type=_separator, default=".", help="CSV decimal mark [.]")
    p.add_argument("--smoother", action="store_true", help="RTS smoother after the filter")
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="calibrate ks/ms and cs/ms from the recording (needs travel and body acceleration)",
    )
    p.add_argument("--out", required=True, help="profile.csv or profile.crg")
    p.set_defaults(func=_run_checked)
