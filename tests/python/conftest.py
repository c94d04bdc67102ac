"""Fixtures of the Python client tests: real ``ar3l-reward-server`` processes on free loopback
ports with temporary databases, clients, small-model sessions and a trained checkpoint.

The build directory is ``$AR3L_BUILD_DIR`` (default ``<repo>/build``); its ``python/``
directory (the generated ``ar3l_pb`` stubs) and ``<repo>/clients/python`` go on sys.path.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any, Dict, Iterator, List, Sequence

import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD = Path(os.environ.get("AR3L_BUILD_DIR", str(REPO / "build"))).resolve()
SERVER_BINARY = BUILD / "services" / "reward" / "server" / "ar3l-reward-server"

# tests/support: the server launcher shared with tests/docs/run_with_server.py.
for entry in (
    str(REPO / "tests" / "support"),
    str(REPO / "clients" / "python"),
    str(BUILD / "python"),
):
    if entry not in sys.path:
        sys.path.insert(0, entry)

import numpy as np  # noqa: E402
from reward_server_process import (  # noqa: E402
    RewardServerProcess,
    ServerStartError,
    environment_without,
)

import ar3l  # noqa: E402
from toy_envs import POSITIONS, dot_frame, position_of  # noqa: E402

#: Small models so that sessions start, infer and train fast (cnn needs inputs >= 47 px).
SMALL_MODELS: Dict[str, Any] = dict(
    ensemble_size=1,
    input_width=48,
    input_height=48,
    embedding_dim=16,
    head_hidden=16,
    k=2,
    tau=0.5,
)

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 15.0


class ServerProcess(RewardServerProcess):
    """One ``ar3l-reward-server`` of the build tree (SERVER_BINARY) with its log in
    ``<directory>/server.log`` and without AR3L_AUTH_TOKEN; start() fails the test on errors."""

    def __init__(self, directory: Path, extra_args: Sequence[str] = ()) -> None:
        super().__init__(
            SERVER_BINARY,
            directory,
            extra_args,
            log_path=directory / "server.log",
            start_timeout_s=START_TIMEOUT_S,
            stop_timeout_s=STOP_TIMEOUT_S,
        )

    def start(self) -> "ServerProcess":
        if not SERVER_BINARY.is_file():
            pytest.fail(
                f"the reward server binary {SERVER_BINARY} does not exist: build it with "
                "`make build` (or `ninja -C build`), or point AR3L_BUILD_DIR at a build tree",
                pytrace=False,
            )
        self.env = environment_without("AR3L_AUTH_TOKEN")
        try:
            super().start()
        except ServerStartError as error:
            pytest.fail(str(error), pytrace=False)
        return self


def make_test_certificates(directory: Path) -> Path:
    """A test CA (ca.pem, ca.key) and a server certificate for 127.0.0.1 / localhost signed by
    it (server.pem, server.key) in `directory`; skips the test without an openssl command."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command to make test certificates")
    commands = [
        "openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes "
        "-keyout ca.key -out ca.pem -days 2 -subj /CN=ar3l-test-ca",
        "openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes "
        "-keyout server.key -out server.csr -subj /CN=server",
        "printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\\n' > server.ext",
        "openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial "
        "-out server.pem -days 2 -extfile server.ext",
    ]
    for command in commands:
        subprocess.run(command, shell=True, cwd=directory, check=True, capture_output=True)
    return directory


@contextlib.contextmanager
def running_server(directory: Path, extra_args: Sequence[str] = ()) -> Iterator[ServerProcess]:
    """Starts a server in `directory`, yields it, and stops it with SIGTERM (SIGKILL after
    STOP_TIMEOUT_S); a clean SIGTERM shutdown must exit 0."""
    server = ServerProcess(directory, extra_args).start()
    try:
        yield server
    finally:
        code = server.stop()
    assert code == 0, f"ar3l-reward-server exited with {code} on SIGTERM; log:\n{server.log()}"


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """The shared reward server of the test run (no token, no TLS)."""
    with running_server(tmp_path_factory.mktemp("server")) as server:
        yield server


@pytest.fixture(scope="session")
def address(server: ServerProcess) -> str:
    """The shared server's address."""
    return server.address


AUTH_TOKEN = "s3cret-" + uuid.uuid4().hex


@pytest.fixture(scope="session")
def auth_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A reward server that requires the bearer token AUTH_TOKEN."""
    directory = tmp_path_factory.mktemp("auth-server")
    token_file = directory / "token"
    token_file.write_text(AUTH_TOKEN + "\n")
    with running_server(directory, ["--auth-token-file", str(token_file)]) as server:
        yield server


@pytest.fixture(scope="session")
def client(address: str) -> Iterator[ar3l.RewardClient]:
    """A client of the shared server."""
    with ar3l.RewardClient(address, timeout=30.0) as c:
        yield c


@pytest.fixture
def make_session(client: ar3l.RewardClient):
    """Creates sessions with small models (SMALL_MODELS, overridable) and a fixed seed."""

    def make(**fields: Any) -> ar3l.Session:
        config = {**SMALL_MODELS, "seed": 11, **fields}
        goal = config.pop("goal", "Move the white block to the right.")
        return client.create_session(goal, **config)

    return make


@pytest.fixture(scope="session")
def trained_checkpoint(client: ar3l.RewardClient) -> bytes:
    """Checkpoint bytes of SMALL_MODELS trained on dot frames (block further right = better),
    so that relative rewards are informative (+1 moving right, -1 moving left)."""
    session = client.create_session(
        "Move the white block to the right.",
        **SMALL_MODELS,
        seed=3,
        batch_size=16,
        learning_rate=3e-3,
        pairs_per_1000_steps=0,
        updates_per_1000_steps=0,
    )
    rng = np.random.default_rng(0)
    labels: List[ar3l.PairLabel] = []
    while len(labels) < 64:
        a, b = (int(x) for x in rng.choice(POSITIONS, 2, replace=False))
        labels.append(ar3l.PairLabel("", dot_frame(a), dot_frame(b), int(b > a)))
    outcomes = session.ingest_labels(labels, raise_on_rejected=True)
    assert all(o.accepted for o in outcomes)
    session.train(150)
    checkpoint = session.export_checkpoint()
    session.delete()
    return bytes(checkpoint.data)


@pytest.fixture
def frozen_session(make_session, trained_checkpoint: bytes) -> ar3l.Session:
    """A fresh frozen session (no sampling, no training) holding the trained models."""
    session = make_session(frozen=True)
    session.import_checkpoint(trained_checkpoint)
    return session


class RecordingSession:
    """Forwards to a Session and records every observation the wrappers send, in order, as
    dicts (env_id, episode_id, step, position, env_reward, ground_truth)."""

    def __init__(self, session: ar3l.Session) -> None:
        self.session = session
        self.requests: List[List[Dict[str, Any]]] = []

    @property
    def observations(self) -> List[Dict[str, Any]]:
        return [obs for request in self.requests for obs in request]

    def _record(self, frames: Sequence[Any], kwargs: Dict[str, Any]) -> None:
        n = len(frames)
        rewards = kwargs.get("env_rewards") or [None] * n
        truths = kwargs.get("ground_truth") or [None] * n
        self.requests.append(
            [
                dict(
                    env_id=kwargs["env_ids"][i],
                    episode_id=kwargs["episode_ids"][i],
                    step=int(kwargs["steps"][i]),
                    position=position_of(frames[i]),
                    env_reward=rewards[i],
                    ground_truth=truths[i],
                )
                for i in range(n)
            ]
        )

    def compute_rewards(self, frames: Sequence[Any], **kwargs: Any) -> ar3l.RewardBatch:
        self._record(frames, kwargs)
        return self.session.compute_rewards(frames, **kwargs)

    def stream(self) -> "RecordingStream":
        return RecordingStream(self, self.session.stream())


class RecordingStream:
    """The stream of a RecordingSession (records step() calls)."""

    def __init__(self, owner: RecordingSession, stream: ar3l.RewardStream) -> None:
        self.owner = owner
        self.stream = stream

    @property
    def finished(self) -> bool:
        return self.stream.finished

    def step(self, frames: Sequence[Any], **kwargs: Any) -> ar3l.RewardBatch:
        self.owner._record(frames, kwargs)
        return self.stream.step(frames, **kwargs)

    def close(self) -> None:
        self.stream.close()
