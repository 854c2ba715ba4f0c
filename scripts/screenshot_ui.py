#!/usr/bin/env python
"""A screenshot of the Competency UI with one gallery frame assessed (the README's docs/competency_ui.png).

    caml serve --port 8000 &                       # the service on the pipeline's artifacts
    python scripts/screenshot_ui.py [--url http://127.0.0.1:8000] [--frame-id ID] [--out docs/competency_ui.png]
    python scripts/screenshot_ui.py --stream DIR --out docs/competency_ui_stream.png   # DIR's frames as one stream

Drives Debian's headless Chromium (packages chromium, chromium-driver; scripts/install-system-deps.sh)
with Selenium through the system chromedriver: nothing is downloaded. Without --frame-id it takes the
first gallery frame of --group (default "sensor fault"); with --stream, DIR's PNG frames chosen at once
(one stream, in file-name order) instead, shot after the last. The browser helpers here are also the UI test's
(tests/integration/test_ui_browser.py).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
WIDTH, HEIGHT = 1280, 900
DECISIONS = ("continue normal operation", "manual override recommended")
DOCS = Path(__file__).resolve().parents[1] / "docs"


def chromium_driver(width: int = WIDTH, height: int = HEIGHT):
    """Headless system Chromium through the system chromedriver (no Selenium Manager, no network)."""
    os.environ.setdefault("SE_AVOID_STATS", "true")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    for path in (CHROMIUM, CHROMEDRIVER):
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: run scripts/install-system-deps.sh "
                                    "(Debian packages chromium, chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                f"--window-size={width},{height}", "--hide-scrollbars", "--force-device-scale-factor=1"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=opts)
    # --window-size is the window's, not the page's: make the viewport itself width × height
    inner = driver.execute_script("return [window.innerWidth, window.innerHeight];")
    if inner != [width, height]:
        driver.set_window_size(2 * width - inner[0], 2 * height - inner[1])
    return driver


def wait_for_assessment(driver, source: str, timeout: float = 30.0) -> str:
    """Wait until the UI shows the assessment of ``source`` ("upload:NAME" or "gallery:ID"); returns
    the #decision text. An error shown in #error instead raises AssertionError with its text."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    def shown(d):
        result = d.find_element(By.ID, "result")
        if result.get_attribute("data-source") != source:
            return False
        if result.get_attribute("data-state") == "error":
            return "error"
        text = d.find_element(By.ID, "decision").text
        return text if result.get_attribute("data-state") == "done" and any(
            k in text.lower() for k in DECISIONS) else False

    got = WebDriverWait(driver, timeout, poll_frequency=0.1).until(shown)
    if got == "error":
        raise AssertionError(f"the UI shows an error for {source}: {driver.find_element(By.ID, 'error').text}")
    return got


def open_ui(driver, url: str, timeout: float = 30.0) -> None:
    """Load the UI and wait for its gallery."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(url.rstrip("/") + "/")
    WebDriverWait(driver, timeout).until(EC.presence_of_element_located((By.CSS_SELECTOR, "#gallery .gallery-item")))


def assess_gallery_frame(driver, frame_id: int | None = None, group: str = "sensor fault",
                         timeout: float = 30.0) -> int:
    """Click a gallery frame (``frame_id``, else the first of ``group``) and wait for its assessment."""
    from selenium.webdriver.common.by import By

    sel = (f'.gallery-item[data-frame-id="{frame_id}"]' if frame_id is not None
           else f'.gallery-item[data-group="{group}"]')
    items = driver.find_elements(By.CSS_SELECTOR, sel)
    if not items:
        raise LookupError(f"no gallery item matches {sel}")
    item = items[0]
    frame_id = int(item.get_attribute("data-frame-id"))
    item.click()
    wait_for_assessment(driver, f"gallery:{frame_id}", timeout)
    return frame_id


def assess_stream(driver, folder: Path, timeout: float = 30.0) -> Path:
    """Choose ``folder``'s PNG frames at once (a new stream, in file-name order); wait for the last one's
    assessment."""
    from selenium.webdriver.common.by import By

    files = sorted(Path(folder).glob("*.png"))
    if not files:
        raise FileNotFoundError(f"{folder}: no .png frames")
    driver.find_element(By.ID, "file").send_keys("\n".join(str(f.resolve()) for f in files))
    wait_for_assessment(driver, f"upload:{files[-1].name}", timeout * len(files))
    return files[-1]


def save_screenshot(driver, out: Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    driver.execute_script("document.activeElement && document.activeElement.blur(); window.scrollTo(0, 0);")
    if not driver.save_screenshot(str(out)):
        raise OSError(f"the screenshot could not be written to {out}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the running service (default %(default)s)")
    ap.add_argument("--frame-id", type=int, default=None, help="the gallery frame to assess")
    ap.add_argument("--group", default="sensor fault", help="without --frame-id: its group's first frame")
    ap.add_argument("--stream", type=Path, default=None, help="a folder of frames to assess as one stream")
    ap.add_argument("--out", type=Path, default=DOCS / "competency_ui.png")
    ap.add_argument("--width", type=int, default=WIDTH)
    ap.add_argument("--height", type=int, default=HEIGHT)
    args = ap.parse_args(argv)
    driver = chromium_driver(args.width, args.height)
    try:
        open_ui(driver, args.url)
        shown = (assess_stream(driver, args.stream) if args.stream
                 else f"frame {assess_gallery_frame(driver, args.frame_id, args.group)}")
        out = save_screenshot(driver, args.out)
    finally:
        driver.quit()
    print(f"{shown}: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
