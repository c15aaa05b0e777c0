"""`goalflow-viz serve` in a real browser: the Rerun web viewer (opened at the URL exactly as printed) and the Viser
page side by side, used the way a reviewer does, offline.

One server, one browser context and the two pages are shared by the tests of this module, in file order: layout at
open, σ drags (timed: slider -> new plan visible in the Rerun view), a ground click, a pinned plan through a
re-plan, and last the console and network record of everything before it.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from rerun.blueprint.api import Container, View

from goalflow_viz.recording import blueprint
from tests.browser.browser_pages import (
    UNAVOIDABLE_HOSTS,
    PageLog,
    ServedCommand,
    changed_fraction,
    drag_slider,
    fraction_near,
    magenta_pixels,
    replan_number,
    rerun_view_region,
    screenshot_rgb,
    settled_screenshot,
    start_served,
    viewer_state,
    viser_input_value,
    viser_slider_thumb,
    viser_text,
    wait_for,
)
from tests.browser.conftest import RERUN_VIEWPORT, VISER_VIEWPORT, open_context

SCENE_3D = "Scene 3D / BEV"  # the interactive blueprint's 3D view: the left 3/5 of the Scene tab
BACKGROUND = (20, 20, 25)  # the blueprint's 3D-view background
SIGMA = "noise sigma"
DRAGS = 3
CHANGED = 0.002  # share of the 3D view's pixels that must change for "a new plan is drawn"


def view_names(node: Container | View) -> set[str]:
    """The names of every view (not container) in a blueprint tree."""
    if isinstance(node, Container):
        return set().union(*(view_names(child) for child in node.contents))
    return {node.name} if node.name else set()


def scene_3d_region(rerun_page: Any) -> tuple[int, int, int, int]:
    """Where the viewer draws the 3D view (from its widget tree), checked to be where the blueprint puts it."""
    region = wait_for(lambda: rerun_view_region(rerun_page, SCENE_3D), f"the {SCENE_3D!r} view on the Rerun page")
    x, _, width, height = region
    assert x + width <= 0.65 * RERUN_VIEWPORT["width"] and width >= 0.5 * RERUN_VIEWPORT["width"], region
    assert height >= 0.4 * RERUN_VIEWPORT["height"], region
    return region


@dataclass
class Pages:
    served: ServedCommand
    rerun: Any
    viser: Any
    log: PageLog
    out_dir: Path
    opened_at: float
    _region: tuple[int, int, int, int] | None = None

    @property
    def region(self) -> tuple[int, int, int, int]:
        """The 3D view's region on the Rerun page (found once; the layout does not move)."""
        if self._region is None:
            self._region = scene_3d_region(self.rerun)
        return self._region


@pytest.fixture(scope="module")
def pages(chromium: Any, small_split: tuple[Path, str, Path],
          tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pages]:
    data_root, split, maps_root = small_split
    served = start_served(["serve", "--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split])
    context, log = open_context(chromium)
    try:
        rerun_page = context.new_page()
        opened_at = time.monotonic()
        rerun_page.goto(served.rerun_url, timeout=180_000)
        viser_page = context.new_page()
        viser_page.set_viewport_size(VISER_VIEWPORT)
        viser_page.goto(served.viser_url, timeout=180_000)
        yield Pages(served, rerun_page, viser_page, log, tmp_path_factory.mktemp("browser_serve"), opened_at)
    finally:
        context.close()
        served.stop()


def test_the_designed_layout_is_active_at_open(pages: Pages) -> None:
    assert pages.served.rerun_url.startswith("http://127.0.0.1:") and ":0/" not in pages.served.rerun_url
    expected = view_names(blueprint.interactive_blueprint().root_container)
    assert "Scene 3D / BEV" in expected

    def designed_layout() -> bool:
        state = viewer_state(pages.rerun)
        return b"interactive-" in state and b"replan" in state and all(n.encode() in state for n in expected)

    wait_for(designed_layout, "the viewer state to hold the interactive blueprint's views and the replan timeline")
    print(f"\nthe designed layout was active {time.monotonic() - pages.opened_at:.0f} s after the page was opened")
    # Any frame will do (the background shows around the scene from the first one): no wait for a settled view.
    wait_for(lambda: fraction_near(screenshot_rgb(pages.rerun, pages.region), BACKGROUND) > 0.05,
             f"over 5 % of the 3D view's region in its background colour {BACKGROUND}")


def test_a_sigma_drag_shows_a_new_plan_in_the_scene_view_by_itself(pages: Pages) -> None:
    viser_slider_thumb(pages.viser, SIGMA)  # the control page is up
    wait_for(lambda: replan_number(pages.viser) >= 1, "the first plan on the Viser page")
    latencies_ms: list[float] = []
    screenshot_ms: list[float] = []
    for _ in range(DRAGS):
        before = settled_screenshot(pages.rerun, pages.region, "the Scene view to settle before a drag")
        number, value = replan_number(pages.viser), viser_slider_thumb(pages.viser, SIGMA)["value"]
        released = drag_slider(pages.viser, SIGMA, 16)
        shot_ms: list[float] = []

        def redrawn(before=before, shot_ms=shot_ms) -> bool:  # noqa: ANN001 - bound per drag
            start = time.monotonic()
            after = screenshot_rgb(pages.rerun, pages.region)
            shot_ms.append((time.monotonic() - start) * 1e3)
            return changed_fraction(before, after) > CHANGED

        wait_for(redrawn, "a new plan in the Rerun Scene view after a σ drag", poll_s=0.0)
        latencies_ms.append((time.monotonic() - released) * 1e3)
        screenshot_ms.append(shot_ms[-1])  # the figure's resolution: the frame came within the last screenshot
        assert viser_slider_thumb(pages.viser, SIGMA)["value"] != value, "the drag did not move σ"
        wait_for(lambda n=number: replan_number(pages.viser) > n, "the Viser page to report the re-plan")
    median = statistics.median(latencies_ms)
    record = {"slider_to_visible_plan_ms": latencies_ms, "median_ms": median, "load_average": _load(),
              "last_screenshot_ms": screenshot_ms}
    (pages.out_dir / "slider_to_visible_plan.json").write_text(json.dumps(record, indent=1))
    print(f"\nslider -> new plan visible in the browser: median {median:.0f} ms over {DRAGS} drags "
          f"({', '.join(f'{v:.0f}' for v in latencies_ms)} ms; the detecting screenshot took "
          f"{statistics.median(screenshot_ms):.0f} ms), load average {record['load_average']}; "
          f"written to {pages.out_dir / 'slider_to_visible_plan.json'}")


def test_a_ground_click_in_the_preview_switches_the_goal_source(pages: Pages) -> None:
    assert viser_input_value(pages.viser, "goal source") != "override"
    number = replan_number(pages.viser)
    # The preview camera looks down the road ahead of the ego: left of and above the canvas centre is ground.
    pages.viser.mouse.click(0.375 * VISER_VIEWPORT["width"], 0.41 * VISER_VIEWPORT["height"])
    wait_for(lambda: viser_input_value(pages.viser, "goal source") == "override",
             "the goal source dropdown to read 'override'")
    wait_for(lambda: replan_number(pages.viser) > number, "the re-plan at the clicked goal")


def test_the_pinned_plan_stays_visible_after_a_replan(pages: Pages) -> None:
    unpinned = settled_screenshot(pages.rerun, pages.region, "the Scene view to settle before pinning")
    baseline = magenta_pixels(unpinned)
    pages.viser.get_by_role("button", name="Pin as reference").click()
    wait_for(lambda: "reference: re-plan" in viser_text(pages.viser), "the page to name the pinned re-plan")
    number = replan_number(pages.viser)
    drag_slider(pages.viser, SIGMA, -24)
    wait_for(lambda: replan_number(pages.viser) > number, "the re-plan after the pin")
    wait_for(lambda: "Δ PDMS" in viser_text(pages.viser), "the Δ table on the Viser page")
    needed = max(60, 3 * baseline)
    wait_for(lambda: magenta_pixels(screenshot_rgb(pages.rerun, pages.region)) > needed,
             f"more than {needed} magenta pixels (the pinned plan) in the Scene view; {baseline} before the pin")


def test_no_console_errors_but_the_requests_rerun_cannot_turn_off(pages: Pages) -> None:
    log = pages.log
    print(f"\nblocked requests: {len(log.blocked)} to {sorted(log.blocked_hosts())}; "
          f"console errors: {len(log.console_errors)}, unexplained: {len(log.unexplained_errors())}")
    assert log.blocked_hosts() <= UNAVOIDABLE_HOSTS, f"requests outside the machine: {sorted(log.blocked)}"
    assert log.unexplained_errors() == []


def _load() -> float:
    return round(os.getloadavg()[0], 1)
