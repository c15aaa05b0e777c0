"""GoalFlow training and evaluation on NAVSIM-format data (the procedural demo world or real OpenScene logs).

Modules: `vocabulary` (k-means goal vocabulary), `labels` (distance-score targets, DAC labels), `dataset`
(per-token feature/target cache), `losses` (Hungarian agent loss, BEV CE, stage losses), `stages` (the three
official stages + the ego-status MLP baseline, with resumable training state), `train` (the whole pipeline),
`baselines` (constant velocity, ego-status MLP) and `evaluate` (the paper-shaped tables).
This package never imports rerun, viser or typer.
"""
