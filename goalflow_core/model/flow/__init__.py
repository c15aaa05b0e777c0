"""The rectified-flow planner split as `flow_matching` does.

- `normalization`: the trajectory representation H (12 poses -> 12 tokens x 30 dims) and its inverse;
- `schedule`: the shifted time grid tau_0..tau_S;
- `path`: source noise, x_t = t x_1 + (1 - t) x_0 and the training target v = x_1 - x_0;
- `solver`: Euler integration of any velocity callable (knows nothing about perception or goals);
- `denoiser`: the official velocity network.

Names: x_0 noise (t = 0), x_1 trajectory (t = 1), x_t, v_t.
"""
