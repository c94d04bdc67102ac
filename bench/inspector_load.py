#!/usr/bin/python3
"""What the web inspector costs the service: `make bench`'s 4 x 16 figure
(service_frames_per_s_4x16_raw84, bench/service_bench) with the inspector off, on (listening,
keeping the reward trace), polled (on, and a client fetching every second what an open session
page fetches at each refresh: the session and its timeline) and polled_heavy (every second the
sessions list, the session, its timeline, its envs, one env's trace and that trace's newest
frame: more than any one view of the page asks for). The variants are interleaved, their order
alternating per round, on one machine in one sitting; the script prints every run and the
median ratios against "off".

    ninja -C build service_bench ar3l-reward-server
    /usr/bin/python3 bench/inspector_load.py --rounds 3 --seconds 8
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Dict, List

REPO = Path(__file__).resolve().parents[1]
FIGURE = "service_frames_per_s_4x16_raw84"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Poller(threading.Thread):
    """Fetches an open session page's resources every `period_s` until stopped."""

    def __init__(self, port: int, period_s: float, heavy: bool) -> None:
        super().__init__(daemon=True)
        self.heavy = heavy
        self.session_id = ""
        self.base = f"http://127.0.0.1:{port}"
        self.period_s = period_s
        self.stop = threading.Event()
        self.requests = 0
        self.errors = 0
        self.seconds: List[float] = []

    def get(self, path: str) -> bytes:
        started = time.monotonic()
        with urllib.request.urlopen(self.base + path, timeout=5) as reply:
            body = reply.read()
        self.seconds.append(time.monotonic() - started)
        self.requests += 1
        return body

    def run(self) -> None:
        while not self.stop.is_set():
            started = time.monotonic()
            try:
                if self.heavy or not self.session_id:
                    sessions = json.loads(self.get("/api/v1/sessions"))["sessions"]
                    if sessions and len(sessions) > 1:  # the bench's second session: 4 x 16
                        self.session_id = max(sessions, key=lambda s: s["env_steps"])["id"]
                if self.session_id:
                    base = f"/api/v1/sessions/{self.session_id}"
                    self.get(base)
                    self.get(base + "/timeline")
                if self.heavy and self.session_id:
                    envs = json.loads(self.get(base + "/envs"))["envs"]
                    if envs:
                        env = urllib.parse.quote(envs[0]["env_id"])
                        steps = json.loads(self.get(f"{base}/trace?env={env}"))["steps"]
                        if steps:
                            self.get(steps[-1]["frame_url"])
            except OSError:
                self.errors += 1  # before the server listens, or a refused connection
            self.stop.wait(max(0.0, self.period_s - (time.monotonic() - started)))


def run_bench(bench: Path, server: Path, seconds: float, variant: str) -> Dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.json"
        args = [str(bench), f"--server={server}", f"--only={FIGURE}", f"--seconds={seconds}",
                f"--flat_json={out}"]
        poller = None
        if variant != "off":
            port = free_port()
            args += ["--server-arg=--ui-listen", f"--server-arg=127.0.0.1:{port}"]
            if variant.startswith("polled"):
                poller = Poller(port, 1.0, heavy=variant == "polled_heavy")
                poller.start()
        subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
        if poller is not None:
            poller.stop.set()
            poller.join()
        result = {"frames_per_s": json.loads(out.read_text())[FIGURE]}
        if poller is not None:
            result["requests"] = poller.requests
            result["request_errors"] = poller.errors
            result["request_ms_median"] = round(1e3 * statistics.median(poller.seconds), 2) \
                if poller.seconds else float("nan")
        return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR", str(REPO / "build")))
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=8)
    p.add_argument("--variants", nargs="+", default=["off", "on", "polled", "polled_heavy"],
                   choices=["off", "on", "polled", "polled_heavy"])
    p.add_argument("--out", default="", help="write the runs as JSON here")
    args = p.parse_args()
    build = Path(args.build)
    bench = build / "bench" / "service_bench"
    server = build / "services" / "reward" / "server" / "ar3l-reward-server"
    variants = args.variants
    if "off" not in variants:
        variants = ["off"] + variants
    runs: Dict[str, List[Dict[str, float]]] = {v: [] for v in variants}
    for round_index in range(args.rounds):
        order = variants if round_index % 2 == 0 else list(reversed(variants))
        for variant in order:
            result = run_bench(bench, server, args.seconds, variant)
            runs[variant].append(result)
            print(f"round {round_index + 1} {variant:<7} {result}", flush=True)
    off = statistics.median(r["frames_per_s"] for r in runs["off"])
    summary = {}
    for variant in variants:
        fps = statistics.median(r["frames_per_s"] for r in runs[variant])
        summary[variant] = {"median_frames_per_s": round(fps, 1), "ratio_to_off": round(fps / off, 4)}
        print(f"{variant:<7} median {fps:8.1f} frames/s  x{fps / off:.3f} of off")
    if args.out:
        Path(args.out).write_text(json.dumps({"runs": runs, "summary": summary}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
