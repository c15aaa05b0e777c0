"""NAVSIM v1.1's own PDM score for every scene of a split, one JSON per scene (cross-check harness, half 1 of 2).

A developer tool: it runs in NAVSIM's virtual environment, never in the project's, and nothing in the package or
the tests imports it. It calls NAVSIM's code (SceneLoader, NavSimScenario, MetricCacheProcessor, pdm_score,
PDMSimulator, PDMScorer with default_scoring_parameters.yaml) and copies none of it. The second half,
scripts/crosscheck_compare.py, scores the same trajectories with goalflow_core and prints the differences.

How to run (see /work/shared/reference/navsim_crosscheck.md for the venv):

    # a split written by the project's CLI; its maps root sits beside the logs (DATA/maps)
    .venv/bin/goalflow-viz demo-data --out /tmp/crosscheck_data
    cp -r /tmp/crosscheck_data/maps /tmp/crosscheck_maps   # nuplan-devkit writes .maplocks/ into the maps root
    /tmp/navsim_venv/bin/python scripts/navsim_crosscheck.py --data-root /tmp/crosscheck_data --split demo \\
        --maps-root /tmp/crosscheck_maps --out /tmp/crosscheck [--trajectories extra.npz] [--tokens T1 T2]
    .venv/bin/python scripts/crosscheck_compare.py --data-root /tmp/crosscheck_data --split demo --json /tmp/crosscheck

Trajectories scored per scene (8 poses at 0.5 .. 4.0 s, ego frame = rear axle, x forward, y left):
human (the logged future), constant_velocity (NAVSIM's ConstantVelocityAgent rule), stop (all zeros), the human
shifted sideways along each pose's normal by --offsets metres (offset_+1, offset_-1, ...), and every array of the
--trajectories .npz: key NAME -> (8, 3) for every scene or (K, 8, 3) as NAME_0 .. NAME_{K-1}; key TOKEN/NAME ->
the same for one scene only.

Each <out>/<token>.json holds: token, log_name, map_name, the route roadblock ids (logged and PDM-Closed's
corrected), the route lane ids, the centerline (ego frame, (x, y, heading) rows), PDM-Closed's 41 poses at 0..4 s
(its global InterpolatedTrajectory sampled as pdm_score samples it, then put in the ego frame), its simulated poses,
raw progress and multiplier (NC * DAC) as scored next to each trajectory, and per trajectory: the 8 input poses,
NC, DAC, DDC, TTC, EP, C, PDMS, raw progress, multiplier and the 41 simulated poses (ego frame). A scene that
NAVSIM refuses gets an "error" (the exception and its traceback) instead, and the run goes on. <out>/summary.json
lists the scenes, failures and the map probe (connector directions seen through the devkit).

Environment notes (beyond /work/shared/reference/navsim_crosscheck.md):
- the venv also needs `pytest`: nuplan/database/utils/pointclouds/lidar.py imports it, and pdm_score imports that;
- hydra-core 1.2.0 (the note's pin) does not import under Python 3.11, so the simulator and scorer are built from
  default_scoring_parameters.yaml's values with omegaconf, without hydra.utils.instantiate;
- `pip install` leaves NAVSIM's yaml configs out of site-packages; they are read from --navsim-source.

Loader strictness this script works around (in this process only; reported in the output):
- the devkit warms up all four nuPlan cities when it opens a maps root; here only the cities named in the version
  JSON are warmed up (GPKGMapsDB._load_map_data restricted);
- navsim.common.dataclasses reads NUPLAN_MAPS_ROOT at import, so it is set from --maps-root first;
- pickles that reference `numpy._core` (written under numpy 2 before the writer was fixed) cannot be unpickled
  under NAVSIM's numpy 1.x; --numpy-core-shim on (default auto: on under numpy < 2) resolves `numpy._core.*`
  imports to `numpy.core.*`. Pickles from the current writer load with --numpy-core-shim off.
The metric cache is built in memory with the same calls as MetricCacheProcessor.compute_metric_cache; --via-file
runs compute_metric_cache itself (an lzma file in a temp dir) and gives identical JSON.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.abc
import importlib.util
import json
import lzma
import os
import pickle
import sys
import tempfile
import time
import traceback
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np

NAVSIM_MAP_VERSION = "nuplan-maps-v1.0"
HUMAN_POSES = 8  # 4 s at 0.5 s, NAVSIM's Trajectory default
DEFAULT_OFFSETS_M = (1.0, -1.0, 3.0, -3.0, 6.0, -6.0)


# ------------------------------------------------------------------------------------------------ process shims
class _NumpyCoreAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolve `numpy._core.X` to `numpy.core.X` (numpy 2 pickles under numpy 1.x), in this process only."""

    prefix = "numpy._core"

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname == self.prefix or fullname.startswith(self.prefix + "."):
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec: Any) -> Any:
        return importlib.import_module("numpy.core" + spec.name[len(self.prefix):])

    def exec_module(self, module: Any) -> None:
        pass


def install_numpy_core_shim() -> None:
    # numpy 1.26 ships a partial `numpy._core` package; drop it so every name goes through the alias.
    for name in [n for n in sys.modules if n == "numpy._core" or n.startswith("numpy._core.")]:
        del sys.modules[name]
    sys.meta_path.insert(0, _NumpyCoreAlias())


def restrict_map_warm_up() -> None:
    """Make GPKGMapsDB warm up only the cities its version JSON lists (the devkit loads all four)."""
    from nuplan.database.maps_db import gpkg_mapsdb

    def load_listed(self: Any) -> None:
        for location in sorted(set(self._metadata) & gpkg_mapsdb.MAP_LOCATIONS):
            self.load_vector_layer(location, gpkg_mapsdb.DUMMY_LOAD_LAYER)

    gpkg_mapsdb.GPKGMapsDB._load_map_data = load_listed


# ------------------------------------------------------------------------------------------------ trajectories
def lateral_offset(poses: np.ndarray, offset_m: float) -> np.ndarray:
    """Poses moved `offset_m` along each pose's left normal (positive = left), headings unchanged."""
    out = np.array(poses, dtype=np.float64)
    out[:, 0] -= offset_m * np.sin(out[:, 2])
    out[:, 1] += offset_m * np.cos(out[:, 2])
    return out


def constant_velocity(speed: float) -> np.ndarray:
    """NAVSIM's ConstantVelocityAgent: straight ahead at the current speed, heading 0."""
    t = 0.5 * np.arange(1, HUMAN_POSES + 1)
    return np.stack([t * speed, np.zeros_like(t), np.zeros_like(t)], axis=1)


def load_extra_trajectories(path: Path | None) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """(for every scene, per token) name -> (8, 3) from an .npz (see the module docstring)."""
    common: dict[str, np.ndarray] = {}
    per_token: dict[str, dict[str, np.ndarray]] = {}
    if path is None:
        return common, per_token
    with np.load(path) as data:
        for key in data.files:
            array = np.asarray(data[key], dtype=np.float64)
            token, _, name = key.rpartition("/")
            if array.shape == (HUMAN_POSES, 3):
                named = {name: array}
            elif array.ndim == 3 and array.shape[1:] == (HUMAN_POSES, 3):
                named = {f"{name}_{i}": a for i, a in enumerate(array)}
            else:
                raise SystemExit(f"{path}: {key!r} must be (8, 3) or (K, 8, 3) poses, got {array.shape}")
            (per_token.setdefault(token, {}) if token else common).update(named)
    return common, per_token


def scene_trajectories(scene: Any, offsets: tuple[float, ...], common: dict[str, np.ndarray],
                       per_token: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    human = np.asarray(scene.get_future_trajectory(HUMAN_POSES).poses, dtype=np.float64)
    current = scene.frames[scene.scene_metadata.num_history_frames - 1]
    speed = float(np.hypot(*current.ego_status.ego_velocity[:2]))
    named = {"human": human, "constant_velocity": constant_velocity(speed), "stop": np.zeros((HUMAN_POSES, 3))}
    for offset in offsets:
        named[f"offset_{offset:+g}"] = lateral_offset(human, offset)
    named.update(common)
    named.update(per_token.get(scene.scene_metadata.initial_token, {}))
    return named


# ------------------------------------------------------------------------------------------------ NAVSIM calls
SCORING_YAML = "planning/script/config/pdm_scoring/default_scoring_parameters.yaml"
NAVSIM_SOURCE = Path("/tmp/src/navsim/navsim")  # `pip install` leaves the yaml configs out of site-packages


def scoring_yaml(navsim_source: Path) -> Path:
    import navsim

    for root in (Path(navsim.__file__).parent, navsim_source):
        if (root / SCORING_YAML).is_file():
            return root / SCORING_YAML
    raise SystemExit(f"{SCORING_YAML} is neither in the installed navsim package nor under {navsim_source}; "
                     "pass --navsim-source <NAVSIM checkout>/navsim")


def build_simulator_and_scorer(yaml: Path) -> tuple[Any, Any]:
    """PDMSimulator and PDMScorer with the values of default_scoring_parameters.yaml, as run_pdm_score builds them.

    Built from the yaml's values without hydra: hydra-core 1.2.0 (NAVSIM's pin) does not import under Python 3.11
    (a mutable dataclass default in hydra.conf), so `hydra.utils.instantiate` is not available here.
    """
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(yaml), resolve=True)

    def kwargs(node: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in node.items() if not k.startswith("_")}

    sampling = TrajectorySampling(**kwargs(cfg["proposal_sampling"]))
    simulator = PDMSimulator(sampling)
    scorer = PDMScorer(sampling, config=PDMScorerConfig(**kwargs(cfg["scorer"]["config"])))
    return simulator, scorer


def metric_cache_in_memory(processor: Any, scenario: Any) -> Any:
    """MetricCacheProcessor.compute_metric_cache's steps without its file dump (same calls, same order)."""
    from navsim.planning.metric_caching.metric_cache import MetricCache

    planner_input, planner_initialization = processor._get_planner_inputs(scenario)
    processor._pdm_closed.initialize(planner_initialization)
    trajectory = processor._pdm_closed.compute_planner_trajectory(planner_input)
    observation = processor._interpolate_gt_observation(scenario)
    return MetricCache(None, trajectory, scenario.initial_ego_state, observation, processor._pdm_closed._centerline,
                       list(processor._pdm_closed._route_lane_dict.keys()), processor._pdm_closed._drivable_area_map)


def metric_cache_via_file(processor: Any, scenario: Any, cache_dir: Path) -> Any:
    """NAVSIM's own compute_metric_cache (writes the lzma pickle), read back: checks the in-memory path."""
    processor._cache_path = cache_dir
    entry = processor.compute_metric_cache(scenario)
    with lzma.open(entry.file_name, "rb") as f:
        return pickle.load(f)


def to_ego(origin: Any, poses: np.ndarray) -> np.ndarray:
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_geometry_utils import (
        convert_absolute_to_relative_se2_array,
    )

    return convert_absolute_to_relative_se2_array(origin, np.asarray(poses, dtype=np.float64)[:, :3])


def score_scene(scene: Any, scenario: Any, cache: Any, simulator: Any, scorer: Any,
                trajectories: dict[str, np.ndarray]) -> dict[str, Any]:
    from navsim.common.dataclasses import Trajectory
    from navsim.evaluate.pdm_score import get_trajectory_as_array, pdm_score
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import MultiMetricIndex

    origin = cache.ego_state.rear_axle
    sampling = simulator.proposal_sampling
    pdm_states = get_trajectory_as_array(cache.trajectory, sampling, cache.ego_state.time_point)
    out: dict[str, Any] = {
        "pdm_closed": {"poses": to_ego(origin, pdm_states).tolist()},
        "centerline": to_ego(origin, cache.centerline._states_se2_array).tolist(),
        "route_lane_ids": [str(i) for i in cache.route_lane_ids],
        "trajectories": {},
    }
    pdm_seen: list[tuple[float, float]] = []
    for name, poses in trajectories.items():
        result = pdm_score(cache, Trajectory(poses.astype(np.float32)), sampling, simulator, scorer)
        multiplier = scorer._multi_metrics.prod(axis=0)  # v1.1: NC * DAC
        out["trajectories"][name] = {
            "poses": poses.tolist(),
            "nc": float(result.no_at_fault_collisions),
            "dac": float(result.drivable_area_compliance),
            "ddc": float(result.driving_direction_compliance),
            "ttc": float(result.time_to_collision_within_bound),
            "ep": float(result.ego_progress),
            "c": float(result.comfort),
            "pdms": float(result.score),
            "progress_raw_m": float(scorer._progress_raw[1]),
            "multiplier": float(multiplier[1]),
            "simulated_poses": to_ego(origin, scorer._states[1]).tolist(),
            "nc_multi": float(scorer._multi_metrics[MultiMetricIndex.NO_COLLISION, 1]),
        }
        pdm_seen.append((float(scorer._progress_raw[0]), float(multiplier[0])))
        if "simulated_poses" not in out["pdm_closed"]:
            out["pdm_closed"]["simulated_poses"] = to_ego(origin, scorer._states[0]).tolist()
    progress, multiplier = pdm_seen[0]
    # PDM-Closed is scored next to every trajectory; its numbers must not depend on the partner.
    assert all(abs(p - progress) < 1e-9 and m == multiplier for p, m in pdm_seen), pdm_seen
    out["pdm_closed"].update(progress_raw_m=progress, multiplier=multiplier)
    return out


def _endpoints(edge: Any) -> np.ndarray:
    path = edge.baseline_path.discrete_path
    return np.array([[path[0].x, path[0].y], [path[-1].x, path[-1].y]])


def connector_reversed(connector: Any) -> bool | None:
    """Whether the devkit's incoming / outgoing lanes of a connector fit its geometry backwards (incoming should end
    where the connector starts, outgoing start where it ends); None without both neighbours."""
    incoming, outgoing = connector.incoming_edges, connector.outgoing_edges
    if not incoming or not outgoing:
        return None
    mine, inc, out = _endpoints(connector), _endpoints(incoming[0]), _endpoints(outgoing[0])
    forward = np.hypot(*(mine[0] - inc[1])) + np.hypot(*(mine[1] - out[0]))
    backward = np.hypot(*(mine[1] - inc[0])) + np.hypot(*(mine[0] - out[1]))
    return bool(backward < forward)


def map_probe(scenario: Any, cache: Any) -> dict[str, Any]:
    """Read the route through the devkit's map API as its users do and record what it refuses.

    - get_map_object(id, LANE / LANE_CONNECTOR) for every on-route lane id (LANE joins lanes_polygons on lane_fid);
    - incoming / outgoing edges of every on-route connector against its geometry (direction check);
    - interior_edges of the route roadblocks, and each roadblock connector's intersection (intersection_fid).
    """
    from nuplan.common.maps.maps_datatypes import SemanticMapLayer

    map_api = scenario.map_api
    refusals: dict[str, str] = {}
    counts = {"route_lanes": 0, "route_connectors": 0, "route_connectors_reversed": 0,
              "route_connectors_without_neighbours": 0}

    def attempt(what: str, call: Any, *args: Any) -> Any:
        try:
            return call(*args)
        except Exception as err:  # noqa: BLE001 - a refusal is the finding
            refusals.setdefault(what, f"{type(err).__name__}: {err}")
            return None

    def edges(element: Any) -> tuple[Any, Any]:
        return element.incoming_edges, element.outgoing_edges

    get = map_api.get_map_object
    for lane_id in map(str, cache.route_lane_ids):
        connector = attempt("get_map_object(LANE_CONNECTOR)", get, lane_id, SemanticMapLayer.LANE_CONNECTOR)
        if connector is not None:
            counts["route_connectors"] += 1
            flipped = attempt("connector incoming/outgoing_edges", connector_reversed, connector)
            counts["route_connectors_without_neighbours"] += int(flipped is None)
            counts["route_connectors_reversed"] += int(bool(flipped))
            continue
        counts["route_lanes"] += 1
        lane = attempt("get_map_object(LANE)", get, lane_id, SemanticMapLayer.LANE)
        if lane is not None:
            attempt("lane incoming/outgoing_edges", edges, lane)
    for roadblock_id in map(str, scenario.get_route_roadblock_ids()):
        block = attempt("get_map_object(ROADBLOCK)", get, roadblock_id, SemanticMapLayer.ROADBLOCK)
        if block is not None:
            attempt("roadblock interior_edges", attrgetter("interior_edges"), block)
            continue
        block = attempt("get_map_object(ROADBLOCK_CONNECTOR)", get, roadblock_id, SemanticMapLayer.ROADBLOCK_CONNECTOR)
        if block is not None:
            attempt("roadblock connector interior_edges", attrgetter("interior_edges"), block)
            attempt("roadblock connector intersection", attrgetter("intersection"), block)
    return {**counts, "refusals": refusals}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", type=Path, required=True, help="holds navsim_logs/<split>")
    parser.add_argument("--split", default="demo")
    parser.add_argument("--maps-root", type=Path, required=True,
                        help="a COPY of the maps root (nuplan-devkit writes .maplocks/ into it)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/crosscheck"))
    parser.add_argument("--trajectories", type=Path, default=None, help=".npz of extra trajectories")
    parser.add_argument("--offsets", type=float, nargs="*", default=list(DEFAULT_OFFSETS_M))
    parser.add_argument("--tokens", nargs="*", default=None, help="only these scene tokens")
    parser.add_argument("--navsim-source", type=Path, default=NAVSIM_SOURCE,
                        help="NAVSIM's navsim/ package dir (for default_scoring_parameters.yaml)")
    parser.add_argument("--numpy-core-shim", choices=("auto", "on", "off"), default="auto")
    parser.add_argument("--via-file", action="store_true",
                        help="build the metric cache with NAVSIM's compute_metric_cache (an lzma file), not in memory")
    args = parser.parse_args(argv)

    shim = args.numpy_core_shim == "on" or (args.numpy_core_shim == "auto" and int(np.__version__.split(".")[0]) < 2)
    if shim:
        install_numpy_core_shim()
    restrict_map_warm_up()
    # navsim.common.dataclasses reads NUPLAN_MAPS_ROOT once at import (Scene builds a map API from it)
    os.environ["NUPLAN_MAPS_ROOT"] = str(args.maps_root)

    from navsim.common.dataclasses import SceneFilter, SensorConfig
    from navsim.common.dataloader import SceneLoader
    from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor
    from navsim.planning.scenario_builder.navsim_scenario import NavSimScenario

    common, per_token = load_extra_trajectories(args.trajectories)
    scene_filter = SceneFilter(tokens=args.tokens)  # NAVSIM's defaults: 4 history + 10 future frames, has_route
    try:
        loader = SceneLoader(args.data_root / "navsim_logs" / args.split, None, scene_filter,
                             SensorConfig.build_no_sensors())
    except ModuleNotFoundError as err:
        print(f"NAVSIM's SceneLoader cannot unpickle the logs: {err}"
              + ("" if shim else " (try --numpy-core-shim on)"), file=sys.stderr)
        return 2
    simulator, scorer = build_simulator_and_scorer(scoring_yaml(args.navsim_source))
    processor = MetricCacheProcessor(cache_path=None, force_feature_computation=True)
    args.out.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(tempfile.mkdtemp(prefix="navsim_metric_cache_")) if args.via_file else None

    summary: dict[str, Any] = {"split": args.split, "data_root": str(args.data_root), "maps_root": str(args.maps_root),
                               "numpy": np.__version__, "numpy_core_shim": shim, "via_file": args.via_file,
                               "scenes": [], "failed": {}, "map_refusals": {}}
    started = time.perf_counter()
    for index, token in enumerate(loader.tokens):
        scene = loader.get_scene_from_token(token)
        record: dict[str, Any] = {"token": token, "log_name": scene.scene_metadata.log_name,
                                  "map_name": scene.scene_metadata.map_name}
        try:
            scenario = NavSimScenario(scene, map_root=str(args.maps_root), map_version=NAVSIM_MAP_VERSION)
            record["route_roadblock_ids"] = [str(r) for r in scenario.get_route_roadblock_ids()]
            cache = (metric_cache_via_file(processor, scenario, cache_dir) if cache_dir is not None
                     else metric_cache_in_memory(processor, scenario))
            record["route_roadblock_ids_corrected"] = [str(r) for r in processor._pdm_closed._route_roadblock_dict]
            record.update(score_scene(scene, scenario, cache, simulator, scorer,
                                      scene_trajectories(scene, tuple(args.offsets), common, per_token)))
            record["map_probe"] = map_probe(scenario, cache)
            for what, why in record["map_probe"]["refusals"].items():
                summary["map_refusals"].setdefault(what, why)
            human = record["trajectories"]["human"]
            print(f"[{index + 1}/{len(loader.tokens)}] {token}: {len(record['trajectories'])} trajectories, "
                  f"human NC {human['nc']:g} DAC {human['dac']:g} PDMS {human['pdms']:.3f}, "
                  f"PDM-Closed progress {record['pdm_closed']['progress_raw_m']:.2f} m", flush=True)
        except Exception as err:  # noqa: BLE001 - one refused scene must not stop the cross-check
            record["error"] = f"{type(err).__name__}: {err}"
            record["traceback"] = traceback.format_exc()
            summary["failed"][token] = record["error"]
            print(f"[{index + 1}/{len(loader.tokens)}] {token}: NAVSIM refused it: {record['error']}", flush=True)
        (args.out / f"{token}.json").write_text(json.dumps(record))
        summary["scenes"].append(token)
    summary["seconds"] = round(time.perf_counter() - started, 1)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{len(summary['scenes'])} scenes, {len(summary['failed'])} refused, {summary['seconds']} s -> {args.out}")
    return 1 if summary["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
