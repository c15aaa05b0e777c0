"""What a what-if recording draws beside the edited scene, as plain data (no Rerun calls): the agents an edit took
out (ghost outlines), where moved or shifted agents were (dashed outlines), where the ego's start was, and the
notes that say the scene is not the logged one.

Everything is in the view frame of the edited plan: the edited scene's current ego frame, the frame the model saw
(its LiDAR, map patch and trajectories). It is the logged current ego frame unless an edit moved the ego's start.
`recording.streams.log_whatif` logs it; the Viser page may draw the same overlay (the colours are here for that).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from goalflow_core.edits.apply import EditedScene
from goalflow_core.geometry import (
    EGO_HEIGHT,
    EGO_LENGTH,
    EGO_REAR_AXLE_TO_CENTER,
    EGO_WIDTH,
    box_corners_2d,
    global_to_local,
)

GHOST_COLOUR: tuple[int, int, int] = (150, 150, 150)  # a removed agent's outline: grey
MOVED_FROM_COLOUR: tuple[int, int, int] = (240, 200, 90)  # a moved / shifted agent's logged box: dashed amber
ADDED_COLOUR: tuple[int, int, int] = (240, 200, 90)  # an added vehicle's outline: amber, labelled
EGO_LOGGED_COLOUR: tuple[int, int, int] = (200, 200, 200)  # the ego's logged start, dashed, when an edit moved it
DASH_M, GAP_M = 0.5, 0.35  # dash and gap along each edge of a dashed box
CAMERAS_NOT_EDITED_NOTE = "cameras not edited: logged images of an edited scene"


@dataclass(frozen=True)
class WhatIfOverlay:
    """The current frame's edit marks in the view frame.

    Attributes:
        removed: track -> (7,) box [x, y, z, l, w, h, yaw] of each agent an edit took out (drawn as a ghost).
        moved_from: track -> (7,) logged box of each moved or shifted agent (drawn dashed).
        moved_to: track -> (7,) its edited box (the arrow from `moved_from` ends at its centre).
        added: track -> (7,) box of each vehicle an edit added (outlined and labelled: the log never had it).
        ego_logged: (7,) the ego's logged box when an edit moved its start; None otherwise.
    """

    removed: dict[str, np.ndarray] = field(default_factory=dict)
    moved_from: dict[str, np.ndarray] = field(default_factory=dict)
    moved_to: dict[str, np.ndarray] = field(default_factory=dict)
    added: dict[str, np.ndarray] = field(default_factory=dict)
    ego_logged: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.removed or self.moved_from or self.added or self.ego_logged is not None)


def ego_box(pose: np.ndarray) -> np.ndarray:
    """(7,) the ego's box at a rear-axle pose (x, y, heading) of the view frame."""
    x, y, heading = (float(v) for v in pose)
    centre = (x + EGO_REAR_AXLE_TO_CENTER * np.cos(heading), y + EGO_REAR_AXLE_TO_CENTER * np.sin(heading))
    return np.array([*centre, EGO_HEIGHT / 2, EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT, heading], dtype=np.float64)


def whatif_overlay(edited: EditedScene | None) -> WhatIfOverlay:
    """The edit marks of an edited scene in its view frame; an empty overlay for the logged scene."""
    if edited is None or not edited.edits:
        return WhatIfOverlay()
    change = edited.change
    view = np.asarray(change.ego_pose_global, dtype=np.float64)
    in_view = edited.boxes_in_current_frame
    moved_to = in_view({t: b for t, b in change.placed.items() if t in change.moved_from})
    added = in_view({t: b for t, b in change.placed.items() if t not in change.moved_from})
    ego_logged = None
    if change.ego_moved:
        ego_logged = ego_box(global_to_local(np.asarray(change.logged_ego_pose_global, dtype=np.float64), view))
    return WhatIfOverlay(in_view(change.removed), in_view(change.moved_from), moved_to, added, ego_logged)


def box_edges(box: np.ndarray) -> np.ndarray:
    """(12, 2, 3) the edges of one (7,) box: the bottom and top rectangles and the four uprights."""
    corners = box_corners_2d(np.asarray(box, dtype=np.float64)[None])[0]  # (4, 2) FL, RL, RR, FR
    bottom, top = float(box[2] - box[5] / 2), float(box[2] + box[5] / 2)
    low = np.concatenate([corners, np.full((4, 1), bottom)], axis=1)
    high = np.concatenate([corners, np.full((4, 1), top)], axis=1)
    ring = [(i, (i + 1) % 4) for i in range(4)]
    edges = [(low[a], low[b]) for a, b in ring] + [(high[a], high[b]) for a, b in ring]
    edges += [(low[i], high[i]) for i in range(4)]
    return np.array(edges, dtype=np.float64)


def dashed_segments(edges: np.ndarray, dash: float = DASH_M, gap: float = GAP_M) -> np.ndarray:
    """(K, 2, 3) float32 dashes along (E, 2, 3) edges: from each edge's start, `dash` drawn, `gap` left out (a
    last dash cut at the edge's end). Rerun draws no dashed lines: each dash is a strip of its own."""
    out = []
    for start, end in np.asarray(edges, dtype=np.float64):
        length = float(np.linalg.norm(end - start))
        if length <= 1e-9:
            continue
        direction = (end - start) / length
        for s in np.arange(0.0, length, dash + gap):
            out.append((start + s * direction, start + min(s + dash, length) * direction))
    return np.array(out, dtype=np.float32).reshape(-1, 2, 3)


def dashed_boxes(boxes: list[np.ndarray], dash: float = DASH_M, gap: float = GAP_M) -> tuple[np.ndarray, np.ndarray]:
    """((K, 2, 3) dashes of every box's outline, (K,) the index of the box each dash belongs to)."""
    parts = [dashed_segments(box_edges(box), dash, gap) for box in boxes]
    owners = np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(parts)]) if parts else (
        np.zeros(0, dtype=np.int64))
    return (np.concatenate(parts) if parts else np.zeros((0, 2, 3), np.float32)), owners


def edit_lines(edited: EditedScene) -> list[str]:
    """The Log view's lines of a what-if plan: one per edit, its description and its `--edit` text."""
    return [f"what-if edit {i}: {edit.describe()} (--edit {edit.text})" for i, edit in enumerate(edited.edits, 1)]
