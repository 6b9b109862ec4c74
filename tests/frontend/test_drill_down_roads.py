"""The drill-down of a campaign whose situations are k > 1 roads, in headless Chromium.

With ``roads_per_situation`` k = 2 each row of "Most damaging simulated profiles" has a road
selector: choosing road 1 shows road 1's S0 and θ (result.json's ``draws[..][s][j][1]``) and
points the CSV and OpenCRG downloads at ``road=1``, which download what the API serves for
road 1. A k = 1 campaign's drill-down has no selector and its downloads no ``road`` parameter,
as before the setting existed. A screenshot of the k = 2 page is saved.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

K = 2
# Tiny: N = 2 customers of L = 0.5 km, each situation's two roads 250 m (at least the 200 m
# section the road generator needs).
TINY = {
    "region": "A",
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "seed": 11,
}
CAMPAIGN_TIMEOUT_S = 90.0
ONE_ROAD_HEADERS = [
    "Simulated customer s",
    "Life situation",
    "S0 (10⁻⁶ m³)",
    "θ",
    "Speed (km/h)",
    "Pseudo-damage (per L)",
    "Road",
]


def _run(http: httpx.Client, server: Server, **settings: Any) -> int:
    """Start a tiny campaign with ``settings`` and wait until it has succeeded."""
    made = http.post("/api/v1/campaigns", json=TINY | settings)
    assert made.status_code == 202, made.text
    cid = int(made.json()["id"])
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT_S
    while True:
        status = http.get(f"/api/v1/campaigns/{cid}").json()["status"]
        if status == "succeeded":
            return cid
        assert status in ("queued", "running"), (status, server.brief_logs())
        assert time.monotonic() < deadline, f"campaign {cid} still {status}"
        time.sleep(0.2)


def _shown(x: float) -> str:
    """``x`` as the dashboard's ``num`` writes it inside 10⁻³ … 10⁶: 4 significant digits.

    JavaScript's ``String(Number(x.toPrecision(4)))`` is the shortest decimal of the rounded
    value, as Python's ``repr`` is, less a trailing ``.0``. The two roundings differ only on an
    exact binary tie at the fifth digit, which a drawn S0 or θ does not hit.
    """
    assert 1e-3 <= abs(x) < 1e6, x  # outside it the page writes a power of ten
    text = repr(float(f"{x:.4g}"))
    return text.removesuffix(".0")


def _open_drill_down(page: Any, cid: int, criteria: list[str]) -> Any:
    """Open campaign ``cid``'s page; return its drill-down rows once drawn, plots too."""
    page.goto(f"/#/campaigns/{cid}")
    rows = page.locator("#drilldown tbody tr")
    rows.first.wait_for()
    # The page's own plots (quantile and convergence per criterion, contributions), so that
    # the screenshot shows the page as a reader sees it.
    page.wait_for_function(
        "(n) => document.querySelectorAll('.plot[data-traces]').length >= n",
        arg=1 + 2 * len(criteria),
        timeout=30_000,
    )
    return rows


def test_a_two_road_drill_down_shows_and_downloads_the_chosen_road(
    session: Session, server: Server
) -> None:
    with server.admin_client() as http:
        cid = _run(http, server, roads_per_situation=K)
        doc = http.get(f"/api/v1/campaigns/{cid}/results").json()
        criterion = doc["settings"]["criteria"][0]
        top = http.get(
            f"/api/v1/campaigns/{cid}/simulations", params={"criterion": criterion, "limit": 1}
        ).json()["items"][0]
        s, j = top["s"], top["situation"]
        url = f"/api/v1/campaigns/{cid}/simulations/{s}/situations/{j}"
        served = {r: http.get(f"{url}/road.csv", params={"road": r}) for r in range(K)}
        served_crg = http.get(f"{url}/road.crg", params={"road": 1})
    for response in (*served.values(), served_crg):
        assert response.status_code == 200, response.text
    # The two roads are distinct draws and profiles: showing road 0's would not pass as 1's.
    s0 = [doc["draws"]["S0"][s][j][r] for r in range(K)]
    theta = [doc["draws"]["theta"][s][j][r] for r in range(K)]
    assert _shown(s0[0] * 1e6) != _shown(s0[1] * 1e6) and _shown(theta[0]) != _shown(theta[1])
    assert served[0].text != served[1].text

    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    rows = _open_drill_down(page, cid, doc["settings"]["criteria"])
    drill = page.locator("#drilldown")
    headers = drill.locator("thead th").all_inner_texts()
    assert headers[2] == f"Road (0…{K - 1})", headers
    row = rows.first
    assert row.locator("th").inner_text() == str(s)
    selector = row.get_by_role("combobox")
    assert selector.locator("option").all_inner_texts() == [str(r) for r in range(K)]
    csv_link = row.get_by_role("link", name="CSV")
    crg_link = row.get_by_role("link", name="OpenCRG")

    def cells() -> tuple[str, str]:
        return row.locator(".road-s0").inner_text(), row.locator(".road-theta").inner_text()

    # As the row opens: road 0, and links that name it.
    assert selector.input_value() == "0"
    assert cells() == (_shown(s0[0] * 1e6), _shown(theta[0]))
    assert csv_link.get_attribute("href") == f"{url}/road.csv?road=0"

    selector.select_option("1")
    assert cells() == (_shown(s0[1] * 1e6), _shown(theta[1]))
    assert csv_link.get_attribute("href") == f"{url}/road.csv?road=1"
    assert crg_link.get_attribute("href") == f"{url}/road.crg?road=1"
    with page.expect_download() as csv_download:
        csv_link.click()
    assert "r1" in csv_download.value.suggested_filename, csv_download.value.suggested_filename
    assert Path(csv_download.value.path()).read_text() == served[1].text
    with page.expect_download() as crg_download:
        crg_link.click()
    assert Path(crg_download.value.path()).read_bytes() == served_crg.content
    # Choosing a road in one row leaves the others on theirs.
    if rows.count() > 1:
        assert rows.nth(1).get_by_role("combobox").input_value() == "0"
    drill.scroll_into_view_if_needed()
    screenshot(page, "campaign-drill-down-roads")
    session.check()


def test_a_one_road_drill_down_has_no_road_selector(session: Session, server: Server) -> None:
    with server.admin_client() as http:
        cid = _run(http, server)
        doc = http.get(f"/api/v1/campaigns/{cid}/results").json()
        top = http.get(f"/api/v1/campaigns/{cid}/simulations", params={"limit": 1}).json()
    assert doc["settings"]["roads_per_situation"] == 1
    first = top["items"][0]
    assert "roads" not in first

    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    rows = _open_drill_down(page, cid, doc["settings"]["criteria"])
    drill = page.locator("#drilldown")
    assert drill.locator("thead th").all_inner_texts() == ONE_ROAD_HEADERS
    assert drill.locator("select").count() == 1  # the criterion's only
    assert drill.get_by_role("combobox", name="Criterion").count() == 1
    row = rows.first
    assert row.locator("td").nth(1).inner_text() == _shown(first["s0_m3"] * 1e6)
    assert row.locator("td").nth(2).inner_text() == _shown(first["theta"])
    url = f"/api/v1/campaigns/{cid}/simulations/{first['s']}/situations/{first['situation']}"
    assert row.get_by_role("link", name="CSV").get_attribute("href") == f"{url}/road.csv"
    assert row.get_by_role("link", name="OpenCRG").get_attribute("href") == f"{url}/road.crg"
    assert "roads of L/" not in drill.inner_text()
    session.check()
