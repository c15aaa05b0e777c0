"""Small real-data fixtures for the viz tests: a Scene with JPEGs on disk, a MapPatch, and model outputs built
from the model contracts (real dataclasses with known values), plus a reader for recorded `.rrd` files."""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader
from shapely.geometry import LineString, Polygon, box

from goalflow_core.data.map_types import LaneElement, MapPatch
from goalflow_core.data.types import CAMERA_NAMES, Annotations, Camera, EgoState, Frame, Scene, SceneMetadata
from goalflow_core.geometry import local_to_global
from goalflow_core.model.types import GoalScores, GoalSource, PlanParams, PlanResult, SceneEncoding

IMAGE_SIZE = (160, 90)  # (width, height), 16:9
NUM_HISTORY, NUM_FUTURE = 4, 10
NUM_AGENTS = 3


def write_jpeg(path: Path, rgb: tuple[int, int, int]) -> Path:
    width, height = IMAGE_SIZE
    image = np.zeros((height, width, 3), dtype=np.uint8)
    image[:] = rgb
    image[height // 2 :, :, :] //= 2
    ok, data = cv2.imencode(".jpg", image[:, :, ::-1])
    assert ok
    path.write_bytes(data.tobytes())
    return path


def make_cameras(folder: Path) -> dict[str, Camera]:
    width, height = IMAGE_SIZE
    K = np.array([[width * 0.8, 0.0, width / 2], [0.0, width * 0.8, height / 2], [0.0, 0.0, 1.0]])
    out = {}
    for i, name in enumerate(CAMERA_NAMES):
        yaw = {"F0": 0.0, "L0": 0.95, "L1": 1.57, "L2": 2.5, "R0": -0.95, "R1": -1.57, "R2": -2.5, "B0": 3.14}[name[4:]]
        forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        rotation = np.stack([right, np.array([0.0, 0.0, -1.0]), forward], axis=1)
        out[name] = Camera(name, write_jpeg(folder / f"{name}.jpg", (40 * i % 255, 120, 200)), K, rotation,
                           np.array([1.5, 0.0, 1.6]), np.zeros(5))
    return out


def make_scene(folder: Path, token: str = "00000000000000a3") -> Scene:
    """4 history + 10 future frames driving straight at 4 m/s; three agents tracked across all frames."""
    folder.mkdir(parents=True, exist_ok=True)
    cameras = make_cameras(folder)
    current = np.array([500.0, 1000.0, 0.4])
    frames = []
    for k in range(-NUM_HISTORY + 1, NUM_FUTURE + 1):
        pose = local_to_global(np.array([2.0 * k, 0.0, 0.0]), current)
        # agents drive along x in the *current* ego frame; express them in this frame's ego frame
        agents_cur = np.array([[10.0 + 3.0 * k, 3.5, 0.8, 4.5, 2.0, 1.6, 0.0],
                               [20.0 - 1.0 * k, -3.5, 0.8, 4.5, 2.0, 1.6, np.pi],
                               [8.0, 6.0, 0.9, 0.6, 0.6, 1.8, 0.0]])
        rel = np.stack([agents_cur[:, 0] - 2.0 * k, agents_cur[:, 1], agents_cur[:, 6]], axis=1)
        boxes = agents_cur.copy()
        boxes[:, 0], boxes[:, 1], boxes[:, 6] = rel[:, 0], rel[:, 1], rel[:, 2]
        ann = Annotations(boxes, np.array(["vehicle", "vehicle", "pedestrian"], dtype=object), np.zeros((3, 3)),
                          ["t0", "t1", "t2"], ["i0", "i1", "i2"])
        frames.append(Frame(
            token=f"{k + NUM_HISTORY:016x}" if k else token,
            timestamp_us=1_620_000_000_000_000 + (k + NUM_HISTORY) * 500_000,
            ego=EgoState(pose, np.array([4.0, 0.0]), np.zeros(2), np.array([0, 1, 0, 0])),
            roadblock_ids=["1"], traffic_lights=[], annotations=ann,
            cameras=cameras if k == 0 else {}, lidar=None,
        ))
    metadata = SceneMetadata(token=token, log_name="2021.05.12.22.00.38_veh-35_01008_01518", scene_token="s",
                             map_location="us-nv-las-vegas-strip", split="mini", num_history_frames=NUM_HISTORY,
                             num_future_frames=NUM_FUTURE)
    return Scene(metadata=metadata, frames=frames)


def make_lidar(n: int = 500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = np.zeros((n, 6), dtype=np.float32)
    points[:, :2] = rng.uniform(-30, 30, (n, 2))
    points[:, 2] = rng.uniform(-0.5, 3.0, n)
    points[:, 3] = rng.uniform(0, 100, n)
    return points


def make_map_patch() -> MapPatch:
    road = box(-40, -7, 60, 7)
    lanes = tuple(
        LaneElement(id=str(10 + i), roadblock_id="1", polygon=box(-40, y0, 60, y0 + 3.5),
                    baseline=LineString([(-40, y0 + 1.75), (60, y0 + 1.75)]))
        for i, y0 in enumerate((-7.0, -3.5, 0.0, 3.5))
    )
    crosswalk = Polygon([(30, -7), (33, -7), (33, 7), (30, 7)])
    return MapPatch(location="us-nv-las-vegas-strip", radius=64.0, roadblocks={"1": road, "2": box(60, -7, 90, 7)},
                    crosswalks={"5": crosswalk}, lanes=lanes, drivable_area=road.union(box(60, -7, 90, 7)),
                    route_roadblock_ids=("1",))


def make_encoding(token: str, vocabulary_size: int = 64, seed: int = 0) -> SceneEncoding:
    import torch

    rng = np.random.default_rng(seed)
    vocabulary = np.zeros((vocabulary_size, 3), dtype=np.float32)
    vocabulary[:, 0] = rng.uniform(0, 40, vocabulary_size)
    vocabulary[:, 1] = rng.uniform(-10, 10, vocabulary_size)
    logits = rng.normal(size=vocabulary_size).astype(np.float32)
    dac = rng.normal(size=vocabulary_size).astype(np.float32)
    distance_score = logits - np.log(np.exp(logits).sum())
    dac_score = -np.log1p(np.exp(-dac))
    scores = GoalScores(vocabulary, logits, dac, distance_score.astype(np.float32), dac_score.astype(np.float32),
                        (0.1 * distance_score + 4.5 * dac_score).astype(np.float32))
    return SceneEncoding(
        token=token, bev_feature=rng.normal(size=(16, 8, 8)).astype(np.float32), bev_tokens=torch.zeros(64, 32),
        bev_semantic_logits=rng.normal(size=(7, 128, 256)).astype(np.float32),
        agent_states=np.array([[10, 3.5, 0, 4.5, 2], [20, -3.5, 3.1, 4.5, 2], [0, 0, 0, 1, 1]], np.float32),
        agent_logits=np.array([3.0, 2.0, -4.0], np.float32), env_token=torch.zeros(32), goal_scores=scores,
        ground_truth_goal=np.array([32.0, 0.0, 0.0], np.float32),
    )


def make_plan_result(num_samples: int = 6, steps: int = 2, shadow: bool = True) -> PlanResult:
    rng = np.random.default_rng(1)
    t = np.arange(1, 9, dtype=np.float32) * 4.0
    samples = np.zeros((num_samples, 8, 3), np.float32)
    samples[:, :, 0] = t
    samples[:, :, 1] = rng.normal(size=(num_samples, 1)) * np.linspace(0, 1, 8)
    chosen = samples[2]
    fields = dict(
        samples=samples, chosen_index=2, chosen=chosen, shadow=samples.mean(0) if shadow else None,
        shadow_samples=samples + 0.5 if shadow else None, used_shadow=False,
        shadow_deviation=0.4 if shadow else None, output=chosen,
        output_reason="shadow deviation 0.400 <= threshold 1.000: output the scorer's pick",
        goal_xy=np.array([31.0, 0.5], np.float32), goal_source=GoalSource.PREDICTED,
        top_k_indices=np.array([0, 1, 2, 3]), selection_scores=rng.uniform(size=num_samples).astype(np.float32),
        denoise_steps=np.stack([samples * (s / steps) for s in range(steps + 1)]),
        time_grid=np.linspace(0, 1, steps + 1).astype(np.float32),
        params=PlanParams(samples=num_samples, steps=steps, keep_denoise_steps=True),
    )
    names = {f.name for f in dataclasses.fields(PlanResult)}
    return PlanResult(**{k: v for k, v in fields.items() if k in names})


class Recording:
    """An `.rrd` read back with RrdReader: record batches per entity, and the recording's properties."""

    def __init__(self, source: Path | bytes, tmp_path: Path | None = None) -> None:
        if isinstance(source, bytes):
            assert tmp_path is not None
            path = tmp_path / "readback.rrd"
            path.write_bytes(source)
            source = path
        self.reader = RrdReader(str(source))
        self.store = self.reader.store()
        self.batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for chunk in self.store.stream().to_chunks():
            self.batches[chunk.entity_path].append(chunk.to_record_batch())

    @property
    def entity_paths(self) -> set[str]:
        return set(self.batches)

    def column(self, entity: str, name: str) -> list:
        """Every row's value of column `name` on `entity` (rows without it are skipped), in stream order."""
        out = []
        for batch in self.batches[entity]:
            if name in batch.schema.names:
                out.extend(v for v in batch.column(name).to_pylist() if v is not None)
        return out

    def last(self, entity: str, name: str):
        values = self.column(entity, name)
        assert values, f"{entity} has no {name}; columns: {[b.schema.names for b in self.batches[entity]]}"
        return values[-1]

    def timeline_values(self, timeline: str) -> set:
        out = set()
        for batches in self.batches.values():
            for batch in batches:
                if timeline in batch.schema.names:
                    out.update(v for v in batch.column(timeline).to_pylist() if v is not None)
        return out

    def properties(self) -> dict:
        out = {}
        for batch in self.batches.get("/__properties/goalflow", []):
            for name in batch.schema.names:
                if not name.startswith("rerun."):
                    value = batch.column(name).to_pylist()[0]
                    out[name] = value[0] if isinstance(value, list) and len(value) == 1 else value
        return out

    def recording_name(self) -> str | None:
        for batch in self.batches.get("/__properties", []):
            if "RecordingInfo:name" in batch.schema.names:
                value = batch.column("RecordingInfo:name").to_pylist()[0]
                return value[0] if isinstance(value, list) else value
        return None


def run_cli(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    """Run the real console entry point with `args`; (exit code, stdout, stderr)."""
    import sys

    from goalflow_viz import cli

    monkeypatch.setattr(sys, "argv", ["goalflow-viz", *args])
    code = 0
    try:
        cli.main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err
