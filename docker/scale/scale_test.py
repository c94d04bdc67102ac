#!/usr/bin/python3
"""`make scale-test`: three reward-server replicas behind nginx routing by session, labelled
by one labeler that pulls from all three, as a running stack (docs/scaling.md).

  scale_test.py [--out FILE] [--throughput-steps N] [--keep]

The stack runs as processes on this machine: build/services/reward/server/ar3l-reward-server
(x3, each with its own database and metrics port), Debian's nginx with the config that
docker/scale/render-proxy-config writes from docker/scale/nginx.conf.in (the same template as
the proxy of docker/compose.scale.yaml and docker/k8s/), and ar3l-labeler serve with
--reward-server once per replica.

Phases, each timed (the timeline is printed and written to --out as JSON):
  1. up: replicas, proxy and labeler; every replica healthy through the proxy.
  2. routing: 12 sessions created through the proxy (ids scale-00 .. scale-11, and one with
     an empty id, which the client names itself); each replica's ListSessions, read directly,
     must hold exactly the sessions the proxy's hash assigns it, and every replica some.
  3. load: one trainer thread per session through the proxy (4 RingWorld envs, ComputeRewards
     per step, ground truth for the scripted teacher) while the labeler labels, until every
     session has labels and a trained model.
  4. kill: SIGKILL of replica 1. Every call for its sessions must fail with UNAVAILABLE within
     --fail-fast-s (measured: kill to first error, slowest failing call); the other replicas'
     sessions must see no error at all and keep getting rewards.
  5. restart: replica 1 again on its database. Its sessions must come back with at least the
     labels they had acknowledged before the kill (read from the replica just before it) and
     a model version restored from a checkpoint, take rewards again through the proxy, and
     get new labels from the labeler (which reconnects by itself).
  6. throughput (--throughput-steps, 0 = skip): aggregate frames/s of 3 ar3l-cpp-trainer
     processes on 3 replicas through the proxy against 1 on 1 replica directly (16 envs each,
     a RewardStream), interleaved twice, with each replica's CPU seconds.
Everything is torn down at the end, also on failure or Ctrl-C. Exit 0 when every check
passed; otherwise `scale-test: FAILED: ...` and exit 1.

Needs PYTHONPATH=<generated stubs>:clients/python (the Makefile sets it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import grpc
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "examples" / "ringworld"))

import ar3l  # noqa: E402
from ringworld_env import POSITIONS, render_position  # noqa: E402

REPLICAS = 3
SESSIONS = 12
VICTIM = 1
GOAL = "Keep moving clockwise around the ring."
SIDE = 84
# How long a SIGKILLed replica may take to be gone (reaped, its sockets closed). The kernel's
# teardown, not the product: 0.05-0.8 s here typically, 4.6 s once on this loaded 2-core VM.
REAP_TIMEOUT_S = 30.0


class Failed(Exception):
    pass


def log(message: str) -> None:
    print(f"scale-test: {message}", flush=True)


def check(condition: bool, message: str) -> None:
    if not condition:
        raise Failed(message)


def murmur_hash2(data: bytes) -> int:
    """nginx's ngx_murmur_hash2 (src/core/ngx_murmurhash.c), which split_clients uses."""
    m, h, n = 0x5BD1E995, len(data), len(data)
    i = 0
    while n >= 4:
        k = int.from_bytes(data[i:i + 4], "little")
        k = (k * m) & 0xFFFFFFFF
        k ^= k >> 24
        k = (k * m) & 0xFFFFFFFF
        h = ((h * m) & 0xFFFFFFFF) ^ k
        i, n = i + 4, n - 4
    if n == 3:
        h ^= data[i + 2] << 16
    if n >= 2:
        h ^= data[i + 1] << 8
    if n >= 1:
        h ^= data[i]
        h = (h * m) & 0xFFFFFFFF
    h ^= h >> 13
    h = (h * m) & 0xFFFFFFFF
    h ^= h >> 15
    return h


def owner(session_id: str, replicas: int = REPLICAS) -> int:
    """The replica the proxy sends `session_id` to: nginx's split_clients over `replicas` equal
    parts of 1/100 % (docker/scale/render-proxy-config), bucket bounds sum * 0xffffffff / 10000."""
    h = murmur_hash2(session_id.encode())
    share, total = 10000 // replicas, 0
    for i in range(replicas - 1):
        total += share
        if h < total * 0xFFFFFFFF // 10000:
            return i
    return replicas - 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(what: str, predicate: Callable[[], bool], timeout: float, period: float = 0.2):
    deadline = time.monotonic() + timeout
    while True:
        try:
            if predicate():
                return
        except Exception:  # noqa: BLE001 - not up yet
            pass
        if time.monotonic() > deadline:
            raise Failed(f"{what}: not within {timeout:.0f} s")
        time.sleep(period)


def serving(address: str) -> bool:
    with ar3l.RewardClient(address, timeout=2.0) as client:
        return client.health_check("ar3l.v1.RewardService") == "SERVING"


def process_cpu_seconds(pid: int) -> float:
    """utime + stime of a process (its threads included) from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---- the stack ------------------------------------------------------------------------------
class HostStack:
    """The stack as processes on this machine."""

    def __init__(self, build: Path, work: Path) -> None:
        self.build = build
        self.work = work
        self.grpc_ports = [free_port() for _ in range(REPLICAS)]
        self.metrics_ports = [free_port() for _ in range(REPLICAS)]
        self.proxy_port = free_port()
        self.replicas: List[Optional[subprocess.Popen]] = [None] * REPLICAS
        self.others: List[subprocess.Popen] = []
        self.logs: List[Any] = []

    @property
    def proxy(self) -> str:
        return f"127.0.0.1:{self.proxy_port}"

    def replica(self, i: int) -> str:
        return f"127.0.0.1:{self.grpc_ports[i]}"

    def _spawn(self, name: str, argv: List[str]) -> subprocess.Popen:
        out = open(self.work / f"{name}.log", "ab")
        self.logs.append(out)
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=self.work)

    def start_replica(self, i: int) -> None:
        data = self.work / f"reward-{i}"
        data.mkdir(exist_ok=True)
        self.replicas[i] = self._spawn(f"reward-{i}", [
            str(self.build / "services/reward/server/ar3l-reward-server"),
            "--listen", self.replica(i), "--db", str(data / "ar3l.db"),
            "--metrics-listen", f"127.0.0.1:{self.metrics_ports[i]}"])  # fmt: skip

    def up(self) -> None:
        nginx = shutil.which("nginx") or "/usr/sbin/nginx"
        check(Path(nginx).exists(), "nginx not installed (scripts/install-deps --scale)")
        for i in range(REPLICAS):
            self.start_replica(i)
        run_dir = self.work / "proxy"
        for sub in ("body", "proxy", "fastcgi", "uwsgi", "scgi"):
            (run_dir / sub).mkdir(parents=True, exist_ok=True)
            (run_dir / sub).chmod(0o777)  # nginx's workers drop root, if it had it
        cfg = self.work / "nginx.conf"
        subprocess.run([sys.executable, str(REPO / "docker/scale/render-proxy-config"),
                        "--listen", self.proxy, "--run-dir", str(run_dir), "--out", str(cfg)]
                       + [self.replica(i) for i in range(REPLICAS)], check=True)  # fmt: skip
        proxy_argv = [nginx, "-e", "stderr", "-c", str(cfg)]
        subprocess.run(proxy_argv + ["-t", "-q"], check=True)
        labeler = [str(self.build / "services/labeler/ar3l-labeler"), "serve",
                   "--backend", "scripted", "--scripted-cyclic-period", str(POSITIONS),
                   "--listen", "off", "--db", "off", "--lease-wait-ms", "500",
                   "--labeler-id", "scale-labeler"]  # fmt: skip
        for i in range(REPLICAS):
            labeler += ["--reward-server", self.replica(i)]
        for i in range(REPLICAS):
            wait_for(f"replica {i} serving", lambda i=i: serving(self.replica(i)), 60)
        self.others.append(self._spawn("proxy", proxy_argv))
        self.others.append(self._spawn("labeler", labeler))

    def kill(self, i: int) -> None:
        process = self.replicas[i]
        assert process is not None
        process.send_signal(signal.SIGKILL)
        try:
            process.wait(timeout=REAP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise Failed(f"replica {i} not gone {REAP_TIMEOUT_S} s after SIGKILL") from None

    def restart(self, i: int) -> None:
        self.start_replica(i)

    def cpu_seconds(self) -> List[float]:
        """CPU seconds of the replicas, then of the proxy (nginx's master and its worker)."""
        pids = [p.pid for p in self.replicas] + [self.others[0].pid]
        result = [process_cpu_seconds(pid) for pid in pids]
        children = Path(f"/proc/{pids[-1]}/task/{pids[-1]}/children").read_text().split()
        result[-1] += sum(process_cpu_seconds(int(c)) for c in children)
        return result

    def alive(self) -> List[str]:
        dead = [f"reward-{i}" for i, p in enumerate(self.replicas) if p and p.poll() is not None]
        dead += [p.args[0] for p in self.others if p.poll() is not None]
        return dead

    def down(self) -> None:
        for process in [p for p in self.replicas if p] + self.others:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in [p for p in self.replicas if p] + self.others:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for out in self.logs:
            out.close()

    def tail_logs(self) -> None:
        for path in sorted(self.work.glob("*.log")):
            lines = path.read_text(errors="replace").splitlines()[-12:]
            print(f"---- {path.name}\n" + "\n".join(lines), file=sys.stderr)


class PodmanStack:
    """The stack of docker/compose.scale.yaml in containers (podman-compose, project
    ar3l-scale), its ports published on loopback. The images must exist: ar3l-reward-server
    and ar3l-labeler (scripts/container-test builds them), ar3l-proxy (scripts/scale-test)."""

    PROJECT = "ar3l-scale"

    def __init__(self, build: Path, work: Path, port_base: int) -> None:
        self.build = build
        self.work = work
        self.proxy_port = port_base + 51
        self.grpc_ports = [port_base + 52 + i for i in range(REPLICAS)]
        self.metrics_ports = [port_base + 470 + i for i in range(REPLICAS)]
        self.env = dict(os.environ, AR3L_BIND="127.0.0.1", AR3L_SCALE_PORT=str(self.proxy_port),
                        AR3L_SCRIPTED_CYCLIC_PERIOD=str(POSITIONS))  # fmt: skip
        for i in range(REPLICAS):
            self.env[f"AR3L_SCALE_PORT_{i}"] = str(self.grpc_ports[i])
            self.env[f"AR3L_SCALE_METRICS_PORT_{i}"] = str(self.metrics_ports[i])
        self.env.pop("AR3L_AUTH_TOKEN", None)
        self.compose_log = open(work / "compose.log", "ab")

    @property
    def proxy(self) -> str:
        return f"127.0.0.1:{self.proxy_port}"

    def replica(self, i: int) -> str:
        return f"127.0.0.1:{self.grpc_ports[i]}"

    def compose(self, *argv: str) -> None:
        subprocess.run(["podman-compose", "-p", self.PROJECT, "-f",
                        str(REPO / "docker/compose.scale.yaml"), *argv], env=self.env,
                       stdout=self.compose_log, stderr=subprocess.STDOUT, check=True)  # fmt: skip

    def container(self, service: str) -> str:
        out = subprocess.run(
            ["podman", "ps", "-a", "--filter", f"label=com.docker.compose.project={self.PROJECT}",
             "--filter", f"label=com.docker.compose.service={service}", "--format", "{{.Names}}"],
            capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
        check(len(out) == 1, f"containers of {service}: {out}")
        return out[0]

    def up(self) -> None:
        self.down(quiet=True)  # leftovers of an interrupted run
        self.compose("up", "-d")
        for i in range(REPLICAS):
            wait_for(f"replica {i} serving", lambda i=i: serving(self.replica(i)), 120)

    def kill(self, i: int) -> None:
        name = self.container(f"reward-{i}")
        subprocess.run(["podman", "kill", "--signal", "KILL", name], check=True,
                       stdout=subprocess.DEVNULL)  # fmt: skip
        subprocess.run(["podman", "wait", name], check=True, stdout=subprocess.DEVNULL,
                       timeout=REAP_TIMEOUT_S)  # fmt: skip

    def restart(self, i: int) -> None:
        subprocess.run(["podman", "start", self.container(f"reward-{i}")], check=True,
                       stdout=subprocess.DEVNULL)  # fmt: skip

    def cpu_seconds(self) -> List[float]:
        """CPU seconds of the replicas' server processes (the containers' PID 1)."""
        result = []
        for i in range(REPLICAS):
            pid = subprocess.run(["podman", "inspect", "--format", "{{.State.Pid}}",
                                  self.container(f"reward-{i}")], capture_output=True,
                                 text=True, check=True).stdout.strip()  # fmt: skip
            result.append(process_cpu_seconds(int(pid)))
        return result

    def alive(self) -> List[str]:
        dead = []
        for service in [f"reward-{i}" for i in range(REPLICAS)] + ["proxy", "labeler"]:
            state = subprocess.run(["podman", "inspect", "--format", "{{.State.Status}}",
                                    self.container(service)], capture_output=True,
                                   text=True).stdout.strip()  # fmt: skip
            if state != "running":
                dead.append(f"{service} ({state})")
        return dead

    def down(self, quiet: bool = False) -> None:
        try:
            self.compose("down", "-v")
        except subprocess.CalledProcessError:
            if not quiet:
                log("podman-compose down failed (see compose.log)")
        for volume in [f"reward-data-{i}" for i in range(REPLICAS)] + ["labeler-data"]:
            subprocess.run(["podman", "volume", "rm", "-f", f"{self.PROJECT}_{volume}"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def tail_logs(self) -> None:
        for service in [f"reward-{i}" for i in range(REPLICAS)] + ["proxy", "labeler"]:
            try:
                out = subprocess.run(["podman", "logs", "--tail", "12", self.container(service)],
                                     capture_output=True, text=True, timeout=30)  # fmt: skip
                print(f"---- {service}\n{out.stdout}{out.stderr}", file=sys.stderr)
            except Exception as error:  # noqa: BLE001
                print(f"---- {service}: {error}", file=sys.stderr)


# ---- trainers -------------------------------------------------------------------------------
class Trainer(threading.Thread):
    """Steps `envs` RingWorld envs of one session through the proxy, one ComputeRewards call per
    step, and records every call's outcome with its time."""

    FRAMES = [render_position(p, SIDE) for p in range(POSITIONS)]

    def __init__(self, address: str, session_id: str, envs: int, seed: int,
                 ground_truth: bool = True) -> None:  # fmt: skip
        super().__init__(daemon=True)
        self.client = ar3l.RewardClient(address, timeout=10.0)
        self.session_id = session_id
        self.envs = envs
        self.ground_truth = ground_truth
        self.rng = np.random.default_rng(seed)
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.frames = 0
        self.ok_calls: List[float] = []  # end times
        self.ok_starts: List[float] = []
        self.ok_latency: List[float] = []
        self.errors: List[Dict[str, Any]] = []  # {"start", "end", "code", "message"}

    def run(self) -> None:
        positions = self.rng.integers(0, POSITIONS, self.envs)
        step = 0
        while not self.stop.is_set():
            t = step % 50
            if t == 0:
                positions = self.rng.integers(0, POSITIONS, self.envs)
            else:
                positions = (positions + self.rng.integers(-1, 2, self.envs)) % POSITIONS
            start = time.monotonic()
            try:
                batch = self.client.compute_rewards(
                    self.session_id, np.stack([self.FRAMES[p] for p in positions]), steps=t,
                    episode_ids=f"ep{step // 50}",
                    ground_truth=[float(p) for p in positions] if self.ground_truth else None,
                    raise_on_item_error=True)  # fmt: skip
                end = time.monotonic()
                with self.lock:
                    self.ok_calls.append(end)
                    self.ok_starts.append(start)
                    self.ok_latency.append(end - start)
                    self.frames += len(batch.dual)
            except ar3l.AR3LError as error:
                end = time.monotonic()
                with self.lock:
                    self.errors.append({"start": start, "end": end, "code": error.code.name,
                                        "message": str(error)[:200]})  # fmt: skip
                time.sleep(0.05)  # a trainer's retry pace
            step += 1

    def finish(self) -> None:
        self.stop.set()
        self.join(timeout=30)
        self.client.close()


# ---- the checks -----------------------------------------------------------------------------
def sessions_of(address: str) -> List[str]:
    with ar3l.RewardClient(address, timeout=10.0) as client:
        return sorted(s.id for s in client.list_sessions())


def routes_to_all(proxy: str) -> bool:
    """Whether a call about a session reaches each replica through the proxy: an unknown
    session that hashes to replica i gets NOT_FOUND from replica i (UNAVAILABLE from the proxy
    while it does not count the replica as up yet)."""
    probes = {}
    for n in range(100):
        probes.setdefault(owner(f"probe-{n}"), f"probe-{n}")
    with ar3l.RewardClient(proxy, timeout=2.0) as client:
        for session_id in probes.values():
            try:
                client.get_session(session_id)
            except ar3l.AR3LError as error:
                if error.code != grpc.StatusCode.NOT_FOUND:
                    return False
    return serving(proxy)


def session_info(address: str, session_id: str) -> Any:
    with ar3l.RewardClient(address, timeout=10.0) as client:
        return client.get_session(session_id).info


def run(stack: Any, args: argparse.Namespace, timeline: List[Dict[str, Any]],
        figures: Dict[str, Any]) -> None:  # fmt: skip
    t0 = time.monotonic()

    def mark(event: str, **extra: Any) -> None:
        entry = {"t_s": round(time.monotonic() - t0, 3), "event": event, **extra}
        timeline.append(entry)
        log(f"[{entry['t_s']:8.3f} s] {event}" + (f" {extra}" if extra else ""))

    # 1. up
    stack.up()
    mark("replicas serving, labeler started")
    wait_for("the proxy routing to every replica", lambda: routes_to_all(stack.proxy), 60)
    mark("proxy up")

    # 2. routing
    proxy = ar3l.RewardClient(stack.proxy, timeout=10.0)
    config = dict(k=1, seed=7, pairs_per_1000_steps=200, updates_per_1000_steps=200,
                  replay_keep_fraction=1.0, checkpoint_every_versions=1)  # fmt: skip
    ids = [f"scale-{n:02d}" for n in range(SESSIONS - 1)]
    for session_id in ids:
        proxy.create_session(GOAL, session_id=session_id, **config)
    unnamed = proxy.create_session(GOAL, **config).id  # the client names it
    ids.append(unnamed)
    placement = {i: sessions_of(stack.replica(i)) for i in range(REPLICAS)}
    expected = {i: sorted(s for s in ids if owner(s) == i) for i in range(REPLICAS)}
    figures["placement"] = {f"replica-{i}": placement[i] for i in range(REPLICAS)}
    check(placement == expected, f"sessions on the replicas {placement}, hash says {expected}")
    check(all(placement[i] for i in range(REPLICAS)), f"a replica got no session: {placement}")
    check(len(placement[VICTIM]) < SESSIONS, "every session on the victim")
    mark("12 sessions created through the proxy, each on its hash's replica",
         per_replica=[len(placement[i]) for i in range(REPLICAS)], unnamed=unnamed)  # fmt: skip

    # 3. load
    trainers = {s: Trainer(stack.proxy, s, envs=4, seed=n) for n, s in enumerate(ids)}
    for trainer in trainers.values():
        trainer.start()

    def all_trained() -> bool:
        infos = [proxy.get_session(s).info for s in ids]
        return all(i.counters.labels > 0 and i.model_version > 0 for i in infos)

    wait_for("labels and a trained model in every session", all_trained, args.load_timeout, 1.0)
    mark("every session labelled and trained through the proxy")
    time.sleep(args.steady_s)
    victims = placement[VICTIM]
    survivors = [s for s in ids if s not in victims]
    before = {s: session_info(stack.replica(VICTIM), s) for s in victims}
    labels_before = {s: int(before[s].counters.labels) for s in victims}
    versions_before = {s: int(before[s].model_version) for s in victims}
    errors_before = {s: len(trainers[s].errors) for s in ids}
    check(not any(errors_before.values()), f"errors before the kill: {errors_before}")

    # 4. kill
    kill_at = time.monotonic()
    stack.kill(VICTIM)
    # The kill returns once the process is reaped: its sockets close during that teardown, and
    # until then a call to it waits like a call to a slow server. The fail-fast bound is on
    # what follows: how long a call waits once the replica is gone.
    gone_at = time.monotonic()
    mark(f"SIGKILL replica {VICTIM}", sessions=victims,
         reaped_after_s=round(gone_at - kill_at, 3))  # fmt: skip
    time.sleep(args.down_s)
    first_error = {}
    for s in victims:
        with trainers[s].lock:
            errs = [e for e in trainers[s].errors if e["end"] >= kill_at]
            ok_after = [t for t in trainers[s].ok_starts if t > gone_at]
        check(errs, f"session {s} of the dead replica got no error in {args.down_s} s")
        codes = sorted({e["code"] for e in errs})
        check(codes == ["UNAVAILABLE"], f"session {s}: errors {codes}, want UNAVAILABLE only: "
                                        f"{[e for e in errs if e['code'] != 'UNAVAILABLE'][:2]}")
        worst = max(errs, key=lambda e: e["end"] - max(e["start"], gone_at))
        slowest = worst["end"] - max(worst["start"], gone_at)
        check(slowest <= args.fail_fast_s,
              f"session {s}: a failing call waited {slowest:.2f} s (> {args.fail_fast_s} s) "
              f"after the replica was gone, sent {worst['start'] - kill_at:+.3f} s after the "
              f"kill: {worst['message']}")  # fmt: skip
        check(not ok_after, f"session {s} got rewards while its replica was dead")
        first_error[s] = {"after_kill_s": round(errs[0]["end"] - kill_at, 3),
                          "after_gone_s": round(errs[0]["end"] - gone_at, 3),
                          "slowest_failing_call_after_gone_s": round(slowest, 3),
                          "slowest_failing_call_s": round(max(e["end"] - e["start"]
                                                              for e in errs), 3),
                          "errors": len(errs), "message": errs[0]["message"]}  # fmt: skip
    figures["dead_replica_sessions"] = first_error
    mark("the dead replica's sessions fail fast with UNAVAILABLE",
         first_error_after_kill_s=max(v["after_kill_s"] for v in first_error.values()),
         slowest_failing_call_s=max(v["slowest_failing_call_s"] for v in first_error.values()),
         slowest_failing_call_after_gone_s=max(
             v["slowest_failing_call_after_gone_s"] for v in first_error.values()))
    for s in survivors:
        with trainers[s].lock:
            errs = trainers[s].errors[errors_before[s]:]
            ok_after = [t for t in trainers[s].ok_calls if t > kill_at]
        check(not errs, f"session {s} (replica {owner(s)}) got errors while replica "
                        f"{VICTIM} was dead: {errs[:2]}")  # fmt: skip
        check(len(ok_after) > 0, f"session {s} got no rewards while replica {VICTIM} was dead")
    mark("the other replicas' sessions kept getting rewards, no error",
         calls=sum(len([t for t in trainers[s].ok_calls if t > kill_at]) for s in survivors))

    # 5. restart
    restart_at = time.monotonic()
    stack.restart(VICTIM)
    wait_for(f"replica {VICTIM} serving again", lambda: serving(stack.replica(VICTIM)), 60, 0.05)
    mark(f"replica {VICTIM} serving again on its database",
         restart_to_serving_s=round(time.monotonic() - restart_at, 3))  # fmt: skip

    def rewards_again() -> bool:
        with_ok = 0
        for s in victims:
            with trainers[s].lock:
                with_ok += any(t > restart_at for t in trainers[s].ok_calls)
        return with_ok == len(victims)

    wait_for("rewards again for every session of the restarted replica", rewards_again, 30, 0.05)
    mark("its sessions get rewards through the proxy again",
         restart_to_rewards_s=round(time.monotonic() - restart_at, 3))  # fmt: skip
    recovered = {}
    for s in victims:
        info = session_info(stack.replica(VICTIM), s)
        labels, version = int(info.counters.labels), int(info.model_version)
        check(labels >= labels_before[s], f"session {s}: {labels} labels after the restart, "
                                          f"{labels_before[s]} acknowledged before the kill")
        check(version >= 1, f"session {s}: no model restored from a checkpoint")
        recovered[s] = {"labels_before_kill": labels_before[s], "labels_after_restart": labels,
                        "version_before_kill": versions_before[s],
                        "version_after_restart": version}  # fmt: skip
    figures["restarted_sessions"] = recovered
    mark("every acknowledged label and a checkpointed model back", sessions=recovered)

    def labelled_again() -> bool:
        return all(int(session_info(stack.replica(VICTIM), s).counters.labels)
                   > recovered[s]["labels_after_restart"] for s in victims)  # fmt: skip

    wait_for("new labels on the restarted replica", labelled_again, 60, 0.5)
    mark("the labeler labels the restarted replica's sessions again")
    end = time.monotonic()
    for s in survivors:
        late = trainers[s].errors[errors_before[s]:]
        check(not late, f"session {s}: errors during the restart: {late[:2]}")
    for trainer in trainers.values():
        trainer.finish()
    figures["load_calls_ok"] = sum(len(t.ok_calls) for t in trainers.values())
    latencies = sorted(x for t in trainers.values() for x in t.ok_latency)
    figures["load_call_latency_s"] = {
        "p50": round(latencies[len(latencies) // 2], 4),
        "p99": round(latencies[int(len(latencies) * 0.99)], 4), "max": round(latencies[-1], 4)}
    figures["load_frames_per_s"] = round(
        sum(t.frames for t in trainers.values()) / max(end - t0, 1e-9), 1)
    check(not stack.alive(), f"processes died: {stack.alive()}")
    mark("survivors had no error during the whole kill and restart")
    proxy.close()

    # 6. throughput, on replicas without the load's sessions (their training would compete)
    if args.throughput_steps > 0:
        with ar3l.RewardClient(stack.proxy, timeout=30.0) as client:
            for s in ids:
                client.delete_session(s)
        figures["throughput"] = throughput(stack, args.throughput_steps, mark)


def throughput(stack: Any, steps: int, mark: Callable[..., None]) -> Dict[str, Any]:
    """Aggregate frames/s of ar3l-cpp-trainer processes (16 RingWorld envs each, a RewardStream,
    labelling its own queries): 3 trainers on 3 replicas through the proxy against 1 trainer on
    1 replica directly, interleaved twice, with each replica's CPU seconds."""
    trainer_bin = stack.build / "examples/ar3l-cpp-trainer"
    results: Dict[str, Any] = {"steps_per_trainer": steps, "envs_per_trainer": 16, "runs": []}
    names: Dict[int, int] = {}

    def session_on(replica: int) -> str:
        n = names.get(replica, 0)
        while True:
            n += 1
            if owner(f"tp-{replica}-{n}") == replica:
                names[replica] = n
                return f"tp-{replica}-{n}"

    def measure(name: str, targets: List[tuple]) -> Dict[str, Any]:
        sessions = [session_on(replica) for _, replica in targets]
        cpu0, start = stack.cpu_seconds(), time.monotonic()
        processes = [subprocess.Popen(
            [str(trainer_bin), address, "--steps", str(steps), "--envs", "16",
             "--report-every", str(10 * steps), "--session", session_id],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for (address, _), session_id in zip(targets, sessions)]  # fmt: skip
        outputs = [p.communicate(timeout=600)[0] for p in processes]
        elapsed = time.monotonic() - start
        cpu = [b - a for a, b in zip(cpu0, stack.cpu_seconds())]
        for p, out in zip(processes, outputs):
            check(p.returncode == 0 and "stream:" not in out and "request:" not in out,
                  f"throughput {name}: trainer exit {p.returncode}: {out[-400:]}")
        frames = steps * 16 * len(targets)
        # Deleted at once: a session goes on training on its backlog of labels after its
        # trainer is gone, which would load the next run's replicas.
        with ar3l.RewardClient(stack.proxy, timeout=30.0) as client:
            for session_id in sessions:
                client.delete_session(session_id)
        proxy_cpu = cpu[REPLICAS:]
        cpu = cpu[:REPLICAS]
        run = {"variant": name, "frames_per_s": round(frames / elapsed, 1),
               "seconds": round(elapsed, 2), "replica_cpu_s": [round(c, 2) for c in cpu],
               "proxy_cpu_s": round(proxy_cpu[0], 2) if proxy_cpu else None,
               "replica_cpu_ms_per_frame_served": [
                   round(1000 * c / (steps * 16), 3) if any(r == i for _, r in targets) else None
                   for i, c in enumerate(cpu)]}  # fmt: skip
        mark(f"throughput {name}", **run)
        return run

    one = [(stack.replica(0), 0)]
    three = [(stack.proxy, i) for i in range(REPLICAS)]
    for _ in range(2):
        results["runs"].append(measure("1 replica x 1 trainer", one))
        results["runs"].append(measure("3 replicas x 3 trainers", three))
    means = {}
    for name in ("1 replica x 1 trainer", "3 replicas x 3 trainers"):
        rates = [r["frames_per_s"] for r in results["runs"] if r["variant"] == name]
        means[name] = sum(rates) / len(rates)
    results["ratio_3x3_vs_1x1"] = round(means["3 replicas x 3 trainers"]
                                        / means["1 replica x 1 trainer"], 3)  # fmt: skip
    one_cpu = [r["replica_cpu_ms_per_frame_served"][0] for r in results["runs"]
               if r["variant"] == "1 replica x 1 trainer"]  # fmt: skip
    results["replica_cpu_ms_per_frame_1x1"] = round(sum(one_cpu) / len(one_cpu), 3)
    return results


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=["host", "podman"], default="host",
                   help="processes on this machine, or the containers of compose.scale.yaml")
    p.add_argument("--port-base", type=int, default=56000,
                   help="podman: the proxy on base+51, replicas base+52.., metrics base+470..")
    p.add_argument("--build", type=Path, default=REPO / "build")
    p.add_argument("--out", type=Path, default=None, help="timeline and figures as JSON")
    p.add_argument("--load-timeout", type=float, default=240.0)
    p.add_argument("--steady-s", type=float, default=3.0)
    p.add_argument("--down-s", type=float, default=4.0, help="how long replica 1 stays dead")
    # The bound of a failing call once the killed replica is gone (reaped): a call in flight
    # fails when the proxy sees the connection reset, one connecting then within nginx's
    # grpc_connect_timeout (1 s); 0.01-0.6 s here (docs/scaling.md). A hang would run into the
    # call's 10 s deadline (DEADLINE_EXCEEDED, which fails the check).
    p.add_argument("--fail-fast-s", type=float, default=5.0)
    p.add_argument("--throughput-steps", type=int, default=1000,
                   help="steps of 16 envs per trainer in the throughput phase (0 = skip it)")
    p.add_argument("--keep", action="store_true", help="keep the work directory")
    args = p.parse_args()
    args.build = args.build.resolve()  # the processes run in the work directory

    work = Path(tempfile.mkdtemp(prefix="ar3l-scale-"))
    stack = (HostStack(args.build, work) if args.mode == "host"
             else PodmanStack(args.build, work, args.port_base))  # fmt: skip
    timeline: List[Dict[str, Any]] = []
    figures: Dict[str, Any] = {}
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(130))
    ok = False
    try:
        run(stack, args, timeline, figures)
        ok = True
    except Failed as error:
        log(f"FAILED: {error}")
    except KeyboardInterrupt:
        log("FAILED: interrupted")
    except Exception as error:  # noqa: BLE001 - an unexpected failure is a failed test too
        log(f"FAILED: {type(error).__name__}: {error}")
        raise
    finally:
        if not ok:
            stack.tail_logs()
        stack.down()
        if args.out:
            args.out.write_text(json.dumps({"passed": ok, "timeline": timeline,
                                            "figures": figures}, indent=1) + "\n")  # fmt: skip
        if args.keep or not ok:
            log(f"logs in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    log("passed" if ok else "failed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
