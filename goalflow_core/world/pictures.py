"""Make the docs pictures from demo data read back through the NAVSIM reader.

    .venv/bin/python -m goalflow_core.world.pictures docs/          # docs/demo_bev.png, docs/demo_cam_f0.png

Logs 0-1 of the default demo set (a 4-way junction with a left turn; a lane blocked by a parked car) are generated
into a temp folder (the same bytes as in the full demo set) and read with NavsimDataset. The BEV shows the
left-turn scene that turns most (map patch, boxes, LiDAR, the 4 s future); the camera picture is the busiest
scene's CAM_F0 as written.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.data.types import DrivingCommand
from goalflow_core.world.bev import draw_bev, layers_from_patch
from goalflow_core.world.demo import default_demo_config
from goalflow_core.world.generate import generate_dataset


def doc_pictures(data_root: Path, split: str) -> tuple[np.ndarray, np.ndarray]:
    """(BEV RGB of the left-turn scene turning most within 4 s, CAM_F0 RGB of the busiest scene)."""
    dataset = NavsimDataset(data_root, split, scene_filter=SceneFilter(4, 8, frame_interval=1),
                            use_index_cache=False)

    def vehicles_ahead(candidate, max_x: float) -> int:  # noqa: ANN001
        ann = candidate.current_frame.annotations
        x, y = ann.boxes_ego[:, 0], ann.boxes_ego[:, 1]
        return int(np.sum((ann.names == "vehicle") & (x > 6.0) & (x < max_x) & (np.abs(y) < 0.5 * x)))

    scenes = [dataset.load_scene(token) for token in dataset.tokens()]
    left = [sc for sc in scenes if sc.current_frame.ego.command == DrivingCommand.LEFT] or scenes
    scene = max(left, key=lambda sc: float(np.abs(sc.future_trajectory(8)[-1, 2])))  # deepest into the turn
    camera_scene = max(scenes, key=lambda sc: vehicles_ahead(sc, 35.0))
    frame = scene.current_frame
    assert scene.map is not None, scene.map_missing_reason
    patch = scene.map.query(frame.ego.pose_global, 45.0, frame.roadblock_ids)
    lidar = frame.lidar.load() if frame.lidar is not None else None
    ann = frame.annotations
    bev = draw_bev(layers_from_patch(patch), 32.0, 640, ann.boxes_ego, list(ann.names),
                   scene.future_trajectory(8), lidar)
    return bev, camera_scene.current_frame.cameras["CAM_F0"].load_image()


def main(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        config = replace(default_demo_config(), n_logs=2, rule_logs=0, workers=1)
        generate_dataset(Path(tmp), config)
        bev, cam = doc_pictures(Path(tmp), config.split)
    cv2.imwrite(str(out_dir / "demo_bev.png"), cv2.cvtColor(bev, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    cv2.imwrite(str(out_dir / "demo_cam_f0.png"), cv2.cvtColor(cam, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out_dir / 'demo_bev.png'} and {out_dir / 'demo_cam_f0.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs"))
