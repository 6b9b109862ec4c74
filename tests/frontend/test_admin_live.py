"""The admin's audit log in headless Chromium: people by name, and new entries without reload.

The audit view's first page polls the API (`AUDIT_POLL_MS` in ``views/admin.js``); an entry
made meanwhile by another client (here a failed sign-in over HTTP) must appear in the open
page, with the page not reloaded and a filter being typed left as it was.
"""

from __future__ import annotations

import re

from tests.e2e.conftest import ADMIN_PASSWORD

from .conftest import Server, Session, screenshot, sign_in

# The view polls every 3 s; a poll that started just before the entry was written shows it
# at the next one: twice the period, plus the answer's time on a busy 2-core machine.
APPEAR_MS = 15_000


def test_the_audit_log_names_people_and_updates_itself(session: Session, server: Server) -> None:
    page = session.page()
    sign_in(page, "admin", ADMIN_PASSWORD)
    page.goto("/#/admin")
    audit = page.locator("section#audit")
    audit.get_by_role("heading", name="Audit log").wait_for()
    # The admin's own sign-in, by name.
    signed_in = audit.get_by_role("row").filter(
        has=page.get_by_role("cell", name="user.login", exact=True)
    )
    signed_in.first.wait_for()
    assert signed_in.first.get_by_role("cell", name="admin", exact=True).count() == 1
    assert not re.search(r"user #\d", audit.inner_text())

    # A half-typed filter, and a mark that a reload would lose.
    page.get_by_label("Action").fill("user.log")
    page.evaluate("() => { window.auditMark = 1; }")
    before = audit.get_by_role("cell", name="user.login_failed", exact=True).count()
    with server.client() as http:
        refused = http.post(
            "/api/v1/auth/token", data={"username": "admin", "password": "not the password"}
        )
    assert refused.status_code == 401
    failed = audit.get_by_role("cell", name="user.login_failed", exact=True)
    page.wait_for_function(
        "([n]) => [...document.querySelectorAll('#audit td')]"
        ".filter((td) => td.textContent === 'user.login_failed').length > n",
        arg=[before],
        timeout=APPEAR_MS,
    )
    assert failed.count() == before + 1
    row = audit.get_by_role("row").filter(
        has=page.get_by_role("cell", name="user.login_failed", exact=True)
    )
    # Nobody was signed in: the entry has no actor, and says so.
    assert row.first.get_by_role("cell", name="anonymous", exact=True).count() == 1
    assert page.evaluate("() => window.auditMark") == 1
    assert page.get_by_label("Action").input_value() == "user.log"
    screenshot(page, "admin-audit-live")
    session.check()
