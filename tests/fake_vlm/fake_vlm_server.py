#!/usr/bin/python3
"""Fake VLM HTTP server for AR3L labeler tests.

Speaks three real providers' wire formats on 127.0.0.1 (HTTP/1.1, keep-alive,
Content-Length bodies):

  POST /v1beta/models/{model}:generateContent   Gemini     (x-goog-api-key)
  POST /v1/chat/completions                     OpenAI     (Authorization: Bearer KEY)
  POST /v1/messages                             Anthropic  (x-api-key, anthropic-version)

and a control plane:

  POST /_control/config   replace (or, with ?merge=1, update) the behaviour config
  POST /_control/reset    clear counters and the request log
  GET  /_control/stats    counters + request log (?log=0 omits the log, ?log=N keeps the last N)

Requests are validated strictly (see README.md); answers follow the paper's prompts
(S1, S2, S2+CoT, S1_2, S2_2) and a truth taken from an indexed dataset of image pairs.
Standard library only.
"""

import argparse
import base64
import binascii
import datetime
import hashlib
import http.server
import json
import math
import os
import random
import re
import signal
import socket
import sys
import threading
import time
from urllib.parse import parse_qs, urlsplit

PROVIDERS = ("gemini", "openai", "anthropic")

# --------------------------------------------------------------------------------------
# Behaviour config
# --------------------------------------------------------------------------------------

MODES = ("oracle", "always_second", "always_first", "always_equal", "invert_task", "garbage")
DECISIONS = ("first", "second", "equal")

DEFAULT_CONFIG = {
    "mode": "oracle",
    "task": None,
    "unknown_answer": "second",
    "style": "plain",
    "chatty_variant": None,
    "latency_ms": 0,
    "latency_jitter_ms": 0,
    "slow_ms": 0,
    "fail_first": 0,
    "fail_every": 0,
    "fail_status": 503,
    "rate_limit": None,
    "insufficient_quota": False,
    "malformed_json": False,
    "safety_block": False,
    "usage": True,
    "enforce_token_cap": False,
    "known_models": None,
    "log_limit": 10000,
    "position_bias": 0,
    "position_bias_seed": 0,
}

CHATTY_VARIANTS = 7


class ConfigError(ValueError):
    pass


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def validate_config(cfg, base=None):
    """Returns a full config (defaults or `base` filled in) or raises ConfigError."""
    if not isinstance(cfg, dict):
        raise ConfigError("config must be a JSON object")
    unknown = sorted(set(cfg) - set(DEFAULT_CONFIG))
    if unknown:
        raise ConfigError("unknown config keys: %s (known: %s)" % (", ".join(unknown), ", ".join(sorted(DEFAULT_CONFIG))))
    out = dict(DEFAULT_CONFIG if base is None else base)
    out.update(cfg)

    if out["mode"] not in MODES:
        raise ConfigError("mode must be one of %s" % (MODES,))
    if out["mode"] == "invert_task" and not isinstance(out["task"], str):
        raise ConfigError("mode invert_task needs a string 'task'")
    if out["task"] is not None and not isinstance(out["task"], str):
        raise ConfigError("task must be a string or null")
    if out["unknown_answer"] not in DECISIONS:
        raise ConfigError("unknown_answer must be one of %s" % (DECISIONS,))
    if out["style"] not in ("plain", "chatty"):
        raise ConfigError("style must be 'plain' or 'chatty'")
    cv = out["chatty_variant"]
    if cv is not None and not (_is_int(cv) and 0 <= cv < CHATTY_VARIANTS):
        raise ConfigError("chatty_variant must be null or an integer 0..%d" % (CHATTY_VARIANTS - 1))
    for k in ("latency_ms", "latency_jitter_ms", "slow_ms"):
        if not (_is_num(out[k]) and out[k] >= 0):
            raise ConfigError("%s must be a number >= 0" % k)
    for k in ("fail_first", "fail_every"):
        if not (_is_int(out[k]) and out[k] >= 0):
            raise ConfigError("%s must be an integer >= 0" % k)
    if not (_is_int(out["log_limit"]) and out["log_limit"] >= 0):
        raise ConfigError("log_limit must be an integer >= 0")
    fs = out["fail_status"]
    if _is_int(fs):
        if not 400 <= fs <= 599:
            raise ConfigError("fail_status must be an HTTP error status 400..599")
    elif isinstance(fs, dict):
        bad = [k for k in fs if k not in PROVIDERS]
        if bad:
            raise ConfigError("fail_status keys must be providers %s" % (PROVIDERS,))
        for v in fs.values():
            if not (_is_int(v) and 400 <= v <= 599):
                raise ConfigError("fail_status values must be HTTP error statuses 400..599")
    else:
        raise ConfigError("fail_status must be an integer or an object {provider: status}")
    rl = out["rate_limit"]
    if rl is not None:
        if not isinstance(rl, dict) or set(rl) - {"count", "retry_after_s"}:
            raise ConfigError("rate_limit must be null or {\"count\": N, \"retry_after_s\": X}")
        rl = dict(rl)
        rl.setdefault("count", 0)
        rl.setdefault("retry_after_s", 1.0)
        if not (_is_int(rl["count"]) and rl["count"] >= 0):
            raise ConfigError("rate_limit.count must be an integer >= 0")
        if rl["retry_after_s"] is not None and not (_is_num(rl["retry_after_s"]) and rl["retry_after_s"] >= 0):
            raise ConfigError("rate_limit.retry_after_s must be a number >= 0 or null")
        out["rate_limit"] = rl
    for k in ("insufficient_quota", "malformed_json", "safety_block", "usage", "enforce_token_cap"):
        if not isinstance(out[k], bool):
            raise ConfigError("%s must be true or false" % k)
    pb = out["position_bias"]
    if not (_is_num(pb) and 0 <= pb <= 1):
        raise ConfigError("position_bias must be a number in [0, 1]")
    if not (_is_int(out["position_bias_seed"]) and out["position_bias_seed"] >= 0):
        raise ConfigError("position_bias_seed must be an integer >= 0")
    km = out["known_models"]
    if km is not None and not (isinstance(km, list) and all(isinstance(m, str) for m in km)):
        raise ConfigError("known_models must be null or a list of strings")
    return out


# --------------------------------------------------------------------------------------
# Dataset truth
# --------------------------------------------------------------------------------------


class Dataset:
    """Index of DIR/<task>/<label>/<id>0.* and <id>1.* by the sha256 of the file bytes.

    pairs[(sha_image1, sha_image2)] -> list of {"task", "label", "id"} (in the dataset's order).
    """

    def __init__(self):
        self.pairs = {}
        self.images = {}  # sha -> list of (task, label, id, which)
        self.roots = []

    def add_dir(self, root):
        root = os.path.abspath(root)
        if not os.path.isdir(root):
            raise SystemExit("fake_vlm_server: --dataset %s is not a directory" % root)
        self.roots.append(root)
        for task in sorted(os.listdir(root)):
            tdir = os.path.join(root, task)
            if not os.path.isdir(tdir):
                continue
            for label in ("0", "1"):
                ldir = os.path.join(tdir, label)
                if not os.path.isdir(ldir):
                    continue
                halves = {}
                for name in sorted(os.listdir(ldir)):
                    stem = name.rsplit(".", 1)[0]
                    if len(stem) < 2 or stem[-1] not in "01":
                        continue
                    path = os.path.join(ldir, name)
                    if not os.path.isfile(path):
                        continue
                    with open(path, "rb") as f:
                        sha = hashlib.sha256(f.read()).hexdigest()
                    pid, which = stem[:-1], int(stem[-1])
                    halves.setdefault(pid, {})[which] = sha
                    self.images.setdefault(sha, []).append((task, int(label), pid, which + 1))
                for pid in sorted(halves, key=lambda s: (len(s), s)):
                    h = halves[pid]
                    if 0 in h and 1 in h:
                        self.pairs.setdefault((h[0], h[1]), []).append({"task": task, "label": int(label), "id": pid})

    def lookup(self, sha1, sha2):
        """Truth for the request's (Image 1, Image 2).

        Returns dict(decision, task, label, id, reversed) or None when the pair is unknown.
        decision: "second" (Image 2 better), "first" (Image 1 better), "equal".
        """
        entries = self.pairs.get((sha1, sha2))
        reversed_ = False
        if entries is None:
            entries = self.pairs.get((sha2, sha1))
            reversed_ = True
        if entries is None:
            return None
        e = entries[0]
        label = e["label"]
        if sha1 == sha2:
            decision = "equal"
        elif not reversed_:
            decision = "second" if label == 1 else "first"
        else:
            decision = "first" if label == 1 else "second"
        return {"decision": decision, "task": e["task"], "label": label, "id": e["id"], "reversed": reversed_,
                "tasks": sorted({x["task"] for x in entries})}


# --------------------------------------------------------------------------------------
# Prompt understanding and answers
# --------------------------------------------------------------------------------------

_WS = re.compile(r"\s+")


def _norm(s):
    return _WS.sub(" ", s).strip().lower()


_RE_DIGITS_FMT = re.compile(r"(relay|reply) a single line of 1 if the goal is better achieved in image 1")
_RE_BINARY_FMT = re.compile(r"reply a single line of 1 if yes, otherwise 0")

DIGIT_KINDS = ("S1", "S2_stage2")
BINARY_KINDS = ("S1_2", "S2_2_stage2")


def classify_prompt(text):
    t = _norm(text)
    stage2 = "based on the text above" in t
    if _RE_BINARY_FMT.search(t):
        return "S2_2_stage2" if stage2 else "S1_2"
    if _RE_DIGITS_FMT.search(t):
        return "S2_stage2" if stage2 else "S1"
    if "is there any difference between image 1 and image 2 in terms of achieving the goal" in t:
        return "CoT_difference"
    if "is the goal better achieved in image 1 or image 2" in t:
        return "S2_stage1"
    if "is image 2 more likely to achieve the goal" in t:
        return "S2_2_stage1"
    if "what is shown in image 2" in t:
        return "CoT_image2"
    if "what is shown in image 1" in t:
        return "CoT_image1"
    return "unknown"


GARBAGE_TEXT = "I am not sure what you mean."
UNKNOWN_PROMPT_TEXT = "I cannot tell."

OPINION = {
    "second": "Image 2 shows the goal better achieved.",
    "first": "Image 1 shows the goal better achieved.",
    "equal": "There is no difference.",
}
BINARY_OPINION = {
    "second": "Yes, Image 2 is more likely to achieve the goal.",
    "first": "No, Image 2 is not more likely to achieve the goal.",
    "equal": "No, Image 2 is not more likely to achieve the goal.",
}
DESCRIBE = {
    "CoT_image1": "Image 1 shows a frame of the task.",
    "CoT_image2": "Image 2 shows a frame of the task.",
}

# digit-free rationales for chatty variant 3 ("Reasoning: ...\nFinal answer: d")
REASON_DIGITS = {
    "second": "image two shows the goal better achieved than image one.",
    "first": "image one shows the goal better achieved than image two.",
    "equal": "neither image shows the goal better achieved.",
}
REASON_BINARY = {
    "1": "image two is more likely to achieve the goal.",
    "0": "image two is not more likely to achieve the goal.",
}
# chatty variant 6: a rationale that mentions "Image N" before the final line with the answer
TRAP_DIGITS = {
    "2": "Image 1 does not achieve the goal as well as the other image.",
    "1": "Image 2 does not achieve the goal as well as the other image.",
    "0": "Image 1 and Image 2 achieve the goal equally well.",
}
TRAP_BINARY = {
    "1": "Image 1 is worse than the other image, so the answer is yes.",
    "0": "Image 1 achieves the goal at least as well, so the answer is no.",
}


def digit_for(kind, decision):
    if kind in DIGIT_KINDS:
        return {"first": "1", "second": "2", "equal": "0"}[decision]
    return "1" if decision == "second" else "0"


def chatty_text(kind, decision, digit, variant):
    binary = kind in BINARY_KINDS
    if variant == 0:
        return "**%s**" % digit
    if variant == 1:
        if not binary and digit in ("1", "2"):
            return "Image %s" % digit
        return "Answer: %s" % digit
    if variant == 2:
        return "The answer is:\n\n%s" % digit
    if variant == 3:
        reason = REASON_BINARY[digit] if binary else REASON_DIGITS[decision]
        return "Reasoning: %s\nFinal answer: %s" % (reason, digit)
    if variant == 4:
        return "```\n%s\n```" % digit
    if variant == 5:
        return " %s \n" % digit
    return "%s\n%s" % ((TRAP_BINARY if binary else TRAP_DIGITS)[digit], digit)


def decide(cfg, truth):
    mode = cfg["mode"]
    if mode == "always_second":
        return "second"
    if mode == "always_first":
        return "first"
    if mode == "always_equal":
        return "equal"
    d = truth["decision"] if truth else cfg["unknown_answer"]
    if mode == "invert_task" and truth and cfg["task"] in truth["tasks"]:
        # invert the label: label-1 truth (second) -> first; label-0 truth (first or equal) -> second
        d = "first" if d == "second" else "second"
    return d


def position_biased(cfg, images):
    """True when this image pair gets the position-biased answer ("second").

    A pure function of (seed, sha of Image 1, sha of Image 2): every turn of a conversation,
    every retry and every concurrent copy of the same request agree, while the swapped pair
    (sha2, sha1) is an independent draw. Deterministic for a given seed, whatever the order
    in which requests arrive."""
    p = cfg["position_bias"]
    if p <= 0 or len(images) != 2:
        return False
    key = "%d:%s:%s" % (cfg["position_bias_seed"], images[0]["sha256"], images[1]["sha256"])
    u = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") / 2.0 ** 64
    return u < p


def make_answer(cfg, kind, decision, answer_index):
    """Returns (text, digit-or-None). answer_index: 1-based count of this provider's answers."""
    if cfg["mode"] == "garbage":
        return GARBAGE_TEXT, None
    if kind in DIGIT_KINDS or kind in BINARY_KINDS:
        digit = digit_for(kind, decision)
        if cfg["style"] == "plain":
            return digit, digit
        v = cfg["chatty_variant"]
        if v is None:
            v = (answer_index - 1) % CHATTY_VARIANTS
        return chatty_text(kind, decision, digit, v), digit
    if kind in ("S2_stage1", "CoT_difference"):
        return OPINION[decision], None
    if kind == "S2_2_stage1":
        return BINARY_OPINION[decision], None
    if kind in DESCRIBE:
        return DESCRIBE[kind], None
    return UNKNOWN_PROMPT_TEXT, None


def words(s):
    return len(s.split())


# --------------------------------------------------------------------------------------
# Request parsing / validation (normalised request)
# --------------------------------------------------------------------------------------


class BadRequest(Exception):
    def __init__(self, message, status=400, kind="invalid"):
        super().__init__(message)
        self.message = message
        self.status = status
        self.kind = kind  # invalid | auth | not_found | method


INTRO = ("This is Image 1:", "This is Image 2:")
GEMINI_MIMES = ("image/png", "image/jpeg", "image/webp", "image/heic", "image/heif")
OPENAI_MIMES = ("image/png", "image/jpeg", "image/webp")
ANTHROPIC_MIMES = ("image/png", "image/jpeg", "image/webp", "image/gif")
_DATA_URL = re.compile(r"^data:(image/(?:png|jpeg|webp));base64,(.*)$", re.S)


def decode_image(b64, mime, where):
    if not isinstance(b64, str) or not b64:
        raise BadRequest("%s: image data must be a non-empty base64 string" % where)
    if b64.startswith("data:"):
        raise BadRequest("%s: image data must be plain base64 without a data: prefix" % where)
    try:
        raw = base64.b64decode(b64, validate=True)
    except (binascii.Error, ValueError):
        raise BadRequest("%s: image data is not valid base64" % where)
    if not raw:
        raise BadRequest("%s: image data decodes to zero bytes" % where)
    return {"mime": mime, "bytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest()}


def check_temperature(v, name):
    if v is None:
        raise BadRequest("%s is required by this fake (must be 0)" % name)
    if not _is_num(v):
        raise BadRequest("%s must be a number" % name)
    if v != 0:
        raise BadRequest("%s must be 0 (got %r)" % (name, v))


def check_cap(v, name):
    if not _is_int(v) or v <= 0:
        raise BadRequest("%s must be a positive integer (got %r)" % (name, v))


def check_first_turn(items, where, image_of, text_of, allow_images_first=False):
    """items: list of content items of the first user turn.

    image_of(item) -> image dict or None; text_of(item) -> str or None (raises on unknown item).
    Returns (images, prompt_texts, layout).
    """
    kinds = []
    for i, it in enumerate(items):
        img = image_of(it, "%s[%d]" % (where, i))
        if img is not None:
            kinds.append(("image", img))
            continue
        txt = text_of(it, "%s[%d]" % (where, i))
        kinds.append(("text", txt))
    n_images = sum(1 for k, _ in kinds if k == "image")
    if n_images != 2:
        raise BadRequest("%s: the first user turn must carry exactly two images (found %d)" % (where, n_images))
    if (len(kinds) >= 5 and kinds[0][0] == "text" and kinds[1][0] == "image" and kinds[2][0] == "text"
            and kinds[3][0] == "image" and all(k == "text" for k, _ in kinds[4:])):
        if kinds[0][1].strip() != INTRO[0]:
            raise BadRequest("%s[0]: the first image must be preceded by the text %r (got %r)" % (where, INTRO[0], kinds[0][1][:80]))
        if kinds[2][1].strip() != INTRO[1]:
            raise BadRequest("%s[2]: the second image must be preceded by the text %r (got %r)" % (where, INTRO[1], kinds[2][1][:80]))
        prompt = [t for _, t in kinds[4:]]
        layout = "interleaved"
    elif (allow_images_first and len(kinds) >= 3 and kinds[0][0] == "image" and kinds[1][0] == "image"
          and all(k == "text" for k, _ in kinds[2:])):
        prompt = [t for _, t in kinds[2:]]
        layout = "images_first"
    else:
        expect = "text %r, image, text %r, image, prompt text" % INTRO
        if allow_images_first:
            expect += " (or image, image, prompt text)"
        got = ", ".join(k for k, _ in kinds)
        raise BadRequest("%s: the first user turn must be: %s; got: %s" % (where, expect, got))
    if not "".join(prompt).strip():
        raise BadRequest("%s: the prompt text after the images is empty" % where)
    return [img for k, img in kinds if k == "image"], prompt, layout


def check_alternation(roles, user, assistant, where):
    if not roles:
        raise BadRequest("%s must not be empty" % where)
    for i, r in enumerate(roles):
        want = user if i % 2 == 0 else assistant
        if r != want:
            raise BadRequest("%s[%d].role must be %r (roles must alternate %s/%s starting with %s), got %r"
                             % (where, i, want, user, assistant, user, r))
    if roles[-1] != user:
        raise BadRequest("%s: the last turn must be a %r turn" % (where, user))


# ---- Gemini ----

GEMINI_TOP = {"contents", "systemInstruction", "generationConfig", "safetySettings", "tools", "toolConfig",
              "cachedContent", "labels"}
GEMINI_GEN = {"temperature", "topP", "topK", "candidateCount", "maxOutputTokens", "stopSequences",
              "responseMimeType", "responseSchema", "responseJsonSchema", "presencePenalty", "frequencyPenalty",
              "seed", "responseLogprobs", "logprobs", "thinkingConfig", "responseModalities", "mediaResolution",
              "speechConfig", "enableEnhancedCivicAnswers"}


def _camel(s):
    parts = s.split("_")
    return parts[0] + "".join(p[:1].upper() + p[1:] for p in parts[1:])


def gemini_fields(obj, allowed, where):
    """Maps snake/camel keys to camel; rejects unknown and duplicated names."""
    out = {}
    for k, v in obj.items():
        c = _camel(k)
        if c not in allowed:
            raise BadRequest('Invalid JSON payload received. Unknown name "%s" at \'%s\': Cannot find field.' % (k, where))
        if c in out:
            raise BadRequest('Invalid JSON payload received. Field "%s" given twice (snake_case and camelCase) at \'%s\'.' % (c, where))
        out[c] = v
    return out


def _gemini_text(part, where):
    if not isinstance(part, dict):
        raise BadRequest("%s must be an object" % where)
    keys = set(part) - {"thought", "thoughtSignature", "thought_signature"}
    if keys != {"text"}:
        raise BadRequest("%s: only text parts are accepted here (got keys %s)" % (where, sorted(part)))
    if not isinstance(part["text"], str):
        raise BadRequest("%s.text must be a string" % where)
    return part["text"]


def _gemini_image(part, where):
    if not isinstance(part, dict):
        raise BadRequest("%s must be an object" % where)
    key = "inline_data" if "inline_data" in part else "inlineData" if "inlineData" in part else None
    if key is None:
        if "file_data" in part or "fileData" in part:
            raise BadRequest("%s: file_data is not accepted, send inline_data" % where)
        return None
    if len(part) != 1:
        raise BadRequest("%s: an inline_data part must have no other fields" % where)
    d = part[key]
    if not isinstance(d, dict):
        raise BadRequest("%s.%s must be an object" % (where, key))
    mk = [k for k in ("mime_type", "mimeType") if k in d]
    if len(mk) != 1 or set(d) - {"mime_type", "mimeType", "data"}:
        raise BadRequest("%s.%s must have exactly mime_type (or mimeType) and data" % (where, key))
    mime = d[mk[0]]
    if mime not in GEMINI_MIMES:
        raise BadRequest("%s.%s.%s %r is not a supported image type %s" % (where, key, mk[0], mime, GEMINI_MIMES))
    return decode_image(d.get("data"), mime, "%s.%s.data" % (where, key))


def parse_gemini(body):
    if not isinstance(body, dict):
        raise BadRequest("Invalid JSON payload received. Expected an object.")
    top = gemini_fields(body, GEMINI_TOP, "")
    req = {"system": None, "layout": "interleaved"}
    gc = top.get("generationConfig")
    if not isinstance(gc, dict):
        raise BadRequest("generationConfig is required by this fake (temperature 0 and maxOutputTokens)")
    gc = gemini_fields(gc, GEMINI_GEN, "generation_config")
    check_temperature(gc.get("temperature"), "generationConfig.temperature")
    if "maxOutputTokens" not in gc:
        raise BadRequest("generationConfig.maxOutputTokens is required by this fake")
    check_cap(gc["maxOutputTokens"], "generationConfig.maxOutputTokens")
    if gc.get("candidateCount", 1) != 1:
        raise BadRequest("generationConfig.candidateCount must be 1")
    req["temperature"] = gc["temperature"]
    req["token_cap_fields"] = {"maxOutputTokens": gc["maxOutputTokens"]}
    req["cap"] = gc["maxOutputTokens"]
    si = top.get("systemInstruction")
    if si is not None:
        if not isinstance(si, dict) or not isinstance(si.get("parts"), list) or not si["parts"]:
            raise BadRequest("systemInstruction must be {\"parts\": [{\"text\": ...}]}")
        if set(si) - {"parts", "role"}:
            raise BadRequest("systemInstruction has unknown fields %s" % sorted(set(si) - {"parts", "role"}))
        req["system"] = "\n".join(_gemini_text(p, "systemInstruction.parts[%d]" % i) for i, p in enumerate(si["parts"]))
    contents = top.get("contents")
    if not isinstance(contents, list) or not contents:
        raise BadRequest("contents must be a non-empty list")
    roles, turns = [], []
    for i, c in enumerate(contents):
        w = "contents[%d]" % i
        if not isinstance(c, dict) or set(c) - {"role", "parts"}:
            raise BadRequest("%s must be {\"role\", \"parts\"}" % w)
        role = c.get("role")
        if role is None and len(contents) == 1:
            role = "user"
        if role not in ("user", "model"):
            raise BadRequest("%s.role must be 'user' or 'model' (got %r)" % (w, role))
        roles.append(role)
        parts = c.get("parts")
        if not isinstance(parts, list) or not parts:
            raise BadRequest("%s.parts must be a non-empty list" % w)
        if i == 0 and role == "user":
            images, prompt, _ = check_first_turn(parts, w + ".parts", _gemini_image, _gemini_text)
            turns.append({"role": "user", "texts": prompt, "intro": list(INTRO), "images": images})
        else:
            texts = []
            for j, p in enumerate(parts):
                if _gemini_image(p, "%s.parts[%d]" % (w, j)) is not None:
                    raise BadRequest("%s.parts[%d]: images are accepted only in the first user turn" % (w, j))
                texts.append(_gemini_text(p, "%s.parts[%d]" % (w, j)))
            turns.append({"role": "user" if role == "user" else "assistant", "texts": texts, "intro": [], "images": []})
    check_alternation(roles, "user", "model", "contents")
    req["turns"] = turns
    return req


# ---- OpenAI ----

OPENAI_TOP = {"model", "messages", "temperature", "max_tokens", "max_completion_tokens", "top_p", "n", "stream",
              "stop", "seed", "presence_penalty", "frequency_penalty", "logit_bias", "logprobs", "top_logprobs",
              "user", "response_format", "tools", "tool_choice", "parallel_tool_calls", "reasoning_effort", "store",
              "metadata", "service_tier", "stream_options", "modalities", "prediction", "verbosity",
              "top_k", "min_p", "repetition_penalty", "repeat_penalty", "chat_template_kwargs", "cache_prompt"}


def _openai_text(item, where):
    if not isinstance(item, dict) or item.get("type") != "text" or set(item) != {"type", "text"} \
            or not isinstance(item["text"], str):
        raise BadRequest("%s must be {\"type\": \"text\", \"text\": string} (got %s)" % (where, _short(item)))
    return item["text"]


def _openai_image(item, where):
    if not isinstance(item, dict) or item.get("type") != "image_url":
        return None
    if set(item) != {"type", "image_url"}:
        raise BadRequest("%s: an image_url item must have exactly type and image_url" % where)
    iu = item["image_url"]
    if not isinstance(iu, dict) or not isinstance(iu.get("url"), str) or set(iu) - {"url", "detail"}:
        raise BadRequest("%s.image_url must be {\"url\": \"data:image/...;base64,...\", \"detail\"?}" % where)
    if "detail" in iu and iu["detail"] not in ("low", "high", "auto"):
        raise BadRequest("%s.image_url.detail must be low, high or auto" % where)
    m = _DATA_URL.match(iu["url"])
    if not m:
        raise BadRequest("%s.image_url.url must be data:image/(png|jpeg|webp);base64,<data> (got %r...)" % (where, iu["url"][:40]))
    img = decode_image(m.group(2), m.group(1), where + ".image_url.url")
    img["detail"] = iu.get("detail")
    return img


def _content_texts(content, where, text_of):
    if isinstance(content, str):
        return [content]
    if not isinstance(content, list) or not content:
        raise BadRequest("%s must be a string or a non-empty list of text parts" % where)
    return [text_of(it, "%s[%d]" % (where, i)) for i, it in enumerate(content)]


def parse_openai(body):
    if not isinstance(body, dict):
        raise BadRequest("The request body must be a JSON object.")
    unknown = sorted(set(body) - OPENAI_TOP)
    if unknown:
        raise BadRequest("Unrecognized request argument supplied: %s" % ", ".join(unknown))
    req = {"system": None}
    if not isinstance(body.get("model"), str) or not body["model"]:
        raise BadRequest("you must provide a model parameter")
    req["model"] = body["model"]
    if body.get("stream"):
        raise BadRequest("stream=true is not supported by this fake")
    if body.get("n", 1) != 1:
        raise BadRequest("n must be 1")
    check_temperature(body.get("temperature"), "temperature")
    req["temperature"] = body["temperature"]
    caps = {k: body[k] for k in ("max_tokens", "max_completion_tokens") if k in body and body[k] is not None}
    if not caps:
        raise BadRequest("max_tokens or max_completion_tokens is required by this fake")
    for k, v in caps.items():
        check_cap(v, k)
    req["token_cap_fields"] = caps
    req["cap"] = min(caps.values())
    msgs = body.get("messages")
    if not isinstance(msgs, list) or not msgs:
        raise BadRequest("messages must be a non-empty list")
    start = 0
    if isinstance(msgs[0], dict) and msgs[0].get("role") in ("system", "developer"):
        m = msgs[0]
        if set(m) - {"role", "content", "name"}:
            raise BadRequest("messages[0] has unknown fields")
        req["system"] = "\n".join(_content_texts(m.get("content"), "messages[0].content", _openai_text))
        start = 1
    roles, turns = [], []
    for i in range(start, len(msgs)):
        m = msgs[i]
        w = "messages[%d]" % i
        if not isinstance(m, dict):
            raise BadRequest("%s must be an object" % w)
        role = m.get("role")
        if role in ("system", "developer"):
            raise BadRequest("%s: a %s message is accepted only as the first message" % (w, role))
        if role not in ("user", "assistant"):
            raise BadRequest("%s.role must be user or assistant (got %r)" % (w, role))
        extra = set(m) - {"role", "content", "name", "refusal"}
        if extra:
            raise BadRequest("%s has unknown fields %s" % (w, sorted(extra)))
        roles.append(role)
        content = m.get("content")
        if len(turns) == 0 and role == "user":
            if not isinstance(content, list):
                raise BadRequest("%s.content must be a list of parts (text, image_url, text, image_url, text)" % w)
            images, prompt, _ = check_first_turn(content, w + ".content", _openai_image, _openai_text)
            turns.append({"role": "user", "texts": prompt, "intro": list(INTRO), "images": images})
        else:
            if isinstance(content, list):
                for j, it in enumerate(content):
                    if _openai_image(it, "%s.content[%d]" % (w, j)) is not None:
                        raise BadRequest("%s.content[%d]: images are accepted only in the first user turn" % (w, j))
            if role == "assistant" and content is None:
                raise BadRequest("%s.content must be the previous answer text" % w)
            turns.append({"role": role, "texts": _content_texts(content, w + ".content", _openai_text), "intro": [],
                          "images": []})
    check_alternation(roles, "user", "assistant", "messages (after an optional system message)")
    req["turns"] = turns
    req["layout"] = "interleaved"
    return req


# ---- Anthropic ----

ANTHROPIC_TOP = {"model", "messages", "max_tokens", "temperature", "system", "stop_sequences", "stream", "top_p",
                 "top_k", "metadata", "tools", "tool_choice", "thinking", "service_tier", "container", "mcp_servers"}


def _anthropic_text(item, where):
    if not isinstance(item, dict) or item.get("type") != "text" or not isinstance(item.get("text"), str) \
            or set(item) - {"type", "text", "cache_control"}:
        raise BadRequest("%s must be {\"type\": \"text\", \"text\": string} (got %s)" % (where, _short(item)))
    return item["text"]


def _anthropic_image(item, where):
    if not isinstance(item, dict) or item.get("type") != "image":
        return None
    if set(item) - {"type", "source", "cache_control"}:
        raise BadRequest("%s: an image block must have only type and source" % where)
    src = item.get("source")
    if not isinstance(src, dict) or src.get("type") != "base64" or set(src) != {"type", "media_type", "data"}:
        raise BadRequest("%s.source must be {\"type\": \"base64\", \"media_type\": ..., \"data\": ...}" % where)
    if src["media_type"] not in ANTHROPIC_MIMES:
        raise BadRequest("%s.source.media_type %r is not one of %s" % (where, src["media_type"], ANTHROPIC_MIMES))
    return decode_image(src["data"], src["media_type"], where + ".source.data")


def parse_anthropic(body):
    if not isinstance(body, dict):
        raise BadRequest("The request body must be a JSON object.")
    unknown = sorted(set(body) - ANTHROPIC_TOP)
    if unknown:
        raise BadRequest("%s: Extra inputs are not permitted" % unknown[0])
    req = {"system": None}
    if not isinstance(body.get("model"), str) or not body["model"]:
        raise BadRequest("model: Field required")
    req["model"] = body["model"]
    if body.get("stream"):
        raise BadRequest("stream=true is not supported by this fake")
    if "max_tokens" not in body:
        raise BadRequest("max_tokens: Field required")
    check_cap(body["max_tokens"], "max_tokens")
    req["token_cap_fields"] = {"max_tokens": body["max_tokens"]}
    req["cap"] = body["max_tokens"]
    check_temperature(body.get("temperature"), "temperature")
    req["temperature"] = body["temperature"]
    if "system" in body:
        req["system"] = "\n".join(_content_texts(body["system"], "system", _anthropic_text))
    msgs = body.get("messages")
    if not isinstance(msgs, list) or not msgs:
        raise BadRequest("messages: must be a non-empty list")
    roles, turns = [], []
    layout = None
    for i, m in enumerate(msgs):
        w = "messages.%d" % i
        if not isinstance(m, dict) or set(m) - {"role", "content"}:
            raise BadRequest("%s must be {\"role\", \"content\"}" % w)
        role = m.get("role")
        if role == "system":
            raise BadRequest("%s.role: 'system' is not a message role; use the top-level system parameter" % w)
        if role not in ("user", "assistant"):
            raise BadRequest("%s.role must be user or assistant (got %r)" % (w, role))
        roles.append(role)
        content = m.get("content")
        if i == 0 and role == "user":
            if not isinstance(content, list):
                raise BadRequest("%s.content must be a list of image and text blocks" % w)
            images, prompt, layout = check_first_turn(content, w + ".content", _anthropic_image, _anthropic_text,
                                                      allow_images_first=True)
            turns.append({"role": "user", "texts": prompt, "intro": list(INTRO) if layout == "interleaved" else [],
                          "images": images})
        else:
            if isinstance(content, list):
                for j, it in enumerate(content):
                    if _anthropic_image(it, "%s.content.%d" % (w, j)) is not None:
                        raise BadRequest("%s.content.%d: images are accepted only in the first user turn" % (w, j))
            turns.append({"role": role, "texts": _content_texts(content, w + ".content", _anthropic_text), "intro": [],
                          "images": []})
    check_alternation(roles, "user", "assistant", "messages")
    req["turns"] = turns
    req["layout"] = layout
    return req


def _short(v):
    s = json.dumps(v)[:120]
    return s


# --------------------------------------------------------------------------------------
# Provider response / error bodies
# --------------------------------------------------------------------------------------

GEMINI_STATUS = {400: "INVALID_ARGUMENT", 401: "UNAUTHENTICATED", 403: "PERMISSION_DENIED", 404: "NOT_FOUND",
                 408: "DEADLINE_EXCEEDED", 409: "ABORTED", 429: "RESOURCE_EXHAUSTED", 499: "CANCELLED",
                 500: "INTERNAL", 501: "UNIMPLEMENTED", 502: "UNAVAILABLE", 503: "UNAVAILABLE",
                 504: "DEADLINE_EXCEEDED"}
GEMINI_MESSAGE = {500: "An internal error has occurred. Please retry or report in https://developers.generativeai.google/guide/troubleshooting",
                  503: "The model is overloaded.", 504: "Deadline expired before operation could complete."}

ANTHROPIC_TYPE = {400: "invalid_request_error", 401: "authentication_error", 402: "billing_error",
                  403: "permission_error", 404: "not_found_error", 408: "timeout_error", 413: "request_too_large",
                  429: "rate_limit_error", 500: "api_error", 502: "api_error", 503: "overloaded_error",
                  504: "timeout_error", 529: "overloaded_error"}
ANTHROPIC_MESSAGE = {"overloaded_error": "Overloaded", "api_error": "Internal server error",
                     "timeout_error": "Request timed out"}


def fmt_duration(x):
    """Seconds as a protobuf Duration string: 48 -> "48s", 1.5 -> "1.5s"."""
    if float(x) == int(x):
        return "%ds" % int(x)
    return "%ss" % repr(float(x))


def gemini_error(status, message, details=None):
    err = {"code": status, "message": message, "status": GEMINI_STATUS.get(status, "UNKNOWN")}
    if details:
        err["details"] = details
    return {"error": err}


def openai_error(message, type_, code=None, param=None):
    return {"error": {"message": message, "type": type_, "param": param, "code": code}}


def anthropic_error(type_, message):
    return {"type": "error", "error": {"type": type_, "message": message}}


def error_for(provider, status, message, model=None):
    """Generic error of `status` in the provider's format (validation, auth, injected failures)."""
    if provider == "gemini":
        details = None
        if status == 401:
            details = [{"@type": "type.googleapis.com/google.rpc.ErrorInfo", "reason": "API_KEY_INVALID",
                        "domain": "googleapis.com"}]
        return gemini_error(status, message, details)
    if provider == "openai":
        if status == 401:
            return openai_error(message, "invalid_request_error", "invalid_api_key")
        if status == 404:
            return openai_error(message, "invalid_request_error", "model_not_found", "model")
        if status >= 500:
            return openai_error(message, "server_error", None)
        return openai_error(message, "invalid_request_error", None)
    return anthropic_error(ANTHROPIC_TYPE.get(status, "api_error" if status >= 500 else "invalid_request_error"), message)


def injected_failure(provider, status, model):
    if provider == "gemini":
        msg = GEMINI_MESSAGE.get(status, "Injected failure.")
        return gemini_error(status, msg)
    if provider == "openai":
        if status >= 500:
            return openai_error("The server had an error while processing your request. Sorry about that!",
                                "server_error", None)
        return openai_error("Injected failure.", "invalid_request_error", None)
    t = ANTHROPIC_TYPE.get(status, "api_error" if status >= 500 else "invalid_request_error")
    return anthropic_error(t, ANTHROPIC_MESSAGE.get(t, "Injected failure."))


def rate_limited(provider, model, retry_after_s):
    """(body, extra_headers) for a per-minute rate limit 429."""
    headers = {}
    if provider == "gemini":
        details = [{"@type": "type.googleapis.com/google.rpc.QuotaFailure", "violations": [{
            "quotaMetric": "generativelanguage.googleapis.com/generate_content_free_tier_requests",
            "quotaId": "GenerateRequestsPerMinutePerProjectPerModel-FreeTier",
            "quotaDimensions": {"location": "global", "model": model},
            "quotaValue": "15"}]},
            {"@type": "type.googleapis.com/google.rpc.Help", "links": [{
                "description": "Learn more about Gemini API quotas",
                "url": "https://ai.google.dev/gemini-api/docs/rate-limits"}]}]
        msg = "You exceeded your current quota, please check your plan and billing details."
        if retry_after_s is not None:
            details.append({"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": fmt_duration(retry_after_s)})
            msg += " Please retry in %s." % fmt_duration(retry_after_s)
        return gemini_error(429, msg, details), headers
    if provider == "openai":
        msg = "Rate limit reached for %s on requests per min (RPM): Limit 3, Used 3, Requested 1." % model
        headers["x-ratelimit-limit-requests"] = "3"
        headers["x-ratelimit-remaining-requests"] = "0"
        if retry_after_s is not None:
            msg += " Please try again in %s." % fmt_duration(retry_after_s)
            headers["retry-after-ms"] = str(int(round(retry_after_s * 1000)))
            headers["retry-after"] = str(int(math.ceil(retry_after_s)))
            headers["x-ratelimit-reset-requests"] = fmt_duration(retry_after_s)
        return openai_error(msg, "requests", "rate_limit_exceeded"), headers
    headers["anthropic-ratelimit-requests-limit"] = "50"
    headers["anthropic-ratelimit-requests-remaining"] = "0"
    if retry_after_s is not None:
        headers["retry-after"] = str(int(math.ceil(retry_after_s)))
        reset = datetime.datetime.now(datetime.timezone.utc) + datetime.timedelta(seconds=retry_after_s)
        headers["anthropic-ratelimit-requests-reset"] = reset.strftime("%Y-%m-%dT%H:%M:%SZ")
    return anthropic_error("rate_limit_error", "This request would exceed the rate limit for your organization of "
                           "50 requests per minute. Please reduce the rate of requests."), headers


def quota_exhausted(provider, model):
    """(status, body) for a billing / daily quota stop."""
    if provider == "gemini":
        details = [{"@type": "type.googleapis.com/google.rpc.QuotaFailure", "violations": [{
            "quotaMetric": "generativelanguage.googleapis.com/generate_content_free_tier_requests",
            "quotaId": "GenerateRequestsPerDayPerProjectPerModel-FreeTier",
            "quotaDimensions": {"location": "global", "model": model},
            "quotaValue": "200"}]},
            {"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "30s"}]
        return 429, gemini_error(429, "You exceeded your current quota, please check your plan and billing details. "
                                      "Please retry in 30s.", details)
    if provider == "openai":
        return 429, openai_error("You exceeded your current quota, please check your plan and billing details.",
                                 "insufficient_quota", "insufficient_quota")
    return 400, anthropic_error("invalid_request_error", "Your credit balance is too low to access the Anthropic API. "
                                "Please go to Plans & Billing to upgrade or purchase credits.")


def success_body(provider, model, seq, text, finish, usage):
    """text None means a safety block / refusal."""
    if provider == "gemini":
        if text is None:
            body = {"promptFeedback": {"blockReason": "SAFETY", "safetyRatings": [
                {"category": "HARM_CATEGORY_DANGEROUS_CONTENT", "probability": "HIGH", "blocked": True}]}}
        else:
            body = {"candidates": [{"content": {"role": "model", "parts": [{"text": text}]},
                                    "finishReason": {"stop": "STOP", "length": "MAX_TOKENS"}[finish], "index": 0}]}
        if usage:
            body["usageMetadata"] = {"promptTokenCount": usage[0], "candidatesTokenCount": usage[1],
                                     "totalTokenCount": usage[0] + usage[1]}
            if text is None:
                del body["usageMetadata"]["candidatesTokenCount"]
                body["usageMetadata"]["totalTokenCount"] = usage[0]
        body["modelVersion"] = model
        body["responseId"] = "fake-%d" % seq
        return body
    if provider == "openai":
        if text is None:
            message = {"role": "assistant", "content": None, "refusal": "I can't help with that."}
            fr = "content_filter"
        else:
            message = {"role": "assistant", "content": text, "refusal": None}
            fr = finish
        body = {"id": "chatcmpl-fake%d" % seq, "object": "chat.completion", "created": int(time.time()),
                "model": model, "choices": [{"index": 0, "message": message, "logprobs": None, "finish_reason": fr}]}
        if usage:
            body["usage"] = {"prompt_tokens": usage[0], "completion_tokens": usage[1],
                             "total_tokens": usage[0] + usage[1]}
        return body
    if text is None:
        content, sr = [], "refusal"
    else:
        content, sr = [{"type": "text", "text": text}], {"stop": "end_turn", "length": "max_tokens"}[finish]
    body = {"id": "msg_fake%d" % seq, "type": "message", "role": "assistant", "model": model, "content": content,
            "stop_reason": sr, "stop_sequence": None}
    if usage:
        body["usage"] = {"input_tokens": usage[0], "output_tokens": usage[1]}
    return body


# --------------------------------------------------------------------------------------
# Server state
# --------------------------------------------------------------------------------------


class State:
    def __init__(self, config, dataset, api_key):
        self.lock = threading.Lock()
        self.config = config
        self.dataset = dataset
        self.api_key = api_key
        self.seq = 0
        self.in_flight = 0
        self._reset_locked()

    def _reset_locked(self):
        self.total = 0
        self.by_provider = {p: 0 for p in PROVIDERS}
        self.by_provider["other"] = 0
        self.by_status = {}
        self.by_provider_status = {p: {} for p in PROVIDERS}
        self.by_prompt_kind = {}
        self.served = {p: 0 for p in PROVIDERS}   # valid requests since reset (failure injection counter)
        self.answered = {p: 0 for p in PROVIDERS}  # 200 answers since reset (chatty variant counter)
        self.max_concurrent = self.in_flight
        self.log = []
        self.log_dropped = 0
        self.reset_at = time.time()

    def reset(self):
        with self.lock:
            self._reset_locked()

    def enter(self):
        with self.lock:
            self.in_flight += 1
            self.seq += 1
            if self.in_flight > self.max_concurrent:
                self.max_concurrent = self.in_flight
            return self.seq

    def leave(self):
        with self.lock:
            self.in_flight -= 1

    def record(self, provider, status, entry):
        with self.lock:
            self.total += 1
            self.by_provider[provider if provider in PROVIDERS else "other"] += 1
            s = str(status)
            self.by_status[s] = self.by_status.get(s, 0) + 1
            if provider in PROVIDERS:
                d = self.by_provider_status[provider]
                d[s] = d.get(s, 0) + 1
            k = entry.get("prompt_kind")
            if k:
                self.by_prompt_kind[k] = self.by_prompt_kind.get(k, 0) + 1
            limit = self.config["log_limit"]
            # In arrival (seq) order: an answer leaves before its entry is written here, so the
            # client's next request, on another connection, may be recorded first.
            seq = entry.get("seq")
            at = len(self.log)
            while seq is not None and at > 0 and (self.log[at - 1].get("seq") or 0) > seq:
                at -= 1
            self.log.insert(at, entry)
            if len(self.log) > limit:
                drop = len(self.log) - limit
                del self.log[:drop]
                self.log_dropped += drop

    def stats(self, log_n=None):
        with self.lock:
            out = {
                "total": self.total,
                "by_provider": dict(self.by_provider),
                "by_status": dict(self.by_status),
                "by_provider_status": {p: dict(v) for p, v in self.by_provider_status.items()},
                "by_prompt_kind": dict(self.by_prompt_kind),
                "served": dict(self.served),
                "answered": dict(self.answered),
                "max_concurrent": self.max_concurrent,
                "in_flight": self.in_flight,
                "since_reset_s": round(time.time() - self.reset_at, 3),
                "log_dropped": self.log_dropped,
                "config": self.config,
                "dataset": {"roots": self.dataset.roots, "pairs": len(self.dataset.pairs),
                            "images": len(self.dataset.images)},
                "api_key_set": self.api_key is not None,
            }
            if log_n is None:
                out["log"] = list(self.log)
            elif log_n > 0:
                out["log"] = list(self.log[-log_n:])
            else:
                out["log"] = []
            return out


# --------------------------------------------------------------------------------------
# HTTP handler
# --------------------------------------------------------------------------------------

_GEMINI_PATH = re.compile(r"^/v1beta/models/([^/:]+):generateContent$")


class Handler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "fake-vlm/1.0"
    disable_nagle_algorithm = True
    timeout = 120  # idle keep-alive connections

    state = None  # set on the class by make_server
    verbose = False

    def version_string(self):
        return self.server_version

    def log_message(self, fmt, *args):
        if self.verbose:
            sys.stderr.write("fake_vlm: %s - %s\n" % (self.address_string(), fmt % args))

    # ---- plumbing ----

    def _read_body(self):
        te = (self.headers.get("Transfer-Encoding") or "").lower()
        if "chunked" in te:
            chunks = []
            while True:
                line = self.rfile.readline(65537)
                size = int(line.split(b";", 1)[0].strip() or b"0", 16)
                if size == 0:
                    while self.rfile.readline(65537) not in (b"\r\n", b"\n", b""):
                        pass
                    break
                chunks.append(self.rfile.read(size))
                self.rfile.readline(65537)
            return b"".join(chunks)
        n = self.headers.get("Content-Length")
        if n is None:
            return b""
        return self.rfile.read(int(n))

    def _send(self, status, body, headers=None, content_type="application/json; charset=utf-8"):
        if isinstance(body, (dict, list)):
            data = json.dumps(body).encode()
        elif isinstance(body, str):
            data = body.encode()
        else:
            data = body
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self):
        self._dispatch("GET")

    def do_POST(self):
        self._dispatch("POST")

    def do_PUT(self):
        self._dispatch("PUT")

    def do_DELETE(self):
        self._dispatch("DELETE")

    def _dispatch(self, method):
        url = urlsplit(self.path)
        path = url.path
        try:
            body = self._read_body()
        except (ValueError, OSError):
            self.close_connection = True
            self._send(400, {"error": "bad request body framing"})
            return
        if path.startswith("/_control/"):
            self._control(method, path, parse_qs(url.query), body)
            return
        m = _GEMINI_PATH.match(path)
        if m:
            self._provider(method, "gemini", path, m.group(1), body)
        elif path == "/v1/chat/completions":
            self._provider(method, "openai", path, None, body)
        elif path == "/v1/messages":
            self._provider(method, "anthropic", path, None, body)
        else:
            st = self.state
            st.enter()
            try:
                self._send(404, {"error": {"code": 404, "message": "no such endpoint: %s %s" % (method, path),
                                           "status": "NOT_FOUND"}})
            finally:
                st.leave()
            st.record("other", 404, {"seq": None, "provider": "other", "path": path, "method": method, "status": 404})

    # ---- control plane ----

    def _control(self, method, path, query, body):
        st = self.state
        if path == "/_control/stats" and method == "GET":
            log_n = None
            if "log" in query:
                try:
                    log_n = int(query["log"][0])
                except ValueError:
                    log_n = None
            self._send(200, st.stats(log_n))
        elif path == "/_control/reset" and method == "POST":
            st.reset()
            self._send(200, {"ok": True})
        elif path == "/_control/config" and method == "POST":
            try:
                cfg = json.loads(body.decode("utf-8") or "{}")
                merge = query.get("merge", ["0"])[0] not in ("0", "", "false")
                with st.lock:
                    new = validate_config(cfg, st.config if merge else None)
                    st.config = new
                self._send(200, {"ok": True, "config": new})
            except (ValueError, ConfigError) as e:
                self._send(400, {"ok": False, "error": str(e)})
        elif path == "/_control/config" and method == "GET":
            with st.lock:
                cfg = st.config
            self._send(200, {"ok": True, "config": cfg})
        else:
            self._send(404, {"ok": False, "error": "unknown control endpoint %s %s" % (method, path)})

    # ---- providers ----

    def _auth(self, provider):
        h = self.headers
        if provider == "gemini":
            key = h.get("x-goog-api-key")
        elif provider == "openai":
            a = h.get("Authorization")
            key = None
            if a is not None:
                key = a[7:] if a.startswith("Bearer ") else ""
        else:
            key = h.get("x-api-key")
        present = key is not None and key != ""
        expected = self.state.api_key
        ok = None if expected is None else (present and key == expected)
        return present, ok

    def _provider(self, method, provider, path, model, raw):
        st = self.state
        seq = st.enter()
        t0 = time.time()
        entry = {"seq": seq, "provider": provider, "path": path, "method": method, "model": model}
        status = 500
        try:
            status = self._provider_inner(method, provider, model, raw, entry)
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True
            entry["client_gone"] = True
        finally:
            entry["status"] = status
            entry["elapsed_ms"] = round((time.time() - t0) * 1000, 1)
            # Recorded before in_flight drops, so "in_flight == 0" means every answer is counted.
            st.record(provider, status, entry)
            st.leave()

    def _provider_inner(self, method, provider, model, raw, entry):
        st = self.state
        with st.lock:
            cfg = st.config
        present, ok = self._auth(provider)
        entry["auth_present"] = present
        entry["auth_ok"] = ok
        resp_headers = {}
        if provider == "openai":
            resp_headers["x-request-id"] = "req_fake%d" % entry["seq"]
        elif provider == "anthropic":
            resp_headers["request-id"] = "req_fake%d" % entry["seq"]

        def fail(e):
            entry["error"] = e.message
            self._send(e.status, error_for(provider, e.status, e.message, model), resp_headers)
            return e.status

        if method != "POST":
            return fail(BadRequest("method %s not allowed, use POST" % method, 405))
        # auth: with --api-key the key must be present and equal; without it Gemini and Anthropic
        # still need their key header (any value); OpenAI-compatible servers may go without.
        if ok is False or (ok is None and not present and provider != "openai"):
            msgs = {"gemini": "API key not valid. Please pass a valid API key.",
                    "openai": "Incorrect API key provided." if present else
                    "You didn't provide an API key. You need to provide your API key in an Authorization header using Bearer auth (i.e. Authorization: Bearer YOUR_KEY).",
                    "anthropic": "invalid x-api-key" if present else "x-api-key header is required"}
            return fail(BadRequest(msgs[provider], 401, "auth"))
        ctype = (self.headers.get("Content-Type") or "").lower()
        if not ctype.startswith("application/json"):
            return fail(BadRequest("Content-Type must be application/json (got %r)" % (ctype or None)))
        if provider == "anthropic":
            v = self.headers.get("anthropic-version")
            entry["anthropic_version"] = v
            if v != "2023-06-01":
                return fail(BadRequest("anthropic-version: header must be 2023-06-01 (got %r)" % v))
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as e:
            return fail(BadRequest("Invalid JSON payload received. %s" % e))
        try:
            req = {"gemini": parse_gemini, "openai": parse_openai, "anthropic": parse_anthropic}[provider](body)
        except BadRequest as e:
            return fail(e)
        if model is None:
            model = req["model"]
        entry["model"] = model
        turns = req["turns"]
        first = turns[0]
        images = first["images"]
        user_texts = ["\n".join(t["texts"]) for t in turns if t["role"] == "user"]
        prompt = user_texts[-1]
        kind = classify_prompt(prompt)
        entry.update({
            "turns": len(turns),
            "system": req["system"],
            "user_texts": user_texts,
            "assistant_texts": ["\n".join(t["texts"]) for t in turns if t["role"] == "assistant"],
            "prompt": prompt,
            "prompt_kind": kind,
            "layout": req["layout"],
            "image_count": len(images),
            "image_mimes": [i["mime"] for i in images],
            "image_bytes": [i["bytes"] for i in images],
            "image_sha256": [i["sha256"] for i in images],
            "temperature": req["temperature"],
            "token_cap_fields": req["token_cap_fields"],
        })
        if provider == "openai":
            entry["image_detail"] = [i.get("detail") for i in images]

        if cfg["known_models"] is not None and model not in cfg["known_models"]:
            msg = {"gemini": "models/%s is not found for API version v1beta, or is not supported for generateContent." % model,
                   "openai": "The model `%s` does not exist or you do not have access to it." % model,
                   "anthropic": "model: %s" % model}[provider]
            return fail(BadRequest(msg, 404, "not_found"))

        with st.lock:
            st.served[provider] += 1
            k = st.served[provider]
        entry["served_index"] = k

        delay = cfg["latency_ms"] + cfg["slow_ms"]
        if cfg["latency_jitter_ms"]:
            delay += random.Random(entry["seq"]).uniform(0, cfg["latency_jitter_ms"])
        if delay > 0:
            time.sleep(delay / 1000.0)

        rl = cfg["rate_limit"]
        if rl is not None and k <= rl["count"]:
            body, extra = rate_limited(provider, model, rl["retry_after_s"])
            resp_headers.update(extra)
            entry["injected"] = "rate_limit"
            self._send(429, body, resp_headers)
            return 429
        if cfg["insufficient_quota"]:
            status, body = quota_exhausted(provider, model)
            entry["injected"] = "insufficient_quota"
            self._send(status, body, resp_headers)
            return status
        if k <= cfg["fail_first"] or (cfg["fail_every"] and k % cfg["fail_every"] == 0):
            fs = cfg["fail_status"]
            status = fs.get(provider, 503) if isinstance(fs, dict) else fs
            entry["injected"] = "fail_first" if k <= cfg["fail_first"] else "fail_every"
            self._send(status, injected_failure(provider, status, model), resp_headers)
            return status

        truth = None
        if len(images) == 2:
            truth = st.dataset.lookup(images[0]["sha256"], images[1]["sha256"])
        decision = decide(cfg, truth)
        biased = position_biased(cfg, images)
        if biased:
            decision = "second"  # "Image 2", whatever the images show
        entry["truth"] = truth
        entry["decision"] = decision
        entry["position_biased"] = biased
        with st.lock:
            st.answered[provider] += 1
            n = st.answered[provider]
        text, digit = make_answer(cfg, kind, decision, n)
        finish = "stop"
        if cfg["enforce_token_cap"] and words(text) > req["cap"]:
            text = " ".join(text.split()[:req["cap"]])
            finish = "length"
        entry["finish"] = finish
        if cfg["safety_block"]:
            entry["injected"] = "safety_block"
            text = None
        entry["answer"] = text
        entry["answer_digit"] = digit
        usage = None
        if cfg["usage"]:
            all_text = [req["system"] or ""] + [x for t in turns for x in t["intro"] + t["texts"]]
            prompt_tokens = 258 * len(images) + sum(words(x) for x in all_text)
            usage = (prompt_tokens, 0 if text is None else max(1, words(text)))
            entry["usage"] = list(usage)
        body = success_body(provider, model, entry["seq"], text, finish, usage)
        if cfg["malformed_json"]:
            entry["injected"] = "malformed_json"
            data = json.dumps(body).encode()
            self._send(200, data[:max(1, len(data) // 2)], resp_headers)
            return 200
        self._send(200, body, resp_headers)
        return 200


class Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 256
    allow_reuse_address = True


def make_server(host, port, state, verbose=False):
    handler = type("BoundHandler", (Handler,), {"state": state, "verbose": verbose})
    return Server((host, port), handler)


def load_config_arg(arg):
    if arg is None:
        return {}
    if arg.startswith("@"):
        with open(arg[1:]) as f:
            arg = f.read()
    return json.loads(arg)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Fake VLM HTTP server (Gemini, OpenAI, Anthropic wire formats)")
    ap.add_argument("--port", type=int, default=0, help="TCP port, 0 = pick a free one (default)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port-file", help="write the bound port here (atomically) once listening")
    ap.add_argument("--config", help="behaviour config: JSON text or @FILE")
    ap.add_argument("--dataset", action="append", default=[], help="DIR/<task>/<label>/<id>{0,1}.png (repeatable)")
    ap.add_argument("--api-key", help="expected API key (401 when missing or different)")
    ap.add_argument("--verbose", action="store_true", help="log every request to stderr")
    args = ap.parse_args(argv)

    try:
        config = validate_config(load_config_arg(args.config))
    except (ValueError, ConfigError, OSError) as e:
        print("fake_vlm_server: bad --config: %s" % e, file=sys.stderr)
        return 2
    dataset = Dataset()
    for d in args.dataset:
        dataset.add_dir(d)
    state = State(config, dataset, args.api_key)
    server = make_server(args.host, args.port, state, args.verbose)
    port = server.server_address[1]

    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True)
    thread.start()
    if args.port_file:
        tmp = "%s.tmp.%d" % (args.port_file, os.getpid())
        with open(tmp, "w") as f:
            f.write("%d\n" % port)
        os.replace(tmp, args.port_file)
    print("fake_vlm_server listening on %s:%d (dataset pairs: %d)" % (args.host, port, len(dataset.pairs)), flush=True)
    while not stop.wait(0.5):
        pass
    server.shutdown()
    server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
