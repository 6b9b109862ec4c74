"""A million-customer campaign through ``roadload serve``, and how quickly its results answer.

Run: ``python benchmarks/serve_million.py`` (``--help`` for the sizes). Starts ``roadload serve``
(the embedded default: SQLite, the SQLAlchemy broker, a worker pool) on a free loopback port with
a fresh data directory, signs in as admin, submits region A with N = 50, L = 2 km and
M = 1 000 000 (the scale issue's command), waits for it, then times the result routes the
dashboard uses: the summary (the result page), the quantile plot, the first page of customers,
and — for comparison in the same run — the stored result.json (a small file above 10⁵
customers) and the whole streamed CSV. Each request is timed cold (first after the campaign
finished) and warm (best of 3). The largest resident memory of any process of the server tree
is sampled from /proc every 0.2 s while the campaign runs. Not run by CI; nothing here asserts a
time: the goal (≤ 1 s a request) is printed beside each figure.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

PASSWORD = "benchmark-admin-password-1"


def free_port() -> int:
    """Return a free TCP port on 127.0.0.1."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def tree_rss_mb(root: int) -> float:
    """Return the largest resident set of ``root`` and its descendants, MB (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            status = (entry / "status").read_text()
        except OSError:
            continue
        pid, ppid = int(entry.name), int(fields[1])
        children.setdefault(ppid, []).append(pid)
        for line in status.splitlines():
            if line.startswith("VmRSS:"):
                rss[pid] = int(line.split()[1])
    best, stack = 0, [root]
    while stack:
        pid = stack.pop()
        best = max(best, rss.get(pid, 0))
        stack.extend(children.get(pid, []))
    return best / 1024.0


def timed(http: httpx.Client, url: str, repeats: int = 3) -> tuple[float, float, int]:
    """Return (cold s, best warm s, bytes) of GET ``url``."""
    t0 = time.perf_counter()
    first = http.get(url)
    cold = time.perf_counter() - t0
    first.raise_for_status()
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        http.get(url).raise_for_status()
        warm.append(time.perf_counter() - t0)
    return cold, min(warm), len(first.content)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--virtual-customers", type=int, default=1_000_000)
    parser.add_argument("--simulations-per-situation", type=int, default=50)
    parser.add_argument("--profile-length-km", type=float, default=2.0)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="roadload-million-") as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROADLOAD_")}
        env["ROADLOAD_ADMIN_PASSWORD"] = PASSWORD
        server = subprocess.Popen(
            [
                *(sys.executable, "-m", "roadload_cli.main", "serve", "--port", str(port)),
                *("--data-dir", str(Path(tmp) / "data"), "--workers", str(args.workers)),
                *("--loglevel", "warning"),
            ],
            env=env,
            start_new_session=True,
        )
        peak = [0.0]
        running = threading.Event()
        running.set()

        def sample() -> None:
            while running.is_set():
                peak[0] = max(peak[0], tree_rss_mb(server.pid))
                time.sleep(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        try:
            for _ in range(300):
                try:
                    if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if server.poll() is not None:
                    raise RuntimeError("roadload serve exited")
                time.sleep(0.2)
            http = httpx.Client(base_url=base + "/api/v1", timeout=120)
            token = http.post("/auth/token", data={"username": "admin", "password": PASSWORD})
            token.raise_for_status()
            http.headers["Authorization"] = f"Bearer {token.json()['access_token']}"
            body = {
                "region": "A",
                "simulations_per_situation": args.simulations_per_situation,
                "profile_length_km": args.profile_length_km,
                "virtual_customers": args.virtual_customers,
            }
            sampler.start()
            t0 = time.perf_counter()
            created = http.post("/campaigns", json=body, headers={"Idempotency-Key": "million"})
            created.raise_for_status()
            cid = created.json()["id"]
            progress_seen = []
            while True:
                status = http.get(f"/campaigns/{cid}").json()
                progress_seen.append(round(float(status["progress"]), 2))
                if status["status"] in ("succeeded", "failed", "cancelled"):
                    break
                time.sleep(0.5)
            wall = time.perf_counter() - t0
            running.clear()
            print(f"campaign M = {args.virtual_customers}: {status['status']} in {wall:.1f} s")
            print(f"  largest process of the server tree: {peak[0]:.0f} MB (goal <= 800 MB)")
            print(f"  progress seen while running: {sorted(set(progress_seen))[:12]} ...")
            if status["status"] != "succeeded":
                raise SystemExit(f"campaign ended {status['status']}: {status.get('error')}")
            rows = [
                ("result page (/summary)", f"/campaigns/{cid}/summary", True),
                ("quantile plot", f"/campaigns/{cid}/plots/quantile", True),
                ("first customers page", f"/campaigns/{cid}/customers?limit=100", True),
                ("stored result.json", f"/campaigns/{cid}/results", False),
                ("customers CSV, streamed", f"/campaigns/{cid}/results.csv", False),
            ]
            print(f"{'request':<26} {'cold s':>7} {'warm s':>7} {'MB':>7}  goal")
            for name, url, goal in rows:
                cold, warm, size = timed(http, url, repeats=3 if goal else 1)
                mark = "<= 1 s" if goal else ""
                print(f"{name:<26} {cold:7.3f} {warm:7.3f} {size / 1e6:7.2f}  {mark}")
        finally:
            running.clear()
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)


if __name__ == "__main__":
    main()
