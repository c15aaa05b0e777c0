"""Ego states at 10 Hz for scoring: interpolated poses, or NAVSIM's LQR tracker + kinematic bicycle. No I/O.

Frames: everything is in the current ego frame (rear axle at the origin, x forward, y left); the current pose is
(0, 0, 0). Trajectories are (M, N, 3) rear-axle poses (x, y, heading) at `interval_s` (0.5 s) after now.

Two state modes (every score reports which one produced its states):
- "interpolated": the current pose is prepended, headings are unwrapped, and x, y, heading are interpolated
  linearly at 0.1 s (NAVSIM's `InterpolatedTrajectory` sampling, without simulation). State 0 carries the logged
  velocity / acceleration; later states get the longitudinal speed and acceleration by central differences
  along the heading, lateral velocity and acceleration 0 (as NAVSIM's bicycle states have).
- "lqr_bicycle": the 41 interpolated poses are the reference of NAVSIM's `BatchLQRTracker`, whose commands drive
  `BatchKinematicBicycleModel` (rear-axle reference) from the logged ego state, as `PDMSimulator` does.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from goalflow_core.geometry import EGO_REAR_AXLE_TO_CENTER, EGO_WHEEL_BASE, ego_corners, wrap_angle
from goalflow_core.metrics.rowwise import rowwise_matvec

STATE_MODE_INTERPOLATED = "interpolated"
STATE_MODE_LQR = "lqr_bicycle"
STATE_MODES: tuple[str, ...] = (STATE_MODE_INTERPOLATED, STATE_MODE_LQR)
SAMPLE_INTERVAL_S = 0.1
HORIZON_S = 4.0
TRAJECTORY_INTERVAL_S = 0.5


@dataclass(frozen=True)
class EgoStates:
    """Ego states of M candidates at T = 41 times 0, 0.1, ..., 4.0 s, in the current ego frame.

    Attributes:
        poses: (M, T, 3) float64 rear-axle (x, y, heading); heading continuous (unwrapped) along T.
        velocity: (M, T, 2) float64 (longitudinal, lateral) m/s in each state's body frame.
        acceleration: (M, T, 2) float64 (longitudinal, lateral) m/s^2 in each state's body frame.
        steering_angle: (M, T) float64 rad (0 for interpolated states).
        times_s: (T,) float64 seconds after now.
        state_mode: "interpolated" | "lqr_bicycle".
    """

    poses: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    steering_angle: np.ndarray
    times_s: np.ndarray
    state_mode: str

    @property
    def num_samples(self) -> int:
        return int(self.poses.shape[0])

    @property
    def speed(self) -> np.ndarray:
        """(M, T) |v| m/s (NAVSIM: hypot(vx, vy))."""
        return np.hypot(self.velocity[..., 0], self.velocity[..., 1])

    def corners(self) -> np.ndarray:
        """(M, T, 4, 2) ego footprint corners FL, RL, RR, FR (PDM's ego polygon)."""
        return ego_corners(self.poses)

    def centers(self) -> np.ndarray:
        """(M, T, 2) ego box centres (rear axle + 1.461 m along the heading)."""
        h = self.poses[..., 2]
        return np.stack([self.poses[..., 0] + EGO_REAR_AXLE_TO_CENTER * np.cos(h),
                         self.poses[..., 1] + EGO_REAR_AXLE_TO_CENTER * np.sin(h)], axis=-1)


def sample_times(horizon_s: float = HORIZON_S, dt: float = SAMPLE_INTERVAL_S) -> np.ndarray:
    """(T,) times 0, dt, ..., horizon_s."""
    return np.arange(int(round(horizon_s / dt)) + 1, dtype=np.float64) * dt


def interpolate_poses(trajectories: np.ndarray, interval_s: float = TRAJECTORY_INTERVAL_S,
                      horizon_s: float = HORIZON_S, dt: float = SAMPLE_INTERVAL_S) -> np.ndarray:
    """Poses (M, N, 3) at interval_s, 2*interval_s, ... -> (M, T, 3) at 0, dt, ..., horizon_s with (0,0,0) first.

    Headings are unwrapped along the knots before linear interpolation; times past the last pose are clipped to
    it (NAVSIM clips the sampling times to the trajectory's end).
    """
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim == 2:
        traj = traj[None]
    if traj.ndim != 3 or traj.shape[-1] != 3 or traj.shape[1] < 1:
        raise ValueError(f"trajectories must be (M, N, 3), got {np.asarray(trajectories).shape}")
    knots = np.concatenate([np.zeros((traj.shape[0], 1, 3)), traj], axis=1)  # (M, N+1, 3)
    knots[..., 2] = np.unwrap(knots[..., 2], axis=-1)
    times = sample_times(horizon_s, dt)
    position = np.clip(times / interval_s, 0.0, traj.shape[1])
    lower = np.minimum(np.floor(position + 1e-9).astype(np.int64), traj.shape[1] - 1)
    frac = (position - lower)[None, :, None]
    return knots[:, lower] * (1.0 - frac) + knots[:, lower + 1] * frac


def interpolated_states(trajectories: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                        interval_s: float = TRAJECTORY_INTERVAL_S, horizon_s: float = HORIZON_S,
                        dt: float = SAMPLE_INTERVAL_S) -> EgoStates:
    """Unsimulated states ("interpolated"): interpolated poses, finite-difference speed and acceleration."""
    poses = interpolate_poses(trajectories, interval_s, horizon_s, dt)
    velocity_xy = np.gradient(poses[..., :2], dt, axis=1)  # (M, T, 2) in the current frame
    heading = poses[..., 2]
    lon_speed = velocity_xy[..., 0] * np.cos(heading) + velocity_xy[..., 1] * np.sin(heading)
    lon_speed[:, 0] = np.asarray(ego_velocity, dtype=np.float64)[..., 0]
    lon_acc = np.gradient(lon_speed, dt, axis=1)
    velocity = np.zeros(poses.shape[:2] + (2,))
    acceleration = np.zeros_like(velocity)
    velocity[..., 0] = lon_speed
    acceleration[..., 0] = lon_acc
    velocity[:, 0] = np.asarray(ego_velocity, dtype=np.float64)[..., :2]
    acceleration[:, 0] = np.asarray(ego_acceleration, dtype=np.float64)[..., :2]
    return EgoStates(poses, velocity, acceleration, np.zeros(poses.shape[:2]), sample_times(horizon_s, dt),
                     STATE_MODE_INTERPOLATED)


@dataclass(frozen=True)
class LQRParams:
    """NAVSIM's BatchLQRTracker + BatchKinematicBicycleModel parameters (batch_lqr.py, batch_kinematic_bicycle.py)."""

    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    discretization_time: float = 0.1
    tracking_horizon: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_proportional_gain: float = 0.5
    stopping_velocity: float = 0.2
    wheel_base: float = EGO_WHEEL_BASE
    max_steering_angle: float = np.pi / 3
    accel_time_constant: float = 0.2
    steering_angle_time_constant: float = 0.05


def _velocity_design_scale(m: int, dt: float) -> np.ndarray:
    """(m,) the velocity fit's design coefficients: dt for v0, dt^2 for each acceleration."""
    scale = np.full(m, dt**2)
    scale[0] = dt
    return scale


@functools.lru_cache(maxsize=8)
def _velocity_normal_matrix(m: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """(m, m) D^T D + penalty R^T R of the velocity fit (D: the design of `fit_velocity_curvature_profiles`)."""
    scale = _velocity_design_scale(m, dt)
    index = np.arange(m)
    rows_using_both = m - np.maximum(index[:, None], index[None, :])  # steps i >= max(j, l) use both columns
    # NAVSIM's _make_banded_difference_matrix assigns [:, 1:] = I and then [:, :-1] = -I, so the second write
    # erases all but the last +1: the "jerk" penalty acts on the accelerations themselves (nuPlan's original is a
    # true difference matrix). Reproduced on purpose: it changes the fitted profiles by up to ~0.5 m/s.
    banded = np.zeros((m - 2, m - 1))
    banded[:, 1:] = np.eye(m - 2)
    banded[:, :-1] = -np.eye(m - 2)
    reg = np.concatenate([np.zeros((m - 2, 1)), banded], axis=1)  # (m-2, m)
    normal = scale[:, None] * scale[None, :] * rows_using_both + jerk_penalty * (reg.T @ reg)
    normal.setflags(write=False)
    return normal


def _solve_symmetric_tridiagonal(diagonal: np.ndarray, off_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x (B, m) with T x = rhs per row, T symmetric positive definite tridiagonal: diagonal (B, m), off-diagonal
    (B, m-1) (T[j, j+1] = T[j+1, j]). Thomas' elimination; no pivoting is needed for a positive definite T."""
    batch, m = diagonal.shape
    c_prime = np.empty((batch, m - 1))
    d_prime = np.empty((batch, m))
    denominator = diagonal[:, 0].copy()
    d_prime[:, 0] = rhs[:, 0] / denominator
    for j in range(1, m):
        c_prime[:, j - 1] = off_diagonal[:, j - 1] / denominator
        denominator = diagonal[:, j] - off_diagonal[:, j - 1] * c_prime[:, j - 1]
        d_prime[:, j] = (rhs[:, j] - off_diagonal[:, j - 1] * d_prime[:, j - 1]) / denominator
    x = np.empty((batch, m))
    x[:, -1] = d_prime[:, -1]
    for j in range(m - 2, -1, -1):
        x[:, j] = d_prime[:, j] - c_prime[:, j] * x[:, j + 1]
    return x


@functools.lru_cache(maxsize=8)
def _velocity_fit_inverse(m: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """The inverse of `_velocity_normal_matrix` (symmetric positive definite, condition ~1e5 at NAVSIM's values)."""
    inverse = np.linalg.inv(_velocity_normal_matrix(m, dt, jerk_penalty))
    inverse.setflags(write=False)
    return inverse


def fit_velocity_curvature_profiles(poses: np.ndarray, params: LQRParams) -> tuple[np.ndarray, np.ndarray]:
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
    # The design row pair of step i is (cos h_i, sin h_i) x (dt, dt^2, ..., dt^2, 0, ...) (v0 and the accelerations
    # up to i). As cos^2 + sin^2 = 1, its normal matrix does not depend on the poses: one solve serves the batch.
    # The right-hand side is each coefficient times the suffix sum of the displacements along the headings.
    along = xy[..., 0] * np.cos(headings) + xy[..., 1] * np.sin(headings)  # (B, m)
    suffix = np.cumsum(along[:, ::-1], axis=1)[:, ::-1]
    rhs = suffix * _velocity_design_scale(m, dt)[None]
    # Applied row by row, not as a batched LAPACK solve: a plan's profile must not depend on its batch.
    solution = rowwise_matvec(_velocity_fit_inverse(m, dt, params.jerk_penalty), rhs)
    velocity = solution[:, :1] + np.concatenate([np.zeros((batch, 1)), np.cumsum(solution[:, 1:] * dt, axis=1)],
                                                axis=1)  # (B, m)

    # The curvature design is K[i, j] = v_i c_j for j <= i (c = the velocity fit's coefficients), i.e.
    # K = diag(v) U^T diag(c) with U the upper-triangular ones, so K^T K = C U diag(v^2) U^T C and, with s =
    # C^-1 U^-T y, the normal equations (K^T K + P) s = K^T dh become the tridiagonal system
    # (diag(v^2) + U^-1 C^-1 P C^-1 U^-T) y = v * dh: solved per batch row in O(m) (`_solve_symmetric_tridiagonal`).
    scale = _velocity_design_scale(m, dt)
    penalty = np.full(m, params.curvature_rate_penalty)
    penalty[0] = params.initial_curvature_penalty
    q = penalty / scale**2  # C^-1 P C^-1
    q_next = np.append(q[1:], 0.0)
    diagonal = velocity**2 + (q + q_next)[None]
    off_diagonal = np.broadcast_to(-q[1:], (batch, m - 1))
    y = _solve_symmetric_tridiagonal(diagonal, off_diagonal, velocity * dheading)
    solution_k = np.diff(y, axis=1, prepend=0.0) / scale[None]
    curvature = solution_k[:, :1] + np.concatenate(
        [np.zeros((batch, 1)), np.cumsum(solution_k[:, 1:] * dt, axis=1)], axis=1)
    return velocity, curvature


class _CurvatureSums(NamedTuple):
    """Sums over the tracker's horizon window (k = 0 .. H-1) of the curvature profile, per start index: (B, S) each.

    kappa_k = profile[min(index + k, end)] (the window repeats the last value past the end); C_k = sum_{j<k} kappa_j,
    D_k = sum_{j<k} j kappa_j. Fields: k0 = sum kappa, k1 = sum k kappa, c = sum C, d = sum D, kc = sum k C,
    kd = sum k D.
    """

    k0: np.ndarray
    k1: np.ndarray
    c: np.ndarray
    d: np.ndarray
    kc: np.ndarray
    kd: np.ndarray


def _curvature_sums(curvature_profile: np.ndarray, horizon: int) -> _CurvatureSums:
    """The window sums of `_CurvatureSums`, accumulated k by k with elementwise operations (no `sum`/`cumsum`
    reductions, whose order numpy picks from the array shape: a plan's sums must not depend on its batch)."""
    num_profile = curvature_profile.shape[1]
    shape = curvature_profile.shape
    k0, k1, c_sum, d_sum, kc, kd = (np.zeros(shape) for _ in range(6))
    c_k, d_k = np.zeros(shape), np.zeros(shape)  # C_k, D_k: sums over j < k
    for k in range(horizon):
        kappa = curvature_profile[:, np.minimum(np.arange(num_profile) + k, num_profile - 1)]  # (B, S)
        c_sum += c_k
        d_sum += d_k
        kc += k * c_k
        kd += k * d_k
        k0 += kappa
        k1 += k * kappa
        c_k = c_k + kappa
        d_k = d_k + k * kappa
    return _CurvatureSums(k0, k1, c_sum, d_sum, kc, kd)


def simulate_lqr_reference(reference: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                          params: LQRParams | None = None) -> EgoStates:
    """NAVSIM's PDMSimulator: the LQR tracker + kinematic bicycle following references (B, T, 3) at the tracker's
    step, from the logged ego at the origin (velocity and acceleration from the log, steering 0).

    Every reference row is used as given, row 0 included (PDM-Closed's starts at the ego's projection on its path).
    Headings in the output are kept continuous (NAVSIM wraps them; every consumer here is wrap-invariant).

    Per step, BatchLQRTracker.track_trajectory gives the commands and BatchKinematicBicycleModel.propagate_state
    (forward Euler, first-order command lags) the next state. Everything that does not depend on the state is
    tabulated per step first, so the loop is a few dozen (B,) operations (tests/metrics/literal_lqr.py holds the
    step-by-step matrix form it is tested against).
    """
    params = params or LQRParams()
    reference = np.asarray(reference, dtype=np.float64)
    batch, steps, _ = reference.shape
    dt, horizon, wheel_base = params.discretization_time, params.tracking_horizon, params.wheel_base
    velocity_profile, curvature_profile = fit_velocity_curvature_profiles(reference, params)
    num_profile = velocity_profile.shape[1]
    curvature = _curvature_sums(curvature_profile, horizon)

    # Per-step tables, one contiguous (B,) row per step.
    def rows(values: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(values.T)

    ref_x, ref_y, ref_heading = (rows(reference[:, : steps - 1, c]) for c in range(3))
    ref_sin, ref_cos = np.sin(ref_heading), np.cos(ref_heading)
    v_ref = rows(velocity_profile[:, np.minimum(np.arange(steps - 1) + horizon, num_profile - 1)])
    kappa0, kappa1, kappa_c, kappa_kd = rows(curvature.k0), rows(curvature.k1), rows(curvature.c), rows(curvature.kd)
    kappa_dk = rows(curvature.d + curvature.kc)

    # Longitudinal LQR on the velocity 1 s ahead: a = -gain (v0 - v_ref), or the stopping controller.
    b_lon = horizon * dt
    lon_gain = b_lon * params.q_longitudinal / (b_lon * params.q_longitudinal * b_lon + params.r_longitudinal)
    # Lateral: the error dynamics rolled over the horizon at v_k = v0 + accel dt k. Each step matrix is
    # [[1, v_k dt, 0], [0, 1, v_k dt / L], [0, 0, 1]], the input (0, 0, dt) and the affine term
    # (0, -v_k kappa_k dt, 0), so the rolled-out A, B and affine term are polynomials in (v0, accel dt) whose
    # coefficients are sums over k: constants here, curvature sums per step.
    k = np.arange(horizon, dtype=np.float64)
    t_k = k * (k - 1) / 2  # sum_{j<k} j
    q_k = (k - 1) * k * (2 * k - 1) / 6  # sum_{j<k} j^2
    s1, s2 = k.sum(), (k * k).sum()
    sum_t, sum_kt, sum_q, sum_kq = t_k.sum(), (k * t_k).sum(), q_k.sum(), (k * q_k).sum()
    q_lat, q_head, q_steer = params.q_lateral
    b_steering = horizon * dt
    accel_lag = dt / (dt + params.accel_time_constant)
    steering_lag = dt / (dt + params.steering_angle_time_constant)

    # (2,) for every row, or (B, 2): rows simulated from different frames' logged states in one batch
    ego_velocity = np.broadcast_to(np.asarray(ego_velocity, dtype=np.float64)[..., :2], (batch, 2))
    ego_acceleration = np.broadcast_to(np.asarray(ego_acceleration, dtype=np.float64)[..., :2], (batch, 2))
    x, y, heading = np.zeros(batch), np.zeros(batch), np.zeros(batch)
    vx, ax, steering = ego_velocity[:, 0].copy(), ego_acceleration[:, 0].copy(), np.zeros(batch)
    history = np.empty((6, steps, batch))
    history[:, 0] = x, y, heading, vx, ax, steering
    for i in range(steps - 1):
        # Tracker: errors against the reference pose of this step.
        lateral_error = (y - ref_y[i]) * ref_cos[i] - (x - ref_x[i]) * ref_sin[i]
        heading_error = wrap_angle(heading - ref_heading[i])
        velocity_error = vx - v_ref[i]
        stop = (v_ref[i] <= params.stopping_velocity) & (vx <= params.stopping_velocity)
        accel_cmd = np.where(stop, -params.stopping_proportional_gain * velocity_error, -lon_gain * velocity_error)
        a_dt = accel_cmd * dt
        v0_sq, v0_a, a_sq = vx * vx, vx * a_dt, a_dt * a_dt
        travel = dt * (horizon * vx + a_dt * s1)  # A[0, 1]
        lateral_from_steering = dt**2 / wheel_base * (v0_sq * s1 + v0_a * (sum_t + s2) + a_sq * sum_kt)  # A[0, 2]
        heading_from_steering = travel / wheel_base  # A[1, 2]
        affine_heading = -dt * (vx * kappa0[i] + a_dt * kappa1[i])
        affine_lateral = -dt**2 * (v0_sq * kappa_c[i] + v0_a * kappa_dk[i] + a_sq * kappa_kd[i])
        b_lateral = dt**3 / wheel_base * (v0_sq * sum_t + v0_a * (sum_q + sum_kt) + a_sq * sum_kq)
        b_heading = dt**2 / wheel_base * (vx * s1 + a_dt * s2)
        error_lateral = lateral_error + travel * heading_error + lateral_from_steering * steering + affine_lateral
        # The tracker normalises the heading and steering error angles; the steering angle is clipped to +-pi/3,
        # so only the heading term can need it.
        error_heading = wrap_angle(heading_error + heading_from_steering * steering + affine_heading)
        weighted_error = (q_lat * b_lateral * error_lateral + q_head * b_heading * error_heading
                          + q_steer * b_steering * steering)
        weighted_gain = q_lat * b_lateral * b_lateral + q_head * b_heading * b_heading + q_steer * b_steering**2
        steering_rate_cmd = np.where(stop, 0.0, -weighted_error / (weighted_gain + params.r_lateral))

        # Bicycle model. The heading rate uses the steering angle before this step's update, as the reference does.
        new_accel = accel_lag * (accel_cmd - ax) + ax
        new_steering = steering_lag * (dt * steering_rate_cmd) + steering
        steering_rate = (new_steering - steering) / dt
        x = x + vx * np.cos(heading) * dt
        y = y + vx * np.sin(heading) * dt
        heading = heading + vx * np.tan(steering) / wheel_base * dt
        vx = vx + new_accel * dt
        ax = new_accel
        steering = np.clip(steering + steering_rate * dt, -params.max_steering_angle, params.max_steering_angle)
        history[:, i + 1] = x, y, heading, vx, ax, steering
    history = history.transpose(0, 2, 1)  # (6, B, T)
    lateral = np.zeros((batch, steps))  # the bicycle model has no lateral velocity or acceleration after t = 0
    lateral_velocity, lateral_acceleration = lateral.copy(), lateral.copy()
    lateral_velocity[:, 0], lateral_acceleration[:, 0] = ego_velocity[:, 1], ego_acceleration[:, 1]
    return EgoStates(np.stack(history[:3], axis=-1), np.stack([history[3], lateral_velocity], axis=-1),
                     np.stack([history[4], lateral_acceleration], axis=-1), np.ascontiguousarray(history[5]),
                     sample_times((steps - 1) * dt, dt), STATE_MODE_LQR)


def simulate_lqr_bicycle(trajectories: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                         params: LQRParams | None = None, interval_s: float = TRAJECTORY_INTERVAL_S,
                         horizon_s: float = HORIZON_S) -> EgoStates:
    """States ("lqr_bicycle") of a model trajectory as pdm_score makes them: the poses (M, N, 3) at `interval_s`
    interpolated at the tracker's step with the current pose first, then `simulate_lqr_reference`."""
    params = params or LQRParams()
    reference = interpolate_poses(trajectories, interval_s, horizon_s, params.discretization_time)  # (B, T, 3)
    return simulate_lqr_reference(reference, ego_velocity, ego_acceleration, params)


def compute_states(trajectories: np.ndarray, ego_velocity: np.ndarray, ego_acceleration: np.ndarray,
                   state_mode: str = STATE_MODE_INTERPOLATED) -> EgoStates:
    """The 41 scoring states of trajectories (M, 8, 3) in the chosen state mode, each row from the logged ego
    velocity and acceleration (2,) (ego frame), or from its own row of (M, 2) ones (every row is simulated alone:
    batching changes no bit)."""
    if state_mode == STATE_MODE_INTERPOLATED:
        return interpolated_states(trajectories, ego_velocity, ego_acceleration)
    if state_mode == STATE_MODE_LQR:
        return simulate_lqr_bicycle(trajectories, ego_velocity, ego_acceleration)
    raise ValueError(f"state_mode must be one of {STATE_MODES}, got {state_mode!r}")
