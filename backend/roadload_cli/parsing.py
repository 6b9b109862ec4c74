"""What every ``roadload`` command's parser shares: the one-line error, argument types, the flags.

`roadload_cli.main` (numerical commands) and `roadload_cli.service_commands` (db, admin, serve,
...) both build their parsers from here, so neither imports the other for them. The campaign
setting flags are derived from the core's declaration (`roadload.declared_settings`): a new
setting gets its flag, its default and its help line without an edit here.
"""

from __future__ import annotations

import argparse
import math
from typing import Any, NoReturn

EXIT_USAGE = 2


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit code `EXIT_USAGE`)."""

    def error(self, message: str) -> NoReturn:
        """Print ``prog: error: message`` and exit with `EXIT_USAGE`."""
        # argparse prints the whole usage block; a one-line message is easier to read in logs
        # and scripts, and `--help` still shows the usage.
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def positive_float(text: str) -> float:
    """Parse a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """Parse a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """Parse a whole number >= 1."""
    value = non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def whole_number(text: str) -> int:
    """Parse a whole number of either sign."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def finite_float(text: str) -> float:
    """Parse a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _name_list(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x)


# -- campaign settings ------------------------------------------------------------------------
SETTINGS_GROUP = "campaign settings (METHOD.md names)"


def setting_flag(name: str) -> str:
    """Return the flag of the canonical setting ``name``: the same words with dashes."""
    return "--" + name.replace("_", "-")


def add_setting_flags(
    parser: argparse.ArgumentParser, settings_class: type[Any] | None = None
) -> None:
    """Add one flag per declared campaign setting, its default and unit in the help line.

    Each flag's default is None, so only what was given reaches `settings_from_args` and
    everything else takes the library's default. Types are parsed here, ranges are checked by
    `roadload.CampaignSettings` (its message names the setting).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The command's parser (``roadload campaign run``).
    settings_class : dataclass type, optional
        `roadload.CampaignSettings` (the default) or a dataclass extending it.
    """
    from roadload import declared_settings

    group = parser.add_argument_group(SETTINGS_GROUP)
    for s in declared_settings(settings_class):
        info = s.info
        if s.default is None:
            shown = info.none_means
        elif info.kind == "names":
            shown = ",".join(s.default)
        elif isinstance(s.default, tuple):
            shown = " ".join(map(str, s.default))
        else:
            shown = str(s.default)
        text = info.described()
        kw: dict[str, Any] = {"dest": s.name, "default": None}
        if info.kind == "int":
            low = info.ge if info.ge is not None else info.gt
            kw["type"] = (
                whole_number
                if low is None or low < 0
                else (positive_int if low >= 1 or info.gt == 0 else non_negative_int)
            )
            kw["metavar"] = "N"
        elif info.kind == "float":
            kw["type"], kw["metavar"] = finite_float, "X"
        elif info.kind == "float_pair":
            kw["nargs"], kw["metavar"] = 2, ("LOW", "HIGH")
            kw["type"] = positive_float if info.gt == 0 else finite_float
        elif info.kind == "choice":
            kw["choices"] = info.choices
        else:  # names
            kw["type"], kw["metavar"] = _name_list, "LIST"
            text += f" among {', '.join(info.choices)}, comma-separated"
        # argparse expands "%" in help texts.
        group.add_argument(setting_flag(s.name), help=f"{text} [{shown}]".replace("%", "%%"), **kw)


def settings_from_args(args: argparse.Namespace, settings_class: type[Any] | None = None) -> Any:
    """Return the `roadload.CampaignSettings` of the setting flags given (the rest: defaults).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed by a parser with `add_setting_flags`.
    settings_class : dataclass type, optional
        `roadload.CampaignSettings` (the default) or a dataclass extending it.

    Raises
    ------
    roadload.SettingsError
        When a value is out of its range (a ValueError, printed as one line by ``main``).
    """
    from roadload import CampaignSettings, declared_settings

    declared = declared_settings(settings_class)
    given = {s.name: getattr(args, s.name) for s in declared if getattr(args, s.name) is not None}
    for s in declared:
        if s.info.kind == "float_pair" and s.name in given:
            given[s.name] = tuple(given[s.name])
    return (settings_class or CampaignSettings)(**given)
