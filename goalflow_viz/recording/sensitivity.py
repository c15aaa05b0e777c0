"""`scene --sensitivity` in a recording: the ranked what-if table in the summary, and each agent of the current frame
in the 3D view (and the BEV cell) coloured by how much removing it changes the plan, with the legend in the summary.

Colours are bins of the removal's outcome (`AGENT_BINS`, most telling first): a removal that changes a sub-metric's
verdict, then ADE bands of the edited output against the logged one; agents outside the planning range were not
tried. The boxes are `recording.streams.log_agent_sensitivity`'s; this module builds the data only.
"""

from __future__ import annotations

import math

import numpy as np

from goalflow_core.edits.sensitivity import EditOutcome, SensitivityReport
from goalflow_viz.recording import paths, streams
from goalflow_viz.recording.streams import Recording
from goalflow_viz.recording.summary import summary_markdown
from goalflow_viz.replan import Replan

RGB = tuple[int, int, int]
VERDICT_COLOUR: RGB = (235, 30, 200)
NOT_TRIED_COLOUR: RGB = (110, 110, 110)
# (ADE lower bound m, colour, legend), the verdict bin first; an agent gets the first bin it fits
AGENT_BINS: tuple[tuple[float, RGB, str], ...] = (
    (2.0, (230, 40, 40), "ADE ≥ 2 m"),
    (0.5, (255, 140, 0), "ADE 0.5 – 2 m"),
    (0.1, (240, 220, 60), "ADE 0.1 – 0.5 m"),
    (0.01, (120, 200, 140), "ADE 0.01 – 0.1 m"),
    (0.0, (70, 110, 190), "no change (ADE < 0.01 m)"),
)
SECTION_ANCHOR = "## Scene `"  # the table goes above the scene summary (below a triage heading)


def agent_colour(outcome: EditOutcome | None) -> tuple[RGB, str]:
    """(colour, legend line) of one agent: how much removing it changes the plan."""
    if outcome is None or outcome.error is not None or math.isnan(outcome.ade_m):
        return NOT_TRIED_COLOUR, "not tried (outside the planning range) or not planned"
    if outcome.verdict_changed:
        return VERDICT_COLOUR, "a sub-metric's verdict changes"
    for low, colour, legend in AGENT_BINS:
        if outcome.ade_m >= low:
            return colour, legend
    return AGENT_BINS[-1][1], AGENT_BINS[-1][2]


def _hex(colour: RGB) -> str:
    return "#" + "".join(f"{c:02x}" for c in colour)


def legend_markdown() -> str:
    """The colour legend of the agents in the 3D view."""
    rows = [(VERDICT_COLOUR, "a sub-metric's verdict changes"), *((c, t) for _, c, t in AGENT_BINS),
            (NOT_TRIED_COLOUR, "not tried (outside the planning range) or not planned")]
    lines = ["Agents in the 3D view, outlined by what removing each one does to the plan "
             f"(`{paths.AGENT_SENSITIVITY}`, hover a box for its numbers):", "",
             "| colour | RGB | removing the agent |", "|---|---|---|"]
    lines += [f"| {_hex(c)} | {c[0]}, {c[1]}, {c[2]} | {text} |" for c, text in rows]
    return "\n".join(lines) + "\n"


def sensitivity_section(report: SensitivityReport) -> str:
    """The summary's sensitivity section: the ranked table and the agents' colour legend."""
    return report.markdown() + "\n" + legend_markdown()


def agent_boxes(replan: Replan, report: SensitivityReport) -> tuple[np.ndarray, list[RGB], list[str]]:
    """Every current-frame agent's box (ego frame), colour and hover label."""
    ann = replan.scene.current_frame.annotations
    outcomes = report.agent_outcomes()
    colours, labels = [], []
    for track, name in zip(ann.track_tokens, ann.names, strict=True):
        outcome = outcomes.get(str(track))
        colour, legend = agent_colour(outcome)
        colours.append(colour)
        if outcome is None or outcome.error is not None:
            labels.append(f"{track} ({name}): {legend}")
        else:
            labels.append(f"{track} ({name}): remove → ADE {outcome.ade_m:.2f} m; {outcome.verdict}")
    return np.asarray(ann.boxes_ego, dtype=np.float64).reshape(-1, 7), colours, labels


def summary_with_sensitivity(replan: Replan, report: SensitivityReport) -> str:
    """The recording's summary with the sensitivity section above the scene summary."""
    summary, section = summary_markdown(replan), sensitivity_section(report)
    if SECTION_ANCHOR in summary:
        return summary.replace(SECTION_ANCHOR, section + "\n" + SECTION_ANCHOR, 1)
    return summary + "\n" + section


def log_sensitivity(rec: Recording, replan: Replan) -> None:
    """The sensitivity table in the summary (replacing the plain one) and the agents coloured in the 3D view; no-op
    when the re-plan has no sensitivity pass."""
    report = replan.sensitivity
    if report is None:
        return
    streams.log_summary(rec, summary_with_sensitivity(replan, report))
    boxes, colours, labels = agent_boxes(replan, report)
    at = streams.scene_time(replan.scene, replan.index if replan.interactive else None)
    streams.log_agent_sensitivity(rec, boxes, colours, labels, at)
