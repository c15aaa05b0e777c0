"""NAVSIM's LQR pieces written as its matrices, the references that goalflow_core.metrics.states is tested against:
- `matrix_lqr_commands`: the command step with the batched 3x3 products of BatchLQRTracker (`_compute_lateral_command`
  rolls A, B and the affine term step by step); states.py uses closed-form prefix sums;
- `design_matrix_profiles`: the velocity / curvature fit with the full (B, 2m, m) design matrix of
  batch_lqr_utils; states.py uses the pose-independent normal matrix of the velocity fit;
- `matrix_simulation`: the whole PDMSimulator loop built from those two and the bicycle model's update, state by
  state; states.py runs the same recurrences on precomputed per-step tables."""

from __future__ import annotations

import numpy as np

from goalflow_core.geometry import wrap_angle
from goalflow_core.metrics.states import STATE_MODE_LQR, EgoStates, LQRParams, sample_times


def _solve_batched(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """lhs^-1 rhs per batch; NAVSIM uses pinv, identical for the positive definite systems here."""
    try:
        return np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(lhs) @ rhs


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


def design_matrix_profiles(poses: np.ndarray, params: LQRParams) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (M, T-1) and curvature (M, T-1) profiles fitted to poses (M, T, 3) by regularised least squares.

    batch_lqr_utils.get_velocity_curvature_profiles_with_derivatives_from_poses: v0 and accelerations explain the
    xy displacements along the headings with a jerk penalty; then curvature_0 and curvature rates explain the
    heading displacements given that velocity, with a curvature-rate penalty.
    """
    dt = params.discretization_time
    displacements = np.diff(poses, axis=1)
    xy = displacements[..., :2]
    dheading = wrap_angle(displacements[..., 2])
    batch, m = dheading.shape
    headings = poses[:, :-1, 2]
    y = xy.reshape(batch, -1)
    column = np.zeros_like(y)
    column[:, 0::2] = np.cos(headings)
    column[:, 1::2] = np.sin(headings)
    design = np.repeat(column[..., None] * dt**2, m, axis=2)  # (B, 2m, m)
    design[..., 0] = column * dt
    upper = np.repeat(np.triu(np.ones((m, m), dtype=bool), k=1), 2, axis=0)
    design[:, upper] = 0.0
    # NAVSIM's _make_banded_difference_matrix assigns [:, 1:] = I and then [:, :-1] = -I, so the second write
    # erases all but the last +1: the "jerk" penalty acts on the accelerations themselves (nuPlan's original is a
    # true difference matrix). Reproduced on purpose: it changes the fitted profiles by up to ~0.5 m/s.
    banded = np.zeros((m - 2, m - 1))
    banded[:, 1:] = np.eye(m - 2)
    banded[:, :-1] = -np.eye(m - 2)
    reg = np.concatenate([np.zeros((m - 2, 1)), banded], axis=1)  # (m-2, m)
    design_t = design.transpose(0, 2, 1)
    normal = design_t @ design + params.jerk_penalty * (reg.T @ reg)[None]
    solution = _solve_batched(normal, (design_t @ y[..., None]))[..., 0]
    velocity = solution[:, :1] + np.concatenate([np.zeros((batch, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)],
                                                axis=1)  # (B, m)

    design_k = np.repeat(np.tri(m)[None], batch, axis=0)
    design_k[:, :, 0] = velocity * dt
    design_k[:, 1:, 1:] *= (velocity * dt**2)[:, 1:, None]
    penalty = params.curvature_rate_penalty * np.eye(m)
    penalty[0, 0] = params.initial_curvature_penalty
    design_k_t = design_k.transpose(0, 2, 1)
    solution_k = _solve_batched(design_k_t @ design_k + penalty[None], design_k_t @ dheading[..., None])[..., 0]
    curvature = solution_k[:, :1] + np.concatenate(
        [np.zeros((batch, 1)), np.cumsum(solution_k[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


def literal_propagate(state: dict[str, np.ndarray], accel_cmd: np.ndarray, steering_rate_cmd: np.ndarray,
               params: LQRParams) -> dict[str, np.ndarray]:
    """One forward-Euler step of BatchKinematicBicycleModel.propagate_state (first-order command lags)."""
    dt = params.discretization_time
    accel = state["ax"]
    steering = state["steering"]
    ideal_steering = dt * steering_rate_cmd + steering
    new_accel = dt / (dt + params.accel_time_constant) * (accel_cmd - accel) + accel
    new_steering = dt / (dt + params.steering_angle_time_constant) * (ideal_steering - steering) + steering
    steering_rate = (new_steering - steering) / dt
    vx = state["vx"]
    out = {
        "x": state["x"] + vx * np.cos(state["heading"]) * dt,
        "y": state["y"] + vx * np.sin(state["heading"]) * dt,
        # The heading rate uses the steering angle before this step's update, as the reference code does.
        "heading": state["heading"] + vx * np.tan(steering) / params.wheel_base * dt,
        "vx": vx + new_accel * dt,
        "vy": np.zeros_like(vx),
        "ax": new_accel,
        "ay": np.zeros_like(vx),
        "steering": np.clip(steering + steering_rate * dt, -params.max_steering_angle, params.max_steering_angle),
    }
    return out


def matrix_simulation(reference: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                      params: LQRParams | None = None) -> EgoStates:
    """PDMSimulator step by step: `design_matrix_profiles`, then per step `matrix_lqr_commands` and the bicycle
    model's forward-Euler update, the state kept as named arrays (the reference `simulate_lqr_reference` is tested
    against)."""
    params = params or LQRParams()
    reference = np.asarray(reference, dtype=np.float64)
    batch, steps, _ = reference.shape
    velocity_profile, curvature_profile = design_matrix_profiles(reference, params)
    ego_velocity = np.asarray(ego_velocity, dtype=np.float64)
    ego_acceleration = np.asarray(ego_acceleration, dtype=np.float64)
    state = {
        "x": np.zeros(batch), "y": np.zeros(batch), "heading": np.zeros(batch),
        "vx": np.full(batch, ego_velocity[0]), "vy": np.full(batch, ego_velocity[1]),
        "ax": np.full(batch, ego_acceleration[0]), "ay": np.full(batch, ego_acceleration[1]),
        "steering": np.zeros(batch),
    }
    history = [state]
    for index in range(steps - 1):
        accel_cmd, steering_rate_cmd = matrix_lqr_commands(state, reference, index, velocity_profile,
                                                           curvature_profile, params)
        state = literal_propagate(state, accel_cmd, steering_rate_cmd, params)
        history.append(state)
    poses = np.stack([np.stack([s["x"], s["y"], s["heading"]], axis=-1) for s in history], axis=1)
    velocity = np.stack([np.stack([s["vx"], s["vy"]], axis=-1) for s in history], axis=1)
    acceleration = np.stack([np.stack([s["ax"], s["ay"]], axis=-1) for s in history], axis=1)
    steering = np.stack([s["steering"] for s in history], axis=1)
    dt = params.discretization_time
    return EgoStates(poses, velocity, acceleration, steering, sample_times((steps - 1) * dt, dt), STATE_MODE_LQR)
