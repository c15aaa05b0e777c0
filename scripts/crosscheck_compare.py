"""Our PDM score against NAVSIM v1.1's, scene by scene (cross-check harness, half 2 of 2).

Reads the per-scene JSON that scripts/navsim_crosscheck.py wrote with NAVSIM's own code, loads the same split with
our reader (goalflow_core.data.openscene.NavsimDataset), scores the very same trajectories with goalflow_core.metrics
and prints, per variant, how many trajectories disagree on each sub-metric and the largest |dPDMS|. A developer
tool run with the PROJECT's venv; nothing in the package or the tests imports it.

How to run (after scripts/navsim_crosscheck.py, see its docstring):

    .venv/bin/python scripts/crosscheck_compare.py --data-root /tmp/crosscheck_data --split demo \\
        --json /tmp/crosscheck [--maps-root DIR] [--report /tmp/crosscheck/compare.json] [--show 20]

Variants (ours; NAVSIM's numbers are always those in the JSON):
- shipped:     score_trajectories(..., MetricsConfig(state_mode="lqr_bicycle")) on scene_context_from_scene with
               our route lanes and centerline, EP as score_trajectories gives it without a reference (each
               trajectory normalised by its own progress: the convention before the PDM-Closed reference);
- navsim_ep:   the same sub-metrics and raw progress, EP normalised by NAVSIM's PDM-Closed from the JSON:
               EP_i = p_i*m_i / max(p_pdm*m_pdm, p_i*m_i) if that max > 5 m else (1 if m_i > 0 else 0), m = NC*DAC;
- navsim_line: our scorer on NAVSIM's centerline and route lane ids (from the JSON), EP as in navsim_ep. This one
               isolates the scorer from our route / centerline code;
- score_plan:  our one scoring path end to end (goalflow_core.metrics.scoring.build_scoring_context + score_plan:
               our PDM-Closed port as the EP reference), when that module is importable.
Mismatch: a discrete sub-metric (NC, DAC, DDC, TTC, C) that differs at all, EP or PDMS that differ by more than
--tol. For score_plan also the failing sub-metrics as TrajectoryMetrics.failing_metrics names them (the rule
why_failed and triage classify by) against the ones NAVSIM scores below 1 (NC, DAC, TTC, C; DDC is not part of the
v1.1 PDMS, so neither side counts it). Also printed: max |d raw progress|, max distance between our and NAVSIM's
simulated (LQR + bicycle) poses, the scenes whose human trajectory gets DAC = 0 under NAVSIM and under us, and, when
goalflow_core.metrics.pdm_closed exists, PDM-Closed per scene (ours vs NAVSIM's): max pose distance over the 41
poses at 0..4 s, max heading difference, raw progress difference, and how far NAVSIM's centerline runs from ours.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.metrics import MetricsConfig, build_scene_context, given_centerline, score_trajectories
from goalflow_core.metrics.observation import observation_from_scene

DISCRETE = ("nc", "dac", "ddc", "ttc", "c")
CONTINUOUS = ("ep", "pdms")
METRICS = DISCRETE + CONTINUOUS
# TrajectoryMetrics.failing_metrics' row keys -> the JSON's keys; v1.1 leaves DDC out of the PDMS and of the failures
FAILING_KEYS = {"nc": "nc", "dac": "dac", "ttc": "ttc", "comfort": "c"}
NAVSIM_MAP_RADIUS_M = 100.0  # MetricCacheProcessor._map_radius
PDM_CLOSED_RADIUS_M = 200.0  # route lanes for our PDM-Closed (NAVSIM reads the whole map)
CENTERLINE_COMPARE_M = 60.0  # compare centerlines over the first metres ahead (NAVSIM's runs much further)


def optional_module(name: str) -> Any:
    """A goalflow_core module that other work is still adding (None until it exists)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


# ------------------------------------------------------------------------------------------------ scoring
def navsim_ep(progress: np.ndarray, multiplier: np.ndarray, reference_m: float, threshold_m: float) -> np.ndarray:
    """EP of each trajectory scored beside one reference (PDMScorer._aggregate_scores on the pair)."""
    own = progress * multiplier
    best = np.maximum(own, reference_m)
    ratio = np.divide(own, best, out=np.zeros_like(own), where=best > 0)
    return np.where(best > threshold_m, ratio, np.where(multiplier > 0, 1.0, 0.0))


def table(metrics: Any, ep: np.ndarray | None, config: MetricsConfig) -> dict[str, np.ndarray]:
    """Our sub-metrics as arrays keyed like the JSON; PDMS recomputed when EP is replaced."""
    out = {"nc": metrics.nc, "dac": metrics.dac, "ddc": metrics.ddc, "ttc": metrics.ttc, "c": metrics.comfort,
           "ep": metrics.ep, "pdms": metrics.pdms, "progress_raw_m": metrics.ep_raw_m,
           "simulated_poses": metrics.states.poses}
    if ep is not None:
        weights = config.progress_weight + config.ttc_weight + config.comfort_weight
        weighted = (config.progress_weight * ep + config.ttc_weight * metrics.ttc
                    + config.comfort_weight * metrics.comfort) / weights
        out.update(ep=ep, pdms=metrics.nc * metrics.dac * weighted)
    return out


def score_scene(scene: Any, record: dict[str, Any], names: list[str], poses: np.ndarray, map_radius: float,
                config: MetricsConfig) -> dict[str, dict[str, np.ndarray]]:
    frame = scene.current_frame
    patch = scene.map.query(frame.ego.pose_global, map_radius, frame.roadblock_ids)
    observation = observation_from_scene(scene)
    ego = frame.ego
    context = build_scene_context(patch, observation, ego.velocity_ego, ego.acceleration_ego)
    reference_m = record["pdm_closed"]["progress_raw_m"] * record["pdm_closed"]["multiplier"]
    shipped = score_trajectories(poses, context, config)
    multiplier = shipped.nc * shipped.dac
    variants = {
        "shipped": table(shipped, None, config),
        "navsim_ep": table(shipped, navsim_ep(shipped.ep_raw_m, multiplier, reference_m,
                                              config.progress_distance_threshold), config),
    }
    line = shapely.LineString(np.asarray(record["centerline"], dtype=np.float64)[:, :2])
    navsim_context = build_scene_context(patch, observation, ego.velocity_ego, ego.acceleration_ego,
                                         centerline=given_centerline(line),
                                         route_lane_ids=frozenset(record["route_lane_ids"]))
    on_line = score_trajectories(poses, navsim_context, config)
    variants["navsim_line"] = table(on_line, navsim_ep(on_line.ep_raw_m, on_line.nc * on_line.dac, reference_m,
                                                       config.progress_distance_threshold), config)
    scoring = optional_module("goalflow_core.metrics.scoring")
    if scoring is not None:
        plan_context = scoring.build_scoring_context(scene, config)
        plan = scoring.score_plan(plan_context, dict(zip(names, poses, strict=True)))
        order = [plan.named[name] for name in names]
        s = plan.scores
        variants["score_plan"] = {
            "nc": s.nc[order], "dac": s.dac[order], "ddc": s.ddc[order], "ttc": s.ttc[order],
            "c": s.comfort[order], "ep": s.ep[order], "pdms": s.pdms[order], "progress_raw_m": s.ep_raw_m[order],
            "simulated_poses": s.states.poses[order],
            "failing": [sorted(FAILING_KEYS[m] for _, m, _ in s.failing_metrics(row)) for row in order]}
    return variants


# ------------------------------------------------------------------------------------------------ PDM-Closed
def pdm_closed_row(scene: Any, record: dict[str, Any], config: MetricsConfig) -> dict[str, Any] | None:
    """Our PDM-Closed against NAVSIM's for one scene; None while goalflow_core.metrics.pdm_closed is missing."""
    module = optional_module("goalflow_core.metrics.pdm_closed")
    if module is None:
        return None
    frame = scene.current_frame
    scoring = optional_module("goalflow_core.metrics.scoring")
    try:
        if scoring is not None:  # the reference exactly as our scoring path builds and scores it
            context = scoring.build_scoring_context(scene, config)
            reference, ours_progress = context.reference, context.reference_scores.ep_raw_m[0]
        else:
            patch = scene.map.query(frame.ego.pose_global, PDM_CLOSED_RADIUS_M, frame.roadblock_ids)
            reference = module.pdm_closed_reference_from_scene(scene, patch)
            ours_progress = np.nan
    except Exception as err:  # noqa: BLE001 - report the scene, keep comparing the others
        return {"token": record["token"], "error": f"{type(err).__name__}: {err}"}
    ours, theirs = np.asarray(reference.poses, dtype=np.float64), np.asarray(record["pdm_closed"]["poses"])
    n = min(len(ours), len(theirs))
    gap = np.hypot(*(ours[:n, :2] - theirs[:n, :2]).T)
    dyaw = np.abs(np.angle(np.exp(1j * (ours[:n, 2] - theirs[:n, 2]))))
    navsim_line = np.asarray(record["centerline"], dtype=np.float64)[:, :2]
    ahead = navsim_line[(navsim_line[:, 0] > -5.0) & (np.hypot(*navsim_line.T) < CENTERLINE_COMPARE_M)]
    our_line = reference.centerline.line
    centerline_gap = float(shapely.distance(shapely.points(ahead), our_line).max()) if len(ahead) else np.nan
    return {"token": record["token"], "max_pose_m": float(gap.max()), "argmax_step": int(gap.argmax()),
            "max_heading_rad": float(dyaw.max()), "progress_ours_m": float(ours_progress),
            "progress_navsim_m": float(record["pdm_closed"]["progress_raw_m"]),
            "d_progress_m": float(ours_progress - record["pdm_closed"]["progress_raw_m"]),
            "centerline_gap_m": centerline_gap,
            "route_same": sorted(map(str, reference.route_lane_ids)) == sorted(record["route_lane_ids"])}


# ------------------------------------------------------------------------------------------------ report
@dataclass
class Tally:
    """Mismatches of one variant over all scenes."""

    trajectories: int = 0
    mismatches: dict[str, int] = field(default_factory=lambda: dict.fromkeys(METRICS, 0))
    max_abs: dict[str, float] = field(default_factory=lambda: dict.fromkeys(METRICS + ("progress_raw_m",), 0.0))
    max_state_m: float = 0.0
    human_dac0: list[str] = field(default_factory=list)
    examples: list[str] = field(default_factory=list)
    failing_checked: int = 0  # trajectories whose failing_metrics were compared (score_plan only)
    failing_mismatches: int = 0

    def add(self, token: str, names: list[str], ours: dict[str, np.ndarray], theirs: dict[str, dict[str, Any]],
            tol: float) -> None:
        self.trajectories += len(names)
        for i, name in enumerate(names):
            ref = theirs[name]
            bad = []
            for key in METRICS:
                delta = abs(float(ours[key][i]) - float(ref[key]))
                self.max_abs[key] = max(self.max_abs[key], delta)
                if delta > (tol if key in CONTINUOUS else 1e-9):
                    self.mismatches[key] += 1
                    bad.append(f"{key} {float(ours[key][i]):.3f}/{float(ref[key]):.3f}")
            self.max_abs["progress_raw_m"] = max(self.max_abs["progress_raw_m"],
                                                 abs(float(ours["progress_raw_m"][i]) - ref["progress_raw_m"]))
            sim = np.asarray(ref["simulated_poses"])[:, :2]
            n = min(len(sim), ours["simulated_poses"].shape[1])
            self.max_state_m = max(self.max_state_m,
                                   float(np.hypot(*(ours["simulated_poses"][i, :n, :2] - sim[:n]).T).max()))
            if name == "human" and float(ours["dac"][i]) == 0.0:
                self.human_dac0.append(token)
            if "failing" in ours:  # the sub-metrics why_failed / triage name, against NAVSIM's values below 1
                navsim_failing = sorted(key for key in FAILING_KEYS.values() if float(ref[key]) < 1.0)
                self.failing_checked += 1
                if ours["failing"][i] != navsim_failing:
                    self.failing_mismatches += 1
                    bad.append(f"failing {ours['failing'][i]}/{navsim_failing}")
            if bad:
                self.examples.append(f"{token} {name}: " + ", ".join(bad) + " (ours/NAVSIM)")

    def summary(self) -> dict[str, Any]:
        return {"trajectories": self.trajectories, "mismatches": self.mismatches, "max_abs": self.max_abs,
                "max_simulated_pose_m": self.max_state_m, "human_dac0": self.human_dac0,
                "failing_checked": self.failing_checked, "failing_mismatches": self.failing_mismatches,
                "mismatching": self.examples}


def figure(value: float, width: int) -> str:
    """A non-negative difference, in scientific notation when small (a 1e-8 match must not read as 0)."""
    text = f"{value:.4f}" if value == 0.0 or value >= 1e-3 else f"{value:.1e}"
    return f"{text:>{width}}"


def print_report(tallies: dict[str, Tally], navsim_human_dac0: list[str], pdm_rows: list[dict[str, Any]] | None,
                 skipped: dict[str, str], show: int, human_gap_m: float) -> None:
    header = f"{'variant':<12}{'traj':>6}" + "".join(f"{k.upper():>6}" for k in METRICS) + \
             f"{'max|dPDMS|':>12}{'max|dEP|':>10}{'max|dprog|m':>13}{'max|dstate|m':>14}"
    print(header)
    print("-" * len(header))
    for name, t in tallies.items():
        print(f"{name:<12}{t.trajectories:>6}" + "".join(f"{t.mismatches[k]:>6}" for k in METRICS)
              + figure(t.max_abs["pdms"], 12) + figure(t.max_abs["ep"], 10)
              + figure(t.max_abs["progress_raw_m"], 13) + figure(t.max_state_m, 14))
    for name, t in tallies.items():
        if t.failing_checked:
            print(f"\n{name}: failing_metrics vs NAVSIM's sub-metrics below 1: {t.failing_mismatches} of "
                  f"{t.failing_checked} trajectories differ")
    print(f"\nhuman trajectory, NAVSIM's loader vs ours: max |d pose| {human_gap_m:.2e}")
    print(f"human DAC = 0 under NAVSIM: {len(navsim_human_dac0)} scene(s) {navsim_human_dac0}")
    for name, t in tallies.items():
        print(f"human DAC = 0 under ours ({name}): {len(t.human_dac0)} {t.human_dac0}")
    for name, t in tallies.items():
        if t.examples and show:
            print(f"\n{name}: {len(t.examples)} mismatching trajectories" +
                  (f" (first {show})" if len(t.examples) > show else ""))
            for line in t.examples[:show]:
                print("  " + line)
    if pdm_rows:
        print("\nPDM-Closed, ours vs NAVSIM (41 poses at 0..4 s, ego frame):")
        print(f"  {'token':<18}{'max|dxy|m':>10}{'@step':>6}{'max|dyaw|':>10}{'prog ours':>10}{'NAVSIM':>8}"
              f"{'|dprog|':>9}{'line gap m':>11}{'route=':>7}")
        for row in pdm_rows:
            if "error" in row:
                print(f"  {row['token']:<18}{row['error']}")
                continue
            print(f"  {row['token']:<18}{figure(row['max_pose_m'], 10)}{row['argmax_step']:>6}"
                  f"{figure(row['max_heading_rad'], 10)}{row['progress_ours_m']:>10.2f}"
                  f"{row['progress_navsim_m']:>8.2f}{figure(abs(row['d_progress_m']), 9)}"
                  f"{figure(row['centerline_gap_m'], 11)}{str(row['route_same']):>7}")
        ok = [r for r in pdm_rows if "error" not in r]
        if ok:
            print(f"  max |dxy| {max(r['max_pose_m'] for r in ok):.2e} m, max |dprogress| "
                  f"{max(abs(r['d_progress_m']) for r in ok):.2e} m over {len(ok)} scenes")
    elif pdm_rows is not None:
        print("\nPDM-Closed: goalflow_core.metrics.pdm_closed not importable yet; per-scene comparison skipped")
    if skipped:
        print(f"\nskipped {len(skipped)} scene(s):")
        for token, why in skipped.items():
            print(f"  {token}: {why}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", type=Path, required=True)
    parser.add_argument("--split", default="demo")
    parser.add_argument("--maps-root", type=Path, default=None, help="default: $NUPLAN_MAPS_ROOT or DATA/maps")
    parser.add_argument("--json", type=Path, default=Path("/tmp/crosscheck"), help="navsim_crosscheck.py's --out")
    parser.add_argument("--map-radius", type=float, default=NAVSIM_MAP_RADIUS_M)
    parser.add_argument("--tol", type=float, default=1e-3, help="EP / PDMS mismatch tolerance")
    parser.add_argument("--show", type=int, default=20, help="mismatching trajectories listed per variant")
    parser.add_argument("--no-pdm-closed", action="store_true", help="skip the PDM-Closed comparison")
    parser.add_argument("--report", type=Path, default=None, help="write the figures as JSON here")
    args = parser.parse_args(argv)

    records = [json.loads(p.read_text()) for p in sorted(args.json.glob("*.json")) if p.name != "summary.json"
               and not p.name.startswith("compare")]
    if not records:
        print(f"no scene JSON under {args.json}; run scripts/navsim_crosscheck.py first", file=sys.stderr)
        return 2
    dataset = NavsimDataset(args.data_root, args.split, maps_root=args.maps_root, use_index_cache=False)
    config = MetricsConfig(state_mode="lqr_bicycle")
    tallies: dict[str, Tally] = {}
    skipped: dict[str, str] = {}
    navsim_human_dac0: list[str] = []
    pdm_rows: list[dict[str, Any]] | None = None if args.no_pdm_closed else []
    human_gap_m = 0.0
    for record in records:
        token = record["token"]
        if "error" in record:
            skipped[token] = f"NAVSIM refused it: {record['error']}"
            continue
        if token not in dataset:
            skipped[token] = "not a scene of our reader's split"
            continue
        scene = dataset.load_scene(token)
        if scene.map is None:
            skipped[token] = f"our reader found no map: {scene.map_missing_reason}"
            continue
        names = list(record["trajectories"])
        # NAVSIM scores float32 poses (Trajectory); score exactly those values
        poses = np.stack([np.asarray(record["trajectories"][n]["poses"], dtype=np.float32) for n in names])
        poses = poses.astype(np.float64)
        if record["trajectories"]["human"]["dac"] == 0.0:
            navsim_human_dac0.append(token)
        for variant, ours in score_scene(scene, record, names, poses, args.map_radius, config).items():
            tallies.setdefault(variant, Tally()).add(token, names, ours, record["trajectories"], args.tol)
        human_gap_m = max(human_gap_m, float(np.abs(scene.future_trajectory(8) - np.asarray(
            record["trajectories"]["human"]["poses"])).max()))
        if pdm_rows is not None:
            row = pdm_closed_row(scene, record, config)
            if row is not None:
                pdm_rows.append(row)
    print(f"{len(records) - len(skipped)} scenes compared ({args.json}, split {args.split!r}), tolerance "
          f"{args.tol:g} on EP / PDMS\n")
    print_report(tallies, navsim_human_dac0, pdm_rows, skipped, args.show, human_gap_m)
    if args.report is not None:
        args.report.write_text(json.dumps({"variants": {k: t.summary() for k, t in tallies.items()},
                                           "navsim_human_dac0": navsim_human_dac0, "pdm_closed": pdm_rows,
                                           "human_pose_gap_m": human_gap_m,
                                           "skipped": skipped}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
