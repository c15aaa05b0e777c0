"""The 10 Hz GT observation: interpolation by track token, lifetimes, static single sightings, frame changes."""

from __future__ import annotations

import numpy as np

from goalflow_core.data.types import Annotations
from goalflow_core.metrics.observation import build_observation, observation_from_scene
from tests.metrics.scenario import Agent, make_scene


def _ann(rows: list[tuple[str, float, float, float, str, float]]) -> Annotations:
    """rows of (token, x, y, yaw, class, speed)."""
    boxes = np.array([[x, y, 0.8, 4.5, 2.0, 1.6, yaw] for _, x, y, yaw, _, _ in rows]).reshape(-1, 7)
    vel = np.array([[v, 0.0, 0.0] for *_, v in rows]).reshape(-1, 3)
    return Annotations(boxes, np.array([r[4] for r in rows], dtype=object), vel, [r[0] for r in rows],
                       [r[0] for r in rows])


def test_tracks_are_interpolated_by_token_and_live_between_first_and_last_sighting() -> None:
    frames = [
        _ann([("a", 0.0, 0.0, 0.0, "vehicle", 10.0)]),
        _ann([("b", 30.0, 3.0, 0.0, "traffic_cone", 0.0), ("a", 5.0, 0.0, 0.0, "vehicle", 10.0),
              ("c", 0.0, -3.0, 3.1, "pedestrian", 1.0)]),
        _ann([("a", 10.0, 1.0, 0.0, "vehicle", 10.0), ("c", 0.0, -4.0, -3.1, "pedestrian", 1.0)]),
    ]
    obs = build_observation(np.array([0.0, 0.5, 1.0]), frames)
    assert obs.num_times == 51 and obs.track_tokens == ("a", "b", "c")
    a, b, c = 0, 1, 2
    # a: seen at 0, 0.5, 1.0 s -> exists for samples 0..10 only, linear in between.
    assert obs.valid[:, a].tolist() == [True] * 11 + [False] * 40
    np.testing.assert_allclose(obs.boxes[3, a, :2], [3.0, 0.0])
    np.testing.assert_allclose(obs.boxes[8, a, :2], [8.0, 0.6])
    assert np.isnan(obs.boxes[11, a, 0])
    # b: seen once -> static at every sample.
    assert obs.valid[:, b].all()
    np.testing.assert_allclose(obs.boxes[:, b, :2], np.tile([30.0, 3.0], (51, 1)))
    # c: first seen at 0.5 s -> absent before; yaw interpolated across +-pi the short way.
    assert obs.valid[:, c].tolist() == [False] * 5 + [True] * 6 + [False] * 40
    np.testing.assert_allclose(np.cos(obs.boxes[7, c, 6]), np.cos(3.1 + 0.4 * (2 * np.pi - 6.2)))
    assert abs(obs.boxes[7, c, 6]) > 3.0
    assert obs.is_agent.tolist() == [True, False, True]
    np.testing.assert_allclose(obs.first_speed, [10.0, 0.0, 1.0])
    polygons = obs.polygons()
    assert polygons.shape == (51, 3) and polygons[0, c] is None and polygons[5, c] is not None
    np.testing.assert_allclose(polygons[3, a].area, 4.5 * 2.0)


def test_observation_from_scene_reexpresses_future_frames_in_the_current_frame() -> None:
    # Each frame stores the boxes in its own ego frame (the logged ego drives 6 m/s); back in the current frame
    # the agents must move at their own constant velocity.
    scene = make_scene([Agent("x", 10.0, 2.0, vx=3.0), Agent("y", -5.0, -3.0, vx=-1.0, yaw=0.5)], ego_speed=6.0)
    obs = observation_from_scene(scene)
    assert obs.track_tokens == ("x", "y") and obs.valid.all()
    t = obs.times_s
    np.testing.assert_allclose(obs.boxes[:, 0, 0], 10.0 + 3.0 * t, atol=1e-6)
    np.testing.assert_allclose(obs.boxes[:, 0, 1], 2.0, atol=1e-6)
    np.testing.assert_allclose(obs.boxes[:, 1, 0], -5.0 - 1.0 * t, atol=1e-6)
    np.testing.assert_allclose(obs.boxes[:, 1, 6], 0.5, atol=1e-9)
