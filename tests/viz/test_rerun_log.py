"""Log a small scene to an in-memory sink, read it back with RrdReader and check every stream."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_viz import camera_images, colourmaps
from goalflow_viz.recording import blueprint, paths, streams
from goalflow_viz.recording.summary import decision_markdown
from tests.viz import scene_fixture as sf

NUM_SAMPLES, STEPS, VOCAB = 6, 2, 64


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rerun_log")
    scene = sf.make_scene(tmp / "cams")
    encoding = sf.make_encoding(scene.token, VOCAB)
    result = sf.make_plan_result(NUM_SAMPLES, STEPS)
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="test-rerun-log")
    stream = rec.binary_stream()
    blueprint.send_blueprint(rec, blueprint.build_blueprint())
    streams.log_setup(rec)
    streams.log_properties(rec, "scene test", {"token": scene.token, "sigma": 0.1, "steps": STEPS})
    at = streams.scene_time(scene)
    cams = scene.current_frame.cameras
    streams.log_ego(rec, scene)
    streams.log_cameras(rec, cams, {n: c.load_jpeg_bytes() for n, c in cams.items()}, at)
    streams.log_lidar(rec, sf.make_lidar(500), "height", at)
    streams.log_lidar_histogram(rec, np.linspace(0, 1, 256 * 256, dtype=np.float32).reshape(1, 256, 256), at)
    streams.log_map(rec, sf.make_map_patch())
    streams.log_agents(rec, scene)
    streams.log_bev(rec, encoding, at)
    streams.log_goal_scores(rec, encoding.goal_scores, at)
    streams.log_goal_markers(rec, result, encoding.goal_scores.vocabulary, encoding.ground_truth_goal, at)
    streams.log_plan(rec, result, decision_markdown(result), at)
    streams.log_denoise_steps(rec, result, at)
    streams.log_summary(rec, "# summary")
    streams.log_text(rec, "RANDOM WEIGHTS", at, level="WARN")
    data = stream.read()
    return sf.Recording(data, tmp), scene, encoding, result, cams


def test_cameras_are_pinholes_with_the_jpeg_bytes_as_stored(recording):
    rec, scene, _, _, cams = recording
    for name in CAMERA_NAMES:
        entity = paths.camera(name)
        blob = rec.last(entity, "EncodedImage:blob")
        assert bytes(blob[0]) == cams[name].image_path.read_bytes()  # passed through, never re-encoded
        assert rec.last(entity, "Pinhole:resolution")[0] == pytest.approx(list(sf.IMAGE_SIZE))
        np.testing.assert_allclose(np.array(rec.last(entity, "Transform3D:translation")[0]), [1.5, 0.0, 1.6])
        np.testing.assert_allclose(np.array(rec.last(entity, "Pinhole:image_from_camera")[0]).reshape(3, 3).T,
                                   cams[name].intrinsics, rtol=1e-6)
    assert len([p for p in rec.entity_paths if p.startswith(paths.CAMERAS + "/")]) == 8


def test_plan_samples_are_one_batched_entity_of_m_by_8_poses(recording):
    rec, _, _, result, _ = recording
    strips = rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips")
    assert len(strips) == NUM_SAMPLES and all(len(s) == 8 for s in strips)
    np.testing.assert_allclose(np.array(strips)[..., :2], result.samples[..., :2], rtol=1e-6)
    for entity, expected in ((paths.PLAN_CHOSEN, result.chosen), (paths.PLAN_SHADOW, result.shadow),
                             (paths.PLAN_OUTPUT, result.output)):
        (strip,) = rec.last(entity, "LineStrips3D:strips")
        np.testing.assert_allclose(np.array(strip)[:, :2], expected[:, :2], rtol=1e-6)
    assert rec.last(paths.PLAN_OUTPUT, "LineStrips3D:labels") == ["output = chosen"]
    decision = rec.last(paths.PLAN_DECISION, "TextDocument:text")[0]
    assert "**chosen**" in decision and "0.400" in decision and "threshold **1.000**" in decision


def test_denoise_steps_are_on_their_own_timeline(recording):
    rec, _, _, result, _ = recording
    assert rec.timeline_values(paths.TIMELINE_DENOISE_STEP) == set(range(STEPS + 1))
    rows = rec.column(paths.PLAN_DENOISE, "LineStrips3D:strips")
    assert len(rows) == STEPS + 1 and all(len(r) == NUM_SAMPLES for r in rows)
    np.testing.assert_allclose(np.array(rows[-1])[..., 0], result.denoise_steps[-1][..., 0], rtol=1e-6)


def test_score_maps_hold_the_whole_vocabulary_with_legends(recording):
    rec, _, encoding, result, _ = recording
    scores = streams.score_values(encoding.goal_scores)
    for kind in paths.SCORE_MAPS:
        positions = rec.last(paths.score_map(kind), "Points3D:positions")
        assert len(positions) == VOCAB
        colours = rec.last(paths.score_map(kind), "Points3D:colors")
        best = int(np.argmax(scores[kind]))
        rng = colourmaps.value_range(scores[kind], lower_percentile=1.0)
        expected = colourmaps.apply_colourmap(scores[kind][best : best + 1], "coolwarm", rng.low, rng.high)[0]
        assert colours[best] == int.from_bytes(bytes([*expected, 255]), "big")  # packed RGBA
        np.testing.assert_allclose(rec.last(paths.score_map(kind), "score"), scores[kind], rtol=1e-6)
        legend = rec.last(paths.legend_range(kind), "TextDocument:text")[0]
        assert f"{rng.high:.4g}" in legend and f"{rng.low:.4g}" in legend
        assert paths.legend_bar(kind) in rec.entity_paths
    np.testing.assert_allclose(np.array(rec.last(paths.GOAL_SELECTED, "Points3D:positions"))[0, :2], result.goal_xy)
    assert len(rec.last(paths.GOAL_TOP_K, "Points3D:positions")) == 4
    np.testing.assert_allclose(np.array(rec.last(paths.GOAL_GROUND_TRUTH, "Points3D:positions"))[0, :2], [32, 0])


def test_agents_are_logged_for_every_frame_with_classes(recording):
    rec, scene, _, _, _ = recording
    assert rec.timeline_values(paths.TIMELINE_FRAME) == set(range(len(scene.frames)))
    rows = rec.column(paths.AGENT_BOXES, "Boxes3D:centers")
    assert len(rows) == len(scene.frames) == sf.NUM_HISTORY + sf.NUM_FUTURE
    # the fixture's first agent drives +3 m per frame in the current ego frame
    xs = [row[0][0] for row in rows]
    np.testing.assert_allclose(np.diff(xs), 3.0, atol=1e-4)
    assert rec.last(paths.AGENT_BOXES, "Boxes3D:class_ids") == [0, 0, 1]  # vehicle, vehicle, pedestrian
    tracks = rec.last(paths.AGENT_FUTURE_TRACKS, "LineStrips3D:strips")
    assert len(tracks) == 3 and len(tracks[0]) == sf.NUM_FUTURE + 1
    assert paths.AGENTS in rec.entity_paths  # annotation context
    history = rec.last(paths.EGO_HISTORY, "LineStrips3D:strips")[0]
    np.testing.assert_allclose(np.array(history)[:, 0], [-6, -4, -2, 0], atol=1e-4)
    assert len(rec.last(paths.EGO_HUMAN_FUTURE, "LineStrips3D:strips")[0]) == sf.NUM_FUTURE + 1
    assert len(rec.column(paths.EGO_TRACK_BOX, "Boxes3D:centers")) == len(scene.frames)


def test_lidar_bev_and_map_streams(recording):
    rec, _, encoding, _, _ = recording
    assert len(rec.last(paths.LIDAR, "Points3D:positions")) == 500
    assert paths.LIDAR_HISTOGRAM in rec.entity_paths
    assert rec.last(paths.BEV_FEATURE, "Tensor:data")[0]["shape"] == list(encoding.bev_feature.shape)
    assert paths.BEV_PCA in rec.entity_paths and paths.BEV_SEMANTIC in rec.entity_paths
    boxes = rec.last(paths.PREDICTED_AGENTS, "Boxes3D:centers")
    assert len(boxes) == 2  # the third predicted agent has existence logit -4
    for entity in (paths.MAP_DRIVABLE, paths.MAP_LANES, paths.MAP_CENTERLINES, paths.MAP_CROSSWALKS, paths.MAP_ROUTE):
        assert entity in rec.entity_paths
    assert len(rec.last(paths.MAP_CENTERLINES, "LineStrips3D:strips")) == 4
    # drivable area = a 130 m x 14 m rectangle: the triangles' total area is that
    vertices = np.array(rec.last(paths.MAP_DRIVABLE, "Mesh3D:vertex_positions")).reshape(-1, 3, 3)
    a, b, c = vertices[:, 0, :2], vertices[:, 1, :2], vertices[:, 2, :2]
    area = 0.5 * np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]).sum()
    assert area == pytest.approx(130 * 14, rel=1e-4)


def test_recording_properties_and_texts(recording):
    rec, scene, _, _, _ = recording
    assert rec.recording_name() == "scene test"
    props = rec.properties()
    assert props["token"] == scene.token and props["steps"] == STEPS and props["sigma"] == pytest.approx(0.1)
    assert rec.last(paths.LOG, "TextLog:text") == ["RANDOM WEIGHTS"]
    assert [e.kind for e in rec.reader.blueprints()] == ["blueprint"]


def test_jpeg_size_reads_the_header(tmp_path):
    path = sf.write_jpeg(tmp_path / "a.jpg", (1, 2, 3))
    assert camera_images.jpeg_size(path.read_bytes()) == sf.IMAGE_SIZE
    with pytest.raises(ValueError):
        camera_images.jpeg_size(b"not a jpeg")


def test_lidar_can_be_coloured_by_intensity(tmp_path):
    points = np.zeros((3, 6), dtype=np.float32)
    points[:, 2] = [0.0, 1.0, 2.0]
    points[:, 3] = [0.0, 50.0, 100.0]
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="lidar-colours")
    stream = rec.binary_stream()
    streams.log_lidar(rec, points, "intensity", streams.StreamTime(0, 0))
    colours = sf.Recording(stream.read(), tmp_path).last(paths.LIDAR, "Points3D:colors")
    span = colourmaps.value_range(points[:, 3], 1.0, 99.0)
    expected = colourmaps.apply_colourmap(points[:, 3], "viridis", span.low, span.high)
    assert colours == [int.from_bytes(bytes([*c, 255]), "big") for c in expected]


def test_colour_maps_bars_and_pca():
    assert colourmaps.colourmap_unit(np.array([0.0, 1.0]), "viridis").tolist() == [[68, 1, 84], [253, 231, 37]]
    bar = colourmaps.colourbar_image("coolwarm", height=10, width=3)
    assert bar.shape == (10, 3, 3) and bar[0, 0].tolist() == [180, 4, 38] and bar[-1, 0].tolist() == [59, 76, 192]
    rng = colourmaps.value_range(np.array([-100.0, 0.0, 1.0, 2.0, 3.0]), lower_percentile=25.0)
    assert (rng.low, rng.high, rng.data_min) == (0.0, 3.0, -100.0)
    assert "clipped" in colourmaps.legend_markdown("x", "coolwarm", rng, "m")
    # a feature varying along one direction only: the first component carries it, the others are flat (0)
    feature = np.zeros((4, 2, 3))
    feature[0] = np.arange(6).reshape(2, 3)
    image = colourmaps.pca_false_colour(feature)
    assert image.shape == (2, 3, 3) and sorted(image[..., 0].ravel().tolist()) in ([0, 51, 102, 153, 204, 255],)
    assert not image[..., 1].any() and not image[..., 2].any()


def test_every_ego_trajectory_strip_carries_one_pose_row_per_strip(recording):
    """Re-scoring needs the headings the strips drop: each ego trajectory entity carries (x, y, heading, time)
    poses, one instance per strip, the planner's arrays as given (streams.log_plan / log_ego)."""
    rec, scene, _, result, _ = recording
    drawn = {paths.PLAN_SAMPLES: result.samples, paths.PLAN_CHOSEN: result.chosen[None],
             paths.PLAN_SHADOW: result.shadow[None], paths.PLAN_SHADOW_SAMPLES: result.shadow_samples,
             paths.PLAN_OUTPUT: result.output[None], paths.PLAN_DENOISE: result.denoise_steps[-1],
             paths.EGO_HUMAN_FUTURE: scene.future_trajectory()[None],
             paths.EGO_HISTORY: scene.history_trajectory()[None]}
    strip_entities = {e for e in rec.entity_paths if e.startswith((paths.PLAN, paths.EGO_TRACK))
                      and rec.column(e, "LineStrips3D:strips")}
    assert strip_entities == set(drawn)  # a new trajectory entity must carry poses too
    for entity, poses in drawn.items():
        columns = [np.array(rec.last(entity, f"goalflow.TrajectoryPoses:{name}")) for name in ("x", "y", "heading")]
        assert len(columns[0]) == len(rec.last(entity, "LineStrips3D:strips")), entity
        np.testing.assert_array_equal(np.stack(columns, axis=-1), poses.astype(np.float32), err_msg=entity)
        times = np.array(rec.last(entity, "goalflow.TrajectoryPoses:time_s"))
        assert times.shape == poses.shape[:2], entity
