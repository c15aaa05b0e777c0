"""NAVSIM v2.2's own EPDMS for every scene of a split, one JSON per scene (cross-check harness, v2.2 half 1).

A developer tool: it runs in NAVSIM v2.2's virtual environment (scripts/navsim_v22_venv.sh), never in the
project's, and nothing in the package or the tests imports it. It calls NAVSIM v2.2's code and copies none of it:
the configs are composed by Hydra from NAVSIM's own yaml files (default_run_pdm_score.yaml: scorer pdm_scorer.yaml,
the simulator, proposal_sampling, the traffic_agents_policy nodes, the navtest scene filter's frame counts), then
SceneLoader, NavSimScenario, MetricCacheProcessor.compute_metric_cache (v2.2's PDM-Closed, observation, red-light
polygons, the human's past and future), evaluate.pdm_score.pdm_score with the v2.2 PDMScorer, the log-replay
traffic policy (or navsim_IDM with --reactive), and run_pdm_score_one_stage's infer_start_adjacent_mapping,
create_scene_aggregators (two-frame extended comfort) and compute_final_scores (the EPDMS). The trajectories
(human, constant_velocity, stop, lateral offsets of the human, an optional .npz) are defined by the v1.1 harness's
helpers (scripts/navsim_crosscheck.py, imported), and human / constant_velocity are checked against NAVSIM's own
HumanAgent / ConstantVelocityAgent on every scene.

How to run (the v2.2 venv: scripts/navsim_v22_venv.sh; the rules: /work/shared/reference/navsim_v2_epdms.md):

    scripts/navsim_v22_venv.sh /tmp/navsim22_src /tmp/nuplan12_src /tmp/navsim22_venv    # once
    .venv/bin/goalflow-viz demo-data --out /tmp/v22_data          # a split written by the project's CLI
    cp -r /tmp/v22_data/maps /tmp/v22_maps                        # nuplan-devkit writes .maplocks/ into the maps root
    /tmp/navsim22_venv/bin/python scripts/navsim_v22_crosscheck.py --data-root /tmp/v22_data --split demo \\
        --maps-root /tmp/v22_maps --out /tmp/v22_crosscheck [--reactive] [--workers 2] [--tokens T1 T2] \\
        [--log-names L1 L2] [--max-scenes N] [--frame-interval K|none] [--offsets 1 -1 ...] \\
        [--trajectories extra.npz] [--filters on off] [--via-file] [--navsim-source /tmp/navsim22_src/navsim]

Scenes: NAVSIM's SceneLoader with the navtest scene filter's num_history_frames (4), num_future_frames (10),
frame_interval (1: every frame is a scene, so consecutive scenes are 0.5 s apart and get extended comfort) and
has_route, its navtest log list replaced by every log of the split (or --log-names); --frame-interval none gives
NAVSIM's dataclass default (non-overlapping windows: no adjacent pairs, EC NaN everywhere); --max-scenes is
SceneFilter.max_scenes (it stops after N scenes in directory order, as NAVSIM does).

Trajectories per scene (8 poses at 0.5 .. 4.0 s, ego frame = rear axle, x forward, y left), as in the v1.1 harness:
human (the logged future), constant_velocity (straight ahead at the current speed), stop (all zeros), the human
shifted sideways along each pose's normal by --offsets metres (offset_+1, offset_-1, ...), and every array of the
--trajectories .npz (key NAME -> (8, 3) for every scene or (K, 8, 3) as NAME_0 .. NAME_{K-1}; key TOKEN/NAME -> one
scene only). Each name is treated like one NAVSIM agent that outputs it in every scene: its rows over all scenes
form one score table, which is what the extended comfort (the plan of the same name 0.5 s earlier) is computed on.

Each trajectory is scored twice with pdm_score: scorer pdm_scorer.yaml as it is (human_penalty_filter: True, the
v2.2 default) and the same with human_penalty_filter False. Every call gets a fresh copy of the scene's metric
cache (unpickled from one pickle of it, as MetricCacheLoader does per token), because score_proposals overwrites
the cache's observation with the traffic policy's tracks.

<out>/<token>.json holds: token, log_name, map_name, start_time_s (the metric cache's timepoint), scene_type,
previous_token (the scene NAVSIM pairs it with for extended comfort, or null), route_roadblock_ids (logged) and
route_roadblock_ids_corrected (PDM-Closed's), route_lane_ids, centerline (PDM-Closed's, ego frame, (x, y, heading)
rows), pdm_closed (its 41 poses at 0..4 s: the global InterpolatedTrajectory sampled as pdm_score samples it, put in
the ego frame), agent_check (max |pose difference| between the v1.1 helpers and NAVSIM's HumanAgent /
ConstantVelocityAgent after the float32 cast pdm_score's Trajectory makes), and per trajectory:
  poses (the 8 input poses), valid, errors / tracebacks ({filter_on|filter_off: ...}, only where pdm_score
  raised: that table then holds NAVSIM's failed row, every column NaN),
  simulated_poses (the 41 LQR + bicycle states pdm_score returns, ego frame), progress_raw_m (the scorer's raw
  progress of the candidate), pdm_closed_scored_with_it ({progress_raw_m, multiplier (NC*DAC*DDC*TLC), nc, dac, ddc,
  tlc, ttc, lk, hc}: PDM-Closed as scored beside this candidate, the EP reference; with --reactive the traffic
  reacts to the candidate, so it may differ per candidate), rescued (the columns the human filter set to 1), and
  filter_on / filter_off: {nc, dac, ddc, tlc, ep, ttc, lk, hc (no_at_fault_collisions, drivable_area_compliance,
  driving_direction_compliance, traffic_light_compliance, ego_progress, time_to_collision_within_bound,
  lane_keeping, history_comfort), ec (two_frame_extended_comfort: NaN when no previous_token), epdms (the score
  compute_final_scores gives: EC and its weight dropped when EC is NaN), pdm_score_without_ec (the scorer's own
  pdm_score column, EC left out, / 14; with the filter NAVSIM does not recompute it), multiplicative_metrics_prod,
  weighted_metrics (EP, TTC, LK, HC and the EC slot as the scorer leaves it, 0; compute_final_scores writes EC
  there), weighted_metrics_array (the weights), previous_token (this table's pairing: differs from the scene's
  only where a row failed)}. NaN is written as NaN (JSON's non-standard token, which Python's json reads).
A scene NAVSIM refuses (scene load, metric cache) gets an "error" and its traceback instead; the run goes on.
<out>/csv/<traffic>.<name>.filter_<on|off>.csv is NAVSIM's CSV for that "agent" (token, valid, the score columns,
and the average_all_frames row, NaN skipped). <out>/summary.json: the run's settings, the package versions and
NAVSIM source checks, the scenes, failures, the workarounds that fired, and per trajectory and filter: count,
valid, the mean of every column, mean EPDMS, how many scenes score each multiplier below 1, EC defined / EC = 0
counts, and the tokens where TLC, HC or EC fail.

Environment notes (beyond /work/shared/reference/navsim_v2_epdms.md):
- the venv has no torch: navsim.agents.abstract_agent (torch, pytorch_lightning) and nuplan's agents_preprocessing
  (torch) are replaced in this process by the stand-ins in scripts/navsim_v22_standins/ (their folders are put in
  front of the real parent packages' __path__); nuplan's lidar.py only needs pytest, which the venv installs;
- `pip install` leaves NAVSIM's yaml configs out of site-packages; Hydra composes them from --navsim-source, with
  hydra.searchpath pointed at its config/common (the yaml's pkg:// path finds no yaml in site-packages);
- Hydra's ${now:...} resolver exists only under hydra.main: experiment_uid is set here; the sequential loop (or
  --workers processes, one set of logs each, like NAVSIM's per-log worker split) replaces the Ray worker;
- the devkit warms up all four nuPlan cities when it opens a maps root; only the cities in the version JSON are
  warmed up (the v1.1 harness's restrict_map_warm_up), and NUPLAN_MAPS_ROOT is set from --maps-root before
  navsim.common.dataclasses is imported; --numpy-core-shim as in the v1.1 harness.
NAVSIM failure modes handled (NAVSIM's own runs never hit them, a cross-check does):
- create_scene_aggregators raises "No objects to concatenate" when no two scored scenes of a log are <= 0.55 s
  apart; then it is not called, and the table gets what it would have produced: two_frame_extended_comfort NaN
  for every row, ego_simulated_states dropped (summary: workarounds.no_aggregator_pairs);
- a pdm_score call that raises gives NAVSIM's failed row (PDMResults.get_empty_results(), valid False), and
  compute_final_scores (which cannot stack a failed row's NaN weighted_metrics) runs on the valid rows only; the
  failed rows keep NaN and valid False (summary: workarounds.failed_rows);
--via-file caches with NAVSIM's compute_and_save_metric_cache into a temp dir and reads back through
MetricCacheLoader (same sub-metrics and poses as in memory, checked on two scenes; slower).

NAVSIM behaviour worth knowing when reading the numbers:
- with the filter on, the "human" trajectory is rescued by itself: any column the logged human scores 0 alone
  (LK in 10 of the 150 default demo scenes) becomes 1, so human filter_on is not the human's own score; use
  filter_off for that. The human-alone run has EP = 1 and HC = 1 (no past is passed), so EP / HC are never rescued;
- EC compares a name's plan with the same name's plan in the previous scene; a scene whose predecessor is not in
  the scored set (the first of a log, or --tokens / --max-scenes cutting the chain) gets EC NaN and EPDMS / 14:
  a token subset changes the EPDMS of its first scene;
- TLC counts t = 0 and the whole 4 s: a trajectory that stops short (stop, or the LQR rolling out of one) can sit
  in an on-route red connector the human passed while it was green.
Runtime on the 2-core machine (150 default demo scenes, 9 trajectories, both filters, --workers 2, cores shared):
about 13 min non-reactive (about 5 s per scene and process unloaded); --reactive costs about 3 s per IDM rollout
(a filter-on call does two): 40 min for human, constant_velocity and stop (--offsets with no value) on 150 scenes.
A --reactive run records traffic_agents "reactive" in every JSON; scripts/crosscheck_v22_compare.py then scores
with MetricsConfig(traffic="reactive") (our IDM, metrics.v2.reactive). On the demo world the reactive rows of human,
constant_velocity and stop equal the log-replay ones; speed-scaled humans (--trajectories with TOKEN/NAME keys)
make IDM agents and PDM-Closed's reference react.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import hashlib
import importlib
import importlib.metadata
import json
import math
import multiprocessing
import os
import pickle
import sys
import tempfile
import time
import traceback
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
STANDINS = HERE / "navsim_v22_standins"
sys.path.insert(0, str(HERE))
import navsim_crosscheck as v11  # noqa: E402  the v1.1 harness: trajectory rules and process shims (numpy only)

NAVSIM_MAP_VERSION = "nuplan-maps-v1.0"
NAVSIM_SOURCE = Path("/tmp/navsim22_src/navsim")  # `pip install` leaves the yaml configs out of site-packages
CONFIG_DIR = "planning/script/config"
STANDIN_PACKAGES = ("navsim.agents", "nuplan.planning.training.preprocessing.utils")
COLUMNS = {  # JSON key -> NAVSIM's score column
    "nc": "no_at_fault_collisions", "dac": "drivable_area_compliance", "ddc": "driving_direction_compliance",
    "tlc": "traffic_light_compliance", "ep": "ego_progress", "ttc": "time_to_collision_within_bound",
    "lk": "lane_keeping", "hc": "history_comfort", "ec": "two_frame_extended_comfort", "epdms": "score",
}
MULTIPLIERS = ("nc", "dac", "ddc", "tlc")
FILTERS = {"on": True, "off": False}
VERSIONED = ("numpy", "pandas", "scipy", "shapely", "geopandas", "pyogrio", "fiona", "rasterio", "pyproj", "casadi",
             "rtree", "SQLAlchemy", "hydra-core", "omegaconf", "opencv-python-headless", "pytest", "nuplan-devkit",
             "navsim")
NAVSIM_FILES = ("evaluate/pdm_score.py", "planning/script/run_pdm_score_one_stage.py",
                "planning/simulation/planner/pdm_planner/scoring/pdm_scorer.py",
                "planning/simulation/planner/pdm_planner/scoring/pdm_comfort_metrics.py",
                "planning/simulation/planner/pdm_planner/scoring/scene_aggregator.py",
                "planning/simulation/planner/pdm_planner/observation/pdm_observation.py",
                "planning/metric_caching/metric_cache_processor.py",
                "traffic_agents_policies/log_replay_traffic_agents.py",
                "traffic_agents_policies/navsim_IDM_traffic_agents.py")


# ------------------------------------------------------------------------------------------------ process set-up
def install_standins() -> None:
    """Put the torch-free stand-ins (scripts/navsim_v22_standins) in front of the real parent packages' __path__, so
    that exactly navsim.agents.abstract_agent and nuplan's agents_preprocessing resolve to them."""
    for package in STANDIN_PACKAGES:
        module = importlib.import_module(package)
        folder = str(STANDINS.joinpath(*package.split(".")))
        if folder not in module.__path__:
            module.__path__.insert(0, folder)


def compose_config(navsim_source: Path, reactive: bool) -> Any:
    """NAVSIM's default_run_pdm_score config, composed by Hydra from the source tree's yaml files."""
    from hydra import compose, initialize_config_dir

    config = navsim_source / CONFIG_DIR
    if not (config / "pdm_scoring" / "scorer" / "pdm_scorer.yaml").is_file():
        raise SystemExit(f"{config}/pdm_scoring/scorer/pdm_scorer.yaml not found: pass --navsim-source "
                         "<NAVSIM v2.2 tree>/navsim")
    overrides = [
        f"hydra.searchpath=[file://{config / 'common'}]",
        "experiment_name=navsim_v22_crosscheck",
        f"experiment_uid={datetime.now().strftime('%Y.%m.%d.%H.%M.%S')}",  # ${now:} only exists under hydra.main
        "worker=sequential",
        f"traffic_agents={'reactive' if reactive else 'non_reactive'}",
    ]
    with initialize_config_dir(config_dir=str(config / "pdm_scoring"), version_base=None):
        return compose("default_run_pdm_score", overrides=overrides)


class Navsim:
    """The NAVSIM objects one process scores with, instantiated from the composed config as run_pdm_score does."""

    def __init__(self, cfg: Any, filters: list[str]) -> None:
        from hydra.utils import instantiate
        from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor
        from omegaconf import OmegaConf

        self.cfg = cfg
        self.simulator = instantiate(cfg.simulator)
        self.scorers = {}
        for name in filters:
            node = OmegaConf.create(OmegaConf.to_container(cfg.scorer, resolve=True))
            node.config.human_penalty_filter = FILTERS[name]
            self.scorers[name] = instantiate(node)
            assert self.simulator.proposal_sampling == self.scorers[name].proposal_sampling
        self.traffic = instantiate(cfg.traffic_agents_policy[cfg.traffic_agents], self.simulator.proposal_sampling)
        self.processor = MetricCacheProcessor(cache_path=None, force_feature_computation=True,
                                              proposal_sampling=instantiate(cfg.proposal_sampling))


def package_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def navsim_source_checks(navsim_source: Path) -> dict[str, Any]:
    """Which NAVSIM code ran: sha256 of the key files (installed copy), whether they equal --navsim-source's, and
    whether the human filter recomputes the score (the v2.2 tag, after NAVSIM #151)."""
    import navsim

    installed = Path(navsim.__file__).parent
    files = {}
    for rel in NAVSIM_FILES:
        digest = hashlib.sha256((installed / rel).read_bytes()).hexdigest()
        source = navsim_source / rel
        files[rel] = {"sha256": digest, "same_as_source": source.is_file()
                      and hashlib.sha256(source.read_bytes()).hexdigest() == digest}
    pdm_score_py = (installed / "evaluate/pdm_score.py").read_text()
    recorded = Path(sys.prefix) / "navsim_v22_sources.json"
    sources = json.loads(recorded.read_text()) if recorded.is_file() else None
    return {"installed": str(installed), "files": files,
            "human_filter_recomputes_score": "modified_any" in pdm_score_py,
            "venv_sources": None if sources is None else {k: sources[k] for k in ("navsim", "nuplan_devkit")}}


# ------------------------------------------------------------------------------------------------ scoring
def to_ego(origin: Any, poses: np.ndarray) -> list[list[float]]:
    return v11.to_ego(origin, poses).tolist()


def agent_check(loader: Any, scene: Any, token: str, named: dict[str, np.ndarray]) -> dict[str, float]:
    """|v1.1 helper - NAVSIM agent| per pose, after the float32 cast; the agents use the stand-in AbstractAgent."""
    from navsim.agents.constant_velocity_agent import ConstantVelocityAgent
    from navsim.agents.human_agent import HumanAgent

    agent_input = loader.get_agent_input_from_token(token)
    theirs = {"human": HumanAgent().compute_trajectory(agent_input, scene).poses,
              "constant_velocity": ConstantVelocityAgent().compute_trajectory(agent_input).poses}
    return {name: float(np.max(np.abs(named[name].astype(np.float32) - np.asarray(poses, dtype=np.float32))))
            for name, poses in theirs.items()}


def score_row(nav: Navsim, scorer: Any, cache_bytes: bytes, poses: np.ndarray) -> tuple[Any, np.ndarray]:
    """One pdm_score call on a fresh copy of the metric cache, with the columns run_pdm_score adds to a row."""
    from navsim.common.dataclasses import Trajectory
    from navsim.evaluate.pdm_score import pdm_score
    from nuplan.common.actor_state.state_representation import StateSE2
    from nuplan.common.geometry.convert import relative_to_absolute_poses

    cache = pickle.loads(cache_bytes)
    trajectory = Trajectory(poses.astype(np.float32))
    row, simulated = pdm_score(metric_cache=cache, model_trajectory=trajectory,
                               future_sampling=nav.simulator.proposal_sampling, simulator=nav.simulator,
                               scorer=scorer, traffic_agents_policy=nav.traffic)
    row["valid"] = True
    row["log_name"] = cache.log_name
    row["frame_type"] = cache.scene_type
    row["start_time"] = cache.timepoint.time_s
    end = StateSE2(x=trajectory.poses[-1, 0], y=trajectory.poses[-1, 1], heading=trajectory.poses[-1, 2])
    absolute_end = relative_to_absolute_poses(cache.ego_state.rear_axle, [end])[0]
    row["endpoint_x"], row["endpoint_y"] = absolute_end.x, absolute_end.y
    row["start_point_x"], row["start_point_y"] = cache.ego_state.rear_axle.x, cache.ego_state.rear_axle.y
    row["ego_simulated_states"] = [simulated]
    return row, simulated


def failed_row() -> Any:
    import pandas as pd
    from navsim.common.dataclasses import PDMResults

    row = pd.DataFrame([PDMResults.get_empty_results()])
    row["valid"] = False
    return row


def pdm_closed_beside(scorer: Any) -> dict[str, float]:
    """PDM-Closed (proposal 0) as the scorer just scored it beside the candidate (filter-off call)."""
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import MultiMetricIndex, WeightedMetricIndex

    multi, weighted = scorer._multi_metrics[:, 0], scorer._weighted_metrics[:, 0]
    return {"progress_raw_m": float(scorer._progress_raw[0]), "multiplier": float(multi.prod()),
            "nc": float(multi[MultiMetricIndex.NO_COLLISION]), "dac": float(multi[MultiMetricIndex.DRIVABLE_AREA]),
            "ddc": float(multi[MultiMetricIndex.DRIVING_DIRECTION]),
            "tlc": float(multi[MultiMetricIndex.TRAFFIC_LIGHT_COMPLIANCE]),
            "ttc": float(weighted[WeightedMetricIndex.TTC]), "lk": float(weighted[WeightedMetricIndex.LANE_KEEPING]),
            "hc": float(weighted[WeightedMetricIndex.HISTORY_COMFORT])}


def metric_cache(nav: Navsim, scenario: Any, cache_root: Path | None) -> Any:
    if cache_root is None:
        return nav.processor.compute_metric_cache(scenario)  # v2.2 returns it; no file without a cache path
    from navsim.common.dataloader import MetricCacheLoader
    from nuplan.planning.training.experiments.cache_metadata_entry import save_cache_metadata

    cache_dir = cache_root / scenario.token  # one cache (and metadata csv) per scene: workers never share a file
    nav.processor._cache_path = cache_dir
    entry = nav.processor.compute_and_save_metric_cache(scenario)
    save_cache_metadata([entry], cache_dir, 0)
    return MetricCacheLoader(cache_dir).get_from_token(scenario.token)


def score_scene(nav: Navsim, loader: Any, token: str, args: argparse.Namespace,
                extra: tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]],
                cache_dir: Path | None) -> tuple[dict[str, Any], dict[tuple[str, str], Any]]:
    """One scene's JSON record and its score rows, keyed (trajectory name, filter)."""
    from navsim.evaluate.pdm_score import get_trajectory_as_array
    from navsim.planning.scenario_builder.navsim_scenario import NavSimScenario

    scene = loader.get_scene_from_token(token)
    record: dict[str, Any] = {"token": token, "log_name": scene.scene_metadata.log_name,
                              "map_name": scene.scene_metadata.map_name}
    rows: dict[tuple[str, str], Any] = {}
    try:
        scenario = NavSimScenario(scene, map_root=str(args.maps_root), map_version=NAVSIM_MAP_VERSION)
        record["route_roadblock_ids"] = [str(r) for r in scenario.get_route_roadblock_ids()]
        cache = metric_cache(nav, scenario, cache_dir)
        cache_bytes = pickle.dumps(cache, protocol=pickle.HIGHEST_PROTOCOL)
        origin = cache.ego_state.rear_axle
        sampling = nav.simulator.proposal_sampling
        record.update(
            start_time_s=cache.timepoint.time_s, scene_type=cache.scene_type.name,
            route_roadblock_ids_corrected=[str(r) for r in nav.processor._pdm_closed._route_roadblock_dict],
            route_lane_ids=[str(i) for i in cache.route_lane_ids],
            centerline=to_ego(origin, cache.centerline._states_se2_array),
            pdm_closed={"poses": to_ego(origin, get_trajectory_as_array(cache.trajectory, sampling,
                                                                        cache.ego_state.time_point))},
        )
        named = v11.scene_trajectories(scene, tuple(args.offsets), *extra)
        record["agent_check"] = agent_check(loader, scene, token, named)
    except Exception as err:  # noqa: BLE001 - one refused scene must not stop the cross-check
        record.update(error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc())
        return record, rows
    record["trajectories"] = {}
    for name, poses in named.items():
        entry: dict[str, Any] = {"poses": poses.tolist(), "valid": True}
        for filter_name in args.filters:
            scorer = nav.scorers[filter_name]
            try:
                row, simulated = score_row(nav, scorer, cache_bytes, poses)
                if filter_name == "off":  # the scorer's state is this candidate's (with the filter on, the human's)
                    entry["progress_raw_m"] = float(scorer._progress_raw[1])
                    entry["pdm_closed_scored_with_it"] = pdm_closed_beside(scorer)
                entry.setdefault("simulated_poses", to_ego(origin, simulated))
            except Exception as err:  # noqa: BLE001 - NAVSIM's failed row, as run_pdm_score makes it
                row = failed_row()
                entry["valid"] = False
                entry.setdefault("errors", {})[f"filter_{filter_name}"] = f"{type(err).__name__}: {err}"
                entry.setdefault("tracebacks", {})[f"filter_{filter_name}"] = traceback.format_exc()
            row["token"] = token
            rows[(name, filter_name)] = row
        record["trajectories"][name] = entry
    return record, rows


# ------------------------------------------------------------------------------------------------ aggregation
def final_table(rows: list[Any], nav: Navsim, workarounds: dict[str, Any], label: str) -> tuple[Any, dict[str, str]]:
    """run_pdm_score_one_stage's main() after the worker map: adjacency, extended comfort, final scores."""
    import pandas as pd
    from hydra.utils import instantiate
    from navsim.planning.script.run_pdm_score_one_stage import (
        compute_final_scores,
        create_scene_aggregators,
        infer_start_adjacent_mapping,
    )

    df = pd.concat(rows)
    valid = df[df["valid"].astype(bool)].copy()
    failed = df[~df["valid"].astype(bool)].copy()
    if len(failed):
        workarounds["failed_rows"].setdefault(label, sorted(failed["token"]))
    mapping = infer_start_adjacent_mapping(valid) if len(valid) else {}
    if mapping:
        valid = create_scene_aggregators(mapping, valid, instantiate(nav.cfg.simulator.proposal_sampling))
    else:  # create_scene_aggregators would raise "No objects to concatenate"
        workarounds["no_aggregator_pairs"].append(label)
        valid["two_frame_extended_comfort"] = np.nan
        valid = valid.drop(columns=["ego_simulated_states"], errors="ignore").reset_index(drop=True)
    failed = failed.drop(columns=["ego_simulated_states"], errors="ignore")
    failed["two_frame_extended_comfort"] = np.nan
    failed["score"] = np.nan
    if len(valid):
        kept = valid[["token", "multiplicative_metrics_prod", "weighted_metrics", "weighted_metrics_array"]].copy()
        final = pd.concat([compute_final_scores(valid).merge(kept, on="token"), failed], ignore_index=True)
    else:
        final = failed.reset_index(drop=True)
    return final.set_index("token", drop=False), mapping


def number(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [number(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [number(v) for v in value]
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def scores_of(row: Any) -> dict[str, Any]:
    out = {key: number(row[column]) for key, column in COLUMNS.items()}
    out.update(pdm_score_without_ec=number(row["pdm_score"]),
               multiplicative_metrics_prod=number(row["multiplicative_metrics_prod"]),
               weighted_metrics=number(row["weighted_metrics"]),
               weighted_metrics_array=number(row["weighted_metrics_array"]))
    return out


def write_csv(table: Any, path: Path) -> None:
    """NAVSIM's CSV layout for one agent: token, valid, the score columns, average_all_frames (NaN skipped)."""
    from dataclasses import fields

    from navsim.common.dataclasses import PDMResults

    score_cols = [c for c in table.columns
                  if (any(f.name in c for f in fields(PDMResults)) or c in ("two_frame_extended_comfort", "score"))
                  and c != "pdm_score" and c not in ("multiplicative_metrics_prod", "weighted_metrics",
                                                     "weighted_metrics_array")]
    out = table[["token", "valid"] + score_cols].reset_index(drop=True).copy()
    average = out[score_cols].astype(float).mean(skipna=True)
    average["token"], average["valid"] = "average_all_frames", bool(out["valid"].all())
    out.loc[len(out)] = average
    path.parent.mkdir(parents=True, exist_ok=True)
    out.to_csv(path)


def statistics(table: Any) -> dict[str, Any]:
    valid = table[table["valid"].astype(bool)]

    def fails(key: str, below: float = 1.0) -> list[str]:
        column = valid[COLUMNS[key]].astype(float)
        return sorted(valid["token"][column < below])

    ec = valid[COLUMNS["ec"]].astype(float)
    out: dict[str, Any] = {
        "count": int(len(table)), "valid": int(len(valid)),
        "mean": {key: number(valid[column].astype(float).mean(skipna=True)) for key, column in COLUMNS.items()},
        "below_1": {key: int((valid[COLUMNS[key]].astype(float) < 1).sum()) for key in MULTIPLIERS + ("hc", "lk")},
        "ec_defined": int(ec.notna().sum()), "ec_zero": int((ec == 0).sum()),
        "tlc_fail_tokens": fails("tlc"), "hc_fail_tokens": fails("hc"),
        "ec_zero_tokens": sorted(valid["token"][ec == 0]),
    }
    return out


# ------------------------------------------------------------------------------------------------ workers
_STATE: dict[str, Any] = {}


def score_tokens(tokens: list[str]) -> list[tuple[dict[str, Any], dict[tuple[str, str], Any], float]]:
    nav, loader, args, extra = _STATE["nav"], _STATE["loader"], _STATE["args"], _STATE["extra"]
    cache_dir = _STATE["cache_root"]
    out = []
    for token in tokens:
        started = time.perf_counter()
        record, rows = score_scene(nav, loader, token, args, extra, cache_dir)
        out.append((record, rows, time.perf_counter() - started))
    return out


def progress_line(done: int, total: int, record: dict[str, Any], seconds: float) -> str:
    if "error" in record:
        return f"[{done}/{total}] {record['token']}: NAVSIM refused it: {record['error']}"
    human = record["trajectories"].get("human", {})
    return (f"[{done}/{total}] {record['token']} ({record['log_name']}): {len(record['trajectories'])} trajectories "
            f"in {seconds:.1f} s" + ("" if human.get("valid", False) else ", human row FAILED"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", type=Path, required=True, help="holds navsim_logs/<split>")
    parser.add_argument("--split", default="demo")
    parser.add_argument("--maps-root", type=Path, required=True,
                        help="a COPY of the maps root (nuplan-devkit writes .maplocks/ into it)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/v22_crosscheck"))
    parser.add_argument("--reactive", action="store_true", help="navsim_IDM traffic instead of log replay")
    parser.add_argument("--filters", nargs="+", choices=tuple(FILTERS), default=list(FILTERS),
                        help="human_penalty_filter settings to score with (default: on off)")
    parser.add_argument("--trajectories", type=Path, default=None, help=".npz of extra trajectories")
    parser.add_argument("--offsets", type=float, nargs="*", default=list(v11.DEFAULT_OFFSETS_M))
    parser.add_argument("--tokens", nargs="*", default=None, help="only these scene tokens")
    parser.add_argument("--log-names", nargs="*", default=None, help="only these logs (default: all of the split)")
    parser.add_argument("--max-scenes", type=int, default=None, help="SceneFilter.max_scenes")
    parser.add_argument("--frame-interval", default=None,
                        help="SceneFilter.frame_interval (default: the navtest filter's, 1; 'none': num_frames)")
    parser.add_argument("--workers", type=int, default=1, help="processes; each scores whole logs")
    parser.add_argument("--navsim-source", type=Path, default=NAVSIM_SOURCE,
                        help="NAVSIM v2.2's navsim/ package dir (its yaml configs)")
    parser.add_argument("--numpy-core-shim", choices=("auto", "on", "off"), default="auto")
    parser.add_argument("--via-file", action="store_true",
                        help="cache with compute_and_save_metric_cache and read back through MetricCacheLoader")
    args = parser.parse_args(argv)

    shim = args.numpy_core_shim == "on" or (args.numpy_core_shim == "auto" and int(np.__version__.split(".")[0]) < 2)
    if shim:
        v11.install_numpy_core_shim()
    v11.restrict_map_warm_up()
    install_standins()
    # navsim.common.dataclasses reads NUPLAN_MAPS_ROOT once at import (Scene builds a map API from it)
    os.environ["NUPLAN_MAPS_ROOT"] = str(args.maps_root)

    from hydra.utils import instantiate
    from navsim.common.dataclasses import SensorConfig
    from navsim.common.dataloader import SceneLoader

    cfg = compose_config(args.navsim_source, args.reactive)
    scene_filter = instantiate(cfg.train_test_split.scene_filter)  # navtest's frame counts and frame_interval
    scene_filter.log_names = args.log_names
    scene_filter.tokens = args.tokens
    scene_filter.max_scenes = args.max_scenes
    if args.frame_interval is not None:
        scene_filter.frame_interval = (scene_filter.num_frames if args.frame_interval.lower() == "none"
                                       else int(args.frame_interval))
    try:
        loader = SceneLoader(args.data_root / "navsim_logs" / args.split, None, scene_filter,
                             sensor_config=SensorConfig.build_no_sensors())
    except ModuleNotFoundError as err:
        print(f"NAVSIM's SceneLoader cannot unpickle the logs: {err}"
              + ("" if shim else " (try --numpy-core-shim on)"), file=sys.stderr)
        return 2
    nav = Navsim(cfg, args.filters)
    extra = v11.load_extra_trajectories(args.trajectories)
    cache_root = tempfile.TemporaryDirectory(prefix="navsim22_metric_cache_") if args.via_file else None
    _STATE.update(nav=nav, loader=loader, args=args, extra=extra,
                  cache_root=None if cache_root is None else Path(cache_root.name))
    args.out.mkdir(parents=True, exist_ok=True)

    traffic = "reactive" if args.reactive else "non_reactive"
    summary: dict[str, Any] = {
        "split": args.split, "data_root": str(args.data_root), "maps_root": str(args.maps_root),
        "traffic_agents": traffic, "traffic_agents_policy": cfg.traffic_agents_policy[cfg.traffic_agents]._target_,
        "filters": args.filters, "via_file": args.via_file, "numpy_core_shim": shim, "workers": args.workers,
        "scene_filter": {"num_history_frames": scene_filter.num_history_frames,
                         "num_future_frames": scene_filter.num_future_frames,
                         "frame_interval": scene_filter.frame_interval, "has_route": scene_filter.has_route,
                         "max_scenes": scene_filter.max_scenes, "log_names": args.log_names},
        "versions": package_versions(), "navsim_source": navsim_source_checks(args.navsim_source),
        "scorer_config": {k: v for k, v in dict(nav.scorers[args.filters[0]]._config.__dict__).items()
                          if k != "human_penalty_filter"},
        "scenes": [], "failed": {}, "agent_check_max": {},
        "workarounds": {"no_aggregator_pairs": [], "failed_rows": {}},
    }
    per_log = loader.get_tokens_list_per_log()
    tokens = [t for log in per_log.values() for t in log]
    started = time.perf_counter()
    records: dict[str, dict[str, Any]] = {}
    rows: dict[tuple[str, str], list[Any]] = {}

    def collect(results: list[tuple[dict[str, Any], dict[tuple[str, str], Any], float]]) -> None:
        for record, scene_rows, seconds in results:
            records[record["token"]] = record
            for key, row in scene_rows.items():
                rows.setdefault(key, []).append(row)
            print(progress_line(len(records), len(tokens), record, seconds), flush=True)

    if args.workers <= 1:
        for token in tokens:
            collect(score_tokens([token]))
    else:
        # whole logs per task (extended comfort pairs stay in a log), balanced over the workers
        chunks = [log_tokens for log_tokens in per_log.values() if log_tokens]
        context = multiprocessing.get_context("fork")
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            for future in concurrent.futures.as_completed([pool.submit(score_tokens, c) for c in chunks]):
                collect(future.result())
    scoring_s = time.perf_counter() - started
    if cache_root is not None:
        cache_root.cleanup()

    tables: dict[tuple[str, str], Any] = {}
    mappings: dict[tuple[str, str], dict[str, str]] = {}
    summary["trajectories"] = {}
    for (name, filter_name), name_rows in sorted(rows.items()):
        label = f"{name}.filter_{filter_name}"
        table, mappings[(name, filter_name)] = final_table(name_rows, nav, summary["workarounds"], label)
        tables[(name, filter_name)] = table
        write_csv(table, args.out / "csv" / f"{traffic}.{label}.csv")
        summary["trajectories"].setdefault(name, {})[f"filter_{filter_name}"] = statistics(table)

    for token in tokens:
        record = records[token]
        record["traffic_agents"] = traffic
        if "error" in record:
            summary["failed"][token] = record["error"]
        else:
            for name, entry in record["trajectories"].items():
                on, off = (tables.get((name, f)) for f in ("on", "off"))
                for filter_name, table in (("on", on), ("off", off)):
                    if table is not None:
                        entry[f"filter_{filter_name}"] = scores_of(table.loc[token])
                        entry[f"filter_{filter_name}"]["previous_token"] = mappings[(name, filter_name)].get(token)
                if on is not None and off is not None and entry["valid"]:
                    entry["rescued"] = [key for key in COLUMNS if key not in ("ec", "epdms")
                                        and entry["filter_on"][key] != entry["filter_off"][key]]
            first = ("human", args.filters[0]) if ("human", args.filters[0]) in mappings else next(iter(mappings))
            record["previous_token"] = mappings[first].get(token)
            for name, diff in record["agent_check"].items():
                summary["agent_check_max"][name] = max(summary["agent_check_max"].get(name, 0.0), diff)
        (args.out / f"{token}.json").write_text(json.dumps(record))
        summary["scenes"].append(token)
    summary["seconds"] = {"scoring": round(scoring_s, 1), "total": round(time.perf_counter() - started, 1)}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))

    print(f"{len(tokens)} scenes ({traffic}), {len(summary['failed'])} refused, {scoring_s:.0f} s scoring "
          f"-> {args.out}")
    for name, by_filter in summary["trajectories"].items():
        cells = []
        for filter_name, stats in by_filter.items():
            mean = stats["mean"]["epdms"]
            cells.append(f"{filter_name}: EPDMS {mean:.4f}" if mean is not None and not math.isnan(mean)
                         else f"{filter_name}: EPDMS n/a")
        print(f"  {name:>18}: " + ", ".join(cells))
    return 1 if summary["failed"] or summary["workarounds"]["failed_rows"] else 0


if __name__ == "__main__":
    sys.exit(main())
