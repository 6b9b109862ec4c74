"""The measurement and estimation views in headless Chromium, against a real API and worker.

Item 6 of the dashboard issue and the "new version from accepted estimations" of item 2: an
engineer uploads a synthetic 1 km recording (a known road driven by the core's quarter car,
`tests.service.estimations.synthetic`), sees the channels the server detected, maps them in
the form (a wrong unit is refused with the API's text next to that unit), estimates the road
and follows the progress, reads S0, θ, speed, IRI and the ISO class (equal to the API's), the
PSD plot drawn with traces, downloads the profile and accepts the estimation; a viewer finds no
write control on these pages; an admin turns the accepted estimation into the region's next
dataset version and sees it, with its diff, in the history.

The tests share what they create (module state), so they run in file order; each fails on a
console error or a request leaving 127.0.0.1 (see conftest.py).
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest

from roadload import reference_document
from tests.e2e.conftest import ADMIN_PASSWORD
from tests.service.estimations.synthetic import CHANNEL_MAP, recording

from .conftest import Server, Session, screenshot, sign_in
from .test_dashboard import _assert_labelled, _drawn_plots

ENGINEER = ("road-engineer", "engineer password 123")
VIEWER = ("road-viewer", "viewer password 123")
ESTIMATION_TIMEOUT_S = 60.0
STATE: dict[str, Any] = {}


@pytest.fixture(scope="module")
def setup(server: Server) -> dict[str, Any]:
    """A region of its own (so region A's history stays the dashboard tests'), two users."""
    with server.admin_client() as http:
        dataset = reference_document()["regions"]["A"]
        dataset.pop("virtual_customers", None)
        name = f"Est{uuid.uuid4().hex[:5]}"
        made = http.post(
            "/api/v1/regions", json={"name": name, "dataset": dataset, "reason": "estimation views"}
        )
        assert made.status_code == 201, made.text
        for username, password, role in ((*ENGINEER, "engineer"), (*VIEWER, "viewer")):
            user = http.post(
                "/api/v1/users", json={"username": username, "password": password, "role": role}
            )
            assert user.status_code == 201, user.text
    return {"region": made.json()}


_SUPERSCRIPTS = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")


def _number(text: str) -> float:
    # engineering notation "5.659·10⁻⁵" as the dashboard writes it (ui.js sci/num)
    mantissa, _, exponent = text.replace("−", "-").partition("·10")
    return float(mantissa) * 10.0 ** int(exponent.translate(_SUPERSCRIPTS) or 0)


def _cells(table: Any) -> dict[str, str]:
    """A two-column table: first column → second."""
    return dict(tuple(r.split("\t")) for r in table.locator("tbody tr").all_inner_texts())


def _captioned(page: Any, caption: str) -> Any:
    return page.locator("table", has=page.locator("caption", has_text=caption))


def test_upload_map_estimate_and_accept(session: Session, server: Server, setup: Any) -> None:
    t0 = time.monotonic()
    region = setup["region"]
    page = session.page()
    sign_in(page, *ENGINEER)
    page.goto("/#/measurements")
    rec = recording(41, speed_kmh=54.0, length_m=1000.0)
    page.get_by_label("Recording", exact=True).set_input_files(
        {"name": "road-41.csv", "mimeType": "text/csv", "buffer": rec.content}
    )
    page.get_by_label("Region", exact=True).select_option(label=region["name"])
    page.get_by_label("Road type").select_option("city")
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("heading", name="road-41.csv").wait_for()
    measurement_id = int(page.url.rsplit("/", 1)[1])
    with server.admin_client() as http:
        m = http.get(f"/api/v1/measurements/{measurement_id}").json()
    detected = m["detected"]
    assert m["channel_map"] is None and detected["n_samples"] == 20_000

    # What the readers found, as the API has it: every channel with its units.
    channels = page.locator("section[aria-labelledby=channels-title] tbody tr").all_inner_texts()
    assert channels == [
        f"{c['name']}\t{c['original_unit'] or '(none)'}\t{c['unit'] or '(none)'}\t{c['dimension']}"
        for c in detected["channels"]
    ]
    assert any(c.startswith("travel\tmm\tm\t") for c in channels), channels
    props = _cells(page.locator("main table").first)
    assert props["Samples"] == "20000"
    assert _number(props["Sample rate"].split(" Hz")[0]) == pytest.approx(
        detected["sample_rate_hz"], rel=1e-3
    )
    assert _number(props["Duration"].split(" s")[0]) == pytest.approx(
        detected["duration_s"], rel=1e-4
    )

    # The map: the default names are preselected; the three sensors are chosen by hand.
    assert page.get_by_label("File channel for Time").input_value() == "time_s"
    assert page.get_by_label("File channel for Speed", exact=True).input_value() == "speed_kmh"
    page.get_by_label("File channel for Suspension travel").select_option("travel")
    page.get_by_label("File channel for Sprung acceleration").select_option("acc_body")
    page.get_by_label("File channel for Unsprung acceleration").select_option("acc_wheel")
    _assert_labelled(page)
    # A length unit for an accelerometer: the API refuses it, next to that unit field.
    unit = page.get_by_label("Unit for Sprung acceleration")
    unit.fill("mm")
    session.expect_error(422, f"/api/v1/measurements/{measurement_id}")
    page.get_by_role("button", name="Save channel map").click()
    with server.admin_client() as http:
        wrong = {**CHANNEL_MAP, "sprung_acceleration": {"channel": "acc_body", "unit": "mm"}}
        refused = http.patch(f"/api/v1/measurements/{measurement_id}", json={"channel_map": wrong})
    assert refused.status_code == 422
    detail = refused.json()["detail"]
    assert "sprung_acceleration" in detail
    error_id = unit.get_attribute("aria-describedby")
    # The API names the role by its code; the form by its label (issue 15, the form's words).
    shown = detail.replace("sprung_acceleration", "Sprung acceleration")
    page.locator(f"#{error_id}").get_by_text(shown).wait_for()
    assert "sprung_acceleration" not in page.locator(f"#{error_id}").inner_text()
    assert unit.get_attribute("aria-invalid") == "true"
    # The keyboard user is taken to the field to fix.
    assert page.evaluate("document.activeElement.getAttribute('aria-label')") == (
        "Unit for Sprung acceleration"
    )
    assert (
        page.get_by_label("File channel for Speed", exact=True).get_attribute("aria-invalid")
        != "true"
    )
    screenshot(page, "measurement-channel-map-error")
    unit.fill("")
    page.get_by_role("button", name="Save channel map").click()
    page.get_by_text("Channel map saved.").wait_for()
    assert page.locator(f"#{error_id}").inner_text() == ""
    with server.admin_client() as http:
        m = http.get(f"/api/v1/measurements/{measurement_id}").json()
    assert m["channel_map"] == CHANNEL_MAP
    screenshot(page, "measurement-detail")

    # Estimate, and follow the progress to the end.
    page.get_by_label("Payload").select_option("0%")
    assert not page.get_by_label("RTS smoother after the filter").is_checked()
    page.get_by_role("button", name="Start estimation").click()
    page.get_by_role("heading", name="Estimation #").wait_for()
    estimation_id = int(page.url.rsplit("/", 1)[1])
    status = page.locator("section[aria-label='Progress'] .status")
    seen: list[float] = []
    deadline = time.monotonic() + ESTIMATION_TIMEOUT_S
    while (text := status.text_content()) not in ("succeeded", "failed", "cancelled"):
        value = float(page.locator("progress").get_attribute("value") or 0)
        if not seen or seen[-1] != value:
            seen.append(value)
        assert time.monotonic() < deadline, server.logs()
        time.sleep(0.05)
    assert text == "succeeded", server.logs()
    assert float(page.locator("progress").get_attribute("value") or 0) == 1.0
    assert seen == sorted(seen), seen  # the bar never goes back

    # The numbers the page shows are the API's.
    with server.admin_client() as http:
        est = http.get(f"/api/v1/estimations/{estimation_id}").json()
        csv_text = http.get(f"/api/v1/estimations/{estimation_id}/profile?format=csv").text
    assert est["status"] == "succeeded" and est["measurement_id"] == measurement_id
    stats = _cells(_captioned(page, "Road statistics"))
    assert _number(stats["S0 (m³)"]) == pytest.approx(est["s0_m3"], rel=5e-4)
    assert _number(stats["θ (–)"]) == pytest.approx(est["theta"], rel=5e-4)
    assert _number(stats["Mean speed (km/h)"]) == pytest.approx(est["mean_speed_kmh"], rel=5e-4)
    assert _number(stats["IRI (m/km)"]) == pytest.approx(est["iri_m_per_km"], rel=5e-4)
    assert stats["ISO 8608 class"] == est["iso_class"]
    assert est["mean_speed_kmh"] == pytest.approx(54.0, rel=0.02)  # the recording's speed
    sections = _captioned(page, "Sections of 200 m").locator("tbody tr")
    # Complete 200 m sections of the ~1 km driven (the last may fall short).
    assert sections.count() == len(est["sections"]) >= 4
    for row, section in zip(sections.all_inner_texts(), est["sections"], strict=True):
        assert _number(row.split("\t")[3]) == pytest.approx(section["iri_m_per_km"], rel=5e-4)

    # The PSD: drawn with its traces (class bounds, estimate, fitted line), not an empty div.
    plots = _drawn_plots(page, 2)
    psd = plots[0]
    assert psd["svg"] > 0 and psd["traces"] == psd["declared"] >= 4, plots
    assert psd["paths"] >= 4, plots
    names = page.locator(".plot").first.locator(".legendtext").all_text_contents()
    assert "estimate" in names and any(n.startswith("fitted ISO line") for n in names), names
    # The profile comes as a WebGL trace; the dashboard draws it as SVG (no GPU needed).
    assert plots[1]["declared"] == plots[1]["traces"] == 1 and plots[1]["paths"] == 1, plots
    assert page.get_by_text("WebGL is not supported").count() == 0
    with page.expect_download() as got:
        page.get_by_role("link", name="Profile CSV").click()
    assert got.value.suggested_filename == f"estimation{estimation_id}.csv"
    with open(got.value.path(), encoding="utf-8") as f:
        assert f.read() == csv_text
    with page.expect_download() as got:
        page.get_by_role("link", name="Profile OpenCRG").click()
    assert got.value.suggested_filename == f"estimation{estimation_id}.crg"
    _assert_labelled(page)
    screenshot(page, "estimation-detail")

    # Accept it as evidence of its region's city roads; the button goes, the API agrees. A θ
    # was found: no confirmation is announced (nor asked: an unhandled dialog is dismissed).
    assert page.locator("#accept-weak").count() == 0
    page.get_by_role("button", name="Accept as evidence").click()
    page.get_by_text("Accepted.", exact=True).wait_for()
    assert page.get_by_role("button", name="Accept as evidence").count() == 0
    page.locator("#accept-state").get_by_text(f"region {region['name']}, road type city").wait_for()
    with server.admin_client() as http:
        est = http.get(f"/api/v1/estimations/{estimation_id}").json()
    assert est["accepted"] and est["region_id"] == region["id"] and est["road_type"] == "city"
    STATE.update(measurement=measurement_id, estimation=est)
    session.check()
    print(f"\nupload → map → estimate → accept in the browser: {time.monotonic() - t0:.1f} s")


def test_a_viewer_sees_no_write_controls(session: Session, setup: Any) -> None:
    if "estimation" not in STATE:
        pytest.fail("missing the estimation of test_upload_map_estimate_and_accept")
    viewer = session.page()
    sign_in(viewer, *VIEWER)
    pages = [
        f"#/measurements/{STATE['measurement']}",
        f"#/estimations/{STATE['estimation']['id']}",
        "#/estimations",
        f"#/regions/{setup['region']['id']}",
    ]
    for hash_ in pages:
        viewer.goto(f"/{hash_}")
        viewer.locator("main h1").wait_for()
        if hash_.startswith("#/estimations/"):
            _drawn_plots(viewer, 2)
            viewer.get_by_role("link", name="Profile CSV").wait_for()  # reading is allowed
        if hash_.startswith("#/measurements/"):
            # The map is shown, read-only.
            viewer.get_by_role("cell", name="acc_wheel", exact=True).last.wait_for()
        buttons = set(viewer.locator("main button:not(.modebar *)").all_inner_texts())
        assert buttons <= {"Download PNG", "Show differences"}, (hash_, buttons)
        assert viewer.locator("main form").count() == 0, hash_
        assert viewer.locator("main input, main textarea").count() == 0, hash_
        assert viewer.get_by_text("New version from accepted estimations").count() == 0
        _assert_labelled(viewer)
    viewer.goto(f"/#/estimations/{STATE['estimation']['id']}")
    _drawn_plots(viewer, 2)
    screenshot(viewer, "viewer-estimation")
    session.check()


def _answer(asked: list[str], *, yes: bool) -> Callable[[Any], None]:
    """A dialog handler: note the dialog's words in ``asked``, then OK (yes) or Cancel."""

    def answer(dialog: Any) -> None:
        asked.append(dialog.message)
        if yes:
            dialog.accept()
        else:
            dialog.dismiss()

    return answer


def test_admin_makes_a_version_from_accepted_estimations(
    session: Session, server: Server, setup: Any
) -> None:
    if "estimation" not in STATE:
        pytest.fail("missing the estimation of test_upload_map_estimate_and_accept")
    region, est = setup["region"], STATE["estimation"]
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    # From the accepted estimation's page to its region's.
    page.goto(f"/#/estimations/{est['id']}")
    page.get_by_role("link", name="Make a new version of the region").click()
    page.get_by_role("heading", name=f"Region {region['name']}").wait_for()
    block = page.locator("form", has=page.get_by_role("heading", name="New version from"))
    block.get_by_role("link", name=f"#{est['id']}").wait_for()
    button = block.get_by_role("button", name="New version from accepted estimations")
    button.click()  # no reason yet: refused before the API
    block.get_by_text("Say why the data changed.").wait_for()
    block.get_by_label("Reason for the new version").fill("first measured city road")
    # One drive is below the drives-per-road-type minimum: the server's words on what would be
    # stored are shown in a confirm dialog, and the version is built once confirmed (issue 15).
    asked: list[str] = []

    def confirm(dialog: Any) -> None:
        asked.append(dialog.message)
        dialog.accept()

    # Declined first: nothing is built, the form says so.
    page.once("dialog", _answer(asked, yes=False))
    session.expect_error(409, f"/api/v1/regions/{region['id']}/versions/from-estimations")
    button.click()
    declined_text = page.locator("#from-estimations-error")
    declined_text.get_by_text("Not confirmed: nothing was stored.").wait_for()
    with server.admin_client() as http:
        listing = http.get(f"/api/v1/regions/{region['id']}/versions").json()
    items = listing["items"] if isinstance(listing, dict) else listing
    assert [v["number"] for v in items] == [1], items
    assert asked and "kept from version 1 for city: 1 drive, fewer than 5" in asked[0], asked
    declined = asked.pop()
    page.once("dialog", confirm)
    button.click()
    history = page.locator("#history")
    history.get_by_role("cell", name="first measured city road").wait_for()
    assert history.get_by_role("rowheader", name="v2").is_visible()
    page.locator("#from-estimations-status").get_by_text("Created v2").wait_for()
    assert asked == [declined], asked  # the same words the second time
    # One drive is too few for a standard deviation: the page says which values were kept.
    note = page.locator("#from-estimations-evidence")
    note.get_by_text("city: S0_std, theta_std, speed_std kept from v1 (1 drive;").wait_for()
    with server.admin_client() as http:
        v1 = http.get(f"/api/v1/regions/{region['id']}/versions/1").json()
        v2 = http.get(f"/api/v1/regions/{region['id']}/versions/2").json()
    city = v2["dataset"]["road_types"]["city"]
    # One estimation: its S0, θ and speed are the means; the stds stay version 1's.
    assert city["S0_mean"] == pytest.approx(est["s0_m3"], rel=1e-9)
    assert city["speed_mean"] == pytest.approx(est["mean_speed_kmh"], rel=1e-9)
    for std in ("S0_std", "theta_std", "speed_std"):
        assert city[std] == v1["dataset"]["road_types"]["city"][std], std
    assert str(est["id"]) in v2["source"]
    assert v2["dataset"]["road_types"]["highway"] == v1["dataset"]["road_types"]["highway"]
    # The new version is the one shown, and its diff against v1 is on the page.
    assert page.get_by_label("Dataset version").input_value() == "2"
    shown = page.locator("#road-table tbody tr", has=page.get_by_role("rowheader", name="city"))
    # shown to 4 significant digits (issue 15): within half a unit of the 4th
    assert _number(shown.inner_text().split("\t")[1]) == pytest.approx(
        city["S0_mean"] * 1e6, rel=5e-4
    )
    diff = page.locator("#diff tbody tr")
    diff.first.wait_for()
    changed = {row.split("\t")[0]: row.split("\t")[2] for row in diff.all_inner_texts()}
    # in the table's words and units, rounded as the table is (issue 15)
    s0 = changed["city: S0 mean (10⁻⁶ m³)"]
    assert _number(s0) == pytest.approx(city["S0_mean"] * 1e6, rel=5e-4)
    assert all(k.startswith("city: ") for k in changed), changed
    _assert_labelled(page)
    screenshot(page, "region-from-estimations")
    session.check()


def _wait_final(server: Server, estimation_id: int) -> dict[str, Any]:
    deadline = time.monotonic() + ESTIMATION_TIMEOUT_S
    while True:
        with server.admin_client() as http:
            est: dict[str, Any] = http.get(f"/api/v1/estimations/{estimation_id}").json()
        if est["status"] in ("succeeded", "failed", "cancelled"):
            return est
        assert time.monotonic() < deadline, server.logs()
        time.sleep(0.1)


def test_calibrate_toggle_and_the_calibration_summary(
    session: Session, server: Server, setup: Any
) -> None:
    # Issue 16: the form's toggle (off by default) sends calibrate, and the estimation's page
    # shows what the recording identified and what stayed nominal, as the API has it.
    if "measurement" not in STATE:
        pytest.fail("missing the measurement of test_upload_map_estimate_and_accept")
    page = session.page()
    sign_in(page, *ENGINEER)
    page.goto(f"/#/measurements/{STATE['measurement']}")
    toggle = page.get_by_label("Calibrate the vehicle from the recording")
    assert not toggle.is_checked()
    hint = page.locator(f"#{toggle.get_attribute('aria-describedby')}")
    assert "ks/ms and cs/ms" in hint.inner_text()
    toggle.check()
    page.get_by_role("button", name="Start estimation").click()
    page.get_by_role("heading", name="Estimation #").wait_for()
    estimation_id = int(page.url.rsplit("/", 1)[1])
    est = _wait_final(server, estimation_id)
    assert est["status"] == "succeeded" and est["calibrate"] is True, est
    page.get_by_text("vehicle calibrated from the recording").wait_for()
    table = _captioned(page, "Calibration of the vehicle")
    table.wait_for()
    rows = {
        r.split("\t")[0]: r.split("\t")[1:] for r in table.locator("tbody tr").all_inner_texts()
    }
    params = {p["name"]: p for p in est["calibration"]["parameters"]}
    for label, name in [("ks/ms (1/s²)", "ks_over_ms"), ("cs/ms (1/s)", "cs_over_ms")]:
        nominal, calibrated = rows[label]
        value, error = calibrated.split(" ± ")
        assert params[name]["identified"], params[name]
        assert _number(nominal) == pytest.approx(params[name]["nominal"], rel=5e-4)
        assert _number(value) == pytest.approx(params[name]["value"], rel=5e-4)
        assert _number(error) == pytest.approx(params[name]["standard_error"], rel=5e-2)
    for label, name in [("mt/ms (–)", "mt_over_ms"), ("kt/ms (1/s²)", "kt_over_ms")]:
        assert not params[name]["identified"] and rows[label][1] == "nominal"
    body = est["calibration"]
    zeta = rows["Body damping ratio (–)"]
    assert _number(zeta[0]) == pytest.approx(body["body_nominal"]["body_damping_ratio"], rel=5e-4)
    assert _number(zeta[1]) == pytest.approx(
        body["body_calibrated"]["body_damping_ratio"], rel=5e-4
    )
    # Why the wheel side stayed nominal: the core's reason, word for word.
    notes = page.locator("#calibration-notes li").all_inner_texts()
    reason = params["mt_over_ms"]["source"].removeprefix("left nominal: ")
    assert f"mt/ms (–): stayed nominal: {reason}." in notes, notes
    assert any(n.startswith("ks/ms (1/s²): identified (body equation") for n in notes), notes
    page.locator("#calibration-whiteness").wait_for()
    _assert_labelled(page)
    screenshot(page, "estimation-calibrated")

    # A recording too short to calibrate (29 s): the estimation fails, the page says why.
    short = recording(43, speed_kmh=50.0, length_m=400.0)
    with server.admin_client() as http:
        m = http.post(
            "/api/v1/measurements",
            files={"file": ("short.csv", short.content, "application/octet-stream")},
            data={"metadata": json.dumps({"channel_map": CHANNEL_MAP})},
        )
        assert m.status_code == 201, m.text
        made = http.post(
            "/api/v1/estimations", json={"measurement_id": m.json()["id"], "calibrate": True}
        )
        assert made.status_code == 202, made.text
    failed = _wait_final(server, made.json()["id"])
    assert failed["status"] == "failed" and "too short to calibrate" in failed["error"], failed
    admin = session.page()
    sign_in(admin, "admin", ADMIN_PASSWORD)
    admin.goto(f"/#/estimations/{failed['id']}")
    admin.get_by_text(f"The estimation failed: {failed['error']}").wait_for()
    assert admin.locator("#calibration").count() == 0
    session.check()


@contextmanager
def _signed_in(server: Server, username: str, password: str) -> Iterator[httpx.Client]:
    """An httpx client with ``username``'s bearer token (what that user may do, not an admin)."""
    with server.client() as http:
        got = http.post("/api/v1/auth/token", data={"username": username, "password": password})
        assert got.status_code == 200, got.text
        http.headers["Authorization"] = f"Bearer {got.json()['access_token']}"
        yield http


# A stationary road: θ = 10⁶ generated, so the 200 m sections vary no more than sampling noise.
# With this seed the estimator's bias-corrected θ is infinite, stored as null ("no θ
# modulation"); the uncorrected ML estimate is about 120, far from the switch. Checked below
# against the API rather than assumed, so a change of the estimator fails here loudly.
NO_MODULATION_SEED = 5


def test_accepting_without_theta_modulation_asks_first(
    session: Session, server: Server, setup: Any
) -> None:
    # Issue 15 §6: accepting weak evidence shows what would be stored and waits for a yes; a no
    # stores nothing. A region of its own, so the version tests' region sees none of this
    # (``setup`` for the engineer).
    with server.admin_client() as http:
        dataset = reference_document()["regions"]["A"]
        dataset.pop("virtual_customers", None)
        name = f"Flat{uuid.uuid4().hex[:5]}"
        made = http.post(
            "/api/v1/regions", json={"name": name, "dataset": dataset, "reason": "no θ modulation"}
        )
        assert made.status_code == 201, made.text
        region = made.json()
    flat = recording(NO_MODULATION_SEED, theta=1e6, speed_kmh=54.0, length_m=1000.0)
    meta = {"channel_map": CHANNEL_MAP, "region": name, "road_type": "highway"}
    with _signed_in(server, *ENGINEER) as http:
        m = http.post(
            "/api/v1/measurements",
            files={"file": ("flat-road.csv", flat.content, "application/octet-stream")},
            data={"metadata": json.dumps(meta)},
        )
        assert m.status_code == 201, m.text
        started = http.post("/api/v1/estimations", json={"measurement_id": m.json()["id"]})
        assert started.status_code == 202, started.text
    estimation_id = int(started.json()["id"])
    est = _wait_final(server, estimation_id)
    assert est["status"] == "succeeded", est
    assert est["theta"] is None, f"seed {NO_MODULATION_SEED} now gives θ = {est['theta']}"

    page = session.page()
    sign_in(page, *ENGINEER)
    page.goto(f"/#/estimations/{estimation_id}")
    _captioned(page, "Road statistics").locator("tbody tr").first.wait_for()
    stats = _cells(_captioned(page, "Road statistics"))
    assert stats["θ (–)"] == "no modulation found"
    accept = page.get_by_role("button", name="Accept as evidence")
    page.locator("#accept-weak").get_by_text(
        "No θ modulation was found: you will be asked"
    ).wait_for()
    asked: list[str] = []
    accept_path = f"/api/v1/estimations/{estimation_id}/accept"
    session.expect_error(409, accept_path)

    # "Cancel" in the dialog: nothing stored, and the page says so.
    page.once("dialog", _answer(asked, yes=False))
    accept.click()
    page.get_by_text("Not confirmed: nothing was stored.").wait_for()
    assert accept.is_enabled()
    page.locator("#accept-state").get_by_text("Not accepted as evidence yet.").wait_for()
    with server.admin_client() as http:
        after = http.get(f"/api/v1/estimations/{estimation_id}").json()
        # What the dialog said is the server's own account of what would be stored.
        refused = http.post(accept_path)
    assert after["accepted"] is False and after["region_id"] is None, after
    assert refused.status_code == 409, refused.text
    would_store = refused.json()["would_store"]
    assert len(asked) == 1 and asked[0].startswith(would_store), asked
    assert f"estimation {estimation_id} found no θ modulation (no θ)" in asked[0]
    assert f"a highway drive of region {name!r} whose S0 and speed count" in asked[0]
    assert "whose θ does not" in asked[0] and asked[0].endswith("Store it anyway?")
    screenshot(page, "estimation-accept-declined")

    # "OK": stored once, as said.
    page.once("dialog", _answer(asked, yes=True))
    accept.click()
    page.get_by_text("Accepted.", exact=True).wait_for()
    assert asked[1] == asked[0], asked
    page.locator("#accept-state").get_by_text(f"region {name}, road type highway").wait_for()
    with server.admin_client() as http:
        done = http.get(f"/api/v1/estimations/{estimation_id}").json()
    assert done["accepted"] is True, done
    assert done["region_id"] == region["id"] and done["road_type"] == "highway", done
    assert done["theta"] is None  # stored without a θ, as the dialog said
    session.check()
