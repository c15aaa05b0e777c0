"""`goalflow-viz serve` in a real browser: the `.rrd` that the Viser page's "save .rrd" button delivers holds the
state the page showed (issue 24, item 1), read back with Rerun's own reader.

As a user would: wait for the first plan, "Pin as reference", move the noise-σ slider one step (arrow key on its
focused thumb) until the comparison table compares the pin with that re-plan, read the Status folder (the metrics
line and the latency line), click "save .rrd", click the download link its notification offers, and open the file.
It must hold:

- `/metrics/output/<metric>` (and `/metrics/chosen/<metric>`) scalars equal to the page's metrics line;
- a `/summary` whose metrics table has the output's PDMS, not "Metrics: not available";
- the pinned reference plan at `/world/plan/reference/output` (its `goalflow.TrajectoryPoses`);
- the re-plan's latency under `/replan/latency_ms/`: its `plan` stage as the page's latency line shows it (so it is
  this re-plan's), and a `total` (not compared: the page stamps its total when the page is updated, a recording may
  stamp its own after it is logged).

Every missing piece is listed in one failure. Only the page (labels, the Status text, the comparison table, the
download's file name) and the file are read; nothing of the session's internals.
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.browser.browser_pages import (
    replan_number,
    start_served,
    viser_slider_thumb,
    viser_text,
    wait_for,
)
from tests.browser.conftest import VISER_VIEWPORT, open_context

SIGMA = "noise sigma"
METRICS = ("pdms", "nc", "dac", "ttc", "ep", "comfort")
SCALARS = "Scalars:scalars"
TEXT = "TextDocument:text"
# The Status folder (`StatusPanel`): "showing re-plan #N: final, ...", "re-plan #N: **T ms** (queue ..., viser ...)"
# and "metrics (...): output: pdms 0.999, nc 1.000, ...; chosen: ...".
_FINAL = re.compile(r"showing re-plan #(\d+): final")
_LATENCY = re.compile(r"re-plan #(\d+): ([\d.]+) ms \(([^)]*)\)")
_STAGE = re.compile(r"(\w+) (-?\d+(?:\.\d+)?)")
_METRICS_LINE = re.compile(r"metrics \([^)]*\): (.*)")
_ROW = re.compile(r"(\w+): ((?:[a-z_]+ -?\d+(?:\.\d+)?(?:, |$|;))+)")
_SIGMA_CHANGE = re.compile(r"changed: .*\bsigma ([-+.\de]+) → ([-+.\de]+)")  # the table's `param_differences`
_FILENAME = re.compile(r"^goalflow_(.+)_replan(\d+)\.rrd$")
# Focus the thumb of the Viser slider labelled `label` (as Tab would); its value, or None when there is none.
_FOCUS_SLIDER = """(label) => {
  const tag = Array.from(document.querySelectorAll('label')).find(l => l.innerText.trim() === label);
  let row = tag && tag.parentElement;
  while (row && !row.querySelector('[role=slider]')) row = row.parentElement;
  const thumb = row && row.querySelector('[role=slider]');
  if (!thumb) return null;
  thumb.scrollIntoView({block: 'center'});
  thumb.focus();
  return thumb.getAttribute('aria-valuenow');
}"""


@pytest.fixture(scope="module")
def viser_page(chromium: Any, small_split: tuple[Path, str, Path]) -> Iterator[Any]:
    """The Viser control page of `goalflow-viz serve` on the small split (the Rerun page is not needed here)."""
    data_root, split, maps_root = small_split
    served = start_served(["serve", "--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split])
    context, _ = open_context(chromium)
    try:
        page = context.new_page()
        page.set_viewport_size(VISER_VIEWPORT)
        page.goto(served.viser_url, timeout=180_000)
        yield page
    finally:
        context.close()
        served.stop()


def wait_on_page(page: Any, condition: Any, what: str, timeout: float | None = None) -> Any:
    """`wait_for`, with the Viser page's text in the failure (what the page showed instead)."""
    try:
        return wait_for(condition, what) if timeout is None else wait_for(condition, what, timeout)
    except AssertionError as exc:
        raise AssertionError(f"{exc}; the Viser page shows:\n{viser_text(page)}") from None


@dataclass(frozen=True)
class ShownState:
    """What the Status folder shows for one finished (final) re-plan."""

    index: int
    stages_ms: dict[str, float]  # the latency line's stages ("queue", "plan", ..., "viser"), 0.1 ms resolution
    metrics: dict[str, dict[str, float]]  # trajectory ("output", "chosen") -> metric -> value, 3 decimals


def shown_state(page: Any) -> ShownState | None:
    """The Status folder's final re-plan, once its latency line is complete (it names the `viser` stage: the
    page's second update of that line) and its metrics line is there; None before."""
    text = viser_text(page)
    final, latency, line = _FINAL.search(text), _LATENCY.search(text), _METRICS_LINE.search(text)
    if not (final and latency and line) or final[1] != latency[1] or "viser" not in latency[3]:
        return None
    rows = {name: {k: float(v) for k, v in (part.split(" ") for part in values.rstrip(";").split(", "))}
            for name, values in _ROW.findall(line[1])}
    if "output" not in rows or set(rows["output"]) != set(METRICS):
        return None
    stages = {name: float(ms) for name, ms in _STAGE.findall(latency[3].split(";")[0])}
    if "plan" not in stages:
        return None
    return ShownState(int(final[1]), stages, rows)


def read_rrd(path: Path) -> dict[str, list[pa.RecordBatch]]:
    """Entity path -> its record batches, in stream order (`rerun.chunk.RrdReader`)."""
    batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        batches[chunk.entity_path].append(chunk.to_record_batch())
    return batches


def last_value(batches: dict[str, list[pa.RecordBatch]], entity: str, column: str) -> Any:
    """The last non-null value of `column` on `entity` (a list per row: its first element), or None."""
    values = [v for b in batches.get(entity, []) if column in b.schema.names
              for v in b.column(column).to_pylist() if v is not None]
    return values[-1][0] if values and isinstance(values[-1], list) and values[-1] else None


def test_the_saved_rrd_holds_the_metrics_reference_and_latency_the_page_shows(
        viser_page: Any, tmp_path: Path) -> None:
    page = viser_page
    wait_on_page(page, lambda: SIGMA in viser_text(page), f"the {SIGMA!r} slider on the Viser page")
    first = wait_on_page(page, lambda: shown_state(page), "the first final plan and its metrics in the Status")

    page.get_by_role("button", name="Pin as reference").click()
    wait_on_page(page, lambda: f"reference: re-plan #{first.index}" in viser_text(page),
                 f"the comparison table to name the pinned re-plan #{first.index}")
    # One arrow key on the focused σ slider: one new value, so exactly one re-plan to wait for (a drag makes
    # several, each costing seconds of a loaded 2-core machine).
    before = page.evaluate(_FOCUS_SLIDER, SIGMA)
    assert before is not None, f"no slider labelled {SIGMA!r} on the Viser page"
    page.keyboard.press("ArrowRight")
    sigma = float(wait_on_page(page, lambda: (v := viser_slider_thumb(page, SIGMA)["value"]) != before and v,
                               f"the {SIGMA!r} slider to move off {before} on ArrowRight", timeout=30))

    def compared() -> ShownState | None:
        # The table compares the pin with the re-plan of the slider's new value (the last request) and the Status
        # folder shows that same re-plan, complete.
        text = viser_text(page)
        change = _SIGMA_CHANGE.search(text)
        state = shown_state(page)
        if not (change and state and state.index > first.index and f"current #{state.index}" in text):
            return None
        return state if abs(float(change[2]) - sigma) < 1e-6 and replan_number(page) == state.index else None

    shown = wait_on_page(page, compared, f"the comparison table of the pin against the re-plan at σ = {sigma:g}")

    page.get_by_role("button", name="save .rrd").click()
    with page.expect_download(timeout=120_000) as download_info:
        # Viser shows the received file as a download link in a notification; a click saves it.
        page.locator("a[download$='.rrd']").last.click(timeout=120_000)
    download = download_info.value
    assert download.failure() is None, download.failure()
    saved = tmp_path / download.suggested_filename
    download.save_as(saved)
    name = _FILENAME.match(download.suggested_filename)
    assert name is not None, f"unexpected file name {download.suggested_filename!r}"
    assert int(name[2]) == shown.index, f"saved re-plan #{name[2]}, the page shows re-plan #{shown.index}"

    batches = read_rrd(saved)
    problems: list[str] = []
    for trajectory, row in shown.metrics.items():
        for metric, value in row.items():
            entity = paths.trajectory_metric(trajectory, metric)
            recorded = last_value(batches, entity, SCALARS)
            if recorded is None:
                problems.append(f"{entity}: missing (the page shows {value:.3f})")
            elif abs(recorded - value) > 5e-4 + 1e-9:
                problems.append(f"{entity}: {recorded:.4f} in the file, the page shows {value:.3f}")

    summary = last_value(batches, paths.SUMMARY, TEXT)
    pdms = f"{shown.metrics['output']['pdms']:.3f}"
    if summary is None:
        problems.append(f"{paths.SUMMARY}: no TextDocument")
    else:
        if "Metrics: not available" in summary:
            why = next(line for line in summary.splitlines() if "Metrics: not available" in line)
            problems.append(f"{paths.SUMMARY} says {why.strip()!r} although the page shows metrics")
        output_rows = [line for line in summary.splitlines() if line.startswith("| output |")]
        if "| PDMS" not in summary or not output_rows:
            problems.append(f"{paths.SUMMARY}: no PDMS table with an output row")
        elif output_rows[-1].rstrip(" |").split("|")[-1].strip() != pdms:
            problems.append(f"{paths.SUMMARY}: output row {output_rows[-1]!r}, the page shows PDMS {pdms}")

    reference = latest_poses(read_recorded_poses(saved), paths.PLAN_REFERENCE_OUTPUT, replan=shown.index)
    if reference is None:
        problems.append(f"{paths.PLAN_REFERENCE_OUTPUT}: no reference plan (pinned re-plan #{first.index}) at "
                        f"replan {shown.index}")
    elif reference.poses.shape != (1, 8, 3):
        problems.append(f"{paths.PLAN_REFERENCE_OUTPUT}: poses of shape {reference.poses.shape}, not (1, 8, 3)")

    plan_ms = last_value(batches, paths.replan_latency("plan"), SCALARS)
    if plan_ms is None:
        problems.append(f"{paths.replan_latency('plan')}: missing (the page shows {shown.stages_ms['plan']:.1f} ms)")
    elif abs(plan_ms - shown.stages_ms["plan"]) > 0.05 + 1e-6:
        problems.append(f"{paths.replan_latency('plan')}: {plan_ms:.2f} ms, the page shows "
                        f"{shown.stages_ms['plan']:.1f} ms")
    total_ms = last_value(batches, paths.replan_latency("total"), SCALARS)
    if total_ms is None or not total_ms > 0:
        problems.append(f"{paths.replan_latency('total')}: {'missing' if total_ms is None else total_ms}")

    assert not problems, (f"{saved.name} ({saved.stat().st_size / 1e6:.1f} MB) misses what the page showed for "
                          f"re-plan #{shown.index}:\n- " + "\n- ".join(problems)
                          + f"\nentities in the file: {sorted(batches)}")
