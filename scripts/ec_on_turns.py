"""What extended comfort (NAVSIM v2.2's EC) says about the logged human on the demo split, and why.

Usage: .venv/bin/python scripts/ec_on_turns.py
Every scene of the default demo split (every frame a scene) with a frame 0.5 s before it: the human's logged future
now against the human's logged future then (the same physical drive, seen 0.5 s apart), simulated as NAVSIM does.
Prints how many pairs get EC = 0, which of the four RMS bounds they break, how many of them are turns (logged
lateral acceleration >= 1 m/s^2 at t = 0), and how many would pass if the first simulated state's lateral
acceleration were 0 like every later one (NAVSIM's bicycle states carry the logged value only at t = 0).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.data.openscene import NavsimDataset  # noqa: E402
from goalflow_core.data.scene_filter import SceneFilter  # noqa: E402
from goalflow_core.data.types import Scene  # noqa: E402
from goalflow_core.metrics.pdm import MetricsConfig  # noqa: E402
from goalflow_core.metrics.previous_frame import previous_frame_of, previous_plan_rows  # noqa: E402
from goalflow_core.metrics.states import compute_states  # noqa: E402
from goalflow_core.metrics.v2.extended_comfort import extended_comfort, extended_comfort_rms  # noqa: E402
from goalflow_core.world.demo import DEMO_SPLIT, ensure_default_demo_data  # noqa: E402

FEATURES = (("acceleration", 0.7), ("jerk", 0.5), ("yaw rate", 0.1), ("yaw acceleration", 0.1))
TURN_LATERAL_M_S2 = 1.0
CONFIG = MetricsConfig(version="v2.2", human_filter="off")


def human(scene: Scene) -> dict[str, np.ndarray]:
    return {"output": scene.future_trajectory(8).astype(np.float32).astype(np.float64)}


def pair(dataset: NavsimDataset, token: str) -> tuple[float, float, float, np.ndarray]:
    """(|logged lateral acceleration| at t = 0, EC, EC with that first value zeroed, the four RMS values)."""
    scene = dataset.load_scene(token)
    previous = previous_plan_rows(previous_frame_of(dataset, scene, human), CONFIG, {"output": 0}, 1)
    ego = scene.current_frame.ego
    states = compute_states(human(scene)["output"][None], ego.velocity_ego, ego.acceleration_ego, CONFIG.state_mode)
    before = (previous.headings, previous.acceleration, previous.interval_s, 0.1)
    rms = extended_comfort_rms(states.poses[..., 2], states.acceleration, *before)[0]
    ec = extended_comfort(states.poses[..., 2], states.acceleration, *before)[0]
    zeroed = states.acceleration.copy()
    zeroed[:, 0, 1] = 0.0
    ec_zeroed = extended_comfort(states.poses[..., 2], zeroed, *before)[0]
    return abs(float(ego.acceleration_ego[1])), float(ec), float(ec_zeroed), rms


def main() -> None:
    root = ensure_default_demo_data()
    dataset = NavsimDataset(root, DEMO_SPLIT, root / "maps", SceneFilter(frame_interval=1))
    rows = [pair(dataset, t) for t in dataset.tokens() if dataset.previous_token(t) is not None]
    failing = [r for r in rows if r[1] == 0.0]
    print(f"{len(rows)} adjacent pairs; the human's EC = 0 in {len(failing)}")
    for k, (name, bound) in enumerate(FEATURES):
        print(f"  {name} RMS over {bound}: {sum(r[3][k] > bound for r in failing)} of them")
    jerk_only = [r for r in failing if r[3][1] > 0.5 and all(r[3][k] <= b for k, (_, b) in enumerate(FEATURES)
                                                               if k != 1)]
    print(f"  jerk alone: {len(jerk_only)}; of those, passing with the first lateral acceleration zeroed: "
          f"{sum(r[2] == 1.0 for r in jerk_only)}")
    turns = [r for r in rows if r[0] >= TURN_LATERAL_M_S2]
    print(f"turns (|a_lat(0)| >= {TURN_LATERAL_M_S2} m/s^2): {len(turns)} pairs, EC = 0 in "
          f"{sum(r[1] == 0.0 for r in turns)}; not turns: {len(rows) - len(turns)} pairs, EC = 0 in "
          f"{sum(r[1] == 0.0 for r in rows if r[0] < TURN_LATERAL_M_S2)}")
    print(f"with the first lateral acceleration zeroed: EC = 0 in {sum(r[2] == 0.0 for r in rows)}")


if __name__ == "__main__":
    main()
