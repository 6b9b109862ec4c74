"""Fixtures of the dashboard's browser tests: a real service and a headless Chromium.

``server`` is the embedded setup of ``tests/e2e`` (SQLite app database, kombu's ``sqla+sqlite``
broker on a second file, a data directory), migrated and seeded, with ``roadload api`` and a
concurrency-2 ``roadload worker`` as subprocesses; the process helpers are the e2e ones.

``browser`` is Debian's ``/usr/bin/chromium`` driven by Python playwright (no browser
download). Without chromium or playwright the browser tests skip, or fail under
``ROADLOAD_REQUIRE_SERVICES=1``.

Every page a test opens comes from `Session.page`, which watches it: a console error, an
uncaught exception, or any request to anything but the test server fails the test. Requests
elsewhere are not only recorded but blocked (aborted), so nothing leaves 127.0.0.1.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from tests.e2e.conftest import ADMIN_PASSWORD, Launch, Process, launch, require

CHROMIUM = os.environ.get("ROADLOAD_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
"""The browser: ``ROADLOAD_CHROMIUM`` if set, else Debian's ``chromium`` on the PATH."""
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "test-output" / "screenshots"
VIEWPORT = {"width": 1366, "height": 900}  # a laptop screen


@dataclass
class Server:
    """The running service: its base URL and processes."""

    base_url: str
    api: Process
    worker: Process

    def logs(self) -> str:
        return f"{self.api.tail()}\n{self.worker.tail()}"

    def brief_logs(self, lines: int = 25) -> str:
        """The last API calls (static files and the start-up banner left out) and worker lines.

        What a failure message needs, short enough that a CI report keeps all of it.
        """
        calls = [
            line
            for line in self.api.text().splitlines()
            if "/api/v1/" in line or "ERROR" in line or "Traceback" in line
        ]
        work = [
            line
            for line in self.worker.text().splitlines()
            if line.startswith("[") or "Error" in line
        ]
        return (
            "--- last API calls ---\n"
            + "\n".join(calls[-lines:])
            + "\n--- last worker lines ---\n"
            + "\n".join(work[-lines:])
        )

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0)

    @contextmanager
    def admin_client(self) -> Iterator[httpx.Client]:
        """An httpx client signed in as the seeded admin (bearer token), for checks."""
        with self.client() as http:
            got = http.post(
                "/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD}
            )
            assert got.status_code == 200, got.text
            http.headers["Authorization"] = f"Bearer {got.json()['access_token']}"
            yield http


# Package scope: the browser (and playwright's event loop in the main thread) and the server
# go once the dashboard tests are done, not at the end of the whole run.
@pytest.fixture(scope="package")
def server(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """Migrate and seed the embedded setup, start API and worker; stop both afterwards.

    Asks for ``browser`` first, so that without one nothing is started only to be skipped.
    At the end, the API's access log must show no 503: the dashboard retries a 503 on a write
    (a client should), which would otherwise hide a busy-database refusal.
    """
    launched = Launch()
    try:
        stack = launch("embedded", tmp_path_factory.mktemp("frontend-e2e"), launched)
        yield Server(stack.base_url, stack.api, stack.worker)
        refused = [line for line in stack.api.text().splitlines() if '" 503' in line]
        assert not refused, "503 answers during the browser tests:\n" + "\n".join(refused)
    finally:
        launched.close()


@pytest.fixture(scope="package")
def browser() -> Iterator[Any]:
    """Headless Debian chromium under playwright, or a skip saying what is missing."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        require("the playwright package is not installed (pip install -e '.[test]')")
    if not os.path.isfile(CHROMIUM):
        require(f"chromium not found at {CHROMIUM} (apt-get install -y chromium)")
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


@dataclass
class Watch:
    """What the pages of one browser context did wrong."""

    origin: str
    console_errors: list[str] = field(default_factory=list)
    outside_requests: list[str] = field(default_factory=list)
    expected: list[tuple[int, str]] = field(default_factory=list)

    def route(self, route: Any) -> None:
        url = route.request.url
        parts = urlsplit(url)
        if parts.scheme in ("http", "https") and f"{parts.scheme}://{parts.netloc}" == self.origin:
            route.continue_()
        else:
            if url not in self.outside_requests:
                self.outside_requests.append(url)
            route.abort("blockedbyclient")

    def request(self, request: Any) -> None:
        # A second net under the route handler: every request the browser even starts.
        parts = urlsplit(request.url)
        if parts.scheme in ("http", "https", "ws", "wss") and (
            f"{parts.scheme}://{parts.netloc}" != self.origin
        ):
            if request.url not in self.outside_requests:
                self.outside_requests.append(request.url)

    def console(self, message: Any) -> None:
        if message.type != "error":
            return
        url = str(message.location.get("url", ""))
        # Chromium logs every 4xx answer as "Failed to load resource"; the ones a test provoked
        # on purpose (`Session.expect_error`) are not errors of the dashboard.
        for status, path in self.expected:
            if f"status of {status}" in message.text and url.startswith(self.origin + path):
                return
        self.console_errors.append(f"{message.text} @ {url}")


class Session:
    """Browser contexts for one test, each watched; `check` asserts they stayed clean."""

    def __init__(self, browser: Any, server: Server, name: str) -> None:
        self.browser = browser
        self.server = server
        self.name = name
        self.contexts: list[tuple[Any, Watch]] = []
        self.checked = False

    def page(self, **context_args: Any) -> Any:
        context = self.browser.new_context(
            viewport=VIEWPORT, accept_downloads=True, base_url=self.server.base_url, **context_args
        )
        context.set_default_timeout(20_000)
        watch = Watch(self.server.base_url)
        # A tab without a CSRF token asks for its session's (GET /auth/session): with no
        # session yet, that 401 is how the dashboard learns it must show the sign-in.
        watch.expected.append((401, "/api/v1/auth/session"))
        context.route("**/*", watch.route)
        context.on("request", watch.request)
        page = context.new_page()
        page.on("console", watch.console)
        page.on("pageerror", lambda exc: watch.console_errors.append(f"uncaught: {exc}"))
        self.contexts.append((context, watch))
        return page

    def expect_error(self, status: int, path: str) -> None:
        """Allow the console line of an HTTP ``status`` from ``path`` the test provokes."""
        for _, watch in self.contexts:
            watch.expected.append((status, path))

    def check(self) -> None:
        self.checked = True
        problems = []
        for _, watch in self.contexts:
            problems += [f"console error: {e}" for e in watch.console_errors]
            problems += [f"request outside {watch.origin}: {u}" for u in watch.outside_requests]
        assert not problems, "\n".join(problems) + "\n" + self.server.logs()[-3000:]

    def close(self) -> None:
        for context, _ in self.contexts:
            context.close()


@pytest.fixture
def session(browser: Any, server: Server, request: pytest.FixtureRequest) -> Iterator[Session]:
    """Watched browser contexts; the test fails if a page logged an error or went outside."""
    s = Session(browser, server, request.node.name)
    try:
        yield s
        if not s.checked:  # a test that ended without its own check
            s.check()
    finally:
        s.close()


def screenshot(page: Any, name: str) -> Path:
    """Save a screenshot of the whole of a main view for review.

    Not Chromium's ``full_page`` capture: after one, the next click on the page was sometimes
    lost (the button took the focus, the form never saw a submission). Measured on the
    campaign form, a click right after a full-page capture failed 9 times in 38; with the
    viewport made as tall as the page, captured, and put back, 0 in 30. The campaign test's
    "no POST /campaigns after Start" of earlier CI runs was this.
    """
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    viewport = page.viewport_size
    height = int(page.evaluate("() => document.documentElement.scrollHeight"))
    if viewport is None or height <= viewport["height"]:
        page.screenshot(path=str(path))
        return path
    page.set_viewport_size({"width": viewport["width"], "height": height})
    try:
        page.screenshot(path=str(path))
    finally:
        page.set_viewport_size(viewport)
    return path


def sign_in(page: Any, username: str, password: str) -> None:
    """Sign in through the form and wait for the navigation."""
    page.goto("/")
    page.get_by_label("User name").fill(username)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_role("navigation", name="Main").wait_for()
    # The first page (the campaign list) is drawn: a navigation the test makes next does not
    # race it.
    page.locator("main h1").first.wait_for()
