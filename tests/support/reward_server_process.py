"""One ``ar3l-reward-server`` child process on a free loopback port, with its own database:
``--listen 127.0.0.1:0 --port-file <dir>/port --db <dir>/<db> --metrics-listen off``.

The one launcher of the Python test helpers: the fixtures of tests/python (conftest.py) and
the docs example runner (tests/docs/run_with_server.py). Standard library only.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union


class ServerStartError(RuntimeError):
    """The server exited before serving, or wrote no port file in time (it is then killed)."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child
    """preexec_fn: the server gets SIGKILL if the test process dies without stopping it."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class RewardServerProcess:
    """One ``ar3l-reward-server`` child process (``--listen 127.0.0.1:0 --port-file``)."""

    def __init__(
        self,
        binary: Union[str, Path],
        directory: Union[str, Path],
        extra_args: Sequence[str] = (),
        *,
        db_name: str = "ar3l.db",
        log_path: Optional[Path] = None,
        env: Optional[Mapping[str, str]] = None,
        start_timeout_s: float = 30.0,
        stop_timeout_s: float = 15.0,
    ) -> None:
        """Args:
        binary: The ar3l-reward-server executable.
        directory: Holds the database and the port file (created if missing).
        extra_args: More server flags.
        db_name: The database file's name in `directory`.
        log_path: Where the server's stdout and stderr go (appended); None = this process's.
        env: The server's environment; None = this process's.
        start_timeout_s: How long start() waits for the port file.
        stop_timeout_s: How long stop() waits after SIGTERM before SIGKILL.
        """
        self.binary = Path(binary)
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.db_path = self.directory / db_name
        self.port_file = self.directory / "port"
        self.log_path = log_path
        self.extra_args = list(extra_args)
        self.env = None if env is None else dict(env)
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.process: Optional[subprocess.Popen] = None
        self.port = 0

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def log(self, max_chars: int = 4000) -> str:
        """The end of the server's log file ("" without one)."""
        if self.log_path is None:
            return ""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return text if len(text) <= max_chars else "..." + text[-max_chars:]

    def start(self) -> "RewardServerProcess":
        """Starts the server and waits until it has written its port.

        Raises:
            ServerStartError: it exited first, or wrote no port within start_timeout_s.
        """
        if self.port_file.exists():
            self.port_file.unlink()
        args = [
            str(self.binary),
            "--listen", "127.0.0.1:0",
            "--port-file", str(self.port_file),
            "--db", str(self.db_path),
            "--metrics-listen", "off",
            *self.extra_args,
        ]  # fmt: skip
        if self.log_path is None:
            self.process = self._spawn(args, None)
        else:
            with open(self.log_path, "ab") as log:
                self.process = self._spawn(args, log)
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            text = self.port_file.read_text().strip() if self.port_file.exists() else ""
            if text.isdigit() and int(text) > 0:
                self.port = int(text)
                return self
            code = self.process.poll()
            if code is not None:
                raise ServerStartError(
                    f"ar3l-reward-server exited with {code} before serving; log:\n{self.log()}"
                )
            time.sleep(0.02)
        self.kill()
        raise ServerStartError(
            f"ar3l-reward-server wrote no port file within {self.start_timeout_s} s; log:\n"
            f"{self.log()}"
        )

    def _spawn(self, args: Sequence[str], log: Optional[object]) -> subprocess.Popen:
        return subprocess.Popen(
            args,
            stdout=log,
            stderr=None if log is None else subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=self.env,
            preexec_fn=_die_with_parent,
        )

    def stop(self) -> Optional[int]:
        """SIGTERM, then SIGKILL after stop_timeout_s. Returns the exit code (None when it was
        not started)."""
        if self.process is None:
            return None
        process, self.process = self.process, None
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                return process.wait(timeout=self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                return process.wait()
        return process.returncode

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.process = None


def environment_without(*names: str) -> dict:
    """This process's environment without `names` (e.g. AR3L_AUTH_TOKEN)."""
    return {k: v for k, v in os.environ.items() if k not in names}
