"""The scaled stack's proxy config (docker/scale/): the committed rendering for
docker/compose.scale.yaml is up to date with the template, the compose file names the same
replicas in the same order, and the session -> replica hash that docker/scale/scale_test.py
predicts is nginx's (known MurmurHash2 values; the running check is `make scale-test`)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCALE = REPO / "docker" / "scale"
COMPOSE_REPLICAS = ["reward-0:50051", "reward-1:50051", "reward-2:50051"]
sys.path.insert(0, str(SCALE))


def render(tmp_path: Path, replicas, resolver="@NAMESERVER@", run_dir="/tmp/ar3l-proxy",
           listen="0.0.0.0:50051") -> str:  # fmt: skip
    out = tmp_path / "nginx.conf"
    subprocess.run([sys.executable, str(SCALE / "render-proxy-config"), "--listen", listen,
                    "--resolver", resolver, "--run-dir", run_dir, "--out", str(out), *replicas],
                   check=True)  # fmt: skip
    return out.read_text()


def test_the_compose_rendering_is_up_to_date(tmp_path: Path) -> None:
    committed = (SCALE / "nginx-compose.conf").read_text()
    assert committed == render(tmp_path, COMPOSE_REPLICAS), (
        "docker/scale/nginx-compose.conf is stale: run docker/scale/render-proxy-config "
        "--listen 0.0.0.0:50051 --resolver @NAMESERVER@ --run-dir /tmp/ar3l-proxy --out "
        "docker/scale/nginx-compose.conf " + " ".join(COMPOSE_REPLICAS))


def test_the_compose_file_names_the_rendered_replicas() -> None:
    compose = (REPO / "docker" / "compose.scale.yaml").read_text()
    services = re.findall(r"^  (reward-\d+):$", compose, re.M)
    assert [f"{s}:50051" for s in services] == COMPOSE_REPLICAS
    labeler_servers = re.findall(r'"--reward-server", "([^"]+)"', compose)
    assert labeler_servers == COMPOSE_REPLICAS


def test_equal_shares_in_hash_order(tmp_path: Path) -> None:
    text = render(tmp_path, ["a:1", "b:2", "c:3", "d:4"])
    owner = text[text.index('split_clients "${http_ar3l_session_id}"'):]
    owner = owner[: owner.index("\n    }")]
    assert re.findall(r'(\S+) "(\w:\d)";', owner) == [
        ("25.00%", "a:1"), ("25.00%", "b:2"), ("25.00%", "c:3"), ("*", "d:4")]


NEEDS_NGINX = pytest.mark.skipif(shutil.which("nginx") is None,
                                 reason="nginx is not installed (scripts/install-deps --scale)")


@NEEDS_NGINX
def test_the_predicted_owner_is_nginx_s(tmp_path: Path) -> None:
    """nginx itself buckets 60 ids with the rendered split_clients (answering the bucket over
    HTTP/1.1); scale_test.owner must agree on every one."""
    from scale_test import free_port, owner

    run_dir = tmp_path / "run"
    for sub in ("body", "proxy", "fastcgi", "uwsgi", "scgi"):
        (run_dir / sub).mkdir(parents=True)
    text = render(tmp_path, COMPOSE_REPLICAS, resolver="", run_dir=str(run_dir),
                  listen="127.0.0.1:1")  # fmt: skip
    port = free_port()
    # The same split_clients block, and a plain HTTP server answering its value.
    shares = text[text.index('    split_clients "${http_ar3l_session_id}"'):]
    shares = shares[: shares.index("\n    }") + 6]
    conf = tmp_path / "bucket.conf"
    conf.write_text(f"""daemon off; worker_processes 1; pid {run_dir}/nginx.pid;
error_log stderr warn; events {{ worker_connections 64; }}
http {{ access_log off; client_body_temp_path {run_dir}/body; proxy_temp_path {run_dir}/proxy;
fastcgi_temp_path {run_dir}/fastcgi; uwsgi_temp_path {run_dir}/uwsgi;
scgi_temp_path {run_dir}/scgi;
{shares.replace("$ar3l_owner", "$owner")}
server {{ listen 127.0.0.1:{port}; location / {{ return 200 "$owner"; }} }} }}
""")
    nginx = subprocess.Popen(["nginx", "-e", "stderr", "-c", str(conf)], stderr=subprocess.PIPE)
    try:
        import time
        import urllib.request

        ids = [f"scale-{n:02d}" for n in range(30)]
        ids += [f"s-{n:016x}" for n in range(0, 3 * 10**6, 10**5)]
        answers = {}
        deadline = time.monotonic() + 10
        for session_id in ids:
            while True:
                try:
                    request = urllib.request.Request(f"http://127.0.0.1:{port}/",
                                                     headers={"ar3l-session-id": session_id})
                    with urllib.request.urlopen(request, timeout=2) as answer:
                        answers[session_id] = answer.read().decode()
                    break
                except OSError:
                    assert nginx.poll() is None, nginx.stderr.read().decode()
                    assert time.monotonic() < deadline, "nginx not up"
                    time.sleep(0.05)
        predicted = {s: COMPOSE_REPLICAS[owner(s)] for s in ids}
        assert answers == predicted
        assert len(set(answers.values())) == 3
    finally:
        nginx.terminate()
        nginx.wait(timeout=10)


def test_murmur_hash2_of_nothing() -> None:
    from scale_test import murmur_hash2

    assert murmur_hash2(b"") == 0  # h = 0 ^ len, and the final mix keeps 0


@NEEDS_NGINX
def test_nginx_accepts_the_rendering(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    for sub in ("body", "proxy", "fastcgi", "uwsgi", "scgi"):
        (run_dir / sub).mkdir(parents=True)
    text = render(tmp_path, ["127.0.0.1:1", "localhost:2", "127.0.0.1:3"], resolver="127.0.0.1",
                  run_dir=str(run_dir), listen="127.0.0.1:0")  # fmt: skip
    conf = tmp_path / "checked.conf"
    conf.write_text(text.replace("listen 127.0.0.1:0", "listen 127.0.0.1:1"))
    result = subprocess.run(["nginx", "-e", "stderr", "-t", "-c", str(conf)],
                            capture_output=True, text=True)  # fmt: skip
    assert result.returncode == 0, result.stderr
