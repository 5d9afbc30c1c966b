"""Headless Chromium for the browser tests (the report's page, the studio): one way to start and stop it.

Debian's ``chromium`` and ``chromium-driver`` (``scripts/setup --test`` installs them as root); the tests skip,
saying so, where they are missing (:data:`HAVE_CHROMIUM`, :data:`MISSING`).
"""
from __future__ import annotations

import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
HAVE_CHROMIUM = CHROMIUM.exists() and CHROMEDRIVER.exists()
MISSING = (f"needs Debian's chromium and chromium-driver ({CHROMIUM}, {CHROMEDRIVER}): apt-get install chromium "
           "chromium-driver (scripts/setup does)")
CHROME_ARGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--window-size=1400,1000", "--force-device-scale-factor=1")


@contextmanager
def headless_chromium(*, script_timeout: float = 30):
    """A Chromium driver with a private profile and the browser console logged; quit and removed on exit."""
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for a in CHROME_ARGS:
        options.add_argument(a)
    profile = tempfile.mkdtemp(prefix="matedit-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_script_timeout(script_timeout)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
