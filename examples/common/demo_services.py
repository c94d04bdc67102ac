"""What the example jobs (`make demo`, `make cartpole`) share: a reward server and a labeler as
child processes on free loopback ports with a temporary database, and how to read them.

``config`` below is any object with the labeler fields of a demo's config: ``backend``
("scripted" or a key of :data:`VLM_BACKENDS`), ``model``, ``prompt``, ``api_key_env``,
``vlm_requests_per_minute``, ``vlm_max_queries`` and ``labeler_in_flight``.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence

#: VLM backends the labeler supports, with a default model and the key's variable.
VLM_BACKENDS: Dict[str, Dict[str, str]] = {
    "gemini": {"model": "gemini-2.0-flash", "key": "GEMINI_API_KEY"},
    "openai": {"model": "gpt-4.1-nano", "key": "OPENAI_API_KEY"},
    "anthropic": {"model": "claude-sonnet-4-5", "key": "ANTHROPIC_API_KEY"},
}


class DemoError(RuntimeError):
    """A failure the demo reports as one clear message (no traceback)."""


class Interrupted(BaseException):
    """Raised in the main thread by SIGINT/SIGTERM."""


# ---- child processes -------------------------------------------------------------------------


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """Backstop only (the demo stops its children itself): SIGKILL the child if the demo
    process dies without stopping it."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class Child:
    """One child process (reward server or labeler) with ``--port-file``."""

    def __init__(self, name: str, args: Sequence[str], directory: Path, env: Dict[str, str]):
        self.name = name
        self.port_file = directory / f"{name}.port"
        self.log_path = directory / f"{name}.log"
        self.args = [*args, "--port-file", str(self.port_file)]
        self.env = env
        self.process: Optional[subprocess.Popen] = None
        self.port = 0

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def log_tail(self, max_chars: int = 3000) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return text if len(text) <= max_chars else "..." + text[-max_chars:]

    def start(self, timeout_s: float = 30.0) -> "Child":
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(
                self.args,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,  # Ctrl-C reaches the demo, which stops us in order
                preexec_fn=_die_with_parent,
            )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = self.port_file.read_text().strip() if self.port_file.exists() else ""
            if text.isdigit() and int(text) > 0:
                self.port = int(text)
                return self
            code = self.process.poll()
            if code is not None:
                raise DemoError(
                    f"{self.name} exited with {code} before serving; its log:\n{self.log_tail()}"
                )
            time.sleep(0.02)
        raise DemoError(f"{self.name} wrote no port file within {timeout_s:.0f} s")

    def stop(self, timeout_s: float = 15.0) -> Optional[int]:
        """SIGTERM, then SIGKILL after `timeout_s`. Returns the exit code."""
        process, self.process = self.process, None
        if process is None:
            return None
        if process.poll() is None:
            try:
                process.send_signal(signal.SIGTERM)
                return process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
        return process.wait()


def find_binaries(build: Path) -> Dict[str, Path]:
    binaries = {
        "server": build / "services" / "reward" / "server" / "ar3l-reward-server",
        "labeler": build / "services" / "labeler" / "ar3l-labeler",
    }
    missing = [str(p) for p in binaries.values() if not os.access(p, os.X_OK)]
    if missing:
        raise DemoError(
            "missing binaries: " + ", ".join(missing) + "\nbuild them with `make build` "
            "(or `ninja -C build ar3l-reward-server ar3l-labeler`), or pass --build DIR"
        )
    if not (build / "python" / "ar3l_pb").is_dir():
        raise DemoError(f"missing the generated Python stubs {build}/python/ar3l_pb: `make build`")
    return binaries


def labeler_backend_args(config: Any, scripted_args: Sequence[str] = ()) -> List[str]:
    """The labeler's backend flags: the scripted teacher with `scripted_args`, or the VLM of
    ``config.backend`` with its key's variable checked here (a clear message, not a labeler
    that fails later)."""
    if config.backend == "scripted":
        return ["--backend", "scripted", *scripted_args]
    spec = VLM_BACKENDS[config.backend]
    key_env = config.api_key_env or spec["key"]
    if not os.environ.get(key_env):
        raise DemoError(
            f"VLM={config.backend} needs an API key in ${key_env} (or name another variable "
            f"with --api-key-env / API_KEY_ENV=...)"
        )
    args = [
        "--backend", config.backend,
        "--model", config.model or spec["model"],
        "--prompt", config.prompt,
        "--api-key-env", key_env,
    ]  # fmt: skip
    if config.vlm_requests_per_minute > 0:
        args += ["--requests-per-minute", str(config.vlm_requests_per_minute)]
    if config.vlm_max_queries > 0:
        args += ["--max-queries", str(config.vlm_max_queries)]
    return args


@contextlib.contextmanager
def running_services(
    config: Any,
    build: Path,
    keep_dir: Optional[Path] = None,
    log=print,
    *,
    scripted_args: Sequence[str] = (),
    server_args: Sequence[str] = (),
) -> Iterator[Dict[str, Any]]:
    """Starts the reward server and the labeler in a temporary directory; yields
    ``{"server": Child, "labeler": Child, "dir": Path}``; stops both (labeler first) and
    removes the directory at the end, whatever happens."""
    binaries = find_binaries(build)
    backend_args = labeler_backend_args(config, scripted_args)
    directory = Path(tempfile.mkdtemp(prefix="ar3l-demo-")) if keep_dir is None else keep_dir
    env = {k: v for k, v in os.environ.items() if k not in ("AR3L_AUTH_TOKEN",)}
    server = Child(
        "reward-server",
        [str(binaries["server"]), "--listen", "127.0.0.1:0", "--db", str(directory / "ar3l.db"),
         "--metrics-listen", "off", *server_args],
        directory,
        env,
    )  # fmt: skip
    labeler: Optional[Child] = None
    try:
        server.start()
        labeler = Child(
            "labeler",
            [str(binaries["labeler"]), "serve", "--reward-server", server.address,
             *backend_args, "--listen", "127.0.0.1:0", "--db", "off", "--in-flight", str(config.labeler_in_flight),
             "--lease-wait-ms", "200"],
            directory,
            env,
        )  # fmt: skip
        labeler.start()
        log(
            f"reward server on {server.address}, labeler ({config.backend}) on "
            f"{labeler.address}, database in {directory}"
        )
        yield {"server": server, "labeler": labeler, "dir": directory}
    finally:
        codes = {}
        for child in (labeler, server):
            if child is not None:
                t0 = time.monotonic()
                codes[child.name] = child.stop(timeout_s=60.0)
                if os.environ.get("AR3L_DEMO_DEBUG"):
                    log(f"stopped {child.name} in {time.monotonic() - t0:.1f} s")
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        if bad:
            log(f"note: exit codes {bad}; logs kept in {directory}")
        elif keep_dir is None and not os.environ.get("AR3L_DEMO_DEBUG"):
            shutil.rmtree(directory, ignore_errors=True)


def cpu_seconds(child: Child) -> Optional[float]:
    """CPU time (user + system) a running child has used so far, from /proc."""
    try:
        assert child.process is not None
        fields = Path(f"/proc/{child.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return round((int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), 1)
    except (AssertionError, OSError, ValueError, IndexError):
        return None


def labeler_stats(address: str) -> Optional[Any]:
    """The labeler's LabelerStats (None if it cannot be reached)."""
    import grpc
    from ar3l_pb.v1 import labeler_service_pb2, labeler_service_pb2_grpc

    try:
        with grpc.insecure_channel(address) as channel:
            stub = labeler_service_pb2_grpc.LabelerServiceStub(channel)
            return stub.GetLabelerStats(labeler_service_pb2.GetLabelerStatsRequest(), timeout=5)
    except grpc.RpcError:
        return None


def labeler_line(address: str, config: Any) -> str:
    """A progress line about the labeler: always with a VLM, else only when it is stuck."""
    stats = labeler_stats(address)
    if stats is None:
        return "labeler: not answering"
    notes = [f"{b.backend} paused: {b.pause_reason}" for b in stats.backends if b.paused]
    if stats.budget_exhausted:
        notes.append(f"query budget exhausted ({stats.budget_reason})")
    if config.backend == "scripted" and not notes:
        return ""
    requests = sum(b.requests for b in stats.backends)
    failures = sum(b.failures for b in stats.backends)
    return (
        f"       labeler: {stats.queries_leased} queries leased, {stats.labels_accepted} labels "
        f"accepted, {requests} {config.backend} requests, {failures} failed"
        + "".join(f"; {n}" for n in notes)
    )


# ---- one training run ------------------------------------------------------------------------


def add_labeler_arguments(p: argparse.ArgumentParser, in_flight_default: int) -> None:
    """The labeler's command-line flags both demos take (`config` fields of the same meaning;
    VLM, VLM_MODEL, VLM_PROMPT and API_KEY_ENV give their defaults)."""
    p.add_argument("--vlm", default=os.environ.get("VLM", "") or "scripted",
                   choices=["scripted", *VLM_BACKENDS],
                   help="who labels the pairs: the scripted teacher (default) or a VLM")  # fmt: skip
    p.add_argument("--model", default=os.environ.get("VLM_MODEL", ""),
                   help="VLM model (default per backend, e.g. gemini-2.0-flash)")
    p.add_argument("--prompt", default=os.environ.get("VLM_PROMPT", "S1"))
    p.add_argument("--api-key-env", default=os.environ.get("API_KEY_ENV", ""),
                   help="variable holding the VLM's key (default GEMINI_API_KEY, ...)")
    p.add_argument("--requests-per-minute", type=int, default=0, help="VLM rate limit")
    p.add_argument("--max-queries", type=int, default=0,
                   help="VLM query budget of the labeler (0 = none)")
    p.add_argument("--in-flight", type=int, default=in_flight_default,
                   help="pairs the labeler labels at once")


def labeler_fields(args: argparse.Namespace) -> Dict[str, Any]:
    """The config fields of the flags :func:`add_labeler_arguments` added."""
    return {
        "backend": args.vlm,
        "model": args.model,
        "prompt": args.prompt,
        "api_key_env": args.api_key_env,
        "vlm_requests_per_minute": args.requests_per_minute,
        "vlm_max_queries": args.max_queries,
        "labeler_in_flight": args.in_flight,
    }


def stop_on_signals() -> None:
    """SIGINT and SIGTERM raise :class:`Interrupted` in the main thread once (the `with
    running_services(...)` block then stops the children); a second signal only says that the
    clean-up is still going."""
    interrupted: List[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        if interrupted:  # already stopping: let the clean-up finish
            print("still stopping the reward server and the labeler ...", flush=True)
            return
        interrupted.append(signum)
        print(f"\n{signal.Signals(signum).name}: stopping the reward server and the labeler ...",
              flush=True)  # fmt: skip
        raise Interrupted(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
