"""`goalflow-viz scene --interactive` in a real browser, with every re-plan progressive: the Rerun page printed by
the command opens in the designed layout with the scene drawn in its 3D view, a σ drag on the Viser page redraws it
with no other click, and both pages end on the FINAL plan, not on its provisional stage.

The session is made to show each re-plan in two stages, 8 samples and then all of them (`--provisional-samples 8`,
whatever the plan's cost on the machine running the test). Both
stages sit at one `replan` index, the final one logged last, so the viewer's Decision view, following the newest
index, must show the final plan's decision ("chosen sample: #i of M", no "PROVISIONAL"), and the Viser status
"final, M samples". The Rerun side is read from the viewer's widget tree, not from screenshots.
(`test_serve_page` covers the rest of the page on `goalflow-viz serve`, which runs the same session.)"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from goalflow_viz.recording import blueprint
from tests.browser.browser_pages import (
    changed_fraction,
    click_rerun_button,
    drag_slider,
    fraction_near,
    replan_number,
    rerun_texts,
    screenshot_rgb,
    settled_screenshot,
    start_served,
    viewer_state,
    viser_text,
    wait_for,
)
from tests.browser.conftest import VISER_VIEWPORT, open_context
from tests.browser.test_serve_page import BACKGROUND, CHANGED, SIGMA, scene_3d_region, view_names

PROVISIONAL = 8  # samples of each re-plan's provisional stage
_FINAL_STATUS = re.compile(r"showing re-plan #(\d+): final, (\d+) samples")


@pytest.fixture(scope="module")
def pages(chromium: Any, small_split: tuple[Path, str, Path]) -> Iterator[tuple[Any, Any]]:
    data_root, split, maps_root = small_split
    served = start_served(["scene", "--interactive", "--data-root", str(data_root), "--maps-root", str(maps_root),
                           "--split", split], provisional_samples=PROVISIONAL)
    context, _ = open_context(chromium)
    try:
        rerun_page = context.new_page()
        rerun_page.goto(served.rerun_url, timeout=180_000)
        viser_page = context.new_page()
        viser_page.set_viewport_size(VISER_VIEWPORT)
        viser_page.goto(served.viser_url, timeout=180_000)
        yield rerun_page, viser_page
    finally:
        context.close()
        served.stop()


def final_on_viser(viser_page: Any, after: int) -> tuple[int, int]:
    """(index, M) once the Viser status shows a final plan newer than re-plan #`after`."""
    def final() -> tuple[int, int] | None:
        found = _FINAL_STATUS.search(viser_text(viser_page))
        return (int(found[1]), int(found[2])) if found and int(found[1]) > after else None

    index, samples = wait_for(final, f"the Viser status to show a final plan after re-plan #{after}")
    assert samples > PROVISIONAL
    assert "the full plan follows" not in viser_text(viser_page), "the Viser page still labels a provisional stage"
    return index, samples


def decision_texts(rerun_page: Any) -> list[str]:
    return [text for text in rerun_texts(rerun_page) if "chosen sample" in text or "PROVISIONAL" in text]


def final_decision_on_rerun(rerun_page: Any, index: int, samples: int) -> None:
    """The Rerun page's Decision view shows re-plan #`index`'s final decision, on the newest `replan` index."""
    def final() -> bool:
        texts = rerun_texts(rerun_page)
        decision = [text for text in texts if "chosen sample" in text or "PROVISIONAL" in text]
        return (f"#{index}" in texts and not any("PROVISIONAL" in text for text in decision)
                and any(re.search(rf"chosen sample: #\d+ of {samples}\b", text) for text in decision))

    try:
        wait_for(final, f"the Rerun Decision view to show re-plan #{index}'s final plan ({samples} samples)")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; it shows {decision_texts(rerun_page)}") from None


def test_scene_interactive_opens_in_the_designed_layout_and_ends_each_replan_on_the_final_plan(
        pages: tuple[Any, Any]) -> None:
    rerun_page, viser_page = pages
    expected = view_names(blueprint.interactive_blueprint().root_container)
    wait_for(lambda: all(name.encode() in viewer_state(rerun_page) for name in expected),
             "the viewer state to hold the interactive blueprint's views")
    region = scene_3d_region(rerun_page)
    first, samples = final_on_viser(viser_page, after=0)
    click_rerun_button(rerun_page, "Decision")  # the tab beside "Summary" below the camera grid
    final_decision_on_rerun(rerun_page, first, samples)
    before = settled_screenshot(rerun_page, region, "the Scene view to finish drawing")
    assert fraction_near(before, BACKGROUND) > 0.05, "the 3D view is not where the blueprint puts it"

    drag_slider(viser_page, SIGMA, 20)
    wait_for(lambda: changed_fraction(before, screenshot_rgb(rerun_page, region)) > CHANGED,
             "a new plan in the Rerun Scene view after a σ drag", poll_s=0.0)
    latest, samples = final_on_viser(viser_page, after=first)
    assert replan_number(viser_page) == latest
    final_decision_on_rerun(rerun_page, latest, samples)

    # The stages did reach the viewer: its Log view lists re-plan #latest's provisional line and its final one (the
    # line is logged after the decision, so it may arrive a moment after the Decision view shows the final plan).
    click_rerun_button(rerun_page, "Log")
    stages = (f"re-plan #{latest} (provisional: {PROVISIONAL} of {samples} samples): output = ",
              f"re-plan #{latest}: output = ")

    def both_lines() -> bool:
        lines = [text for text in rerun_texts(rerun_page) if text.startswith(f"re-plan #{latest}")]
        return all(any(line.startswith(stage) for line in lines) for stage in stages)

    try:
        wait_for(both_lines, f"re-plan #{latest}'s provisional and final lines in the Rerun Log view", timeout=60)
    except AssertionError as exc:
        shown = sorted({text for text in rerun_texts(rerun_page) if text.startswith("re-plan #")})
        raise AssertionError(f"{exc}; the Log view shows {shown}") from None
