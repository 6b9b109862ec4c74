"""Start `roadload serve` as the README says, in a fresh data directory, and run one campaign.

Loopback only; every wait is bounded; the server and its worker are stopped at the end.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request

PASSWORD = "smoke-admin-password"


def free_port() -> int:
    """Return a free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def call(
    method: str,
    url: str,
    body: object = None,
    token: str | None = None,
    form: dict[str, str] | None = None,
) -> tuple[int, dict]:
    """Send one request; return (status, JSON body) for successes and HTTP errors alike."""
    headers = {}
    data = None
    if form is not None:
        data = urllib.parse.urlencode(form).encode()
        headers["Content-Type"] = "application/x-www-form-urlencoded"
    elif body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    if token:
        headers["Authorization"] = f"Bearer {token}"
    req = urllib.request.Request(url, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=30) as resp:
            return resp.status, json.loads(resp.read() or b"{}")
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read() or b"{}")


def main() -> int:
    """Run the smoke test; return the exit code."""
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as data_dir:
        env = dict(os.environ, ROADLOAD_ADMIN_PASSWORD=PASSWORD)
        cmd = ["roadload", "serve", "--port", str(port), "--data-dir", data_dir, "--workers", "2"]
        server = subprocess.Popen(cmd, env=env, start_new_session=True)
        try:
            deadline = time.monotonic() + 120
            while True:
                try:
                    if call("GET", f"{base}/healthz")[0] == 200:
                        break
                except OSError:
                    pass
                if time.monotonic() > deadline or server.poll() is not None:
                    print("smoke: server did not come up", file=sys.stderr)
                    return 1
                time.sleep(0.5)
            status, ready = call("GET", f"{base}/readyz")
            assert status == 200, ready
            status, tok = call(
                "POST",
                f"{base}/api/v1/auth/token",
                form={"username": "admin", "password": PASSWORD},
            )
            assert status == 200, tok
            token = tok["access_token"]
            status, created = call(
                "POST",
                f"{base}/api/v1/campaigns",
                {
                    "region": "A",
                    "seed": 1,
                    "simulations_per_situation": 4,
                    "profile_length_km": 1.0,
                    "virtual_customers": 200,
                    "bootstrap_replicates": 50,
                },
                token,
            )
            assert status == 202, created
            cid = created["id"]
            deadline = time.monotonic() + 300
            while True:
                status, camp = call("GET", f"{base}/api/v1/campaigns/{cid}", token=token)
                assert status == 200, camp
                if camp["status"] in ("succeeded", "failed", "cancelled"):
                    break
                if time.monotonic() > deadline:
                    print(f"smoke: campaign {cid} still {camp['status']}", file=sys.stderr)
                    return 1
                time.sleep(1)
            assert camp["status"] == "succeeded", camp
            status, result = call("GET", f"{base}/api/v1/campaigns/{cid}/results", token=token)
            assert status == 200, result
            assert len(result["simulations"]["sprung_acceleration"]) == 4
            assert len(result["customers"]["sprung_acceleration"]) == 200
            q = result["quantiles"]["sprung_acceleration"]
            print(f"smoke: campaign {cid} succeeded; sprung damage q0.99 = {q['0.99']:.4g}")
            return 0
        finally:
            os.killpg(server.pid, signal.SIGINT)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait(timeout=10)


if __name__ == "__main__":
    sys.exit(main())
