"""Reports of campaigns, comparisons and studies: content, self-containment, CSVs, errors."""

from __future__ import annotations

import csv
import io
import re
import zipfile
from collections.abc import Callable
from html import unescape
from html.parser import HTMLParser

import pytest

from roadload import declared_settings
from roadload_service.reports.document import cell_text
from roadload_service.reports.numbers import eng
from roadload_service.reports.svg import figure_svg, text_lines
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, create, results, run_campaign
from tests.service.studies.test_studies import run_study


class _Links(HTMLParser):
    """Collects every attribute that can make a browser fetch something, and the tags seen."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self.tags: set[str] = set()
        self.polylines: dict[str, list[int]] = {}
        self._figure: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        values = dict(attrs)
        for name in ("src", "href", "xlink:href", "action", "poster", "data", "srcset"):
            if values.get(name):
                self.urls.append(str(values[name]))
        if tag == "figure":
            self._figure = values.get("id")
        if tag == "polyline" and self._figure is not None:
            points = str(values.get("points", "")).split()
            self.polylines.setdefault(self._figure, []).append(len(points))

    def handle_endtag(self, tag: str) -> None:
        if tag == "figure":
            self._figure = None


def _get(client: StrictClient, actor: Actor, url: str, media: str, filename: str) -> bytes:
    response = client.get(url, headers=actor.headers)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith(media)
    assert response.headers["content-disposition"] == f'attachment; filename="{filename}"'
    return bytes(response.content)


def _self_contained(html: str) -> _Links:
    """Assert the page fetches nothing (no script, stylesheet link, image or frame); return it."""
    links = _Links()
    links.feed(html)
    assert not links.tags & {"script", "link", "img", "iframe", "object", "embed", "base"}
    # In-page anchors only: nothing with a scheme, nothing protocol-relative, no relative path.
    assert links.urls and all(u.startswith("#") for u in links.urls), links.urls
    assert "http://" not in html and "https://" not in html
    assert "@import" not in html and "url(" not in html.replace("url(#", "")
    return links


def _text(html: str) -> str:
    """The page's text with tags removed and entities decoded (cells, captions, SVG text)."""
    return unescape(re.sub(r"<[^>]+>", " ", html))


def _zip(content: bytes) -> dict[str, list[list[str]]]:
    with zipfile.ZipFile(io.BytesIO(content)) as archive:
        return {
            name: list(csv.reader(io.StringIO(archive.read(name).decode("utf-8"))))
            for name in archive.namelist()
        }


def _row(table: list[list[str]], first: str) -> dict[str, str]:
    header, *rows = table
    matches = [r for r in rows if r[0] == first]
    assert len(matches) == 1, (first, rows)
    return dict(zip(header, matches[0], strict=True))


def test_campaign_report(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline, name="A report")["id"]
    doc = results(client, engineer, cid)
    html = _get(
        client,
        viewer,
        f"{API}/campaigns/{cid}/report.html",
        "text/html",
        f"campaign{cid}_report.html",
    ).decode("utf-8")
    links = _self_contained(html)
    text = _text(html)

    # Every declared setting with its description and the value as run.
    for declared in declared_settings():
        assert declared.name in text
        assert declared.info.help in text, declared.name
    assert re.search(r"seed\s+7\b", text)
    assert "#" + str(cid) + " A report" in text and "A v1" in text
    # The quantile table and the design quantile's interval, as formatted numbers.
    for criterion, row in doc["quantiles"].items():
        for value in row.values():
            assert cell_text(float(value)) in text, (criterion, value)
    for interval in doc["design_quantile_interval"].values():
        for key in ("estimate", "low", "high"):
            assert eng(interval[key]) in text
    # Figures: quantile plot and convergence per criterion, the contributions; every virtual
    # customer is a point of the quantile curve (200 < the plots' thinning threshold).
    criteria = doc["settings"]["criteria"]
    assert html.count("<figure") == 2 * len(criteria) + 1
    for criterion in criteria:
        assert links.polylines[f"figure-quantile_{criterion}"][0] == len(
            doc["customers"][criterion]
        )
    # The print stylesheet: A4 pages, a section per page, figures and tables kept whole.
    assert "@page { size: A4" in html and "break-before: page" in html
    assert ".block, figure, table { break-inside: avoid" in html

    # Fatigue life against the campaign's own design quantile: its q* customer lives the target.
    median_life = (
        doc["quantiles"]["sprung_acceleration"]["0.99"]
        / doc["quantiles"]["sprung_acceleration"]["0.5"]
        * doc["settings"]["mileage_km"]
    )
    assert eng(median_life) in text
    tables = _zip(
        _get(
            client,
            viewer,
            f"{API}/campaigns/{cid}/tables.zip",
            "application/zip",
            f"campaign{cid}_tables.zip",
        )
    )
    assert {
        "summary.csv",
        "quantiles.csv",
        "design_quantile_interval.csv",
        "settings.csv",
        "contributions.csv",
        "vehicle.csv",
        "provenance.csv",
    } <= set(tables)
    quantiles = _row(tables["quantiles.csv"], "sprung_acceleration")
    # CSV numbers are written in full: they read back to the stored float64 exactly.
    assert float(quantiles["D(0.99)"]) == doc["quantiles"]["sprung_acceleration"]["0.99"]
    interval = _row(tables["design_quantile_interval.csv"], "unsprung_acceleration")
    expected = doc["design_quantile_interval"]["unsprung_acceleration"]
    assert float(interval["low"]) == expected["low"] and float(interval["high"]) == expected["high"]
    life = _row(tables["life_table.csv"], "sprung_acceleration")
    # rel 1e-12: a quotient and a product of float64, a few ulps from the exact value.
    assert float(life["M_fl(0.99)"]) == pytest.approx(doc["settings"]["mileage_km"], rel=1e-12)
    assert float(life["M_fl(0.5)"]) == pytest.approx(median_life, rel=1e-12)
    settings = _row(tables["settings.csv"], "simulations_per_situation")
    assert settings["value"] == str(doc["settings"]["simulations_per_situation"])
    assert len(tables["settings.csv"]) == 1 + len(declared_settings())


def test_comparison_report(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    a = run_campaign(client, engineer, run_inline, name="A")["id"]
    # B simulates a population of another size: its setting differs from A's in the report.
    b = run_campaign(client, engineer, run_inline, region="B", name="B", virtual_customers=150)[
        "id"
    ]
    response = client.post(
        f"{API}/comparisons",
        json={
            "campaign_ids": [a, b],
            "reference_campaign_id": a,
            "design_quantile": 0.99,
            "criterion": "sprung_acceleration",
        },
        headers=engineer.headers,
    )
    assert response.status_code == 201, response.text
    comparison = response.json()
    kid = comparison["id"]
    url = f"{API}/comparisons/{kid}/report.html"
    html = _get(client, viewer, url, "text/html", f"comparison{kid}_report.html").decode()
    _self_contained(html)
    text = _text(html)
    tables = {t["campaign_id"]: t for t in comparison["result"]["tables"]}
    for table in tables.values():
        assert table["label"] in text
        for q in ("0.5", "0.99"):
            assert eng(table["life_km"][q]) in text
        for key in ("estimate", "low", "high"):
            assert eng(table["design_ratio"][key]) in text
    assert html.count("<figure") == 2
    assert "Life table" in text and "paired" in text

    got = _zip(
        _get(
            client,
            viewer,
            f"{API}/comparisons/{kid}/tables.zip",
            "application/zip",
            f"comparison{kid}_tables.zip",
        )
    )
    life = _row(got["life_table.csv"], f"#{b} B")
    assert float(life["M_fl(0.99)"]) == tables[b]["life_km"]["0.99"]
    ratios = _row(got["ratios.csv"], f"#{b} B")
    assert float(ratios["damage ratio low"]) == tables[b]["design_ratio"]["low"]
    assert float(ratios["life ratio high"]) == 1 / tables[b]["design_ratio"]["low"]
    # A setting the campaigns share is written once, one that differs per campaign.
    assert _row(got["settings.csv"], "basquin_beta")["value"] == "6.0"
    assert _row(got["settings.csv"], "virtual_customers")["value"] == f"#{a} A: 200; #{b} B: 150"

    # A compared campaign deleted since: the stored tables remain, the figures are gone.
    assert client.delete(f"{API}/campaigns/{b}", headers=engineer.headers).status_code == 204
    html = _get(client, viewer, url, "text/html", f"comparison{kid}_report.html").decode()
    assert "<figure" not in html and "has been deleted" in _text(html)
    assert eng(tables[b]["life_km"]["0.99"]) in _text(html)


def test_study_report(
    client: StrictClient,
    engineer: Actor,
    viewer: Actor,
    run_study_inline: Callable[[int], None],
) -> None:
    study = run_study(client, engineer, run_study_inline, name="tyre and usage")
    sid = study["id"]
    doc = client.get(f"{API}/studies/{sid}/results", headers=viewer.headers).json()
    html = _get(
        client, viewer, f"{API}/studies/{sid}/report.html", "text/html", f"study{sid}_report.html"
    ).decode()
    _self_contained(html)
    text = _text(html)
    assert "tyre and usage" in text and re.search(r"seed\s+7\b", text)
    for factor in doc["factors"]:
        assert factor["label"] in text
        for criterion, ratio in factor["ratio"].items():
            assert eng(ratio["value"]) in text, criterion
    # A tornado and the variants' quantile curves per criterion.
    assert html.count("<figure") == 2 * len(doc["criteria"])
    got = _zip(
        _get(
            client,
            viewer,
            f"{API}/studies/{sid}/tables.zip",
            "application/zip",
            f"study{sid}_tables.zip",
        )
    )
    assert len(got["variants.csv"]) == 1 + len(study["plan"]["variants"])
    effects = _row(got["effects_sprung_acceleration.csv"], "tyre_stiffness_factor=1.25")
    ratio = next(f for f in doc["factors"] if f["name"] == "tyre_stiffness_factor")["ratio"]
    assert float(effects["ratio"]) == ratio["sprung_acceleration"]["value"]


def test_missing_unfinished_and_anonymous(
    client: StrictClient, engineer: Actor, viewer: Actor
) -> None:
    missing = 10**9
    for kind in ("campaigns", "comparisons", "studies"):
        for leaf in ("report.html", "tables.zip"):
            url = f"{API}/{kind}/{missing}/{leaf}"
            assert_problem(client.get(url, headers=viewer.headers), 404, str(missing))
            assert client.get(url).status_code == 401
    queued = create(client, engineer)["id"]  # never run: no result yet
    for leaf in ("report.html", "tables.zip"):
        assert_problem(client.get(f"{API}/campaigns/{queued}/{leaf}", headers=viewer.headers), 409)


# -- the pieces, without a database --------------------------------------------------------------
@pytest.mark.parametrize(
    ("value", "text"),
    [
        (1.33e12, "1.33·10¹²"),
        (2183943856081.7, "2.184·10¹²"),
        (200_000.0, "200\u2009000"),
        (5516.51, "5\u2009517"),
        (0.0123, "0.0123"),
        (1e-5, "1·10⁻⁵"),
        (-3.2e7, "−3.2·10⁷"),
        (999_999.9, "1·10⁶"),  # rounding carries into the next decade
        (0.0, "0"),
    ],
)
def test_engineering_notation(value: float, text: str) -> None:
    assert eng(value) == text


def test_svg_maps_log_axes_and_plotly_markup() -> None:
    figure = {
        "data": [{"type": "scatter", "mode": "lines", "name": "c", "x": [1.0, 100.0], "y": [0, 1]}],
        "layout": {
            "title": {"text": "t"},
            "xaxis": {"type": "log", "title": {"text": "D<br>(m/s²)<sup>6</sup>"}},
            "yaxis": {"range": [0, 1]},
        },
    }
    svg = figure_svg(figure, ident="f")
    (points,) = re.findall(r'<polyline points="([^"]+)"', svg)
    (x0, y0), (x1, y1) = (tuple(map(float, p.split(","))) for p in points.split())
    # The decade ticks 10⁰, 10¹, 10² at even spacing: 1 and 100 sit either side of 10¹.
    ticks = {
        label: float(x)
        for x, label in re.findall(
            r'<text x="([\d.]+)" y="[\d.]+" text-anchor="middle">(10\S*?)<', svg
        )
    }
    assert set(ticks) == {"10⁰", "10¹", "10²"}
    assert ticks["10⁰"] == pytest.approx(x0, abs=0.1) and ticks["10²"] == pytest.approx(x1, abs=0.1)
    # abs 0.1 px: coordinates are written to one decimal.
    assert ticks["10¹"] == pytest.approx((x0 + x1) / 2, abs=0.1)
    assert y0 > y1  # y grows upwards
    assert text_lines("D<br>(m/s²)<sup>6</sup>") == ["D", "(m/s²)⁶"]
    assert "<br>" not in svg and "<sup>" not in svg
