"""Our NAVSIM v2.2 EPDMS against NAVSIM v2.2's own, scene by scene (v2.2 cross-check, half 2 of 2).

Reads the per-scene JSON scripts/navsim_v22_crosscheck.py wrote with NAVSIM v2.2's code, loads the same split with
our reader (NavsimDataset with the harness's scene filter: 4 history, 10 future frames, frame_interval 1), scores the
same trajectories through our one scoring path (build_scoring_context + score_plan with MetricsConfig(version=
"v2.2"), human filter on and off) and prints, per trajectory name and filter, how many scenes flip each sub-metric
and the largest |dEP| and |dEPDMS|. EC: the plan of the same name in the scene NAVSIM paired it with
(previous_token), when we scored that scene too. A developer tool run with the PROJECT's venv; nothing in the
package or the tests imports it.

    .venv/bin/python scripts/crosscheck_v22_compare.py --data-root /tmp/v22_data --split demo \\
        --json /tmp/v22_crosscheck [--maps-root DIR] [--names human constant_velocity] [--report out.json]
        [--traffic auto|log_replay|reactive]

--traffic auto (default) reads the harness's `traffic_agents` ("reactive" for a --reactive run) and scores with
MetricsConfig(traffic="reactive") there: each trajectory (and the human of the filter) then gets its own IDM
rollout, and the EP reference compared is PDM-Closed's under that candidate's traffic.

Also printed per scene kind: the EP reference (PDM-Closed's raw progress x NC*DAC*DDC*TLC, ours against the one
NAVSIM scored beside the candidate), the scenes where they differ and our PDM-Closed's max pose distance from
NAVSIM's there, |dEP| with NAVSIM's reference put in place of ours (isolating the scorer from PDM-Closed), and the
max distance between our and NAVSIM's simulated poses.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.metrics.pdm import MetricsConfig, PreviousPlan, reactive_reference_progress
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.metrics.v2.epdms import pairwise_progress_v2
from goalflow_core.metrics.v2.extended_comfort import observation_interval_s

DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")
CONTINUOUS = ("ep", "epdms")
FILTERS = {"filter_on": MetricsConfig(version="v2.2"), "filter_off": MetricsConfig(version="v2.2", human_filter="off")}


def same(a: float, b: float) -> bool:
    """Equal, NaN equal to NaN."""
    a, b = float(a), float(b)
    return (math.isnan(a) and math.isnan(b)) or a == b


def load_records(folder: Path) -> list[dict[str, Any]]:
    """The harness's per-scene JSON (summary.json and failed scenes left out), by log and start time."""
    records = []
    for path in sorted(folder.glob("*.json")):
        if path.name == "summary.json":
            continue
        record = json.loads(path.read_text())
        if "trajectories" in record and "error" not in record:
            records.append(record)
    return sorted(records, key=lambda r: (r["log_name"], r["start_time_s"]))


def compare(args: argparse.Namespace) -> dict[str, Any]:
    dataset = NavsimDataset(Path(args.data_root), args.split, maps_root=args.maps_root,
                            scene_filter=SceneFilter(frame_interval=1))
    known = set(dataset.tokens())
    records = load_records(Path(args.json))
    traffic = args.traffic
    if traffic == "auto":
        kinds = {r.get("traffic_agents", "non_reactive") for r in records}
        traffic = "reactive" if kinds == {"reactive"} else "log_replay"
    filters = {label: dataclasses.replace(config, traffic=traffic) for label, config in FILTERS.items()}
    flips: list[dict[str, Any]] = []
    stats: dict[str, dict[str, Any]] = {}
    plans: dict[tuple[str, str], PreviousPlan] = {}  # (token, name) -> our simulated states there
    starts: dict[str, int] = {}
    reference_diffs, pose_diffs, missing = [], [], []
    reference_scenes: dict[str, dict[str, float]] = {}
    ep_with_their_reference = 0.0
    for record in records:
        token = record["token"]
        if token not in known:
            missing.append(token)
            continue
        scene = dataset.load_scene(token)
        starts[token] = scene.current_frame.timestamp_us
        context = build_scoring_context(scene, filters["filter_on"])
        contexts = {"filter_on": context, "filter_off": dataclasses.replace(context, config=filters["filter_off"])}
        for name, theirs in record["trajectories"].items():
            if args.names and name not in args.names or not theirs.get("valid", True) or "filter_on" not in theirs:
                continue
            poses = np.asarray(theirs["poses"], dtype=np.float64)
            previous_token = theirs["filter_on"].get("previous_token")
            previous = None
            if previous_token is not None and (previous_token, name) in plans:
                interval = observation_interval_s(starts[token], starts[previous_token])
                previous = dataclasses.replace(plans[(previous_token, name)], interval_s=interval)
            for label, ctx in contexts.items():
                plan = score_plan(ctx, {name: poses}, previous_plan=previous)
                ours = plan.row(name)
                key = f"{name}/{label}"
                entry = stats.setdefault(key, {"count": 0, "flips": {m: 0 for m in DISCRETE},
                                               "max_abs_diff": {m: 0.0 for m in CONTINUOUS},
                                               "ec_without_predecessor": 0})
                entry["count"] += 1
                if previous_token is not None and previous is None:
                    entry["ec_without_predecessor"] += 1
                for metric in DISCRETE:
                    if not same(ours[metric], theirs[label][metric]):
                        entry["flips"][metric] += 1
                        flips.append({"token": token, "name": name, "filter": label, "metric": metric,
                                      "ours": ours[metric], "navsim": theirs[label][metric],
                                      "why": plan.why_failed(name)})
                for metric in CONTINUOUS:
                    a, b = float(ours[metric]), float(theirs[label][metric])
                    if not (math.isnan(a) and math.isnan(b)):
                        entry["max_abs_diff"][metric] = max(entry["max_abs_diff"][metric], abs(a - b))
                if label == "filter_on":
                    plans[(token, name)] = PreviousPlan.of(plan.scores.states, 0, 0.5)
                    navsim_reference = theirs["pdm_closed_scored_with_it"]
                    ref = navsim_reference["progress_raw_m"] * navsim_reference["multiplier"]
                    our_ref = context.reference_progress_m
                    per_candidate = reactive_reference_progress(plan.scores.states, context.scene_context,
                                                                context.config)
                    if per_candidate is not None:
                        our_ref = float(per_candidate[0])
                    if our_ref is not None:
                        reference_diffs.append(abs(our_ref - ref))
                        if abs(our_ref - ref) > 1e-4 and token not in reference_scenes:
                            theirs_poses = np.asarray(record["pdm_closed"]["poses"], dtype=np.float64)
                            ours_poses = np.asarray(context.reference.poses, dtype=np.float64)
                            reference_scenes[token] = {
                                "ours_m": our_ref, "navsim_m": ref,
                                "max_pose_diff_m": float(np.abs(theirs_poses[:, :2] - ours_poses[:, :2]).max())}
                    scores = plan.scores
                    raw_multiplier = np.array([ours[m] for m in ("nc", "dac", "ddc", "tlc")]).prod()
                    if not ours["rescued"]:
                        ep_theirs_ref = pairwise_progress_v2(scores.ep_raw_m[:1], np.array([raw_multiplier]), ref)
                        ep_with_their_reference = max(ep_with_their_reference,
                                                      abs(float(ep_theirs_ref[0]) - theirs[label]["ep"]))
                    simulated = np.asarray(theirs.get("simulated_poses") or [], dtype=np.float64)
                    if simulated.shape == plan.scores.states.poses[0].shape:
                        pose_diffs.append(float(np.abs(simulated[:, :2] - plan.scores.states.poses[0, :, :2]).max()))
    return {"scenes": len(records), "traffic": traffic, "missing_in_our_split": missing, "stats": stats, "flips": flips,
            "max_abs_reference_progress_diff_m": max(reference_diffs, default=None),
            "reference_differs": reference_scenes, "max_abs_ep_diff_with_navsim_reference": ep_with_their_reference,
            "max_abs_simulated_xy_diff_m": max(pose_diffs, default=None)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", required=True)
    parser.add_argument("--split", required=True)
    parser.add_argument("--maps-root", default=None)
    parser.add_argument("--json", required=True, help="the harness's output folder")
    parser.add_argument("--names", nargs="*", default=["human", "constant_velocity"],
                        help="trajectory names to compare (none given: all)")
    parser.add_argument("--report", default=None, help="write the full comparison here (JSON)")
    parser.add_argument("--show", type=int, default=20, help="flips to print")
    parser.add_argument("--traffic", choices=("auto", "log_replay", "reactive"), default="auto",
                        help="our traffic policy (auto: the harness's, from its JSON)")
    args = parser.parse_args(argv)
    result = compare(args)
    print(f"scenes: {result['scenes']} (not in our split: {len(result['missing_in_our_split'])}), traffic "
          f"{result['traffic']}")
    for key, entry in sorted(result["stats"].items()):
        flipped = ", ".join(f"{m} {n}" for m, n in entry["flips"].items() if n) or "none"
        diffs = ", ".join(f"{m} {v:.2e}" for m, v in entry["max_abs_diff"].items())
        print(f"{key}: {entry['count']} scored; flips: {flipped}; max |d| {diffs}; EC predecessor not scored by "
              f"us: {entry['ec_without_predecessor']}")
    print(f"max |d EP reference| {result['max_abs_reference_progress_diff_m']} m; max |d simulated xy| "
          f"{result['max_abs_simulated_xy_diff_m']} m; max |d EP| with NAVSIM's reference "
          f"{result['max_abs_ep_diff_with_navsim_reference']:.2e}")
    print(f"scenes whose EP reference differs by > 1e-4 m: {len(result['reference_differs'])}")
    for token, entry in list(result["reference_differs"].items())[: args.show]:
        print(f"  {token}: PDM-Closed progress x multipliers ours {entry['ours_m']:.3f} m, NAVSIM "
              f"{entry['navsim_m']:.3f} m; max pose distance {entry['max_pose_diff_m']:.3f} m")
    for flip in result["flips"][: args.show]:
        print(f"  {flip['token']} {flip['name']} {flip['filter']}: {flip['metric']} ours {flip['ours']} NAVSIM "
              f"{flip['navsim']} ({flip['why']})")
    if args.report:
        Path(args.report).write_text(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
