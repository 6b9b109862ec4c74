"""The dashboard in headless Chromium against a real API and worker (see conftest.py).

The issue's acceptance, in the order an engineer's morning goes: sign in; run small campaigns
for A and B from the form while the progress bar moves; their plots are drawn with data; a
tyre variant; the comparison with the fatigue-life plot; an admin edits a usage cell, saves a
version and finds it in the history; a viewer sees no write controls; a bad upload shows the
API's own error text. Every test fails on a console error or a request leaving 127.0.0.1.

The tests share the campaigns they create (module state), so they run in file order.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

# Large enough that the bar shows values between 0 and 1: 16 chunks of about 0.3 s on two
# workers take several of the event stream's 0.5 s polls (8 chunks of 5 km could finish
# within one, and the bar jump from 0 to 1).
SMALL = {
    "Simulated customers N": "16",
    "Profile length L (km)": "15",
    "Virtual customers M": "300",
}
ADVANCED = {"Bootstrap replicates": "50", "Chunk size": "1"}
CAMPAIGN_TIMEOUT_S = 90.0
VIEWER = ("morning-viewer", "viewer password 123")
STATE: dict[str, Any] = {}


def _js_exp(x: float) -> str:
    """``x`` as the dashboard's ``sci`` writes it (``5.22·10⁹``), the server's notation."""
    from roadload_service.campaigns.plots import engineering

    return engineering(x)


def _drawn_plots(page: Any, expected: int) -> list[dict[str, int]]:
    """Wait for ``expected`` plots and return, per plot, its SVGs, traces and drawn paths."""
    page.wait_for_function(
        "(n) => document.querySelectorAll('.plot[data-traces]').length >= n",
        arg=expected,
        timeout=30_000,
    )
    return page.evaluate(
        """() => [...document.querySelectorAll('.plot[data-traces]')].map((el) => ({
            svg: el.querySelectorAll('svg.main-svg').length,
            traces: el.querySelectorAll('.cartesianlayer .trace').length,
            paths: [...el.querySelectorAll('.cartesianlayer .trace path')]
                .filter((p) => (p.getAttribute('d') || '').length > 10).length,
            declared: Number(el.dataset.traces),
        }))"""
    )


def _assert_labelled(page: Any) -> None:
    """Every form control on the page has an accessible name (label or aria)."""
    unlabelled = page.evaluate(
        """() => [...document.querySelectorAll('main input, main select, main textarea')]
            .filter((el) => el.type !== 'hidden' && !el.closest('.modebar'))
            .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute('aria-label')
                && !el.getAttribute('aria-labelledby'))
            .map((el) => el.outerHTML.slice(0, 120))"""
    )
    assert not unlabelled, unlabelled


def _run_from_form(session: Session, page: Any, name: str, region: str, server: Server) -> int:
    """Fill the campaign form, start it, and follow the bar to the end; return the id."""
    page.goto("/#/campaigns/new")
    page.get_by_role("heading", name="New campaign").wait_for()
    # The form is complete once its versions are listed (fetched after it is drawn).
    page.locator("select[name=dataset_version_id] option", has_text="v1").first.wait_for(
        state="attached"
    )
    # The paper's settings are the defaults.
    assert page.get_by_label("Simulated customers N").input_value() == "50"
    assert page.get_by_label("Profile length L (km)").input_value() == "20"
    assert page.get_by_label("Target mileage (km)").input_value() == "200000"
    assert page.get_by_label("Design quantile q*").input_value() == "0.99"
    page.get_by_label("Name", exact=True).fill(name)
    page.get_by_label("Region", exact=True).select_option(label=region)
    for label, value in SMALL.items():
        page.get_by_label(label).fill(value)
    page.get_by_text("Advanced settings").click()
    assert page.get_by_label("Speed correlation ρ").input_value() == "0.8"
    assert page.get_by_label("Basquin exponent β").input_value() == "6"
    for label, value in ADVANCED.items():
        page.get_by_label(label).fill(value)
    if name == "A-morning":
        _assert_labelled(page)
        screenshot(page, "campaign-form")

    # Counted in the page, in the capture phase: whether the click reached the form as a
    # submission, and what the browser said meanwhile, tell a lost click from a stuck request.
    page.evaluate(
        """() => {
          window.__submits = 0;
          window.__fetches = [];
          document.addEventListener("submit", () => window.__submits++, true);
          const fetch0 = window.fetch;
          window.fetch = (url, opts) => {
            window.__fetches.push(`${(opts && opts.method) || "GET"} ${url}`);
            return fetch0(url, opts);
          };
        }"""
    )

    def failure(what: str, exc: Exception) -> AssertionError:
        # What the form shows next to its fields and button, what the page did, and what the
        # server did: short, so that a CI report keeps all of it.
        errors = page.locator("main .error").all_inner_texts()
        state = page.evaluate(
            """() => ({
              submits: window.__submits,
              fetches: (window.__fetches || []).slice(-5),
              button: (() => {
                const b = [...document.querySelectorAll("button")].find(
                  (x) => x.textContent === "Start campaign");
                return b ? {disabled: b.disabled, connected: b.isConnected} : null;
              })(),
              active: document.activeElement && document.activeElement.outerHTML.slice(0, 80),
            })"""
        )
        console = [e for _, watch in session.contexts for e in watch.console_errors]
        return AssertionError(
            f"{what}: {type(exc).__name__}: {str(exc).splitlines()[0]}\n"
            f"errors shown: {[e for e in errors if e]}\nurl: {page.url}\n"
            f"page: {state}\nconsole: {console[-5:]}\n"
            f"{server.brief_logs()}"
        )

    def is_submission(response: Any) -> bool:
        return response.request.method == "POST" and response.url.endswith("/api/v1/campaigns")

    try:
        with page.expect_response(is_submission, timeout=60_000) as submitted:
            page.get_by_role("button", name="Start campaign").click()
    except Exception as exc:
        raise failure("no answer to POST /campaigns within 60 s of Start", exc) from None
    answer = submitted.value
    assert answer.status == 202, f"POST /campaigns: {answer.status} {answer.text()}"
    try:
        page.get_by_role("heading", name="Campaign #").wait_for(timeout=30_000)
    except Exception as exc:
        raise failure(f"no campaign page after a 202 ({answer.text()})", exc) from None
    campaign_id = int(page.url.rsplit("/", 1)[1])
    return campaign_id


def _follow(page: Any, server: Server) -> tuple[list[float], list[str]]:
    """Read the progress bar and ETA until the status is final; return what was shown."""
    seen: list[float] = []
    etas: list[str] = []
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT_S
    status = page.locator("section[aria-label='Progress'] .status")
    while True:
        value = float(page.locator("progress").get_attribute("value") or 0)
        if not seen or seen[-1] != value:
            seen.append(value)
        eta = page.locator("section[aria-label='Progress'] .row .muted").last.inner_text()
        if eta and eta not in etas:
            etas.append(eta)
        text = status.text_content()  # inner_text would be CSS-capitalised
        if text in ("succeeded", "failed", "cancelled"):
            assert text == "succeeded", f"campaign ended {text}\n{server.logs()}"
            # The bar and the status are read one after the other: the update that ended
            # the campaign may have come in between, so read the bar once more.
            final = float(page.locator("progress").get_attribute("value") or 0)
            if seen[-1] != final:
                seen.append(final)
            return seen, etas
        assert time.monotonic() < deadline, (
            f"no result after {CAMPAIGN_TIMEOUT_S} s\n{server.logs()}"
        )
        assert server.worker.running(), server.logs()
        time.sleep(0.05)


def test_sign_in_rejects_a_wrong_password_then_signs_in(session: Session) -> None:
    page = session.page()
    page.goto("/")
    page.get_by_role("heading", name="Sign in to roadload").wait_for()
    screenshot(page, "sign-in")
    page.get_by_label("User name").fill("admin")
    session.expect_error(401, "/api/v1/auth/session")
    page.get_by_label("Password").fill("not the password")
    page.get_by_role("button", name="Sign in").click()
    # The API's detail, in words, next to the form.
    page.get_by_text("incorrect username or password").wait_for()
    # By keyboard only: the password field, then Enter submits.
    page.get_by_label("Password").fill(ADMIN_PASSWORD)
    page.get_by_label("Password").press("Enter")
    nav = page.get_by_role("navigation", name="Main")
    nav.wait_for()
    links = nav.get_by_role("link").all_inner_texts()
    assert links == [
        "Campaigns",
        "Compare",
        "Studies",
        "Regions",
        "Vehicles",
        "Measurements",
        "Admin",
        "Help",
    ]
    # The sign-in survives a reload of the tab (cookie + the tab's CSRF token).
    page.reload()
    nav.wait_for()
    # A new tab of the same browser has the cookie but not the first tab's CSRF token: it
    # reads its session's token instead of asking to sign in again.
    tab = page.context.new_page()
    tab.on("console", session.contexts[-1][1].console)
    tab.goto("/#/vehicles")
    tab.get_by_role("navigation", name="Main").wait_for()
    tab.get_by_role("heading", name="Vehicles").wait_for()
    read = "() => sessionStorage.getItem('roadload.csrf')"
    assert tab.evaluate(read) == page.evaluate(read) is not None
    session.check()


# The console errors of the blocked requests are expected here; the watch must record them.
def test_requests_leaving_127_0_0_1_are_blocked_and_recorded(session: Session) -> None:
    page = session.page()
    _, watch = session.contexts[-1]
    probe = "fetch('http://192.0.2.1/x').then(() => 'reached', () => 'blocked')"
    # The dashboard's own Content-Security-Policy stops it before any request is made...
    page.goto("/")
    assert page.evaluate(probe) == "blocked"
    page.wait_for_timeout(300)  # let the console message arrive
    assert watch.outside_requests == []
    assert any("Content Security Policy" in e for e in watch.console_errors), watch
    # ...and on a page without that policy the browser tries, and the route guard aborts it.
    page.goto("/healthz")
    assert page.evaluate(probe) == "blocked"
    page.wait_for_timeout(300)
    assert watch.outside_requests == ["http://192.0.2.1/x"]
    watch.outside_requests.clear()
    watch.console_errors.clear()
    session.check()


def test_campaigns_for_a_and_b_from_the_form(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    for name, region in (("A-morning", "A"), ("B-morning", "B")):
        campaign_id = _run_from_form(session, page, name, region, server)
        seen, etas = _follow(page, server)
        # The bar moved: it showed at least one value strictly between start and end, it
        # never went back, and it ended full.
        assert seen[-1] == 1.0, seen
        assert any(0 < v < 1 for v in seen), seen
        assert seen == sorted(seen), seen
        STATE[region] = campaign_id
        STATE[f"{region} progress"] = seen
        STATE[f"{region} eta"] = etas
        # Quantile plot per criterion, contributions, convergence per criterion.
        plots = _drawn_plots(page, 5)
        assert len(plots) == 5, plots
        for plot in plots:
            assert plot["svg"] >= 1 and plot["declared"] >= 1, plots
            assert plot["traces"] >= 1 and plot["paths"] >= 1, plots
        # The quantile table shows the API's numbers.
        with server.admin_client() as http:
            doc = http.get(f"/api/v1/campaigns/{campaign_id}/results").json()
        q99 = doc["quantiles"]["sprung_acceleration"]["0.99"]
        page.get_by_role("cell", name=_js_exp(q99)).first.wait_for()
    STATE["etas"] = STATE["A eta"] + STATE["B eta"]
    assert any("left" in e for e in STATE["etas"]), STATE["etas"]
    session.check()


def test_results_drill_down_and_downloads(session: Session, server: Server) -> None:
    if "A" not in STATE:
        pytest.fail("missing the campaigns of test_campaigns_for_a_and_b_from_the_form")
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto(f"/#/campaigns/{STATE['A']}")
    _drawn_plots(page, 5)
    drill = page.locator("#drilldown")
    rows = drill.locator("tbody tr")
    rows.first.wait_for()
    assert rows.count() == 10
    with server.admin_client() as http:
        top = http.get(f"/api/v1/campaigns/{STATE['A']}/simulations", params={"limit": 1}).json()
    first = top["items"][0]
    assert rows.first.locator("th").inner_text() == str(first["s"])
    assert f"{first['road_type']}, {first['payload']}" in rows.first.inner_text()
    with page.expect_download() as csv_download:
        rows.first.get_by_role("link", name="CSV").click()
    road = open(csv_download.value.path()).read()
    assert road.startswith("distance_m"), road[:80]
    with page.expect_download() as crg_download:
        rows.first.get_by_role("link", name="OpenCRG").click()
    assert "CRG" in open(crg_download.value.path()).read()[:500].upper()
    with page.expect_download() as json_download:
        page.get_by_role("link", name="Result (JSON)").click()
    assert '"quantiles"' in open(json_download.value.path()).read()
    # A PNG of a plot, made by plotly.js in the browser.
    with page.expect_download() as png_download:
        page.get_by_role("button", name="Download PNG").first.click()
    assert png_download.value.suggested_filename.endswith(".png")
    assert open(png_download.value.path(), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    # The virtual customers, a page at a time from /customers (never the whole population),
    # most severe first as the table opens.
    customers = page.locator("#customers")
    customers.locator("tbody tr").first.wait_for()
    url = f"/api/v1/campaigns/{STATE['A']}/customers"
    with server.admin_client() as http:
        top = http.get(url, params={"limit": 1, "order": "severity"}).json()
        next_top = http.get(url, params={"limit": 1, "offset": 20, "order": "severity"}).json()
    first_cell = "() => document.querySelector('#customers tbody tr :is(th, td)').innerText"
    assert page.evaluate(first_cell) == str(top["items"][0]["customer"])
    assert f"of {top['total']}" in customers.inner_text()
    assert top["total"] > 20  # the dashboard's page is 20 customers: there is a next one
    customers.get_by_role("button", name="Next").click()
    expected = str(next_top["items"][0]["customer"])
    page.wait_for_function(f"() => ({first_cell})() === {expected!r}")
    screenshot(page, "campaign-results")
    session.check()


def test_tyre_variant(session: Session, server: Server) -> None:
    if "A" not in STATE:
        pytest.fail("missing the campaigns of test_campaigns_for_a_and_b_from_the_form")
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto(f"/#/campaigns/{STATE['A']}")
    form = page.get_by_role("form", name="Run a variant")
    assert form.get_by_label("Tyre stiffness factor").input_value() == "1.25"
    form.get_by_role("button", name="Run variant").click()
    page.wait_for_url(lambda url: not url.endswith(f"/campaigns/{STATE['A']}"))
    _follow(page, server)
    variant_id = int(page.url.rsplit("/", 1)[1])
    assert page.get_by_role("link", name=f"Variant of #{STATE['A']}.").is_visible()
    assert "kt × 1.25" in page.locator("main p").first.inner_text()
    _drawn_plots(page, 5)
    with server.admin_client() as http:
        got = http.get(f"/api/v1/campaigns/{variant_id}").json()
        parent = http.get(f"/api/v1/campaigns/{STATE['A']}").json()
    assert got["parent_id"] == STATE["A"] and got["seed"] == parent["seed"]
    assert got["vehicle_overrides"] == {"tyre_stiffness_factor": 1.25}
    STATE["A kt"] = variant_id
    session.check()


def test_compare_with_the_life_plot(session: Session, server: Server) -> None:
    if "A kt" not in STATE:
        pytest.fail("missing the campaigns of the earlier tests")
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/compare")
    form = page.get_by_role("form", name="New comparison")
    for key in ("A", "B", "A kt"):
        form.locator(f"#pick-{STATE[key]}").check()
    form.get_by_label("Reference (sets the target)").select_option(str(STATE["A"]))
    form.get_by_label("Criterion").select_option("sprung_acceleration")
    form.get_by_label("Design quantile").fill("0.99")
    form.get_by_role("button", name="Compare").click()
    page.get_by_role("heading", name="Comparison #").wait_for()
    comparison_id = int(page.url.rsplit("/", 1)[1])
    plots = _drawn_plots(page, 2)
    assert all(p["traces"] >= 3 and p["paths"] >= 3 for p in plots), plots
    life = page.locator(".plot[data-figure$='/plots/life']")
    assert "target mileage" in life.inner_text()
    # The life table at 1/10/50/90/99 %, as the API computed it.
    table = page.locator("table").first
    headers = table.locator("thead th").all_inner_texts()
    assert headers[1:6] == ["1 %", "10 %", "50 %", "90 %", "99 %"], headers
    with server.admin_client() as http:
        result = http.get(f"/api/v1/comparisons/{comparison_id}").json()["result"]
    body_rows = table.locator("tbody tr")
    assert body_rows.count() == 3
    for i, t in enumerate(result["tables"]):
        cells = body_rows.nth(i).locator("td").all_inner_texts()
        assert cells[:5] == [f"{round(t['life_km'][q]):,}" for q in result["quantiles"]], cells
    screenshot(page, "compare")
    session.check()


def test_form_shows_the_api_error_next_to_the_field(session: Session) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    session.expect_error(422, "/api/v1/campaigns")
    with session.server.admin_client() as http:
        before = http.get("/api/v1/campaigns").json()["total"]
    page.goto("/#/campaigns/new")
    n = page.get_by_label("Simulated customers N")
    n.fill("0")
    page.get_by_role("button", name="Start campaign").click()
    # The service's own check, under the field it names, which it calls by its label.
    n_error = page.locator(f"#{n.get_attribute('id')}-err")
    n_error.get_by_text("Simulated customers N must be a whole number >= 1").wait_for()
    assert n.get_attribute("aria-invalid") == "true"
    n.fill("8")
    page.get_by_text("Advanced settings").click()
    chunk = page.get_by_label("Chunk size")
    chunk.fill("0")
    page.get_by_role("button", name="Start campaign").click()
    # A schema error (problem+json `errors`), under its field; the earlier one is gone.
    chunk_error = page.locator(f"#{chunk.get_attribute('id')}-err")
    chunk_error.get_by_text("greater than or equal to 1").wait_for()
    assert n_error.inner_text() == ""
    with session.server.admin_client() as http:
        assert http.get("/api/v1/campaigns").json()["total"] == before  # nothing started
    session.check()


def test_cancel_a_running_campaign(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/campaigns/new")
    page.get_by_label("Name", exact=True).fill("to be cancelled")
    page.get_by_label("Simulated customers N").fill("40")
    page.get_by_label("Profile length L (km)").fill("5")
    page.get_by_label("Virtual customers M").fill("300")
    page.get_by_text("Advanced settings").click()
    page.get_by_label("Chunk size").fill("1")
    page.get_by_role("button", name="Start campaign").click()
    page.get_by_role("heading", name="Campaign #").wait_for()
    campaign_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_function(
        "() => Number(document.querySelector('progress').value) > 0", timeout=60_000
    )
    screenshot(page, "campaign-running")
    # Cancelling asks for confirmation (issue 15): accepted here.
    page.once("dialog", lambda dialog: dialog.accept())
    page.get_by_role("button", name="Cancel campaign").click()
    page.wait_for_function(
        "() => document.querySelector(\"section[aria-label='Progress'] .status\")"
        ".textContent === 'cancelled'",
        timeout=60_000,
    )
    assert page.get_by_role("button", name="Cancel campaign").is_hidden()
    with server.admin_client() as http:
        got = http.get(f"/api/v1/campaigns/{campaign_id}").json()
    assert got["status"] == "cancelled" and got["cancel_requested"], got
    assert got["chunks_done"] < got["chunks_total"], got
    session.check()


def test_admin_edits_a_usage_cell_and_saves_a_version(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/regions")
    page.get_by_role("link", name="A", exact=True).click()
    page.get_by_role("heading", name="Region A").wait_for()
    assert page.locator("#usage-total").inner_text() == "100 %"
    page.get_by_role("button", name="Edit tables").click()
    page.get_by_label("usage city payload 0% (%)").fill("21.6")
    # Validation before the API: the total is off, saving is refused.
    page.get_by_text("Usage totals 101 %; it must be 100 %").wait_for()
    save = page.get_by_role("button", name="Save as new version")
    assert save.is_disabled()
    page.get_by_label("usage city payload 50% (%)").fill("20.2")
    assert page.locator("#usage-total").inner_text() == "100 %"
    assert save.is_enabled()
    save.click()
    page.get_by_text("Say why the data changed.").wait_for()  # a reason is required
    page.get_by_label("Reason for the change").fill("city survey re-weighted (morning test)")
    screenshot(page, "region-edit")
    save.click()
    history = page.locator("#history")
    history.get_by_role("cell", name="city survey re-weighted (morning test)").wait_for()
    assert history.get_by_role("rowheader", name="v2").is_visible()
    history.get_by_role("button", name="Show differences").click()
    diff = page.locator("#diff tbody tr")
    diff.first.wait_for()
    assert diff.all_inner_texts() == [
        "Usage city, payload 0% (%)\t20.6\t21.6",  # the table's words (issue 15)
        "Usage city, payload 50% (%)\t21.2\t20.2",
    ]
    with server.admin_client() as http:
        v2 = http.get("/api/v1/regions/1/versions/2").json()
        v1 = http.get("/api/v1/regions/1/versions/1").json()
    assert v2["reason"] == "city survey re-weighted (morning test)"
    assert v2["source"] == v1["source"]
    assert v2["dataset"]["usage_percent"]["city"] == {"0%": 21.6, "50%": 20.2, "100%": 9.8}
    assert v2["dataset"]["road_types"] == v1["dataset"]["road_types"]
    screenshot(page, "region-history")
    # Export the new version and import it back: a third version with the same data.
    with page.expect_download() as exported:
        page.get_by_role("link", name="Export JSON").click()
    page.get_by_label("Export file").set_input_files(exported.value.path())
    page.get_by_label("Reason", exact=True).fill("round trip of v2")
    page.get_by_role("button", name="Import as new version").click()
    history.get_by_role("cell", name="round trip of v2").wait_for()
    history.get_by_label("From").select_option("2")
    history.get_by_label("To").select_option("3")
    history.get_by_role("button", name="Show differences").click()
    page.get_by_text("v2 and v3 hold the same data.").wait_for()
    _assert_labelled(page)
    session.check()


def test_vehicle_duplicate_with_stiffer_tyre(session: Session) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/vehicles")
    page.get_by_role("button", name="Duplicate and modify").first.click()
    page.get_by_label("Name", exact=True).fill("default kt x1.25")
    page.get_by_role("button", name="Tyre stiffness × 1.25").click()
    assert page.get_by_label("Tyre stiffness (N/m)").input_value() == "250000"
    page.get_by_role("button", name="Save vehicle").click()
    row = page.get_by_role("row", name="default kt x1.25")
    row.wait_for()
    assert "250000" in row.inner_text()
    screenshot(page, "vehicles")
    session.check()


def test_admin_pages_and_a_viewer_without_write_controls(session: Session, server: Server) -> None:
    admin = session.page()
    sign_in(admin, "admin", ADMIN_PASSWORD)
    admin.goto("/#/admin")
    admin.get_by_role("heading", name="Audit log").wait_for()
    admin.get_by_label("User name").fill(VIEWER[0])
    admin.get_by_label("Password").fill(VIEWER[1])
    admin.get_by_label("Role", exact=True).select_option("viewer")
    admin.get_by_role("button", name="Create user").click()
    admin.get_by_role("rowheader", name=VIEWER[0]).wait_for()
    # An API key is shown once.
    admin.get_by_label("Key name").fill("nightly export")
    admin.get_by_role("button", name="Issue key").click()
    key = admin.locator("#new-key").inner_text()
    with server.client() as http:
        assert http.get("/api/v1/auth/me", headers={"X-API-Key": key}).status_code == 200
    admin.reload()
    admin.get_by_role("heading", name="API keys").wait_for()
    assert admin.locator("#new-key").count() == 0
    assert admin.get_by_role("cell", name="user.create").count() >= 1  # the audit log
    _assert_labelled(admin)
    screenshot(admin, "admin")

    viewer = session.page()
    sign_in(viewer, *VIEWER)
    links = viewer.get_by_role("navigation", name="Main").get_by_role("link").all_inner_texts()
    assert "Admin" not in links
    # The only buttons a viewer gets read: plot downloads, the version diff and the pages of
    # the virtual-customers table.
    reading = {"Download PNG", "Show differences", "Previous", "Next"}
    pages = ["#/campaigns", "#/compare", "#/regions/1", "#/vehicles", "#/measurements"]
    if "A" in STATE:
        pages += [f"#/campaigns/{STATE['A']}"]
    for hash_ in pages:
        viewer.goto(f"/{hash_}")
        viewer.locator("main h1").wait_for()
        if hash_.startswith("#/campaigns/"):
            _drawn_plots(viewer, 5)
        # Plotly's own mode bar (zoom, pan, reset: reading only) aside.
        buttons = set(viewer.locator("main button:not(.modebar *)").all_inner_texts())
        assert buttons <= reading, (hash_, buttons)
        assert viewer.locator("main input[type=file]").count() == 0, hash_
        assert viewer.locator("main form").count() == 0, hash_
        assert viewer.locator("main td input").count() == 0, hash_
        _assert_labelled(viewer)
    screenshot(viewer, "viewer-campaign")
    viewer.goto("/#/admin")
    viewer.get_by_text("This page is for administrators.").wait_for()
    # The admin promotes the viewer in place; the API has the new role.
    admin.goto("/#/admin")
    admin.get_by_label(f"Role of {VIEWER[0]}").select_option("engineer")
    admin.get_by_text(f"{VIEWER[0]} updated").wait_for(state="attached")
    with server.admin_client() as http:
        users = http.get("/api/v1/users").json()["items"]
    assert {u["username"]: u["role"] for u in users}[VIEWER[0]] == "engineer"
    session.check()


def test_bad_upload_shows_the_api_error_text(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    session.expect_error(422, "/api/v1/measurements")
    page.goto("/#/measurements")
    page.get_by_label("Recording", exact=True).set_input_files(
        {"name": "drive-notes.txt", "mimeType": "text/plain", "buffer": b"not a recording\n"}
    )
    page.get_by_role("button", name="Upload").click()
    with server.admin_client() as http:
        expected = http.post(
            "/api/v1/measurements", files={"file": ("drive-notes.txt", b"not a recording\n")}
        ).json()["detail"]
    assert "unknown extension" in expected
    # The reason stands next to the file field it is about (once), and the line by the button
    # points to it (issue 15: errors beside their fields).
    recording = page.get_by_label("Recording", exact=True)
    page.locator("#upload-error").get_by_text("see the field marked above").wait_for()
    described = (recording.get_attribute("aria-describedby") or "").split()
    beside = page.locator(f"#{next(i for i in described if i.endswith('-err'))}")
    beside.get_by_text(expected, exact=False).wait_for()
    assert expected not in page.locator("#upload-error").inner_text()
    assert recording.get_attribute("aria-invalid") == "true"
    screenshot(page, "measurement-bad-upload")
    page.get_by_label("Recording", exact=True).set_input_files(
        {
            "name": "drive.csv",
            "mimeType": "text/csv",
            "buffer": b"time_s,body_acc\n"
            + b"".join(f"{i / 100},0.0\n".encode() for i in range(2000)),
        }
    )
    page.get_by_label("Road type").select_option("city")
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("heading", name="drive.csv").wait_for()
    assert page.get_by_role("cell", name="city").is_visible()
    page.get_by_role("link", name="All measurements").click()
    page.get_by_role("link", name="drive.csv").first.wait_for()
    screenshot(page, "measurements")
    session.check()


def test_campaign_list(session: Session) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/campaigns")
    page.get_by_role("heading", name="Campaigns").wait_for()
    if "A" in STATE:
        page.get_by_role("link", name=f"#{STATE['A']} A-morning").wait_for()
    screenshot(page, "campaigns")
    # Signing out ends the session: a reload shows the sign-in form again.
    page.get_by_role("button", name="Sign out").click()
    page.get_by_role("heading", name="Sign in to roadload").wait_for()
    page.reload()
    page.get_by_role("heading", name="Sign in to roadload").wait_for()
    assert page.get_by_role("navigation", name="Main").is_hidden()
    # The cookie is gone too, not only the tab's CSRF token.
    session.expect_error(401, "/api/v1/auth/me")
    assert page.evaluate("fetch('/api/v1/auth/me').then((r) => r.status)") == 401
    session.check()
