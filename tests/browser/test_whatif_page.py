"""The page's "What if" folder in a real browser (the system Chromium through Playwright): a mouse click on an
agent in the Viser 3D view picks it, "Remove agent" removes it, and the page then shows the plan of the edited
scene: its what-if summary, and the comparison of the original (logged) plan, pinned by the edit, with it.

The session runs in this process (a real Viser server, the demo planner, the real worker) on a one-log demo-world
split, so the test knows where the browser's camera is (Viser reports it) and clicks where the agent is drawn:
its centre projected through that camera onto the canvas. Only the page (its canvas and text) is driven and read;
the session is asked only where the camera is and which agents the frame holds. Skipped, with the reason, where
Playwright or Chromium is missing."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import PlanParams
from goalflow_core.model.vocabulary import synthetic_vocabulary
from goalflow_core.world.generate import generate_dataset
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.interactive.whatif import agent_rows
from tests.browser.browser_pages import viser_text, wait_for
from tests.browser.conftest import VISER_VIEWPORT
from tests.viz.test_interactive import MemoryRecordings
from tests.world.conftest import small_config


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InteractiveSession]:
    import torch

    root = tmp_path_factory.mktemp("whatif_world")
    generate_dataset(root, small_config())
    world = NavsimDataset(root, "demo", maps_root=root / "maps", use_index_cache=False)
    torch.manual_seed(0)
    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size)
    planner = GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = InteractiveSession(server, world, planner, MemoryRecordings(tmp_path_factory.mktemp("rrd")),
                             defaults=PlanParams(samples=8, steps=2), split=world).start()
    assert app.wait_idle(180)
    yield app
    app.close()
    server.stop()


def _settled_camera(server: viser.ViserServer, quiet_s: float = 1.0) -> Any:
    """The browser's camera once it has stopped moving (the damped controls coast on a software GPU)."""
    def camera() -> tuple[Any, np.ndarray] | None:
        clients = list(server.get_clients().values())
        return None if not clients else (clients[0].camera, np.array(clients[0].camera.position, dtype=np.float64))

    last, since = camera(), time.monotonic()

    def resting() -> Any:
        nonlocal last, since
        now = camera()
        if now is None or last is None or np.linalg.norm(now[1] - last[1]) > 1e-6:
            last, since = now, time.monotonic()
            return None
        return now[0] if time.monotonic() - since >= quiet_s else None

    return wait_for(resting, "the browser's camera to come to rest", timeout=60, poll_s=0.1)


def _project(camera: Any, point: np.ndarray, width: float, height: float) -> tuple[float, float, float]:
    """(u, v, depth): `point` (world) on a `width` x `height` canvas through Viser's camera (OpenCV axes: x right,
    y down, z forward; `fov` vertical, radians)."""
    w, x, y, z = (float(v) for v in camera.wxyz)
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    local = rotation.T @ (np.asarray(point, dtype=np.float64) - np.asarray(camera.position, dtype=np.float64))
    focal = (height / 2) / math.tan(float(camera.fov) / 2)
    return width / 2 + focal * local[0] / local[2], height / 2 + focal * local[1] / local[2], float(local[2])


def _canvas_hit(page: Any, x: float, y: float) -> bool:
    """Whether the page point (x, y) is on the 3D canvas (not under the control panel or another element)."""
    return page.evaluate("([x, y]) => { const e = document.elementFromPoint(x, y); return !!e && "
                         "e.tagName === 'CANVAS'; }", [x, y])


def test_clicking_an_agent_and_removing_it_shows_the_edited_plan_against_the_original(
        chromium: Any, session: InteractiveSession) -> None:
    page = chromium.new_page(viewport=VISER_VIEWPORT)
    try:
        page.goto(f"http://127.0.0.1:{session.server.get_port()}", timeout=180_000)
        wait_for(lambda: "showing re-plan #1: final" in viser_text(page), "the first plan on the page")
        camera = _settled_camera(session.server)
        rect = page.evaluate("() => { const c = Array.from(document.querySelectorAll('canvas')).sort((a, b) => "
                             "b.clientWidth * b.clientHeight - a.clientWidth * a.clientHeight)[0]; "
                             "const r = c.getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }")
        left, top, width, height = rect
        # the agents whose outline's centre is on the visible canvas, the largest on screen first
        candidates = []
        for row in agent_rows(session.whatif._scene):
            u, v, depth = _project(camera, np.array([row.box[0], row.box[1], 0.05]), width, height)
            if depth > 1.0 and _canvas_hit(page, left + u, top + v):
                candidates.append((row.box[3] * row.box[4] / depth ** 2, row.track, left + u, top + v))
        assert candidates, "no agent of the frame is drawn on the visible canvas"
        _, track, x, y = max(candidates)
        page.mouse.click(x, y)  # a real click in the 3D view, on the agent's outline
        wait_for(lambda: "selected: " in viser_text(page) and track in viser_text(page),
                 f"the page to show agent {track} selected")
        assert "showing re-plan #1: final" in viser_text(page)  # picking plans nothing (the goal did not move)
        page.get_by_role("button", name="Remove agent").click()

        def edited_plan_shown() -> bool:
            text = viser_text(page)
            return ("Δ PDMS (current #2 − original #1)" in text and f"remove agent {track}" in text
                    and "what-if, 1 edit" in text and "showing re-plan #2: final" in text)

        try:
            wait_for(edited_plan_shown, "the edited plan and its comparison with the original on the page")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; the page shows:\n{viser_text(page)}") from None
        text = viser_text(page)
        assert "original #1, the logged scene's plan" in text
        assert "re-rendered by the demo world" in text
    finally:
        page.close()

