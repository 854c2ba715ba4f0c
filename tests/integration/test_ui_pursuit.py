"""The pursuit agent's page of the Competency UI in a real browser (headless Chromium, Selenium)
against the real ``caml serve``: on the session's tiny full run (``tiny_full_repo``: every stage,
the pursuit chain through predict_pursuit included), the page's readout must be the API's for the same game, the replay GIF must load,
and an unknown game must give the API's 404 message. The last view is saved as a screenshot."""
from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.integration.serving import caml_serve
from tests.integration.test_ui_browser import UI_TIMEOUT_S, ui

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pursuit_repo(tiny_full_repo) -> Path:
    """The session's tiny full run: the obstacle artifacts the service needs, and the pursuit chain."""
    return tiny_full_repo.root


@pytest.fixture(scope="module")
def server(pursuit_repo, tmp_path_factory):
    with caml_serve(pursuit_repo, tmp_path_factory.mktemp("pursuit_serve")) as url:
        yield url


def test_api_readout_gif_and_unknown_game(server):
    r = httpx.get(f"{server}/pursuit/games/3.json", timeout=120)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["game_id"] == 3 and body["outcome"] in {"win", "max_dist_loss", "timeout_loss"}
    assert 0.0 <= body["p_capture_before"] <= 1.0
    assert all(0.0 <= c["p_capture"] <= 1.0 for c in body["checks"])
    gif = httpx.get(f"{server}/pursuit/games/3.gif", timeout=120)
    assert gif.status_code == 200 and gif.headers["content-type"] == "image/gif" and gif.content[:6] == b"GIF89a"
    missing = httpx.get(f"{server}/pursuit/games/999999.json", timeout=60)
    assert missing.status_code == 404 and "not a test game" in missing.json()["detail"]


def test_page_shows_the_api_readout_and_the_replay(server, tmp_path):
    api = httpx.get(f"{server}/pursuit/games/5.json", timeout=120).json()
    driver = ui.chromium_driver()
    try:
        driver.get(f"{server}/pursuit")
        box = driver.find_element(By.ID, "game-id")
        box.clear()
        box.send_keys("5")
        driver.find_element(By.ID, "play").click()
        wait = WebDriverWait(driver, UI_TIMEOUT_S * 4)
        wait.until(lambda d: d.find_element(By.ID, "replay").is_displayed())
        assert driver.execute_script("return document.getElementById('replay').naturalWidth") > 100
        assert driver.find_element(By.ID, "outcome").text == f"{api['outcome']} after {api['steps']} s"
        assert driver.find_element(By.ID, "supervisor").text == api["supervisor"]
        assert driver.find_element(By.ID, "p-before").text == f"{100 * api['p_capture_before']:.0f} %"
        rows = driver.find_elements(By.CSS_SELECTOR, "#checks tr")
        assert len(rows) == len(api["checks"])
        box = driver.find_element(By.ID, "game-id")
        box.clear()
        box.send_keys("999999")
        driver.find_element(By.ID, "play").click()
        wait.until(lambda d: "not a test game" in d.find_element(By.ID, "status").text)
        driver.save_screenshot(str(tmp_path / "pursuit_page.png"))
    finally:
        driver.quit()
