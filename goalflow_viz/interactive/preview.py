"""The light Viser 3D preview: scene elements kept apart from the controllers (`interactive.controls`).

Each element owns its scene nodes behind one contract: `name`, `applies(context)` (register only if the data
exists), `create(server, context)` once per scene, `update(result, params)` on every re-plan, `remove()`. The
`PreviewManager` isolates failures: one broken element is reported, the others keep drawing. All geometry is in
the current ego frame (x forward, y left, z up, metres), which is also the Viser world frame.

Viser point clouds are not clickable, so goal picking goes through the ground-plane click in `interactive.controls`.
"""

from __future__ import annotations

import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
import viser
from shapely.geometry.base import BaseGeometry

from goalflow_core.geometry import box_corners_2d, ego_corners
from goalflow_core.model.types import GoalScores, PlanParams, PlanResult
from goalflow_viz.planned_scene import SceneSession
from goalflow_viz.recording import colormaps, paths

SCORE_COLORMAP = "viridis"
SAMPLE_COLOR = (90, 140, 255)
CHOSEN_COLOR = (255, 40, 40)
SHADOW_COLOR = (255, 170, 0)
AGENT_COLOR = (230, 230, 230)
EGO_COLOR = (60, 220, 120)
DRIVABLE_COLOR = (70, 70, 80)
REFERENCE_COLOR = (255, 0, 255)  # the pinned plan, magenta as in the Rerun recording
GOAL_COLOR = CHOSEN_COLOR

# (what, colour, how it is drawn): the preview's legend, in drawing order.
LEGEND_ENTRIES: tuple[tuple[str, tuple[int, int, int], str], ...] = (
    ("samples (all M)", SAMPLE_COLOR, "thin lines"),
    ("chosen (the scorer's pick)", CHOSEN_COLOR, "thick line"),
    ("goal used by the plan", GOAL_COLOR, "ball"),
    ("shadow (goal-free)", SHADOW_COLOR, "line, when on"),
    ("pinned reference output", REFERENCE_COLOR, "line, when pinned"),
    ("ego footprint", EGO_COLOR, "outline"),
    ("agents", AGENT_COLOR, "outlines"),
    ("drivable area", DRIVABLE_COLOR, "ground"),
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


def score_colors(scores: np.ndarray) -> np.ndarray:
    """(N,) float scores -> (N, 3) uint8 viridis colours, min-max normalised (non-finite -> the lowest colour)."""
    s = np.asarray(scores, dtype=np.float64)
    finite = np.isfinite(s)
    if not finite.any():
        return colormaps.colormap_unit(np.zeros(len(s)), SCORE_COLORMAP)
    lo, hi = s[finite].min(), s[finite].max()
    return colormaps.colormap_unit(np.where(finite, (s - lo) / (hi - lo) if hi > lo else 0.5, 0.0), SCORE_COLORMAP)


def trajectory_segments(poses: np.ndarray, z: float) -> np.ndarray:
    """(M, P, >=2) or (P, >=2) poses -> (M * P, 2, 3) float32 segments, each strip starting at the ego origin."""
    p = np.asarray(poses, dtype=np.float32)
    if p.ndim == 2:
        p = p[None]
    xy = np.concatenate([np.zeros((p.shape[0], 1, 2), np.float32), p[:, :, :2]], axis=1)  # (M, P+1, 2)
    pts = np.concatenate([xy, np.full(xy.shape[:2] + (1,), z, np.float32)], axis=2)  # (M, P+1, 3)
    return np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)


def outline_segments(corners: np.ndarray, z: float) -> np.ndarray:
    """(A, K, 2) closed polygons -> (A * K, 2, 3) float32 edge segments at height z."""
    c = np.asarray(corners, dtype=np.float32)
    nxt = np.roll(c, -1, axis=1)
    seg = np.stack([c, nxt], axis=2)  # (A, K, 2, 2)
    return np.concatenate([seg, np.full(seg.shape[:3] + (1,), z, np.float32)], axis=3).reshape(-1, 2, 3)


def drivable_triangles(geometry: BaseGeometry | None) -> np.ndarray:
    """(T, 3, 2) float64 triangles covering a (multi)polygon, via shapely's constrained Delaunay; empty if None."""
    if geometry is None or geometry.is_empty:
        return np.zeros((0, 3, 2))
    tris = shapely.constrained_delaunay_triangles(geometry)
    coords = [np.asarray(t.exterior.coords)[:3, :2] for t in getattr(tris, "geoms", [])]
    return np.stack(coords) if coords else np.zeros((0, 3, 2))


@dataclass(frozen=True)
class PreviewContext:
    """What the preview needs of one scene, built once per scene after `encode`.

    Attributes:
        token: the scene token.
        drivable_triangles: (T, 3, 2) float64 drivable-area triangles, ego frame; empty without a map.
        agent_boxes: (A, 7) float64 [x, y, z, length, width, height, yaw], ego frame (ground truth or predicted).
        goal_scores: the scene's goal scores (vocabulary (N, 3) float32 ego frame), or None.
    """

    token: str
    drivable_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 2)))
    agent_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    goal_scores: GoalScores | None = None

    @classmethod
    def of_scene(cls, session: SceneSession) -> PreviewContext:
        """The map's drivable area, the current frame's agents and the goal scores of an encoded scene."""
        patch = session.map_patch
        boxes = np.asarray(session.scene.current_frame.annotations.boxes_ego, dtype=np.float64).reshape(-1, 7)
        return cls(
            token=session.scene.token,
            drivable_triangles=drivable_triangles(None if patch is None else patch.drivable_area),
            agent_boxes=boxes,
            goal_scores=session.encoding.goal_scores,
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


class DrivableAreaElement(PreviewElement):
    """The drivable area as a flat grey mesh slightly below the ground."""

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
            paths.preview_node(self.name), vertices.astype(np.float32), faces, color=DRIVABLE_COLOR, side="double",
            flat_shading=True,
        )

    def remove(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None


class AgentsElement(PreviewElement):
    """Agent footprints (one batched line-segment node) and the ego footprint."""

    name = "agents"

    def __init__(self) -> None:
        self.handles: list[viser.SceneNodeHandle] = []

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        ego = ego_corners(np.zeros((1, 3)))  # (1, 4, 2)
        self.handles.append(
            server.scene.add_line_segments(
                paths.preview_node("ego"), outline_segments(ego, 0.05), colors=EGO_COLOR, thickness=3.0,
                thickness_units="screen",
            )
        )
        if len(context.agent_boxes):
            corners = box_corners_2d(context.agent_boxes)  # (A, 4, 2)
            self.handles.append(
                server.scene.add_line_segments(
                    paths.preview_node(self.name), outline_segments(corners, 0.05), colors=AGENT_COLOR, thickness=2.0,
                    thickness_units="screen",
                )
            )

    def remove(self) -> None:
        for handle in self.handles:
            handle.remove()
        self.handles = []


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
            paths.preview_node(self.name), points, score_colors(self.scores.final_score), point_size=0.25,
            precision="float32", point_shape="circle",
        )

    def update(self, result: PlanResult, params: PlanParams) -> None:
        assert self.handle is not None and self.scores is not None
        weights = (params.distance_weight, params.dac_weight, params.progress_weight)
        if weights != self._weights and result.goal_final_score is not None:  # colours change with the weights only
            self.handle.colors = score_colors(result.goal_final_score)
            self._weights = weights

    def remove(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None


class TrajectoriesElement(PreviewElement):
    """Samples (thin blue), the scorer's chosen one (red), the shadow (orange, hidden when off) and the goal."""

    name = "trajectories"

    def __init__(self) -> None:
        self.samples: viser.LineSegmentsHandle | None = None
        self.chosen: viser.LineSegmentsHandle | None = None
        self.shadow: viser.LineSegmentsHandle | None = None
        self.goal: viser.IcosphereHandle | None = None
        self._server: viser.ViserServer | None = None

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        self._server = server

    def _lines(self, current: viser.LineSegmentsHandle | None, path: str, segments: np.ndarray,
               color: tuple[int, int, int], thickness: float) -> viser.LineSegmentsHandle:
        if current is not None and current.points.shape == segments.shape:
            current.points = segments
            current.visible = True
            return current
        if current is not None:  # a new sample count: viser needs colours of the same length, so rebuild
            current.remove()
        assert self._server is not None
        return self._server.scene.add_line_segments(
            path, segments, colors=color, thickness=thickness, thickness_units="screen"
        )

    def update(self, result: PlanResult, params: PlanParams) -> None:
        base = paths.preview_node(self.name)
        self.samples = self._lines(self.samples, f"{base}/samples", trajectory_segments(result.samples, 0.1),
                                   SAMPLE_COLOR, 1.0)
        self.chosen = self._lines(self.chosen, f"{base}/chosen", trajectory_segments(result.chosen, 0.2),
                                  CHOSEN_COLOR, 4.0)
        if result.shadow is not None:
            self.shadow = self._lines(self.shadow, f"{base}/shadow", trajectory_segments(result.shadow, 0.25),
                                      SHADOW_COLOR, 3.0)
        elif self.shadow is not None:
            self.shadow.visible = False
        if result.goal_xy is not None:
            assert self._server is not None
            if self.goal is None:
                self.goal = self._server.scene.add_icosphere(f"{base}/goal", radius=0.6, color=CHOSEN_COLOR)
            self.goal.position = (float(result.goal_xy[0]), float(result.goal_xy[1]), 0.3)
            self.goal.visible = True
        elif self.goal is not None:
            self.goal.visible = False

    def remove(self) -> None:
        for handle in (self.samples, self.chosen, self.shadow, self.goal):
            if handle is not None:
                handle.remove()
        self.samples = self.chosen = self.shadow = self.goal = None


def legend_html(entries: Sequence[tuple[str, tuple[int, int, int], str]] = LEGEND_ENTRIES) -> str:
    """The preview's colours as a small HTML list of swatches (and the vocabulary's colour scale)."""
    rows = "".join(
        f'<div><span style="display:inline-block;width:1.6em;height:0.6em;margin-right:0.5em;'
        f'background:rgb({r},{g},{b})"></span>{name} <span style="opacity:0.6">({how})</span></div>'
        for name, (r, g, b), how in entries
    )
    scale = colormaps.colormap_unit(np.linspace(0.0, 1.0, 5), SCORE_COLORMAP)
    stops = ",".join(f"rgb({r},{g},{b})" for r, g, b in scale[:, :3])
    vocab = (f'<div><span style="display:inline-block;width:1.6em;height:0.6em;margin-right:0.5em;'
             f'background:linear-gradient(to right,{stops})"></span>goal vocabulary: final score, low → high '
             f'({SCORE_COLORMAP}, under the plan\'s weights)</div>')
    return f'<div style="font-size:0.8em;line-height:1.5">{rows}{vocab}</div>'


class PreviewLegend:
    """A legend of the preview's colours in the control panel, and the guard that keeps a focused slider's arrow
    keys from rotating the preview's camera (`SLIDER_KEY_GUARD_JS`)."""

    def __init__(self, server: viser.ViserServer) -> None:
        with server.gui.add_folder("Preview legend", expand_by_default=False):
            self.html = server.gui.add_html(legend_html())
        self.key_guard = server.gui.add_html(SLIDER_KEY_GUARD_HTML)


class ReferenceLine:
    """The pinned plan's output trajectory in the preview (magenta), shown until cleared."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self.handle: viser.LineSegmentsHandle | None = None

    def show(self, result: PlanResult) -> None:
        if self.handle is not None:
            self.handle.remove()
        self.handle = self._server.scene.add_line_segments(
            paths.preview_node("reference"), trajectory_segments(result.output, 0.3), colors=REFERENCE_COLOR,
            thickness=4.0, thickness_units="screen",
        )

    def clear(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None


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

    def set_scene(self, context: PreviewContext) -> None:
        """Remove the previous scene's nodes (the pinned reference too) and create the elements whose data this
        scene has."""
        self.clear()
        self.reference.clear()
        with self._server.atomic():
            for element in self._candidates:
                if element.applies(context) and self._guard(element, "create", element.create, self._server, context):
                    self.active.append(element)

    def update(self, result: PlanResult, params: PlanParams) -> None:
        with self._server.atomic():
            for element in self.active:
                self._guard(element, "update", element.update, result, params)

    def show_reference(self, result: PlanResult | None) -> None:
        """Draw the pinned plan (None: remove it)."""
        with self._server.atomic():
            if result is None:
                self.reference.clear()
            else:
                self.reference.show(result)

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
