"""Interpolation to 41 states and NAVSIM's LQR tracker + kinematic bicycle."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER
from goalflow_core.metrics.states import (
    STATE_MODE_INTERPOLATED,
    STATE_MODE_LQR,
    LQRParams,
    fit_velocity_curvature_profiles,
    interpolate_poses,
    interpolated_states,
    simulate_lqr_bicycle,
)


def test_interpolation_gives_41_states_with_the_current_pose_first() -> None:
    traj = np.stack([np.arange(1, 9) * 5.0, np.arange(1, 9) * 1.0, np.arange(1, 9) * 0.1], axis=-1)[None]
    poses = interpolate_poses(traj)
    assert poses.shape == (1, 41, 3)
    np.testing.assert_allclose(poses[0, 0], [0, 0, 0])
    np.testing.assert_allclose(poses[0, 5], traj[0, 0])  # 0.5 s is the first trajectory pose
    np.testing.assert_allclose(poses[0, 40], traj[0, 7])
    np.testing.assert_allclose(poses[0, 3], [3.0, 0.6, 0.06])  # 0.3 s: 60 % of the way to pose 0
    np.testing.assert_allclose(poses[0, 27], 0.6 * traj[0, 4] + 0.4 * traj[0, 5])  # 2.7 s


def test_heading_is_unwrapped_before_interpolation() -> None:
    headings = np.array([3.0, -3.1, -2.9, -2.7, -2.5, -2.3, -2.1, -1.9])  # crosses +-pi between poses 0 and 1
    traj = np.zeros((1, 8, 3))
    traj[0, :, 0] = np.arange(1, 9)
    traj[0, :, 2] = headings
    poses = interpolate_poses(traj)
    # 0.7 s is 40 % of the way from 3.0 to -3.1 (= 3.183 unwrapped): 3.073, not the wrapped-average 1.76.
    np.testing.assert_allclose(poses[0, 7, 2], 3.0 + 0.4 * (2 * np.pi - 3.1 - 3.0))


def test_interpolated_states_carry_speed_and_acceleration() -> None:
    t = np.arange(1, 9) * 0.5
    traj = np.stack([8.0 * t, np.zeros(8), np.zeros(8)], axis=-1)[None]
    states = interpolated_states(traj, np.array([8.0, 0.0]), np.array([0.3, 0.1]))
    assert states.state_mode == STATE_MODE_INTERPOLATED
    np.testing.assert_allclose(states.speed[0], 8.0)
    np.testing.assert_allclose(states.acceleration[0, 0], [0.3, 0.1])  # logged state first
    np.testing.assert_allclose(states.acceleration[0, 2:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(states.centers()[0, 0], [EGO_REAR_AXLE_TO_CENTER, 0.0])
    assert states.corners().shape == (1, 41, 4, 2)


def test_profile_fit_recovers_constant_speed_and_curvature() -> None:
    # A circle of radius 50 m driven at 10 m/s: curvature 0.02 1/m.
    t = np.arange(41) * 0.1
    heading = 10.0 * t / 50.0
    poses = np.stack([50 * np.sin(heading), 50 * (1 - np.cos(heading)), heading], axis=-1)[None]
    velocity, curvature = fit_velocity_curvature_profiles(poses, LQRParams())
    assert velocity.shape == (1, 40) and curvature.shape == (1, 40)
    np.testing.assert_allclose(velocity, 10.0 * np.sinc(0.02 * 10 * 0.1 / 2 / np.pi), rtol=1e-4)  # chord speed
    np.testing.assert_allclose(curvature, 0.02, rtol=2e-3)


def test_lqr_tracks_a_straight_constant_speed_plan_exactly() -> None:
    t = np.arange(1, 9) * 0.5
    traj = np.stack([10.0 * t, np.zeros(8), np.zeros(8)], axis=-1)[None]
    states = simulate_lqr_bicycle(traj, np.array([10.0, 0.0]), np.zeros(2))
    assert states.state_mode == STATE_MODE_LQR
    np.testing.assert_allclose(states.poses[0, :, 0], 10.0 * np.arange(41) * 0.1, atol=1e-9)
    np.testing.assert_allclose(states.poses[0, :, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(states.speed[0], 10.0, atol=1e-9)


def test_lqr_stopping_controller_keeps_a_standing_ego_still() -> None:
    states = simulate_lqr_bicycle(np.zeros((1, 8, 3)), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(states.poses, 0.0, atol=1e-12)
    np.testing.assert_allclose(states.speed, 0.0, atol=1e-12)


def test_lqr_accelerates_with_first_order_lag() -> None:
    # Reference speeds up from 0 to 10 m/s; the bicycle's acceleration follows the command with tau = 0.2 s, so the
    # first step moves nothing (Euler uses the old speed) and the acceleration grows monotonically at first.
    t = np.arange(1, 9) * 0.5
    traj = np.stack([1.25 * t**2, np.zeros(8), np.zeros(8)], axis=-1)[None]  # a = 2.5 m/s^2
    states = simulate_lqr_bicycle(traj, np.array([0.0, 0.0]), np.zeros(2))
    assert states.poses[0, 1, 0] == 0.0
    acc = states.acceleration[0, :6, 0]
    assert np.all(np.diff(acc) > 0)
    assert 2.0 < states.speed[0, -1] / 4.0 < 3.0  # about 2.5 m/s^2 on average over 4 s
    np.testing.assert_allclose(states.poses[0, :, 1], 0.0, atol=1e-9)


def test_lqr_smooths_a_lateral_jump_and_stays_bounded() -> None:
    t = np.arange(1, 9) * 0.5
    traj = np.stack([10.0 * t, np.where(t > 1.0, 2.0, 0.0), np.zeros(8)], axis=-1)[None]
    states = simulate_lqr_bicycle(traj, np.array([10.0, 0.0]), np.zeros(2))
    assert np.all(np.abs(states.steering_angle) <= np.pi / 3 + 1e-12)
    assert 0.5 < states.poses[0, -1, 1] < 2.5  # drifts toward the offset lane
    assert np.all(np.diff(states.poses[0, :, 1]) > -0.2)  # no oscillating wreck


def test_velocity_fit_penalises_accelerations_like_navsim() -> None:
    # NAVSIM's banded "difference" matrix is -I plus one +1 (an overwritten assignment), so its jerk penalty pulls
    # accelerations toward 0: a constant 2 m/s^2 ramp is fitted slightly under 2, where a true difference
    # penalty (nuPlan) would fit it exactly (checked: 5e-14). NAVSIM's fit is 0.124 m/s off at worst.
    t = np.arange(41) * 0.1
    x = 5.0 * t + 1.0 * t**2
    poses = np.stack([x, np.zeros(41), np.zeros(41)], axis=-1)[None]
    velocity, _ = fit_velocity_curvature_profiles(poses, LQRParams())
    exact_chord_speed = 5.0 + 2.0 * (t[:-1] + 0.05)
    deviation = np.abs(velocity[0] - exact_chord_speed).max()
    assert deviation == pytest.approx(0.1236, abs=1e-3)


def test_bicycle_states_have_no_lateral_velocity_or_acceleration() -> None:
    t = np.arange(1, 9) * 0.5
    heading = 0.05 * t
    traj = np.stack([8.0 * t, 0.2 * t**2, heading], axis=-1)[None]
    states = simulate_lqr_bicycle(traj, np.array([8.0, 0.3]), np.array([0.4, 0.6]))
    np.testing.assert_allclose(states.velocity[0, 0], [8.0, 0.3])  # state 0 is the logged ego
    np.testing.assert_allclose(states.acceleration[0, 0], [0.4, 0.6])
    assert np.all(states.velocity[0, 1:, 1] == 0.0) and np.all(states.acceleration[0, 1:, 1] == 0.0)


def test_tabulated_tracker_loop_equals_the_step_by_step_matrix_simulation() -> None:
    from goalflow_core.metrics import states
    from tests.metrics.literal_lqr import matrix_simulation

    rng = np.random.default_rng(7)
    t = np.arange(1, 9) * 0.5
    speed, curvature = rng.uniform(0.0, 15, (64, 1)), rng.uniform(-0.08, 0.08, (64, 1))
    speed[:4] = 0.05  # standing plans exercise the stopping controller
    heading = curvature * speed * t[None] + rng.normal(0, 0.05, (64, 8))
    poses = np.stack([np.cumsum(speed * 0.5 * np.cos(heading), 1), np.cumsum(speed * 0.5 * np.sin(heading), 1),
                      heading], axis=-1)
    reference = states.interpolate_poses(poses)
    reference[:, 0, 1] += 0.8  # a reference that starts off the ego (PDM-Closed's offset paths do)
    fast = states.simulate_lqr_reference(reference, np.array([6.0, 0.3]), np.array([0.5, 0.1]))
    literal = matrix_simulation(reference, np.array([6.0, 0.3]), np.array([0.5, 0.1]))
    assert np.abs(literal.poses[:, -1, :2] - literal.poses[:, 0, :2]).max() > 10  # the plans do go somewhere
    for name in ("poses", "velocity", "acceleration", "steering_angle", "times_s"):
        np.testing.assert_allclose(getattr(fast, name), getattr(literal, name), rtol=0, atol=1e-9, err_msg=name)
    assert fast.state_mode == literal.state_mode == "lqr_bicycle"


def test_velocity_fit_with_a_shared_normal_matrix_equals_the_design_matrix_fit() -> None:
    from goalflow_core.metrics.states import LQRParams, fit_velocity_curvature_profiles, interpolate_poses
    from tests.metrics.literal_lqr import design_matrix_profiles

    rng = np.random.default_rng(1)
    t = np.arange(1, 9) * 0.5
    speed, curvature = rng.uniform(0, 15, (50, 1)), rng.uniform(-0.08, 0.08, (50, 1))
    speed[:3] = [[0.0], [0.01], [0.2]]  # standing and creeping plans: the tridiagonal solve must hold there too
    heading = curvature * speed * t + rng.normal(0, 0.05, (50, 8))
    poses = np.stack([np.cumsum(speed * 0.5 * np.cos(heading), 1), np.cumsum(speed * 0.5 * np.sin(heading), 1),
                      heading], axis=-1)
    reference = interpolate_poses(poses)
    velocity, curvature_profile = fit_velocity_curvature_profiles(reference, LQRParams())
    literal_velocity, literal_curvature = design_matrix_profiles(reference, LQRParams())
    assert np.ptp(literal_velocity) > 5.0
    np.testing.assert_allclose(velocity, literal_velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(curvature_profile, literal_curvature, rtol=0, atol=1e-9)
