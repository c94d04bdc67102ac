"""The web inspector's JSON API (docs/inspector.md) against real reward servers: JSON shapes,
pagination, bad ids and parameters, a person's labels and overrules as the trainer and gRPC
see them, leases, frames and reward traces, the bearer token, TLS, and a goal with markup."""

from __future__ import annotations

import json
import re
import ssl
import subprocess
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Tuple

import numpy as np
import pytest

import ar3l
from conftest import SMALL_MODELS, ServerProcess, make_test_certificates, running_server

MARKUP_GOAL = '<script>window.__pwned=1</script><b>x</b> & "reach" the goal'


def ui_port(server: ServerProcess, timeout_s: float = 10.0) -> int:
    """The inspector's port, from the server's `serving` log line."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        match = re.search(r'"ui_port":(\d+)', server.log(max_chars=100_000))
        if match and int(match.group(1)) > 0:
            return int(match.group(1))
        time.sleep(0.05)
    raise AssertionError(f"no ui_port in the server log:\n{server.log()}")


class Api:
    def __init__(self, base: str, token: str = "", context: Optional[ssl.SSLContext] = None):
        self.base, self.token, self.context = base, token, context

    def call(self, method: str, path: str, body: Any = None,
             token: Optional[str] = None) -> Tuple[int, Dict[str, str], bytes]:
        data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
        request = urllib.request.Request(self.base + path, data=data, method=method)
        token = self.token if token is None else token
        if token:
            request.add_header("Authorization", f"Bearer {token}")
        try:
            with urllib.request.urlopen(request, timeout=10, context=self.context) as reply:
                return reply.status, dict(reply.headers), reply.read()
        except urllib.error.HTTPError as error:
            return error.code, dict(error.headers), error.read()

    def json(self, method: str, path: str, body: Any = None, expect: int = 200, **kw: Any) -> Any:
        status, headers, payload = self.call(method, path, body, **kw)
        assert status == expect, (method, path, status, payload[:500])
        assert headers["Content-Type"].startswith("application/json"), headers
        return json.loads(payload)


def feed(session: ar3l.Session, steps: int, envs=("e0", "env/1 ü")) -> None:
    rng = np.random.default_rng(3)
    for step in range(steps):
        frames = [rng.integers(0, 255, (48, 48, 3), dtype=np.uint8) for _ in envs]
        session.compute_rewards(frames, env_ids=list(envs), episode_ids=["ep"] * len(envs),
                                steps=[step] * len(envs))


def wait_for_pending(api: Api, sid: str, count: int) -> None:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if api.json("GET", f"/api/v1/sessions/{sid}")["queries"]["pending"] >= count:
            return
        time.sleep(0.1)
    raise AssertionError(f"fewer than {count} pending queries")


@pytest.fixture(scope="module")
def ui_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Tuple[ServerProcess, Api]]:
    directory = tmp_path_factory.mktemp("ui-server")
    with running_server(directory, ["--ui-listen", "127.0.0.1:0", "--ui-trace-steps", "50"]) as server:
        yield server, Api(f"http://127.0.0.1:{ui_port(server)}")


@pytest.fixture(scope="module")
def labelled(ui_server) -> Dict[str, Any]:
    """A session with 60 steps of 2 envs, pending queries and three scripted labels."""
    server, api = ui_server
    client = ar3l.RewardClient(server.address)
    session = client.create_session(MARKUP_GOAL, session_id="markup", **SMALL_MODELS,
                                    pairs_per_1000_steps=300, audit_fraction=0)
    feed(session, 60)
    wait_for_pending(api, "markup", 10)
    leased = client.lease_queries("markup", max_queries=4, labeler_id="vlm-1", lease_ms=60_000)
    assert len(leased) == 4
    client.ingest_labels([
        ar3l.QueryLabel(query_id=q.id, label=1, source_backend="scripted",
                        raw_answer='Image 2 <img src=x onerror="alert(1)">', latency_ms=12)
        for q in leased[:3]
    ])  # fmt: skip
    return {"client": client, "session": session, "leased": leased}


def test_sessions_and_session_shapes(ui_server, labelled) -> None:
    _, api = ui_server
    sessions = api.json("GET", "/api/v1/sessions")["sessions"]
    entry = next(s for s in sessions if s["id"] == "markup")
    assert entry["goal"] == MARKUP_GOAL  # the markup comes back as a JSON string, unchanged
    assert entry["labels"] == 3 and entry["env_steps"] == 120
    assert isinstance(entry["queries_pending"], int) and isinstance(entry["model_version"], int)
    detail = api.json("GET", "/api/v1/sessions/markup")
    assert detail["config"]["goal"] == MARKUP_GOAL
    assert detail["config"]["inputWidth"] == 48
    assert isinstance(detail["counters"]["labels"], int)  # 64-bit counters as numbers
    assert set(detail["queries"]) == {"pending", "leased", "labelled", "failed"}
    assert detail["reward_trace"]["enabled"] is True
    assert "points" in api.json("GET", "/api/v1/sessions/markup/timeline")


def test_queries_page_filter_and_carry_labels_and_frames(ui_server, labelled) -> None:
    _, api = ui_server
    first = api.json("GET", "/api/v1/sessions/markup/queries?limit=3")
    ids = [q["id"] for q in first["queries"]]
    assert ids == sorted(ids, reverse=True) and len(ids) == 3
    assert first["next_before"] == ids[-1]
    second = api.json("GET", f"/api/v1/sessions/markup/queries?limit=3&before={ids[-1]}")
    assert all(q["id"] < ids[-1] for q in second["queries"])
    labelled_page = api.json("GET", "/api/v1/sessions/markup/queries?status=labelled")["queries"]
    assert len(labelled_page) == 3
    q = labelled_page[0]
    assert q["labels"][0]["source_backend"] == "scripted"
    assert q["labels"][0]["raw_answer"].startswith("Image 2 <img")  # data, never markup
    assert q["labels"][0]["effective"] is True and q["labels"][0]["latency_ms"] == 12
    for side in ("first_frame", "second_frame"):
        frame = q[side]
        status, headers, payload = api.call("GET", frame["url"])
        assert status == 200 and headers["Content-Type"] == "image/png"
        assert payload.startswith(b"\x89PNG") and frame["width"] == 48
    by_source = api.json("GET", "/api/v1/sessions/markup/queries?source=scripted&label=1")
    assert {x["id"] for x in by_source["queries"]} == {x["id"] for x in labelled_page}
    assert api.json("GET", "/api/v1/sessions/markup/queries?label=0")["queries"] == []


@pytest.mark.parametrize("path, code, words", [
    ("/api/v1/sessions/bad!id", 400, "session id"),
    ("/api/v1/sessions/nope", 404, "nope"),
    ("/api/v1/sessions/markup/queries?limit=0", 400, "limit"),
    ("/api/v1/sessions/markup/queries?limit=201", 400, "limit"),
    ("/api/v1/sessions/markup/queries?status=done", 400, "status"),
    ("/api/v1/sessions/markup/queries?label=2", 400, "label"),
    ("/api/v1/sessions/markup/queries?before=x1", 400, "before"),
    ("/api/v1/sessions/markup/frames/abc", 400, "frame id"),
    ("/api/v1/sessions/markup/frames/999999", 404, "frame 999999"),
    ("/api/v1/sessions/markup/trace", 400, "env"),
    ("/api/v1/sessions/markup/trace?env=nope", 404, "nope"),
    ("/api/v1/sessions/markup/trace/frame?env=e0&index=-1", 400, "index"),
    ("/api/v1/sessions/markup/elsewhere", 404, "no API"),
    ("/api/v2/sessions", 404, "no API"),
])  # fmt: skip
def test_bad_requests_name_the_problem(ui_server, labelled, path, code, words) -> None:
    _, api = ui_server
    error = api.json("GET", path, expect=code)["error"]
    assert error["code"] == code and words in error["message"], error


def test_person_labels_overrules_and_leases(ui_server, labelled) -> None:
    _, api = ui_server
    client, session = labelled["client"], labelled["session"]
    base = "/api/v1/sessions/markup"
    before = client.get_session("markup").info.counters.labels
    shown = api.json("POST", f"{base}/queries:lease", {})["query"]
    assert shown["status"] == "leased" and shown["labeler_id"] == "inspector"
    label = api.json("POST", f"{base}/queries/{shown['id']}/label", {"label": 1})["label"]
    assert label["source_backend"] == "human" and label["label"] == 1
    assert client.get_session("markup").info.counters.labels == before + 1
    # Labelling it again, or a query a labeler holds, is refused (409) and changes nothing.
    assert api.json("POST", f"{base}/queries/{shown['id']}/label", {"label": 0}, expect=409)
    held = labelled["leased"][3].id
    error = api.json("POST", f"{base}/queries/{held}/label", {"label": 0}, expect=409)["error"]
    assert "vlm-1" in error["message"]
    # An overrule keeps the VLM's label, marked not effective.
    vlm_labelled = labelled["leased"][0].id
    api.json("POST", f"{base}/queries/{vlm_labelled}/overrule", {"label": 0})
    page = api.json("GET", f"{base}/queries?before={vlm_labelled + 1}&limit=1")["queries"][0]
    assert [(x["source_backend"], x["label"], x["effective"]) for x in page["labels"]] == [
        ("scripted", 1, False), ("human", 0, True)]
    assert page["labels"][1]["overrules_label_id"] == page["labels"][0]["id"]
    counters = client.get_session("markup").info.counters
    assert counters.labels_human == 2 and counters.labels == before + 2
    # Skip gives the lease back without costing an attempt.
    skipped = api.json("POST", f"{base}/queries:lease", {})["query"]
    assert api.json("POST", f"{base}/queries/{skipped['id']}/skip", {}) == {"ok": True}
    again = api.json("GET", f"{base}/queries?before={skipped['id'] + 1}&limit=1")["queries"][0]
    assert again["status"] == "pending" and again["attempts"] == 0
    assert api.json("POST", f"{base}/queries/{skipped['id']}/skip", {}, expect=409)
    # Bodies and methods.
    for body in (b"not json", {"label": 2}, {"label": "1"}, {}, [1]):
        assert api.json("POST", f"{base}/queries/{skipped['id']}/label", body, expect=400)
    assert api.json("GET", f"{base}/queries/{skipped['id']}/label", expect=405)
    assert api.json("POST", f"{base}/queries/999999/label", {"label": 1}, expect=404)
    status, _, _ = api.call("POST", f"{base}/queries/{skipped['id']}/label", b"x" * 100_000)
    assert status == 413  # over the 64 KiB body limit


def test_reward_trace_keeps_recent_steps_and_frames(ui_server, labelled) -> None:
    _, api = ui_server
    envs = api.json("GET", "/api/v1/sessions/markup/envs")["envs"]
    assert {e["env_id"] for e in envs} == {"e0", "env/1 ü"}
    assert all(e["steps"] == 50 for e in envs)  # --ui-trace-steps 50 of the 60
    trace = api.json("GET", "/api/v1/sessions/markup/trace?env=" + urllib.parse.quote("env/1 ü"))
    steps = trace["steps"]
    assert len(steps) == 50 and steps[0]["step"] == 10 and steps[-1]["step"] == 59
    assert all(isinstance(s["dual"], float) for s in steps)
    status, headers, payload = api.call("GET", steps[-1]["frame_url"])
    assert status == 200 and headers["Content-Type"] == "image/png" and payload[:4] == b"\x89PNG"
    status, _, _ = api.call("GET", steps[0]["frame_url"].replace("index=10", "index=5"))
    assert status == 404  # left the trace


def test_page_is_served_with_a_strict_policy(ui_server) -> None:
    _, api = ui_server
    for path, kind in (("/ui/", "text/html"), ("/ui/app.js", "text/javascript"),
                       ("/ui/style.css", "text/css")):
        status, headers, _ = api.call("GET", path)
        assert status == 200 and headers["Content-Type"].startswith(kind), (path, headers)
        assert "script-src 'self'" in headers["Content-Security-Policy"]
        assert headers["X-Content-Type-Options"] == "nosniff"
    status, _, _ = api.call("GET", "/ui/../../etc/passwd")
    assert status == 404


def test_bearer_token_guards_every_api_call(tmp_path: Path) -> None:
    token_file = tmp_path / "token"
    token_file.write_text("t0ken-123\n")
    args = ["--auth-token-file", str(token_file), "--ui-listen", "127.0.0.1:0"]
    with running_server(tmp_path / "server", args) as server:
        api = Api(f"http://127.0.0.1:{ui_port(server)}")
        status, headers, payload = api.call("GET", "/api/v1/sessions")
        assert status == 401 and headers["WWW-Authenticate"] == "Bearer"
        assert "Bearer" in json.loads(payload)["error"]["message"]
        assert api.call("GET", "/api/v1/sessions", token="wrong")[0] == 401
        assert api.call("POST", "/api/v1/sessions/x/queries:lease", {})[0] == 401
        assert api.json("GET", "/api/v1/sessions", token="t0ken-123") == {"sessions": []}
        assert api.call("GET", "/ui/")[0] == 200  # the page itself holds no data


def test_tls_when_the_server_has_tls(tmp_path: Path) -> None:
    make_test_certificates(tmp_path)
    args = ["--tls-cert", str(tmp_path / "server.pem"), "--tls-key", str(tmp_path / "server.key"),
            "--ui-listen", "127.0.0.1:0"]
    with running_server(tmp_path / "server", args) as server:
        port = ui_port(server)
        context = ssl.create_default_context(cafile=str(tmp_path / "ca.pem"))
        api = Api(f"https://127.0.0.1:{port}", context=context)
        assert api.json("GET", "/api/v1/sessions") == {"sessions": []}
        with pytest.raises(Exception):  # plain HTTP gets no answer from a TLS port
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/v1/sessions", timeout=5).read()
    # Mutual TLS: with --tls-client-ca only clients with a certificate of that CA get in.
    for command in [
        "openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes "
        "-keyout client.key -out client.csr -subj /CN=client",
        "openssl x509 -req -in client.csr -CA ca.pem -CAkey ca.key -CAcreateserial "
        "-out client.pem -days 2",
    ]:
        subprocess.run(command, shell=True, cwd=tmp_path, check=True, capture_output=True)
    args += ["--tls-client-ca", str(tmp_path / "ca.pem")]
    with running_server(tmp_path / "mtls-server", args) as server:
        port = ui_port(server)
        anonymous = ssl.create_default_context(cafile=str(tmp_path / "ca.pem"))
        with pytest.raises(Exception):
            Api(f"https://127.0.0.1:{port}", context=anonymous).call("GET", "/api/v1/sessions")
        known = ssl.create_default_context(cafile=str(tmp_path / "ca.pem"))
        known.load_cert_chain(str(tmp_path / "client.pem"), str(tmp_path / "client.key"))
        api = Api(f"https://127.0.0.1:{port}", context=known)
        assert api.json("GET", "/api/v1/sessions") == {"sessions": []}
