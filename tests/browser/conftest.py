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


# SwiftShader draws every pixel on the CPU, so the page size is most of what a frame costs: the Rerun page at
# 1024 x 640 (the blueprint's views are found in its widget tree, not at fixed pixels) and the Viser page, whose
# 3D preview draws without pause while it is open, at 800 x 500 (~20 % of a core instead of ~55 % at 1280 x 800).
RERUN_VIEWPORT = {"width": 1024, "height": 640}
VISER_VIEWPORT = {"width": 800, "height": 500}


def open_context(chromium: Any) -> tuple[Any, PageLog]:
    """A fresh browser context whose requests leave the machine only as recorded, blocked attempts."""
    context = chromium.new_context(viewport=RERUN_VIEWPORT)
    log = PageLog()
    log.guard(context)
    return context, log
