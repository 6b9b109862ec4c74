"""Every 422 names the input at fault by its canonical name: ``errors[].field``.

A client (the dashboard, a script) places each message beside its own field from the
problem's ``errors: [{field, message}]``; ``detail`` stays the one-line summary it was. Body
validation (FastAPI's), validation a view does itself (the sign-in body, the page limit) and
the service's own input errors (a setting out of range, above this service's limit) all
answer in that shape, on both databases of the conftest.
"""

from __future__ import annotations

from typing import Any

from roadload_service.settings import Settings

from .conftest import Actor, StrictClient, assert_problem

V1 = "/api/v1"


def _fields(body: dict[str, Any]) -> dict[str | None, str]:
    errors = body["errors"]
    assert isinstance(errors, list) and errors, body
    for e in errors:
        assert {"field", "message"} <= e.keys(), e
        assert e["message"], e
    return {e["field"]: e["message"] for e in errors}


def test_body_validation_names_every_field_at_once(client: StrictClient, engineer: Actor) -> None:
    response = client.post(
        f"{V1}/campaigns",
        json={"region": "A", "simulations_per_situation": "many", "mileage_km": "far"},
        headers=engineer.headers,
    )
    body = assert_problem(response, 422, "simulations_per_situation")
    fields = _fields(body)
    assert {"simulations_per_situation", "mileage_km"} <= fields.keys(), body
    # The detail API clients read is unchanged: "body.<name>: message; ...".
    assert "body.simulations_per_situation" in body["detail"]
    # The old members stay for clients that read them.
    assert all(e["loc"].startswith("body.") and e["msg"] for e in body["errors"])


def test_a_setting_out_of_range_names_its_setting(client: StrictClient, engineer: Actor) -> None:
    # The band's upper edge above the Nyquist frequency of the spatial step: a rule across
    # settings the library checks (SettingsError), not the body's schema.
    response = client.post(
        f"{V1}/campaigns",
        json={"region": "A", "spatial_step_m": 0.5, "band_per_m": [0.01, 10.0]},
        headers=engineer.headers,
    )
    body = assert_problem(response, 422, "band_per_m must be")
    assert _fields(body) == {"band_per_m": body["detail"]}


def test_the_service_limit_names_its_setting(
    client: StrictClient, engineer: Actor, settings: Settings
) -> None:
    too_many = settings.max_simulations_per_situation + 1
    response = client.post(
        f"{V1}/campaigns",
        json={
            "region": "A",
            "simulations_per_situation": too_many,
            "profile_length_km": 0.2,
            "bootstrap_replicates": 10,
        },
        headers=engineer.headers,
    )
    body = assert_problem(response, 422, "at most")
    assert _fields(body) == {"simulations_per_situation": body["detail"]}


def test_views_own_validation_names_the_field(client: StrictClient, engineer: Actor) -> None:
    limit = client.get(f"{V1}/campaigns", params={"limit": 10**6}, headers=engineer.headers)
    assert "limit" in _fields(assert_problem(limit, 422))
    sign_in = client.post(f"{V1}/auth/session", json={"username": "someone"})
    body = assert_problem(sign_in, 422)
    assert "password" in _fields(body), body


def test_a_422_without_one_field_still_lists_its_message(
    client: StrictClient, engineer: Actor
) -> None:
    # Unknown region and version together: no one field; the list still holds the message.
    response = client.post(f"{V1}/campaigns", json={"name": "no inputs"}, headers=engineer.headers)
    body = assert_problem(response, 422)
    assert body["errors"][0]["message"], body
    assert "field" in body["errors"][0]


def test_every_bad_setting_is_named_at_once(client: StrictClient, engineer: Actor) -> None:
    # Three settings each out of range on its own: one answer lists all three, so a form
    # marks them together; the detail stays the first one's message.
    response = client.post(
        f"{V1}/campaigns",
        json={
            "region": "A",
            "simulations_per_situation": 0,
            "profile_length_km": -1.0,
            "design_quantile": 1.5,
        },
        headers=engineer.headers,
    )
    body = assert_problem(response, 422, "simulations_per_situation must be")
    fields = _fields(body)
    assert {"simulations_per_situation", "profile_length_km", "design_quantile"} == set(fields)
    assert fields["simulations_per_situation"] == body["detail"]
