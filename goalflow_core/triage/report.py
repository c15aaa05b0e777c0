"""The readable triage report: triage.md and the PDMS histogram it links (pdms_histogram.png), both written
atomically.

triage.md holds the run and the scoring version it names, the counts per failure cause and per driving command
(v1.x's causes, or v2.2's), the histogram, the worst scenes per cause (linked to their recordings under
worst/<cause>/<token>.rrd when those exist), for A/B the regression ranking (the scenes where B scored below A, by
how much, per sub-metric) and, for a both-versions triage, the scenes whose verdict changes between v1.1 and v2.2
with the v2.2 sub-metric responsible. With `triage --sensitivity`, the top what-if edits of each worst scene
(`goalflow_core.edits.sensitivity`: which agent, light or command the failing plan depends on).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from goalflow_core.data.fileio import atomic_write_bytes, describe_write_error
from goalflow_core.edits.sensitivity import SensitivityReport
from goalflow_core.errors import OutputError
from goalflow_core.triage.causes import PROGRESS_FAILURE_EP, VERSION_V2_2, FailureCause, cause_order
from goalflow_core.triage.ranking import (
    cause_counts,
    command_cause_counts,
    pdms_histogram,
    records_version,
    regressions,
    sub_metric_regressions,
    verdict_changes,
    worst_per_cause,
)
from goalflow_core.triage.records import TriageRecord, score_label, score_names
from goalflow_core.triage.store import TriageResults

TRIAGE_MD = "triage.md"
HISTOGRAM_PNG = "pdms_histogram.png"
WORST_FOLDER = "worst"
DEFAULT_WORST = 5
MAX_REGRESSIONS = 50
MAX_VERDICT_CHANGES = 100
SENSITIVITY_TOP = 3  # what-if edits listed per worst scene
SCORE_LABELS = {"nc": "NC", "dac": "DAC", "ddc": "DDC", "ttc": "TTC", "ep": "EP", "comfort": "C", "pdms": "PDMS",
                "tlc": "TLC", "lk": "LK", "hc": "HC", "ec": "EC"}  # records.score_label names v2.2's pdms EPDMS

_SIZE = (720, 400)  # (width, height) of the histogram picture
_MARGIN = (60, 30, 40, 50)  # left, right, top, bottom
_COLOURS_BGR = ((200, 120, 40), (40, 140, 230))  # A blue, B orange
_AXIS_BGR = (60, 60, 60)


def worst_recording_path(out_dir: str | Path, cause: FailureCause | str, token: str) -> Path:
    """Where the recording of one of the worst scenes of a cause goes (and where the report looks for it)."""
    return Path(out_dir) / WORST_FOLDER / FailureCause(cause).value / f"{token}.rrd"


def draw_histogram(counts: np.ndarray, compare_counts: np.ndarray | None = None, title: str = "PDMS",
                   score: str = "PDMS") -> np.ndarray:
    """(H, W, 3) uint8 BGR bar chart of `score` (PDMS, EPDMS) bin counts over [0, 1]; B's bars beside A's."""
    width, height = _SIZE
    left, right, top, bottom = _MARGIN
    image = np.full((height, width, 3), 255, np.uint8)
    series = [np.asarray(counts)] + ([] if compare_counts is None else [np.asarray(compare_counts)])
    bins = len(series[0])
    peak = max(1, int(max(s.max(initial=0) for s in series)))
    plot_w, plot_h = width - left - right, height - top - bottom
    bin_w = plot_w / bins
    bar_w = bin_w * 0.8 / len(series)
    for k, values in enumerate(series):
        for i, value in enumerate(values):
            x0 = left + i * bin_w + bin_w * 0.1 + k * bar_w
            y0 = top + plot_h * (1.0 - value / peak)
            if value > 0:
                cv2.rectangle(image, (int(x0), int(y0)), (int(x0 + bar_w) - 1, top + plot_h), _COLOURS_BGR[k], -1)
                cv2.putText(image, str(int(value)), (int(x0), int(y0) - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                            _AXIS_BGR, 1, cv2.LINE_AA)
    cv2.line(image, (left, top + plot_h), (left + plot_w, top + plot_h), _AXIS_BGR, 1)
    cv2.line(image, (left, top), (left, top + plot_h), _AXIS_BGR, 1)
    for i in range(bins + 1):
        x = int(left + i * bin_w)
        cv2.line(image, (x, top + plot_h), (x, top + plot_h + 4), _AXIS_BGR, 1)
        cv2.putText(image, f"{i / bins:.1f}", (x - 10, top + plot_h + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _AXIS_BGR,
                    1, cv2.LINE_AA)
    cv2.putText(image, str(peak), (8, top + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _AXIS_BGR, 1, cv2.LINE_AA)
    cv2.putText(image, "scenes", (8, top + plot_h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _AXIS_BGR, 1, cv2.LINE_AA)
    cv2.putText(image, title, (left, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.55, _AXIS_BGR, 1, cv2.LINE_AA)
    cv2.putText(image, score, (left + plot_w // 2 - 20, height - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _AXIS_BGR, 1,
                cv2.LINE_AA)
    if compare_counts is not None:
        for k, name in enumerate(("A", "B")):
            x = width - right - 90 + k * 45
            cv2.rectangle(image, (x, 12), (x + 12, 24), _COLOURS_BGR[k], -1)
            cv2.putText(image, name, (x + 16, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _AXIS_BGR, 1, cv2.LINE_AA)
    return image


def write_report(out_dir: str | Path, results: TriageResults, worst: int = DEFAULT_WORST,
                 sensitivity: Mapping[str, SensitivityReport] | None = None) -> tuple[Path, Path]:
    """Write triage.md and pdms_histogram.png into `out_dir` (atomically); returns both paths. Safe to call again
    after the worst scenes are recorded: the report then links their recordings. `sensitivity`: token -> the
    sensitivity pass of a worst scene, whose top edits the report lists."""
    out_dir = Path(out_dir)
    records = results.records
    counts = pdms_histogram([r.plan.pdms for r in records])
    compare = pdms_histogram([r.compare.pdms for r in records]) if results.has_compare else None
    score = _score_name(results)
    ok, png = cv2.imencode(".png", draw_histogram(counts, compare, f"{score} of {len(records)} scenes", score))
    if not ok:
        raise OutputError("the PDMS histogram could not be encoded as PNG")
    png_path, md_path = out_dir / HISTOGRAM_PNG, out_dir / TRIAGE_MD
    markdown = render_markdown(results, worst, lambda cause, token: _existing_link(out_dir, cause, token),
                               sensitivity)
    for path, data in ((png_path, png.tobytes()), (md_path, markdown.encode())):
        try:
            atomic_write_bytes(path, data, sync=True)
        except OSError as exc:
            raise OutputError(describe_write_error(path, exc)) from exc
    return md_path, png_path


def _existing_link(out_dir: Path, cause: FailureCause, token: str) -> str | None:
    path = worst_recording_path(out_dir, cause, token)
    return path.relative_to(out_dir).as_posix() if path.is_file() else None


def render_markdown(results: TriageResults, worst: int = DEFAULT_WORST, recording_link=None,
                    sensitivity: Mapping[str, SensitivityReport] | None = None) -> str:
    """The report's Markdown. `recording_link(cause, token)` gives a relative link to a recording, or None;
    `sensitivity`: token -> a worst scene's sensitivity pass (its top edits get a section)."""
    records = results.records
    run = results.run
    version = results.version
    score = _score_name(results)
    lines = ["# Triage", ""]
    described = ", ".join(f"{k}: {v}" for k, v in run.items() if not isinstance(v, (dict, list)))
    lines += [f"Scenes triaged: **{len(records)}**, failed to load or score: **{len(results.failed)}**. "
              f"Fingerprint `{results.fingerprint}`."]
    lines += ["", f"Scored with NAVSIM {version} ({score})" + _also_scored(results) + "."]
    if described:
        lines += ["", described + "."]
    if records:
        pdms = np.array([r.plan.pdms for r in records])
        lines += ["", f"Mean {score} {100 * pdms.mean():.1f} (x 100); {int((pdms >= 1.0).sum())} scenes at 1.0, "
                      f"{int((pdms <= 0.0).sum())} at 0."]
    lines += ["", _cause_rule(version, _threshold(run)), ""]
    lines += _cause_table(records, version)
    lines += ["", "## By driving command", ""] + _command_table(records, version)
    lines += ["", f"## {score}", "", f"![{score} histogram]({HISTOGRAM_PNG})"]
    lines += ["", f"## Worst scenes per cause (up to {worst})"]
    for cause, chosen in worst_per_cause(records, worst).items():
        lines += ["", f"### {cause.label} ({cause.value})", "",
                  f"| rank | token | log | command | {score} | first failure | why | recording |", "|" + "---|" * 8]
        for rank, record in enumerate(chosen, 1):
            link = recording_link(cause, record.token) if recording_link is not None else None
            lines.append(f"| {rank} | `{record.token}` | {record.log_name} | {record.command} | "
                         f"{record.plan.pdms:.3f} | {_first_failure(record)} | {_cell(record.plan.why_failed)} | "
                         f"{f'[rrd]({link})' if link else ''} |")
    if sensitivity:
        lines += ["", *_sensitivity_section(records, worst, sensitivity)]
    if results.has_compare:
        lines += ["", *_regression_section(records, str(run.get("label_a", "A")), str(run.get("label_b", "B")))]
    if any(r.other_version is not None for r in records):
        lines += ["", *_verdict_section(records)]
    if results.failed:
        lines += ["", "## Failed scenes", "", "| token | error |", "|---|---|"]
        lines += [f"| `{f.token}` | {_cell(f.error)} |" for f in results.failed]
    return "\n".join(lines) + "\n"


def _sensitivity_section(records: Sequence[TriageRecord], worst: int,
                         sensitivity: Mapping[str, SensitivityReport]) -> list[str]:
    """The top what-if edits of each worst scene that has a sensitivity pass, in the worst-scenes order."""
    lines = [f"## What the worst scenes' plans depend on (top {SENSITIVITY_TOP} what-if edits each)", "",
             "Each worst scene planned and scored again with each agent within the planning range removed, each "
             "on-route light flipped and each other command; ranked by whether the scene's first failure then "
             "passes (first where nothing else starts failing), then any other verdict change, then the first "
             "failure moving in time, then the ADE against the logged plan (`scene TOKEN --sensitivity` records "
             "the full table)."]
    seen: set[str] = set()
    for cause, chosen in worst_per_cause(records, worst).items():
        for record in chosen:
            report = sensitivity.get(record.token)
            if report is None or record.token in seen:
                continue
            seen.add(record.token)
            heading = f"### `{record.token}` ({cause.label}): {_cell(report.headline())}"
            lines += ["", report.markdown(top=SENSITIVITY_TOP, heading=heading).rstrip()]
    return lines


def _score_name(results: TriageResults) -> str:
    return score_label("pdms", results.version)


def _also_scored(results: TriageResults) -> str:
    other = results.other_version
    text = "" if other is None else f", and each scene's same plan under {other} too (both versions, one pass)"
    if results.version == VERSION_V2_2:
        paired = sum(bool(r.previous_token) for r in results.records)
        text += f"; EC against the previous frame's plan in {paired} of {len(results.records)} scenes"
    return text


def _cause_rule(version: str, threshold: float) -> str:
    if version == VERSION_V2_2:
        return ("Cause (v2.2) = what cost the most EPDMS: a failing multiplier (NC collision, DAC off-road, DDC "
                "against traffic, TLC red light), else TTC, else the earliest of LK (lane departure), HC (history "
                f"comfort) and EC (extended comfort), else progress (EP < {threshold:g}); the first failing "
                "sub-metric and its step are listed separately. EC needs the previous frame's plan: where the "
                "log has no frame 0.5 s earlier (or EC is off) it is undefined and the EPDMS divides by 14.")
    return ("Cause = what cost the most score: a failing multiplier (NC collision, DAC off-road), else TTC, "
            f"else comfort, else progress (EP < {threshold:g}); the first failing sub-metric and its "
            "step are listed separately.")


def _threshold(run: dict) -> float:
    value = run.get("progress_threshold", PROGRESS_FAILURE_EP)
    return float(value) if isinstance(value, (int, float)) else PROGRESS_FAILURE_EP


def _cause_table(records: Sequence[TriageRecord], version: str) -> list[str]:
    counts = cause_counts(records, version)
    total = max(1, len(records))
    lines = ["| cause | scenes | share |", "|---|---|---|"]
    lines += [f"| {cause.label} | {n} | {100 * n / total:.0f}% |" for cause, n in counts.items()]
    return lines


def _command_table(records: Sequence[TriageRecord], version: str) -> list[str]:
    table = command_cause_counts(records, version)
    order = cause_order(version)
    lines = ["| command | scenes | " + " | ".join(c.label for c in order) + " |",
             "|---|---|" + "---|" * len(order)]
    for command, counts in table.items():
        lines.append(f"| {command} | {sum(counts.values())} | " + " | ".join(str(counts[c]) for c in order)
                     + " |")
    return lines


def _regression_section(records: Sequence[TriageRecord], label_a: str, label_b: str) -> list[str]:
    found = regressions(records)
    per_metric = sub_metric_regressions(records)
    version = records_version(records)
    names, score = score_names(version), score_label("pdms", version)
    lines = [f"## A/B: where B ({label_b}) is worse than A ({label_a})", "",
             f"B scored below A on **{len(found)}** of {len(records)} scenes. Per sub-metric (scenes B worse / "
             "B better):", "", "| " + " | ".join(score_label(n, version) for n in names) + " |",
             "|" + "---|" * len(names),
             "| " + " | ".join(f"{w} / {b}" for w, b in (per_metric[n] for n in names)) + " |", ""]
    if not found:
        return lines + ["No scene regressed."]
    header = " | ".join(f"Δ{score_label(n, version)}" for n in names)
    lines += [f"Largest regressions first (Δ = A − B; up to {MAX_REGRESSIONS}):", "",
              f"| rank | token | command | A {score} | B {score} | {header} | B's cause |",
              "|" + "---|" * (6 + len(names))]
    for rank, item in enumerate(found[:MAX_REGRESSIONS], 1):
        record = item.record
        cells = " | ".join(f"{item.drops[n]:+.3f}" if item.drops[n] else "0" for n in names)
        lines.append(f"| {rank} | `{record.token}` | {record.command} | {record.plan.pdms:.3f} | "
                     f"{record.compare.pdms:.3f} | {cells} | {record.compare.cause.label} |")
    return lines


def _verdict_section(records: Sequence[TriageRecord]) -> list[str]:
    """The scenes whose verdict (pass / fail, cause) differs between v1.1 and v2.2, and the v2.2 sub-metric."""
    changes = verdict_changes(records)
    kinds = {kind: sum(c.kind == kind for c in changes) for kind in ("pass -> fail", "fail -> pass", "cause changed")}
    lines = ["## v1.1 vs v2.2: scenes whose verdict changes", "",
             f"**{len(changes)}** of {len(records)} scenes: " + ", ".join(f"{k} {n}" for k, n in kinds.items())
             + ". The v2.2 sub-metric is the one behind v2.2's cause, or (fail -> pass) the v2.2 counterpart of "
             "v1.1's cause, which passes there (v1.1's comfort: HC).", ""]
    if not changes:
        return lines + ["No scene changes verdict."]
    lines += [f"Worst under v2.2 first (up to {MAX_VERDICT_CHANGES}):", "",
              "| rank | token | command | change | v1.1 cause | v2.2 cause | v2.2 sub-metric | PDMS v1.1 | "
              "EPDMS v2.2 | why (v2.2) |", "|" + "---|" * 10]
    for rank, change in enumerate(changes[:MAX_VERDICT_CHANGES], 1):
        record = change.record
        v1, v2 = (record.other_version, record.plan) if record.plan.version == VERSION_V2_2 else \
            (record.plan, record.other_version)
        lines.append(f"| {rank} | `{record.token}` | {record.command} | {change.kind} | {v1.cause.label} | "
                     f"{v2.cause.label} | {_metric_cell(v2, change.metric)} | {v1.pdms:.3f} | {v2.pdms:.3f} | "
                     f"{_cell(v2.why_failed)} |")
    return lines


def _metric_cell(outcome, metric: str | None) -> str:
    if metric is None:
        return ""
    value = outcome.score(metric)
    return f"{score_label(metric, outcome.version)} {'n/a' if np.isnan(value) else f'{value:.3g}'}"


def _first_failure(record: TriageRecord) -> str:
    if record.plan.first_failure is None:
        return "none"
    return f"{SCORE_LABELS[record.plan.first_failure]} at step {record.plan.first_failure_step} " \
           f"({record.plan.first_failure_s:.1f} s)"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")
