"""The browser tests drive the served pages in the system Chromium through Playwright (the `test` extra).

Every test here is skipped, with the reason, where Playwright cannot be imported or no Chromium executable exists
(`apt-get install chromium`); nothing else skips them. Playwright's own browser downloads are never used.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser.browser_pages import CHROMIUM_ARGS, PageLog, find_chromium

CHROMIUM = find_chromium()
SKIP_REASON = (
    "Playwright is not installed (pip install -e '.[test]')" if importlib.util.find_spec("playwright") is None
    else "no Chromium executable (apt-get install chromium, or set GOALFLOW_CHROMIUM)" if CHROMIUM is None
    else None
)
_HERE = Path(__file__).parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if SKIP_REASON is None:
        return
    for item in items:
        if _HERE in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.skip(reason=SKIP_REASON))


@pytest.fixture(scope="session")
def chromium() -> Iterator[Any]:
    """One headless system Chromium for the whole browser suite (its start is seconds of a loaded machine)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=list(CHROMIUM_ARGS))
        yield browser
        browser.close()


def open_context(chromium: Any) -> tuple[Any, PageLog]:
    """A fresh browser context whose requests leave the machine only as recorded, blocked attempts."""
    context = chromium.new_context(viewport={"width": 1280, "height": 800})
    log = PageLog()
    log.guard(context)
    return context, log
