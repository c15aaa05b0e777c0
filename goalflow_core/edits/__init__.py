"""What-if edits of the scene the model sees: edits as data (`types`), applied to a loaded scene (`apply`), the
LiDAR of a real log edited where a box is removed, moved or added (`lidar`), and the ranking of what a plan
depends on (`sensitivity`). The demo world re-renders an edited frame itself (`goalflow_core.world.whatif`)."""
