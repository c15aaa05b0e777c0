"""In a real browser (the system Chromium through Playwright): the arrow keys on a focused Viser slider move the
slider and leave the preview's camera where it is (`interactive.preview.SLIDER_KEY_GUARD_JS`). The same page
without the guard is the control: there the keys do rotate the camera, so the test can see the defect.

Skipped, with the reason, where Playwright or Chromium is missing."""

from __future__ import annotations

import time

import numpy as np
import pytest
import viser

from goalflow_viz.interactive.preview import PreviewLegend


def _camera(server: viser.ViserServer) -> np.ndarray | None:
    clients = list(server.get_clients().values())
    return None if not clients else np.array(clients[0].camera.position, dtype=np.float64)


def _settled_camera(server: viser.ViserServer, quiet_s: float = 0.8, timeout: float = 30.0) -> np.ndarray:
    """The camera once it has stopped moving (the damped controls coast for a while on a slow software GPU)."""
    last, since = _camera(server), time.monotonic()
    deadline = since + timeout
    while time.monotonic() < deadline:
        time.sleep(0.1)
        now = _camera(server)
        if now is None or last is None or np.linalg.norm(now - last) > 1e-6:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return now
    raise AssertionError("the camera never came to rest")


def _wait(condition, timeout: float = 30.0) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture(scope="module")
def browser(chromium):  # noqa: ANN001, ANN201 - the suite's one Chromium (conftest)
    return chromium


@pytest.mark.parametrize("guarded", [True, False], ids=["with-guard", "control-without-guard"])
def test_arrow_keys_on_a_focused_slider_leave_the_camera_alone(browser, guarded: bool) -> None:  # noqa: ANN001
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        slider = server.gui.add_slider("noise sigma", min=0.0, max=0.5, step=0.01, initial_value=0.1)
        if guarded:
            PreviewLegend(server)
        server.scene.add_icosphere("/marker", radius=1.0, color=(255, 0, 0))
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        try:
            page.goto(f"http://127.0.0.1:{server.get_port()}", timeout=60_000)
            thumb = page.locator('[role="slider"]').first
            thumb.wait_for(timeout=60_000)
            assert _wait(lambda: _camera(server) is not None, 60), "the page never sent its camera"
            # A first pointer gesture on the canvas wakes the keyboard camera (before it, keys move nothing,
            # which would hide the defect); then let the camera settle.
            page.mouse.move(500, 400)
            page.mouse.down()
            page.mouse.move(560, 410, steps=5)
            page.mouse.up()
            before = _settled_camera(server)
            thumb.focus()
            for _ in range(3):
                page.keyboard.down("ArrowRight")
                page.wait_for_timeout(400)  # held: the camera turns per frame while a key is down
                page.keyboard.up("ArrowRight")
            assert _wait(lambda: slider.value > 0.1 + 1e-9, 20), "the slider did not take the keys"
            moved = float(np.linalg.norm(_settled_camera(server) - before))
        finally:
            page.close()
        if guarded:
            assert moved < 1e-3, f"the camera moved by {moved:.4f} while a slider had the arrow keys"
        else:
            assert moved > 1e-2, "control: without the guard the arrow keys should turn the camera"
    finally:
        server.stop()
