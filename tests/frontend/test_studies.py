"""The dashboard's Studies view in headless Chromium against a real API and worker.

A tiny study from the form (N = 2, L = 0.5 km, M = 50, 20 bootstrap replicates, the "Vehicle
±10 %" preset: ten variants and the baseline), followed to its end; its tornado, quantile
curves and table of variants drawn with the API's numbers; one variant opened as a campaign,
which must reproduce that variant's numbers (same seed, settings, dataset version, vehicle).
The presets of the view are also held to the core's (`roadload.PRESETS`), without a browser.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any

from roadload import PRESETS, declared_settings, parse_factor
from roadload_service.frontend import frontend_dir
from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in
from .test_dashboard import _assert_labelled, _drawn_plots

TINY = {
    "Simulated customers N": "2",
    "Profile length L (km)": "0.5",
    "Virtual customers M": "50",
}
ADVANCED = {"Bootstrap replicates": "20"}
REFERENCE = {
    "name": "tiny reference",
    "region": "B",
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "criteria": ["sprung_acceleration", "unsprung_acceleration"],  # the form's default
    "seed": 7,
}
STUDY_TIMEOUT_S = 120.0
CAMPAIGN_TIMEOUT_S = 90.0
# The dashboard's preset titles and the core's preset names, in the view's order.
PRESET_NAMES = {
    "The paper's assumptions": "paper_assumptions",
    "Vehicle ±10 %": "vehicle_10_percent",
}


def _view_source() -> str:
    return (frontend_dir() / "static" / "js" / "views" / "studies.js").read_text("utf-8")


def _view_presets() -> dict[str, list[str]]:
    """The PRESETS of studies.js as ``{title: ["name=levels", ...]}``."""
    block = _view_source().split("const PRESETS = [", 1)[1].split("\n];", 1)[0]
    out: dict[str, list[str]] = {}
    title = None
    for line in block.splitlines():
        head = re.match(r'^\s*"([^"]+)",$', line)
        row = re.match(r'^\s*\["(\w+)", "([^"]+)"\],$', line)
        if head:
            title = head[1]
            out[title] = []
        elif row:
            assert title is not None, line
            out[title].append(f"{row[1]}={row[2]}")
    return out


def test_the_presets_are_the_cores() -> None:
    presets = _view_presets()
    assert list(presets) == list(PRESET_NAMES)
    for title, name in PRESET_NAMES.items():
        # Parsed by the CLI's parser: the levels as typed in the view mean what the core's do.
        assert [parse_factor(t) for t in presets[title]] == [
            parse_factor(t) for t in PRESETS[name]
        ], title


def _wait_for_status(page: Any, server: Server, timeout_s: float) -> str:
    """Wait until the progress panel shows a final status, and return it."""
    status = page.locator("section[aria-label='Progress'] .status")
    deadline = time.monotonic() + timeout_s
    while True:
        text = status.text_content()  # inner_text would be CSS-capitalised
        if text in ("succeeded", "failed", "cancelled"):
            return str(text)
        assert time.monotonic() < deadline, f"no result after {timeout_s} s\n{server.logs()}"
        assert server.worker.running(), server.logs()
        time.sleep(0.1)


def _wait_for_campaign(http: Any, campaign_id: int, server: Server) -> dict[str, Any]:
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT_S
    while True:
        got: dict[str, Any] = http.get(f"/api/v1/campaigns/{campaign_id}").json()
        if got["status"] not in ("queued", "running"):
            assert got["status"] == "succeeded", f"{got}\n{server.logs()}"
            return got
        assert time.monotonic() < deadline, f"campaign {campaign_id} still {got['status']}"
        time.sleep(0.2)


def _number(text: str) -> float:
    """The first number of a table cell (``"0.9123 (0.91 … 0.92)"`` -> 0.9123)."""
    m = re.match(r"\s*([-+]?[\d.]+(?:e[-+]?\d+)?)", text)
    assert m, text
    return float(m[1])


def test_a_study_from_the_form_and_a_variant_as_campaign(session: Session, server: Server) -> None:
    # The reference: a finished campaign of the same β and criteria as the study's baseline.
    with server.admin_client() as http:
        made = http.post("/api/v1/campaigns", json=REFERENCE)
        assert made.status_code == 202, made.text
        reference_id = made.json()["id"]
        _wait_for_campaign(http, reference_id, server)

    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.get_by_role("navigation", name="Main").get_by_role("link", name="Studies").click()
    page.get_by_role("heading", name="Studies").wait_for()
    page.get_by_role("link", name="New study").click()
    page.get_by_role("heading", name="New study").wait_for()
    page.locator("select[name=dataset_version_id] option", has_text="v1").first.wait_for(
        state="attached"
    )
    # The factor select offers every campaign setting but the criteria, in the core's order.
    options = (
        page.get_by_label("Factor 1 setting")
        .locator("option")
        .evaluate_all("(os) => os.map((o) => o.value).filter((v) => v)")
    )
    assert options == [s.name for s in declared_settings() if s.name != "criteria"]

    page.get_by_label("Name", exact=True).fill("tiny vehicle study")
    page.get_by_label("Region", exact=True).select_option(label="A")
    for label, value in TINY.items():
        page.get_by_label(label).fill(value)
    page.get_by_text("Advanced settings").click()
    for label, value in ADVANCED.items():
        page.get_by_label(label).fill(value)
    page.get_by_label("Reference campaign").select_option(str(reference_id))

    # The paper's assumptions include k = 8 roads per situation, too many for L = 0.5 km:
    # the service's message goes under that factor's levels.
    page.get_by_role("button", name="The paper's assumptions").click()
    assert page.locator("select[name=factor_name]").count() == len(PRESETS["paper_assumptions"])
    session.expect_error(422, "/api/v1/studies")
    page.get_by_role("button", name="Start study").click()
    k_row = [t.split("=")[0] for t in PRESETS["paper_assumptions"]].index("roads_per_situation")
    k_levels = page.get_by_label(f"Factor {k_row + 1} levels")
    k_error = page.locator(f"#{k_levels.get_attribute('id')}-err")
    k_error.get_by_text("Roads per situation k").wait_for()
    assert k_levels.get_attribute("aria-invalid") == "true"
    # Removed one by one, the rows renumber: the first is always "Factor 1".
    while page.locator("select[name=factor_name]").count():
        page.get_by_role("button", name="Remove factor 1").click()

    # The preset adds one row per factor (the editor is empty now).
    factors = [
        "sprung_mass_factor",
        "unsprung_mass_factor",
        "suspension_stiffness_factor",
        "suspension_damping_factor",
        "tyre_stiffness_factor",
    ]
    page.get_by_role("button", name="Vehicle ±10 %").click()
    for i, name in enumerate(factors, start=1):
        assert page.get_by_label(f"Factor {i} setting").input_value() == name
        assert page.get_by_label(f"Factor {i} levels").input_value() == "0.9,1.1"
    assert page.locator("select[name=factor_name]").count() == len(factors)
    _assert_labelled(page)
    screenshot(page, "study-form")

    def is_submission(response: Any) -> bool:
        return bool(response.request.method == "POST" and response.url.endswith("/api/v1/studies"))

    with page.expect_response(is_submission, timeout=60_000) as submitted:
        page.get_by_role("button", name="Start study").click()
    answer = submitted.value
    assert answer.status == 202, f"POST /studies: {answer.status} {answer.text()}"
    page.get_by_role("heading", name="Study #").wait_for(timeout=30_000)
    study_id = int(page.url.rsplit("/", 1)[1])
    assert study_id == answer.json()["id"]
    assert _wait_for_status(page, server, STUDY_TIMEOUT_S) == "succeeded", server.logs()

    with server.admin_client() as http:
        study = http.get(f"/api/v1/studies/{study_id}").json()
        doc = http.get(f"/api/v1/studies/{study_id}/results").json()
    assert study["settings"]["simulations_per_situation"] == 2
    assert study["settings"]["bootstrap_replicates"] == 20
    assert [f["name"] for f in study["factors"]] == factors
    variants = study["plan"]["variants"]
    assert len(variants) == 1 + 2 * len(factors)

    # Tornado and quantile curves, drawn: one bar per factor level on the tornado.
    plots = _drawn_plots(page, 2)
    assert all(p["svg"] >= 1 and p["traces"] >= 1 and p["paths"] >= 1 for p in plots), plots
    tornado = page.locator(".plot[data-figure*='/plots/tornado']")
    assert tornado.locator(".cartesianlayer .point").count() == 2 * len(factors)

    # The table: the baseline and every variant, with the API's ratios and elasticities.
    criterion = doc["criteria"][0]
    assert doc["reference"]["name"] == "tiny reference"
    headers = page.locator("#variants thead th").all_inner_texts()
    assert headers[5] == "Life ratio to tiny reference (interval)", headers
    rows = page.locator("#variants tbody tr")
    assert rows.count() == len(variants)
    assert rows.locator("th").all_inner_texts() == [v["label"] for v in variants]
    base_life = doc["baseline"]["life_ratio_to_reference"][criterion]["value"]
    assert math.isclose(
        _number(rows.nth(0).locator("td").nth(4).inner_text()), base_life, rel_tol=5e-4
    )
    for i, row in enumerate(doc["factors"], start=1):
        cells = rows.nth(i).locator("td").all_inner_texts()
        ratio = row["ratio"][criterion]
        # The view writes 4 significant digits: a relative difference of at most 5e-4.
        assert math.isclose(_number(cells[2]), ratio["value"], rel_tol=5e-4), (cells, ratio)
        assert math.isclose(_number(cells[2].split("(", 1)[1]), ratio["low"], rel_tol=5e-4), (
            cells,
            ratio,
        )
        life = row["life_ratio_to_reference"][criterion]
        assert math.isclose(_number(cells[4]), life["value"], rel_tol=5e-4), (cells, life)
        elasticity = row["elasticity"][criterion]
        if elasticity is None:
            assert cells[3] == "–", cells
        else:
            # 3 significant digits; an elasticity near 0 is written to an absolute 1e-3 or so.
            assert math.isclose(_number(cells[3]), elasticity, rel_tol=5e-3, abs_tol=1e-3), (
                cells,
                elasticity,
            )
    screenshot(page, "study")

    # A variant as a campaign: the study's seed, dataset version and the variant's settings.
    index = len(variants) - 1  # tyre_stiffness_factor=1.1
    label = variants[index]["label"]
    assert label == "tyre_stiffness_factor=1.1"
    button = page.get_by_role("button", name=f"Open {label} as campaign")
    assert "same seed gives the same numbers" in (button.get_attribute("title") or "")
    button.click()
    page.get_by_role("heading", name="Campaign #").wait_for(timeout=30_000)
    campaign_id = int(page.url.rsplit("/", 1)[1])
    with server.admin_client() as http:
        campaign = _wait_for_campaign(http, campaign_id, server)
        result = http.get(f"/api/v1/campaigns/{campaign_id}/results").json()
        variant = http.get(f"/api/v1/studies/{study_id}/variants/{index}/results").json()
    assert campaign["seed"] == study["seed"]
    assert campaign["dataset_version_id"] == study["dataset_version_id"]
    assert campaign["settings"] == variants[index]["settings"]
    # The same numbers: the customers' draws depend on the seed and their index only, so
    # the chunking cannot change them; 1e-12 leaves room for the order of a float sum only.
    for crit in doc["criteria"]:
        for q, value in variant["quantiles"][crit].items():
            assert math.isclose(result["quantiles"][crit][q], value, rel_tol=1e-12), (crit, q)
    # The campaign page draws its plots once it has succeeded.
    _drawn_plots(page, 1)
    session.check()
