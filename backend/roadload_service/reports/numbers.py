"""Engineering notation for reports: ``1.33·10¹²``, never ``1.3T`` or ``1.33e+12``."""

from __future__ import annotations

import math

_SUPERSCRIPTS = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")

PLAIN_LOW = 1e-3
"""Smallest magnitude written without a power of ten."""
PLAIN_HIGH = 1e6
"""Magnitudes from here on get a power of ten (200 000 km stays plain, 1.33·10¹² does not)."""

THIN_SPACE = "\u2009"
"""Thousands separator of plain numbers (ISO 80000: a space, not a comma)."""


def power_of_ten(exponent: int) -> str:
    """Return ``10`` with ``exponent`` as superscript digits, e.g. ``10¹²``, ``10⁻³``."""
    return "10" + str(exponent).translate(_SUPERSCRIPTS)


def eng(value: float, digits: int = 4) -> str:
    """Return ``value`` rounded to ``digits`` significant digits in engineering notation.

    Parameters
    ----------
    value : float
        Any number, in its own unit (the caller writes the unit).
    digits : int
        Significant digits kept, ≥ 1.

    Returns
    -------
    str
        Plain below 10⁶ and from 10⁻³ on (thin-space thousands: ``200 000``), else
        ``m·10ᵉ`` with trailing zeros of m dropped (``2·10⁶``, ``1.33·10¹²``); ``0``, ``∞``,
        ``−∞`` and ``NaN`` as such.
    """
    x = float(value)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "∞" if x > 0 else "−∞"
    if x == 0:
        return "0"
    sign = "−" if x < 0 else ""
    magnitude = abs(x)
    exponent = math.floor(math.log10(magnitude))
    mantissa = round(magnitude / 10.0**exponent, digits - 1)
    if mantissa >= 10:  # rounding carried into the next decade (9.9996 → 10.00)
        mantissa /= 10
        exponent += 1
    if PLAIN_LOW <= magnitude < PLAIN_HIGH and exponent < 6:
        decimals = max(0, digits - 1 - exponent)
        plain = f"{mantissa * 10.0**exponent:,.{decimals}f}"
        if "." in plain:
            plain = plain.rstrip("0").rstrip(".")
        return sign + plain.replace(",", THIN_SPACE)
    text = f"{mantissa:.{digits - 1}f}".rstrip("0").rstrip(".")
    return f"{sign}{text}·{power_of_ten(exponent)}"
