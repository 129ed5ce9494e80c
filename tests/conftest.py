"""Shared test setup. The browser and PDF tests use Debian's Chromium and poppler's pdftoppm:
where either is missing and such a test is collected, the run stops with a message saying how
to install them (never a silent skip); a run without them (`pytest tests/controller`) goes on."""

import os
import shutil

import pytest

CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
INSTALL_HINT = ("install Debian's packages first: sudo apt-get install -y chromium poppler-utils "
                "(.ci/run does this), or set EXO_CHROMIUM to a Chromium binary")


def chromium_path() -> str | None:
    env = os.environ.get("EXO_CHROMIUM")
    if env:
        return env if os.path.exists(env) else None
    for name in CHROMIUM_CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


# modules whose tests drive Chromium or read PDFs with poppler (besides any test using ``browser``)
NEEDS_BROWSER_OR_POPPLER = ("test_clinic_ui.py", "test_protocol_run_and_report.py")


def pytest_collection_modifyitems(session, config, items):
    needing = [i for i in items if "browser" in getattr(i, "fixturenames", ()) or
               os.path.basename(str(i.fspath)) in NEEDS_BROWSER_OR_POPPLER]
    if not needing:
        return
    missing = [name for name, ok in (("chromium", chromium_path()), ("pdftoppm", shutil.which("pdftoppm"))) if not ok]
    if missing:
        pytest.exit(f"{' and '.join(missing)} not found: {len(needing)} browser and report tests need them "
                    f"(e.g. {needing[0].nodeid}); {INSTALL_HINT}", returncode=4)


@pytest.fixture(scope="module")
def browser():
    """A real headless Chromium driven by Playwright (no browser download)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), headless=True, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture(scope="session")
def artifacts_dir():
    """Screenshots and rendered pages the tests leave for a person to look at (not committed)."""
    d = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "test-artifacts")
    os.makedirs(d, exist_ok=True)
    return d
