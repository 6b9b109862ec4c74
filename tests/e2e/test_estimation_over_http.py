"""Road estimation end to end over HTTP with a real worker, on the embedded and production setup.

The acceptance line of issue 4: upload → estimate → accept (several recordings) → new dataset
version → campaign on it. Everything goes through ``roadload api`` and ``roadload worker``
subprocesses (`tests.e2e.conftest.stack`). The recordings are synthetic: roads of known S0 and θ
(`roadload.generate_profile`) driven by the default quarter car (`roadload.simulate`), with
2 % noise and the units a logger writes (`tests.service.estimations.synthetic`), so the S0 the
new version carries can be checked against the truth.
"""

from __future__ import annotations

import json
import time
import uuid
from typing import Any

import httpx
import pytest

from roadload import reference_document
from tests.e2e.conftest import ADMIN_PASSWORD, Stack
from tests.service.estimations.synthetic import CHANNEL_MAP, Recording, recording

API = "/api/v1"
TIMEOUT_S = 90.0
TERMINAL = ("succeeded", "failed", "cancelled")
DRIVES = ((21, 35.0), (22, 55.0), (23, 75.0))
"""(road seed, speed km/h) of the three 1 km city recordings."""
S0_TOLERANCE = 0.15
"""The issue's line for the paper's three sensors; the core's round trip met it with 3 %, and
the mean of three recordings is closer than any one of them."""
SMALL_CAMPAIGN = {
    "simulations_per_situation": 4,
    "profile_length_km": 0.4,
    "virtual_customers": 200,
    "bootstrap_replicates": 50,
}

_recordings: dict[int, Recording] = {}


def _recording(seed: int, speed_kmh: float) -> Recording:
    if seed not in _recordings:
        _recordings[seed] = recording(seed, speed_kmh=speed_kmh)
    return _recordings[seed]


def _ok(response: httpx.Response, status: int, stack: Stack) -> Any:
    assert response.status_code == status, (
        f"{response.request.method} {response.request.url}: {response.status_code} "
        f"{response.text}\n{stack.logs()}"
    )
    return response.json()


def _post(http: httpx.Client, path: str, **kw: Any) -> httpx.Response:
    # An Idempotency-Key as a careful client sends it; no retry: a 503 is a bug.
    return http.post(API + path, headers={"Idempotency-Key": uuid.uuid4().hex}, **kw)


def _wait(stack: Stack, http: httpx.Client, path: str) -> dict[str, Any]:
    deadline = time.monotonic() + TIMEOUT_S
    while True:
        got: dict[str, Any] = _ok(http.get(API + path), 200, stack)
        if got["status"] in TERMINAL:
            assert got["status"] == "succeeded", f"{got}\n{stack.logs()}"
            return got
        assert time.monotonic() < deadline, f"{path} not done: {got}\n{stack.logs()}"
        assert stack.worker.running(), stack.logs()
        time.sleep(0.2)


def test_upload_estimate_accept_version_campaign(stack: Stack) -> None:
    t0 = time.monotonic()
    with stack.client() as http:
        token = _ok(
            http.post(f"{API}/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD}),
            200,
            stack,
        )
        http.headers["Authorization"] = f"Bearer {token['access_token']}"
        dataset = reference_document()["regions"]["A"]
        dataset.pop("virtual_customers", None)
        name = f"E{uuid.uuid4().hex[:6]}"
        region = _ok(
            _post(http, "/regions", json={"name": name, "dataset": dataset, "reason": "e2e"}),
            201,
            stack,
        )

        estimations = []
        for k, (seed, speed) in enumerate(DRIVES):
            rec = _recording(seed, speed)
            meta: dict[str, Any] = {"region": name, "road_type": "city"}
            if k:  # the first gets its channel map afterwards, with PATCH
                meta["channel_map"] = CHANNEL_MAP
            files = {"file": (f"drive{seed}.csv", rec.content, "text/csv")}
            m = _ok(
                _post(http, "/measurements", files=files, data={"metadata": json.dumps(meta)}),
                201,
                stack,
            )
            assert m["detected"]["n_samples"] == rec.content.count(b"\n") - 2
            if not k:
                patched = http.patch(
                    f"{API}/measurements/{m['id']}", json={"channel_map": CHANNEL_MAP}
                )
                _ok(patched, 200, stack)
            body = {"measurement_id": m["id"], "payload": "0%"}
            estimations.append(_ok(_post(http, "/estimations", json=body), 202, stack))
        t_sent = time.monotonic()
        done = [_wait(stack, http, f"/estimations/{e['id']}") for e in estimations]
        t_estimated = time.monotonic()
        for est, (_seed, speed) in zip(done, DRIVES, strict=True):
            assert est["mean_speed_kmh"] == pytest.approx(speed, rel=0.02)
            assert est["attempts"] == 1 and est["iso_class"] in {"A", "B", "C"}
            _ok(_post(http, f"/estimations/{est['id']}/accept"), 200, stack)
        # Accepting twice is refused.
        assert _post(http, f"/estimations/{done[0]['id']}/accept").status_code == 409
        psd = _ok(http.get(f"{API}/estimations/{done[0]['id']}/plots/psd"), 200, stack)
        assert any(t["name"] == "estimate" for t in psd["data"])
        crg = http.get(f"{API}/estimations/{done[0]['id']}/profile", params={"format": "crg"})
        assert crg.status_code == 200 and "LRFI" in crg.text.upper()

        version = _ok(
            _post(
                http,
                f"/regions/{region['id']}/versions/from-estimations",
                json={"reason": "three city drives", "confirm": True},
            ),
            201,
            stack,
        )
        city = version["dataset"]["road_types"]["city"]
        truth = sum(_recording(s, v).s0_true_m3 for s, v in DRIVES) / len(DRIVES)
        error = city["S0_mean"] / truth - 1
        print(
            f"\n[{stack.name}] city S0 of the new version {city['S0_mean']:.4g} m³ "
            f"(std {city['S0_std']:.3g}) vs truth {truth:.4g} m³: {100 * error:+.1f} %; "
            f"θ {city['theta_mean']:.3g} ± {city['theta_std']:.3g}; speed "
            f"{city['speed_mean']:.1f} ± {city['speed_std']:.1f} km/h"
        )
        assert abs(error) < S0_TOLERANCE
        assert city["speed_mean"] == pytest.approx(55.0, rel=0.02)
        # Three drives are fewer than the five a standard deviation needs (the evidence rule,
        # ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD): the means come from the drives, the stds are
        # the previous version's, and the answer says so.
        previous = dataset["road_types"]["city"]
        for std in ("S0_std", "theta_std", "speed_std"):
            assert city[std] == pytest.approx(previous[std], rel=1e-12), std
        kept = {entry["road_type"]: entry for entry in version["evidence"]["kept"]}
        assert set(kept["city"]["statistics"]) >= {"S0_std", "speed_std"}
        ids = ", ".join(str(e["id"]) for e in done)
        assert f"city: {ids}" in version["source"]

        campaign = _ok(
            _post(
                http,
                "/campaigns",
                json={"dataset_version_id": version["id"], "seed": 5, **SMALL_CAMPAIGN},
            ),
            202,
            stack,
        )
        t_campaign = time.monotonic()
        finished = _wait(stack, http, f"/campaigns/{campaign['id']}")
        assert finished["dataset_version_id"] == version["id"]
        result = _ok(http.get(f"{API}/campaigns/{campaign['id']}/results"), 200, stack)
        assert result["dataset"]["road_types"]["city"]["S0_mean"] == city["S0_mean"]
    print(
        f"[{stack.name}] upload → campaign over HTTP in {time.monotonic() - t0:.1f} s: "
        f"uploads and submissions {t_sent - t0:.1f} s, estimations {t_estimated - t_sent:.1f} s, "
        f"campaign {time.monotonic() - t_campaign:.1f} s"
    )
