"""A succeeded campaign's load spectra on its page, in headless Chromium against the real service.

The "Load spectra" section of a tiny campaign: its downloads, and, once opened, per criterion
the 50 / 90 / 99 % customers' exceedance plot and the 99 % customer's range × mean heatmap,
both in the campaign's colour (that of its quantile plot), the heatmap naming the customer the
API's CSV names; a screenshot is saved.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

CAMPAIGN = {
    "name": "tiny spectra",
    "region": "A",
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "seed": 4,
}
CAMPAIGN_TIMEOUT_S = 90.0


def _run(server: Server) -> int:
    with server.admin_client() as http:
        made = http.post("/api/v1/campaigns", json=CAMPAIGN)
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


def _figure(page: Any, suffix: str) -> dict[str, Any]:
    """The traces Plotly drew and the layout of the plot whose figure path ends in ``suffix``."""
    got: dict[str, Any] = page.evaluate(
        """(suffix) => {
            const gd = document.querySelector(`.plot[data-figure$='${suffix}']`);
            return {
                data: gd.data.map((t) => ({
                    type: t.type || 'scatter',
                    name: t.name,
                    colour: (t.line && t.line.color) || (t.marker && t.marker.color) || null,
                    colorscale: t.colorscale || null,
                })),
                title: gd.layout.title && gd.layout.title.text,
                images: gd.querySelectorAll('.cartesianlayer .hm image').length,
                paths: [...gd.querySelectorAll('.cartesianlayer .trace path')]
                    .filter((p) => (p.getAttribute('d') || '').length > 10).length,
            };
        }""",
        suffix,
    )
    return got


def test_a_campaign_page_draws_its_load_spectra(session: Session, server: Server) -> None:
    cid = _run(server)
    with server.admin_client() as http:
        criteria = http.get(f"/api/v1/campaigns/{cid}/summary").json()["settings"]["criteria"]
        first = http.get(
            f"/api/v1/campaigns/{cid}/range-mean.csv", params={"criterion": criteria[0]}
        )
        assert first.status_code == 200, first.text
        customers = {
            cr: int(
                http.get(
                    f"/api/v1/campaigns/{cid}/range-mean.csv", params={"criterion": cr}
                ).headers["x-roadload-customer"]
            )
            for cr in criteria
        }
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto(f"/#/campaigns/{cid}")
    section = page.locator("#spectra")
    section.get_by_role("heading", name="Load spectra").wait_for()
    page.wait_for_function(
        "(n) => document.querySelectorAll('.plot[data-traces]').length >= n",
        arg=1 + 2 * len(criteria),  # the page's own plots: quantile, contributions, convergence
        timeout=30_000,
    )
    # Nothing of the spectra is fetched until the reader opens them.
    assert section.locator(".plot").count() == 0

    # -- the downloads: every criterion's matrix, the quantile customers' spectra
    links = section.get_by_role("group", name="Spectra downloads").get_by_role("link")
    hrefs = [str(a.get_attribute("href")) for a in links.all()]
    assert hrefs[0] == f"/api/v1/campaigns/{cid}/spectra.csv", hrefs
    assert hrefs[1:] == [
        f"/api/v1/campaigns/{cid}/range-mean.csv?criterion={cr}&quantile=0.99" for cr in criteria
    ]
    with page.expect_download() as saved:
        section.get_by_role(
            "link", name=f"Range × mean, 99 % customer, {criteria[0]} (CSV)"
        ).click()
    got = Path(saved.value.path()).read_text()
    assert got == first.text
    assert next(csv.reader(io.StringIO(got))) == [
        "range_low",
        "range_high",
        "mean_low",
        "mean_high",
        "cycles",
    ]

    # -- opened: both plots of every criterion drawn, in the campaign's colour
    section.locator("summary").click()
    page.wait_for_function(
        "(n) => document.querySelectorAll('#spectra .plot[data-traces]').length === n",
        arg=2 * len(criteria),
        timeout=60_000,
    )
    for cr in criteria:
        quantile = _figure(page, f"/plots/quantile?criterion={cr}")
        colour = quantile["data"][0]["colour"]
        assert colour and colour.startswith("#"), quantile

        exceedance = _figure(page, f"/plots/spectra?criterion={cr}")
        names = [t["name"] for t in exceedance["data"]]
        assert len(names) == 3, names
        for name, level in zip(names, ("50 %", "90 %", "99 %"), strict=True):
            assert level in name, names
        assert {t["colour"] for t in exceedance["data"]} == {colour}, exceedance
        assert f"(#{customers[cr]})" in names[2], names  # the very customer of the matrix
        assert exceedance["paths"] >= 3, exceedance  # three curves actually drawn

        heat = _figure(page, f"/plots/range-mean?criterion={cr}&quantile=0.99")
        (trace,) = heat["data"]
        assert trace["type"] == "heatmap", heat
        assert trace["colorscale"][-1][1] == colour, heat
        assert heat["images"] == 1, heat  # the heatmap's cells, drawn
        assert f"99 % customer (#{customers[cr]})" in heat["title"], heat
    screenshot(page, "campaign-spectra")
    session.check()
