"""The two viewers colour every role alike: a reviewer with the Viser preview and the Rerun page side by side reads
the same trajectory in the same colour (output, chosen, shadow, samples, goal, reference, ego, agents, drivable)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_viz import palette
from goalflow_viz.interactive.preview import AgentsElement, DrivableAreaElement, TrajectoriesElement
from goalflow_viz.interactive.session import InteractiveSession
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.recording import paths
from tests.viz.scene_fixture import Recording
from tests.viz.test_interactive import TEST_DEFAULTS, MemoryRecordings


def _rgb(packed: int) -> tuple[int, int, int]:
    """Rerun's packed 0xRRGGBBAA colour -> (r, g, b)."""
    return tuple(int(packed).to_bytes(4, "big")[:3])  # type: ignore[return-value]


@pytest.fixture
def pinned_page(small_split: tuple[Path, str, Path], tmp_path: Path) -> Iterator[tuple[InteractiveSession,
                                                                                        Recording]]:
    """A page on the small split after a plan, a pin and a second plan (so every role is drawn), and its
    recording as Rerun's reader reads it."""
    data_root, split, maps_root = small_split
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    recordings = MemoryRecordings(tmp_path)
    session = InteractiveSession(server, NavsimDataset(data_root, split, maps_root), load_planner(ModelSpec()),
                                 recordings, defaults=TEST_DEFAULTS).start()
    try:
        assert session.wait_idle(120)
        session.pin.pin_button.value = True
        assert session.wait_idle(60) and session.pinned is not None
        session.plan_controls.numeric["sigma"].value = 0.3
        assert session.wait_idle(60) and len(session.history) == 2
        yield session, recordings.read(session.loaded_token)
    finally:
        session.close()
        server.stop()


def _element(session: InteractiveSession, kind: type) -> object:
    return next(e for e in session.preview.active if isinstance(e, kind))


def test_preview_and_rerun_colour_every_role_alike(pinned_page) -> None:
    session, rec = pinned_page
    trajectories = _element(session, TrajectoriesElement)
    preview = {name: tuple(int(v) for v in line.colors.reshape(-1, 3)[0]) for name, line in trajectories.lines.items()}
    preview["goal"] = tuple(int(v) for v in trajectories.goal.color)
    preview["reference"] = tuple(int(v) for v in session.preview.reference.handle.colors.reshape(-1, 3)[0])
    preview["ego"] = tuple(int(v) for v in _element(session, AgentsElement).ego.colors.reshape(-1, 3)[0])
    preview["drivable"] = tuple(int(v) for v in _element(session, DrivableAreaElement).handle.color)
    rerun = {
        "samples": _rgb(rec.last(paths.PLAN_SAMPLES, "LineStrips3D:colors")[0]),
        "chosen": _rgb(rec.last(paths.PLAN_CHOSEN, "LineStrips3D:colors")[0]),
        "shadow": _rgb(rec.last(paths.PLAN_SHADOW, "LineStrips3D:colors")[0]),
        "output": _rgb(rec.last(paths.PLAN_OUTPUT, "LineStrips3D:colors")[0]),
        "goal": _rgb(rec.last(paths.GOAL_SELECTED, "Points3D:colors")[0]),
        "reference": _rgb(rec.last(paths.PLAN_REFERENCE_OUTPUT, "LineStrips3D:colors")[0]),
        "ego": _rgb(rec.last(paths.EGO_BOX, "Boxes3D:colors")[0]),
        "drivable": _rgb(rec.last(paths.MAP_DRIVABLE, "Mesh3D:albedo_factor")[0]),
    }
    roles = {"samples": palette.SAMPLES, "chosen": palette.CHOSEN, "shadow": palette.SHADOW,
             "output": palette.OUTPUT, "goal": palette.GOAL, "reference": palette.REFERENCE, "ego": palette.EGO,
             "drivable": palette.DRIVABLE}
    assert set(preview) == set(rerun) == set(roles)
    for name, role in roles.items():
        assert preview[name] == rerun[name] == role.colour, name
    # the three trajectories a reviewer must not confuse have three colours, none of them the reference's
    assert len({roles[n].colour for n in ("output", "chosen", "shadow", "reference")}) == 4


def test_agents_wear_their_class_colour_in_both_viewers(pinned_page) -> None:
    session, rec = pinned_page
    agents = _element(session, AgentsElement).agents
    annotations = session.last_replan.scene.current_frame.annotations
    outline_colours = agents.colors.reshape(len(annotations.names), 4 * 2, 3)[:, 0]
    context = rec.last(paths.AGENTS, "AnnotationContext:context")[0]
    rerun_colours = {entry["class_description"]["info"]["label"]: _rgb(entry["class_description"]["info"]["color"])
                     for entry in context}
    assert len(annotations.names), "the small split's scene should have agents"
    for name, colour in zip(annotations.names, outline_colours, strict=True):
        assert tuple(int(v) for v in colour) == rerun_colours[str(name)] == palette.agent_colour(str(name))
