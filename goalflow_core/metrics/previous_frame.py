"""Extended comfort's other side: the same planner's plan of the scene 0.5 s earlier in the same log.

NAVSIM v2.2 scores every frame of a log and then compares each token's simulated plan with its predecessor's
(scene_aggregator.py; the predecessor rule is `metrics.v2.previous_tokens`). A debugger shows one scene at a
time, so the predecessor (`OpenSceneDataset.previous_token`: the log's frame 0.5 s earlier, cut as a scene, even
where a strided filter did not make it one) is planned here on demand, by the same planner with the same
parameters (it is the same agent, one frame earlier), and its trajectories are simulated from that frame's own
logged ego state.

Pairing (`previous_plan_rows`): each named trajectory is compared with the previous frame's trajectory of the same
name ("output" with the previous output, "human" with the previous logged human, "shadow" with the previous
shadow, ...), a name the previous frame lacks with its output; every sample is compared with the previous
frame's output, the plan the car was executing. Pure apart from `previous_frame_of`, which loads and plans.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from goalflow_core.data.types import Scene
from goalflow_core.metrics.pdm import MetricsConfig, PreviousPlan
from goalflow_core.metrics.states import EgoStates, compute_states
from goalflow_core.metrics.v2.extended_comfort import observation_interval_s

OUTPUT = "output"  # the previous trajectory samples and unknown names are compared with

PlanFunction = Callable[[Scene], Mapping[str, np.ndarray]]  # scene -> named (8, 3) ego-frame trajectories


class ScenesByToken(Protocol):
    """What `previous_frame_of` needs of a dataset (OpenSceneDataset has it)."""

    def load_previous_scene(self, token: str, with_map: bool = True) -> Scene | None: ...


@dataclass(frozen=True)
class PreviousFrame:
    """The scene 0.5 s before the scored one, as the same planner planned it.

    Attributes:
        token: the previous scene's token.
        trajectories: name -> (8, 3) float poses (x, y, heading) at 0.5 .. 4.0 s in THAT frame's ego frame (rear
            axle, x forward, y left); EC compares derivatives and body-frame accelerations, so the frame does not
            matter.
        ego_velocity: (2,) m/s that frame's logged ego velocity, ego frame (the simulation's start state).
        ego_acceleration: (2,) m/s^2 that frame's logged ego acceleration, ego frame.
        interval_s: this frame's start minus the previous one's, seconds (0.5 in a 2 Hz log; NAVSIM's pairing
            needs <= 0.55).
    """

    token: str
    trajectories: Mapping[str, np.ndarray]
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    interval_s: float


def previous_poses(previous: PreviousFrame) -> np.ndarray:
    """(K, 8, 3) the previous frame's trajectories in `previous.trajectories` order (they include "output")."""
    if OUTPUT not in previous.trajectories:
        names = list(previous.trajectories)
        raise ValueError(f"the previous frame's trajectories must include {OUTPUT!r}, got {names}")
    return np.stack([np.asarray(poses, dtype=np.float64) for poses in previous.trajectories.values()])


def previous_plan_rows(previous: PreviousFrame, config: MetricsConfig, named: Mapping[str, int],
                       num_rows: int, states: EgoStates | None = None) -> PreviousPlan:
    """The previous plan of each of `num_rows` scored rows (samples first, then `named` name -> row), as one
    PreviousPlan with (num_rows, 41) headings and (num_rows, 41, 2) accelerations (pairing: module docstring).
    `states`: the previous trajectories' states (K rows, `previous_poses` order) when already simulated (in the
    scored rows' batch, `metrics.scoring`); else they are simulated here."""
    names = list(previous.trajectories)
    if states is None:
        states = compute_states(previous_poses(previous), np.asarray(previous.ego_velocity, dtype=np.float64),
                                np.asarray(previous.ego_acceleration, dtype=np.float64), config.state_mode)
    source = np.full(num_rows, names.index(OUTPUT), dtype=np.int64)
    for name, row in named.items():
        if name in previous.trajectories:
            source[row] = names.index(name)
    return PreviousPlan(np.asarray(states.poses[source, :, 2], dtype=np.float64),
                        np.asarray(states.acceleration[source], dtype=np.float64), float(previous.interval_s))


def previous_frame_from(scene: Scene, before: Scene, trajectories: Mapping[str, np.ndarray]) -> PreviousFrame:
    """`before`'s plan (`trajectories`, its ego frame) as `scene`'s previous frame (pure)."""
    ego = before.current_frame.ego
    interval = observation_interval_s(scene.current_frame.timestamp_us, before.current_frame.timestamp_us)
    return PreviousFrame(before.token, {name: np.asarray(poses, dtype=np.float64) for name, poses in
                                        trajectories.items()},
                         np.asarray(ego.velocity_ego, dtype=np.float64),
                         np.asarray(ego.acceleration_ego, dtype=np.float64), interval)


def previous_frame_of(scenes: ScenesByToken, scene: Scene, plan: PlanFunction) -> PreviousFrame | None:
    """Load and plan `scene`'s predecessor (None when the log has no frame 0.5 s earlier); `plan` must be the
    planner and parameters that planned `scene`, returning at least "output"."""
    before = scenes.load_previous_scene(scene.token)
    return None if before is None else previous_frame_from(scene, before, plan(before))
