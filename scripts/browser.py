"""A headless chromium driven by selenium, for the page's test and benchmark."""
from __future__ import annotations

import shutil


def headless_chromium(width: int = 1400, height: int = 900):
    """(driver, None), or (None, the reason there is none)."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return None, "selenium is not installed (pip install -e '.[test]')"
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not (browser and driver):
        return None, "no chromium and chromedriver (apt-get install chromium chromium-driver)"
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              f"--window-size={width},{height}"):
        opts.add_argument(a)
    try:
        return webdriver.Chrome(service=Service(driver), options=opts), None
    except Exception as e:          # selenium's WebDriverException and the like: say why
        return None, f"chromium did not start: {type(e).__name__}: {str(e).splitlines()[0]}"


# what the page keeps in window.spott, as numbers (docs/view.md)
PAGE_STATS_JS = """
const t = spott.frameTimes, lat = spott.latencies;
return {first_paint_ms: spott.firstPaint, frames: spott.frames, errors: spott.errors,
        frames_per_second: t.length > 1 ? (t.length - 1) / ((t[t.length - 1] - t[0]) / 1000) : null,
        latency_ms_mean: lat.length ? lat.reduce((a, b) => a + b, 0) / lat.length : null,
        latency_ms_p99: lat.length ? lat.slice().sort((a, b) => a - b)[Math.floor(0.99 * (lat.length - 1))] : null,
        latency_ms_max: lat.length ? Math.max(...lat) : null};
"""
