"""The demo world's sensors for an edited frame: the same renderer and ray caster that wrote the log draw the edited
agents, so the model sees exactly what that world would have shown.

How the world is recovered for a log on disk: the data root names the generator's config (`world_generation.json`,
written by `generate_dataset`; the default split's `demo_complete.json` holds it too). The config plans the dataset
(`plan_dataset`) and so names the log's layout, scenario and seed; the scenario is simulated again (deterministic in
its seed) up to the scene's current frame. The recovered frame must match the log: its token, and every annotated
agent's track and box. Otherwise the log is treated as a real one (`LoggedSensorEditor`) and the page says why.

The LiDAR's noise is drawn from one generator per log, frame after frame, and each frame draws as many values as it
has points: the generator is brought to the current frame by drawing the counts the log's own PCD files hold.
"""

from __future__ import annotations

import functools
import json
import time
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from goalflow_core.data.index import load_log_pickle
from goalflow_core.data.pcd import read_pcd_points
from goalflow_core.data.types import Scene
from goalflow_core.data.writer import deterministic_token, encode_jpeg
from goalflow_core.edits.apply import CurrentFrameChange, SensorEdit, SensorEditor
from goalflow_core.edits.lidar import LoggedSensorEditor
from goalflow_core.geometry import boxes_global_to_local, wrap_angle
from goalflow_core.world.generate import (
    WORLD_CONFIG_FILE,
    FrameSnapshot,
    GenerationConfig,
    LogSpec,
    frame_annotations,
    plan_dataset,
    setup_scenario,
    simulate,
)
from goalflow_core.world.lidar import cast_lidar
from goalflow_core.world.render import in_frustum, render_camera
from goalflow_core.world.rig import LidarConfig, camera_rig, image_size_for_width
from goalflow_core.world.scene import StaticScenery, frame_geometry
from goalflow_core.world.traffic import VEHICLE_COLOURS, Agent

DEMO_MARKER_FILE = "demo_complete.json"
RE_RENDERED = "cameras and LiDAR re-rendered by the demo world"


def config_from_dict(content: dict) -> GenerationConfig:
    """A GenerationConfig from its JSON form (`dataclasses.asdict`); keys it does not know are ignored."""
    known = set(GenerationConfig.__dataclass_fields__)
    values = {k: v for k, v in content.items() if k in known}
    if isinstance(values.get("lidar"), dict):
        lidar = values["lidar"]
        values["lidar"] = LidarConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in lidar.items()
                                         if k in LidarConfig.__dataclass_fields__})
    return GenerationConfig(**values)


def candidate_configs(data_root: Path, split: str) -> list[GenerationConfig]:
    """The generator configs a data root may have been written with, most specific first."""
    from goalflow_core.world.demo import default_demo_config

    found: list[GenerationConfig] = []
    for name, key in ((WORLD_CONFIG_FILE, None), (DEMO_MARKER_FILE, "config")):
        path = Path(data_root) / name
        if not path.is_file():
            continue
        try:
            content = json.loads(path.read_text())
            found.append(config_from_dict(content[key] if key else content))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    default = default_demo_config()
    if found and split == default.split and default not in found:
        found.append(default)  # a default split written before its marker named `rule_logs`
    return [c for c in found if c.split == split]


@dataclass
class RecoveredLog:
    """One demo log, simulated again: its spec, scenery and world snapshots, and its LiDAR point counts.

    Attributes:
        config / spec: how the log was generated. scenery: its layout's static geometry.
        snapshots: the world at each of the log's frames (global frame). frame_tokens: the log's frame tokens.
        lidar_counts: points of each frame's logged cloud (the LiDAR noise draws as many values).
    """

    config: GenerationConfig
    spec: LogSpec
    scenery: StaticScenery
    snapshots: list[FrameSnapshot]
    frame_tokens: list[str]
    lidar_counts: list[int]

    def lidar_rng(self, frame_index: int) -> np.random.Generator:
        """The log's LiDAR noise generator as it stood when frame `frame_index` was cast."""
        rng = np.random.default_rng([self.spec.seed, 17])
        for count in self.lidar_counts[:frame_index]:
            rng.normal(0.0, self.config.lidar.range_noise_std, count)
            rng.uniform(0.85, 1.15, count)
        return rng


def recover_log(data_root: Path, split: str, scene: Scene) -> tuple[RecoveredLog | None, str]:
    """The demo log `scene` comes from, simulated again and checked against the log; (None, why not) otherwise."""
    configs = candidate_configs(data_root, split)
    if not configs:
        return None, f"{data_root} names no demo-world generator config ({WORLD_CONFIG_FILE})"
    log_name = scene.metadata.log_name
    frames = load_log_pickle(Path(data_root) / "navsim_logs" / split / f"{log_name}.pkl")
    tokens = [str(f["token"]) for f in frames]
    current = scene.current_frame
    if current.token not in tokens:
        return None, f"frame {current.token} is not in log {log_name}"
    index = tokens.index(current.token)
    for config in configs:
        spec = _planned_logs(config).get(log_name)
        if spec is None or deterministic_token(f"{config.seed}/{log_name}/frame/{index}") != current.token:
            continue
        layout = spec.layout.build()
        snapshots = simulate(setup_scenario(layout, spec), index + 1)
        if not _matches(snapshots[index], scene):
            continue
        sensor_root = Path(data_root) / "sensor_blobs" / split
        counts = [len(read_pcd_points(sensor_root / str(f["lidar_path"]))) for f in frames[:index]]
        return RecoveredLog(config, spec, StaticScenery.of(layout), snapshots, tokens, counts), ""
    return None, f"log {log_name} is not one the demo world's generator writes with the config its data root names"


@functools.lru_cache(maxsize=4)
def _planned_logs(config: GenerationConfig) -> dict[str, LogSpec]:
    """log name -> LogSpec of a config (planning builds every layout: about 2 s, so it is kept)."""
    return {spec.log_name: spec for spec in plan_dataset(config)[1]}


def _matches(snapshot: FrameSnapshot, scene: Scene) -> bool:
    boxes, _, _, tracks = frame_annotations(snapshot)
    ann = scene.current_frame.annotations
    if list(ann.track_tokens) != tracks or boxes.shape != ann.boxes_ego.shape:
        return False
    yaw_gap = wrap_angle(boxes[:, 6] - ann.boxes_ego[:, 6])  # the log wraps yaw, the world need not
    return (bool(np.allclose(boxes[:, :6], ann.boxes_ego[:, :6], atol=1e-6)) and bool(np.all(np.abs(yaw_gap) < 1e-6))
            and bool(np.allclose(snapshot.ego_pose, scene.current_frame.ego.pose_global, atol=1e-6)))


def _placed_agent(track: str, box: np.ndarray, name: str, known: dict[str, Agent]) -> Agent:
    pose = np.array([box[0], box[1], box[6]], dtype=np.float64)
    if track in known:  # the world's own agent, drawn as it is (kind, colour), where the edit puts it
        return replace(known[track], pose=pose, active=True)
    colour = VEHICLE_COLOURS[zlib.crc32(track.encode()) % len(VEHICLE_COLOURS)]  # the same car, the same colour
    return Agent(track, name, "car", np.array(box[3:6], dtype=np.float64), colour, pose)


@dataclass
class DemoWorldSensors:
    """The sensor editor of a recovered demo log: the LiDAR of the current frame cast again, and every camera that
    sees a changed box (or all of them when the ego moved) rendered again; the other cameras cannot differ from
    their logged images, which they keep.

    Attributes:
        cameras: render only these cameras (e.g. `model.features.STRIP_CAMERAS`, the ones the model reads, for a
            sensitivity pass whose copies are never shown); the others keep their logged images. None: all eight.
        timings_ms: the last edit's "cameras" and "lidar" milliseconds.
    """

    log: RecoveredLog
    frame_index: int
    timings_ms: dict[str, float] = field(default_factory=dict)
    cameras: tuple[str, ...] | None = None

    def only_cameras(self, names: tuple[str, ...]) -> DemoWorldSensors:
        return replace(self, cameras=tuple(names), timings_ms={})

    def edit_sensors(self, scene: Scene, change: CurrentFrameChange) -> SensorEdit:
        if not change.changes_sensors:  # a light edit: the demo world draws no traffic lights
            return SensorEdit(dict(scene.current_frame.cameras), None, "sensors as logged: the demo world draws no "
                                                                       "traffic lights")
        start = time.perf_counter()
        snapshot = self.log.snapshots[self.frame_index]
        known = {a.token: a for a in snapshot.agents}
        agents = [a for a in snapshot.agents if a.token not in change.removed_tracks and a.token not in change.placed]
        agents += [_placed_agent(t, box, change.names.get(t, "vehicle"), known) for t, box in change.placed.items()]
        pose = np.array(change.ego_pose_global, dtype=np.float64)
        config = self.log.config
        geometry = frame_geometry(self.log.scenery, agents, pose)
        frame = scene.current_frame
        width, height = image_size_for_width(config.image_width)
        rig = camera_rig(config.image_width)
        changed = changed_spheres(change, known)
        cameras = dict(frame.cameras)
        for name, camera in frame.cameras.items():
            if name not in rig or (self.cameras is not None and name not in self.cameras):
                continue
            # A camera that sees none of the changed boxes draws exactly the logged image (everything it draws is
            # in its frustum), so its logged file stands; a moved ego changes every view.
            if change.ego_moved or in_frustum(changed, rig[name], width, height).any():
                image = render_camera(geometry, rig[name], width, height)
                cameras[name] = replace(camera, image_bytes=encode_jpeg(image, config.jpeg_quality))
        self.timings_ms["cameras"] = (time.perf_counter() - start) * 1e3
        start = time.perf_counter()
        points = cast_lidar(geometry, config.lidar, self.log.lidar_rng(self.frame_index))
        lidar = None if frame.lidar is None else replace(frame.lidar, points=points, ego_from_lidar=np.eye(4))
        self.timings_ms["lidar"] = (time.perf_counter() - start) * 1e3
        return SensorEdit(cameras, lidar, RE_RENDERED)


def changed_spheres(change: CurrentFrameChange, known: dict[str, Agent]) -> np.ndarray:
    """(K, 4) bounding spheres (ego-frame centre, radius) of every box an edit takes away or puts in the frame:
    removed agents (as the world has them, in or out of annotation range), placed ones and where they were."""
    boxes = [*change.removed.values(), *change.placed.values(), *change.moved_from.values()]
    boxes += [known[t].box() for t in change.removed_tracks if t in known and t not in change.removed]
    if not boxes:
        return np.zeros((0, 4))
    local = boxes_global_to_local(np.array(boxes), change.ego_pose_global)
    radius = 0.5 * np.linalg.norm(local[:, 3:6], axis=1) + 0.3
    return np.stack([local[:, 0], local[:, 1], local[:, 2], radius], axis=1)


def sensor_editor_for(data_root: Path, split: str, scene: Scene) -> tuple[SensorEditor, str]:
    """The demo world's renderer when `scene` is a demo log it can recover, else LiDAR edits of the logged cloud;
    and one line saying which (and, for a log, why it is not re-rendered)."""
    try:
        log, reason = recover_log(data_root, split, scene)
    except (OSError, ValueError, KeyError) as exc:
        log, reason = None, f"the demo world could not be recovered ({exc})"
    if log is None:
        return LoggedSensorEditor(), f"real log: cameras not edited, LiDAR edited ({reason})"
    return DemoWorldSensors(log, log.frame_tokens.index(scene.current_frame.token)), f"demo world: {RE_RENDERED}"
