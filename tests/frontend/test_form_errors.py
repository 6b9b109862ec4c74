"""The forms' own words (issue 15, item 4): every error beside its field, at once, in plain words.

In Chromium against the embedded service: a campaign with three settings out of range shows
the three messages together, each under its own field and only there, and the one changed
loses its message; a blank N or L is asked for instead of running the paper's full size; the
admin's new-user form names its fields by their labels. No error text the dashboard shows
names an endpoint, an HTTP verb, a command-line flag, a request part (``body.``) or a
canonical snake_case name. Cancelling a running campaign asks first: dismissed, nothing is
sent; accepted, the campaign stops.
"""

from __future__ import annotations

import re
from typing import Any

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

# What the API's words look like and the dashboard's must not: an HTTP verb, a path of the
# API, a flag, a request part, a canonical name (simulations_per_situation).
API_WORDS = re.compile(
    r"\b(?:GET|POST|PATCH|PUT|DELETE)\b|/api/|/measurements/|(?:^|\s)--\w|\bbody\.|\b[a-z]+_[a-z_]+\b"
)


def _error_texts(page: Any) -> list[str]:
    """The text of every error element shown on the page (empty ones left out)."""
    texts: list[str] = page.eval_on_selector_all(
        ".error", "els => els.map(e => e.textContent.trim()).filter(Boolean)"
    )
    return texts


def _assert_plain(texts: list[str]) -> None:
    for text in texts:
        assert not API_WORDS.search(text), f"API words in an error the dashboard shows: {text!r}"


def _error_of(page: Any, label: str) -> Any:
    field = page.get_by_label(label, exact=True)
    return field, page.locator(f"#{field.get_attribute('id')}-err")


def test_campaign_errors_beside_their_fields_at_once(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    session.expect_error(422, "/api/v1/campaigns")
    with server.admin_client() as http:
        before = http.get("/api/v1/campaigns").json()["total"]
    page.goto("/#/campaigns/new")
    n, n_error = _error_of(page, "Simulated customers N")
    length, l_error = _error_of(page, "Profile length L (km)")
    q, q_error = _error_of(page, "Design quantile q*")
    n.fill("0")
    length.fill("-1")
    q.fill("1.5")
    page.get_by_role("button", name="Start campaign").click()
    # All three at once, each under its own field, in the form's words.
    n_error.get_by_text("Simulated customers N must be").wait_for()
    assert "Profile length L (km) must be" in l_error.inner_text()
    assert "Design quantile q* must be" in q_error.inner_text()
    for field in (n, length, q):
        assert field.get_attribute("aria-invalid") == "true"
    texts = _error_texts(page)
    # Shown once each: beside the field, and the button's line only points up.
    assert len(texts) == 4, texts
    assert "Check the 3 fields marked above." in texts
    _assert_plain(texts)
    screenshot(page, "form-errors")

    # The field the user changes loses its message; the others keep theirs.
    n.fill("4")
    assert n_error.inner_text() == ""
    assert n.get_attribute("aria-invalid") == "false"
    assert l_error.inner_text() != "" and q_error.inner_text() != ""

    # A blank N or L is asked for, not filled in with the paper's full size.
    n.fill("")
    length.fill("")
    q.fill("0.99")
    page.get_by_role("button", name="Start campaign").click()
    n_error.get_by_text("Required").wait_for()
    assert "the paper's N = 50" in n_error.inner_text()
    assert "Required" in l_error.inner_text() and "L = 20 km" in l_error.inner_text()
    assert q_error.inner_text() == ""
    _assert_plain(_error_texts(page))
    with server.admin_client() as http:
        assert http.get("/api/v1/campaigns").json()["total"] == before  # nothing started
    session.check()


def test_admin_form_names_its_fields_by_their_labels(session: Session) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    session.expect_error(422, "/api/v1/users")
    page.goto("/#/admin")
    form = page.get_by_role("form", name="New user")
    form.get_by_label("User name").fill("shortpass")
    form.get_by_label("Password").fill("x")
    form.get_by_role("button", name="Create user").click()
    password, password_error = _error_of(form, "Password")
    password_error.get_by_text("at least 8 characters").wait_for()
    assert password.get_attribute("aria-invalid") == "true"
    _assert_plain(_error_texts(page))
    password.fill("a longer password")
    assert password_error.inner_text() == ""
    session.check()


def test_cancel_asks_for_confirmation(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/campaigns/new")
    page.get_by_label("Name", exact=True).fill("cancel me")
    page.get_by_label("Simulated customers N").fill("40")
    page.get_by_label("Profile length L (km)").fill("5")
    page.get_by_label("Virtual customers M").fill("300")
    page.get_by_text("Advanced settings").click()
    page.get_by_label("Chunk size").fill("1")
    page.get_by_role("button", name="Start campaign").click()
    page.get_by_role("heading", name="Campaign #").wait_for()
    campaign_id = int(page.url.rsplit("/", 1)[1])
    cancels: list[str] = []
    page.on("request", lambda r: cancels.append(r.url) if r.url.endswith("/cancel") else None)
    asked: list[str] = []

    def answer(accept: bool) -> Any:
        def reply(dialog: Any) -> None:
            asked.append(dialog.message)
            if accept:
                dialog.accept()
            else:
                dialog.dismiss()

        return reply

    # Dismissed: nothing is sent, the campaign runs on.
    page.once("dialog", answer(False))
    page.get_by_role("button", name="Cancel campaign").click()
    page.wait_for_timeout(300)  # a request the click would send leaves within this
    assert asked and f"Cancel campaign #{campaign_id}?" in asked[0], asked
    assert cancels == []
    # Accepted: the campaign stops.
    page.once("dialog", answer(True))
    page.get_by_role("button", name="Cancel campaign").click()
    page.wait_for_function(
        "() => document.querySelector(\"section[aria-label='Progress'] .status\")"
        ".textContent === 'cancelled'",
        timeout=60_000,
    )
    assert len(asked) == 2 and len(cancels) == 1, (asked, cancels)
    with server.admin_client() as http:
        got = http.get(f"/api/v1/campaigns/{campaign_id}").json()
    assert got["status"] == "cancelled" and got["cancel_requested"], got
    session.check()
