"""One function per stream: what GoalFlow saw (cameras, LiDAR, map, agents) and decided (BEV, goals, trajectories).

Every function takes a `rr.RecordingStream` and plain data (no file reading), sets its own time (Rerun's time
context is thread-local) and logs to the paths of `recording.paths`. Calibration, the map,
annotation contexts and scene facts that never change are static; everything a re-plan can change is logged at
the current frame, and at a `replan` index when one is given (an interactive recording), so a later re-plan can
supersede it.

All 3D data is in the current ego frame, Z up; trajectories are lifted slightly above the ground so they do not
z-fight with the map. Every ego trajectory drawn (samples, chosen, shadow, output, human future, history, x_t) also
carries its full (x, y, heading) poses as `goalflow.TrajectoryPoses` components on the same entity
(`recording.trajectory_poses`), so a recording can be re-scored with NAVSIM's code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import AGENT_CLASSES, Camera, Scene
from goalflow_core.geometry import EGO_HEIGHT, EGO_LENGTH, EGO_REAR_AXLE_TO_CENTER, EGO_WIDTH, global_to_local
from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES
from goalflow_core.metrics.v2.explain import EcOverlap, Explanation, HcSignals, TlcGeometry, TtcGeometry
from goalflow_core.model.types import GoalScores, PlanResult, SceneEncoding
from goalflow_viz import colourmaps, palette
from goalflow_viz.camera_images import image_header
from goalflow_viz.geometry import (
    SERIES_CLIP,
    SERIES_Y_PER_BOUND,
    bev_image,
    footprint,
    lift,
    outlines,
    polygons_of,
    poses_to_points,
    series_plot,
    triangulate,
    yaw_quaternions,
)
from goalflow_viz.recording import paths, trajectory_poses, whatif
from goalflow_viz.recording.trajectory_poses import PLAN_POSE_TIMES_S, frame_times_s

Recording = rr.RecordingStream  # what every module but this one, `blueprint` and `sinks` calls a recording

SCORE_MEANINGS: dict[str, str] = {
    "distance": "Distance (imitation) score: log softmax of the distance logits over the vocabulary.",
    "dac": "DAC score: log sigmoid of the drivable-area-compliance logits.",
    "final": "Final score: w1 * distance + w2 * DAC (the model config's default weights).",
}
LIDAR_HEIGHT_RANGE = (-1.0, 4.0)  # metres mapped onto the turbo colour map
GROUND_Z, MAP_LINE_Z, GOAL_Z, TRAJECTORY_Z = 0.0, 0.04, 0.06, 0.15
PREDICTED_AGENT_HEIGHT = 1.6  # the agent head predicts 2D boxes only


# ----------------------------------------------------------------------------------------------------------------
# Time


@dataclass(frozen=True)
class StreamTime:
    """Where on the timelines a log call lands: `frame` + `timestamp`, and `replan` / `denoise_step` when set.

    Attributes:
        frame: index into the scene's frames.
        timestamp_us: that frame's NAVSIM timestamp.
        replan: the interactive re-plan index, or None (a batch recording has no `replan` timeline).
        denoise_step: the flow step of an x_t, or None.
    """

    frame: int
    timestamp_us: int
    replan: int | None = None
    denoise_step: int | None = None


def set_time(rec: rr.RecordingStream, at: StreamTime) -> None:
    """Reset this thread's time (Rerun's time context is thread-local) and set every timeline `at` names."""
    rec.reset_time()
    rec.set_time(paths.TIMELINE_FRAME, sequence=int(at.frame))
    rec.set_time(paths.TIMELINE_TIMESTAMP, timestamp=np.datetime64(int(at.timestamp_us), "us"))
    if at.denoise_step is not None:
        rec.set_time(paths.TIMELINE_DENOISE_STEP, sequence=int(at.denoise_step))
    if at.replan is not None:
        rec.set_time(paths.TIMELINE_REPLAN, sequence=int(at.replan))


def scene_time(scene: Scene, replan: int | None = None) -> StreamTime:
    """Where the current frame's sensors and the model's outputs are logged: the first frame of the scene.

    A viewer opening a recording puts its cursor at the start of the timeline, and latest-at queries then show
    the snapshot at every frame, while agents and the ego footprint animate. The data itself is the current
    frame's (`scene.current_index`), as the summary says.
    """
    return StreamTime(0, int(scene.frames[0].timestamp_us), replan)


def _frame_time(rec: rr.RecordingStream, frame_index: int, timestamp_us: int) -> None:
    set_time(rec, StreamTime(frame_index, timestamp_us))


def _clear_stale(rec: rr.RecordingStream, entity: str, at: StreamTime) -> None:
    """Clear what an earlier re-plan may have drawn on `entity` (an interactive recording, `at.replan` set).

    A batch recording logs each entity once, so there is nothing to clear: a Clear there would only add a chunk
    (and its columns in the file's footer, ~2.5 kB) to an entity that holds no data."""
    if at.replan is not None:
        rec.log(entity, rr.Clear(recursive=False))


def _strips(strips: object, colour: tuple[int, ...], width: float, **extra: object) -> rr.LineStrips3D:
    """Line strips of one colour, `width` UI points wide."""
    return rr.LineStrips3D(strips, colors=[colour], radii=rr.Radius.ui_points(width), **extra)


def _poses(poses: np.ndarray, times_s: np.ndarray, sample_index: np.ndarray | None = None) -> rr.DynamicArchetype:
    """N trajectories' full poses as `goalflow.TrajectoryPoses` (`recording.trajectory_poses`)."""
    columns = trajectory_poses.pose_components(poses, times_s, sample_index)
    return rr.DynamicArchetype(trajectory_poses.ARCHETYPE, components=columns)


def _mesh(vertices: np.ndarray, colour: tuple[int, ...]) -> rr.Mesh3D:
    indices = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
    return rr.Mesh3D(vertex_positions=vertices, triangle_indices=indices, albedo_factor=(*colour, 255))


# ----------------------------------------------------------------------------------------------------------------
# Static set-up


def log_setup(rec: rr.RecordingStream) -> None:
    """World axes and the annotation contexts of agents and BEV semantics (static)."""
    rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    agent_context = [(i, name, palette.agent_colour(name)) for i, name in enumerate(AGENT_CLASSES)]
    rec.log(paths.AGENTS, rr.AnnotationContext(agent_context), static=True)
    bev_context = [(i, name, colour) for i, (name, colour) in enumerate(palette.BEV_CLASSES)]
    rec.log(paths.BEV_SEMANTIC, rr.AnnotationContext(bev_context), static=True)


PropertyValue = str | int | float | bool


def log_properties(
    rec: rr.RecordingStream, name: str, properties: Mapping[str, PropertyValue],
    extra: Sequence[tuple[str, Sequence[tuple[str, PropertyValue]]]] = (),
) -> None:
    """The recording's name and its `goalflow` properties (token, checkpoint, parameters): self-describing files.
    `extra`: further named properties (e.g. `triage`: why the recording was made), as (name, fields) pairs."""
    rec.send_recording_name(name)
    rec.send_property("goalflow", rr.AnyValues(**{k: v for k, v in properties.items()}))
    for property_name, fields in extra:
        rec.send_property(property_name, rr.AnyValues(**dict(fields)))


# ----------------------------------------------------------------------------------------------------------------
# What the model saw


def log_ego(rec: rr.RecordingStream, scene: Scene) -> None:
    """The ego box (static, at the rear-axle origin), its history and human future, and its box at every frame.

    The history (frames 0..current, times <= 0) and the human future (frames current+1.., 0.5 s apart; its first
    8 poses are the human trajectory NAVSIM scores) carry their poses; the future strip's extra first point is
    the current pose (0, 0), which is not a pose row.
    """
    ego_centre = [EGO_REAR_AXLE_TO_CENTER, 0.0, EGO_HEIGHT / 2]
    half = [EGO_LENGTH / 2, EGO_WIDTH / 2, EGO_HEIGHT / 2]
    rec.log(paths.EGO_BOX, rr.Boxes3D(centers=[ego_centre], half_sizes=[half], colors=[palette.EGO.colour],
                                      fill_mode="solid", labels=["ego"]), static=True)
    now_us = scene.current_frame.timestamp_us
    history_poses = scene.history_trajectory()
    history = poses_to_points(history_poses, TRAJECTORY_Z)
    history_times = frame_times_s([f.timestamp_us for f in scene.frames[: scene.current_index + 1]], now_us)
    rec.log(paths.EGO_HISTORY, _strips([history], palette.HISTORY.colour, 2.0),
            rr.Points3D(history, colors=[palette.HISTORY.colour], radii=rr.Radius.ui_points(4.0)),
            _poses(history_poses, history_times), static=True)
    n_future = len(scene.frames) - scene.current_index - 1
    if n_future > 0:
        future_poses = scene.future_trajectory(n_future)
        future_times = frame_times_s([f.timestamp_us for f in scene.frames[scene.current_index + 1 :]], now_us)
        future = poses_to_points(future_poses, TRAJECTORY_Z)
        future = np.concatenate([np.array([[0.0, 0.0, TRAJECTORY_Z]], dtype=np.float32), future])
        rec.log(paths.EGO_HUMAN_FUTURE,
                _strips([future], palette.HUMAN.colour, 3.0, labels=["human"]),
                rr.Points3D(future[1:], colors=[palette.HUMAN.colour], radii=rr.Radius.ui_points(5.0)),
                _poses(future_poses, future_times), static=True)
    poses = global_to_local(np.stack([f.ego.pose_global for f in scene.frames]), scene.current_frame.ego.pose_global)
    for index, (frame, pose) in enumerate(zip(scene.frames, poses, strict=True)):
        _frame_time(rec, index, frame.timestamp_us)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        centre = [pose[0] + EGO_REAR_AXLE_TO_CENTER * c, pose[1] + EGO_REAR_AXLE_TO_CENTER * s, EGO_HEIGHT / 2]
        rec.log(paths.EGO_TRACK_BOX, rr.Boxes3D(centers=[centre], half_sizes=[half],
                                                quaternions=yaw_quaternions([pose[2]]), colors=[palette.EGO.colour]))


def log_cameras(
    rec: rr.RecordingStream, cameras: Mapping[str, Camera], jpegs: Mapping[str, bytes], at: StreamTime,
) -> None:
    """Each camera's extrinsics + Pinhole (static) and its image exactly as stored (no decode, no re-encode).

    `jpegs` must hold only images whose header `image_header` reads (`camera_images.read_display_images` checks).
    """
    for name, camera in cameras.items():
        data = jpegs.get(name)
        if data is None:
            continue
        media_type, width, height = image_header(data)
        rec.log(
            paths.camera(name),
            rr.Transform3D(translation=camera.ego_from_camera_translation, mat3x3=camera.ego_from_camera_rotation),
            rr.Pinhole(image_from_camera=camera.intrinsics, width=width, height=height, image_plane_distance=1.5),
            static=True,
        )
        set_time(rec, at)
        rec.log(paths.camera(name), rr.EncodedImage(contents=data, media_type=media_type))


def log_lidar(
    rec: rr.RecordingStream, points: np.ndarray, colour_by: str, at: StreamTime,
) -> None:
    """The merged cloud (N, >=4) [x, y, z, intensity, ...], ego frame, coloured by height (or intensity)."""
    points = np.asarray(points, dtype=np.float32)
    if colour_by == "intensity":
        intensity = points[:, 3]
        span = colourmaps.value_range(intensity, 1.0, 99.0)
        colours = colourmaps.apply_colourmap(intensity, "viridis", span.low, span.high)
    else:
        colours = colourmaps.apply_colourmap(points[:, 2], "turbo", *LIDAR_HEIGHT_RANGE)
    set_time(rec, at)
    rec.log(paths.LIDAR, rr.Points3D(points[:, :3], colors=colours, radii=rr.Radius.ui_points(1.0)))


def log_lidar_histogram(
    rec: rr.RecordingStream, histogram: np.ndarray, at: StreamTime
) -> None:
    """The model's LiDAR input (1, X, Y) or (X, Y) in [0, 1], drawn forward-up as an 8-bit grey image."""
    grid = np.asarray(histogram, dtype=np.float32).reshape(histogram.shape[-2:])
    image = np.round(np.clip(bev_image(grid), 0.0, 1.0) * 255.0).astype(np.uint8)
    set_time(rec, at)
    rec.log(paths.LIDAR_HISTOGRAM, rr.Image(image, color_model="L"))


def log_map(rec: rr.RecordingStream, patch: MapPatch | None) -> None:
    """Drivable area (filled), lanes, centerlines, crosswalks and highlighted route roadblocks (static)."""
    if patch is None:
        return
    drivable = triangulate(polygons_of(patch.drivable_area), GROUND_Z)
    if len(drivable):
        rec.log(paths.MAP_DRIVABLE, _mesh(drivable, palette.DRIVABLE.colour), static=True)
    lane_polygons = [lane.polygon for lane in patch.lanes if lane.polygon is not None]
    rec.log(paths.MAP_LANES, _strips(outlines(lane_polygons, MAP_LINE_Z), palette.MAP_LINE_COLOUR, 0.8), static=True)
    centerlines = [np.asarray(lane.baseline.coords, dtype=np.float32)[:, :2] for lane in patch.lanes]
    centerlines = [np.concatenate([c, np.full((len(c), 1), MAP_LINE_Z, np.float32)], 1) for c in centerlines if len(c)]
    rec.log(paths.MAP_CENTERLINES, _strips(centerlines, palette.CENTERLINE_COLOUR, 1.0), static=True)
    crosswalks = [p for geom in patch.crosswalks.values() for p in polygons_of(geom)]
    if crosswalks:
        rec.log(paths.MAP_CROSSWALKS, _mesh(triangulate(crosswalks, 0.02), palette.CROSSWALK_COLOUR),
                rr.LineStrips3D(outlines(crosswalks, MAP_LINE_Z), colors=[palette.CROSSWALK_COLOUR]), static=True)
    route_ids = set(patch.route_roadblock_ids)
    route = [p for fid, geom in (*patch.roadblocks.items(), *patch.roadblock_connectors.items())
             if fid in route_ids for p in polygons_of(geom)]
    if route:
        rec.log(paths.MAP_ROUTE, _mesh(triangulate(route, 0.01), palette.ROUTE_FILL_COLOUR),
                _strips(outlines(route, MAP_LINE_Z + 0.01), palette.ROUTE_LINE_COLOUR, 2.0), static=True)


def log_agents(rec: rr.RecordingStream, scene: Scene, replan: int | None = None) -> None:
    """Ground-truth agents of every frame (in the current ego frame) on `frame`, and their future tracks (static).

    `replan` (an interactive recording): every row is stamped at that re-plan too, and the current frame's boxes
    are logged once more last, so the `replan` timeline shows the agents of the scene that re-plan planned (a
    what-if edit changes them) at the current frame."""
    class_index = {name: i for i, name in enumerate(AGENT_CLASSES)}
    order = list(range(len(scene.frames))) + ([scene.current_index] if replan is not None else [])
    for index in order:
        frame = scene.frames[index]
        ann = scene.boxes_in_current_frame(index)
        boxes = np.asarray(ann.boxes_ego, dtype=np.float32).reshape(-1, 7)
        set_time(rec, StreamTime(index, frame.timestamp_us, replan))
        rec.log(paths.AGENT_BOXES, rr.Boxes3D(
            centers=boxes[:, 0:3], half_sizes=boxes[:, 3:6] / 2, quaternions=yaw_quaternions(boxes[:, 6]),
            class_ids=np.array([class_index.get(str(n), len(AGENT_CLASSES) - 1) for n in ann.names], np.uint16),
            labels=[f"{n} {t}" for n, t in zip(ann.names, ann.track_tokens, strict=True)],  # hover: what --edit names
            show_labels=False,
        ))
    tracks: dict[str, list[np.ndarray]] = {}
    current_tokens = set(scene.current_frame.annotations.track_tokens)
    for index in range(scene.current_index, len(scene.frames)):
        ann = scene.boxes_in_current_frame(index)
        for token, box in zip(ann.track_tokens, ann.boxes_ego, strict=True):
            if token in current_tokens:
                tracks.setdefault(token, []).append(np.array([box[0], box[1], TRAJECTORY_Z], np.float32))
    strips = [np.stack(t) for t in tracks.values() if len(t) >= 2]
    rec.log(paths.AGENT_FUTURE_TRACKS, _strips(strips, palette.AGENTS.colour, 1.0), static=True)


# ----------------------------------------------------------------------------------------------------------------
# What-if edits (recording.whatif): what the edits took out or moved, beside the edited scene


def _boxes(boxes: Sequence[np.ndarray], colour: tuple[int, ...], width: float, labels: Sequence[str],
           show_labels: bool) -> rr.Boxes3D:
    rows = np.array(boxes, dtype=np.float32).reshape(-1, 7)
    return rr.Boxes3D(centers=rows[:, 0:3], half_sizes=rows[:, 3:6] / 2, quaternions=yaw_quaternions(rows[:, 6]),
                      colors=[colour], radii=rr.Radius.ui_points(width), labels=list(labels),
                      show_labels=show_labels)


def _dashed(boxes: Sequence[np.ndarray], colour: tuple[int, ...], labels: Sequence[str]) -> rr.LineStrips3D:
    """Dashed outlines of (7,) boxes, each dash one strip, hovering a dash names its box."""
    dashes, owners = whatif.dashed_boxes(list(boxes))
    return _strips(dashes, colour, 1.5, labels=[labels[i] for i in owners], show_labels=False)


def _clear(rec: rr.RecordingStream, entities: Sequence[str], clear: bool) -> None:
    for entity in entities if clear else ():
        rec.log(entity, rr.Clear(recursive=False))


def log_whatif(rec: rr.RecordingStream, overlay: whatif.WhatIfOverlay, at: StreamTime, clear: bool = False) -> None:
    """The edits' marks (`whatif.whatif_overlay`, view frame): removed agents as grey ghost outlines labelled
    with their track token, moved or shifted agents' logged boxes dashed with an arrow to where they are now, added
    vehicles outlined and labelled, and the ego's logged box dashed when its start moved. `clear`: clear the marks
    this overlay lacks (what an earlier re-plan of a page drew)."""
    set_time(rec, at)
    if overlay.removed:
        rec.log(paths.WHATIF_REMOVED, _boxes(list(overlay.removed.values()), whatif.GHOST_COLOUR, 0.75,
                                             [f"removed {t}" for t in overlay.removed], show_labels=True))
    else:
        _clear(rec, [paths.WHATIF_REMOVED], clear)
    if overlay.moved_from:
        tracks = list(overlay.moved_from)
        rec.log(paths.WHATIF_MOVED_FROM, _dashed([overlay.moved_from[t] for t in tracks], whatif.MOVED_FROM_COLOUR,
                                                 [f"{t}: where the log has it" for t in tracks]))
        moved = [t for t in tracks if t in overlay.moved_to]
        origins = np.array([[*overlay.moved_from[t][:2], TRAJECTORY_Z] for t in moved], np.float32).reshape(-1, 3)
        ends = np.array([[*overlay.moved_to[t][:2], TRAJECTORY_Z] for t in moved], np.float32).reshape(-1, 3)
        rec.log(paths.WHATIF_MOVES, rr.Arrows3D(origins=origins, vectors=ends - origins,
                                                colors=[whatif.MOVED_FROM_COLOUR], radii=rr.Radius.ui_points(1.5),
                                                labels=[f"moved {t}" for t in moved]))
    else:
        _clear(rec, [paths.WHATIF_MOVED_FROM, paths.WHATIF_MOVES], clear)
    if overlay.added:
        rec.log(paths.WHATIF_ADDED, _boxes(list(overlay.added.values()), whatif.ADDED_COLOUR, 1.5,
                                           [f"added {t}" for t in overlay.added], show_labels=True))
    else:
        _clear(rec, [paths.WHATIF_ADDED], clear)
    if overlay.ego_logged is not None:
        rec.log(paths.WHATIF_EGO_LOGGED, _dashed([overlay.ego_logged], whatif.EGO_LOGGED_COLOUR,
                                                 ["ego: its logged start"]))
    else:
        _clear(rec, [paths.WHATIF_EGO_LOGGED], clear)


def log_camera_notes(rec: rr.RecordingStream, jpegs: Mapping[str, bytes], note: str | None, at: StreamTime,
                     clear: bool = False) -> None:
    """`note` written at the top left of each camera image (its 2D space, `paths.camera_note`); None: nothing
    (`clear`: clear an earlier note)."""
    set_time(rec, at)
    for name, data in jpegs.items():
        if note is None:
            _clear(rec, [paths.camera_note(name)], clear)
            continue
        _, width, height = image_header(data)
        rec.log(paths.camera_note(name), rr.Points2D([[0.03 * width, 0.08 * height]], colors=[(255, 80, 80)],
                                                     radii=rr.Radius.ui_points(4.0), labels=[note],
                                                     show_labels=True))


def log_whatif_properties(rec: rr.RecordingStream, texts: Sequence[str], descriptions: Sequence[str],
                          sensor_note: str, cameras_edited: bool) -> None:
    """The `whatif` recording property: the `--edit` texts (what `SceneEdits.parse` reads back), their
    descriptions and how the sensors were made, so a saved file says what was edited."""
    rec.send_property("whatif", rr.AnyValues(edits=list(texts), descriptions=list(descriptions),
                                             sensor_note=sensor_note, cameras_edited=cameras_edited))


# ----------------------------------------------------------------------------------------------------------------
# What the model computed and decided


def log_bev(
    rec: rr.RecordingStream, encoding: SceneEncoding, at: StreamTime
) -> None:
    """F_bev as a tensor and a PCA image, the predicted BEV semantic map and the predicted agent boxes.

    All BEV images are drawn forward-up with the ego's left on the left (`bev_image`).
    """
    set_time(rec, at)
    feature = bev_image(np.asarray(encoding.bev_feature, dtype=np.float32))  # (C, H, W)
    rec.log(paths.BEV_FEATURE, rr.Tensor(feature, dim_names=("C", "H", "W")))
    rec.log(paths.BEV_PCA, rr.Image(colourmaps.pca_false_colour(feature), magnification_filter="Nearest"))
    semantic = np.argmax(np.asarray(encoding.bev_semantic_logits), axis=0).astype(np.uint8)  # (128, 256) x, y bins
    rec.log(paths.BEV_SEMANTIC, rr.SegmentationImage(bev_image(semantic)))
    states = np.asarray(encoding.agent_states, dtype=np.float32).reshape(-1, 5)
    probability = 1.0 / (1.0 + np.exp(-np.asarray(encoding.agent_logits, dtype=np.float64).reshape(-1)))
    keep = probability > 0.5
    states, probability = states[keep], probability[keep]
    centres = np.concatenate([states[:, :2], np.full((len(states), 1), PREDICTED_AGENT_HEIGHT / 2)], axis=1)
    half = np.concatenate([states[:, 3:5] / 2, np.full((len(states), 1), PREDICTED_AGENT_HEIGHT / 2)], axis=1)
    rec.log(paths.PREDICTED_AGENTS, rr.Boxes3D(
        centers=centres, half_sizes=half, quaternions=yaw_quaternions(states[:, 2]),
        colors=[palette.PREDICTED_AGENTS.colour], labels=[f"{p:.2f}" for p in probability], show_labels=False,
    ))


def score_values(scores: GoalScores) -> dict[str, np.ndarray]:
    """Score map name (paths.SCORE_MAPS) -> (N,) float32 values."""
    return {"distance": scores.distance_score, "dac": scores.dac_score, "final": scores.final_score}


def log_score_map(
    rec: rr.RecordingStream, kind: str, vocabulary: np.ndarray | None, values: np.ndarray, at: StreamTime,
) -> colourmaps.ValueRange:
    """One score map: the whole vocabulary (N, 3) coloured by `values` (N,) on the ground, the values attached for
    hovering. Returns the colour range (the legend's).

    `vocabulary` None: only the colours and the values of an entity whose points this recording holds already
    (an interactive re-plan recolours the scene's cloud; the viewer's latest-at takes the points from the scene's
    row), so each re-plan does not carry the N x 3 positions again (8192 points: 98 kB)."""
    set_time(rec, at)
    colours, span = colourmaps.colour_values(values, palette.SCORE_COLOURMAP, palette.SCORE_LOWER_PERCENTILE)
    points = (rr.Points3D.from_fields(colors=colours) if vocabulary is None
              else rr.Points3D(poses_to_points(vocabulary, GOAL_Z), colors=colours, radii=0.25))
    rec.log(paths.score_map(kind), points, rr.AnyValues(score=np.asarray(values, dtype=np.float32)))
    return span


def log_goal_scores(rec: rr.RecordingStream, scores: GoalScores, at: StreamTime) -> None:
    """Each score map as the whole vocabulary coloured on the ground, with a colour bar and a range legend."""
    bar = colourmaps.colourbar_image(palette.SCORE_COLOURMAP)
    for kind, values in score_values(scores).items():
        span = log_score_map(rec, kind, scores.vocabulary, values, at)
        rec.log(paths.legend_bar(kind), rr.Image(bar))
        legend = colourmaps.legend_markdown(f"{kind} score", palette.SCORE_COLOURMAP, span, SCORE_MEANINGS[kind])
        rec.log(paths.legend_range(kind), rr.TextDocument(legend, media_type=rr.MediaType.MARKDOWN))


def log_goal_markers(
    rec: rr.RecordingStream, result: PlanResult, vocabulary: np.ndarray | None, ground_truth_goal: np.ndarray | None,
    at: StreamTime,
) -> None:
    """The goal that conditioned the samples, the top-k points averaged into it and the human 4 s endpoint."""
    set_time(rec, at)
    if result.goal_xy is not None:
        goal = np.array([[result.goal_xy[0], result.goal_xy[1], GOAL_Z + 0.05]], dtype=np.float32)
        rec.log(paths.GOAL_SELECTED, rr.Points3D(goal, colors=[palette.GOAL.colour], radii=0.8,
                                                 labels=[f"goal ({result.goal_source.value})"]))
    else:
        _clear_stale(rec, paths.GOAL_SELECTED, at)
    if vocabulary is not None and len(result.top_k_indices):
        top = poses_to_points(np.asarray(vocabulary)[np.asarray(result.top_k_indices)], GOAL_Z + 0.03)
        rec.log(paths.GOAL_TOP_K, rr.Points3D(top, colors=[palette.TOP_K.colour], radii=0.45))
    else:
        _clear_stale(rec, paths.GOAL_TOP_K, at)
    if ground_truth_goal is not None:
        gt = np.array([[ground_truth_goal[0], ground_truth_goal[1], GOAL_Z + 0.05]], dtype=np.float32)
        rec.log(paths.GOAL_GROUND_TRUTH,
                rr.Points3D(gt, colors=[palette.HUMAN.colour], radii=0.8, labels=["human 4 s"]))


def log_plan(rec: rr.RecordingStream, result: PlanResult, decision: str, at: StreamTime) -> None:
    """All samples as one batched (M, 8, 3) strip entity, the chosen, shadow and output trajectories, and why
    (`decision`: markdown at `paths.PLAN_DECISION`).

    Each strip entity carries its poses (`pose_components`, times 0.5..4.0 s); the sample batches also carry
    `sample_index`. A trajectory that does not exist (shadow off) is cleared, poses included, where an earlier
    re-plan may have drawn it (`_clear_stale`); a batch recording leaves it out.
    """
    set_time(rec, at)
    samples = poses_to_points(result.samples, TRAJECTORY_Z)  # (M, 8, 3)
    sample_rows = np.arange(len(result.samples))
    rec.log(paths.PLAN_SAMPLES, _strips(samples, palette.rgba(palette.SAMPLES), 1.0),
            rr.AnyValues(selection_score=np.asarray(result.selection_scores, dtype=np.float32)),
            _poses(result.samples, PLAN_POSE_TIMES_S, sample_rows))
    chosen = poses_to_points(result.chosen, TRAJECTORY_Z + 0.01)[None]
    label = "chosen (mean of samples)" if result.chosen_index is None else f"chosen #{result.chosen_index}"
    rec.log(paths.PLAN_CHOSEN, _strips(chosen, palette.CHOSEN.colour, 3.0,
                                               labels=[label]), _poses(result.chosen, PLAN_POSE_TIMES_S))
    if result.shadow is not None:
        shadow = poses_to_points(result.shadow, TRAJECTORY_Z + 0.02)[None]
        rec.log(paths.PLAN_SHADOW, _strips(shadow, palette.SHADOW.colour, 3.0,
                                                   labels=["shadow"]),
                _poses(result.shadow, PLAN_POSE_TIMES_S))
    else:
        _clear_stale(rec, paths.PLAN_SHADOW, at)
    shadow_samples = getattr(result, "shadow_samples", None)
    if shadow_samples is not None:
        strips = poses_to_points(shadow_samples, TRAJECTORY_Z)
        rec.log(paths.PLAN_SHADOW_SAMPLES, _strips(strips, palette.rgba(palette.SHADOW_SAMPLES), 0.8),
                _poses(shadow_samples, PLAN_POSE_TIMES_S, np.arange(len(shadow_samples))))
    else:
        _clear_stale(rec, paths.PLAN_SHADOW_SAMPLES, at)
    which = "shadow" if result.used_shadow else "chosen"
    output = poses_to_points(result.output, TRAJECTORY_Z + 0.03)[None]
    provisional = " (provisional)" if result.provisional else ""
    rec.log(paths.PLAN_OUTPUT, _strips(output, palette.OUTPUT.colour, 4.0,
                                               labels=[f"output = {which}{provisional}"]),
            _poses(result.output, PLAN_POSE_TIMES_S))
    rec.log(paths.PLAN_DECISION, rr.TextDocument(decision, media_type=rr.MediaType.MARKDOWN))


def log_reference_plan(
    rec: rr.RecordingStream, result: PlanResult | None, label: str, at: StreamTime,
) -> None:
    """The other plan of an A/B comparison at `paths.PLAN_REFERENCE`: its output (magenta, as wide as the output)
    and its chosen trajectory when that differs from the output (the shadow was output). `label` names the plan
    (e.g. "pinned #3", "B: sigma=0.2"). `result=None` clears both (unpinned)."""
    set_time(rec, at)
    if result is None:
        for entity in (paths.PLAN_REFERENCE_OUTPUT, paths.PLAN_REFERENCE_CHOSEN):  # each, as the pose reader sees
            _clear_stale(rec, entity, at)
        return
    which = "shadow" if result.used_shadow else "chosen"
    output = poses_to_points(result.output, TRAJECTORY_Z + 0.035)[None]
    rec.log(paths.PLAN_REFERENCE_OUTPUT,
            _strips(output, palette.REFERENCE.colour, 4.0,
                            labels=[f"{label}: output = {which}"]),
            _poses(result.output, PLAN_POSE_TIMES_S))
    if result.used_shadow:
        chosen = poses_to_points(result.chosen, TRAJECTORY_Z + 0.025)[None]
        rec.log(paths.PLAN_REFERENCE_CHOSEN,
                _strips(chosen, palette.REFERENCE.colour, 2.0,
                                labels=[f"{label}: chosen"]),
                _poses(result.chosen, PLAN_POSE_TIMES_S))
    else:
        _clear_stale(rec, paths.PLAN_REFERENCE_CHOSEN, at)


def log_sample_outcomes(
    rec: rr.RecordingStream, samples: np.ndarray, outcome: np.ndarray, sub_metrics: Mapping[str, np.ndarray],
    at: StreamTime, labels: Sequence[str] | None = None,
) -> None:
    """The samples (M, 8, 3) split into one entity per PDM outcome (one parent, each group toggleable), each strip
    carrying its sub-metrics, so hovering a strip shows them, and its poses with its row in `samples`.

    Args:
        outcome: (M,) str, one of paths.OUTCOMES per sample.
        sub_metrics: name -> (M,) values (e.g. pdms, nc, dac, ttc, ep, comfort, first-failure steps), attached
            per strip as AnyValues.
        labels: (M,) one line per sample (e.g. why it failed), attached as hidden labels (shown on hover).
    """
    set_time(rec, at)
    outcome = np.asarray(outcome).astype(str)
    for group in paths.OUTCOMES:
        index = np.flatnonzero(outcome == group)
        if len(index) == 0:
            _clear_stale(rec, paths.plan_outcome(group), at)
            continue
        values = {name: np.asarray(v, dtype=np.float32)[index] for name, v in sub_metrics.items()}
        group_labels = None if labels is None else [str(labels[i]) for i in index]
        rec.log(paths.plan_outcome(group),
                _strips(poses_to_points(samples[index], TRAJECTORY_Z + 0.005), palette.OUTCOME_COLOURS[group], 1.2,
                        labels=group_labels, show_labels=False),
                rr.AnyValues(sample_index=index.astype(np.int32), **values),
                _poses(np.asarray(samples)[index], PLAN_POSE_TIMES_S, index))


def log_trajectory_metrics(
    rec: rr.RecordingStream, rows: Mapping[str, Mapping[str, float]], why_failed: str, at: StreamTime,
) -> None:
    """The named trajectories' sub-metrics as scalar series (`paths.trajectory_metric`) and the scene's "why did
    it fail" line (`paths.METRICS_WHY_FAILED`).

    Args:
        rows: trajectory name (paths.METRIC_TRAJECTORIES) -> metric name -> value.
        why_failed: one line: the output's first failing sub-metric and its time step.
    """
    set_time(rec, at)
    for trajectory, row in rows.items():
        for metric, value in row.items():
            rec.log(paths.trajectory_metric(trajectory, metric), rr.Scalars(float(value)))
    rec.log(paths.METRICS_WHY_FAILED, rr.TextDocument(why_failed, media_type=rr.MediaType.MARKDOWN))


# ----------------------------------------------------------------------------------------------------------------
# The geometry behind NAVSIM v2.2's sub-metrics (metrics.v2.explain: what is drawn when)

METRIC_Z = 0.09  # above the map lines and goals, below the trajectories
METRIC_AGENT_HEIGHT = 1.6  # TTC's agent box (the footprint test is 2D)


def _footprint_boxes(corners: Sequence[np.ndarray], height: float, colour: tuple[int, ...],
                     labels: Sequence[str]) -> rr.Boxes3D:
    """Wireframe boxes of 2D footprints (each (4, 2) FL, RL, RR, FR) standing on the ground, labelled on hover."""
    shapes = [footprint(c) for c in corners]
    return rr.Boxes3D(centers=[[s[0][0], s[0][1], height / 2] for s in shapes],
                      half_sizes=[[s[1] / 2, s[2] / 2, height / 2] for s in shapes],
                      quaternions=yaw_quaternions([s[3] for s in shapes]), colors=[colour],
                      radii=rr.Radius.ui_points(2.5), labels=list(labels), show_labels=False)


def _seconds(step: int, dt: float) -> str:
    return f"{step * dt:.1f} s (step {step})"


def _rescued(shown: float) -> str:
    """A label's note where the rule fired but the human filter set the shown column back to 1."""
    return " (rescued by the human filter)" if shown == 1.0 else ""


def _log_tlc(rec: rr.RecordingStream, tlc: TlcGeometry | None, dt: float) -> None:
    if tlc is None:
        return
    strips, labels = [], []
    for step, connector, polygon in ((tlc.step, tlc.connector_id, tlc.polygon), *tlc.later):
        rings = outlines(polygons_of(polygon), METRIC_Z)
        strips += rings
        labels += [f"TLC: red connector {connector} met at {_seconds(step, dt)}"] * len(rings)
    labels[0] += _rescued(tlc.shown)
    rec.log(paths.V22_TLC_CONNECTOR, _strips(strips, palette.RED_LIGHT.colour, 4.0, labels=labels))
    rec.log(paths.V22_TLC_EGO, _footprint_boxes([tlc.ego_corners], EGO_HEIGHT, palette.METRIC_EGO.colour,
                                                [f"TLC: ego at {_seconds(tlc.step, dt)}"]))


def _log_lane_metrics(rec: rr.RecordingStream, explanation: Explanation) -> None:
    """LK's corridor and failing run, DDC's off-route segments and window, the exempting intersections."""
    dt, lk, ddc = explanation.dt, explanation.lk, explanation.ddc
    if explanation.intersections:
        rec.log(paths.V22_INTERSECTIONS, _strips(
            outlines([p for g in explanation.intersections for p in polygons_of(g)], METRIC_Z),
            palette.INTERSECTION.colour, 2.0, labels=["intersection: DDC and LK are off here"], show_labels=False))
    if lk is not None:
        rec.log(paths.V22_LK_CORRIDOR, _strips(outlines(polygons_of(lk.corridor), METRIC_Z),
                                               palette.LK_CORRIDOR.colour, 1.5, labels=["LK: 0.5 m corridor"],
                                               show_labels=False))
        run = lift(lk.run_centres, TRAJECTORY_Z + 0.05)
        first, last = (int(lk.run_steps[0]), int(lk.run_steps[-1])) if len(run) else (lk.step, lk.step)
        label = (f"LK: > 0.5 m off for 2 s, {first * dt:.1f}-{last * dt:.1f} s (failed at step {lk.step})"
                 f"{_rescued(lk.shown)}")
        rec.log(paths.V22_LK_RUN, _strips([run], palette.METRIC_FAILURE.colour, 3.0, labels=[label]),
                rr.Points3D(run, colors=[palette.METRIC_FAILURE.colour], radii=rr.Radius.ui_points(3.0)))
    if ddc is not None:
        rec.log(paths.V22_DDC_OFF_ROUTE, _strips(lift(ddc.segments, TRAJECTORY_Z + 0.04), palette.OFF_ROUTE.colour,
                                                 3.0, labels=["DDC: off every on-route lane"], show_labels=False))
        start, end = ddc.window
        label = (f"DDC: {ddc.window_m:.1f} m off-route in {start * dt:.1f}-{end * dt:.1f} s (window ends at step "
                 f"{end}){_rescued(ddc.shown)}")
        rec.log(paths.V22_DDC_WINDOW, _strips(lift(ddc.window_segments, TRAJECTORY_Z + 0.045),
                                              palette.METRIC_FAILURE.colour, 5.0, labels=[label]))


def _log_ttc(rec: rr.RecordingStream, ttc: TtcGeometry | None, dt: float) -> None:
    if ttc is None:
        return
    egos, ego_labels = [ttc.ego_corners], [f"TTC: ego at {_seconds(ttc.step, dt)}{_rescued(ttc.shown)}"]
    agents, agent_labels = [], []
    if ttc.agent_corners is not None:
        agents.append(ttc.agent_corners)
        agent_labels.append(f"track {ttc.track} at {ttc.step * dt:.1f} s")
    if ttc.projected_ego_corners is not None and ttc.future > 0:
        ahead = f"{ttc.future * dt:.1f} s ahead"
        egos.append(ttc.projected_ego_corners)
        ego_labels.append(f"ego pushed {ahead}")
        agents.append(ttc.projected_agent_corners)
        agent_labels.append(f"track {ttc.track} {ahead}")
    rec.log(paths.V22_TTC_EGO, _footprint_boxes(egos, EGO_HEIGHT, palette.METRIC_EGO.colour, ego_labels))
    if agents:
        rec.log(paths.V22_TTC_AGENT, _footprint_boxes(agents, METRIC_AGENT_HEIGHT, palette.TTC_AGENT.colour,
                                                      agent_labels))


def _log_ec(rec: rr.RecordingStream, ec: EcOverlap | None) -> None:
    if ec is None:
        return
    n = len(ec.current)
    rec.log(paths.V22_EC_OUTPUT, _strips(poses_to_points(ec.current, TRAJECTORY_Z + 0.06)[None],
                                         palette.OUTPUT.colour, 2.0, labels=[f"EC: output, {n} states overlap"]))
    rec.log(paths.V22_EC_PREVIOUS, _strips(poses_to_points(ec.previous, TRAJECTORY_Z + 0.06)[None],
                                           palette.PREVIOUS_PLAN.colour, 2.0,
                                           labels=[f"EC: previous frame's plan (offset {ec.offset} steps)"]))


HC_AXES_COLOUR = (90, 90, 100)  # the plots' zero and now lines, dimmer than the logged past


def _log_hc_signal(rec: rr.RecordingStream, hc: HcSignals, name: str) -> None:
    """One comfort signal as a 2D plot (`geometry.series_plot`): the logged past grey, the plan in the output's
    colour, the bounds red, the out-of-bounds samples marked, a caption at the top left."""
    low, high = hc.bounds[name]
    plot = series_plot(hc.times_s, hc.values[name], (low, high), hc.history_length)
    values = hc.values[name]
    peak = float(values[np.argmax(np.abs(values))])
    first = hc.first_failure[name]
    state = f"out of bounds from {hc.times_s[first]:+.1f} s" if first >= 0 else "within bounds"
    caption = f"{name}: peak {peak:+.2f}, {state} (grey: logged past, t < 0)"
    # the bounds first, the only labelled strips (a label sits at its strip's middle)
    parts = [("low", palette.COMFORT_BOUND.colour), ("high", palette.COMFORT_BOUND.colour), ("zero", HC_AXES_COLOUR),
             ("now", HC_AXES_COLOUR), ("history", palette.HISTORY.colour), ("plan", palette.OUTPUT.colour)]
    parts = [part for part in parts if len(plot[part[0]]) >= 2]
    top = np.array([[plot["zero"][:, 0].mean(), -SERIES_CLIP * SERIES_Y_PER_BOUND]], dtype=np.float32)
    points = np.concatenate([top, plot["violations"]])  # the caption (centred on its point), the violations
    rec.log(paths.hc_signal(name),
            rr.LineStrips2D([plot[key] for key, _ in parts], colors=[c for _, c in parts],
                            labels=[f"{low:g}", f"{high:g}"], radii=rr.Radius.ui_points(1.5)),
            rr.Points2D(points, colors=[palette.OUTPUT.colour] + [palette.COMFORT_BOUND.colour] * (len(points) - 1),
                        radii=[rr.Radius.ui_points(0.1)] + [rr.Radius.ui_points(3.0)] * (len(points) - 1),
                        labels=[caption]),
            rr.AnyValues(times_s=hc.times_s.astype(np.float32), values=values.astype(np.float32)))


def clear_metric_explanation(rec: rr.RecordingStream, at: StreamTime) -> None:
    """Clear the v2.2 geometry and HC plots an earlier re-plan drew (`log_metric_explanation`)."""
    set_time(rec, at)
    rec.log(paths.METRICS_V22, rr.Clear(recursive=True))
    rec.log(paths.HC_SIGNALS, rr.Clear(recursive=True))


def log_metric_explanation(rec: rr.RecordingStream, explanation: Explanation, at: StreamTime,
                           clear_first: bool = False) -> None:
    """The geometry behind the output's v2.2 sub-metrics (`metrics.v2.explain.explain`: drawn only where a rule
    fires) under `paths.METRICS_V22` (ego frame) and HC's six signal plots under `paths.HC_SIGNALS`.

    `clear_first`: clear what an earlier re-plan drew there (an interactive recording)."""
    if clear_first:
        clear_metric_explanation(rec, at)
    set_time(rec, at)
    _log_tlc(rec, explanation.tlc, explanation.dt)
    _log_lane_metrics(rec, explanation)
    _log_ttc(rec, explanation.ttc, explanation.dt)
    _log_ec(rec, explanation.ec)
    if explanation.hc is not None:
        for name in COMFORT_CHECK_NAMES:
            _log_hc_signal(rec, explanation.hc, name)


def log_denoise_steps(rec: rr.RecordingStream, result: PlanResult, at: StreamTime) -> None:
    """Every sample's decoded x_t at each flow step on the `denoise_step` timeline (0 = noise .. S = plan), with
    its poses (x_t decoded like the plan, times 0.5..4.0 s)."""
    if result.denoise_steps is None:
        return
    steps = poses_to_points(result.denoise_steps, TRAJECTORY_Z)  # (S+1, M, 8, 3)
    for step, x_t in enumerate(steps):
        set_time(rec, dataclasses.replace(at, denoise_step=step))
        tau = float(result.time_grid[step]) if step < len(result.time_grid) else float("nan")
        rec.log(paths.PLAN_DENOISE, _strips(x_t, palette.rgba(palette.DENOISE), 1.0),
                rr.AnyValues(tau=np.float32(tau)),
                _poses(result.denoise_steps[step], PLAN_POSE_TIMES_S, np.arange(len(x_t))))


def log_compare_metrics(
    rec: rr.RecordingStream, side: str, rows: Mapping[str, Mapping[str, float]], at: StreamTime
) -> None:
    """One plan's named-trajectory sub-metrics of an A/B comparison under `/metrics/<side>/...` (side a or b)."""
    set_time(rec, at)
    for trajectory, row in rows.items():
        for metric, value in row.items():
            rec.log(paths.compare_metric(side, trajectory, metric), rr.Scalars(float(value)))


def log_param_scalars(rec: rr.RecordingStream, scalars: Mapping[str, float], at: StreamTime) -> None:
    """Every plan parameter as a scalar series (`plan_limits.param_scalars`), one point per re-plan."""
    set_time(rec, at)
    for name, value in scalars.items():
        rec.log(paths.replan_param(name), rr.Scalars(float(value)))


def log_latency(rec: rr.RecordingStream, stages_ms: Mapping[str, float], at: StreamTime) -> None:
    """Each stage's milliseconds (queue, plan, metrics, viser, rerun, total ...) as scalars at this re-plan."""
    set_time(rec, at)
    for stage, ms in stages_ms.items():
        rec.log(paths.replan_latency(stage), rr.Scalars(float(ms)))


def log_replan_summary(rec: rr.RecordingStream, markdown: str, at: StreamTime) -> None:
    """The re-plan's parameters, decision, latency and metrics (markdown) at this re-plan."""
    set_time(rec, at)
    rec.log(paths.REPLAN_SUMMARY, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))


def log_summary(rec: rr.RecordingStream, markdown: str) -> None:
    """The scene summary document (static: one per recording)."""
    rec.log(paths.SUMMARY, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def log_text(
    rec: rr.RecordingStream, text: str, at: StreamTime, level: str = "INFO",
) -> None:
    """One line on the recording's TextLog (`level`: TRACE, DEBUG, INFO, WARN, ERROR, CRITICAL).

    Logged on the `frame` timeline (data without it would be hidden while that timeline is selected).
    """
    set_time(rec, at)
    rec.log(paths.LOG, rr.TextLog(text, level=level))


def log_agent_sensitivity(
    rec: rr.RecordingStream, boxes: np.ndarray, colours: Sequence[tuple[int, int, int]], labels: Sequence[str],
    at: StreamTime,
) -> None:
    """`scene --sensitivity`: the current frame's agents (N, 7) [x, y, z, l, w, h, yaw], ego frame, one colour
    each (how much removing it changes the plan, `recording.sensitivity`), a little larger than their class boxes
    so both show; labelled on hover."""
    set_time(rec, at)
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 7)
    rec.log(paths.AGENT_SENSITIVITY, rr.Boxes3D(
        centers=boxes[:, 0:3], half_sizes=boxes[:, 3:6] / 2 + 0.15, quaternions=yaw_quaternions(boxes[:, 6]),
        colors=np.asarray(colours, dtype=np.uint8).reshape(-1, 3), labels=list(labels), show_labels=False,
        radii=rr.Radius.ui_points(3.0),
    ))
