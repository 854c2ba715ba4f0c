"""The Competency UI in a real browser: headless Chromium (Selenium) against the real ``caml serve``.

The server runs as a subprocess on the tiny pipeline's artifacts; the page's rendered fields must be
the API's answer for the same bytes (an uploaded frame, a gallery frame the analyzer overrides, a
broken upload whose 4xx message must appear in the error box, and a stream of frames whose window
verdict must be the API's for the same frames sent with their history). The last view is saved as a
screenshot in the test's temp dir. Needs Debian's chromium and chromium-driver (scripts/install-system-deps.sh).
"""
from __future__ import annotations

import base64
import importlib.util
import json
import re
from pathlib import Path

import httpx
import pyarrow.parquet as pq
import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
UI_TIMEOUT_S = 30
from stages.predict.obstacles.assess import CONTINUE, OVERRIDE  # noqa: E402
from tests.integration.serving import caml_serve  # noqa: E402


def _screenshot_helpers():
    """scripts/screenshot_ui.py (not a package): the browser set-up shared with the README's screenshot."""
    spec = importlib.util.spec_from_file_location("screenshot_ui", REPO / "scripts" / "screenshot_ui.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ui = _screenshot_helpers()
# No skip: the browser is part of the set-up (make setup runs scripts/install-system-deps.sh), so a
# missing one is a broken install and must fail loudly.
assert ui.CHROMIUM.exists() and ui.CHROMEDRIVER.exists(), \
    "Debian's chromium and chromium-driver are not installed: run scripts/install-system-deps.sh"

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


@pytest.fixture(scope="module")
def server(tiny_obstacle_repo, tmp_path_factory):
    """``caml serve`` on the tiny repo's artifacts, bound to loopback; yields its base URL."""
    with caml_serve(tiny_obstacle_repo, tmp_path_factory.mktemp("ui")) as url:
        yield url


@pytest.fixture(scope="module")
def browser():
    driver = ui.chromium_driver()
    try:
        yield driver
    finally:
        driver.quit()


def _api_assess(url: str, png: bytes, name: str = "frame.png") -> dict:
    resp = httpx.post(f"{url}/assess", files={"image": (name, png, "image/png")}, timeout=30)
    assert resp.status_code == 200, resp.text
    return resp.json()


def _text(driver, element_id: str) -> str:
    return driver.find_element(By.ID, element_id).text


def _percent(text: str) -> float:
    m = re.search(r"(\d+(?:\.\d+)?) %", text)
    assert m, f"no percentage in {text!r}"
    return float(m.group(1))


def _same_percent(text: str, fraction: float) -> bool:
    """The first percentage of ``text`` is ``fraction`` as the UI rounds it (one decimal)."""
    return abs(_percent(text) - 100 * fraction) <= 0.05 + 1e-9


def test_ui_renders_the_api_assessment(tiny_obstacle_repo, server, browser, tmp_path):
    frames = pq.read_table(tiny_obstacle_repo / "data/simulate/obstacle_frames.parquet", columns=["frame_id", "png"])
    # a familiar frame if one of the first few is (it shows a historical accuracy), else the first
    candidates = [(png, _api_assess(server, png)) for png in frames.column("png").to_pylist()[:12]]
    png, expected = next((c for c in candidates if c[1]["familiar"]), candidates[0])
    upload = tmp_path / "uploaded_frame.png"
    upload.write_bytes(png)

    ui.open_ui(browser, server, UI_TIMEOUT_S)
    assert not browser.find_element(By.ID, "error").is_displayed()
    browser.find_element(By.ID, "file").send_keys(str(upload))
    decision = ui.wait_for_assessment(browser, f"upload:{upload.name}", UI_TIMEOUT_S)

    # the rendered fields are the API's for the same bytes
    assert expected["decision"] in (CONTINUE, OVERRIDE) and expected["decision"] in decision.lower()
    assert _same_percent(_text(browser, "expected-accuracy"), expected["expected_accuracy"])
    assert expected["strategy_label"] in _text(browser, "strategy")
    assert f"{expected['strategy_probability']:.2f}" in _text(browser, "strategy")
    ml = _text(browser, "ml-decision")
    assert expected["ml_decision"] in ml.lower() and f"{expected['p_blocked']:.2f}" in ml
    familiarity = _text(browser, "familiarity")
    assert re.search(rf"\b{expected['similar_count']}\s+similar experience", familiarity)
    assert re.search(r"\bunfamiliar\b" if not expected["familiar"] else r"\bfamiliar\b", familiarity)
    hist = re.search(r"historical accuracy\s+(.*)", familiarity, re.IGNORECASE)
    assert hist, familiarity
    if expected["historical_accuracy"] is None:
        assert hist.group(1).startswith("—")
    else:
        assert _same_percent(hist.group(1), expected["historical_accuracy"])
    shown = [li.text for li in browser.find_elements(By.CSS_SELECTOR, "#statements li")]
    assert shown == expected["statements"]
    assert "unknown" in _text(browser, "truth")          # an upload's truth is not known
    assert "total" in _text(browser, "timings") and " ms" in _text(browser, "timings")
    img = browser.find_element(By.ID, "image")
    assert img.is_displayed() and browser.execute_script("return arguments[0].naturalWidth", img) > 0
    conditions = _text(browser, "conditions")
    for c in expected["performance_conditions"] + expected["strategy_conditions"]:
        assert c["name"] in conditions and c["effect"] in conditions

    # a 4xx's message appears in the error box
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"this is not a PNG")
    api_error = httpx.post(f"{server}/assess", files={"image": ("broken.png", broken.read_bytes(), "image/png")})
    assert 400 <= api_error.status_code < 500
    browser.find_element(By.ID, "file").send_keys(str(broken))
    WebDriverWait(browser, UI_TIMEOUT_S).until(lambda d: d.find_element(By.ID, "error").is_displayed())
    shown_error = _text(browser, "error")
    # the message (its parenthesised cause may name a Python object's address, which differs per call)
    assert str(api_error.status_code) in shown_error and api_error.json()["detail"].split(" (")[0] in shown_error

    # a frame dropped onto the drop zone (a synthetic drop event: WebDriver cannot drag files in)
    browser.execute_script("""
        const bytes = Uint8Array.from(atob(arguments[0]), (c) => c.charCodeAt(0));
        const data = new DataTransfer();
        data.items.add(new File([bytes], "dropped.png", { type: "image/png" }));
        document.getElementById("drop").dispatchEvent(new DragEvent("drop", { dataTransfer: data, bubbles: true }));
    """, base64.b64encode(png).decode())
    decision = ui.wait_for_assessment(browser, "upload:dropped.png", UI_TIMEOUT_S)
    assert expected["decision"] in decision.lower()
    assert not browser.find_element(By.ID, "error").is_displayed()          # a new assessment clears it

    # a gallery frame the analyzer overrides: a sensor fault's if the tiny run has one, else any
    gallery = httpx.get(f"{server}/gallery", timeout=10).json()
    assert {g["group"] for g in gallery} == {"train world", "test world", "sensor fault"}
    items = browser.find_elements(By.CSS_SELECTOR, "#gallery .gallery-item")
    assert sorted(int(i.get_attribute("data-frame-id")) for i in items) == sorted(g["frame_id"] for g in gallery)
    answers = {}
    for g in sorted(gallery, key=lambda g: g["group"] != "sensor fault"):
        frame = httpx.get(f"{server}/gallery/{g['frame_id']}.png", timeout=10)
        assert frame.status_code == 200 and frame.headers["content-type"] == "image/png"
        answers[g["frame_id"]] = _api_assess(server, frame.content)
    overridden = [g for g in sorted(gallery, key=lambda g: g["group"] != "sensor fault")
                  if answers[g["frame_id"]]["decision"] == OVERRIDE]
    assert overridden, "the analyzer overrides none of the gallery frames"
    pick = overridden[0]
    item = browser.find_element(By.CSS_SELECTOR, f'.gallery-item[data-frame-id="{pick["frame_id"]}"]')
    assert item.get_attribute("data-group") == pick["group"]
    item.click()
    decision = ui.wait_for_assessment(browser, f"gallery:{pick['frame_id']}", UI_TIMEOUT_S)
    assert OVERRIDE in decision.lower()
    for reason in answers[pick["frame_id"]]["reasons"]:
        assert reason in decision
    truth = _text(browser, "truth")
    assert pick["truth"] in truth.lower()
    right = answers[pick["frame_id"]]["ml_decision"] == pick["truth"]
    assert ("ML right" if right else "ML wrong") in truth
    assert _same_percent(_text(browser, "expected-accuracy"), answers[pick["frame_id"]]["expected_accuracy"])

    # several files chosen at once: a new stream in file-name order, its window verdict beside the
    # frame's familiarity, the one the API gives the same frames sent with their stream's history
    n_window = httpx.get(f"{server}/health", timeout=10).json()["window"]["frames"]
    names = ["002_c.png", "000_a.png", "001_b.png"]
    for name, png_i in zip(names, frames.column("png").to_pylist()[3:6]):
        (tmp_path / name).write_bytes(png_i)
    history, windows = [], []
    for name in sorted(names):
        resp = httpx.post(f"{server}/assess", files={"image": (name, (tmp_path / name).read_bytes(), "image/png")},
                          data={"stream_familiarity": json.dumps(history)}, timeout=30)
        assert resp.status_code == 200, resp.text
        history.append(resp.json()["familiarity"])
        windows.append(resp.json()["window"])
    browser.find_element(By.ID, "file").send_keys("\n".join(str(tmp_path / n) for n in names))
    ui.wait_for_assessment(browser, "upload:002_c.png", UI_TIMEOUT_S)
    assert _text(browser, "stream-count") == "Stream: 3 frames"
    shown_window = _text(browser, "window")
    assert windows[-1]["verdict"] in shown_window and f"{windows[-1]['frames']} of {n_window}" in shown_window
    assert ("partial window" in shown_window) == windows[-1]["partial"]
    browser.find_element(By.ID, "stream-reset").click()
    assert _text(browser, "stream-count") == "Stream: no frames yet" and "new stream" in _text(browser, "window")
    browser.find_element(By.ID, "file").send_keys(str(tmp_path / "001_b.png"))
    ui.wait_for_assessment(browser, "upload:001_b.png", UI_TIMEOUT_S)
    assert f"1 of {n_window}" in _text(browser, "window") and _text(browser, "stream-count") == "Stream: 1 frame"

    # no script errors along the way (the 4xx of the broken upload is a network entry, expected)
    script_errors = [e for e in browser.get_log("browser") if e.get("source") == "javascript"]
    assert not script_errors, script_errors

    # the README's screenshot is made from the default artifacts (scripts/screenshot_ui.py); this one
    # (tiny 64 px frames) stays in the test's temp dir
    out = ui.save_screenshot(browser, tmp_path / "competency_ui.png")
    assert out.stat().st_size > 10_000
