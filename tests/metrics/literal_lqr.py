"""The LQR tracker's command step written as the batched 3x3 matrix products of NAVSIM's BatchLQRTracker
(`_compute_lateral_command` rolls A, B and the affine term step by step), kept as the reference that
`goalflow_core.metrics.states._lqr_commands`'s closed form is tested against."""

from __future__ import annotations

import numpy as np

from goalflow_core.geometry import wrap_angle
from goalflow_core.metrics.states import LQRParams


def matrix_lqr_commands(state: dict[str, np.ndarray], reference: np.ndarray, index: int, velocity_profile: np.ndarray,
                  curvature_profile: np.ndarray, params: LQRParams) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration and steering-rate commands (B,), (B,) of BatchLQRTracker.track_trajectory at `index`."""
    dt, horizon = params.discretization_time, params.tracking_horizon
    batch, num_profile = velocity_profile.shape
    ref_pose = reference[:, index]
    dx = state["x"] - ref_pose[:, 0]
    dy = state["y"] - ref_pose[:, 1]
    lateral_error = -dx * np.sin(ref_pose[:, 2]) + dy * np.cos(ref_pose[:, 2])
    heading_error = wrap_angle(state["heading"] - ref_pose[:, 2])
    v0 = state["vx"]

    reference_idx = min(index + horizon, num_profile - 1)
    v_ref = velocity_profile[:, reference_idx]
    curvatures = np.empty((batch, horizon))
    length = reference_idx - index
    curvatures[:, :length] = curvature_profile[:, index:reference_idx]
    if length < horizon:
        curvatures[:, length:] = curvature_profile[:, reference_idx, None]

    stop = (v_ref <= params.stopping_velocity) & (v0 <= params.stopping_velocity)
    accel = np.where(stop, -params.stopping_proportional_gain * (v0 - v_ref), 0.0)
    b_lon = horizon * dt
    lqr_accel = -(b_lon * params.q_longitudinal * (v0 - v_ref)) / (b_lon * params.q_longitudinal * b_lon
                                                                      + params.r_longitudinal)
    accel = np.where(stop, accel, lqr_accel)

    # Lateral: roll the linear time-varying error dynamics over the horizon at the commanded velocity.
    velocities = v0[:, None] + np.concatenate([np.zeros((batch, 1)), np.cumsum(
        np.repeat(accel[:, None] * dt, horizon, axis=1), axis=1)[:, :-1]], axis=1)  # (B, horizon)
    a_mat = np.tile(np.eye(3), (batch, 1, 1))
    b_vec = np.zeros((batch, 3))
    g_vec = np.zeros((batch, 3))
    input_vec = np.array([0.0, 0.0, dt])
    for k in range(horizon):
        step = np.tile(np.eye(3), (batch, 1, 1))
        step[:, 0, 1] = velocities[:, k] * dt
        step[:, 1, 2] = velocities[:, k] * dt / params.wheel_base
        affine = np.zeros((batch, 3))
        affine[:, 1] = -velocities[:, k] * curvatures[:, k] * dt
        a_mat = step @ a_mat
        b_vec = np.einsum("bij,bj->bi", step, b_vec) + input_vec
        g_vec = np.einsum("bij,bj->bi", step, g_vec) + affine
    x0 = np.stack([lateral_error, heading_error, state["steering"]], axis=-1)
    error = np.einsum("bij,bj->bi", a_mat, x0) + g_vec
    error[:, 1:] = np.arctan2(np.sin(error[:, 1:]), np.cos(error[:, 1:]))
    q = np.asarray(params.q_lateral, dtype=np.float64)
    bq = b_vec * q
    steering_rate = -(bq * error).sum(-1) / ((bq * b_vec).sum(-1) + params.r_lateral)
    return accel, np.where(stop, 0.0, steering_rate)
