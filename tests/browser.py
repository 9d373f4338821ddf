"""Headless Chromium through selenium for the report and viewer tests (Debian's chromium and
chromium-driver, installed by scripts/install-system-deps.sh)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

CHROMIUM = ("chromium", "chromium-browser")
ARTIFACTS = Path(os.environ.get("GSDATA_TEST_ARTIFACTS", Path(__file__).parent.parent / "out" / "test-artifacts"))
"""Where every screenshot is copied, to outlive pytest's temporary folders (CI keeps this folder as its
artifacts; $GSDATA_TEST_ARTIFACTS moves it)."""


def chrome(width: int = 1280, height: int = 1600):
    """A headless Chromium driver, or a skip that says what to install."""
    driver_exe = shutil.which("chromedriver")
    browser = next((b for b in map(shutil.which, CHROMIUM) if b), None)
    if driver_exe is None or browser is None:
        pytest.skip("headless Chromium is not installed (apt-get install chromium chromium-driver; "
                    "scripts/install-system-deps.sh does it as root)")
    from selenium import webdriver

    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={width},{height}",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--autoplay-policy=no-user-gesture-required"):
        options.add_argument(arg)
    return webdriver.Chrome(service=webdriver.ChromeService(driver_exe), options=options)


def screenshot(driver, path: Path, tries: int = 3) -> Path:
    """Save a screenshot at ``path`` and a copy of it under ARTIFACTS, and print both; software WebGL on
    loaded cores can keep the renderer busy past chromedriver's 10 s, so it is tried again."""
    from selenium.common.exceptions import TimeoutException

    for attempt in range(tries):
        try:
            driver.save_screenshot(str(path))
            break
        except TimeoutException:
            if attempt == tries - 1:
                raise
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    kept = ARTIFACTS / path.name
    shutil.copyfile(path, kept)
    print(f"screenshot: {path} (kept as {kept})")
    return path
