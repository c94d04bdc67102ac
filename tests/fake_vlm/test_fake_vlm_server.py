"""Self-test of the fake VLM server: /usr/bin/python3 -m pytest -q tests/fake_vlm"""

import base64
import hashlib
import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
SERVER = os.path.join(HERE, "fake_vlm_server.py")
REAL_DATASET = os.path.normpath(os.path.join(HERE, "..", "..", "..", "shared", "datasets", "vlm-pairs"))
KEY = "test-key-123"

GOAL = "The goal is balance the brown pole on the black cart to be upright."
S1 = (GOAL + " Is the goal better achieved in Image 1 or Image 2? Relay a single line of 1 if the goal is better "
      "achieved in Image 1, or 2 if it is better achieved in Image 2. Reply 0 if the text is unsure or there is "
      "no difference.")
S2_1 = GOAL + " Is the goal better achieved in Image 1 or Image 2?"
S2_2ND = ("Based on the text above, Relay a single line of 1 if the goal is better achieved in Image 1, or 2 if it "
          "is better achieved in Image 2. Reply 0 if the text is unsure or there is no difference.")
S1_2 = GOAL + " Is Image 2 more likely to achieve the goal? Reply a single line of 1 if yes, otherwise 0."
S22_1 = GOAL + " Is Image 2 more likely to achieve the goal?"
S22_2ND = "Based on the text above, Reply a single line of 1 if yes, otherwise 0."
COT = ["What is shown in Image 1?", "What is shown in Image 2?",
       GOAL + " Is there any difference between Image 1 and Image 2 in terms of achieving the goal?"]

IMG_A = b"\x89PNG-fake-A" + bytes(range(256)) * 4
IMG_B = b"\x89PNG-fake-B" + bytes(range(255, -1, -1)) * 4


def sha(b):
    return hashlib.sha256(b).hexdigest()


def b64(b):
    return base64.b64encode(b).decode()


# ---------------------------------------------------------------- request builders


def gemini_body(img1, img2, prompts, answers=(), snake=True, mime="image/png", temperature=0, cap=64):
    """prompts[0] goes with the images; answers[i] is the model reply to prompts[i]."""
    inline = "inline_data" if snake else "inlineData"
    mk = "mime_type" if snake else "mimeType"
    first = [{"text": "This is Image 1:"}, {inline: {mk: mime, "data": b64(img1)}},
             {"text": "This is Image 2:"}, {inline: {mk: mime, "data": b64(img2)}}, {"text": prompts[0]}]
    contents = [{"role": "user", "parts": first}]
    for a, p in zip(answers, prompts[1:]):
        contents.append({"role": "model", "parts": [{"text": a}]})
        contents.append({"role": "user", "parts": [{"text": p}]})
    gc = {"temperature": temperature}
    if cap is not None:
        gc["max_output_tokens" if snake else "maxOutputTokens"] = cap
    return {"contents": contents, "generation_config" if snake else "generationConfig": gc,
            "system_instruction" if snake else "systemInstruction": {"parts": [{"text": "You judge images."}]}}


def openai_body(img1, img2, prompts, answers=(), mime="image/png", temperature=0, system=True):
    first = [{"type": "text", "text": "This is Image 1:"},
             {"type": "image_url", "image_url": {"url": "data:%s;base64,%s" % (mime, b64(img1)), "detail": "low"}},
             {"type": "text", "text": "This is Image 2:"},
             {"type": "image_url", "image_url": {"url": "data:%s;base64,%s" % (mime, b64(img2))}},
             {"type": "text", "text": prompts[0]}]
    msgs = [{"role": "system", "content": "You judge images."}] if system else []
    msgs.append({"role": "user", "content": first})
    for a, p in zip(answers, prompts[1:]):
        msgs.append({"role": "assistant", "content": a})
        msgs.append({"role": "user", "content": p})
    return {"model": "gpt-fake", "messages": msgs, "temperature": temperature, "max_tokens": 64,
            "max_completion_tokens": 64}


def anthropic_body(img1, img2, prompts, answers=(), mime="image/png", images_first=False):
    im = lambda b: {"type": "image", "source": {"type": "base64", "media_type": mime, "data": b64(b)}}
    if images_first:
        first = [im(img1), im(img2), {"type": "text", "text": prompts[0]}]
    else:
        first = [{"type": "text", "text": "This is Image 1:"}, im(img1), {"type": "text", "text": "This is Image 2:"},
                 im(img2), {"type": "text", "text": prompts[0]}]
    msgs = [{"role": "user", "content": first}]
    for a, p in zip(answers, prompts[1:]):
        msgs.append({"role": "assistant", "content": [{"type": "text", "text": a}]})
        msgs.append({"role": "user", "content": p})
    return {"model": "claude-fake", "max_tokens": 64, "temperature": 0, "system": "You judge images.",
            "messages": msgs}


BUILD = {"gemini": gemini_body, "openai": openai_body, "anthropic": anthropic_body}
PATHS = {"gemini": "/v1beta/models/gemini-fake:generateContent", "openai": "/v1/chat/completions",
         "anthropic": "/v1/messages"}


def headers_for(provider, key=KEY):
    h = {"Content-Type": "application/json"}
    if provider == "gemini":
        h["x-goog-api-key"] = key
    elif provider == "openai":
        h["Authorization"] = "Bearer " + key
    else:
        h["x-api-key"] = key
        h["anthropic-version"] = "2023-06-01"
    return h


def answer_text(provider, body):
    if provider == "gemini":
        return "".join(p["text"] for p in body["candidates"][0]["content"]["parts"])
    if provider == "openai":
        return body["choices"][0]["message"]["content"]
    return "".join(c["text"] for c in body["content"] if c["type"] == "text")


# ---------------------------------------------------------------- server process


class Fake:
    def __init__(self, tmp_path, *args):
        port_file = str(tmp_path / ("port-%d" % time.monotonic_ns()))
        self.proc = subprocess.Popen([sys.executable, SERVER, "--port", "0", "--port-file", port_file] + list(args),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.time() + 20
        while not os.path.exists(port_file):
            if self.proc.poll() is not None:
                raise RuntimeError("fake server died: %s" % self.proc.stderr.read().decode())
            if time.time() > deadline:
                raise RuntimeError("fake server did not start")
            time.sleep(0.02)
        self.port = int(open(port_file).read())

    def request(self, method, path, body=None, headers=None, raw=None):
        data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
        req = urllib.request.Request("http://127.0.0.1:%d%s" % (self.port, path), data=data, method=method,
                                     headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                status, hdrs, payload = r.status, r.headers, r.read()
        except urllib.error.HTTPError as e:
            status, hdrs, payload = e.code, e.headers, e.read()
        try:
            payload = json.loads(payload)
        except ValueError:
            pass
        return status, hdrs, payload

    def ask(self, provider, body, headers=None):
        return self.request("POST", PATHS[provider], body, headers if headers is not None else headers_for(provider))

    def config(self, **cfg):
        st, _, r = self.request("POST", "/_control/config", cfg)
        assert st == 200, r
        st, _, _ = self.request("POST", "/_control/reset", {})
        assert st == 200

    def stats(self):
        # An answer reaches the client just before its log entry is written; in_flight drops
        # only after it is, so wait for that (bounded) before reading.
        deadline = time.monotonic() + 5
        while True:
            stats = self.request("GET", "/_control/stats")[2]
            if stats.get("in_flight", 0) == 0 or time.monotonic() > deadline:
                return stats
            time.sleep(0.01)

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(10)
        return rc


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    f = Fake(tmp_path_factory.mktemp("fake"), "--api-key", KEY)
    yield f
    f.stop()


@pytest.fixture(autouse=True)
def _reset(request):
    if "fake" in request.fixturenames:
        request.getfixturevalue("fake").config()


# ---------------------------------------------------------------- tests


@pytest.mark.parametrize("provider", ["gemini", "openai", "anthropic"])
def test_single_stage_answers_and_shapes(fake, provider):
    st, h, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1]))
    assert st == 200, r
    assert answer_text(provider, r) == "2"  # unknown pair -> unknown_answer "second"
    if provider == "gemini":
        c = r["candidates"][0]
        assert c["content"]["role"] == "model" and c["finishReason"] == "STOP" and c["index"] == 0
        assert r["modelVersion"] == "gemini-fake"
        u = r["usageMetadata"]
        assert u["promptTokenCount"] > 2 * 258 and u["candidatesTokenCount"] == 1
        assert u["totalTokenCount"] == u["promptTokenCount"] + 1
    elif provider == "openai":
        assert r["object"] == "chat.completion" and r["model"] == "gpt-fake"
        assert r["choices"][0]["finish_reason"] == "stop" and r["choices"][0]["message"]["refusal"] is None
        assert r["usage"]["completion_tokens"] == 1
        assert r["usage"]["total_tokens"] == r["usage"]["prompt_tokens"] + 1
    else:
        assert r["type"] == "message" and r["role"] == "assistant" and r["stop_reason"] == "end_turn"
        assert r["usage"]["output_tokens"] == 1 and r["usage"]["input_tokens"] > 516
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1_2]))
    assert answer_text(provider, r) == "1"
    fake.config(unknown_answer="first", usage=False)
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1]))
    assert answer_text(provider, r) == "1"
    assert "usage" not in r and "usageMetadata" not in r
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1_2]))
    assert answer_text(provider, r) == "0"
    fake.config(mode="always_equal")
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1]))
    assert answer_text(provider, r) == "0"
    fake.config(mode="garbage")
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S1]))
    assert answer_text(provider, r) == "I am not sure what you mean."


def test_gemini_camel_case_and_anthropic_images_first(fake):
    st, _, r = fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1], snake=False, mime="image/jpeg"))
    assert st == 200 and answer_text("gemini", r) == "2"
    st, _, r = fake.ask("anthropic", anthropic_body(IMG_A, IMG_B, [S1], images_first=True))
    assert st == 200 and answer_text("anthropic", r) == "2"
    log = fake.stats()["log"]
    assert log[0]["image_mimes"] == ["image/jpeg", "image/jpeg"]
    assert log[1]["layout"] == "images_first"


@pytest.mark.parametrize("provider", ["gemini", "openai", "anthropic"])
def test_multi_turn_prompts(fake, provider):
    fake.config(mode="always_first")
    # S2
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S2_1]))
    a1 = answer_text(provider, r)
    assert a1 == "Image 1 shows the goal better achieved."
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S2_1, S2_2ND], [a1]))
    assert st == 200 and answer_text(provider, r) == "1"
    # S2_2
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S22_1]))
    a1 = answer_text(provider, r)
    assert a1 == "No, Image 2 is not more likely to achieve the goal."
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, [S22_1, S22_2ND], [a1]))
    assert answer_text(provider, r) == "0"
    # CoT: three sub-questions then stage 2
    answers = []
    for i in range(3):
        st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, COT[:i + 1], answers))
        assert st == 200, r
        answers.append(answer_text(provider, r))
    assert answers == ["Image 1 shows a frame of the task.", "Image 2 shows a frame of the task.",
                       "Image 1 shows the goal better achieved."]
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, COT + [S2_2ND], answers))
    assert answer_text(provider, r) == "1"
    st, _, r = fake.ask(provider, BUILD[provider](IMG_A, IMG_B, ["Describe the weather."]))
    assert answer_text(provider, r) == "I cannot tell."
    log = fake.stats()["log"]
    assert [e["prompt_kind"] for e in log] == ["S2_stage1", "S2_stage2", "S2_2_stage1", "S2_2_stage2", "CoT_image1",
                                               "CoT_image2", "CoT_difference", "S2_stage2", "unknown"]
    assert [e["turns"] for e in log] == [1, 3, 1, 3, 1, 3, 5, 7, 1]
    assert log[7]["user_texts"][-1] == S2_2ND and log[7]["assistant_texts"] == answers


def _mutate(provider, fn):
    b = BUILD[provider](IMG_A, IMG_B, [S1])
    fn(b)
    return b


def _first_parts(provider, b):
    if provider == "gemini":
        return b["contents"][0]["parts"]
    if provider == "openai":
        return b["messages"][1]["content"]
    return b["messages"][0]["content"]


BAD = {
    "gemini": [
        ("no temperature", lambda b: b["generation_config"].pop("temperature")),
        ("temperature 0.7", lambda b: b["generation_config"].update(temperature=0.7)),
        ("no cap", lambda b: b["generation_config"].pop("max_output_tokens")),
        ("no generation config", lambda b: b.pop("generation_config")),
        ("unknown field", lambda b: b.update(temperature=0)),
        ("data: prefix", lambda b: b["contents"][0]["parts"][1]["inline_data"].update(
            data="data:image/png;base64," + b64(IMG_A))),
        ("bad base64", lambda b: b["contents"][0]["parts"][3]["inline_data"].update(data="!!!notbase64")),
        ("bad mime", lambda b: b["contents"][0]["parts"][1]["inline_data"].update(mime_type="image/bmp")),
        ("one image", lambda b: b["contents"][0].update(parts=b["contents"][0]["parts"][:2] + [{"text": S1}])),
        ("wrong intro", lambda b: b["contents"][0]["parts"][2].update(text="Image 2:")),
        ("role assistant", lambda b: b["contents"].extend([{"role": "assistant", "parts": [{"text": "2"}]},
                                                           {"role": "user", "parts": [{"text": S2_2ND}]}])),
        ("ends with model", lambda b: b["contents"].append({"role": "model", "parts": [{"text": "2"}]})),
    ],
    "openai": [
        ("no temperature", lambda b: b.pop("temperature")),
        ("temperature 1", lambda b: b.update(temperature=1)),
        ("no cap", lambda b: (b.pop("max_tokens"), b.pop("max_completion_tokens"))),
        ("no model", lambda b: b.pop("model")),
        ("plain url", lambda b: b["messages"][1]["content"][1]["image_url"].update(url="http://x/a.png")),
        ("gif data url", lambda b: b["messages"][1]["content"][3]["image_url"].update(
            url="data:image/gif;base64," + b64(IMG_B))),
        ("images swapped with text", lambda b: b["messages"][1].update(content=[
            b["messages"][1]["content"][i] for i in (1, 0, 3, 2, 4)])),
        ("three images", lambda b: b["messages"][1]["content"].insert(4, b["messages"][1]["content"][3])),
        ("two users", lambda b: b["messages"].append({"role": "user", "content": "again"})),
        ("stream", lambda b: b.update(stream=True)),
        ("gemini field", lambda b: b.update(generationConfig={})),
    ],
    "anthropic": [
        ("no temperature", lambda b: b.pop("temperature")),
        ("no max_tokens", lambda b: b.pop("max_tokens")),
        ("url source", lambda b: b["messages"][0]["content"][1].update(source={"type": "url", "url": "http://x"})),
        ("system role", lambda b: b["messages"].insert(0, {"role": "system", "content": "sys"})),
        ("wrong intro", lambda b: b["messages"][0]["content"][0].update(text="Image one:")),
        ("image later", lambda b: b["messages"].extend([
            {"role": "assistant", "content": "x"}, {"role": "user", "content": [b["messages"][0]["content"][1],
                                                                                 {"type": "text", "text": "y"}]}])),
    ],
}


@pytest.mark.parametrize("provider,name,fn", [(p, n, f) for p, cases in BAD.items() for n, f in cases])
def test_validation_errors(fake, provider, name, fn):
    st, _, r = fake.ask(provider, _mutate(provider, fn))
    assert st == 400, (name, r)
    if provider == "gemini":
        assert r["error"]["code"] == 400 and r["error"]["status"] == "INVALID_ARGUMENT" and r["error"]["message"]
    elif provider == "openai":
        assert r["error"]["type"] == "invalid_request_error" and set(r["error"]) == {"message", "type", "param", "code"}
    else:
        assert r["type"] == "error" and r["error"]["type"] == "invalid_request_error"


@pytest.mark.parametrize("provider", ["gemini", "openai", "anthropic"])
def test_auth_and_headers(fake, provider):
    body = BUILD[provider](IMG_A, IMG_B, [S1])
    st, _, r = fake.ask(provider, body, headers_for(provider, key="wrong"))
    assert st == 401
    h = headers_for(provider)
    h.pop({"gemini": "x-goog-api-key", "openai": "Authorization", "anthropic": "x-api-key"}[provider])
    st, _, r = fake.ask(provider, body, h)
    assert st == 401
    if provider == "gemini":
        assert r["error"]["status"] == "UNAUTHENTICATED"
    elif provider == "openai":
        assert r["error"]["code"] == "invalid_api_key"
    else:
        assert r["error"]["type"] == "authentication_error"
    h = headers_for(provider)
    h["Content-Type"] = "application/x-www-form-urlencoded"
    assert fake.ask(provider, body, h)[0] == 400
    if provider == "anthropic":
        h = headers_for(provider)
        h.pop("anthropic-version")
        assert fake.ask(provider, body, h)[0] == 400
    st, _, _ = fake.request("POST", PATHS[provider], raw=b"{not json", headers=headers_for(provider))
    assert st == 400
    s = fake.stats()
    assert [e["auth_ok"] for e in s["log"]][:2] == [False, False]
    assert [e["auth_present"] for e in s["log"]][:2] == [True, False]
    assert KEY not in json.dumps(s)


@pytest.mark.parametrize("provider", ["gemini", "openai", "anthropic"])
def test_fail_first_and_every(fake, provider):
    fake.config(fail_first=2, fail_status={"gemini": 503, "openai": 503, "anthropic": 529})
    body = BUILD[provider](IMG_A, IMG_B, [S1])
    got = [fake.ask(provider, body) for _ in range(3)]
    want = 529 if provider == "anthropic" else 503
    assert [g[0] for g in got] == [want, want, 200]
    r = got[0][2]
    if provider == "gemini":
        assert r["error"] == {"code": 503, "message": "The model is overloaded.", "status": "UNAVAILABLE"}
    elif provider == "openai":
        assert r["error"]["type"] == "server_error"
    else:
        assert r["error"]["type"] == "overloaded_error"
    fake.config(fail_every=3, fail_status=500)
    assert [fake.ask(provider, body)[0] for _ in range(6)] == [200, 200, 500, 200, 200, 500]


def test_rate_limit_formats(fake):
    fake.config(rate_limit={"count": 1, "retry_after_s": 1.5})
    st, h, r = fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))
    assert st == 429 and r["error"]["status"] == "RESOURCE_EXHAUSTED" and h.get("retry-after") is None
    det = {d["@type"].rsplit(".", 1)[1]: d for d in r["error"]["details"]}
    assert det["RetryInfo"]["retryDelay"] == "1.5s"
    assert "PerMinute" in det["QuotaFailure"]["violations"][0]["quotaId"]
    assert fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))[0] == 200
    st, h, r = fake.ask("openai", openai_body(IMG_A, IMG_B, [S1]))
    assert st == 429 and r["error"]["code"] == "rate_limit_exceeded"
    assert h["retry-after-ms"] == "1500" and h["retry-after"] == "2"
    st, h, r = fake.ask("anthropic", anthropic_body(IMG_A, IMG_B, [S1]))
    assert st == 429 and r["error"]["type"] == "rate_limit_error" and h["retry-after"] == "2"
    fake.config(insufficient_quota=True)
    st, h, r = fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))
    assert st == 429 and "PerDay" in r["error"]["details"][0]["violations"][0]["quotaId"]
    st, h, r = fake.ask("openai", openai_body(IMG_A, IMG_B, [S1]))
    assert st == 429 and r["error"]["code"] == "insufficient_quota" and r["error"]["type"] == "insufficient_quota"
    st, h, r = fake.ask("anthropic", anthropic_body(IMG_A, IMG_B, [S1]))
    assert st == 400 and "credit balance is too low" in r["error"]["message"]


def test_malformed_and_safety(fake):
    fake.config(malformed_json=True)
    for p in BUILD:
        st, _, r = fake.ask(p, BUILD[p](IMG_A, IMG_B, [S1]))
        assert st == 200 and isinstance(r, bytes)
    fake.config(safety_block=True)
    st, _, r = fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))
    assert r["promptFeedback"]["blockReason"] == "SAFETY" and "candidates" not in r
    st, _, r = fake.ask("openai", openai_body(IMG_A, IMG_B, [S1]))
    c = r["choices"][0]
    assert c["message"]["content"] is None and c["message"]["refusal"] and c["finish_reason"] == "content_filter"
    st, _, r = fake.ask("anthropic", anthropic_body(IMG_A, IMG_B, [S1]))
    assert r["stop_reason"] == "refusal" and not [c for c in r["content"] if c["type"] == "text"]


def _final_digit(text):
    last = [l for l in text.strip().splitlines() if l.strip() and l.strip() != "```"][-1]
    return [c for c in last if c.isdigit()][-1]


def test_chatty_style(fake):
    fake.config(style="chatty")
    got = []
    for _ in range(7):
        got.append(answer_text("openai", fake.ask("openai", openai_body(IMG_A, IMG_B, [S1]))[2]))
    assert got == ["**2**", "Image 2", "The answer is:\n\n2",
                   "Reasoning: image two shows the goal better achieved than image one.\nFinal answer: 2",
                   "```\n2\n```", " 2 \n", "Image 1 does not achieve the goal as well as the other image.\n2"]
    assert all(_final_digit(g) == "2" for g in got)
    fake.config(style="chatty", unknown_answer="first")
    for _ in range(7):
        a = answer_text("gemini", fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1_2]))[2])
        assert _final_digit(a) == "0"
        b = answer_text("anthropic", fake.ask("anthropic", anthropic_body(IMG_A, IMG_B, [S1]))[2])
        assert _final_digit(b) == "1"
    fake.config(style="chatty", chatty_variant=6, unknown_answer="equal")
    a = answer_text("gemini", fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))[2])
    assert a == "Image 1 and Image 2 achieve the goal equally well.\n0"


def test_stats_and_log(fake):
    fake.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]))
    fake.ask("openai", openai_body(IMG_A, IMG_B, [S1], temperature=0.5))
    fake.ask("anthropic", anthropic_body(IMG_B, IMG_A, [S1_2]))
    fake.request("GET", "/nope")
    s = fake.stats()
    assert s["total"] == 4
    assert s["by_provider"] == {"gemini": 1, "openai": 1, "anthropic": 1, "other": 1}
    assert s["by_status"] == {"200": 2, "400": 1, "404": 1}
    assert s["by_provider_status"]["openai"] == {"400": 1}
    assert s["max_concurrent"] >= 1
    g, o, a = s["log"][:3]
    assert g["provider"] == "gemini" and g["model"] == "gemini-fake" and g["turns"] == 1
    assert g["image_count"] == 2 and g["image_sha256"] == [sha(IMG_A), sha(IMG_B)]
    assert g["image_bytes"] == [len(IMG_A), len(IMG_B)] and g["image_mimes"] == ["image/png"] * 2
    assert g["temperature"] == 0 and g["token_cap_fields"] == {"maxOutputTokens": 64}
    assert g["auth_present"] and g["auth_ok"] and g["prompt"] == S1 and g["answer"] == "2"
    assert g["system"] == "You judge images."
    assert o["status"] == 400 and "temperature" in o["error"]
    assert a["image_sha256"] == [sha(IMG_B), sha(IMG_A)] and a["token_cap_fields"] == {"max_tokens": 64}
    assert fake.request("GET", "/_control/stats?log=0")[2]["log"] == []
    fake.request("POST", "/_control/reset", {})
    s = fake.stats()
    assert s["total"] == 0 and s["log"] == []
    st, _, r = fake.request("POST", "/_control/config", {"mode": "bogus"})
    assert st == 400 and not r["ok"]
    st, _, r = fake.request("POST", "/_control/config", {"nope": 1})
    assert st == 400
    st, _, r = fake.request("POST", "/_control/config?merge=1", {"latency_ms": 5})
    assert st == 200 and r["config"]["latency_ms"] == 5


def test_keep_alive(fake):
    conn = http.client.HTTPConnection("127.0.0.1", fake.port, timeout=10)
    body = json.dumps(gemini_body(IMG_A, IMG_B, [S1])).encode()
    sock = None
    for _ in range(5):
        conn.request("POST", PATHS["gemini"], body, headers_for("gemini"))
        r = conn.getresponse()
        assert r.status == 200 and r.getheader("Content-Length")
        assert json.loads(r.read())["candidates"]
        sock = sock or conn.sock
        assert conn.sock is sock  # same TCP connection reused
    conn.request("POST", PATHS["openai"], b"{", headers_for("openai"))  # errors keep the connection too
    r = conn.getresponse()
    r.read()
    assert r.status == 400 and conn.sock is sock
    conn.close()


def _write_dataset(root):
    files = {}
    for task, label, pid in [("taskA", 1, "0"), ("taskA", 0, "1"), ("taskB", 1, "0"), ("taskB", 0, "10")]:
        d = root / task / str(label)
        d.mkdir(parents=True, exist_ok=True)
        for which in (0, 1):
            data = ("%s-%d-%s-%d" % (task, label, pid, which)).encode() * 50
            (d / ("%s%d.png" % (pid, which))).write_bytes(data)
            files[(task, label, pid, which)] = data
    same = ("same-image").encode() * 40  # a label-0 pair of identical frames
    (root / "taskA" / "0" / "20.png").write_bytes(same)
    (root / "taskA" / "0" / "21.png").write_bytes(same)
    files[("taskA", 0, "2", 0)] = files[("taskA", 0, "2", 1)] = same
    return files


def test_dataset_oracle_and_invert(tmp_path):
    files = _write_dataset(tmp_path / "ds")
    f = Fake(tmp_path, "--dataset", str(tmp_path / "ds"))
    try:
        assert f.stats()["dataset"]["pairs"] == 5

        def ask(task, label, pid, prompt, reverse=False, provider="gemini"):
            a, b = files[(task, label, pid, 0)], files[(task, label, pid, 1)]
            if reverse:
                a, b = b, a
            hdr = headers_for(provider, key="anything")  # no --api-key: any key accepted
            return answer_text(provider, f.ask(provider, BUILD[provider](a, b, [prompt]), hdr)[2])

        for p in ("gemini", "openai", "anthropic"):
            assert ask("taskA", 1, "0", S1, provider=p) == "2"
            assert ask("taskA", 1, "0", S1, reverse=True, provider=p) == "1"
            assert ask("taskA", 0, "1", S1, provider=p) == "1"
            assert ask("taskA", 0, "1", S1, reverse=True, provider=p) == "2"
            assert ask("taskA", 0, "2", S1, provider=p) == "0"
            assert ask("taskA", 1, "0", S1_2, provider=p) == "1"
            assert ask("taskA", 1, "0", S1_2, reverse=True, provider=p) == "0"
            assert ask("taskB", 0, "10", S1_2, provider=p) == "0"
        e = f.stats()["log"][0]["truth"]
        assert e["task"] == "taskA" and e["label"] == 1 and e["id"] == "0" and not e["reversed"]
        # unknown images: unknown_answer
        f.config(unknown_answer="equal")
        h = headers_for("openai")
        assert answer_text("openai", f.ask("openai", openai_body(IMG_A, IMG_B, [S1]), h)[2]) == "0"
        # invert one task, the other stays oracle
        f.config(mode="invert_task", task="taskA")
        assert ask("taskA", 1, "0", S1) == "1"
        assert ask("taskA", 1, "0", S1_2) == "0"
        assert ask("taskA", 0, "1", S1_2) == "1"
        assert ask("taskA", 0, "2", S1_2) == "1"
        assert ask("taskB", 1, "0", S1) == "2"
        assert ask("taskB", 0, "10", S1_2) == "0"
        # without --api-key Gemini/Anthropic still need their key header, OpenAI does not
        body = openai_body(IMG_A, IMG_B, [S1])
        assert f.ask("openai", body, {"Content-Type": "application/json"})[0] == 200
        assert f.ask("gemini", gemini_body(IMG_A, IMG_B, [S1]), {"Content-Type": "application/json"})[0] == 401
        assert f.stats()["log"][-2]["auth_ok"] is None
    finally:
        assert f.stop() == 0


@pytest.mark.skipif(not os.path.isdir(REAL_DATASET), reason="../shared/datasets/vlm-pairs is absent")
def test_real_dataset(tmp_path):
    f = Fake(tmp_path, "--dataset", REAL_DATASET)
    try:
        assert f.stats()["dataset"]["pairs"] > 700
        d = os.path.join(REAL_DATASET, "milk_cow")
        for label in (0, 1):
            a = open(os.path.join(d, str(label), "30.png"), "rb").read()
            b = open(os.path.join(d, str(label), "31.png"), "rb").read()
            st, _, r = f.ask("gemini", gemini_body(a, b, [S1_2]), headers_for("gemini"))
            assert answer_text("gemini", r) == str(label)
            assert f.stats()["log"][-1]["truth"]["task"] == "milk_cow"
    finally:
        f.stop()


def test_concurrency(fake):
    fake.config(latency_ms=300)
    img1, img2 = os.urandom(50_000), os.urandom(50_000)
    bodies = {p: BUILD[p](img1, img2, [S1]) for p in BUILD}
    n = 32
    barrier = threading.Barrier(n)
    results = [None] * n

    def worker(i):
        p = list(BUILD)[i % 3]
        barrier.wait()
        results[i] = fake.ask(p, bodies[p])[0]

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(n)]
    t0 = time.time()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.time() - t0
    assert results == [200] * n
    assert elapsed < 1.2, elapsed
    s = fake.stats()
    assert s["max_concurrent"] >= 16, s["max_concurrent"]
    assert all(e["elapsed_ms"] >= 299 for e in s["log"])


def test_position_bias(fake):
    # Underneath: every unknown pair is "first" (digit 1); a biased answer is "Image 2".
    fake.config(unknown_answer="first", position_bias=0.3, position_bias_seed=7)
    pairs = [(b"\x89PNG-a-%d" % i * 30, b"\x89PNG-b-%d" % i * 30) for i in range(300)]

    def answers(order=False, provider="gemini"):
        out = []
        for a, b in pairs:
            if order:
                a, b = b, a
            st, _, r = fake.ask(provider, BUILD[provider](a, b, [S1]))
            assert st == 200, r
            out.append(answer_text(provider, r))
        return out

    first = answers()
    assert set(first) <= {"1", "2"}
    biased = first.count("2")
    assert 60 <= biased <= 120, biased  # p = 0.3 of 300, binomial sd about 8
    assert answers() == first  # deterministic: the same pair gets the same draw
    assert answers(provider="openai") == first  # a function of the images, not the provider
    swapped = answers(order=True)
    both = sum(1 for x, y in zip(first, swapped) if x == y == "2")
    assert both < biased  # the swapped pair is its own draw
    log = fake.stats()["log"]
    assert sum(1 for e in log if e["position_biased"]) == 3 * biased + swapped.count("2")
    assert all(e["decision"] == "second" for e in log if e["position_biased"])
    # Another seed, other draws; p = 0 and p = 1 are never and always.
    fake.config(unknown_answer="first", position_bias=0.3, position_bias_seed=8)
    assert answers() != first
    fake.config(unknown_answer="first", position_bias=1)
    assert set(answers()[:20]) == {"2"}
    fake.config(unknown_answer="first")
    assert set(answers()[:20]) == {"1"}


def test_position_bias_multi_turn_agrees(fake):
    # Every turn of a conversation sees the same images, so stage 1 and stage 2 agree.
    fake.config(unknown_answer="first", position_bias=0.5, position_bias_seed=3)
    for i in range(40):
        a, b = b"\x89PNG-m-%d" % i * 30, b"\x89PNG-n-%d" % i * 30
        opinion = answer_text("gemini", fake.ask("gemini", gemini_body(a, b, [S2_1]))[2])
        digit = answer_text("gemini", fake.ask("gemini", gemini_body(a, b, [S2_1, S2_2ND], [opinion]))[2])
        assert (digit == "2") == opinion.startswith("Image 2"), (opinion, digit)


@pytest.mark.parametrize("cfg", [{"position_bias": -0.1}, {"position_bias": 1.5}, {"position_bias": "0.3"},
                                 {"position_bias": True}, {"position_bias_seed": -1},
                                 {"position_bias_seed": 1.5}])
def test_position_bias_validation(fake, cfg):
    st, _, r = fake.request("POST", "/_control/config", cfg)
    assert st == 400 and "position_bias" in r["error"], r
