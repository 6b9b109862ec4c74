"""The dashboard's files as the API serves them (no browser): paths, types, local plotly.js."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import plotly
import pytest
from fastapi.testclient import TestClient

from roadload_service.app import create_app
from roadload_service.frontend import PLOTLY_PATH, frontend_dir
from roadload_service.settings import Settings


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("frontend-static")
    # Static files need no database: the engine is created but never connected.
    settings = Settings(data_dir=data, database_url=f"sqlite:///{data / 'unused.db'}")
    with TestClient(create_app(settings)) as http:
        yield http


def _assets() -> list[str]:
    static = frontend_dir() / "static"
    return sorted(str(p.relative_to(static)) for p in static.rglob("*") if p.is_file())


def test_the_page_is_served_at_the_root(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"] == "text/html; charset=utf-8"
    assert "<title>roadload</title>" in page.text
    policy = page.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "connect-src 'self'" in policy


def test_the_page_references_only_local_files(client: TestClient) -> None:
    page = client.get("/").text
    refs = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert refs, page
    for ref in refs:
        assert not re.match(r"^[a-z]+://|^//", ref), f"external reference {ref}"
        if ref.startswith("/"):
            assert client.get(ref).status_code == 200, ref


@pytest.mark.parametrize("asset", _assets())
def test_every_asset_has_its_content_type(client: TestClient, asset: str) -> None:
    got = client.get(f"/static/{asset}")
    assert got.status_code == 200
    kind = got.headers["content-type"]
    expected = {".js": "javascript", ".css": "text/css", ".html": "text/html"}
    assert expected[Path(asset).suffix] in kind, (asset, kind)
    # No file of the dashboard loads anything from another host (fonts, CDNs, …).
    assert not re.search(r"https?://(?!www\.w3\.org/)", got.text), asset


def test_plotly_js_comes_from_the_installed_plotly_package(client: TestClient) -> None:
    got = client.get(PLOTLY_PATH)
    assert got.status_code == 200
    assert "javascript" in got.headers["content-type"]
    bundled = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    assert got.content == bundled.read_bytes()


def test_modules_import_only_local_files(client: TestClient) -> None:
    for asset in _assets():
        if not asset.endswith(".js"):
            continue
        text = client.get(f"/static/{asset}").text
        for target in re.findall(r'^import .* from "([^"]+)";', text, flags=re.M):
            assert target.startswith("."), (asset, target)
            resolved = (Path("/static") / asset).parent / target
            assert client.get(str(resolved)).status_code == 200, (asset, target)


def test_unknown_static_files_and_api_paths_are_not_the_page(client: TestClient) -> None:
    assert client.get("/static/nope.js").status_code == 404
    missing = client.get("/api/v1/no-such-thing")
    assert missing.status_code == 404
    assert missing.headers["content-type"].startswith("application/problem+json")
