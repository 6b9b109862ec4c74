"""Measurement intake in headless Chromium (issue 15 §5 and its acceptance).

An engineer drops a European spreadsheet export — ``;``-separated, decimal commas, the units
only in the column names (``speed_kmh``, ``travel_mm``, ``acc_body [m/s^2]``, ``acc_wheel_g``)
— into the upload form. The form shows the dialect it guessed before anything is sent; the
recording's page says how it was read, lists the channels with the units read from their
names, draws the raw channels, and has the map preselected from names and units, so saving
it takes one click and no typing. A second recording reuses that map with one more click.
"""

from __future__ import annotations

import math
import uuid
from typing import Any

import pytest

from .conftest import Server, Session, screenshot, sign_in
from .test_dashboard import _assert_labelled, _drawn_plots

ENGINEER = (f"intake-{uuid.uuid4().hex[:6]}", "intake password 123")
HEADER = "time_s;speed_kmh;travel_mm;acc_body [m/s^2];acc_wheel_g"
PROPOSED = {
    "speed": "speed_kmh",
    "suspension_travel": "travel_mm",
    "sprung_acceleration": "acc_body [m/s^2]",
    "unsprung_acceleration": "acc_wheel_g",
}


def _export(n: int = 1500) -> bytes:
    """A spreadsheet export: 15 s at 100 Hz, ';' between fields, ',' as decimal mark."""
    lines = [HEADER]
    for k in range(n):
        t = k / 100
        row = [t, 50 + math.sin(t), 35 + 2 * math.sin(7 * t), 0.5 * math.sin(3 * t), 0.02]
        lines.append(";".join(f"{v:.5f}".replace(".", ",") for v in row))
    return ("\r\n".join(lines) + "\r\n").encode()


@pytest.fixture(scope="module")
def engineer(server: Server) -> tuple[str, str]:
    with server.admin_client() as http:
        made = http.post(
            "/api/v1/users",
            json={"username": ENGINEER[0], "password": ENGINEER[1], "role": "engineer"},
        )
        assert made.status_code == 201, made.text
    return ENGINEER


def _preview(page: Any) -> str:
    text: str = page.locator("#dialect-preview").inner_text()
    return text


def _upload(page: Any, name: str) -> int:
    page.goto("/#/measurements")
    page.get_by_label("Recording", exact=True).set_input_files(
        {"name": name, "mimeType": "text/csv", "buffer": _export()}
    )
    # The guess, shown before the upload, preselected in the selectors, and the columns it
    # gives previewed.
    page.locator("#dialect-guess").get_by_text(
        "Read as: semicolon-separated, decimal comma (guessed"
    ).wait_for()
    assert page.get_by_label("CSV delimiter").input_value() == ";"
    assert page.get_by_label("Decimal mark").input_value() == ","
    assert _preview(page) == f"Columns read this way (5): {HEADER.replace(';', ', ')}."
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("heading", name=name).wait_for()
    return int(page.url.rsplit("/", 1)[1])


def test_a_semicolon_decimal_comma_export_is_mapped_without_typing(
    session: Session, server: Server, engineer: tuple[str, str]
) -> None:
    page = session.page()
    sign_in(page, *engineer)
    first = _upload(page, "export-1.csv")
    rows = page.locator("main table").first.locator("tbody tr").all_inner_texts()
    props = dict(tuple(r.split("\t")) for r in rows)
    assert props["CSV reading"] == (
        "delimiter semicolon (guessed from the file), decimal mark comma (guessed from the file)"
    )
    channels = page.locator("section[aria-labelledby=channels-title] tbody tr").all_inner_texts()
    assert channels == [
        "speed_kmh\tkm/h\tm/s\tvelocity",
        "travel_mm\tmm\tm\tlength",
        "acc_body [m/s^2]\tm/s^2\tm/s²\tacceleration",
        "acc_wheel_g\tg\tm/s²\tacceleration",
    ]
    # The raw channels, before mapping: one trace per channel, drawn.
    plots = _drawn_plots(page, 1)
    assert plots[0]["declared"] == 4 and plots[0]["paths"] >= 4, plots
    # The map, preselected from names and units: saved with one click, nothing typed.
    page.locator("#map-origin").get_by_text("Proposed from the channel names and units").wait_for()
    assert page.get_by_label("File channel for Time").input_value() == "time_s"
    for label, channel in (
        ("Speed", "speed_kmh"),
        ("Suspension travel (zs − zt)", "travel_mm"),
        ("Sprung acceleration", "acc_body [m/s^2]"),
        ("Unsprung acceleration", "acc_wheel_g"),
    ):
        assert page.get_by_label(f"File channel for {label}", exact=True).input_value() == channel
    _assert_labelled(page)
    screenshot(page, "measurement-intake-guessed")
    page.get_by_role("button", name="Save channel map").click()
    page.get_by_text("Channel map saved.").wait_for()
    with server.admin_client() as http:
        m = http.get(f"/api/v1/measurements/{first}").json()
    assert m["channel_map"] == {"time": "time_s", **PROPOSED}
    assert m["read_options"]["delimiter"] == ";" and m["read_options"]["decimal"] == ","

    # A second drive of the same logger: reuse the first one's map.
    second = _upload(page, "export-2.csv")
    reuse = page.get_by_label("Reuse the map of")
    assert reuse.input_value() == str(first)
    page.get_by_role("button", name="Reuse map").click()
    page.locator("#map-origin").get_by_text("As saved for this recording.").wait_for()
    with server.admin_client() as http:
        m2 = http.get(f"/api/v1/measurements/{second}").json()
    assert m2["channel_map"] == m["channel_map"]
    session.check()


def _props(page: Any) -> dict[str, str]:
    rows = page.locator("main table").first.locator("tbody tr").all_inner_texts()
    return dict(tuple(r.split("\t")) for r in rows)


def _channels(page: Any) -> list[str]:
    """The detected channels' names, as the recording's page lists them."""
    rows = page.locator("section[aria-labelledby=channels-title] tbody tr").all_inner_texts()
    return [r.split("\t")[0] for r in rows]


def _standing_start(standing: int = 120, moving: int = 600) -> bytes:
    """A ';' export whose first rows are whole numbers: the car stands, then drives off.

    The guess reads only the start of a file (64 lines), where no decimal mark appears, and
    takes the point; the moving part has decimal commas.
    """
    lines = ["time [ms];speed_kmh;travel_mm;acc_body [m/s^2]"]
    lines += [f"{10 * k};0;35;0" for k in range(standing)]
    for k in range(standing, standing + moving):
        t = (k - standing) / 100
        row = [
            f"{10 * k}",
            f"{20 * t:.3f}",
            f"{35 + math.sin(7 * t):.4f}",
            f"{math.sin(3 * t):.4f}",
        ]
        lines.append(";".join(c.replace(".", ",") for c in row))
    return ("\n".join(lines) + "\n").encode()


def test_a_wrong_decimal_guess_is_changed_before_the_file_is_stored(
    session: Session, server: Server, engineer: tuple[str, str]
) -> None:
    page = session.page()
    sign_in(page, *engineer)
    page.goto("/#/measurements")
    page.get_by_label("Recording", exact=True).set_input_files(
        {"name": "standing-start.csv", "mimeType": "text/csv", "buffer": _standing_start()}
    )
    page.locator("#dialect-guess").get_by_text(
        "Read as: semicolon-separated, decimal point (guessed"
    ).wait_for()
    assert page.get_by_label("Decimal mark").input_value() == "."
    # The guess is wrong past the standing start: the server reads the whole file, refuses it
    # and says why beside the decimal mark; nothing is stored.
    with server.admin_client() as http:
        before = http.get("/api/v1/measurements").json()["total"]
    session.expect_error(422, "/api/v1/measurements")
    page.get_by_role("button", name="Upload").click()
    decimal = page.get_by_label("Decimal mark")
    why = page.locator(f"#{decimal.get_attribute('id')}-err")
    why.get_by_text("not a number in").wait_for()
    assert "(decimal mark '.')" in why.inner_text()
    assert decimal.get_attribute("aria-invalid") == "true"
    with server.admin_client() as http:
        assert http.get("/api/v1/measurements").json()["total"] == before
    screenshot(page, "measurement-intake-wrong-guess")
    # Changed to the comma: the same file is read again with it, and stored.
    decimal.select_option(",")
    assert why.inner_text() == ""
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("heading", name="standing-start.csv").wait_for()
    assert _props(page)["CSV reading"] == (
        "delimiter semicolon (as chosen), decimal mark comma (as chosen)"
    )
    assert _props(page)["Time base"] == "channel time [ms]"
    assert _channels(page) == ["speed_kmh", "travel_mm", "acc_body [m/s^2]"]
    measurement_id = int(page.url.rsplit("/", 1)[1])
    with server.admin_client() as http:
        m = http.get(f"/api/v1/measurements/{measurement_id}").json()
    assert m["read_options"]["delimiter"] == ";" and m["read_options"]["decimal"] == ","
    assert m["detected"]["n_samples"] == 720
    # 6 s at 100 Hz after 1.2 s standing: the decimal commas were read as such.
    assert m["detected"]["duration_s"] == pytest.approx(7.19, abs=1e-9)
    session.check()


def _space_separated(n: int = 500) -> bytes:
    """A logger's text export: one space between fields, decimal points."""
    lines = ["time_s speed_kmh travel_mm acc_wheel_g"]
    for k in range(n):
        t = k / 100
        lines.append(
            f"{t:.2f} {50 + math.sin(t):.3f} {35 + math.sin(5 * t):.4f} {0.1 * math.sin(9 * t):.5f}"
        )
    return ("\n".join(lines) + "\n").encode()


def test_a_space_separated_file_is_read_once_the_space_is_chosen(
    session: Session, server: Server, engineer: tuple[str, str]
) -> None:
    page = session.page()
    sign_in(page, *engineer)
    page.goto("/#/measurements")
    page.get_by_label("Recording", exact=True).set_input_files(
        {"name": "logger.csv", "mimeType": "text/csv", "buffer": _space_separated()}
    )
    # No guessed delimiter fits: the form says so, and the preview shows one column.
    page.locator("#dialect-guess").get_by_text("No delimiter fits every line").wait_for()
    assert _preview(page).startswith(
        "Columns read this way (1): time_s speed_kmh travel_mm acc_wheel_g. With a comma delimiter"
    )
    # The space chosen: the preview follows before anything is sent.
    page.get_by_label("CSV delimiter").select_option(label="space")
    page.get_by_label("Decimal mark").select_option(".")
    assert _preview(page) == "Columns read this way (4): time_s, speed_kmh, travel_mm, acc_wheel_g."
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("heading", name="logger.csv").wait_for()
    assert _props(page)["CSV reading"] == (
        "delimiter space (as chosen), decimal mark point (as chosen)"
    )
    assert _channels(page) == ["speed_kmh", "travel_mm", "acc_wheel_g"]
    measurement_id = int(page.url.rsplit("/", 1)[1])
    with server.admin_client() as http:
        m = http.get(f"/api/v1/measurements/{measurement_id}").json()
    assert m["read_options"]["delimiter"] == " " and m["detected"]["n_samples"] == 500
    session.check()
