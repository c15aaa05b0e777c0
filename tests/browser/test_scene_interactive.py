"""`goalflow-viz scene --interactive` in a real browser: the Rerun page printed by the command opens in the
designed layout with the scene drawn in its 3D view, and a σ drag on the Viser page redraws it with no other
click. (`test_serve_page` covers the rest of the page on `goalflow-viz serve`, which runs the same session.)"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from goalflow_viz.recording import blueprint
from tests.browser.browser_pages import (
    changed_fraction,
    drag_slider,
    fraction_near,
    replan_number,
    screenshot_rgb,
    settled_screenshot,
    start_served,
    viewer_state,
    wait_for,
)
from tests.browser.conftest import open_context
from tests.browser.test_serve_page import BACKGROUND, CHANGED, SCENE_3D_REGION, SIGMA, view_names


@pytest.fixture(scope="module")
def pages(chromium: Any, small_split: tuple[Path, str, Path]) -> Iterator[tuple[Any, Any]]:
    data_root, split, maps_root = small_split
    served = start_served(["scene", "--interactive", "--data-root", str(data_root), "--maps-root", str(maps_root),
                           "--split", split])
    context, _ = open_context(chromium)
    try:
        rerun_page = context.new_page()
        rerun_page.goto(served.rerun_url, timeout=180_000)
        viser_page = context.new_page()
        viser_page.goto(served.viser_url, timeout=180_000)
        yield rerun_page, viser_page
    finally:
        context.close()
        served.stop()


def test_scene_interactive_opens_in_the_designed_layout_and_follows_a_sigma_drag(pages: tuple[Any, Any]) -> None:
    rerun_page, viser_page = pages
    expected = view_names(blueprint.interactive_blueprint().root_container)
    wait_for(lambda: all(name.encode() in viewer_state(rerun_page) for name in expected),
             "the viewer state to hold the interactive blueprint's views")
    before = settled_screenshot(rerun_page, SCENE_3D_REGION, "the Scene view to finish drawing")
    assert fraction_near(before, BACKGROUND) > 0.05, "the 3D view is not where the blueprint puts it"
    wait_for(lambda: replan_number(viser_page) >= 1, "the first plan on the Viser page")
    number = replan_number(viser_page)
    drag_slider(viser_page, SIGMA, 20)
    wait_for(lambda: changed_fraction(before, screenshot_rgb(rerun_page, SCENE_3D_REGION)) > CHANGED,
             "a new plan in the Rerun Scene view after a σ drag", poll_s=0.0)
    wait_for(lambda: replan_number(viser_page) > number, "the Viser page to report the re-plan")
