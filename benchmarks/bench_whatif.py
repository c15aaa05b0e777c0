"""What a what-if edit costs on the demo world (the shipped demo checkpoint, 128 samples, T = 5, shadow on).

(a) One edit, from the request to the edited plan logged, per stage: apply + re-render (`LoadedScene.with_edits`:
    the edits applied, the cameras that see the changed box and the LiDAR made again by the demo world's renderer),
    encode (the edited sensors read and encoded), plan, score (every sample and the named trajectories, as a
    recording does) and rerun log (`log_replan` of the edited plan into an in-memory recording, its scene streams
    included: the sensors changed). Each run removes another agent (the nearest ones in turn), so nothing is cached
    but the recovered world. Against a baseline measured in the same run right after it: a sigma re-plan of the
    logged scene (plan, score, log without the scene streams, as the page's sigma slider does). Target: edit median
    <= 1.5 s on 2 cores.
(b) One sensitivity pass (`goalflow_viz.whatif_sensitivity.run_sensitivity`) over the default demo split's scene
    whose candidate count is nearest `--pass-edits` (about 20): total seconds and cost per edit. Target <= 30 s.

    .venv/bin/python benchmarks/bench_whatif.py                      # both, 10 runs of (a)
    .venv/bin/python benchmarks/bench_whatif.py --runs 20 --skip-pass
    .venv/bin/python benchmarks/bench_whatif.py --skip-edit --pass-edits 20
    .venv/bin/python benchmarks/bench_whatif.py --token TOKEN        # (a) on this scene (default: (b)'s scene)

Wall times on a shared machine grow with the other jobs: compare ratios measured in the same run. `cpu` is the
process CPU time over all threads (torch's included), which a loaded machine inflates much less; on an idle 2-core
machine the wall time is at least cpu / 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.edits.sensitivity import agents_in_range, candidate_edits  # noqa: E402
from goalflow_core.edits.types import RemoveAgent, SceneEdits  # noqa: E402
from goalflow_core.world.demo import ensure_default_demo_data  # noqa: E402
from goalflow_viz.data_source import DataSpec, OpenedDataset, open_dataset  # noqa: E402
from goalflow_viz.model_source import LoadedPlanner, load_planner  # noqa: E402
from goalflow_viz.planned_scene import LoadedScene, PlannedScene, open_loaded_scene  # noqa: E402
from goalflow_viz.recording.log_replan import log_replan  # noqa: E402
from goalflow_viz.recording.sinks import memory_recording  # noqa: E402
from goalflow_viz.replan import Replan  # noqa: E402
from goalflow_viz.whatif_sensitivity import route_connectors, run_sensitivity  # noqa: E402

EDIT_STAGES = ("apply_render", "encode", "plan", "score", "rerun_log", "total", "cpu")
BASELINE_STAGES = ("plan", "score", "rerun_log", "total")


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def pick_scene(opened: OpenedDataset, model: LoadedPlanner, edits: int) -> str:
    """The scene whose candidate edit count (agents in range without the path term, lights, commands) is nearest
    `edits` (ties: the first)."""
    best, best_gap = opened.dataset.tokens()[0], None
    for token in opened.dataset.tokens():
        loaded = open_loaded_scene(opened, token, model)
        count = len(candidate_edits(loaded.scene, route_connectors(loaded)))
        gap = abs(count - edits)
        if best_gap is None or gap < best_gap:
            best, best_gap = token, gap
    return best


def one_edit(loaded: LoadedScene, track: str) -> tuple[dict[str, float], PlannedScene]:
    """One RemoveAgent edit, stage by stage, the edited plan logged."""
    params = loaded.default_params(keep_denoise_steps=False)
    row: dict[str, float] = {}
    cpu = time.process_time()
    start = time.perf_counter()
    copy = loaded.with_edits(SceneEdits((RemoveAgent(track),)))
    row["apply_render"] = _ms(start)
    t = time.perf_counter()
    copy.sensors  # noqa: B018
    copy.encoding  # noqa: B018
    row["encode"] = _ms(t)
    t = time.perf_counter()
    result = copy.plan(params)
    row["plan"] = _ms(t)
    t = time.perf_counter()
    scores = copy.score(result)
    row["score"] = _ms(t)
    planned = PlannedScene(copy, result, scores)
    t = time.perf_counter()
    with memory_recording() as (rec, _data):
        log_replan(rec, Replan(planned))
    row["rerun_log"] = _ms(t)
    row["total"] = _ms(start)
    row["cpu"] = (time.process_time() - cpu) * 1e3
    return row, planned


def sigma_replan(loaded: LoadedScene, run: int) -> dict[str, float]:
    """The baseline: the logged scene re-planned with a new sigma, scored and logged into a recording that holds
    the scene already (the page's sigma slider)."""
    params = loaded.default_params(keep_denoise_steps=False, sigma=round(0.05 + 0.01 * (run % 20), 3))
    row: dict[str, float] = {}
    start = time.perf_counter()
    result = loaded.plan(params)
    row["plan"] = _ms(start)
    t = time.perf_counter()
    scores = loaded.score(result)
    row["score"] = _ms(t)
    replan = Replan(PlannedScene(loaded, result, scores))
    with memory_recording() as (rec, _data):
        log_replan(rec, replan)  # the scene streams, once (not timed)
        t = time.perf_counter()
        log_replan(rec, replan, with_scene=False)
        row["rerun_log"] = _ms(t)
    row["total"] = row["plan"] + row["score"] + row["rerun_log"]
    return row


def medians(rows: list[dict[str, float]], stages: tuple[str, ...]) -> dict[str, float]:
    return {s: float(np.median([r[s] for r in rows])) for s in stages}


def bench_edit(loaded: LoadedScene, runs: int, warmup: int) -> dict:
    tracks = [c.target for c in agents_in_range(loaded.scene)]
    assert tracks, f"scene {loaded.scene.token} has no agent within the planning range"
    loaded.sensor_editor()  # the world recovered once per scene (not part of an edit)
    edits, baselines = [], []
    for run in range(warmup + runs):
        row, _ = one_edit(loaded, tracks[run % len(tracks)])
        base = sigma_replan(loaded, run)
        if run >= warmup:
            edits.append(row)
            baselines.append(base)
    edit, base = medians(edits, EDIT_STAGES), medians(baselines, BASELINE_STAGES)
    return {"token": loaded.scene.token, "runs": runs, "edit_ms": edit, "baseline_sigma_replan_ms": base,
            "ratio_total": edit["total"] / base["total"],
            "recover_world_ms": loaded.timings_ms.get("recover_world", float("nan"))}


def bench_pass(loaded: LoadedScene) -> dict:
    params = loaded.default_params()
    cpu = time.process_time()
    report = run_sensitivity(loaded, params)
    cpu_s = time.process_time() - cpu
    seconds = [o.seconds for o in report.outcomes]
    kinds = {k: sum(o.candidate.kind == k for o in report.outcomes) for k in ("agent", "light", "command")}
    return {"token": loaded.scene.token, "edits": len(report.outcomes), "by_kind": kinds,
            "total_s": report.seconds, "baseline_s": report.baseline_seconds,
            "per_edit_median_s": float(np.median(seconds)), "per_edit_mean_s": report.per_edit_seconds,
            "cpu_s": cpu_s, "recover_world_s": loaded.timings_ms.get("recover_world", float("nan")) / 1e3,
            "top": report.headline()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--token", default=None, help="(a)'s scene (default: (b)'s)")
    parser.add_argument("--pass-edits", type=int, default=20, help="(b): the scene with about this many edits")
    parser.add_argument("--skip-edit", action="store_true")
    parser.add_argument("--skip-pass", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args()

    root = ensure_default_demo_data()
    opened = open_dataset(DataSpec(data_root=root))
    model = load_planner()
    token = pick_scene(opened, model, args.pass_edits)
    out: dict = {"data": opened.description}
    if not args.skip_edit:
        loaded = open_loaded_scene(opened, args.token or token, model)
        loaded.encoding  # noqa: B018
        out["edit"] = bench_edit(loaded, args.runs, args.warmup)
        edit, base = out["edit"]["edit_ms"], out["edit"]["baseline_sigma_replan_ms"]
        print(f"(a) one edit on {out['edit']['token']} ({args.runs} runs, medians, ms):")
        print("    " + ", ".join(f"{s} {edit[s]:.0f}" for s in EDIT_STAGES))
        print("    baseline sigma re-plan: " + ", ".join(f"{s} {base[s]:.0f}" for s in BASELINE_STAGES))
        print(f"    edit / sigma re-plan: {out['edit']['ratio_total']:.2f}x; target edit total <= 1500 ms: "
              f"{'met' if edit['total'] <= 1500 else 'NOT met'}")
    if not args.skip_pass:
        loaded = open_loaded_scene(opened, token, model)
        loaded.encoding  # noqa: B018
        out["pass"] = bench_pass(loaded)
        p = out["pass"]
        print(f"(b) sensitivity pass on {p['token']}: {p['edits']} edits {p['by_kind']}, total {p['total_s']:.1f} s "
              f"(logged plan {p['baseline_s']:.1f} s, the world recovered once {p['recover_world_s']:.1f} s), "
              f"per edit median {p['per_edit_median_s']:.2f} s, mean "
              f"{p['per_edit_mean_s']:.2f} s, CPU {p['cpu_s']:.1f} s (all threads); target <= 30 s: "
              f"{'met' if p['total_s'] <= 30 else 'NOT met'}")
        print(f"    {p['top']}")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=float))
    print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
