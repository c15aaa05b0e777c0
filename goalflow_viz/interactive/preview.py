"""The light Viser 3D preview: scene elements kept apart from the controllers (`interactive.controls`).

Each element owns its scene nodes behind one contract: `name`, `applies(context)` (register only if the data
exists), `create(server, context)` once per scene, `update(result, params)` on every re-plan, `remove()`. The
`PreviewManager` is the page's view of a re-plan (`on_replan`): it updates every element and the reference's line.
Every colour is a `goalflow_viz.palette` role's, as in Rerun. The manager isolates failures: one broken element is
reported, the others keep drawing. All geometry is in the current ego frame (x forward, y left, z up, metres),
which is also the Viser world frame.

Viser point clouds are not clickable, so goal picking goes through the ground-plane click in `interactive.controls`.
"""

from __future__ import annotations

import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import viser

from goalflow_core.edits.types import SceneEdits
from goalflow_core.geometry import box_corners_2d, ego_corners
from goalflow_core.model.types import GoalScores, PlanParams, PlanResult
from goalflow_viz import colourmaps, palette
from goalflow_viz.geometry import drivable_triangles, outline_segments, trajectory_segments
from goalflow_viz.planned_scene import LoadedScene
from goalflow_viz.recording import paths
from goalflow_viz.recording.whatif import GHOST_COLOUR, MOVED_FROM_COLOUR, whatif_overlay
from goalflow_viz.replan import Replan

# The preview's legend, in drawing order: (role, how it is drawn). Its colours are the palette's, as in Rerun.
LEGEND_ENTRIES: tuple[tuple[palette.Role, str], ...] = (
    (palette.SAMPLES, "thin lines"),
    (palette.CHOSEN, "thick line"),
    (palette.SHADOW, "line, when on"),
    (palette.OUTPUT, "thickest line, on top"),
    (palette.GOAL, "ball"),
    (palette.REFERENCE, "line, when pinned"),
    (palette.EGO, "outline"),
    (palette.AGENTS, "outlines"),
    (palette.DRIVABLE, "ground"),
)
# Viser's keyboard camera (CameraControls.tsx) moves on arrow keys unless the key's target is a text field
# (`isFormElement`: INPUT / TEXTAREA / SELECT / contentEditable); a slider's thumb is a `div role="slider"`, so a
# focused slider's arrow keys would also rotate the preview. The camera listens on `document` in the bubble phase;
# stopping arrow keys from a slider at `document.body` lets the slider (React's root, inside body) handle them first
# and keeps them from the camera. Viser renders GUI HTML with innerHTML, which runs no <script>; an image's error
# handler does run, once per page (guarded by a window flag).
SLIDER_KEY_GUARD_FLAG = "__goalflowSliderKeysKeptFromCamera"
SLIDER_KEY_GUARD_JS = (
    f"if(!window.{SLIDER_KEY_GUARD_FLAG}){{window.{SLIDER_KEY_GUARD_FLAG}=true;"
    "document.body.addEventListener('keydown',function(e){var t=e.target;"
    "if(t instanceof Element&&t.closest('[role=slider]')&&String(e.key).indexOf('Arrow')===0){e.stopPropagation();}"
    "});}"
)
SLIDER_KEY_GUARD_HTML = f'<img src="data:," alt="" style="display:none" onerror="{SLIDER_KEY_GUARD_JS}">'


# -- pure helpers ------------------------------------------------------------------------------------------------


def score_colours(scores: np.ndarray) -> np.ndarray:
    """(N,) goal scores -> (N, 3) uint8 colours, exactly as Rerun's score clouds colour them."""
    colours, _ = colourmaps.colour_values(scores, palette.SCORE_COLOURMAP, palette.SCORE_LOWER_PERCENTILE)
    return colours


def agent_segment_colours(names: Sequence[str], corners_per_box: int = 4) -> np.ndarray:
    """(A * K, 2, 3) uint8: each agent outline's K edges in its class colour (NAVSIM's, as in Rerun)."""
    colours = np.array([palette.agent_colour(str(name)) for name in names], dtype=np.uint8).reshape(-1, 3)
    return np.repeat(colours, corners_per_box, axis=0)[:, None, :].repeat(2, axis=1)


@dataclass(frozen=True)
class PreviewContext:
    """What the preview needs of one scene, built once per scene after `encode`.

    Attributes:
        token: the scene token.
        drivable_triangles: (T, 3, 2) float64 drivable-area triangles, ego frame; empty without a map.
        agent_boxes: (A, 7) float64 [x, y, z, length, width, height, yaw], ego frame (ground truth or predicted).
        agent_names: (A,) their class names (`goalflow_core.data.types.AGENT_CLASSES`).
        goal_scores: the scene's goal scores (vocabulary (N, 3) float32 ego frame), or None.
    """

    token: str
    drivable_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 2)))
    agent_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    agent_names: tuple[str, ...] = ()
    goal_scores: GoalScores | None = None

    @classmethod
    def of_scene(cls, loaded: LoadedScene) -> PreviewContext:
        """The map's drivable area, the current frame's agents and the goal scores of an encoded scene."""
        patch = loaded.map_patch
        annotations = loaded.scene.current_frame.annotations
        boxes = np.asarray(annotations.boxes_ego, dtype=np.float64).reshape(-1, 7)
        return cls(
            token=loaded.scene.token,
            drivable_triangles=drivable_triangles(None if patch is None else patch.drivable_area),
            agent_boxes=boxes, agent_names=tuple(str(name) for name in annotations.names),
            goal_scores=loaded.encoding.goal_scores,
        )


# -- elements ------------------------------------------------------------------------------------------------------


class PreviewElement(ABC):
    """One kind of scene geometry; owns its Viser nodes."""

    name: str = ""

    @staticmethod
    def applies(context: PreviewContext) -> bool:
        """Whether the scene has this element's data (checked once per scene)."""
        return True

    @abstractmethod
    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        """Add the nodes; runs once per scene load."""

    def update(self, result: PlanResult, params: PlanParams) -> None:  # noqa: B027 - optional hook
        """Refresh from a plan; runs on every re-plan (static elements keep the default no-op)."""

    @abstractmethod
    def remove(self) -> None:
        """Remove the nodes; runs before the next scene is created and at shutdown."""


def _remove(*handles: viser.SceneNodeHandle | None) -> None:
    for handle in handles:
        if handle is not None:
            handle.remove()


class DrivableAreaElement(PreviewElement):
    """The drivable area as a flat mesh slightly below the ground."""

    name = "drivable_area"

    def __init__(self) -> None:
        self.handle: viser.MeshHandle | None = None

    @staticmethod
    def applies(context: PreviewContext) -> bool:
        return len(context.drivable_triangles) > 0

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        tris = context.drivable_triangles
        vertices = np.concatenate([tris.reshape(-1, 2), np.full((tris.size // 2, 1), -0.05)], axis=1)
        faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
        self.handle = server.scene.add_mesh_simple(
            paths.preview_node(self.name), vertices.astype(np.float32), faces, color=palette.DRIVABLE.colour,
            side="double", flat_shading=True,
        )

    def remove(self) -> None:
        _remove(self.handle)
        self.handle = None


class AgentsElement(PreviewElement):
    """Agent footprints in their class colours (one batched line-segment node) and the ego footprint; on a
    what-if plan, the edited scene's agents, with removed agents as grey ghosts and moved ones' logged footprints
    in amber, as the recording draws them (`show_edited`)."""

    name = "agents"

    def __init__(self) -> None:
        self.ego: viser.LineSegmentsHandle | None = None
        self.agents: viser.LineSegmentsHandle | None = None
        self.ghosts: viser.LineSegmentsHandle | None = None
        self._server: viser.ViserServer | None = None

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        self._server = server
        ego = ego_corners(np.zeros((1, 3)))  # (1, 4, 2)
        self.ego = server.scene.add_line_segments(paths.preview_node("ego"), outline_segments(ego, 0.05),
                                                  colors=palette.EGO.colour, thickness=3.0, thickness_units="screen")
        self._draw(context.agent_boxes, context.agent_names, np.zeros((0, 7)))

    def _draw(self, boxes: np.ndarray, names: Sequence[str], ghosts: np.ndarray,
              ghost_colours: np.ndarray | None = None) -> None:
        assert self._server is not None
        _remove(self.agents, self.ghosts)
        self.agents = self.ghosts = None
        if len(boxes):
            corners = box_corners_2d(boxes)  # (A, 4, 2)
            names = tuple(names) or ("vehicle",) * len(corners)
            self.agents = self._server.scene.add_line_segments(
                paths.preview_node(self.name), outline_segments(corners, 0.05), colors=agent_segment_colours(names),
                thickness=2.0, thickness_units="screen",
            )
        if len(ghosts):
            colours = np.repeat(np.asarray(ghost_colours, dtype=np.uint8).reshape(-1, 3), 4, axis=0)  # 4 edges
            self.ghosts = self._server.scene.add_line_segments(
                paths.preview_node("whatif_ghosts"), outline_segments(box_corners_2d(ghosts), 0.04),
                colors=colours[:, None, :].repeat(2, axis=1), thickness=1.5, thickness_units="screen")

    def show_edited(self, replan: Replan) -> None:
        """The agents of the scene `replan` was planned on (the edited one on a what-if plan), and the ghosts of
        what its edits took out or moved away."""
        ann = replan.scene.current_frame.annotations
        overlay = whatif_overlay(replan.planned.loaded.edited)
        ghosts = [*overlay.removed.values(), *overlay.moved_from.values()]
        colours = [GHOST_COLOUR] * len(overlay.removed) + [MOVED_FROM_COLOUR] * len(overlay.moved_from)
        self._draw(np.asarray(ann.boxes_ego, dtype=np.float64).reshape(-1, 7), [str(n) for n in ann.names],
                   np.array(ghosts, dtype=np.float64).reshape(-1, 7), np.array(colours, dtype=np.uint8))

    def remove(self) -> None:
        _remove(self.ego, self.agents, self.ghosts)
        self.ego = self.agents = self.ghosts = None


class VocabularyElement(PreviewElement):
    """The goal vocabulary as one point cloud, coloured by the final score the plan ranked (its weights')."""

    name = "vocabulary"

    def __init__(self) -> None:
        self.handle: viser.PointCloudHandle | None = None
        self.scores: GoalScores | None = None
        self._weights: tuple[float, float, float] | None = None

    @staticmethod
    def applies(context: PreviewContext) -> bool:
        return context.goal_scores is not None

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        assert context.goal_scores is not None
        self.scores = context.goal_scores
        vocab = self.scores.vocabulary
        points = np.concatenate([vocab[:, :2], np.zeros((len(vocab), 1))], axis=1).astype(np.float32)
        self.handle = server.scene.add_point_cloud(
            paths.preview_node(self.name), points, score_colours(self.scores.final_score), point_size=0.25,
            precision="float32", point_shape="circle",
        )

    def update(self, result: PlanResult, params: PlanParams) -> None:
        assert self.handle is not None and self.scores is not None
        weights = (params.distance_weight, params.dac_weight, params.progress_weight)
        if weights != self._weights and result.goal_final_score is not None:  # colours change with the weights only
            self.handle.colors = score_colours(result.goal_final_score)
            self._weights = weights

    def remove(self) -> None:
        _remove(self.handle)
        self.handle = None


# (role, attribute, drawing height, thickness): the trajectories drawn on every re-plan, bottom to top.
TRAJECTORY_LINES: tuple[tuple[palette.Role, str, float, float], ...] = (
    (palette.SAMPLES, "samples", 0.1, 1.0),
    (palette.CHOSEN, "chosen", 0.2, 3.0),
    (palette.SHADOW, "shadow", 0.25, 3.0),
    (palette.OUTPUT, "output", 0.3, 4.0),
)


class TrajectoriesElement(PreviewElement):
    """Samples, the scorer's chosen one, the shadow (hidden when off), the output on top and the goal: each in
    its palette role's colour."""

    name = "trajectories"

    def __init__(self) -> None:
        self.lines: dict[str, viser.LineSegmentsHandle] = {}
        self.goal: viser.IcosphereHandle | None = None
        self._server: viser.ViserServer | None = None

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        self._server = server

    def _line(self, role: palette.Role, segments: np.ndarray, thickness: float) -> None:
        current = self.lines.get(role.name)
        if current is not None and current.points.shape == segments.shape:
            current.points = segments
            current.visible = True
            return
        _remove(current)  # a new sample count: viser needs colours of the same length, so rebuild
        assert self._server is not None
        self.lines[role.name] = self._server.scene.add_line_segments(
            f"{paths.preview_node(self.name)}/{role.name}", segments, colors=role.colour, thickness=thickness,
            thickness_units="screen")

    def update(self, result: PlanResult, params: PlanParams) -> None:
        for role, attribute, z, thickness in TRAJECTORY_LINES:
            poses = getattr(result, attribute)
            if poses is not None:
                self._line(role, trajectory_segments(poses, z), thickness)
            elif role.name in self.lines:
                self.lines[role.name].visible = False
        if result.goal_xy is not None:
            assert self._server is not None
            if self.goal is None:
                self.goal = self._server.scene.add_icosphere(f"{paths.preview_node(self.name)}/goal", radius=0.6,
                                                             color=palette.GOAL.colour)
            self.goal.position = (float(result.goal_xy[0]), float(result.goal_xy[1]), 0.3)
            self.goal.visible = True
        elif self.goal is not None:
            self.goal.visible = False

    def remove(self) -> None:
        _remove(*self.lines.values(), self.goal)
        self.lines, self.goal = {}, None


def _swatch(background: str) -> str:
    return (f'<span style="display:inline-block;width:1.6em;height:0.6em;margin-right:0.5em;'
            f'background:{background}"></span>')


def legend_html(entries: Sequence[tuple[palette.Role, str]] = LEGEND_ENTRIES) -> str:
    """The preview's colours as a small HTML list of swatches (and the vocabulary's colour scale)."""
    rows = "".join(f'<div>{_swatch("rgb({},{},{})".format(*role.colour))}{role.legend} '
                   f'<span style="opacity:0.6">({how})</span></div>' for role, how in entries)
    scale = colourmaps.colourmap_unit(np.linspace(0.0, 1.0, 5), palette.SCORE_COLOURMAP)
    stops = ",".join(f"rgb({r},{g},{b})" for r, g, b in scale[:, :3])
    vocab = (f'<div>{_swatch(f"linear-gradient(to right,{stops})")}goal vocabulary: final score, low → high '
             f'({palette.SCORE_COLOURMAP}, under the plan\'s weights)</div>')
    return f'<div style="font-size:0.8em;line-height:1.5">{rows}{vocab}</div>'


class PreviewLegend:
    """A legend of the preview's colours in the control panel, and the guard that keeps a focused slider's arrow
    keys from rotating the preview's camera (`SLIDER_KEY_GUARD_JS`)."""

    def __init__(self, server: viser.ViserServer) -> None:
        with server.gui.add_folder("Preview legend", expand_by_default=False):
            self.html = server.gui.add_html(legend_html())
        self.key_guard = server.gui.add_html(SLIDER_KEY_GUARD_HTML)


class ReferenceLine:
    """The reference plan's output trajectory in the preview (magenta), shown until cleared."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self.handle: viser.LineSegmentsHandle | None = None
        self.shown: PlanResult | None = None

    def show(self, result: PlanResult | None) -> None:
        """Draw `result`'s output (None: remove it); the same plan again changes nothing."""
        if result is self.shown:
            return
        _remove(self.handle)
        self.handle, self.shown = None, result
        if result is not None:
            self.handle = self._server.scene.add_line_segments(
                paths.preview_node("reference"), trajectory_segments(result.output, 0.35),
                colors=palette.REFERENCE.colour, thickness=4.0, thickness_units="screen",
            )


def default_elements() -> list[PreviewElement]:
    return [DrivableAreaElement(), AgentsElement(), VocabularyElement(), TrajectoriesElement()]


class PreviewManager:
    """The ordered registry of preview elements for the current scene; failures are reported, not fatal."""

    def __init__(self, server: viser.ViserServer, elements: Sequence[PreviewElement] | None = None) -> None:
        self._server = server
        self._candidates = list(elements) if elements is not None else default_elements()
        self.active: list[PreviewElement] = []
        self.errors: list[str] = []
        self.reference = ReferenceLine(server)
        self._edits_drawn = SceneEdits()  # the what-if edits of the scene whose agents are drawn

    latency_stage = "viser"

    def set_scene(self, context: PreviewContext) -> None:
        """Remove the previous scene's nodes (the pinned reference too) and create the elements whose data this
        scene has."""
        self.clear()
        self.reference.show(None)
        self._edits_drawn = SceneEdits()
        with self._server.atomic():
            for element in self._candidates:
                if element.applies(context) and self._guard(element, "create", element.create, self._server, context):
                    self.active.append(element)

    def on_replan(self, replan: Replan) -> None:
        edits = replan.planned.loaded.edits
        if edits != self._edits_drawn:  # a what-if plan (or back to the logged scene): its scene's agents
            self._edits_drawn = edits
            with self._server.atomic():
                for element in self.active:
                    if isinstance(element, AgentsElement):
                        self._guard(element, "show_edited", element.show_edited, replan)
        self.update(replan.result, None if replan.reference is None else replan.reference.result)

    def update(self, result: PlanResult, reference: PlanResult | None = None) -> None:
        """Every element's `update` from the plan, and the reference's line, in one atomic page update."""
        with self._server.atomic():
            for element in self.active:
                self._guard(element, "update", element.update, result, result.params)
            self.reference.show(reference)

    def clear(self) -> None:
        for element in self.active:
            self._guard(element, "remove", element.remove)
        self.active = []

    def _guard(self, element: PreviewElement, stage: str, fn: Callable[..., None], *args: object) -> bool:
        try:
            fn(*args)
            return True
        except Exception as exc:  # one modality failing must not take the preview down
            self.errors.append(f"preview {element.name} {stage}: {type(exc).__name__}: {exc}")
            traceback.print_exc()
            return False
