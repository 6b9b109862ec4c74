"""The API's documentation pages in headless Chromium, with every outside request blocked.

``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) load their bundles from this origin
(``roadload_service.app.install_docs``): `Session.page` aborts and fails on any request
elsewhere, and on any console error, so a CSP refusal of their scripts fails here too.
"""

from __future__ import annotations

from .conftest import SCREENSHOTS, Server, Session, screenshot


def _operation_count(server: Server) -> int:
    """The number of operations the OpenAPI document lists (what Swagger UI must draw)."""
    with server.client() as http:
        got = http.get("/openapi.json")
    assert got.status_code == 200, got.text
    methods = {"get", "put", "post", "delete", "patch", "head", "options", "trace"}
    return sum(1 for item in got.json()["paths"].values() for method in item if method in methods)


def test_swagger_ui_lists_the_operations_offline(server: Server, session: Session) -> None:
    page = session.page()
    page.goto("/docs")
    page.locator(".opblock").first.wait_for()
    # Every operation of the schema is drawn, not only the first: the whole spec was read.
    expected = _operation_count(server)
    assert page.locator(".opblock").count() == expected
    assert page.locator(".opblock-summary-path", has_text="/api/v1/campaigns").count() >= 1
    assert "roadload" in page.locator(".info .title").inner_text()
    screenshot(page, "docs-swagger-ui")
    session.check()


def test_redoc_renders_offline(server: Server, session: Session) -> None:
    page = session.page()
    page.goto("/redoc")
    page.locator("h1", has_text="roadload").first.wait_for()
    # The side menu holds the operations, grouped by tag: one of them is the campaigns list.
    page.get_by_role("menuitem").first.wait_for()
    assert page.get_by_role("menuitem").count() > 10
    assert page.locator("redoc").count() == 1
    # Each operation is a section headed by its summary, e.g. POST /api/v1/campaigns's.
    assert page.locator("h2", has_text="Start a campaign (engineer)").count() == 1
    # The first screen only: ReDoc lays every operation out on one page, tens of thousands of
    # pixels tall, which `screenshot` (the page at full height) takes too long to capture.
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "docs-redoc.png"))
    session.check()
