"""NAVSIM v2.2's own code on random inputs, for test_v2_navsim_crosscheck.py. Not a test: run it with the python
of a venv holding NAVSIM at refs/tags/v2.2 and nuplan-devkit v1.2 (no torch needed):

    python tests/metrics/navsim_v22_side.py OUT.npz [PRE151_PDM_SCORE_PY]

It saves the inputs and NAVSIM's outputs of: the six comfort signals and `ego_is_comfortable` on padded (55 / 56)
state arrays; EC's features, RMS and verdict on 36-state overlaps; the HC history (InterpolatedTrajectory sampled
as the scorer does); the bicycle model's yaw rates; `PDMScorer._calculate_lane_keeping`,
`_calculate_driving_direction_compliance` and `_aggregate_pdm_scores`; `pdm_score_from_interpolated_trajectory`'s
human filter (the tag's, the pre-#151 one when its pdm_score.py is given, and off) followed by
`compute_final_scores`. The two modules on that path that import torch get stand-ins first.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from types import SimpleNamespace

import numpy as np


def _register_standins() -> None:
    """Torch-free stand-ins for the two importers of torch on the scoring path (never called here)."""

    def unused(*args: object, **kwargs: object) -> None:
        raise RuntimeError("stand-in")

    preprocessing = types.ModuleType("nuplan.planning.training.preprocessing.utils.agents_preprocessing")
    preprocessing.filter_agents = unused
    preprocessing.extract_and_pad_agent_states = unused
    agent = types.ModuleType("navsim.agents.abstract_agent")
    agent.AbstractAgent = type("AbstractAgent", (), {})
    sys.modules[preprocessing.__name__] = preprocessing
    sys.modules[agent.__name__] = agent


_register_standins()

import navsim.evaluate.pdm_score as tag_pdm_score  # noqa: E402
import pandas as pd  # noqa: E402
import shapely  # noqa: E402
from navsim.common.dataclasses import PDMResults, Trajectory  # noqa: E402
from navsim.common.enums import SceneFrameType  # noqa: E402
from navsim.planning.script.run_pdm_score_one_stage import compute_final_scores  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map import PDMDrivableMap  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.scoring import pdm_comfort_metrics as pcm  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.simulation import batch_kinematic_bicycle  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.utils import pdm_array_representation  # noqa: E402
from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import (  # noqa: E402
    BBCoordsIndex,
    EgoAreaIndex,
    StateIndex,
)
from nuplan.common.actor_state.ego_state import EgoState  # noqa: E402
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint  # noqa: E402
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters  # noqa: E402
from nuplan.common.maps.maps_datatypes import SemanticMapLayer  # noqa: E402
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory  # noqa: E402
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling  # noqa: E402

SI = StateIndex
RNG = np.random.default_rng(2025)
SAMPLING = TrajectorySampling(num_poses=40, interval_length=0.1)
T0_US = 1_620_000_000_000_000


def _random_states(m: int, n: int, scale: float) -> np.ndarray:
    states = np.zeros((m, n, SI.size()))
    t = np.arange(n) * 0.1
    for i in range(m):
        states[i, :, SI.HEADING] = (RNG.normal(0, 0.5) * t + np.cumsum(RNG.normal(0, 0.002 * scale, n))
                                    + RNG.uniform(-np.pi, np.pi))
        states[i, :, SI.ACCELERATION_X] = RNG.normal(0, 1.5) + scale * (np.sin(t * RNG.uniform(0.5, 3))
                                                                        + RNG.normal(0, 0.05, n))
        states[i, :, SI.ACCELERATION_Y] = scale * 0.5 * RNG.normal(0, 0.05, n)
        states[i, :, SI.ANGULAR_VELOCITY] = RNG.normal(0, 0.3 * scale, n)
        states[i, :, SI.ANGULAR_ACCELERATION] = RNG.normal(0, 0.5 * scale, n)
    return states


def comfort(out: dict[str, np.ndarray]) -> None:
    vp = get_pacifica_parameters()
    for n in (55, 56):
        states = np.concatenate([_random_states(100, n, 0.3), _random_states(100, n, 1.0)])
        times = np.arange(0, n).astype(np.float64) * 0.1
        out[f"hc{n}_states"] = states
        out[f"hc{n}_lon_acceleration"] = pcm._extract_ego_acceleration(states, "x", vp)
        out[f"hc{n}_lat_acceleration"] = pcm._extract_ego_acceleration(states, "y", vp)
        out[f"hc{n}_jerk"] = pcm._extract_ego_jerk(states, "magnitude", times, vp)
        out[f"hc{n}_lon_jerk"] = pcm._extract_ego_jerk(states, "x", times, vp)
        out[f"hc{n}_yaw_acceleration"] = pcm._extract_ego_yaw_rate(states, times, deriv_order=2, poly_order=3)
        out[f"hc{n}_yaw_rate"] = pcm._extract_ego_yaw_rate(states, times)
        out[f"hc{n}_comfortable"] = pcm.ego_is_comfortable(states, times)

    current = _random_states(200, 41, 1.0)
    previous = current.copy()
    previous[:, 5:] = current[:, :-5]
    previous[:, 5:, SI.ACCELERATION_X] += RNG.normal(0, 0.5, (200, 1)) + RNG.normal(0, 0.02, (200, 36))
    previous[:, 5:, SI.HEADING] += (np.cumsum(RNG.normal(0, 0.0005, (200, 36)), axis=1)
                                    + RNG.normal(0, 0.01, (200, 1)) * np.arange(36) * 0.1)
    offset = round(0.500012 / 0.1)
    now, before = current[:, :-offset], previous[:, offset:]
    times = np.arange(now.shape[1]) * 0.1
    features_now, features_before = pcm.extract_features(now, times), pcm.extract_features(before, times)
    out["ec_current"], out["ec_previous"] = current, previous
    for name, values in features_now.items():
        out[f"ec_feature_{name}"] = values
    out["ec_rms"] = np.stack([pcm.calculate_rms(features_now[k] - features_before[k])
                              for k in ("acceleration", "jerk", "yaw_rate", "yaw_accel")], -1)
    out["ec_ok"] = np.array([pcm.ego_is_two_frame_extended_comfort(now[i:i + 1], before[i:i + 1], times)[0]
                             for i in range(len(now))])


def history(out: dict[str, np.ndarray]) -> None:
    vp = get_pacifica_parameters()
    frames, headings, accelerations, lengths, arrays = [], [], [], [], []
    for trial in range(50):
        frames_us = T0_US + trial * 10_000_000 + np.array([0, 500_000, 1_000_000, 1_500_000])
        frames_us = frames_us + RNG.integers(-3000, 3000, 4)
        heading = RNG.uniform(-np.pi, np.pi) + np.cumsum(RNG.normal(0, 0.3, 4))
        acceleration = RNG.normal(0, 1.5, (4, 2))
        egos = [EgoState.build_from_rear_axle(StateSE2(RNG.normal(), RNG.normal(), h), StateVector2D(5.0, 0.0),
                                              StateVector2D(*a), tire_steering_angle=0.0, time_point=TimePoint(int(us)),
                                              vehicle_parameters=vp)
                for us, h, a in zip(frames_us, heading, acceleration, strict=True)]
        trajectory = InterpolatedTrajectory(egos)
        start_us, end_us = trajectory.start_time.time_us, trajectory.end_time.time_us
        times = np.clip(np.arange(start_us, end_us, int(0.1 * 1e6), dtype=np.int64), start_us, end_us)[:-1]
        sampled = trajectory.get_state_at_times([TimePoint(int(us)) for us in times])
        frames.append(frames_us)
        headings.append(heading)
        accelerations.append(acceleration)
        lengths.append(len(times))
        arrays.append(pdm_array_representation.ego_states_to_state_array(sampled))
    out.update(history_frames_us=np.stack(frames), history_headings=np.stack(headings),
               history_accelerations=np.stack(accelerations), history_lengths=np.array(lengths),
               history_arrays=np.concatenate(arrays))

    model = batch_kinematic_bicycle.BatchKinematicBicycleModel()
    states = np.zeros((20, 41, SI.size()))
    states[:, 0, SI.VELOCITY_X] = RNG.uniform(0, 12, 20)
    states[:, 0, SI.ACCELERATION_X] = RNG.normal(0, 1, 20)
    for i in range(1, 41):
        command = np.stack([RNG.normal(0, 1.5, 20), RNG.normal(0, 0.3, 20)], axis=-1)
        states[:, i] = model.propagate_state(states[:, i - 1], command, TimePoint(100_000))
    out["bicycle_states"] = states


def lane(out: dict[str, np.ndarray]) -> None:
    m = 300
    intersections = [shapely.box(20, -10, 30, 10), shapely.box(30, -10, 40, 10), shapely.box(60, -3, 65, 3)]
    drivable = PDMDrivableMap(["i0", "i1", "i2", "l0"], [SemanticMapLayer.INTERSECTION] * 3 + [SemanticMapLayer.LANE],
                              np.array([*intersections, shapely.box(-50, -1.75, 200, 1.75)], dtype=object))
    centres = np.zeros((m, 41, 2))
    for i in range(m):
        centres[i, :, 0] = RNG.uniform(-5, 50) + np.arange(41) * RNG.uniform(0, 2.0) * RNG.choice([0.1, 1.0])
        lateral = RNG.choice([0.3, 0.5, 0.6, 1.5]) * (RNG.random(41) < RNG.uniform(0.3, 1.0))
        centres[i, :, 1] = np.where(RNG.random(41) < 0.5, lateral, -lateral)
    centres[0] = np.stack([np.full(41, 30.0), np.full(41, 0.7)], -1)  # on the edge i0 / i1 share: in neither
    centres[1] = np.stack([np.arange(41.0), np.full(41, 0.5)], -1)  # exactly at the deviation limit
    coords = np.zeros((m, 41, 5, 2))
    coords[:, :, BBCoordsIndex.CENTER] = centres
    oncoming = RNG.random((m, 41)) < 0.6
    scorer = PDMScorer(SAMPLING, PDMScorerConfig())
    scorer._num_proposals, scorer._ego_coords, scorer._drivable_area_map = m, coords, drivable
    scorer._centerline = SimpleNamespace(linestring=shapely.LineString([(-50, 0), (200, 0)]))
    scorer._weighted_metrics, scorer._multi_metrics = np.zeros((5, m)), np.zeros((4, m))
    scorer._ego_areas = np.zeros((m, 41, 3), dtype=bool)
    scorer._ego_areas[:, :, EgoAreaIndex.ONCOMING_TRAFFIC] = oncoming
    scorer._calculate_lane_keeping()
    scorer._calculate_driving_direction_compliance()
    out.update(lane_centres=centres, lane_oncoming=oncoming, lane_lk=scorer._weighted_metrics[2].copy(),
               lane_ddc=scorer._multi_metrics[3].copy(),
               lane_intersections=np.array([p.bounds for p in intersections]))


def aggregation(out: dict[str, np.ndarray]) -> None:
    n = 1000
    raw = RNG.choice([0.0, 3.0, 5.0, 4.99, 12.0, 30.0], (n, 2)) * RNG.choice([1.0, 0.7], (n, 2))
    multi = RNG.choice([0.0, 0.5, 1.0], (n, 4, 2), p=[0.15, 0.15, 0.7])
    weighted = RNG.choice([0.0, 1.0], (n, 5, 2))
    ep, score = np.zeros((n, 2)), np.zeros((n, 2))
    scorer = PDMScorer(SAMPLING, PDMScorerConfig())
    for i in range(n):
        scorer._multi_metrics, scorer._progress_raw = multi[i].copy(), raw[i].copy()
        scorer._weighted_metrics = weighted[i].copy()
        score[i] = scorer._aggregate_pdm_scores()
        ep[i] = scorer._weighted_metrics[0]
    out.update(agg_raw=raw, agg_multi=multi, agg_weighted=weighted, agg_ep=ep, agg_score=score)


COLUMNS = ["no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
           "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
           "history_comfort"]
WEIGHTS = np.array([5.0, 5.0, 2.0, 2.0, 2.0])


def _result_frame(v: np.ndarray) -> pd.DataFrame:
    product = v[0] * v[1] * v[3] * v[2]
    weighted = np.array([v[4], v[5], v[6], v[7], 0.0])
    score = product * (weighted[:4] * WEIGHTS[:4]).sum() / WEIGHTS[:4].sum()
    return pd.DataFrame([PDMResults(*v, multiplicative_metrics_prod=product, weighted_metrics=weighted,
                                    weighted_metrics_array=WEIGHTS.copy(), pdm_score=score)])


class _StubScorer:
    """Returns the given rows: [PDM-Closed, agent] on the first call, [human] on the second."""

    def __init__(self, agent: np.ndarray, human: np.ndarray, enabled: bool) -> None:
        self.calls = [[_result_frame(np.ones(8)), _result_frame(agent)], [_result_frame(human)]]
        self._config = SimpleNamespace(human_penalty_filter=enabled)

    def score_proposals(self, *args: object, **kwargs: object) -> list[pd.DataFrame]:
        return self.calls.pop(0)


def human_filter(out: dict[str, np.ndarray], pre151_path: str | None) -> None:
    vp = get_pacifica_parameters()
    ego = EgoState.build_from_rear_axle(StateSE2(0, 0, 0), StateVector2D(5, 0), StateVector2D(0, 0), 0.0,
                                        TimePoint(T0_US), vp)
    poses = np.stack([np.arange(1, 9) * 2.5, np.zeros(8), np.zeros(8)], -1)
    pdm_closed = tag_pdm_score.transform_trajectory(Trajectory(poses), ego)
    simulator = SimpleNamespace(simulate_proposals=lambda states, ego_state: states)
    traffic = SimpleNamespace(simulate_environment=lambda states, cache: [None] * 41)
    n = 400

    def draw() -> np.ndarray:
        return np.array([RNG.choice([0.0, 0.5, 1.0], p=[0.2, 0.2, 0.6]), RNG.choice([0.0, 1.0], p=[0.3, 0.7]),
                         RNG.choice([0.0, 0.5, 1.0], p=[0.2, 0.2, 0.6]), RNG.choice([0.0, 1.0], p=[0.3, 0.7]),
                         RNG.choice([0.0, RNG.random(), 1.0]), RNG.choice([0.0, 1.0]), RNG.choice([0.0, 1.0]),
                         RNG.choice([0.0, 1.0])])

    agents, humans = np.stack([draw() for _ in range(n)]), np.stack([draw() for _ in range(n)])
    original = RNG.random(n) < 0.8
    ec = np.where(RNG.random(n) < 0.3, np.nan, RNG.choice([0.0, 1.0], n))
    variants = [("tag", tag_pdm_score, True), ("off", tag_pdm_score, False)]
    if pre151_path:
        spec = importlib.util.spec_from_file_location("pdm_score_pre151", pre151_path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        variants.append(("pre151", module, True))
    for name, module, enabled in variants:
        rows = []
        for i in range(n):
            cache = SimpleNamespace(
                ego_state=ego, trajectory=pdm_closed, observation=None, centerline=None, route_lane_ids=None,
                drivable_area_map=None, map_parameters=None, past_human_trajectory=None,
                human_trajectory=Trajectory(poses),
                scene_type=SceneFrameType.ORIGINAL if original[i] else SceneFrameType.SYNTHETIC)
            row, _ = module.pdm_score_from_interpolated_trajectory(
                cache, pdm_closed, SAMPLING, simulator, _StubScorer(agents[i], humans[i], enabled), traffic)
            rows.append(row)
        frame = pd.concat(rows, ignore_index=True)
        frame["two_frame_extended_comfort"] = ec
        final = compute_final_scores(frame)
        out[f"filter_{name}_columns"] = frame[[*COLUMNS, "pdm_score"]].to_numpy(dtype=float)
        out[f"filter_{name}_prod"] = frame["multiplicative_metrics_prod"].to_numpy(dtype=float)
        out[f"filter_{name}_weighted"] = np.stack(frame["weighted_metrics"].to_numpy())
        out[f"filter_{name}_score"] = final["score"].to_numpy(dtype=float)
    out.update(filter_agents=agents, filter_humans=humans, filter_original=original, filter_ec=ec)


def main() -> None:
    out: dict[str, np.ndarray] = {}
    comfort(out)
    history(out)
    lane(out)
    aggregation(out)
    human_filter(out, sys.argv[2] if len(sys.argv) > 2 else None)
    np.savez(sys.argv[1], **out)


if __name__ == "__main__":
    main()
