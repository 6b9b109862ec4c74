"""Results an engineer can read (issue 15), in headless Chromium against the real service.

Two small campaigns (A and B, started through the API: the form has its own tests) are
compared from the campaign list's selection; the campaign and comparison pages are checked for
the definitions, the notation, the life tables, one colour per campaign in both plots and the
tables (read from the rendered Plotly ``gd.data``), and the help page; screenshots are saved.
"""

from __future__ import annotations

import re
import time
from typing import Any

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

TINY = {
    "simulations_per_situation": 4,
    "profile_length_km": 2,
    "virtual_customers": 200,
    "bootstrap_replicates": 50,
    "seed": 5,
}
RUN_TIMEOUT_S = 120.0

# Plotly's SI suffixes on a tick ("100B", "1T", "2.5G"): what the issue saw, never wanted.
SI_TICK = re.compile(r"^[−-]?\d+(\.\d+)?[kMGTBμmnp]$")
# JavaScript's exponent notation anywhere in the page's text ("1.33e+12").
E_NOTATION = re.compile(r"\d[eE][+−-]\d")


def _run(server: Server, name: str, region: str) -> int:
    """Start a campaign through the API and wait until it succeeded; return its id."""
    with server.admin_client() as http:
        made = http.post("/api/v1/campaigns", json={"region": region, "name": name, **TINY})
        assert made.status_code == 202, made.text
        cid = int(made.json()["id"])
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while time.monotonic() < deadline:
            status = http.get(f"/api/v1/campaigns/{cid}").json()["status"]
            if status == "succeeded":
                return cid
            assert status in ("queued", "running"), (status, server.brief_logs())
            time.sleep(0.5)
    raise AssertionError(f"campaign {name} did not finish\n{server.brief_logs()}")


def _plots_drawn(page: Any, n: int) -> None:
    page.wait_for_function(
        "(n) => document.querySelectorAll('.plot[data-traces]').length >= n", arg=n, timeout=30_000
    )


def _tick_texts(page: Any) -> list[str]:
    texts: list[str] = page.evaluate(
        """() => [...document.querySelectorAll('.plot .xtick text, .plot .ytick text')]
            .map((t) => t.textContent.trim())"""
    )
    return texts


def _trace_colours(page: Any, suffix: str) -> dict[str, str]:
    """Name → colour of every named curve of the plot whose figure path ends in ``suffix``.

    Read from the graph div's ``data`` (what Plotly drew), the line's colour or the marker's.
    """
    colours: dict[str, str] = page.evaluate(
        """(suffix) => {
            const gd = document.querySelector(`.plot[data-figure$='${suffix}']`);
            const out = {};
            for (const t of gd.data) {
                const c = (t.line && t.line.color) || (t.marker && t.marker.color);
                if (t.legendgroup && t.name === t.legendgroup) out[t.name] = c;
            }
            return out;
        }""",
        suffix,
    )
    return colours


def test_campaign_and_comparison_pages_explain_their_numbers(
    session: Session, server: Server
) -> None:
    a = _run(server, "A-explained", "A")
    b = _run(server, "B-explained", "B")
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)

    # -- the campaign page: definition, units, notation, life against its own and A's target
    page.goto(f"/#/campaigns/{b}")
    _plots_drawn(page, 5)
    main = page.locator("main")
    text = main.inner_text()
    assert "Pseudo-damage" in text and "Σ n·Δ^β" in text and "(m/s²)^6" in text, text[:2000]
    assert not E_NOTATION.search(text), E_NOTATION.search(text)
    ticks = _tick_texts(page)
    assert ticks and not [t for t in ticks if SI_TICK.match(t)], ticks
    life = page.locator("#life")
    life.locator("tbody tr").first.wait_for()
    own_row = life.locator("tbody tr").first.locator("td").all_inner_texts()
    # Against its own D(0.99), the 99 % customer lives the target mileage.
    assert own_row[-1] == "200,000", own_row
    life.get_by_label("Reference (sets the target)").select_option(str(a))
    life.locator("tbody tr").nth(1).wait_for()
    with server.admin_client() as http:
        want = http.get(f"/api/v1/campaigns/{b}/life", params={"reference_campaign_id": a}).json()
    ref_row = life.locator("tbody tr").nth(1).locator("td").all_inner_texts()
    assert ref_row == [f"{round(want['reference']['life_km'][k]):,}" for k in want["quantiles"]]
    assert "of the reference's life" in life.inner_text()
    # Settings by their form labels (the canonical name beside them, smaller).
    page.get_by_text("Settings and vehicle").click()
    page.get_by_role("rowheader", name="Simulated customers N simulations_per_situation").wait_for()
    assert "Most damaging simulated profiles" in main.inner_text()
    screenshot(page, "campaign-explained")

    # -- the list: columns, filter, select two, compare
    page.goto("/#/campaigns")
    page.locator("#campaign-list thead th").first.wait_for()
    heading = page.locator("#campaign-list thead th").all_inner_texts()
    for column in ("Region (dataset)", "N", "L (km)", "D(q*) first criterion", "Status", "Owner"):
        assert column in heading, heading
    page.get_by_role("searchbox", name="Filter").fill("explained")
    page.wait_for_function(
        "() => document.querySelectorAll('#campaign-list tbody tr').length === 2"
    )
    screenshot(page, "campaign-list")
    page.get_by_label(f"Select #{a} A-explained").check()
    page.get_by_label(f"Select #{b} B-explained").check()
    page.get_by_role("button", name="Compare selected").click()
    form = page.get_by_role("form", name="New comparison")
    assert form.locator(f"#pick-{a}").is_checked() and form.locator(f"#pick-{b}").is_checked()
    form.get_by_label("Reference (sets the target)").select_option(str(a))
    form.get_by_role("button", name="Compare").click()
    page.get_by_role("heading", name="Comparison #").wait_for()
    comparison_id = int(page.url.rsplit("/", 1)[1])
    _plots_drawn(page, 2)

    # -- one colour per campaign: both plots and the table's swatches agree
    quantile = _trace_colours(page, "/plots/quantile")
    lives = _trace_colours(page, "/plots/life")
    assert set(quantile) == set(lives) == {f"#{a} A-explained", f"#{b} B-explained"}, lives
    assert quantile == lives
    assert len(set(quantile.values())) == 2
    swatches = page.evaluate(
        """() => Object.fromEntries([...document.querySelector('table')
            .querySelectorAll('tbody tr')].map((tr) =>
                [tr.querySelector('th').innerText.trim(),
                 tr.querySelector('.swatch').dataset.colour]))"""
    )
    assert swatches == quantile, (swatches, quantile)
    # Every marker of the life plot is named in the legend (no anonymous colours).
    unnamed = page.evaluate(
        """() => document.querySelector(".plot[data-figure$='/plots/life']").data
            .filter((t) => t.showlegend === false).map((t) => t.name)"""
    )
    assert unnamed == [], unnamed

    # -- the life ratio with its paired interval, as the API stored it
    with server.admin_client() as http:
        result = http.get(f"/api/v1/comparisons/{comparison_id}").json()["result"]
    rows = page.locator("table").first.locator("tbody tr")
    row_b = rows.filter(has_text="B-explained").locator("td")
    assert rows.filter(has_text="A-explained").locator("td").last.inner_text() == "1 (reference)"
    ratio_cell = row_b.last.inner_text()
    ratio = next(t for t in result["tables"] if t["campaign_id"] == b)["life_ratio"]
    assert ratio_cell.startswith(f"{_sig3(100 * ratio['estimate'])} %"), ratio_cell
    assert "paired" in ratio_cell  # same seed and sizes: common random numbers
    assert not E_NOTATION.search(page.locator("main").inner_text())
    ticks = _tick_texts(page)
    assert ticks and not [t for t in ticks if SI_TICK.match(t)], ticks
    # The legend lies below the axis title (it covers nothing of the plot).
    overlap = page.evaluate(
        """() => [...document.querySelectorAll('.plot')].map((gd) => {
            const legend = gd.querySelector('.legend');
            const title = gd.querySelector('.xtitle');
            if (!legend || !title) return null;
            return legend.getBoundingClientRect().top - title.getBoundingClientRect().bottom;
        })"""
    )
    assert all(gap is not None and gap >= 0 for gap in overlap), overlap
    screenshot(page, "comparison-explained")

    # -- the names on the comparisons list, and the help page from a result
    page.goto("/#/compare")
    page.get_by_role("link", name=f"#{comparison_id}", exact=True).wait_for()
    assert "B-explained" in page.locator("main table").last.inner_text()
    page.goto(f"/#/compare/{comparison_id}")
    page.get_by_role("link", name="How these numbers are made").first.click()
    page.get_by_role("heading", name="How roadload computes its results").wait_for()
    assert "Life ratio to the reference" in page.locator("main").inner_text()
    screenshot(page, "help")
    session.check()


def _sig3(x: float) -> str:
    """``x`` to 3 significant digits as the dashboard's ``sci`` writes it between 0.01 and 10⁴."""
    from roadload_service.campaigns.plots import engineering

    return engineering(x)
