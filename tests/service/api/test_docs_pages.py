"""``/docs`` and ``/redoc`` without a browser: local bundles, a CSP, no CDN left in them.

The browser test (tests/frontend/test_docs_offline.py) shows the pages render with every
outside request blocked; this one, in the quick loop, holds what makes that so.
"""

from __future__ import annotations

import re

import pytest

from roadload_service.app import DOCS_ASSETS_PATH

from .conftest import StrictClient

URL = re.compile(r"""(?:src|href)=["']([^"']+)["']""")


@pytest.mark.parametrize("path", ["/docs", "/redoc", "/docs/oauth2-redirect"])
def test_the_pages_load_only_from_this_origin(client: StrictClient, path: str) -> None:
    page = client.get(path)
    assert page.status_code == 200
    policy = page.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "connect-src 'self'" in policy
    for url in URL.findall(page.text):
        assert url.startswith(f"{DOCS_ASSETS_PATH}/"), url
        assert client.get(url).status_code == 200, url
    assert "fonts.googleapis" not in page.text and "cdn." not in page.text


def test_swagger_uis_inline_script_is_allowed_by_its_hash(client: StrictClient) -> None:
    page = client.get("/docs")
    scripts = re.findall(r"<script>(.*?)</script>", page.text, re.DOTALL)
    assert len(scripts) == 1 and "SwaggerUIBundle" in scripts[0]
    assert "'unsafe-inline'" not in page.headers["content-security-policy"].split("style-src")[0]
    assert "'sha256-" in page.headers["content-security-policy"]
    # Swagger UI's online validator would send the schema's address to swagger.io.
    assert '"validatorUrl": null' in scripts[0]


def test_the_redoc_bundle_shows_no_remote_logo(client: StrictClient) -> None:
    bundle = client.get(f"{DOCS_ASSETS_PATH}/redoc.standalone.js")
    assert bundle.status_code == 200
    assert bundle.headers["content-type"].startswith("text/javascript")
    assert "cdn.redoc.ly" not in bundle.text
