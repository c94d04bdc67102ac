#!/usr/bin/python3
"""`make soak`: a long run of the reward server and the labeler under steady load, with faults.

Not part of CI (30 minutes by default). It starts an ``ar3l-reward-server`` (temporary
database, free loopback ports, ``/metrics`` on) and ``ar3l-labeler serve`` with the scripted
RingWorld teacher (the child-process helpers of ``examples/common/demo_services.py``), creates
one session that samples queries and trains online, and runs ``--streams`` (8) threads, each
one ``StreamRewards`` stream with ``--envs`` (4) RingWorld envs sending rendered frames
continuously (paced at ``--rate`` requests/s per stream). Meanwhile:

* every ``--kill-every`` seconds (240) the labeler is SIGKILLed and started again;
* once, at ``--restart-at`` (0.5) of the run, the reward server is stopped with SIGTERM (it
  must exit 0) and started again on the same ports and database; the streams reconnect by
  themselves (their errors in that window must be the documented ``UNAVAILABLE``);
* every ``--sample-every`` seconds (10): RSS, threads and open fds of the server and the
  labeler (``/proc/PID``), the streams' request latency (p50/p99 of the window, all streams
  and per stream), frames/s, errors by status code, the session's counters (``GetStats``),
  the server's ``/metrics`` (``ar3l_labels_total`` by outcome, ...) and the labeler's
  ``GetLabelerStats``.

Labels. The labeler reaches the server through an in-process gRPC proxy of this script that
forwards every call unchanged and reads each ``IngestLabels`` answer on the wire: every item
the server answered ``ACCEPTED`` is an acknowledged label (``label_id``, ``query_id``, label).
After the server has stopped (exit 0, so every commit is in the file) its SQLite database is
opened read-only and checked:

1. every acknowledged label is there: a ``labels`` row with that id, the same ``query_id`` and
   the same label value, whose query is ``labelled`` (the server answers ``ACCEPTED`` only
   after the transaction that inserted the row committed, and nothing deletes labels of a live
   session, so a missing or different row is a lost acknowledged label);
2. every query the server answered ``DUPLICATE`` for has a label row;
3. the server's own count agrees: the sum over both server processes of the last
   ``ar3l_labels_total{outcome="ACCEPTED"}`` each served (scraped until its metrics endpoint
   went away during shutdown, after the drain refused new ``IngestLabels``) is at most the
   number of label rows (``labels`` rows are only inserted by accepted ingests here);
4. ``labelled`` queries and label rows with a query match one to one, and
   ``PRAGMA integrity_check`` is ``ok``.

Checks (exit 1 when one fails; the JSON has every figure):

* RSS: per server process (and per labeler process), from the first sample after
  ``--warmup`` seconds of that process to its last, the growth net of the data the session
  holds by design (replay buffer bytes from ``GetStats`` plus the trainer's label set, 2 x 3
  x W x H bytes per label; reported apart) must stay within ``--rss-growth-mb`` (50) and
  ``--rss-growth-pct`` (10 %) of the starting RSS;
* errors: every stream error must be ``UNAVAILABLE`` inside a server-restart window (from
  the SIGTERM to ``--reconnect-grace`` s after the new server serves); any other error, any
  per-item error, and any stream that does not recover, fail;
* labels: 1-4 above;
* latency: the p99 of the streams' requests in the last third of the run (after warm-up,
  restart windows left out) at most ``--p99-ratio`` (2) x the first third's;
* both processes exit 0 on SIGTERM at the end, and the server on its restart.

The results go to ``--out`` (``demo-results/soak.json``); a table is printed. Every child is
stopped at the end, on failure and on Ctrl-C (``--keep-dir`` keeps the directory with the
database and the logs; it is kept anyway when a check fails).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sqlite3
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from concurrent import futures
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Dict, List, Optional, Tuple

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
for _entry in (REPO / "examples" / "common", REPO / "examples" / "ringworld"):
    sys.path.insert(0, str(_entry))

from demo_services import (  # noqa: E402
    Child,
    DemoError,
    Interrupted,
    find_binaries,
    labeler_backend_args,
    stop_on_signals,
)

MIB = 1024 * 1024


# ---- configuration ---------------------------------------------------------------------------


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--build", type=Path, default=REPO / "build", help="build directory")
    p.add_argument("--minutes", type=float, default=float(os.environ.get("SOAK_MINUTES", 30)),
                   help="length of the run (default 30, or $SOAK_MINUTES)")
    p.add_argument("--streams", type=int, default=8, help="concurrent StreamRewards streams")
    p.add_argument("--envs", type=int, default=4, help="envs (observations) per request")
    p.add_argument("--rate", type=float, default=20.0,
                   help="requests/s per stream at most (0 = as fast as the server answers)")
    p.add_argument("--frame-side", type=int, default=64, help="side of the rendered frames")
    p.add_argument("--kill-every", type=float, default=240.0,
                   help="seconds between SIGKILLs of the labeler (0 = never)")
    p.add_argument("--restart-at", type=float, default=0.5,
                   help="fraction of the run at which the server restarts (0 = never)")
    p.add_argument("--sample-every", type=float, default=10.0, help="seconds per sample")
    p.add_argument("--warmup", type=float, default=60.0,
                   help="seconds of each process (and of the run) before RSS and latency count")
    p.add_argument("--reconnect-grace", type=float, default=30.0,
                   help="seconds after the restarted server serves in which UNAVAILABLE is "
                   "still the documented restart error")
    p.add_argument("--rss-growth-mb", type=float, default=50.0)
    p.add_argument("--rss-growth-pct", type=float, default=10.0)
    p.add_argument("--p99-ratio", type=float, default=2.0)
    p.add_argument("--pairs-per-1000-steps", type=int, default=2,
                   help="queries the session samples (each label adds 2x3xWxH bytes to the "
                   "trainer's set)")
    p.add_argument("--updates-per-1000-steps", type=int, default=10)
    p.add_argument("--input-side", type=int, default=48, help="model input side")
    p.add_argument("--replay-episodes", type=int, default=200,
                   help="replay capacity (small, so the buffer fills during warm-up)")
    p.add_argument("--lease-ms", type=int, default=60000,
                   help="labeler lease (a SIGKILLed labeler's leases expire after this)")
    p.add_argument("--labeler-in-flight", type=int, default=8)
    p.add_argument("--out", type=Path, default=REPO / "demo-results" / "soak.json")
    p.add_argument("--keep-dir", action="store_true",
                   help="keep the temporary directory (database, logs)")
    args = p.parse_args(argv)
    if args.minutes <= 0 or args.streams < 1 or args.envs < 1 or args.sample_every <= 0:
        p.error("--minutes, --streams, --envs and --sample-every must be positive")
    if not 0 <= args.restart_at < 1:
        p.error("--restart-at: a fraction in [0, 1)")
    return args


# ---- helpers ---------------------------------------------------------------------------------


def percentile(values: List[float], q: float) -> Optional[float]:
    """The q-th percentile (nearest rank) of `values`, None when empty."""
    if not values:
        return None
    ordered = sorted(values)
    rank = max(1, math.ceil(q / 100.0 * len(ordered)))
    return ordered[min(rank, len(ordered)) - 1]


def ms(x: Optional[float]) -> Optional[float]:
    """Seconds to milliseconds (None for None or beyond the last histogram bucket)."""
    return None if x is None or not math.isfinite(x) else round(1000.0 * x, 2)


def proc_status(pid: Optional[int]) -> Dict[str, Optional[float]]:
    """RSS (MiB), threads and open fds of a process from /proc (None when it is gone)."""
    out: Dict[str, Optional[float]] = {"rss_mb": None, "threads": None, "fds": None}
    if pid is None:
        return out
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out["rss_mb"] = round(int(line.split()[1]) / 1024.0, 1)
            elif line.startswith("Threads:"):
                out["threads"] = int(line.split()[1])
        out["fds"] = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, ValueError, IndexError):
        pass
    return out


def scrape(port: int, timeout: float = 2.0) -> Optional[Dict[str, float]]:
    """The server's /metrics as {'name{labels}': value}, None when it does not answer."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=timeout) as r:
            text = r.read().decode("utf-8", "replace")
    except (OSError, ValueError):
        return None
    metrics: Dict[str, float] = {}
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        key, _, value = line.rpartition(" ")
        try:
            metrics[key] = float(value)
        except ValueError:
            pass
    return metrics


def metric(metrics: Optional[Dict[str, float]], name: str, **labels: str) -> Optional[float]:
    """One series' value; labels must match exactly the ones given (in any order)."""
    if metrics is None:
        return None
    want = {f'{k}="{v}"' for k, v in labels.items()}
    for key, value in metrics.items():
        base, _, rest = key.partition("{")
        if base != name:
            continue
        have = set(filter(None, rest.rstrip("}").split(","))) if rest else set()
        if have == want:
            return value
    return None


def metric_sum(metrics: Optional[Dict[str, float]], name: str, **labels: str) -> Dict[str, float]:
    """Series of `name` whose labels include `labels`, by their full key."""
    if metrics is None:
        return {}
    want = {f'{k}="{v}"' for k, v in labels.items()}
    out = {}
    for key, value in metrics.items():
        base, _, rest = key.partition("{")
        if base == name and want <= set(filter(None, rest.rstrip("}").split(","))):
            out[key] = value
    return out


def stream_message_buckets(metrics: Optional[Dict[str, float]]) -> Dict[float, float]:
    """Cumulative bucket counts of the server's per-message StreamRewards latency
    (``ar3l_request_duration_seconds{rpc="StreamRewards.message"}``), by upper bound."""
    out: Dict[float, float] = {}
    for key, value in metric_sum(metrics, "ar3l_request_duration_seconds_bucket",
                                 rpc="StreamRewards.message").items():  # fmt: skip
        bound = key.rsplit('le="', 1)[-1].split('"', 1)[0]
        out[math.inf if bound == "+Inf" else float(bound)] = value
    return out


def bucket_quantile(before: Dict[float, float], after: Dict[float, float], q: float
                    ) -> Optional[float]:  # fmt: skip
    """The q-quantile (upper bucket bound, seconds) of the observations between two scrapes
    of the same process; None when there were none (or the counters went back)."""
    bounds = sorted(after)
    deltas = [after[b] - before.get(b, 0.0) for b in bounds]
    if not deltas or deltas[-1] <= 0 or any(d < 0 for d in deltas):
        return None
    target = q * deltas[-1]
    for bound, cumulative in zip(bounds, deltas):
        if cumulative >= target:
            return bound
    return math.inf


def cpu_of(pid: Optional[int]) -> Optional[float]:
    """CPU seconds (user + system) a process has used, from /proc/PID/stat."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def serving_metrics_port(child: Child, timeout_s: float = 10.0) -> int:
    """The metrics port the server logged in its `serving` line (it listens on port 0)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            lines = child.log_path.read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        for line in reversed(lines):
            if '"event":"serving"' in line.replace(" ", ""):
                try:
                    port = int(json.loads(line).get("metrics_port", 0))
                except (ValueError, AttributeError):
                    port = 0
                if port > 0:
                    return port
                break
        time.sleep(0.05)
    raise DemoError(f"the reward server logged no metrics port; its log:\n{child.log_tail()}")


def unlink(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass


# ---- the acknowledgement proxy ---------------------------------------------------------------


class AckProxy:
    """A gRPC proxy between the labeler and the reward server that forwards every unary call
    as bytes and records the server's answers to ``IngestLabels``: which labels it
    acknowledged (ACCEPTED, with their label ids), which it called DUPLICATE or REJECTED."""

    def __init__(self, upstream: str) -> None:
        import grpc
        from ar3l_pb.v1 import reward_service_pb2

        self._grpc = grpc
        self._pb = reward_service_pb2
        options = [("grpc.max_send_message_length", 64 << 20),
                   ("grpc.max_receive_message_length", 64 << 20)]  # fmt: skip
        self.channel = grpc.insecure_channel(upstream, options=options)
        self.lock = threading.Lock()
        self.accepted: Dict[int, Tuple[int, int, float]] = {}  # label id -> (query, label, t)
        self.accepted_twice: List[int] = []  # a label id acknowledged for two labels
        self.duplicates: List[int] = []  # query ids answered DUPLICATE
        self.rejected: List[Tuple[int, str]] = []
        self.calls: Counter = Counter()  # (method, code)
        self.clock = time.monotonic
        proxy = self

        class Handler(grpc.GenericRpcHandler):
            def service(self, details: Any) -> Any:
                method = details.method
                return grpc.unary_unary_rpc_method_handler(
                    lambda request, context: proxy._forward(method, request, context)
                )

        self.server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=32, thread_name_prefix="ack-proxy"),
            handlers=[Handler()],
            options=options,
        )
        self.port = self.server.add_insecure_port("127.0.0.1:0")
        self.server.start()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _forward(self, method: str, request: bytes, context: Any) -> bytes:
        grpc = self._grpc
        metadata = [(k, v) for k, v in context.invocation_metadata()
                    if k == "authorization" or k.startswith("ar3l-")]  # fmt: skip
        name = method.rsplit("/", 1)[-1]
        try:
            response = self.channel.unary_unary(method)(
                request, timeout=context.time_remaining(), metadata=metadata
            )
        except grpc.RpcError as error:
            with self.lock:
                self.calls[(name, error.code().name)] += 1
            context.abort(error.code(), error.details() or "")
        with self.lock:
            self.calls[(name, "OK")] += 1
        if name == "IngestLabels":
            self._record(request, response)
        return response

    def _record(self, request_bytes: bytes, response_bytes: bytes) -> None:
        request = self._pb.IngestLabelsRequest.FromString(request_bytes)
        response = self._pb.IngestLabelsResponse.FromString(response_bytes)
        Item = self._pb.IngestLabelsResponse.Item
        now = self.clock()
        with self.lock:
            for label, item in zip(request.labels, response.items):
                if item.outcome == Item.ACCEPTED:
                    if item.label_id in self.accepted:
                        self.accepted_twice.append(int(item.label_id))
                    self.accepted[int(item.label_id)] = (int(label.query_id), int(label.label), now)
                elif item.outcome == Item.DUPLICATE:
                    self.duplicates.append(int(label.query_id))
                else:
                    self.rejected.append((int(label.query_id), item.reason))

    def stop(self) -> None:
        self.server.stop(grace=1.0).wait(5.0)
        self.channel.close()


# ---- the streams -----------------------------------------------------------------------------


@dataclass
class StreamState:
    """What one stream thread did; its window lists are swapped out by the sampler."""

    index: int
    requests: int = 0
    frames: int = 0
    reconnects: int = 0
    window_latencies: List[float] = field(default_factory=list)
    window_errors: Counter = field(default_factory=Counter)
    last_ok: float = 0.0
    done: bool = False
    fatal: Optional[str] = None


class Load:
    """The stream threads and the record of every request: latencies (time sent, seconds)
    and errors (time, stream, code, message)."""

    def __init__(self, args: argparse.Namespace, address: str, session_id: str, t0: float):
        from ringworld_env import render_position

        self.args = args
        self.address = address
        self.session_id = session_id
        self.t0 = t0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.frames = [render_position(p, size=args.frame_side) for p in range(12)]
        self.states = [StreamState(i) for i in range(args.streams)]
        self.latencies: List[Tuple[float, float, int]] = []  # (t sent, latency s, stream)
        self.errors: List[Dict[str, Any]] = []
        self.item_errors: List[Dict[str, Any]] = []
        self.threads = [
            threading.Thread(target=self._run, args=(s,), name=f"soak-stream-{s.index}",
                             daemon=True)  # fmt: skip
            for s in self.states
        ]

    def now(self) -> float:
        return time.monotonic() - self.t0

    def start(self) -> None:
        for thread in self.threads:
            thread.start()

    def join(self, timeout_s: float = 30.0) -> None:
        self.stop.set()
        deadline = time.monotonic() + timeout_s
        for thread in self.threads:
            thread.join(max(0.1, deadline - time.monotonic()))

    def _run(self, state: StreamState) -> None:
        try:
            self._loop(state)
        except Exception as error:  # noqa: BLE001 - reported as a failed check
            state.fatal = f"{type(error).__name__}: {error}"
        finally:
            state.done = True

    def _loop(self, state: StreamState) -> None:
        import numpy as np

        import ar3l

        args = self.args
        rng = np.random.default_rng(100 + state.index)
        n = args.envs
        env_ids = [f"soak-s{state.index}-env{j}" for j in range(n)]
        positions = rng.integers(0, 12, n)
        steps = np.zeros(n, dtype=np.int64)
        episodes = np.zeros(n, dtype=np.int64)
        # A trainer of its own: its own channel and connection (gRPC shares one connection
        # among a process's channels to the same address unless told otherwise).
        client = ar3l.RewardClient(self.address,
                                   channel_options=[("grpc.use_local_subchannel_pool", 1)])
        stream = None
        backoff = 0.1
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        # Independent trainers are not in step: each stream starts at a random phase of the
        # period, and takes a new random phase once answered again after errors (after a
        # restart all streams get their first answer at the same instant, when the channel
        # reconnects: they would stay phase-locked, sending in bursts of 8).
        self.stop.wait(float(rng.uniform(0, period)))
        next_send = time.monotonic()
        rephase = False
        try:
            while not self.stop.is_set():
                if stream is None:
                    stream = client.stream(self.session_id)
                frames = np.stack([self.frames[int(p)] for p in positions])
                sent = time.monotonic()
                try:
                    batch = stream.step(
                        frames,
                        steps=steps.tolist(),
                        env_ids=env_ids,
                        episode_ids=[f"ep{int(e)}" for e in episodes],
                        ground_truth=positions.astype(float).tolist(),  # scripted teacher
                    )
                except ar3l.AR3LError as error:
                    t = sent - self.t0
                    with self.lock:
                        self.errors.append({"t": round(t, 3), "stream": state.index,
                                            "code": error.code.name,
                                            "message": error.message[:300]})  # fmt: skip
                        state.window_errors[error.code.name] += 1
                    if stream.finished:  # the stream is over: open another one
                        stream = None
                        state.reconnects += 1
                    self.stop.wait(backoff * float(rng.uniform(0.5, 1.5)))  # then the same step
                    backoff = min(2.0, backoff * 2)
                    rephase = True
                    continue
                latency = time.monotonic() - sent
                backoff = 0.1
                bad = [(i, e) for i, e in enumerate(batch.errors) if e is not None]
                with self.lock:
                    self.latencies.append((sent - self.t0, latency, state.index))
                    state.window_latencies.append(latency)
                    state.requests += 1
                    state.frames += n
                    state.last_ok = sent - self.t0
                    for i, e in bad:
                        self.item_errors.append({"t": round(sent - self.t0, 3),
                                                 "stream": state.index, "item": i,
                                                 "code": e.code.name, "message": e.message[:300]})  # fmt: skip
                # A policy that mostly goes clockwise; 200-step episodes.
                moves = rng.choice(np.array([1, 0, -1]), size=n, p=[0.6, 0.2, 0.2])
                positions = (positions + moves) % 12
                steps += 1
                ended = steps >= 200
                if ended.any():
                    steps[ended] = 0
                    episodes[ended] += 1
                    positions[ended] = rng.integers(0, 12, int(ended.sum()))
                if period:
                    next_send += period
                    if rephase:
                        next_send = time.monotonic() + float(rng.uniform(0, period))
                        rephase = False
                    delay = next_send - time.monotonic()
                    if delay > 0:
                        self.stop.wait(delay)
                    elif delay < -1.0:  # far behind: do not burst to catch up
                        next_send = time.monotonic() + float(rng.uniform(0, period))
        finally:
            if stream is not None:
                try:
                    stream.cancel()
                except Exception:  # noqa: BLE001
                    pass
            client.close()

    def take_window(self) -> Dict[str, Any]:
        """The latencies and errors of every stream since the previous call."""
        with self.lock:
            windows = []
            for s in self.states:
                windows.append((s.index, s.window_latencies, s.window_errors, s.frames))
                s.window_latencies, s.window_errors = [], Counter()
        all_latencies = [x for _, lat, _, _ in windows for x in lat]
        errors: Counter = Counter()
        for _, _, e, _ in windows:
            errors.update(e)
        return {
            "requests": len(all_latencies),
            "frames_total": sum(f for _, _, _, f in windows),
            "p50_ms": ms(percentile(all_latencies, 50)),
            "p99_ms": ms(percentile(all_latencies, 99)),
            "max_ms": ms(max(all_latencies) if all_latencies else None),
            "per_stream": [{"stream": i, "requests": len(lat), "p50_ms": ms(percentile(lat, 50)),
                            "p99_ms": ms(percentile(lat, 99))}
                           for i, lat, _, _ in windows],  # fmt: skip
            "errors": dict(errors),
        }


# ---- the run ---------------------------------------------------------------------------------


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.binaries = find_binaries(args.build.resolve())
        self.dir = Path(tempfile.mkdtemp(prefix="ar3l-soak-"))
        self.env = {k: v for k, v in os.environ.items() if k != "AR3L_AUTH_TOKEN"}
        self.server: Optional[Child] = None
        self.labeler: Optional[Child] = None
        self.proxy: Optional[AckProxy] = None
        self.load: Optional[Load] = None
        self.port = 0
        self.metrics_port = 0
        self.t0 = time.monotonic()
        self.wall_t0 = time.time()
        self.events: List[Dict[str, Any]] = []
        self.samples: List[Dict[str, Any]] = []
        self.monitor_errors: List[Dict[str, Any]] = []
        self.server_runs: List[Dict[str, Any]] = []  # one per server process
        self.labeler_runs: List[Dict[str, Any]] = []  # one per labeler process
        self.restart_windows: List[List[float]] = []  # [SIGTERM sent, serving again]
        self.last_metrics: Optional[Dict[str, float]] = None
        self.session_id = "soak"
        self.monitor: Any = None
        self._cpu: Dict[str, Optional[float]] = {}
        self._buckets: Tuple[Optional[int], Dict[float, float]] = (None, {})

    def now(self) -> float:
        return time.monotonic() - self.t0

    def log(self, message: str) -> None:
        print(f"[{self.now():6.0f}s] {message}", flush=True)

    # ---- children ----------------------------------------------------------------------------
    def start_server(self) -> None:
        listen = f"127.0.0.1:{self.port}"
        metrics = f"127.0.0.1:{self.metrics_port}"
        self.server = Child(
            "reward-server",
            [str(self.binaries["server"]), "--listen", listen, "--db", str(self.dir / "ar3l.db"),
             "--metrics-listen", metrics],
            self.dir,
            self.env,
        )  # fmt: skip
        unlink(self.server.port_file)  # a stale one would look like the new process's
        self.server.start()
        self.port = self.server.port
        if self.metrics_port == 0:
            self.metrics_port = serving_metrics_port(self.server)
        assert self.server.process is not None
        self.server_runs.append({"pid": self.server.process.pid, "started_t": round(self.now(), 2)})

    def start_labeler(self) -> None:
        assert self.proxy is not None
        backend = labeler_backend_args(SimpleNamespace(backend="scripted"),
                                       ["--scripted-cyclic-period", "12"])  # fmt: skip
        self.labeler = Child(
            "labeler",
            [str(self.binaries["labeler"]), "serve", "--reward-server", self.proxy.address,
             *backend, "--listen", "127.0.0.1:0", "--db", "off",
             "--in-flight", str(self.args.labeler_in_flight), "--lease-wait-ms", "200",
             "--lease-ms", str(self.args.lease_ms)],
            self.dir,
            self.env,
        )  # fmt: skip
        unlink(self.labeler.port_file)
        self.labeler.start()
        assert self.labeler.process is not None
        self.labeler_runs.append({"pid": self.labeler.process.pid, "started_t": round(self.now(), 2)})

    def kill_labeler(self) -> None:
        assert self.labeler is not None and self.labeler.process is not None
        process = self.labeler.process
        process.send_signal(signal.SIGKILL)
        process.wait()
        self.labeler.process = None
        self.labeler_runs[-1].update(ended_t=round(self.now(), 2), ended_by="SIGKILL",
                                     exit_code=process.returncode)  # fmt: skip
        self.events.append({"t": round(self.now(), 2), "event": "labeler_sigkill",
                            "pid": process.pid})  # fmt: skip
        self.log(f"labeler {process.pid} SIGKILLed; starting another")
        self.start_labeler()

    def stop_server(self, why: str) -> Optional[int]:
        """SIGTERM; meanwhile /metrics is scraped every 50 ms until it goes away, so the last
        scrape is the server's final count (the drain refuses new IngestLabels first)."""
        assert self.server is not None and self.server.process is not None
        pid = self.server.process.pid
        last: List[Optional[Dict[str, float]]] = [scrape(self.metrics_port)]
        done = threading.Event()

        def drain_scraper() -> None:
            while not done.is_set():
                m = scrape(self.metrics_port, timeout=0.5)
                if m is None:
                    return
                last[0] = m
                time.sleep(0.05)

        scraper = threading.Thread(target=drain_scraper, daemon=True)
        t_term = self.now()
        scraper.start()
        code = self.server.stop(timeout_s=90.0)
        done.set()
        scraper.join(2.0)
        final = last[0] if last[0] is not None else self.last_metrics
        run = self.server_runs[-1]
        run.update(ended_t=round(self.now(), 2), ended_by=f"SIGTERM ({why})", exit_code=code,
                   stop_s=round(self.now() - t_term, 2),
                   final_labels_accepted=metric(final, "ar3l_labels_total", outcome="ACCEPTED"),
                   final_labels_duplicate=metric(final, "ar3l_labels_total", outcome="DUPLICATE"),
                   final_labels_rejected=metric(final, "ar3l_labels_total", outcome="REJECTED"),
                   final_requests=metric_sum(final, "ar3l_requests_total"))  # fmt: skip
        self.events.append({"t": round(t_term, 2), "event": f"server_sigterm ({why})", "pid": pid,
                            "exit_code": code, "stop_s": run["stop_s"]})  # fmt: skip
        self.log(f"reward server {pid} stopped ({why}): exit {code} after {run['stop_s']} s")
        return code

    def restart_server(self) -> None:
        t_term = self.now()
        self.stop_server("restart")
        self.start_server()
        t_ready = self.now()
        self.restart_windows.append([round(t_term, 3), round(t_ready, 3)])
        self.events.append({"t": round(t_ready, 2), "event": "server_serving_again",
                            "down_s": round(t_ready - t_term, 2)})  # fmt: skip
        self.log(f"reward server serving again after {t_ready - t_term:.1f} s")

    # ---- sampling ----------------------------------------------------------------------------
    def sample(self) -> Dict[str, Any]:
        import ar3l

        assert self.load is not None
        t = self.now()
        window = self.load.take_window()
        server_pid = self.server.process.pid if self.server and self.server.process else None
        labeler_pid = self.labeler.process.pid if self.labeler and self.labeler.process else None
        s: Dict[str, Any] = {"t": round(t, 1), "server_pid": server_pid,
                             "labeler_pid": labeler_pid,
                             "server": proc_status(server_pid),
                             "labeler": proc_status(labeler_pid),
                             "load_average_1min": round(os.getloadavg()[0], 2)}  # fmt: skip
        previous = self.samples[-1] if self.samples else None
        dt = t - previous["t"] if previous else t
        cpu = {"server": cpu_of(server_pid), "labeler": cpu_of(labeler_pid),
               "soak": time.process_time()}  # fmt: skip
        for name, value in cpu.items():  # percent of one core over the window
            before = self._cpu.get(name)
            same = name == "soak" or (previous and previous[f"{name}_pid"] == s.get(f"{name}_pid"))
            s.setdefault("cpu_percent", {})[name] = (
                round(100 * (value - before) / max(dt, 1e-6), 1)
                if value is not None and before is not None and same else None)
        self._cpu = cpu
        frames_before = previous["streams"]["frames_total"] if previous else 0
        window["frames_per_s"] = round((window["frames_total"] - frames_before) / max(dt, 1e-6), 1)
        s["streams"] = window
        try:
            stats = self.monitor.stats(self.session_id)
            c = stats.counters
            s["session"] = {
                "model_version": int(stats.model_version),
                "frames": int(c.frames), "queries_sampled": int(c.queries_sampled),
                "queries_pending": int(c.queries_pending), "queries_leased": int(c.queries_leased),
                "queries_labelled": int(c.queries_labelled), "queries_failed": int(c.queries_failed),
                "labels_loaded": int(c.labels), "labels_duplicate": int(c.labels_duplicate),
                "labels_rejected": int(c.labels_rejected), "train_updates": int(c.train_updates),
                "train_updates_dropped": int(c.train_updates_dropped),
                "frame_errors": int(c.frame_errors),
                "replay_episodes": int(stats.replay.episodes),
                "replay_frames": int(stats.replay.frames),
                "replay_bytes": int(stats.replay.bytes),
            }  # fmt: skip
        except ar3l.AR3LError as error:
            s["session"] = None
            self.monitor_errors.append({"t": round(t, 2), "rpc": "GetStats",
                                        "code": error.code.name, "message": error.message[:300]})  # fmt: skip
        m = scrape(self.metrics_port)
        server_p50 = server_p99 = None
        if m is not None:
            self.last_metrics = m
            buckets = stream_message_buckets(m)
            if self._buckets[0] == server_pid:
                server_p50 = bucket_quantile(self._buckets[1], buckets, 0.5)
                server_p99 = bucket_quantile(self._buckets[1], buckets, 0.99)
            self._buckets = (server_pid, buckets)
        window["server_side_p50_ms_bucket"] = ms(server_p50)
        window["server_side_p99_ms_bucket"] = ms(server_p99)
        s["metrics"] = None if m is None else {
            "labels_accepted": metric(m, "ar3l_labels_total", outcome="ACCEPTED"),
            "labels_duplicate": metric(m, "ar3l_labels_total", outcome="DUPLICATE"),
            "labels_rejected": metric(m, "ar3l_labels_total", outcome="REJECTED"),
            "frames_total": metric(m, "ar3l_frames_total"),
            "requests_not_ok": {k: v for k, v in metric_sum(m, "ar3l_requests_total").items()
                                if 'code="OK"' not in k},
        }  # fmt: skip
        s["labeler_stats"] = self.labeler_stats()
        assert self.proxy is not None
        with self.proxy.lock:
            s["acknowledged_labels"] = len(self.proxy.accepted)
        self.samples.append(s)
        return s

    def labeler_stats(self) -> Optional[Dict[str, int]]:
        if self.labeler is None or self.labeler.process is None:
            return None
        from demo_services import labeler_stats

        stats = labeler_stats(self.labeler.address)
        if stats is None:
            return None
        return {"queries_leased": int(stats.queries_leased),
                "labels_accepted": int(stats.labels_accepted),
                "labels_duplicate": int(stats.labels_duplicate),
                "queries_failed": int(stats.queries_failed)}  # fmt: skip

    def progress_line(self, s: Dict[str, Any]) -> str:
        w, sess = s["streams"], s.get("session") or {}
        return (
            f"server {s['server']['rss_mb']} MiB, labeler {s['labeler']['rss_mb']} MiB, "
            f"{w['frames_per_s']:.0f} frames/s, p50/p99 {w['p50_ms']}/{w['p99_ms']} ms "
            f"(server {w['server_side_p50_ms_bucket']}/{w['server_side_p99_ms_bucket']}), "
            f"server CPU {s['cpu_percent']['server']} %, load {s['load_average_1min']}, "
            f"errors {w['errors'] or 0}, labels {sess.get('labels_loaded', '-')} "
            f"(acknowledged {s['acknowledged_labels']}), model v{sess.get('model_version', '-')}"
        )

    # ---- main --------------------------------------------------------------------------------
    def run(self) -> Dict[str, Any]:
        import ar3l

        args = self.args
        duration = args.minutes * 60.0
        self.start_server()
        self.proxy = AckProxy(f"127.0.0.1:{self.port}")
        self.start_labeler()
        self.log(f"reward server on 127.0.0.1:{self.port} (metrics {self.metrics_port}), labeler "
                 f"via the acknowledgement proxy {self.proxy.address}, directory {self.dir}")  # fmt: skip
        self.monitor = ar3l.RewardClient(f"127.0.0.1:{self.port}", timeout=5.0)
        from ringworld_env import GOAL

        self.monitor.create_session(
            GOAL, session_id=self.session_id, k=2, tau=0.52, ensemble_size=3,
            input_width=args.input_side, input_height=args.input_side, learning_rate=1e-3,
            pairs_per_1000_steps=args.pairs_per_1000_steps,
            updates_per_1000_steps=args.updates_per_1000_steps,
            replay_episodes=args.replay_episodes, seed=1,
        )  # fmt: skip
        self.t0 = time.monotonic()  # the run's clock starts with the load
        self.wall_t0 = time.time()
        for run in self.server_runs + self.labeler_runs:
            run["started_t"] = 0.0
        self.load = Load(args, f"127.0.0.1:{self.port}", self.session_id, self.t0)
        self.load.start()
        self.log(f"{args.streams} streams x {args.envs} envs at {args.rate:g} requests/s each, "
                 f"{args.minutes:g} min; labeler SIGKILL every {args.kill_every:g} s, server "
                 f"restart at {args.restart_at * duration:.0f} s")  # fmt: skip
        kills = []
        if args.kill_every > 0:
            kills = [k * args.kill_every for k in range(1, int(duration / args.kill_every) + 1)
                     if k * args.kill_every < duration - 5]  # fmt: skip
        restart_t = args.restart_at * duration if args.restart_at > 0 else None
        # No labeler kill within 20 s of the server restart: one fault at a time.
        if restart_t is not None:
            kills = [k for k in kills if abs(k - restart_t) >= 20]
        next_sample = args.sample_every
        while self.now() < duration:
            now = self.now()
            if kills and now >= kills[0]:
                kills.pop(0)
                self.kill_labeler()
            if restart_t is not None and now >= restart_t:
                restart_t = None
                self.restart_server()
            if now >= next_sample:
                s = self.sample()
                self.log(self.progress_line(s))
                while next_sample <= self.now():  # no catch-up burst after a restart
                    next_sample += args.sample_every
            time.sleep(0.1)
        self.log("stopping the streams, then the labeler (SIGTERM), then the server (SIGTERM)")
        self.load.join()
        self.sample()  # the last window
        assert self.labeler is not None and self.labeler.process is not None
        pid = self.labeler.process.pid
        code = self.labeler.stop(timeout_s=30.0)
        self.labeler_runs[-1].update(ended_t=round(self.now(), 2), ended_by="SIGTERM (end)",
                                     exit_code=code)  # fmt: skip
        self.events.append({"t": round(self.now(), 2), "event": "labeler_sigterm (end)",
                            "pid": pid, "exit_code": code})  # fmt: skip
        self.monitor.close()
        self.stop_server("end")
        self.proxy.stop()
        return self.analyse(duration)

    def teardown(self) -> None:
        if self.load is not None:
            self.load.join(10.0)
        for child in (self.labeler, self.server):
            if child is not None and child.process is not None:
                child.stop(timeout_s=30.0)
        if self.proxy is not None:
            try:
                self.proxy.stop()
            except Exception:  # noqa: BLE001
                pass

    # ---- analysis ----------------------------------------------------------------------------
    def in_restart_window(self, t: float) -> bool:
        return any(a - 0.5 <= t <= b + self.args.reconnect_grace for a, b in self.restart_windows)

    def rss_summary(self, key: str, runs: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
        """Per process: RSS after warm-up (start), at the middle and at the end, the slope and
        the growth net of the session's data (server only)."""
        args = self.args
        out = []
        for run in runs:
            pid, start = run["pid"], run["started_t"]
            points = [s for s in self.samples if s[f"{key}_pid"] == pid and s[key]["rss_mb"]
                      is not None]  # fmt: skip
            warm = [s for s in points if s["t"] >= start + args.warmup]
            entry: Dict[str, Any] = {"pid": pid, "started_t": start, "ended_t": run.get("ended_t"),
                                     "ended_by": run.get("ended_by"), "samples": len(points),
                                     "samples_after_warmup": len(warm),
                                     "rss_first_mb": points[0][key]["rss_mb"] if points else None,
                                     "rss_peak_mb": max(p[key]["rss_mb"] for p in points) if points else None}  # fmt: skip
            if len(warm) >= 3:
                ts = [p["t"] for p in warm]
                rs = [p[key]["rss_mb"] for p in warm]
                mean_t, mean_r = sum(ts) / len(ts), sum(rs) / len(rs)
                var = sum((x - mean_t) ** 2 for x in ts)
                slope = sum((x - mean_t) * (y - mean_r) for x, y in zip(ts, rs)) / var if var else 0
                head, tail = warm[:3], warm[-3:]
                r_start = sorted(p[key]["rss_mb"] for p in head)[1]
                r_end = sorted(p[key]["rss_mb"] for p in tail)[1]
                middle = min(warm, key=lambda p: abs(p["t"] - (ts[0] + ts[-1]) / 2))
                data_mb = 0.0
                if key == "server":
                    data_mb = self.data_growth_mb(head[1], tail[1])
                growth = r_end - r_start
                net = growth - data_mb
                limit = max(0.0, min(args.rss_growth_mb, args.rss_growth_pct / 100.0 * r_start))
                # Jumps between consecutive samples, with the labels the trainer held (the
                # trainer's label arrays are vectors: they reallocate at powers of two).
                jumps = []
                for p0, p1 in zip(points, points[1:]):
                    jump = p1[key]["rss_mb"] - p0[key]["rss_mb"]
                    if jump >= 2.0 and p0["t"] >= start + args.warmup:
                        labels = [(p.get("session") or {}).get("labels_loaded") for p in (p0, p1)]
                        jumps.append({"t": [p0["t"], p1["t"]], "mb": round(jump, 1),
                                      "labels_loaded": labels})  # fmt: skip
                entry.update(
                    rss_jumps=jumps,
                    labels_loaded_start_end=[(head[1].get("session") or {}).get("labels_loaded"),
                                             (tail[1].get("session") or {}).get("labels_loaded")],
                    rss_start_mb=r_start, rss_middle_mb=middle[key]["rss_mb"], rss_end_mb=r_end,
                    window_s=[ts[0], ts[-1]], growth_mb=round(growth, 1),
                    session_data_growth_mb=round(data_mb, 1), net_growth_mb=round(net, 1),
                    limit_mb=round(limit, 1), slope_mb_per_10min=round(slope * 600, 2),
                    threads_start_end=[head[1][key]["threads"], tail[1][key]["threads"]],
                    fds_start_end=[head[1][key]["fds"], tail[1][key]["fds"]],
                    ok=net <= limit,
                )  # fmt: skip
            out.append(entry)
        return out

    def data_growth_mb(self, a: Dict[str, Any], b: Dict[str, Any]) -> float:
        """Bytes the session holds by design that grew between samples a and b: replay buffer
        (GetStats) and the trainer's frame cache (2 images x 3 x W x H bytes per label, up to
        the server's --training-frame-cache-mib, 64 MiB by default)."""
        sa, sb = a.get("session"), b.get("session")
        if not sa or not sb:
            return 0.0
        pair = 2 * 3 * self.args.input_side * self.args.input_side
        cache = 64 * MIB
        replay = sb["replay_bytes"] - sa["replay_bytes"]
        labels = min(sb["labels_loaded"] * pair, cache) - min(sa["labels_loaded"] * pair, cache)
        return (replay + labels) / MIB

    def latency_summary(self, duration: float) -> Dict[str, Any]:
        assert self.load is not None
        args = self.args
        begin = min(args.warmup, duration / 3)
        third = (duration - begin) / 3
        parts: Dict[str, List[float]] = {"first": [], "middle": [], "last": []}
        excluded = 0
        for t, latency, _ in self.load.latencies:
            if t < begin:
                continue
            if self.in_restart_window(t):
                excluded += 1
                continue
            name = "first" if t < begin + third else "middle" if t < begin + 2 * third else "last"
            parts[name].append(latency)
        out: Dict[str, Any] = {"thirds_s": [round(begin, 1), round(begin + third, 1),
                                            round(begin + 2 * third, 1), round(duration, 1)],
                               "requests_in_restart_windows_left_out": excluded}  # fmt: skip
        for name, values in parts.items():
            out[name] = {"requests": len(values), "p50_ms": ms(percentile(values, 50)),
                         "p99_ms": ms(percentile(values, 99)),
                         "max_ms": ms(max(values) if values else None)}  # fmt: skip
        for name, (lo, hi) in (("first", (begin, begin + third)),
                               ("middle", (begin + third, begin + 2 * third)),
                               ("last", (begin + 2 * third, duration + 60))):
            p99s = [s["streams"]["p99_ms"] for s in self.samples
                    if lo <= s["t"] - self.args.sample_every and s["t"] <= hi
                    and s["streams"]["p99_ms"] is not None
                    and not self.in_restart_window(s["t"] - self.args.sample_every)
                    and not self.in_restart_window(s["t"])]  # fmt: skip
            out[name]["window_p99_median_ms"] = percentile(p99s, 50)
            out[name]["window_p99_max_ms"] = max(p99s) if p99s else None
        first, last = out["first"]["p99_ms"], out["last"]["p99_ms"]
        out["p99_ratio_last_to_first"] = round(last / first, 3) if first and last else None
        out["ok"] = bool(first and last and last <= args.p99_ratio * first)
        return out

    def error_summary(self) -> Dict[str, Any]:
        assert self.load is not None
        documented: Counter = Counter()
        undocumented: Counter = Counter()
        examples: List[Dict[str, Any]] = []
        messages: Counter = Counter()  # of the documented ones
        for e in self.load.errors:
            if e["code"] == "UNAVAILABLE" and self.in_restart_window(e["t"]):
                documented[e["code"]] += 1
                messages[e["message"][:120]] += 1
            else:
                undocumented[e["code"]] += 1
                if len(examples) < 20:
                    examples.append(e)
        monitor_doc: Counter = Counter()
        monitor_undoc: Counter = Counter()
        for e in self.monitor_errors:
            ok = e["code"] == "UNAVAILABLE" and self.in_restart_window(e["t"])
            (monitor_doc if ok else monitor_undoc)[e["code"]] += 1
        item_codes = Counter(e["code"] for e in self.load.item_errors)
        # Per restart and stream: its errors, and when it was answered again (the first
        # answer to a request sent after its first error there).
        recovery = []
        grace = self.args.reconnect_grace
        for a, b in self.restart_windows:
            per_stream = []
            for s in self.load.states:
                fails = [e for e in self.load.errors if e["stream"] == s.index
                         and a - 0.5 <= e["t"] <= b + grace]  # fmt: skip
                ok_t = None
                if fails:
                    first_fail = min(e["t"] for e in fails)
                    ok_t = min((t + lat for t, lat, i in self.load.latencies
                                if i == s.index and t > first_fail), default=None)  # fmt: skip
                per_stream.append({
                    "stream": s.index, "errors": len(fails),
                    "codes": dict(Counter(e["code"] for e in fails)),
                    "first_error_s_after_sigterm": round(min(e["t"] for e in fails) - a, 2)
                    if fails else None,
                    "answered_again_s_after_sigterm": None if ok_t is None else round(ok_t - a, 2),
                    "answered_again_s_after_serving": None if ok_t is None else round(ok_t - b, 2),
                    "recovered": not fails or (ok_t is not None and ok_t <= b + grace),
                })  # fmt: skip
            recovery.append({"sigterm_t": a, "serving_t": b, "per_stream": per_stream})
        unrecovered = [p["stream"] for r in recovery for p in r["per_stream"] if not p["recovered"]]
        streams = []
        for s in self.load.states:
            streams.append({"stream": s.index, "requests": s.requests, "frames": s.frames,
                            "reconnects": s.reconnects, "last_ok_t": round(s.last_ok, 1),
                            "fatal": s.fatal})  # fmt: skip
        end_t = max((t for t, _, _ in self.load.latencies), default=0.0)
        stale = [s["stream"] for s in streams if s["last_ok_t"] < end_t - 30 or s["fatal"]]
        return {
            "stream_errors_documented": dict(documented),
            "stream_errors_documented_messages": dict(messages.most_common(10)),
            "stream_errors_undocumented": dict(undocumented),
            "undocumented_examples": examples,
            "item_errors": dict(item_codes),
            "item_error_examples": self.load.item_errors[:10],
            "monitor_errors_documented": dict(monitor_doc),
            "monitor_errors_undocumented": dict(monitor_undoc),
            "monitor_error_examples": [e for e in self.monitor_errors][:10],
            "restart_windows": recovery,
            "streams": streams,
            "streams_stalled": stale,
            "streams_not_recovered_after_restart": unrecovered,
            "ok": not undocumented and not item_codes and not stale and not unrecovered,
        }

    def log_events(self, child_name: str) -> Dict[str, Any]:
        """The warning and error lines of a child's log (all its processes), by event and
        error code; documented: the labeler's lease/ingest/give-back calls failing
        UNAVAILABLE inside a server-restart window."""
        path = self.dir / f"{child_name}.log"
        documented: Counter = Counter()
        undocumented: Counter = Counter()
        examples: List[str] = []
        try:
            lines = path.read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        for line in lines:
            try:
                entry = json.loads(line)
            except ValueError:
                undocumented["unparsed line"] += 1
                continue
            if entry.get("level") not in ("warning", "error"):
                continue
            error = str(entry.get("error", ""))
            code = error.split(":", 1)[0] if error else ""
            key = f"{entry.get('level')} {entry.get('event')}" + (f" {code}" if code else "")
            t = entry.get("ts_ms", 0) / 1000.0 - self.wall_t0
            if (child_name == "labeler" and code == "UNAVAILABLE"
                    and entry.get("event") in ("lease_failed", "ingest_failed",
                                               "fail_queries_failed")
                    and self.in_restart_window(t)):  # fmt: skip
                documented[key] += 1
            else:
                undocumented[key] += 1
                if len(examples) < 10:
                    examples.append(line[:400])
        return {"documented": dict(documented), "undocumented": dict(undocumented),
                "undocumented_examples": examples}  # fmt: skip

    def label_check(self) -> Dict[str, Any]:
        assert self.proxy is not None
        db = self.dir / "ar3l.db"
        wal = Path(f"{db}-wal")
        wal_bytes = wal.stat().st_size if wal.exists() else None  # before we open it
        conn = open_readonly(db, self.dir)
        try:
            rows = {r[0]: (r[1], r[2]) for r in conn.execute(
                "SELECT id, query_id, label FROM labels WHERE session_id = ?", (self.session_id,))}  # fmt: skip
            all_labels = conn.execute("SELECT count(*) FROM labels").fetchone()[0]
            status = dict(conn.execute(
                "SELECT status, count(*) FROM queries WHERE session_id = ? GROUP BY status",
                (self.session_id,)).fetchall())  # fmt: skip
            labelled_queries = {r[0] for r in conn.execute(
                "SELECT id FROM queries WHERE session_id = ? AND status = 'labelled'",
                (self.session_id,))}  # fmt: skip
            integrity = conn.execute("PRAGMA integrity_check").fetchone()[0]
            frames_stored = conn.execute("SELECT count(*) FROM frames").fetchone()[0]
        finally:
            conn.close()
        missing, different = [], []
        for label_id, (query_id, label, _t) in sorted(self.proxy.accepted.items()):
            row = rows.get(label_id)
            if row is None:
                missing.append(label_id)
            elif row != (query_id, label) or query_id not in labelled_queries:
                different.append({"label_id": label_id, "acknowledged": [query_id, label],
                                  "stored": list(row)})  # fmt: skip
        query_of_row = {q for q, _ in rows.values() if q is not None}
        dup_missing = sorted({q for q in self.proxy.duplicates if q not in query_of_row})
        server_accepted = [r.get("final_labels_accepted") for r in self.server_runs]
        counted = sum(int(x or 0) for x in server_accepted)
        unacknowledged = sorted(set(rows) - set(self.proxy.accepted))
        one_to_one = query_of_row == labelled_queries and len(query_of_row) == len(
            [q for q, _ in rows.values() if q is not None])
        ok = (not missing and not different and not dup_missing and counted <= len(rows)
              and one_to_one and integrity == "ok" and not self.proxy.accepted_twice
              and None not in server_accepted)  # fmt: skip
        return {
            "acknowledged": len(self.proxy.accepted),
            "acknowledged_present": len(self.proxy.accepted) - len(missing) - len(different),
            "acknowledged_missing": missing[:50],
            "acknowledged_missing_count": len(missing),
            "acknowledged_different": different[:20],
            "label_ids_acknowledged_twice": self.proxy.accepted_twice[:20],
            "duplicate_answers": len(self.proxy.duplicates),
            "duplicate_queries_without_label": dup_missing[:20],
            "rejected_answers": len(self.proxy.rejected),
            "rejected_examples": self.proxy.rejected[:10],
            "server_metric_accepted_per_process": server_accepted,
            "server_metric_accepted_total": counted,
            "labels_in_database": len(rows),
            "labels_in_database_all_sessions": all_labels,
            "labels_in_database_not_acknowledged": len(unacknowledged),
            "queries_by_status": status,
            "labelled_queries_match_labels": one_to_one,
            "frames_stored": frames_stored,
            "integrity_check": integrity,
            "wal_bytes_after_stop": wal_bytes,
            "proxy_calls": {f"{m} {c}": n for (m, c), n in sorted(self.proxy.calls.items())},
            "ok": ok,
        }

    def analyse(self, duration: float) -> Dict[str, Any]:
        args = self.args
        server_rss = self.rss_summary("server", self.server_runs)
        labeler_rss = self.rss_summary("labeler", self.labeler_runs)
        latency = self.latency_summary(duration)
        errors = self.error_summary()
        errors["server_log"] = self.log_events("reward-server")
        errors["labeler_log"] = self.log_events("labeler")
        logs_ok = not errors["server_log"]["undocumented"] and not errors["labeler_log"]["undocumented"]
        labels = self.label_check()
        exits_ok = all(r.get("exit_code") == 0 for r in self.server_runs) and (
            self.labeler_runs[-1].get("exit_code") == 0)
        rss_ok = all(r.get("ok", True) for r in server_rss + labeler_rss) and any(
            "ok" in r for r in server_rss)
        frames = sum(s.frames for s in self.load.states) if self.load else 0
        checks = {
            "rss_flat": rss_ok,
            "no_undocumented_errors": (errors["ok"] and not errors["monitor_errors_undocumented"]
                                       and logs_ok),
            "acknowledged_labels_present": labels["ok"],
            "p99_stable": latency["ok"],
            "clean_exits": exits_ok,
        }
        return {
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "duration_s": round(duration, 1),
            "frames": frames,
            "frames_per_s": round(frames / duration, 1),
            "events": self.events,
            "server_processes": self.server_runs,
            "labeler_processes": self.labeler_runs,
            "rss": {"server": server_rss, "labeler": labeler_rss,
                    "curve_t_server_labeler_mb": [[s["t"], s["server"]["rss_mb"],
                                                   s["labeler"]["rss_mb"]] for s in self.samples]},
            "latency": latency,
            "errors": errors,
            "labels": labels,
            "checks": checks,
            "ok": all(checks.values()),
            "samples": self.samples,
        }


def open_readonly(db: Path, scratch: Path) -> sqlite3.Connection:
    """The database read-only (immutable: the server has exited, so no -shm/-wal is made);
    if a WAL is left over (it should not be after a clean stop), a copy of the files is opened
    instead, so the original is never written."""
    try:
        if Path(f"{db}-wal").exists():
            raise sqlite3.OperationalError("a WAL is left over")
        conn = sqlite3.connect(f"file:{db}?mode=ro&immutable=1", uri=True)
        conn.execute("SELECT count(*) FROM labels").fetchone()
        return conn
    except sqlite3.Error:
        copy = scratch / "check-copy"
        copy.mkdir(exist_ok=True)
        for suffix in ("", "-wal"):
            if Path(f"{db}{suffix}").exists():
                shutil.copy2(f"{db}{suffix}", copy / f"ar3l.db{suffix}")
        return sqlite3.connect(str(copy / "ar3l.db"))


# ---- report ----------------------------------------------------------------------------------


def table(result: Dict[str, Any]) -> str:
    lines = [f"soak: {result['duration_s'] / 60:.1f} min, {result['frames']} frames "
             f"({result['frames_per_s']} frames/s), events: " +
             ", ".join(f"{e['event']}@{e['t']:.0f}s" for e in result["events"])]  # fmt: skip
    lines.append("")
    lines.append(f"{'process':<10}{'pid':>8}  {'from-to s':>11}  {'RSS start/mid/end MiB':>22}  "
                 f"{'growth':>7}  {'net':>6}  {'limit':>6}  {'MiB/10min':>9}  ok")  # fmt: skip
    for key in ("server", "labeler"):
        for r in result["rss"][key]:
            if "rss_start_mb" not in r:
                lines.append(f"{key:<10}{r['pid']:>8}  (too short after warm-up: "
                             f"{r['samples_after_warmup']} samples, peak {r['rss_peak_mb']} MiB)")  # fmt: skip
                continue
            span = f"{r['window_s'][0]:.0f}-{r['window_s'][1]:.0f}"
            rss = f"{r['rss_start_mb']:.0f}/{r['rss_middle_mb']:.0f}/{r['rss_end_mb']:.0f}"
            lines.append(f"{key:<10}{r['pid']:>8}  {span:>11}  {rss:>22}  {r['growth_mb']:>+7.1f}  "
                         f"{r['net_growth_mb']:>+6.1f}  {r['limit_mb']:>6.1f}  "
                         f"{r['slope_mb_per_10min']:>+9.2f}  {'yes' if r['ok'] else 'NO'}")  # fmt: skip
    lat = result["latency"]
    lines.append("")
    lines.append("latency p50/p99 ms: " + ", ".join(
        f"{n} third {lat[n]['p50_ms']}/{lat[n]['p99_ms']} ({lat[n]['requests']} requests)"
        for n in ("first", "middle", "last")) + f"; p99 last/first {lat['p99_ratio_last_to_first']}")  # fmt: skip
    e = result["errors"]
    lines.append(f"stream errors: documented {e['stream_errors_documented'] or 0}, undocumented "
                 f"{e['stream_errors_undocumented'] or 0}, per-item {e['item_errors'] or 0}, "
                 f"monitor documented {e['monitor_errors_documented'] or 0} / undocumented "
                 f"{e['monitor_errors_undocumented'] or 0}")  # fmt: skip
    for name in ("server_log", "labeler_log"):
        lines.append(f"{name.replace('_', ' ')} warnings/errors: documented "
                     f"{e[name]['documented'] or 0}, undocumented {e[name]['undocumented'] or 0}")
    lb = result["labels"]
    lines.append(f"labels: {lb['acknowledged']} acknowledged, {lb['acknowledged_present']} "
                 f"present, {lb['acknowledged_missing_count']} missing; {lb['labels_in_database']} "
                 f"in the database; server metric ACCEPTED {lb['server_metric_accepted_per_process']} "
                 f"= {lb['server_metric_accepted_total']}; {lb['duplicate_answers']} DUPLICATE, "
                 f"{lb['rejected_answers']} REJECTED; integrity {lb['integrity_check']}; "
                 f"queries {lb['queries_by_status']}")  # fmt: skip
    lines.append("checks: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}"
                                        for k, v in result["checks"].items()))  # fmt: skip
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    args = parse_args(argv)
    for entry in (REPO / "clients" / "python", args.build.resolve() / "python"):
        if str(entry) not in sys.path:
            sys.path.insert(0, str(entry))
    stop_on_signals()
    soak: Optional[Soak] = None
    result: Optional[Dict[str, Any]] = None
    try:
        soak = Soak(args)
        result = soak.run()
    except DemoError as error:
        print(f"soak: {error}", file=sys.stderr)
        return 2
    except Interrupted:
        print("soak: interrupted", file=sys.stderr)
        return 130
    finally:
        if soak is not None:
            soak.teardown()
            keep = args.keep_dir or result is None or not result["ok"]
            if keep:
                print(f"soak: database and logs kept in {soak.dir}", file=sys.stderr)
            else:
                shutil.rmtree(soak.dir, ignore_errors=True)
    assert result is not None and soak is not None
    result["directory"] = str(soak.dir) if (args.keep_dir or not result["ok"]) else None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print()
    print(table(result))
    print(f"\nresults: {args.out}")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
