"""The embedded procedural driving world: it writes real OpenScene/NAVSIM logs and nuPlan GPKG maps.

Modules (one job each):
    polyline    pure polyline math (arc length, offsets, projection, Hermite, arcs)
    layouts     road layouts -> lane graph, map polygons, scenery (curbs, sidewalks, buildings, poles, ...)
    traffic     IDM vehicles, pedestrians, cyclists, static obstacles, protected signal phases
    expert      the ego: route, reference path (lane changes, nudges), IDM speed, OpenScene's driving command
    rig         the 8 nuPlan cameras and the LiDAR
    scene       per-frame sensor geometry in the ego frame (shared by render and lidar)
    render      OpenCV camera rasteriser (painter's order, near-plane clipping)
    lidar       vectorised ray casting
    map_export  layouts -> nuPlan GPKG layers
    generate    scenarios -> logs + map through goalflow_core.data.writer
    demo        ensure_default_demo_data(): the per-user default split "demo"
    bev, pictures  cv2 BEV drawing and the docs pictures

Entry points: `ensure_default_demo_data() -> Path`, `default_demo_root()`, `generate_dataset(root, GenerationConfig)`.
"""

from __future__ import annotations

from goalflow_core.world.demo import DEMO_SPLIT, default_demo_root, ensure_default_demo_data

__all__ = ["DEMO_SPLIT", "default_demo_root", "ensure_default_demo_data"]
