"""Reports printed to PDF in Chromium and read back page by page (issue 15, item 3).

A campaign, a comparison, a study and a proving-ground schedule are run on the test server;
each report is loaded into a watched page (no request may leave it: the file is
self-contained), saved as a screenshot, printed to A4 with ``page.pdf()`` and checked from
the PDF itself with poppler's tools:

- page count: at least one page per section (each starts a page) and at least the report's
  printed height over the page height;
- every figure and table whole on one page: its first text (a figure's plot title, a table's
  title) and its last text (the caption, the last row's first cell) are on the same page, read
  with ``pdftotext -raw`` in document order; and in the print layout no block is taller than
  a page, so ``break-inside: avoid`` can keep it whole;
- every page rendered to PNG (``pdftoppm``), saved beside the other screenshots, and not blank.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.conftest import ADMIN_PASSWORD
from tests.frontend.conftest import SCREENSHOTS, Server, Session, screenshot, sign_in

MM_PX = 96 / 25.4
"""CSS pixels per millimetre: Chromium prints at 96 px per inch."""
PRINT_WIDTH_PX = (210 - 2 * 15) * MM_PX
"""Text width of the report's A4 page (its @page margins are 15 mm)."""
PAGE_HEIGHT_PX = (297 - 2 * 15) * MM_PX
"""Text height of the report's A4 page."""
TIMEOUT_S = 120.0

SMALL: dict[str, Any] = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "seed": 7,
}

BLOCKS_JS = """() => Array.from(document.querySelectorAll('figure, .block')).map((el) => {
  const box = el.getBoundingClientRect();
  const section = el.closest('section').id;
  if (el.tagName === 'FIGURE') {
    return {id: el.id, section, height: box.height, width: el.scrollWidth,
            start: el.querySelector('svg title').textContent,
            end: el.querySelector('figcaption').textContent};
  }
  const rows = el.querySelectorAll('tbody tr');
  return {id: el.id, section, height: box.height, width: el.scrollWidth,
          start: el.querySelector('h3').textContent,
          end: rows[rows.length - 1].cells[0].textContent};
})"""
"""Each figure and table block of the report: its id, section, height, first and last texts."""


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} not found: apt-get install -y poppler-utils (.ci/run installs it)")
    return path


def _wait(http: httpx.Client, path: str, server: Server) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        status = http.get(path).json()["status"]
        if status not in ("queued", "running"):
            assert status == "succeeded", f"{path}: {status}\n{server.brief_logs()}"
            return
        assert time.monotonic() < deadline, f"{path} still {status}"
        time.sleep(0.3)


def _started(http: httpx.Client, path: str, body: dict[str, Any]) -> int:
    made = http.post(path, json=body)
    assert made.status_code == 202, made.text
    return int(made.json()["id"])


SCHEDULE_EVENTS: list[dict[str, Any]] = [
    {"name": "smooth", "road": "B:0.5:3", "speed_kmh": 80.0},
    {"name": "rough", "road": "D:0.5:4", "speed_kmh": 40.0, "payload": "100%", "lap_km": 2.0},
]
"""Two generated ISO 8608 roads (explicit seeds) of a schedule derived from the campaign."""


@pytest.fixture(scope="module")
def reports(server: Server) -> dict[str, tuple[str, str]]:
    """Run two campaigns, compare them, run a study and a schedule; return (URL, HTML) by kind."""
    with server.admin_client() as http:
        a = _started(http, "/api/v1/campaigns", {"region": "A", "name": "report A", **SMALL})
        b = _started(http, "/api/v1/campaigns", {"region": "B", "name": "report B", **SMALL})
        study = _started(
            http,
            "/api/v1/studies",
            {
                "region": "A",
                "name": "report study",
                **SMALL,
                "factors": [{"name": "tyre_stiffness_factor", "levels": [1.25]}],
            },
        )
        for path in (
            f"/api/v1/campaigns/{a}",
            f"/api/v1/campaigns/{b}",
            f"/api/v1/studies/{study}",
        ):
            _wait(http, path, server)
        made = http.post(
            "/api/v1/comparisons",
            json={
                "campaign_ids": [a, b],
                "reference_campaign_id": a,
                "design_quantile": 0.99,
                "criterion": "sprung_acceleration",
            },
        )
        assert made.status_code == 201, made.text
        schedule = _started(
            http, "/api/v1/schedules", {"campaign_id": a, "events": SCHEDULE_EVENTS}
        )
        _wait(http, f"/api/v1/schedules/{schedule}", server)
        out = {}
        for kind, url in (
            ("campaign", f"/api/v1/campaigns/{a}/report.html"),
            ("comparison", f"/api/v1/comparisons/{made.json()['id']}/report.html"),
            ("study", f"/api/v1/studies/{study}/report.html"),
            ("schedule", f"/api/v1/schedules/{schedule}/report.html"),
        ):
            got = http.get(url)
            assert got.status_code == 200, got.text
            out[kind] = (url, got.text)
        return out


def _squash(text: str) -> str:
    """Drop all whitespace: wrapped lines and cell padding do not change what is compared."""
    return re.sub(r"\s+", "", text)


def _page_texts(pdf: Path, pages: int) -> list[str]:
    pdftotext = _tool("pdftotext")
    return [
        _squash(
            subprocess.run(
                [pdftotext, "-raw", "-f", str(n), "-l", str(n), str(pdf), "-"],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
        )
        for n in range(1, pages + 1)
    ]


def _page_count(pdf: Path) -> int:
    info = subprocess.run(
        [_tool("pdfinfo"), str(pdf)], check=True, capture_output=True, text=True
    ).stdout
    match = re.search(r"^Pages:\s+(\d+)", info, re.MULTILINE)
    assert match, info
    return int(match.group(1))


def _blank(pgm: Path) -> bool:
    """Whether a binary PGM (``P5``, 8 bit) has no dark pixel (nothing printed)."""
    data = pgm.read_bytes()
    fields = data.split(maxsplit=4)  # magic, width, height, maxval, pixels
    assert fields[0] == b"P5" and fields[3] == b"255", data[:20]
    width, height = int(fields[1]), int(fields[2])
    pixels = data[len(data) - width * height :]
    return min(pixels) > 128


@pytest.mark.parametrize("kind", ["campaign", "comparison", "study", "schedule"])
def test_report_prints_whole_figures_and_tables(
    kind: str, reports: dict[str, tuple[str, str]], session: Session, tmp_path: Path
) -> None:
    _, html = reports[kind]
    page = session.page()
    # Loaded as a file would be opened: any request it made (a script, a font, an image of
    # another host or of the server) would be caught by the session's watch.
    page.set_content(html, wait_until="load")
    screenshot(page, f"report-{kind}")

    # The print layout at the page's text width: no block may be taller or wider than a page.
    page.emulate_media(media="print")
    page.set_viewport_size({"width": math.floor(PRINT_WIDTH_PX), "height": 1000})
    blocks = page.evaluate(BLOCKS_JS)
    assert blocks and any(b["id"].startswith("figure-") for b in blocks)
    for block in blocks:
        assert 0 < block["height"] <= PAGE_HEIGHT_PX, block
        # 1 px: the text width is not a whole number of pixels (680.3).
        assert block["width"] <= PRINT_WIDTH_PX + 1, block
    sections = page.locator("section").count()
    printed = float(page.evaluate("() => document.documentElement.scrollHeight"))

    pdf = tmp_path / f"report-{kind}.pdf"
    page.pdf(path=str(pdf), format="A4", prefer_css_page_size=True, print_background=True)
    pages = _page_count(pdf)
    assert pages >= max(sections, math.ceil(printed / PAGE_HEIGHT_PX)), (pages, sections)

    # Document order through the pages: each block starts after the previous one ended, and
    # ends on the page it starts on.
    texts = _page_texts(pdf, pages)
    cursor = (0, 0)
    last_page: dict[str, int] = {}
    for block in blocks:
        start, end = _squash(block["start"]), _squash(block["end"])
        found = next(
            (
                (n, at)
                for n in range(cursor[0], pages)
                if (at := texts[n].find(start, cursor[1] if n == cursor[0] else 0)) >= 0
            ),
            None,
        )
        assert found is not None, f"{block['id']}: {block['start']!r} on no page after the last"
        n, at = found
        ends = texts[n].find(end, at + len(start))
        assert ends >= 0, f"{block['id']} cut: {block['end']!r} not on page {n + 1} with its start"
        if block["section"] not in last_page and last_page:
            # A section's first block opens a page of its own (print stylesheet: break-before).
            assert n > max(last_page.values()), f"{block['id']} shares a page with the last section"
        last_page[block["section"]] = n
        cursor = (n, ends + len(end))

    # Every page as an image: saved for review, and none blank.
    pdftoppm = _tool("pdftoppm")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    for old in SCREENSHOTS.glob(f"report-{kind}-page-*.png"):
        old.unlink()
    subprocess.run(
        [pdftoppm, "-r", "60", "-png", str(pdf), str(SCREENSHOTS / f"report-{kind}-page")],
        check=True,
    )
    assert len(list(SCREENSHOTS.glob(f"report-{kind}-page-*.png"))) == pages
    subprocess.run([pdftoppm, "-r", "20", "-gray", str(pdf), str(tmp_path / "gray")], check=True)
    grays = sorted(tmp_path.glob("gray-*.pgm"))
    assert len(grays) == pages
    assert not [g.name for g in grays if _blank(g)]
    session.check()


def test_the_result_pages_link_their_reports(
    reports: dict[str, tuple[str, str]], session: Session
) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    for kind, route in (("campaign", "campaigns"), ("comparison", "compare"), ("study", "studies")):
        url, _ = reports[kind]
        ident = url.split("/")[-2]
        page.goto(f"/#/{route}/{ident}")
        link = page.get_by_role("link", name="Download report (HTML, prints to PDF)")
        link.wait_for()
        assert link.get_attribute("href") == url
    # The schedule's page: its report and the zip of the report's tables beside it.
    url, _ = reports["schedule"]
    page.goto(f"/#/schedules/{url.split('/')[-2]}")
    for name, href in (
        ("Report (HTML)", url),
        ("Tables (CSV, zip)", url.removesuffix("report.html") + "tables.zip"),
    ):
        link = page.get_by_role("link", name=name, exact=True)
        link.wait_for()
        assert link.get_attribute("href") == href
    session.check()
