"""The web inspector (``ar3l-reward-server --ui-listen``) in headless Chromium, against a real
reward server: sessions list, session page, pair browser (images, label history, overrule),
labelling by keyboard, reward trace, escaping of untrusted strings, and the bearer-token form.

Needs Chromium, chromedriver and Selenium (Debian: ``chromium chromium-driver
python3-selenium``); skipped without them.

Environment:
    AR3L_INSPECTOR_SCREENSHOTS=1: save the screenshots to ``docs/images/inspector-<view>.png``
        (the images of docs/inspector.md); otherwise they go to pytest's tmp_path.
    AR3L_INSPECTOR_ASSETS_DIR=DIR: pass ``--ui-assets-dir DIR`` so the server serves the
        asset files from disk instead of its embedded copy (to test asset changes without
        rebuilding), e.g. ``services/reward/inspector/assets``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pytest

import ar3l
from conftest import AUTH_TOKEN, REPO, SMALL_MODELS, ServerProcess, running_server

try:
    from selenium import webdriver
    from selenium.common.exceptions import (
        JavascriptException,
        StaleElementReferenceException,
        TimeoutException,
    )
    from selenium.webdriver.chrome.service import Service as ChromeService
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait
except ImportError:  # pragma: no cover - depends on the machine
    webdriver = None

CHROMIUM = os.environ.get("AR3L_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = (
    os.environ.get("AR3L_CHROMEDRIVER") or shutil.which("chromedriver") or "/usr/bin/chromedriver"
)


def _missing() -> str:
    if webdriver is None:
        return "selenium is not installed (Debian: python3-selenium)"
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        return f"chromium not found ({CHROMIUM}; Debian: chromium)"
    if not (os.path.isfile(CHROMEDRIVER) and os.access(CHROMEDRIVER, os.X_OK)):
        return f"chromedriver not found ({CHROMEDRIVER}; Debian: chromium-driver)"
    return ""


MISSING = _missing()
pytestmark = pytest.mark.skipif(bool(MISSING), reason=MISSING or "browser available")

SCREENSHOTS = os.environ.get("AR3L_INSPECTOR_SCREENSHOTS") == "1"
ASSETS_DIR = os.environ.get("AR3L_INSPECTOR_ASSETS_DIR", "")
WAIT_S = 20.0
XSS_GOAL = "<script>window.__pwned=1</script><b>x</b>"
XSS_ANSWER = 'Image 2 is closer. <img src=x id="pwn-img"><script>window.__pwned=2</script> ANSWER: 2'
GOAL = "Move the white block to the right."

# Loopback only: never through a proxy from the environment.
OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))


# ---- server, API and data helpers ----------------------------------------------------------------
def ui_args() -> List[str]:
    args = ["--ui-listen", "127.0.0.1:0"]
    if ASSETS_DIR:
        args += ["--ui-assets-dir", str(Path(ASSETS_DIR).resolve())]
    return args


def find_ui_port(server: ServerProcess, timeout_s: float = 15.0) -> int:
    """The UI port from the server's `serving` log line (`"ui_port":N`)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = server.log(max_chars=1 << 20)
        match = re.search(r'"ui_port"\s*:\s*(\d+)', text)
        if match and int(match.group(1)) > 0:
            return int(match.group(1))
        if server.process is not None and server.process.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f'the server logged no "ui_port" (is --ui-listen supported?); log:\n{server.log()}')


def http(
    base: str,
    path: str,
    *,
    method: str = "GET",
    body: Any = None,
    token: Optional[str] = None,
) -> Tuple[int, bytes, Dict[str, str]]:
    headers = {"Accept": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    data = None
    if body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    request = urllib.request.Request(base + path, data=data, headers=headers, method=method)
    try:
        with OPENER.open(request, timeout=15) as response:
            return response.status, response.read(), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, error.read(), dict(error.headers)


def api_get(base: str, path: str, token: Optional[str] = None) -> Dict[str, Any]:
    status, data, _ = http(base, path, token=token)
    assert status == 200, f"GET {path}: {status} {data[:300]!r}"
    return json.loads(data)


def query_by_id(base: str, session_id: str, query_id: int, token: Optional[str] = None) -> Dict:
    """One query of the API's queries list (any status), found by id."""
    data = api_get(base, f"/api/v1/sessions/{session_id}/queries?limit=200", token)
    for query in data["queries"]:
        if int(query["id"]) == int(query_id):
            return query
    raise AssertionError(f"query {query_id} not in {[q['id'] for q in data['queries']]}")


def block_frame(position: int, size: int = 64) -> np.ndarray:
    """A sky, a ground and a white block at column 4 + 5 * position (0..10)."""
    y, x = np.mgrid[0:size, 0:size]
    frame = np.zeros((size, size, 3), dtype=np.uint8)
    frame[..., 0] = 30 + y
    frame[..., 1] = 50 + x
    frame[..., 2] = 110
    frame[44:, :] = (70, 110, 60)
    x0 = 4 + 5 * position
    frame[30:44, x0 : x0 + 8] = 255
    return frame


def trajectory(steps: int, phase: float) -> List[int]:
    return [int(round(5 + 5 * np.sin(t / 6.0 + phase))) for t in range(steps)]


def feed(session: ar3l.Session, env_id: str, positions: Sequence[int], episode: int = 0) -> None:
    frames = np.stack([block_frame(p) for p in positions])
    session.compute_rewards(
        frames,
        steps=range(len(positions)),
        env_ids=env_id,
        episode_ids=f"{env_id}-{episode}",
        ground_truth=[float(p) for p in positions],
        raise_on_item_error=True,
    )


def wait_for(predicate: Callable[[], Any], what: str, timeout_s: float = WAIT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.05)


def lease(session: ar3l.Session, n: int) -> List[ar3l.LeasedQuery]:
    queries: List[ar3l.LeasedQuery] = []
    for _ in range(100):
        queries += session.lease_queries(
            n - len(queries), lease_ms=120000, labeler_id="scripted-test", max_wait_ms=200
        )
        if len(queries) >= n:
            return queries
    raise AssertionError(f"only {len(queries)} of {n} queries could be leased")


def scripted_label(query: ar3l.LeasedQuery) -> int:
    a, b = query.ground_truth_first, query.ground_truth_second
    if a is None or b is None or a == b:
        return -1
    return 1 if b > a else 0


def make_session_with_queries(
    client: ar3l.RewardClient, goal: str, *, labels: int, envs: Dict[str, int]
) -> Tuple[ar3l.Session, Dict[int, int]]:
    """A session whose sampler queued a query per step of `envs` ({env: steps}), `labels` of
    them labelled by source "scripted" (returned as {query id: label}), trained after every
    two labels."""
    session = client.create_session(
        goal,
        **{**SMALL_MODELS, "seed": 5},
        pairs_per_1000_steps=1000,
        replay_keep_fraction=1.0,
        updates_per_1000_steps=0,
        batch_size=8,
    )
    for i, (env_id, steps) in enumerate(envs.items()):
        feed(session, env_id, trajectory(steps, phase=1.3 * i))
    wait_for(
        lambda: session.refresh().info.counters.queries_pending >= labels + 25,
        "the sampler's queries",
    )
    labelled: Dict[int, int] = {}
    # rounds of two labels and a short training run: a model version (timeline point) each
    for start in range(0, labels, 2):
        queries = lease(session, min(2, labels - start))
        records = []
        for q in queries:
            labelled[q.id] = scripted_label(q)
            records.append(
                ar3l.QueryLabel(
                    q.id,
                    labelled[q.id],
                    source_backend="scripted",
                    prompt_style="S1",
                    raw_answer=XSS_ANSWER,
                    latency_ms=3,
                )
            )
        outcomes = session.ingest_labels(records, raise_on_rejected=True)
        assert all(o.accepted for o in outcomes)
        session.train(8)
    return session, labelled


# ---- browser helpers ---------------------------------------------------------------------------
def new_driver() -> "webdriver.Chrome":
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        "--no-proxy-server",
        "--disable-extensions",
    ):
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=ChromeService(executable_path=CHROMEDRIVER), options=options)
    driver.set_window_size(1400, 1000)
    driver.set_page_load_timeout(30)
    return driver


def wait(driver: Any, condition: Callable[[Any], Any], what: str, timeout_s: float = WAIT_S) -> Any:
    try:
        return WebDriverWait(
            driver,
            timeout_s,
            poll_frequency=0.05,
            ignored_exceptions=(StaleElementReferenceException, JavascriptException),
        ).until(condition)
    except TimeoutException:
        status = driver.execute_script(
            "var s = document.getElementById('status'); return s ? s.textContent : '';"
        )
        raise AssertionError(
            f"timed out after {timeout_s} s waiting for {what} (url {driver.current_url}, "
            f"status line {status!r})"
        ) from None


def css(driver: Any, selector: str) -> List[Any]:
    return driver.find_elements(By.CSS_SELECTOR, selector)


def go(driver: Any, base: str, hash_route: str) -> None:
    driver.get(f"{base}/ui/{hash_route}")


def severe_entries(driver: Any) -> List[Dict[str, Any]]:
    return [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def assert_no_console_errors(driver: Any) -> None:
    severe = severe_entries(driver)
    assert not severe, "console errors:\n" + "\n".join(e["message"] for e in severe)


def images_loaded(driver: Any, selector: str) -> List[int]:
    """naturalWidth of every image matching `selector` (0 while loading)."""
    return driver.execute_script(
        "return Array.from(document.querySelectorAll(arguments[0]))"
        ".map(function (i) { return i.complete ? i.naturalWidth : 0; });",
        selector,
    )


def screenshot(driver: Any, directory: Path, view: str) -> Path:
    """Saves the whole page (window stretched to the page's height, at most 2000 px)."""
    height = int(driver.execute_script("return document.documentElement.scrollHeight;"))
    driver.set_window_size(1400, max(1000, min(height + 100, 2000)))
    time.sleep(0.3)
    path = directory / f"inspector-{view}.png"
    assert driver.save_screenshot(str(path)), f"could not save {path}"
    driver.set_window_size(1400, 1000)
    return path


# ---- fixtures --------------------------------------------------------------------------------------
class Inspector:
    def __init__(self, server: ServerProcess, client: ar3l.RewardClient) -> None:
        self.server = server
        self.client = client
        self.base = f"http://127.0.0.1:{find_ui_port(server)}"
        self.session, self.labelled = make_session_with_queries(
            client, GOAL, labels=8, envs={"cam-a": 48, "cam-b": 30}
        )
        # a second episode rewarded by the trained models (the reward trace shows both)
        feed(self.session, "cam-a", trajectory(40, phase=2.0), episode=1)
        self.xss = client.create_session(
            XSS_GOAL, **{**SMALL_MODELS, "seed": 6}, pairs_per_1000_steps=0
        )

    @property
    def sid(self) -> str:
        return self.session.id


@pytest.fixture(scope="module")
def inspector(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Inspector]:
    directory = tmp_path_factory.mktemp("inspector-server")
    with running_server(directory, ui_args()) as server:
        with ar3l.RewardClient(server.address, timeout=30.0) as client:
            yield Inspector(server, client)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    driver = new_driver()
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if SCREENSHOTS:
        directory = REPO / "docs" / "images"
        directory.mkdir(parents=True, exist_ok=True)
        return directory
    return tmp_path_factory.mktemp("inspector-screenshots")


# ---- tests ---------------------------------------------------------------------------------------------
def test_assets_are_served_without_token(inspector: Inspector) -> None:
    for path, kind in (("/ui/", "text/html"), ("/ui/app.js", "javascript"), ("/ui/style.css", "text/css")):
        status, data, headers = http(inspector.base, path)
        assert status == 200 and data, f"{path}: {status}"
        content_type = {k.lower(): v for k, v in headers.items()}.get("content-type", "")
        assert kind in content_type, f"{path}: content type {content_type!r}"
    page = http(inspector.base, "/ui/")[1].decode()
    assert "onclick=" not in page.lower() and "onload=" not in page.lower()
    assert "token-form" in page and "token-input" in page


def test_sessions_list(inspector: Inspector, browser: Any, shots: Path) -> None:
    go(browser, inspector.base, "")
    row = f'tr.session-row[data-id="{inspector.sid}"]'
    wait(browser, lambda d: css(d, row), "the session's row in #sessions-table")
    wait(browser, lambda d: css(d, f'tr.session-row[data-id="{inspector.xss.id}"]'), "the second row")
    cells = css(browser, f"{row} td")
    assert GOAL in [c.text for c in cells]
    assert not css(browser, "#token-form") or not css(browser, "#token-form")[0].is_displayed()
    screenshot(browser, shots, "sessions")
    assert_no_console_errors(browser)


def test_goal_and_answers_render_as_text(inspector: Inspector, browser: Any) -> None:
    go(browser, inspector.base, "#/")
    row = f'tr.session-row[data-id="{inspector.xss.id}"]'
    wait(browser, lambda d: css(d, row), "the <script> session's row")
    texts = [c.get_attribute("textContent") for c in css(browser, f"{row} td")]
    assert XSS_GOAL in texts, texts
    assert not css(browser, "#sessions-table b"), "the goal's <b> became an element"
    assert browser.execute_script("return typeof window.__pwned;") == "undefined"

    go(browser, inspector.base, f"#/s/{inspector.xss.id}")
    wait(browser, lambda d: d.find_element(By.ID, "session-goal").get_attribute("textContent") == XSS_GOAL, "the goal as text")
    assert not css(browser, "#session-goal *")

    # a VLM answer with markup (the scripted labels' raw_answer) in the pair browser
    go(browser, inspector.base, f"#/s/{inspector.sid}/pairs?status=labelled")
    wait(browser, lambda d: css(d, ".raw-answer pre"), "a raw answer")
    pre = css(browser, ".raw-answer pre")[0]
    assert pre.get_attribute("textContent") == XSS_ANSWER
    assert not css(browser, "#pwn-img") and not css(browser, ".raw-answer pre *")
    assert browser.execute_script("return typeof window.__pwned;") == "undefined"
    assert_no_console_errors(browser)


def test_session_page(inspector: Inspector, browser: Any, shots: Path) -> None:
    go(browser, inspector.base, "#/")
    row = f'tr.session-row[data-id="{inspector.sid}"]'
    wait(browser, lambda d: css(d, row), "the session's row")
    css(browser, f"{row} td.goal-cell")[0].click()  # a click on the row (not the id link) opens it
    wait(browser, lambda d: d.current_url.endswith(f"#/s/{inspector.sid}"), "the session page's URL")
    labels = inspector.client.get_session(inspector.sid).info.counters.labels
    assert labels == len(inspector.labelled)
    wait(browser, lambda d: d.find_element(By.ID, "label-count").text == str(labels), "#label-count")
    wait(
        browser,
        lambda d: css(d, "#chart-loss path.series-absolute")
        and css(d, "#chart-loss path.series-absolute")[0].get_attribute("d"),
        "the loss curve (two trained versions)",
    )
    wait(
        browser,
        lambda d: css(d, "#chart-labels path.series-labels")
        and css(d, "#chart-labels path.series-labels")[0].get_attribute("d"),
        "the label throughput curve",
    )
    assert css(browser, "#config-table tr") and css(browser, "#counters-table tr")
    goal = browser.find_element(By.ID, "session-goal").get_attribute("textContent")
    assert goal == GOAL
    # auto-refresh: a new label shows within a few seconds without reloading
    before = int(browser.find_element(By.ID, "label-count").text)
    query = lease(inspector.session, 1)[0]
    inspector.session.ingest_labels(
        [ar3l.QueryLabel(query.id, scripted_label(query), source_backend="scripted")],
        raise_on_rejected=True,
    )
    inspector.labelled[query.id] = scripted_label(query)
    wait(browser, lambda d: d.find_element(By.ID, "label-count").text == str(before + 1), "the refreshed #label-count", 10)
    screenshot(browser, shots, "session")
    assert_no_console_errors(browser)


def test_pair_browser(inspector: Inspector, browser: Any, shots: Path) -> None:
    # newest first, 20 a page; "older" loads the next page (next_before)
    go(browser, inspector.base, f"#/s/{inspector.sid}/pairs")
    wait(browser, lambda d: len(css(d, ".pair")) >= 20, "a page of pairs")
    first_page = len(css(browser, ".pair"))
    ids = [int(p.get_attribute("data-query-id")) for p in css(browser, ".pair")]
    assert ids == sorted(ids, reverse=True), "newest first"
    older = browser.find_element(By.ID, "older")
    assert older.is_displayed()
    older.click()
    wait(browser, lambda d: len(css(d, ".pair")) > first_page, "an older page")
    ids = [int(p.get_attribute("data-query-id")) for p in css(browser, ".pair")]
    assert ids == sorted(ids, reverse=True) and len(set(ids)) == len(ids)

    # the labelled ones (filters: status and source), both frames at their natural size,
    # loaded through fetch (blob: URLs, so they can carry the token)
    go(browser, inspector.base, f"#/s/{inspector.sid}/pairs?status=labelled&source=scripted")
    qid = max(inspector.labelled)
    pair = f'.pair[data-query-id="{qid}"]'
    wait(browser, lambda d: css(d, pair), f"query {qid} in the pair browser")
    statuses = {p.get_attribute("data-status") for p in css(browser, ".pair")}
    assert statuses == {"labelled"}, statuses
    widths = wait(
        browser,
        lambda d: (lambda w: w if len(w) == 2 and all(w) else None)(
            images_loaded(d, f"{pair} img.first-frame, {pair} img.second-frame")
        ),
        "both frames of the pair",
    )
    query = query_by_id(inspector.base, inspector.sid, qid)
    assert widths == [query["first_frame"]["width"], query["second_frame"]["width"]]
    src = css(browser, f"{pair} img.first-frame")[0].get_attribute("src")
    assert src.startswith("blob:"), src
    entries = css(browser, f"{pair} .label-entry")
    assert [e.get_attribute("data-source") for e in entries] == ["scripted"]
    assert len(css(browser, f"{pair} .overrule")) == 3
    wait(browser, lambda d: all(images_loaded(d, ".pair img.frame")), "the list's frames")
    screenshot(browser, shots, "pairs")
    assert_no_console_errors(browser)


def test_overrule(inspector: Inspector, browser: Any) -> None:
    qid = min(inspector.labelled)
    old = inspector.labelled[qid]
    new = -1 if old != -1 else 1
    go(browser, inspector.base, f"#/s/{inspector.sid}/pairs?status=labelled")
    pair = f'.pair[data-query-id="{qid}"]'
    wait(browser, lambda d: css(d, f"{pair} .overrule"), f"the overrule buttons of query {qid}")
    css(browser, f'{pair} .overrule[data-label="{new}"]')[0].click()
    wait(
        browser,
        lambda d: css(d, f'{pair} .label-entry.overruled[data-source="scripted"]')
        and css(d, f'{pair} .label-entry[data-source="human"]:not(.overruled)'),
        "the overruled scripted label and the human one",
    )
    labels = query_by_id(inspector.base, inspector.sid, qid)["labels"]
    assert [(l["source_backend"], l["label"], l["effective"]) for l in labels] == [
        ("scripted", old, False),
        ("human", new, True),
    ], labels
    assert labels[1]["overrules_label_id"] == labels[0]["id"]
    assert_no_console_errors(browser)


def test_labelling_with_the_keyboard(inspector: Inspector, browser: Any, shots: Path) -> None:
    go(browser, inspector.base, f"#/s/{inspector.sid}/label")
    view = browser.find_element(By.ID, "label-view")
    qid = int(wait(browser, lambda d: view.get_attribute("data-query-id"), "a leased query"))
    wait(browser, lambda d: (lambda w: len(w) == 2 and all(w))(images_loaded(d, "#label-view img")), "the frames")
    assert not browser.find_element(By.ID, "no-pending").is_displayed()
    screenshot(browser, shots, "label")
    counters = lambda: inspector.client.get_session(inspector.sid).info.counters  # noqa: E731
    before = counters().labels
    ActionChains(browser).send_keys("2").perform()
    wait_for(lambda: counters().labels >= before + 1, "the label over gRPC", 10)
    wait(browser, lambda d: view.get_attribute("data-query-id") != str(qid), "the next query")
    time.sleep(1.0)
    assert counters().labels == before + 1, "pressing 2 once must store exactly one label"
    labels = query_by_id(inspector.base, inspector.sid, qid)["labels"]
    assert [(l["source_backend"], l["label"]) for l in labels] == [("human", 1)], labels
    assert query_by_id(inspector.base, inspector.sid, qid)["status"] == "labelled"
    # `s` skips: the next query is another one and nothing is labelled
    shown = view.get_attribute("data-query-id")
    if shown:
        ActionChains(browser).send_keys("s").perform()
        wait(browser, lambda d: view.get_attribute("data-query-id") != shown, "the query after a skip")
        assert counters().labels == before + 1
    assert_no_console_errors(browser)


def test_no_pending_query(inspector: Inspector, browser: Any) -> None:
    go(browser, inspector.base, f"#/s/{inspector.xss.id}/label")  # samples no queries
    wait(browser, lambda d: d.find_element(By.ID, "no-pending").is_displayed(), "#no-pending")
    assert not browser.find_element(By.ID, "label-view").get_attribute("data-query-id")
    assert_no_console_errors(browser)


def test_reward_trace(inspector: Inspector, browser: Any, shots: Path) -> None:
    go(browser, inspector.base, f"#/s/{inspector.sid}/trace")
    wait(browser, lambda d: css(d, "#env-select option"), "the env picker")
    envs = [o.get_attribute("value") for o in css(browser, "#env-select option")]
    assert sorted(envs) == ["cam-a", "cam-b"], envs
    go(browser, inspector.base, f"#/s/{inspector.sid}/trace?env=cam-a")
    dual = "svg#trace-chart path.series-dual"
    wait(browser, lambda d: css(d, dual) and css(d, dual)[0].get_attribute("d"), "the dual reward line")
    for series in ("absolute", "relative"):
        assert css(browser, f"svg#trace-chart path.series-{series}")[0].get_attribute("d")
    chart = css(browser, "svg#trace-chart")[0]
    frame = browser.find_element(By.ID, "trace-frame")
    ActionChains(browser).move_to_element_with_offset(chart, -chart.size["width"] // 4, 0).perform()
    left = wait(browser, lambda d: frame.get_attribute("data-index"), "the frame under the cursor")
    ActionChains(browser).move_to_element_with_offset(chart, chart.size["width"] // 4, 0).perform()
    wait(browser, lambda d: frame.get_attribute("data-index") != left, "another frame")
    assert int(frame.get_attribute("data-index")) > int(left)
    wait(browser, lambda d: (lambda w: w and all(w))(images_loaded(d, "img#trace-frame")), "the frame image")
    screenshot(browser, shots, "trace")
    assert_no_console_errors(browser)


def test_bearer_token_form(tmp_path: Path) -> None:
    token_file = tmp_path / "token"
    token_file.write_text(AUTH_TOKEN + "\n")
    with running_server(tmp_path / "server", ui_args() + ["--auth-token-file", str(token_file)]) as server:
        base = f"http://127.0.0.1:{find_ui_port(server)}"
        assert http(base, "/api/v1/sessions")[0] == 401
        assert http(base, "/api/v1/sessions", token="wrong")[0] == 401
        assert http(base, "/ui/app.js")[0] == 200  # assets need no token
        with ar3l.RewardClient(server.address, token=AUTH_TOKEN, timeout=30.0) as client:
            session, _ = make_session_with_queries(client, GOAL, labels=0, envs={"cam-a": 40})
            driver = new_driver()
            try:
                go(driver, base, "")
                wait(driver, lambda d: d.find_element(By.ID, "token-form").is_displayed(), "#token-form")
                assert not css(driver, "tr.session-row")
                field = driver.find_element(By.ID, "token-input")
                field.send_keys(AUTH_TOKEN)
                field.send_keys(Keys.ENTER)
                wait(driver, lambda d: css(d, f'tr.session-row[data-id="{session.id}"]'), "the session after the token")
                assert not driver.find_element(By.ID, "token-form").is_displayed()
                stored = driver.execute_script(
                    "return [Object.keys(sessionStorage).map(function (k) {"
                    " return sessionStorage.getItem(k); }), localStorage.length, document.cookie];"
                )
                assert stored == [[AUTH_TOKEN], 0, ""], stored
                # images need the header too (fetched as blobs); the token is not asked again
                go(driver, base, f"#/s/{session.id}/pairs")
                wait(driver, lambda d: (lambda w: len(w) >= 2 and all(w))(images_loaded(d, ".pair img.frame")), "frames with the token")
                assert not driver.find_element(By.ID, "token-form").is_displayed()
            finally:
                driver.quit()
