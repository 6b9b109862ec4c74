"""The dashboard's schedule view in headless Chromium against a real API and worker.

From a tiny succeeded campaign's page, "Derive a schedule": a bad event's road is refused
beside that event's field; two ISO 8608 events then run on the worker, and the view shows the
laps, km and ratios of the API's schedule.json and draws the load spectra.
"""

from __future__ import annotations

import re
import time
from typing import Any

import pytest

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in
from .test_dashboard import _assert_labelled, _drawn_plots

CAMPAIGN = {
    "name": "tiny schedule source",
    "region": "A",
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "seed": 3,
}
CAMPAIGN_TIMEOUT_S = 90.0
SCHEDULE_TIMEOUT_S = 90.0
SHOWN = 1e-3
"""Relative tolerance of a number as the page prints it: 4 significant digits (ui.js `num`)."""


def _wait_for_campaign(http: Any, campaign_id: int, server: Server) -> None:
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT_S
    while True:
        got = http.get(f"/api/v1/campaigns/{campaign_id}").json()
        if got["status"] not in ("queued", "running"):
            assert got["status"] == "succeeded", f"{got}\n{server.logs()}"
            return
        assert time.monotonic() < deadline, f"campaign {campaign_id} still {got['status']}"
        time.sleep(0.2)


def _wait_for_status(page: Any, server: Server) -> str:
    status = page.locator("section[aria-label='Progress'] .status")
    deadline = time.monotonic() + SCHEDULE_TIMEOUT_S
    while True:
        text = status.text_content()
        if text in ("succeeded", "failed", "cancelled"):
            return str(text)
        assert time.monotonic() < deadline, (
            f"no result after {SCHEDULE_TIMEOUT_S} s\n{server.logs()}"
        )
        assert server.worker.running(), server.logs()
        time.sleep(0.1)


def _rows(page: Any, caption: str) -> list[list[str]]:
    table = page.locator("table", has=page.locator("caption", has_text=caption))
    rows: list[list[str]] = table.locator("tbody tr").evaluate_all(
        "(rs) => rs.map((r) => [...r.children].map((c) => c.textContent.trim()))"
    )
    return rows


def _number(text: str) -> float:
    m = re.match(r"\s*([-+]?[\d.,]+(?:e[-+]?\d+)?)", text)
    assert m, text
    return float(m[1].replace(",", ""))


def test_a_schedule_from_a_campaign_page(session: Session, server: Server) -> None:
    with server.admin_client() as http:
        made = http.post("/api/v1/campaigns", json=CAMPAIGN)
        assert made.status_code == 202, made.text
        campaign_id = made.json()["id"]
        _wait_for_campaign(http, campaign_id, server)

    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto(f"/#/campaigns/{campaign_id}")
    page.get_by_role("link", name="Derive a schedule").click()
    page.get_by_role("heading", name="Derive a schedule from campaign").wait_for()
    assert page.url.endswith(f"#/campaigns/{campaign_id}/schedule")
    _assert_labelled(page)

    # Two events are prefilled; a file path as the second road is refused beside that road.
    page.get_by_label("Event 1 road").fill("B:0.5:3")
    page.get_by_label("Event 2 road").fill("/tmp/track.csv")
    page.get_by_label("Event 2 km per lap").fill("2")
    session.expect_error(422, "/api/v1/schedules")
    page.get_by_role("button", name="Derive schedule").click()
    road2 = page.get_by_label("Event 2 road")
    error = page.locator(f"#{road2.get_attribute('id')}-err")
    error.get_by_text("reads no file").wait_for()
    assert road2.get_attribute("aria-invalid") == "true"
    road1 = page.get_by_label("Event 1 road")
    assert page.locator(f"#{road1.get_attribute('id')}-err").text_content() == ""
    page.get_by_text("Check the events marked above.").wait_for()
    screenshot(page, "schedule-form-error")

    road2.fill("D:0.5:4")
    page.get_by_label("Event 2 payload").select_option("100%")

    def is_submission(response: Any) -> bool:
        return bool(
            response.request.method == "POST" and response.url.endswith("/api/v1/schedules")
        )

    with page.expect_response(is_submission, timeout=60_000) as submitted:
        page.get_by_role("button", name="Derive schedule").click()
    answer = submitted.value
    assert answer.status == 202, f"POST /schedules: {answer.status} {answer.text()}"
    page.get_by_role("heading", name="Schedule #").wait_for(timeout=30_000)
    schedule_id = int(page.url.rsplit("/", 1)[1])
    assert schedule_id == answer.json()["id"]
    assert _wait_for_status(page, server) == "succeeded", server.logs()

    with server.admin_client() as http:
        doc = http.get(f"/api/v1/schedules/{schedule_id}/results").json()
    # The laps table is the document's: laps, km per lap and km of each event.
    page.locator("table caption", has_text="Laps of each event").wait_for()
    laps = _rows(page, "Laps of each event")
    assert [r[0] for r in laps] == ["smooth", "rough"]
    for row, event in zip(laps, doc["events"], strict=True):
        assert int(row[4]) == event["repetitions"]
        assert _number(row[5]) == pytest.approx(event["lap_km"], rel=SHOWN)
        assert _number(row[6]) == pytest.approx(event["repetitions"] * event["lap_km"], rel=SHOWN)
    # One ratio column per slope, the campaign's β first; one row per criterion.
    ratios = _rows(page, "Achieved / target damage")
    assert [r[0] for r in ratios] == doc["criteria"]
    for row, criterion in zip(ratios, doc["criteria"], strict=True):
        assert _number(row[1]) == pytest.approx(doc["ratio"][criterion], rel=SHOWN)
    shown = page.locator("[data-equivalence-ratio]").get_attribute("data-equivalence-ratio")
    assert float(str(shown)) == doc["equivalence_ratio"]
    # The spectra drawn: a target and a schedule line per criterion.
    (plot,) = _drawn_plots(page, 1)
    assert plot["declared"] == 2 * len(doc["criteria"]), plot
    assert plot["traces"] >= 2 * len(doc["criteria"]) and plot["paths"] >= 2, plot
    screenshot(page, "schedule-detail")
